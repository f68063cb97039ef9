"""Tests for the joint multi-agent env (sb3_rmarl.wrappers) on the mpe2 scenarios."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor, VecNormalize

from sb3_rmarl.common.layout import AgentLayout
from sb3_rmarl.wrappers import MPE_ENV_IDS, MultiAgentJointEnv, get_agent_layout, make_joint_env, make_marl_env
from sb3_rmarl.wrappers.mpe import RENAMED_IN_MPE2_1_2, scenario_module

# check_env warnings that are expected for this design: the observation is 2-D ([n_agents, max_obs_dim],
# read by the package's own policies), and mpe2's continuous actions live in [0, 1] (SB3 rescales actions
# to the Box bounds, so the "use [-1, 1]" advice is only advice).
EXPECTED_CHECK_ENV_WARNINGS = ("unconventional shape", "symmetric and normalized Box action space")


def raw_parallel_env(env_id: str, continuous_actions: bool, **kwargs):
    return scenario_module(env_id).parallel_env(continuous_actions=continuous_actions, **kwargs)


def random_actions(env: MultiAgentJointEnv, n_steps: int, seed: int) -> list[np.ndarray]:
    env.action_space.seed(seed)
    return [env.action_space.sample() for _ in range(n_steps)]


def test_env_ids_match_mpe2_registry():
    from mpe2.all_modules import mpe_environments

    installed = {key.removeprefix("mpe/") for key in mpe_environments}
    assert {env_id if env_id in installed else RENAMED_IN_MPE2_1_2[env_id] for env_id in MPE_ENV_IDS} == installed


@pytest.mark.parametrize("continuous_actions", [True, False], ids=["continuous", "discrete"])
@pytest.mark.parametrize("env_id", MPE_ENV_IDS)
def test_all_scenarios_pass_check_env(env_id, continuous_actions):
    env = make_joint_env(env_id, continuous_actions=continuous_actions)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    unexpected = [str(w.message) for w in caught if not any(e in str(w.message) for e in EXPECTED_CHECK_ENV_WARNINGS)]
    assert unexpected == []

    raw = raw_parallel_env(env_id, continuous_actions)
    layout = env.agent_layout
    assert layout.names == tuple(raw.possible_agents)
    assert layout.obs_dims == tuple(raw.observation_space(a).shape[0] for a in raw.possible_agents)
    assert layout.continuous_actions is continuous_actions
    assert env.observation_space.shape == (layout.n_agents, layout.max_obs_dim)
    if continuous_actions:
        assert layout.act_dims == tuple(raw.action_space(a).shape[0] for a in raw.possible_agents)
        assert env.action_space.shape == (layout.n_agents, layout.max_act_dim)
        assert np.all(env.action_space.low == 0.0) and np.all(env.action_space.high == 1.0)
    else:
        assert layout.act_dims == tuple(raw.action_space(a).n for a in raw.possible_agents)
        assert isinstance(env.action_space, gym.spaces.MultiDiscrete)
        assert env.action_space.nvec.tolist() == list(layout.act_dims)
    env.close()


def test_speaker_listener_layout_and_zero_padding():
    env = make_joint_env("simple_speaker_listener_v4")
    assert env.agent_layout == AgentLayout(
        names=("speaker_0", "listener_0"), obs_dims=(3, 11), act_dims=(3, 5), continuous_actions=True
    )
    assert env.observation_space.shape == (2, 11) and env.action_space.shape == (2, 5)
    assert make_joint_env("simple_speaker_listener_v4", continuous_actions=False).action_space.nvec.tolist() == [3, 5]

    raw = raw_parallel_env("simple_speaker_listener_v4", True)
    obs, _ = env.reset(seed=7)
    raw_obs, _ = raw.reset(seed=7)
    for t, action in enumerate(random_actions(env, 10, seed=1)):
        assert obs.dtype == np.float32
        np.testing.assert_array_equal(obs[0, :3], raw_obs["speaker_0"])
        np.testing.assert_array_equal(obs[0, 3:], np.zeros(8, dtype=np.float32), err_msg=f"padding at step {t}")
        np.testing.assert_array_equal(obs[1], raw_obs["listener_0"])
        obs, *_ = env.step(action)
        raw_obs, *_ = raw.step({"speaker_0": action[0, :3], "listener_0": action[1]})


@pytest.mark.parametrize(
    "env_id, continuous_actions",
    [("simple_tag_v3", True), ("simple_speaker_listener_v4", True), ("simple_world_comm_v3", False)],
)
def test_team_reward_matches_raw_mpe2(env_id, continuous_actions):
    env = make_joint_env(env_id, continuous_actions=continuous_actions)
    raw = raw_parallel_env(env_id, continuous_actions)
    names, act_dims = env.agent_layout.names, env.agent_layout.act_dims
    obs, _ = env.reset(seed=11)
    raw_obs, _ = raw.reset(seed=11)
    team_rewards = []
    for action in random_actions(env, 25, seed=2):
        if continuous_actions:
            raw_actions = {name: action[i, : act_dims[i]] for i, name in enumerate(names)}
        else:
            raw_actions = {name: int(action[i]) for i, name in enumerate(names)}
        obs, reward, terminated, truncated, info = env.step(action)
        raw_obs, raw_rewards, *_ = raw.step(raw_actions)

        assert isinstance(reward, float)
        assert info["agent_rewards"].dtype == np.float32 and info["agent_rewards"].shape == (len(names),)
        np.testing.assert_allclose(info["agent_rewards"], [raw_rewards[n] for n in names], rtol=1e-6)
        assert reward == pytest.approx(sum(raw_rewards.values()), rel=1e-9, abs=1e-9)
        assert reward == pytest.approx(float(info["agent_rewards"].sum()), rel=1e-5, abs=1e-5)
        for i, name in enumerate(names):
            np.testing.assert_array_equal(obs[i, : len(raw_obs[name])], raw_obs[name])
        team_rewards.append(reward)
    assert truncated and not terminated
    assert np.std(team_rewards) > 0  # the comparison saw real, changing rewards


def test_single_env_truncates_at_max_cycles():
    env = make_joint_env("simple_spread_v3")
    env.reset(seed=0)
    for t in range(1, 26):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        assert truncated == (t == 25)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.action_space.sample())

    short = make_joint_env("simple_spread_v3", env_kwargs={"max_cycles": 7})
    short.reset(seed=0)
    assert [short.step(short.action_space.sample())[3] for _ in range(7)] == [False] * 6 + [True]


def test_vec_env_auto_reset_gives_terminal_observation_and_episode_info():
    vec_env = make_marl_env("simple_adversary_v3", n_envs=2, seed=0)
    layout = get_agent_layout(vec_env)
    obs = vec_env.reset()
    assert obs.shape == (2, layout.n_agents, layout.max_obs_dim)
    returns = np.zeros(2)
    for t in range(1, 26):
        previous_obs = obs
        obs, rewards, dones, infos = vec_env.step(np.stack([vec_env.action_space.sample() for _ in range(2)]))
        returns += rewards
        assert dones.tolist() == [t == 25] * 2
    for k, info in enumerate(infos):
        terminal = info["terminal_observation"]
        assert terminal.shape == (layout.n_agents, layout.max_obs_dim)
        assert info["TimeLimit.truncated"] is True
        assert not np.array_equal(terminal, obs[k])  # obs is already the first one of the next episode
        assert not np.array_equal(terminal, previous_obs[k])
        assert info["episode"]["l"] == 25
        assert info["episode"]["r"] == pytest.approx(returns[k], abs=1e-4)


def test_same_seed_same_trajectory_different_seed_different():
    def rollout(seed: int, n_envs: int = 2, vec_env_cls=None) -> tuple[np.ndarray, np.ndarray]:
        vec_env = make_marl_env("simple_tag_v3", n_envs=n_envs, seed=seed, vec_env_cls=vec_env_cls)
        # same actions in every rollout, from an RNG of their own (DummyVecEnv's action_space is env 0's,
        # which the env reseeds at reset)
        actions = np.random.default_rng(123).uniform(size=(30, n_envs, *vec_env.action_space.shape))
        observations, rewards = [vec_env.reset()], []
        for action in actions:  # runs past the auto-reset at step 25
            obs, reward, _, _ = vec_env.step(action.astype(np.float32))
            observations.append(obs)
            rewards.append(reward)
        vec_env.close()
        return np.stack(observations), np.stack(rewards)

    obs_a, rew_a = rollout(5)
    obs_b, rew_b = rollout(5)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    assert not np.array_equal(obs_a[:, 0], obs_a[:, 1])  # env k is seeded with seed + k ...
    np.testing.assert_array_equal(rollout(6, n_envs=1)[0][0, 0], obs_a[0, 1])  # ... so env 1 of seed 5 = seed 6
    obs_c, rew_c = rollout(99)
    assert not np.array_equal(obs_a[0], obs_c[0])
    assert not np.array_equal(rew_a, rew_c)
    obs_sub, rew_sub = rollout(5, vec_env_cls=SubprocVecEnv)
    np.testing.assert_array_equal(obs_sub, obs_a)
    # DummyVecEnv keeps rewards in a float32 buffer, SubprocVecEnv passes the env's float on
    np.testing.assert_array_equal(rew_sub.astype(np.float32), rew_a)


def test_reset_seed_also_seeds_action_space():
    env_a, env_b = make_joint_env("simple_push_v3"), make_joint_env("simple_push_v3")
    env_a.reset(seed=3)
    env_b.reset(seed=3)
    np.testing.assert_array_equal(env_a.action_space.sample(), env_b.action_space.sample())


def test_errors_name_the_culprit():
    with pytest.raises(ValueError, match=r"unknown env id 'simple_foo_v9'.*simple_spread_v3"):
        make_marl_env("simple_foo_v9")
    assert get_agent_layout(make_marl_env("mpe/simple_spread_v3")).n_agents == 3
    with pytest.raises(ValueError, match=r"unknown env_kwargs \['bogus'\] for simple_spread_v3.*local_ratio"):
        make_marl_env("simple_spread_v3", env_kwargs={"bogus": 1})
    with pytest.raises(ValueError, match=r"unknown env_kwargs \['local_ratio'\] for simple_tag_v3.*num_good"):
        make_joint_env("simple_tag_v3", env_kwargs={"local_ratio": 0.5})
    with pytest.raises(ValueError, match="continuous_actions"):
        make_marl_env("simple_spread_v3", continuous_actions=True, env_kwargs={"continuous_actions": False})
    assert make_joint_env("simple_v3", env_kwargs={"continuous_actions": True}).agent_layout.continuous_actions

    env = make_joint_env("simple_speaker_listener_v4")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action has shape \(5,\).*\(2, 5\)"):
        env.step(np.zeros(5, dtype=np.float32))
    bad = np.zeros((2, 5), dtype=np.float32)
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"NaN/inf.*listener_0"):
        env.step(bad)

    discrete = make_joint_env("simple_speaker_listener_v4", continuous_actions=False)
    discrete.reset(seed=0)
    with pytest.raises(ValueError, match=r"out of range for agents \['speaker_0'\]"):
        discrete.step(np.array([3, 4]))  # the speaker has 3 choices, the listener 5
    with warnings.catch_warnings():  # a whole number too large for int64: refused before any cast warns
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=r"out of range for agents \['listener_0'\]"):
            discrete.step(np.array([0.0, 1e30]))
    with pytest.raises(ValueError, match=r"action has shape \(2, 5\).*\(2,\)"):
        discrete.step(np.zeros((2, 5)))
    with pytest.raises(ValueError, match="whole numbers"):
        discrete.step(np.array([0.5, 1.0]))


def test_get_agent_layout_through_wrappers():
    vec_env = make_marl_env("simple_crypto_v3", n_envs=2, seed=0)
    layout = get_agent_layout(vec_env)
    assert layout == make_joint_env("simple_crypto_v3").agent_layout
    assert layout.names == ("eve_0", "bob_0", "alice_0") and layout.obs_dims == (4, 8, 8)
    assert get_agent_layout(VecNormalize(vec_env)) == layout
    assert get_agent_layout(VecMonitor(make_marl_env("simple_crypto_v3", monitor=False))) == layout
    assert get_agent_layout(Monitor(make_joint_env("simple_crypto_v3"))) == layout

    with pytest.raises(ValueError, match="CartPoleEnv carries no agent layout.*make_marl_env"):
        get_agent_layout(gym.make("CartPole-v1").unwrapped)
    with pytest.raises(ValueError, match="no agent layout"):
        get_agent_layout(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="DummyVecEnv carries no agent layout"):
        get_agent_layout(DummyVecEnv([lambda: gym.make("CartPole-v1")]))


def test_discrete_mode_accepts_multidiscrete_actions():
    env = make_joint_env("simple_spread_v3", continuous_actions=False)
    assert env.action_space.contains(np.array([0, 1, 4]))
    env.reset(seed=4)
    for action in ([2, 2, 2], np.array([3, 0, 1], dtype=np.int64), env.action_space.sample()):
        obs, reward, *_ = env.step(action)
        assert obs.shape == (3, 18) and np.isfinite(reward)
    # the choices act: simple_spread observations start with the agent's own velocity (vx, vy), and
    # choice 2 is "move right", 0 "no-op", 1 "move left"
    env.reset(seed=4)
    obs, *_ = env.step(np.array([2, 0, 1]))
    assert obs[0, 0] > 0 and obs[1, 0] == 0 and obs[2, 0] < 0


def test_padded_action_entries_are_ignored():
    layout = make_joint_env("simple_speaker_listener_v4").agent_layout
    padding = layout.act_mask() == 0
    assert padding.sum() == 2  # the speaker's two missing entries

    def rollout(fill: float) -> tuple[list[np.ndarray], list[float]]:
        env = make_joint_env("simple_speaker_listener_v4")
        observations, rewards = [env.reset(seed=8)[0]], []
        for action in random_actions(env, 25, seed=9):
            action[padding] = fill
            obs, reward, *_ = env.step(action)
            observations.append(obs)
            rewards.append(reward)
        return observations, rewards

    obs_zero, rew_zero = rollout(0.0)
    for garbage in (1e6, -3.0, np.nan):
        obs_garbage, rew_garbage = rollout(garbage)
        np.testing.assert_array_equal(np.stack(obs_garbage), np.stack(obs_zero))
        assert rew_garbage == rew_zero


def test_render_rgb_array_is_headless():
    env = make_joint_env("simple_spread_v3", env_kwargs={"render_mode": "rgb_array"})
    assert env.render_mode == "rgb_array" and "rgb_array" in env.metadata["render_modes"]
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (700, 700, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()
