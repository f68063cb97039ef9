"""Checks shared by the VecEnv tests (test_resume, test_batched_mpe, test_grouped_subproc, the user / SISL / VMAS
env tests): exact equality of what two VecEnvs return, of two trainings, of two models' predictions, a run state
captured mid-episode and restored, the exploration noise of a deterministic action head, and each algorithm family
trained, saved, loaded and attacked on an env."""

import json

import numpy as np
import torch as th
from stable_baselines3.common.noise import NormalActionNoise

from sb3_rmarl import MADDPG, MAPPO, RMARL
from sb3_rmarl.common.state_codec import StateDecoder, StateEncoder
from sb3_rmarl.robustness import evaluate_robustness
from sb3_rmarl.wrappers import make_marl_env
from sb3_rmarl.wrappers.env_state import capture_vec_env_state, restore_vec_env_state


def capture_and_restore(original, make_copy, random_actions, steps=37):
    """Step ``original`` (reset here) ``steps`` random steps (by default mid-episode, after one auto-reset),
    capture its state through JSON as on disk and restore it into ``make_copy()``.

    :return: ``(copy, state, encoder)``; ``state`` and ``encoder.arrays`` restore it again.
    """
    original.reset()
    rng = np.random.default_rng(0)
    for _ in range(steps):
        original.step(random_actions(original, rng))
    encoder = StateEncoder()
    state = json.loads(json.dumps(capture_vec_env_state(original, encoder)))
    copy = make_copy()
    restore_vec_env_state(copy, state, StateDecoder(encoder.arrays, "test"))
    return copy, state, encoder


def assert_identical(a, b, where):
    """Exactly equal: arrays (dtype, shape, values), dicts, lists and tuples item by item, anything else by
    type and value; Monitor's wall-clock ``episode["t"]`` is skipped."""
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, where
        assert np.array_equal(a, b), f"{where}: largest difference {np.max(np.abs(a.astype(float) - b)):.3g}"
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), f"{where}: keys {sorted(a)} != {sorted(b)}"
        for key in a:
            if not (where.endswith("['episode']") and key == "t"):
                assert_identical(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, list | tuple):
        assert type(a) is type(b) and len(a) == len(b), where
        for index, (x, y) in enumerate(zip(a, b)):
            assert_identical(x, y, f"{where}[{index}]")
    else:
        assert type(a) is type(b) and a == b, f"{where}: {a!r} != {b!r}"


def assert_same_training(expected, actual):
    """Two off-policy trainings left the same replay buffer, weights, episode records and counters."""
    buffer_a, buffer_b = expected.replay_buffer, actual.replay_buffer
    assert (buffer_a.pos, buffer_a.full) == (buffer_b.pos, buffer_b.full)
    for name in buffer_a._ARRAYS:
        assert_identical(getattr(buffer_a, name), getattr(buffer_b, name), f"replay buffer {name}")
    weights_a, weights_b = expected.policy.state_dict(), actual.policy.state_dict()
    assert weights_a.keys() == weights_b.keys()
    assert all(np.array_equal(weights_a[k].numpy(), weights_b[k].numpy()) for k in weights_a), "policy weights"
    assert [(e["r"], e["l"]) for e in expected.ep_info_buffer] == [(e["r"], e["l"]) for e in actual.ep_info_buffer]
    assert_identical(list(expected.ep_agent_info_buffer), list(actual.ep_agent_info_buffer), "agent returns")
    assert (expected.num_timesteps, expected._n_updates) == (actual.num_timesteps, actual._n_updates)
    assert_identical(expected._last_obs, actual._last_obs, "_last_obs")


def noise_for(env, std=0.2):
    """Gaussian exploration of the deterministic head, shaped like the joint action (SB3 vectorises it over the
    envs at learn)."""
    shape = env.action_space.shape
    return NormalActionNoise(np.zeros(shape), std * np.ones(shape))


def assert_same_predictions(model, loaded, env):
    """A model and its loaded copy act the same (and validly) on a fresh reset of ``env``."""
    obs = env.reset()
    expected, _ = model.predict(obs, deterministic=True)
    actual, _ = loaded.predict(obs, deterministic=True)
    assert np.array_equal(expected, actual)
    assert env.action_space.contains(actual[0])


# off-policy settings for a few hundred steps of training
FAST_OFF_POLICY = {"learning_starts": 100, "batch_size": 32, "train_freq": 10, "buffer_size": 2_000}


def train_save_load_and_attack(algo, env_id, tmp_path, env_kwargs, **evaluate_kwargs):
    """``algo`` (maddpg, rmarl or mappo) trains 300 steps on ``env_id`` (its weights change), saves and loads (the
    same predictions), and the loaded model is tested clean, under the paper's noise, PGD and (RMARL) its chi*
    twice on the same seeded episodes (the same numbers). Returns attack name -> result."""
    env = make_marl_env(env_id, n_envs=2, seed=0, env_kwargs=env_kwargs)
    if algo == "mappo":
        model = MAPPO("MlpPolicy", env, seed=0, n_steps=50, batch_size=50, n_epochs=2)
    else:
        cls, extra = (RMARL, {"gda_steps": 2, "perturbation_radius": 0.5}) if algo == "rmarl" else (MADDPG, {})
        model = cls("MlpPolicy", env, seed=0, action_noise=noise_for(env), **FAST_OFF_POLICY, **extra)
    before = {key: value.clone() for key, value in model.policy.state_dict().items()}
    model.learn(300)
    assert model.num_timesteps >= 300
    after = model.policy.state_dict()
    assert any(not th.equal(before[key], after[key]) for key in before if after[key].dtype.is_floating_point)
    model.save(tmp_path / "model.zip")
    loaded = type(model).load(tmp_path / "model.zip")
    assert_same_predictions(model, loaded, make_marl_env(env_id, n_envs=2, seed=1, env_kwargs=env_kwargs))
    attacks = {
        "clean": None,
        "noise": {"name": "truncated_normal", "std": 0.5, "low": -1.0, "high": 1.0, "radius": 0.5},
        "pgd": {"name": "pgd", "objective": "critic" if algo != "mappo" else "action", "radius": 0.5},
    }
    if algo == "rmarl":
        attacks["chi*"] = model.get_adversary()
    report = evaluate_robustness(loaded, env_id, attacks, n_episodes=2, env_kwargs=env_kwargs, **evaluate_kwargs)
    results = {result.attack: result for result in report.results}
    assert list(results) == list(attacks) and report.env_id == env_id
    assert all(np.isfinite(result.mean) for result in results.values())
    again = evaluate_robustness(
        loaded, env_id, {"noise": attacks["noise"]}, n_episodes=2, env_kwargs=env_kwargs, **evaluate_kwargs
    )
    assert again.results[0].mean == results["noise"].mean  # the same seeded episodes
    return results
