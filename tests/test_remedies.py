"""RMARL's options against co-adaptation to its own adversary (sb3_rmarl.rmarl.remedies)."""

import dataclasses

import numpy as np
import pytest
import torch as th

from sb3_rmarl import RMARL
from sb3_rmarl.rmarl import rmarl as rmarl_module
from sb3_rmarl.rmarl.fused_gda import FusedGDAStep
from sb3_rmarl.rmarl.remedies import (
    AdversaryPopulation,
    RobustnessOptions,
    critic_worst_case_direction,
    smoothness_delta,
    smoothness_penalty,
)
from sb3_rmarl.training.resume import load_run_state, save_run_state
from sb3_rmarl.wrappers import make_marl_env

TINY = {
    "learning_starts": 100,
    "batch_size": 32,
    "train_freq": 25,
    "buffer_size": 5000,
    "gda_steps": 3,
    "policy_kwargs": {"net_arch": [16]},
    "adversary_net_arch": [16],
}


def make_model(env_id="simple_spread_v3", **options):
    return RMARL("MlpPolicy", make_marl_env(env_id, seed=0), seed=0, **TINY, **options)


def input_mask(model):
    """``[1, n_agents, max_obs_dim]``: 1 on real observation entries, 0 on padding."""
    return model.policy.actor.input_mask.transpose(0, 1)


def observations(model, n=256):
    return th.randn(n, model.layout.n_agents, model.layout.max_obs_dim) * th.as_tensor(model.layout.obs_mask())


def test_with_every_option_off_the_perturbation_is_the_papers():
    model = make_model()
    obs = observations(model)
    model.policy.set_training_mode(True)
    expected = obs + th.tanh(model.adversary(obs.transpose(0, 1)).transpose(0, 1)) * input_mask(model)
    assert th.equal(model.policy.perturb(obs), expected)
    assert not model.robustness_options.active and model._fused_gda_step() is not None


def test_clean_observations_are_shown_with_their_probability_during_training_only():
    model = make_model(clean_observation_prob=0.3)
    obs = observations(model, 20_000)
    model.policy.set_training_mode(True)
    changed = (model.policy.perturb(obs) != obs).flatten(1).any(dim=1).float().mean()
    assert 0.67 < float(changed) < 0.73
    model.policy.set_training_mode(False)  # rollouts and tests: the adversary's perturbation, every sample
    assert bool((model.policy.perturb(obs) != obs).flatten(1).any(dim=1).all())


def test_always_clean_training_leaves_the_adversary_without_gradient():
    model = make_model(clean_observation_prob=1.0)
    adversary_before = [p.detach().clone() for p in model.adversary.parameters()]
    actor_before = [p.detach().clone() for p in model.actor.parameters()]
    model.learn(400)
    assert model._n_updates > 0
    assert all(th.equal(a, b) for a, b in zip(adversary_before, model.adversary.parameters()))
    assert not all(th.equal(a, b) for a, b in zip(actor_before, model.actor.parameters()))


def test_random_radius_scales_each_sample_inside_the_ball():
    model = make_model(random_radius=True, perturbation_radius=0.5)
    obs = observations(model, 4000)
    model.policy.set_training_mode(True)
    with th.no_grad():
        size = (model.policy.perturb(obs) - obs).abs().flatten(1).amax(dim=1)
    assert float(size.max()) <= 0.5 + 1e-6
    # sizes spread over [0, d] instead of sitting near d: quartiles of u * max|tanh(P(o))|
    assert float(size.quantile(0.25)) < 0.2 and float(size.quantile(0.75)) > 0.2


def test_population_keeps_snapshots_in_a_ring_and_draws_uniformly():
    model = make_model()
    population = AdversaryPopulation(model.adversary, size=2)
    assert population.draw() is None  # empty: only the current adversary
    states = []
    for value in (0.1, 0.2, 0.3):
        with th.no_grad():
            for parameter in model.adversary.parameters():
                parameter.fill_(value)
        population.add(model.adversary)
        states.append(value)
    assert int(population.filled) == 2 and int(population.next_slot) == 1
    # slot 0 was overwritten by the third snapshot, slot 1 holds the second
    assert all(bool((p == 0.3).all()) for p in population.snapshots[0].parameters())
    assert all(bool((p == 0.2).all()) for p in population.snapshots[1].parameters())
    th.manual_seed(0)
    draws = [population.draw() for _ in range(3000)]
    counts = [sum(d is None for d in draws), sum(d is population.snapshots[0] for d in draws)]
    assert all(900 < count < 1100 for count in counts)
    assert not any(p.requires_grad for p in population.snapshots.parameters())


def test_the_actors_face_the_drawn_snapshot_and_the_snapshots_stay_frozen():
    model = make_model(adversary_population=3, adversary_snapshot_interval=2)
    model.learn(600)  # 20 updates: 10 snapshots taken, the 3 newest kept
    population = model.policy.adversary_population
    assert int(population.filled) == 3
    snapshot = population.snapshots[0]
    obs = observations(model)
    model.policy.set_training_mode(False)
    expected = obs + th.tanh(snapshot(obs.transpose(0, 1)).transpose(0, 1)) * input_mask(model)
    assert th.equal(model.policy.perturb(obs, network=snapshot), expected)
    frozen = [p.detach().clone() for p in population.snapshots.parameters()]
    batch = model.replay_buffer.sample(32)
    model._alternating_gda_step(batch, model._gda_context(batch), opponent=snapshot)
    assert all(th.equal(a, b) for a, b in zip(frozen, population.snapshots.parameters()))


def test_smoothness_worst_case_stays_in_the_ball_and_beats_a_random_one():
    model = make_model("simple_speaker_listener_v4")  # padded observations (speaker 3, listener 11)
    obs = observations(model, 512)
    th.manual_seed(1)
    delta = smoothness_delta(model.policy, obs, radius=0.5, steps=5)
    assert float(delta.abs().max()) <= 0.5 + 1e-6
    assert bool((delta * (1 - input_mask(model)) == 0).all())  # padding untouched
    random_delta = (th.rand_like(obs) * 2 - 1) * 0.5 * input_mask(model)
    with th.no_grad():
        worst, random = (
            smoothness_penalty(model.policy, obs, delta),
            smoothness_penalty(model.policy, obs, random_delta),
        )
    assert bool((worst > random).all())
    assert all(p.grad is None for p in model.actor.parameters())  # finding it touched no gradient


def test_a_candidate_worst_case_is_kept_where_it_changes_the_action_more():
    model = make_model("simple_speaker_listener_v4")
    policy, obs = model.policy, observations(model, 512)
    # a stronger search on the even samples, no shift at all on the odd ones: a mix of winners
    candidate = smoothness_delta(policy, obs, 1.0, steps=5)
    candidate[1::2] = 0
    th.manual_seed(2)
    searched = smoothness_delta(policy, obs, 1.0, steps=1)
    th.manual_seed(2)
    combined = smoothness_delta(policy, obs, 1.0, steps=1, candidate=candidate)

    def change(delta):  # [batch, n_agents]
        with th.no_grad():
            reference = policy.action_probabilities(policy.actor_output(obs))
            return (policy.action_probabilities(policy.actor_output(obs + delta)) - reference).pow(2).sum(dim=-1)

    assert th.equal(change(combined), th.maximum(change(searched), change(candidate)))
    from_candidate = change(candidate) > change(searched)
    assert 0 < int(from_candidate.sum()) < from_candidate.numel() and not bool(from_candidate[1::2].any())
    assert th.equal(combined[from_candidate], candidate[from_candidate])
    assert th.equal(combined[~from_candidate], searched[~from_candidate])


@pytest.mark.parametrize("with_candidate", [True, False], ids=["adversary candidate", "search only"])
def test_the_adversary_perturbation_is_the_smoothness_candidate(monkeypatch, with_candidate):
    model = make_model(smoothness_coef=0.1, smoothness_adversary_candidate=with_candidate, clean_observation_prob=0.5)
    candidates = []

    def recording_delta(policy, obs, radius, steps, candidate=None):
        # called once per update, before its GDA steps: the adversary is the one the update starts from
        with th.no_grad():
            rho = policy.perturb_along(obs, th.tanh(policy.adversary(obs.transpose(0, 1)).transpose(0, 1)))
        candidates.append((candidate, rho - obs))
        return smoothness_delta(policy, obs, radius, steps, candidate)

    monkeypatch.setattr(rmarl_module, "smoothness_delta", recording_delta)
    model.learn(150)  # two updates after learning_starts
    assert len(candidates) == 2
    for candidate, adversary_shift in candidates:
        if with_candidate:  # the adversary's own perturbation, none of the training options (clean samples)
            assert th.equal(candidate, adversary_shift) and bool((candidate != 0).any(dim=-1).all())
        else:
            assert candidate is None


def test_the_smoothness_term_trains_the_actors_only():
    model = make_model(smoothness_coef=1.0)
    obs = observations(model, 64)
    penalty = smoothness_penalty(model.policy, obs, smoothness_delta(model.policy, obs, 1.0, 3)).sum()
    actor_grads = th.autograd.grad(penalty, list(model.actor.parameters()), allow_unused=True)
    adversary_grads = th.autograd.grad(penalty, list(model.adversary.parameters()), allow_unused=True)
    assert any(grad is not None and bool(grad.abs().sum() > 0) for grad in actor_grads)
    assert all(grad is None for grad in adversary_grads)


def own_critic_values(model, obs, context, direction):
    """Mean over the batch of each agent's own critic at ``o + d * direction``: ``[n_agents]``."""
    actions = model.policy.to_actions(model.policy.actor_output(model.policy.perturb_along(obs, direction)))
    return model.policy.q_values_with_own_actions(context, actions).mean(dim=1)


def test_the_critic_worst_case_stays_in_the_ball_and_lowers_every_agents_value():
    model = make_model("simple_speaker_listener_v4")  # padded observations (speaker 3, listener 11)
    obs = observations(model, 512)
    buffer_actions = th.rand(512, model.layout.n_agents, model.layout.max_act_dim)
    context = model.policy.own_action_context(obs, buffer_actions)
    th.manual_seed(1)
    direction = critic_worst_case_direction(model.policy, obs, context, steps=5)
    assert float(direction.abs().max()) <= 1.0
    assert bool((direction * (1 - input_mask(model)) == 0).all())  # padding untouched
    random_direction = (th.rand_like(obs) * 2 - 1) * input_mask(model)
    with th.no_grad():
        worst = own_critic_values(model, obs, context, direction)
        random = own_critic_values(model, obs, context, random_direction)
        clean = own_critic_values(model, obs, context, th.zeros_like(obs))
    assert bool((worst < random).all()) and bool((worst < clean).all())
    assert all(p.grad is None for p in model.policy.parameters())  # finding it touched no gradient


def record_calls(monkeypatch, owner, name, log, pick):
    """Wrap ``owner.name`` so that each call appends ``pick(result, kwargs)`` to ``log``."""
    function = getattr(owner, name)

    def recorded(*args, **kwargs):
        result = function(*args, **kwargs)
        log.append(pick(result, kwargs))
        return result

    monkeypatch.setattr(owner, name, recorded)


@pytest.mark.parametrize("gda_backend", ["autograd", "fused"])
def test_worst_case_training_shows_the_actors_the_worst_case_and_trains_the_adversary_on_its_own(
    monkeypatch, gda_backend
):
    model = make_model(worst_case_steps=2, gda_backend=gda_backend)
    model.learn(150)  # fills the buffer past learning_starts
    worst_cases, directions = [], []
    # where each backend finds the worst case, and the call that perturbs the actor's input in each half-step
    if gda_backend == "autograd":
        finder, perturber, direction_key = (
            (rmarl_module, "critic_worst_case_direction"),
            (model, "_gda_forward"),
            "actor_direction",
        )
    else:
        finder, perturber, direction_key = (
            (FusedGDAStep, "worst_case_direction"),
            (FusedGDAStep, "step"),
            "fixed_direction",
        )
    record_calls(monkeypatch, *finder, worst_cases, lambda result, kwargs: result)
    record_calls(monkeypatch, *perturber, directions, lambda result, kwargs: kwargs.get(direction_key))
    actor, adversary = ([p.detach().clone() for p in module.parameters()] for module in (model.actor, model.adversary))
    model.train(gradient_steps=1, batch_size=32)
    assert (model._fused_gda_step() is not None) == (gda_backend == "fused")
    assert len(worst_cases) == 1  # once per update
    # each GDA step: the actor on the worst case, then the adversary on its own perturbation
    assert len(directions) == 2 * model.gda_steps
    assert all(direction is worst_cases[0] for direction in directions[0::2])
    assert all(direction is None for direction in directions[1::2])
    assert not all(th.equal(a, b) for a, b in zip(actor, model.actor.parameters()))
    assert not all(th.equal(a, b) for a, b in zip(adversary, model.adversary.parameters()))


@pytest.mark.parametrize("clean", [False, True])
def test_clean_rollouts_and_targets_take_the_adversary_out_of_the_critics_data_only(clean):
    model = make_model(clean_rollouts_and_targets=clean, worst_case_steps=2)
    model.learn(150)
    model.policy.set_training_mode(False)  # as during collection and the target computation
    next_obs = observations(model)
    th.manual_seed(1)
    target_actions = model._target_actions(next_obs)
    th.manual_seed(1)
    on_true_next_obs = model.policy.to_actions(model.policy.actor_output(next_obs, target=True))
    assert th.equal(target_actions, on_true_next_obs) == clean
    th.manual_seed(2)
    _, rollout_actions = model._sample_action(learning_starts=0)
    th.manual_seed(2)
    last_obs = th.as_tensor(model._last_obs, dtype=th.float32)
    with th.no_grad():
        on_true_obs = model.policy.to_actions(model.policy.actor_output(last_obs)).numpy()
    assert np.array_equal(rollout_actions, on_true_obs) == clean
    # the GDA steps still perturb: the adversary goes on training against the actors
    adversary = [p.detach().clone() for p in model.adversary.parameters()]
    model.train(gradient_steps=1, batch_size=32)
    assert not all(th.equal(a, b) for a, b in zip(adversary, model.adversary.parameters()))


ALL_OPTIONS = {
    "clean_observation_prob": 0.3,
    "random_radius": True,
    "adversary_population": 2,
    "adversary_snapshot_interval": 2,
    "smoothness_coef": 0.5,
    "adversary_noise_std": 0.5,
}


# the options the population excludes, with the rest
WORST_CASE_OPTIONS = {**ALL_OPTIONS, "adversary_population": 0, "worst_case_steps": 2}
CLEAN_CRITIC_OPTIONS = {**WORST_CASE_OPTIONS, "clean_rollouts_and_targets": True}


@pytest.mark.parametrize(
    ("options", "backend"),
    [
        (ALL_OPTIONS, "fused"),
        (CLEAN_CRITIC_OPTIONS, "fused"),
        (ALL_OPTIONS, "autograd"),
        (WORST_CASE_OPTIONS, "autograd"),
    ],
    ids=["population", "worst_case, clean critic", "population, autograd", "worst_case, autograd"],
)
def test_a_run_with_every_option_resumes_bit_identically(tmp_path, options, backend):
    options = {**options, "gda_backend": backend}
    uninterrupted = make_model(**options)
    assert (uninterrupted._fused_gda_step() is not None) == (backend == "fused")
    uninterrupted.learn(500)
    stopped = make_model(**options)
    stopped.learn(250)
    save_run_state(stopped, tmp_path / "run_state")
    resumed = load_run_state(tmp_path / "run_state", env=make_marl_env("simple_spread_v3"))
    resumed.learn(250, reset_num_timesteps=False)
    expected, got = uninterrupted.policy.state_dict(), resumed.policy.state_dict()
    if options["adversary_population"]:
        assert int(got["adversary_population.filled"]) == 2
    assert expected.keys() == got.keys() and all(th.equal(expected[key], got[key]) for key in expected)


def test_every_option_survives_save_and_load(tmp_path):
    model = make_model(**ALL_OPTIONS)
    model.learn(300)
    model.save(tmp_path / "model.zip")
    loaded = RMARL.load(tmp_path / "model.zip")
    assert loaded.robustness_options == model.robustness_options
    assert loaded.policy.adversary_population is not None
    saved, restored = model.policy.state_dict(), loaded.policy.state_dict()
    assert all(th.equal(saved[key], restored[key]) for key in saved)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"clean_observation_prob": 1.5}, "clean_observation_prob must be a probability in"),
        ({"random_radius": "yes"}, "random_radius must be True or False"),
        ({"clean_rollouts_and_targets": 1}, "clean_rollouts_and_targets must be True or False"),
        ({"adversary_population": -1}, "adversary_population must be an integer >= 0"),
        ({"adversary_snapshot_interval": 0}, "adversary_snapshot_interval must be an integer >= 1"),
        ({"smoothness_coef": -0.1}, "smoothness_coef must be a number >= 0"),
        ({"smoothness_steps": 0}, "smoothness_steps must be an integer >= 1"),
        ({"worst_case_steps": -1}, "worst_case_steps must be an integer >= 0"),
        ({"smoothness_coef": 0.1, "smoothness_adversary_candidate": 1}, "smoothness_adversary_candidate must be"),
        ({"smoothness_adversary_candidate": True}, "smoothness_adversary_candidate needs the smoothness term"),
        ({"worst_case_steps": 5, "adversary_population": 3}, "adversary_population and worst_case_steps both"),
    ],
)
def test_bad_options_fail_in_one_line(options, message):
    with pytest.raises(ValueError, match=message):
        RMARL("MlpPolicy", make_marl_env("simple_spread_v3"), **options)


def test_the_recommended_configuration_is_one_named_option_set_in_python_and_yaml():
    from sb3_rmarl.rmarl import RECOMMENDED_OPTIONS
    from sb3_rmarl.zoo.config import load_hyperparams

    robust = load_hyperparams("rmarl", "simple_spread_v3", variant="robust")
    assert robust == load_hyperparams("rmarl", "simple_spread_v3", variant="worst_case_clean_critic")
    assert {key: robust[key] for key in RECOMMENDED_OPTIONS} == RECOMMENDED_OPTIONS
    model = make_model(**RECOMMENDED_OPTIONS)
    assert model.robustness_options.worst_case_steps == 5 and model.robustness_options.clean_rollouts_and_targets
    assert model._fused_gda_step() is not None


def test_every_option_has_a_yaml_variant():
    from sb3_rmarl.zoo.config import load_hyperparams

    # the variant's options against co-adaptation (an option may need another, e.g. the smoothness weight)
    robustness_keys = {field.name for field in dataclasses.fields(RobustnessOptions)}

    variants = {
        "clean_mix": "clean_observation_prob",
        "random_radius": "random_radius",
        "league": "adversary_population",
        "smooth": "smoothness_coef",
        "smooth_light": "smoothness_coef",
        "smooth_strong": "smoothness_coef",
        "smooth_consistent": "smoothness_adversary_candidate",
        "smooth_clean": "smoothness_coef",
        "stochastic": "adversary_noise_std",
        "worst_case_half_clean": "worst_case_steps",
        "worst_case_quarter_clean": "worst_case_steps",
        "worst_case_mostly_clean": "worst_case_steps",
        "worst_case_half_radius": "worst_case_steps",
        "worst_case_clean_critic": "clean_rollouts_and_targets",
    }
    for variant, option in variants.items():
        hyperparams = load_hyperparams("rmarl", "simple_spread_v3", variant=variant)
        assert hyperparams[option] not in (None, 0, 0.0, False), variant
        make_model(**{key: value for key, value in hyperparams.items() if key in robustness_keys | {option}})
    assert np.isclose(load_hyperparams("rmarl", "simple_spread_v3")["perturbation_radius"], 1.0)
    half = load_hyperparams("rmarl", "simple_spread_v3", variant="worst_case_half_radius")
    assert (
        np.isclose(half["perturbation_radius"], 0.5) and make_model(perturbation_radius=0.5).perturbation_radius == 0.5
    )
