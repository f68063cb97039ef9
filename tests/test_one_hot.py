"""Codes decoded before the actors read them: the speaker's message is intact under every perturbation of l_inf
radius below 1/2 and the goal's colour below 1/4, the code's entries carry no gradient, the other entries are read as
before; the env's registration declares the codes and the zoo's ``decode_one_hot`` passes them on."""

import pytest
import torch as th

from sb3_rmarl import MADDPG, MAPPO, RMARL
from sb3_rmarl.common.one_hot import check_one_hot_inputs, decoded
from sb3_rmarl.perturbations import make_perturbation
from sb3_rmarl.wrappers import get_agent_layout, get_registration, make_marl_env, register_env
from sb3_rmarl.zoo.config import load_hyperparams, make_run_env, model_kwargs, split_run_keys

SPEAKER = "simple_speaker_listener_v4"
MESSAGE = [8, 9, 10]  # the listener's observation entries of the speaker's word
CODES = {"listener_0": [MESSAGE]}
SPEAKER_CODES = {"speaker_0": [[0, 1, 2]], "listener_0": [MESSAGE]}  # the goal's colour and the message


def _observations(batch=256, seed=0):
    """Speaker-listener joint observations with a one-hot message (the speaker's deterministic word)."""
    generator = th.Generator().manual_seed(seed)
    obs = th.zeros(batch, 2, 11)
    goals = th.randint(0, 3, (batch,), generator=generator)
    obs[:, 0, :3] = 0.15 + 0.5 * th.nn.functional.one_hot(goals, 3).float()  # the goal landmark's colour
    obs[:, 1, :8] = th.randn(batch, 8, generator=generator)
    words = th.randint(0, 3, (batch,), generator=generator)
    obs[:, 1, 8:] = th.nn.functional.one_hot(words, 3).float()
    return obs


def _message_perturbed(obs, radius, seed=1):
    """``obs`` with every message entry moved by up to ``radius`` (uniform, both signs), nothing else."""
    generator = th.Generator().manual_seed(seed)
    shifted = obs.clone()
    shifted[:, 1, 8:] += radius * (2 * th.rand(obs.shape[0], 3, generator=generator) - 1)
    return shifted


@pytest.mark.parametrize("algo", [MADDPG, RMARL, MAPPO])
def test_a_decoding_actor_reads_a_message_moved_inside_half_the_code_distance_as_the_word_sent(algo):
    env = make_marl_env(SPEAKER, seed=0)
    model = algo("MlpPolicy", env, seed=0, policy_kwargs={"one_hot_inputs": CODES})
    raw = algo("MlpPolicy", env, seed=0)
    obs = _observations()
    for radius in (0.1, 0.3, 0.49):
        moved = _message_perturbed(obs, radius)
        assert th.equal(model.policy.actor_output(moved), model.policy.actor_output(obs))
        # the same weights without decoding read the moved entries: a perturbation that changes its outputs
        assert not th.allclose(raw.policy.actor_output(moved), raw.policy.actor_output(obs))
    # at radius 1/2 and above a word can tie with or pass another: the decoded word changes
    flipped = obs.clone()
    flipped[:, 1, 8:] = obs[:, 1, 8:] * (1 - 0.6) + (1 - obs[:, 1, 8:]) * 0.6
    assert not th.equal(model.policy.actor_output(flipped), model.policy.actor_output(obs))


def test_a_decoding_speaker_reads_a_colour_moved_inside_a_quarter_as_the_goal():
    env = make_marl_env(SPEAKER, seed=0)
    model = MADDPG("MlpPolicy", env, seed=0, policy_kwargs={"one_hot_inputs": SPEAKER_CODES})
    obs = _observations()
    generator = th.Generator().manual_seed(2)
    moved = obs.clone()
    moved[:, 0, :3] += 0.24 * (2 * th.rand(obs.shape[0], 3, generator=generator) - 1)
    moved[:, 1, 8:] += 0.49 * (2 * th.rand(obs.shape[0], 3, generator=generator) - 1)
    assert th.equal(model.policy.actor_output(moved), model.policy.actor_output(obs))
    # a quarter moves the bright channel down and another up to the same value: the colour no longer names the goal
    tied = obs.clone()
    tied[:, 0, :3] = obs[:, 0, :3] + 0.3 * th.where(obs[:, 0, :3] > 0.5, -1.0, 1.0)
    assert not th.equal(model.policy.actor_output(tied)[:, 0], model.policy.actor_output(obs)[:, 0])


def test_the_code_entries_carry_no_gradient_and_the_others_theirs():
    model = MADDPG("MlpPolicy", make_marl_env(SPEAKER, seed=0), seed=0, policy_kwargs={"one_hot_inputs": CODES})
    obs = _message_perturbed(_observations(), 0.3).requires_grad_(True)
    model.policy.actor_output(obs).sum().backward()
    assert float(obs.grad[:, 1, 8:].abs().max()) == 0.0
    assert float(obs.grad[:, 1, :8].abs().min(dim=0).values.min()) > 0.0  # every other listener entry
    assert float(obs.grad[:, 0, :3].abs().max()) > 0.0
    assert th.equal(decoded(obs, []), obs)  # no codes: the observation itself


@pytest.mark.parametrize("entries", [[8, 9, 10], [10, 8, 9], [2, 5, 9]])
def test_a_code_decodes_to_the_one_hot_of_its_argmax_wherever_its_entries_lie(entries):
    """Consecutive entries are decoded on their view, others by indexing: both give the one-hot vector of the
    argmax (ties: the first entry listed), in the order the entries are listed, and no gradient to the code."""
    groups = [(1, entries)]
    obs = th.randn(64, 2, 11, generator=th.Generator().manual_seed(3))
    obs[:4, 1, entries] = th.tensor([[0.5, 0.5, 0.1], [0.2, 0.7, 0.7], [0.3, 0.3, 0.3], [0.0, 0.9, 0.9]])
    expected = obs.clone()
    expected[:, 1, entries] = th.nn.functional.one_hot(obs[:, 1, entries].argmax(dim=-1), 3).float()
    assert expected[:4, 1, entries].tolist() == [[1, 0, 0], [0, 1, 0], [1, 0, 0], [0, 1, 0]]  # ties: the first
    leaf = obs.clone().requires_grad_(True)
    result = decoded(leaf, groups)
    assert th.equal(result, expected) and th.equal(leaf, obs)  # a copy: the input is left as it was
    (result * th.arange(11.0)).sum().backward()
    kept = th.arange(11.0)
    assert th.equal(leaf.grad[:, 0], kept.expand(64, 11))
    kept[entries] = 0.0
    assert th.equal(leaf.grad[:, 1], kept.expand(64, 11))


def test_decoding_holds_against_the_attacks_at_radius_below_one_half():
    """What the search and PGD attacks on the listener do to its message inside d < 1/2 leaves the decoding
    victim's outputs as they are, while the same attack moves the raw victim's."""
    env = make_marl_env(SPEAKER, seed=0)
    decoding = MADDPG("MlpPolicy", env, seed=0, policy_kwargs={"one_hot_inputs": CODES})
    raw = MADDPG("MlpPolicy", env, seed=0)
    obs = _observations(batch=64)
    for config in (
        {"name": "random_search", "objective": "action", "radius": 0.45, "agents": ["listener_0"]},
        {"name": "pgd", "objective": "action", "radius": 0.45, "agents": ["listener_0"]},
    ):
        for victim, intact in ((decoding, True), (raw, False)):
            attack = make_perturbation(config, get_agent_layout(env), victim=victim)
            perturbed = attack(obs, th.Generator().manual_seed(0))
            assert float((perturbed - obs).abs().max()) <= 0.45 + 1e-6
            # the attack moves the listener's positions too: put them back, keep what it did to the message
            message_only = obs.clone()
            message_only[:, 1, 8:] = perturbed[:, 1, 8:]
            assert float((message_only - obs).abs().max()) > 0.1  # the message was attacked
            clean, attacked = victim.policy.actor_output(obs), victim.policy.actor_output(message_only)
            assert th.equal(clean, attacked) == intact, (config["name"], intact)


def test_one_hot_inputs_round_trip_through_a_checkpoint(tmp_path):
    env = make_marl_env(SPEAKER, seed=0)
    model = RMARL("MlpPolicy", env, seed=0, policy_kwargs={"one_hot_inputs": CODES})
    model.save(tmp_path / "model")
    loaded = RMARL.load(tmp_path / "model", env=env)
    assert loaded.policy.one_hot_inputs == CODES
    obs = _message_perturbed(_observations(), 0.4)
    assert th.equal(loaded.policy.actor_output(obs), model.policy.actor_output(obs))


@pytest.mark.parametrize(
    "value, message",
    [
        ({"speaker_0": [[0, 1]], "nobody": [[0, 1]]}, "names agent 'nobody', which is not in the team"),
        ({"listener_0": [[9, 10, 11]]}, r"at least two entry indices in \[0, 11\)"),
        ({"listener_0": [[8]]}, "at least two entry indices"),
        ({"listener_0": [[8, 9], [9, 10]]}, r"entries \[9\] stand in two codes"),
        ({"listener_0": [[8, 8]]}, r"entries \[8\] stand in two codes or twice in one"),
        ({"listener_0": [8, 9, 10]}, "each code must list"),
        ([[8, 9, 10]], "must map agent name"),
    ],
)
def test_bad_one_hot_inputs_name_the_culprit(value, message):
    layout = get_agent_layout(make_marl_env(SPEAKER))
    with pytest.raises(ValueError, match=message):
        check_one_hot_inputs(value, layout)


def test_the_registration_declares_the_message_and_refuses_an_unknown_field():
    assert get_registration(SPEAKER).one_hot_inputs() == SPEAKER_CODES
    assert get_registration("simple_spread_v3").one_hot_inputs() == {}
    with pytest.raises(ValueError, match=r"one_hot_fields of 'my_env' must be names of its observation_fields"):
        register_env(
            "my_env",
            get_registration(SPEAKER).factory,
            observation_fields={"a": {"word": (0, 1)}},
            one_hot_fields=["wrd"],
        )


def test_the_zoo_run_key_gives_the_registrations_codes_and_is_a_no_op_without_codes():
    for env_id, expected in ((SPEAKER, SPEAKER_CODES), ("simple_spread_v3", None)):
        run, kwargs = split_run_keys(load_hyperparams("rmarl", env_id, None, "robust_decoded"))
        built = model_kwargs(run, kwargs, make_run_env(env_id, run, 0), env_id)
        assert built["policy_kwargs"].get("one_hot_inputs") == expected
        assert built["opponent"] == {"name": "critic_worst_case", "steps": 5}  # the robust options beside it
    run, kwargs = split_run_keys(load_hyperparams("maddpg", SPEAKER, None, "decoded"))
    built = model_kwargs(run, kwargs, make_run_env(SPEAKER, run, 0), SPEAKER)
    assert built["policy_kwargs"]["one_hot_inputs"] == SPEAKER_CODES
    with pytest.raises(ValueError, match="decode_one_hot must be true or false"):
        model_kwargs({"decode_one_hot": "yes"}, {}, make_run_env(SPEAKER, {}, 0), SPEAKER)
