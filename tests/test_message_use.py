"""Does a victim use speaker_listener's message? The ablation probe, the env's named observation fields, and the
robustness grid's message-use table."""

import numpy as np
import pytest
import torch as th

from sb3_rmarl import MADDPG
from sb3_rmarl.perturbations import ObservationAblation, make_perturbation
from sb3_rmarl.wrappers import PerturbedObservation, get_agent_layout, get_registration, make_marl_env, register_env
from sb3_rmarl.zoo import grid
from sb3_rmarl.zoo.robustness_plan import (
    UNSEEN_ATTACKS,
    MatrixJob,
    MatrixSettings,
    env_probes,
    field_attack_config,
    plan_matrix,
    probe_config,
)
from sb3_rmarl.zoo.robustness_report import (
    matrix_markdown,
)
from sb3_rmarl.zoo.robustness_results import (
    collect_results,
)

LISTENER = "simple_speaker_listener_v4"
SPREAD = "simple_spread_v3"


def test_the_listener_message_is_a_named_field_of_its_registration():
    assert get_registration(LISTENER).fields_named("message") == {"listener_0": [8, 9, 10]}
    assert get_registration(SPREAD).fields_named("message") == {}
    assert env_probes(LISTENER) == ("message-zeroed",) and env_probes(SPREAD) == ()
    # the entries are the speaker's utterance as the listener observes it
    env = make_marl_env(LISTENER, seed=0)
    env.reset()
    action = np.random.default_rng(0).uniform(0, 1, (1, *env.action_space.shape)).astype(np.float32)
    obs, *_ = env.step(action)
    np.testing.assert_allclose(obs[0, 1, 8:11], action[0, 0, :3], rtol=1e-6)


def test_observation_fields_are_checked_at_registration():
    def factory():
        raise AssertionError("never built")

    with pytest.raises(ValueError, match="observation_fields of 'fields_v0' must map agent -> field name"):
        register_env("fields_v0", factory, observation_fields={"a": {"message": []}})
    with pytest.raises(ValueError, match="observation_fields of 'fields_v0' must map agent -> field name"):
        register_env("fields_v0", factory, observation_fields={"a": [1, 2]})


def test_the_ablation_sets_its_entries_and_nothing_else():
    env = make_marl_env(LISTENER, n_envs=3, seed=1)
    layout = get_agent_layout(env)
    ablation = make_perturbation(probe_config(LISTENER, "message-zeroed"), layout)
    assert isinstance(ablation, ObservationAblation)
    assert make_perturbation(ablation.to_config(), layout).to_config() == ablation.to_config()
    obs = th.rand(5, *env.observation_space.shape) + 0.5
    ablated = ablation(obs)
    assert th.all(ablated[:, 1, 8:11] == 0.0)
    untouched = th.ones_like(obs, dtype=th.bool)
    untouched[:, 1, 8:11] = False
    assert th.equal(ablated[untouched], obs[untouched])
    wrapped = PerturbedObservation(env, ablation)
    first = wrapped.reset()
    assert np.all(first[:, 1, 8:11] == 0.0) and np.array_equal(first[:, 0], wrapped.true_observations[:, 0])
    with pytest.raises(ValueError, match=r"ablation entries of 'listener_0' must be indices in \[0, 11\), got \[11\]"):
        ObservationAblation(layout, {"listener_0": [11]})
    with pytest.raises(ValueError, match=r"ablation entries name agent 'nobody', not in the team"):
        ObservationAblation(layout, {"nobody": [0]})
    with pytest.raises(ValueError, match="ablation entries must map agent names to observation indices"):
        ObservationAblation(layout, {})


def test_the_message_attack_moves_the_message_only_and_a_decoded_listener_never_sees_it():
    env = make_marl_env(LISTENER, seed=0)
    layout = get_agent_layout(env)
    observations = []
    for seed in range(16):
        env.seed(seed)
        observations.append(env.reset())
    obs = th.as_tensor(np.concatenate(observations), dtype=th.float32)
    words = th.randint(0, 3, (len(obs),), generator=th.Generator().manual_seed(0))
    obs[:, 1, 8:11] = th.nn.functional.one_hot(words, 3).float()  # what the listener hears in deterministic play
    plain = MADDPG("MlpPolicy", env, seed=0)
    decoded = MADDPG(
        "MlpPolicy", env, seed=0, policy_kwargs={"one_hot_inputs": get_registration(LISTENER).one_hot_inputs()}
    )
    config = field_attack_config(LISTENER, "message-search", 0.25)
    assert config["name"] == "random_search" and config["objective"] == "critic"
    attack = make_perturbation(config, layout, victim=plain)
    assert make_perturbation(attack.to_config(), layout, victim=plain).to_config() == attack.to_config()
    delta = attack(obs, th.Generator().manual_seed(1)) - obs
    untouched = th.ones_like(obs, dtype=th.bool)
    untouched[:, 1, 8:11] = False
    assert th.all(delta[untouched] == 0.0) and delta.abs().max() <= 0.25 + 1e-6
    with th.no_grad():
        moved = plain.policy.actor_output(obs + delta)[:, 1] - plain.policy.actor_output(obs)[:, 1]
        assert moved.abs().max() > 1e-3  # the raw message moves the plain listener
        # below half the word's margin, the decoded listener reads the same word: the message attack is void
        on_decoded = make_perturbation(config, layout, victim=decoded)(obs, th.Generator().manual_seed(1))
        assert th.equal(decoded.policy.actor_output(on_decoded), decoded.policy.actor_output(obs))
    with pytest.raises(ValueError, match=r"perturbation entries name agents \['listener_0'\] that it does not attack"):
        make_perturbation({**config, "agents": ["speaker_0"]}, layout, victim=plain)
    with pytest.raises(ValueError, match=r"perturbation entries of 'listener_0' must be indices in \[0, 11\)"):
        make_perturbation({**config, "entries": {"listener_0": [8, 11]}}, layout, victim=plain)


def test_the_grid_probes_each_training_once_where_the_env_has_a_message():
    jobs = plan_matrix([LISTENER, SPREAD], ["maddpg", "rmarl:robust"], [0, 1], ("deterministic", "sampled"), [0.5, 1.0])
    probes = [job for job in jobs if job.kind == "test" and job.attack == "message-zeroed"]
    assert {job.env_id for job in probes} == {LISTENER}
    # like the clean test: one per training (MADDPG once, the RMARL victim at each radius), seed and mode
    assert sorted({(job.victim, job.radius) for job in probes}) == [
        ("maddpg", 1.0),
        ("rmarl:robust", 0.5),
        ("rmarl:robust", 1.0),
    ]
    assert len(probes) == 3 * 2 * 2
    assert "message-zeroed" not in UNSEEN_ATTACKS  # a probe is in no worst case
    # the attack on the message alone is an attack of each radius, for every victim (MADDPG's too), no training's
    attacked = [job for job in jobs if job.kind == "test" and job.attack == "message-search"]
    assert {job.env_id for job in attacked} == {LISTENER} and len(attacked) == 2 * 2 * 2 * 2
    assert {(job.victim, job.radius) for job in attacked} == {
        (victim, radius) for victim in ("maddpg", "rmarl:robust") for radius in (0.5, 1.0)
    }
    assert "message-search" not in UNSEEN_ATTACKS  # weaker than the search on the whole ball, in no worst case
    probe = MatrixJob("test", LISTENER, "maddpg", 0, "message-zeroed")
    assert probe.key == f"test:{LISTENER}/maddpg_s0@message-zeroed"


def _mean(job):
    """Synthetic results: MADDPG reads the message (zeroing it costs 30), the robust victim at d = 0.5 does not;
    the worst attack leaves MADDPG half the message's value and takes all of the robust victim's at d = 1. The
    attack on the message alone leaves MADDPG and the robust victim at d = 0.5 their message, and takes the
    robust victim's at d = 1 (one point worse than no message)."""
    if job.attack == "clean":
        return -30.0 - job.seed
    if job.attack == "message-zeroed":
        return (-60.0 if job.victim == "maddpg" or job.radius == 1.0 else -30.5) - job.seed
    if job.attack == "message-search":
        return (-61.0 if job.victim != "maddpg" and job.radius == 1.0 else -30.0) - job.seed
    if job.attack == "learned":
        return (-45.0 if job.victim == "maddpg" else -70.0) - job.seed
    return -31.0 - job.seed


def test_the_message_use_table_from_a_synthetic_grid(tmp_path):
    victims = ["maddpg", "rmarl:robust"]
    for job in plan_matrix([LISTENER], victims, [0, 1], radii=[0.5, 1.0]):
        if job.kind == "test":
            grid.write_json(job.result_path(tmp_path), {"job": {}, "mean": _mean(job), "team_means": {}})
    settings = MatrixSettings(output=str(tmp_path), seeds=[0, 1], radii=[0.5, 1.0])
    results = collect_results(tmp_path, [LISTENER], victims, settings, None)
    maddpg = results["0.5"]["deterministic"][LISTENER]["maddpg"]["message_use"]
    assert maddpg["value"]["mean"] == pytest.approx(30.0) and maddpg["uses"] is True
    assert maddpg["left_under_attack"]["mean"] == pytest.approx(15.0) and maddpg["kept_under_attack"] is True
    robust = results["0.5"]["deterministic"][LISTENER]["rmarl:robust"]["message_use"]
    assert robust["value"]["mean"] == pytest.approx(0.5) and robust["uses"] is True  # paired: no spread over seeds
    at_one = results["1"]["deterministic"][LISTENER]["rmarl:robust"]["message_use"]
    assert at_one["value"]["mean"] == pytest.approx(30.0) and at_one["kept_under_attack"] is False
    report = matrix_markdown(results, settings)
    assert f"## {LISTENER}: does each victim use the message?" in report
    assert (
        "| maddpg | 0.5 | -30.5 +- 6.4 | -60.5 +- 6.4 | 30.0 +- 0.0 | yes | -45.5 +- 6.4 (learned attacker) |" in report
    )
    assert (
        "| rmarl:robust | 1 | -30.5 +- 6.4 | -60.5 +- 6.4 | 30.0 +- 0.0 | yes | -70.5 +- 6.4 (learned attacker)"
        in report
    )
    # the message attacked alone (MADDPG holds 30 of it), then the value per seed
    assert "| -45.5 +- 6.4 (learned attacker) | 15.0 +- 0.0 | yes | -30.5 +- 6.4 | 30.0 +- 0.0 | yes | 30.0 30.0 |" in (
        report
    )
    robust_one = next(line for line in report.splitlines() if line.startswith("| rmarl:robust | 1 | -30.5"))
    assert robust_one.endswith("| no | -61.5 +- 6.4 | -1.0 +- 0.0 | no | 30.0 30.0 |")
    assert at_one["kept_under_message_attack"] is False and robust["kept_under_message_attack"] is True
    # along the radius: MADDPG keeps the message's value under its worst attack; at d = 0.5 the robust victim
    # loses it to the worst attack but holds it against the message attack: the rest of the ball does the harm
    assert "| victim | d = 0.5 | d = 1 | uses it at | keeps it at | holds it against the message attack at |" in report
    assert "| maddpg | uses, keeps, holds | uses, keeps, holds | 0.5, 1 | 0.5, 1 | 0.5, 1 |" in report
    assert (
        "| rmarl:robust | uses, loses it under attack, holds | uses, loses it under attack, loses it to the message "
        "attack | 0.5, 1 | none | 0.5 |" in report
    )
    # a probe still running is waiting, never a result
    MatrixJob("test", LISTENER, "maddpg", 1, "message-zeroed").result_path(tmp_path).unlink()
    waiting = collect_results(tmp_path, [LISTENER], victims, settings, None)["1"]["deterministic"][LISTENER]
    assert waiting["maddpg"]["message_use"] == {"waiting": True}
    report = matrix_markdown(collect_results(tmp_path, [LISTENER], victims, settings, None), settings)
    assert "| maddpg | 1 | -30.5 +- 6.4 | waiting | waiting | waiting |" in report
    # MADDPG is trained once: its one probe is waiting at both radii
    assert "| maddpg | waiting | waiting | none | none | none |" in report
    # a victim with no finished test at a radius is not run there: no row, not a row of "waiting"
    for path in tmp_path.glob("tests/*/rmarl-robust_s*@*.json"):  # d = 1 keeps the first grids' names
        path.unlink()
    unrun = collect_results(tmp_path, [LISTENER], victims, settings, None)
    assert unrun["1"]["deterministic"][LISTENER]["rmarl:robust"]["not_run"] is True
    report = matrix_markdown(unrun, settings)
    assert "| rmarl:robust | 0.5 |" in report and "| rmarl:robust | 1 |" not in report
    assert "| rmarl:robust | uses, loses it under attack, holds | - | 0.5 | none | 0.5 |" in report
    # a grid made before the message attack: its cells say "not run", nothing else changes
    for path in tmp_path.glob("tests/*/*@message-search.json"):
        path.unlink()
    report = matrix_markdown(collect_results(tmp_path, [LISTENER], victims, settings, None), settings)
    assert "| no | not run | not run | not run | 0.5 0.5 |" in report  # rmarl:robust at d = 0.5
    assert "| rmarl:robust | uses, loses it under attack | - | 0.5 | none | none |" in report
