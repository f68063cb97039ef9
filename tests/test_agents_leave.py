"""Agents that end before the others: zero rows and an alive flag in the joint env, per-agent terminations in the
buffers, departed agents masked out of every loss and of GAE, truncation bootstrapped, termination not; and the
one-line errors of envs whose agents end apart without ``agents_leave`` or whose spaces and shapes drift."""

import numpy as np
import pytest
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from pettingzoo import ParallelEnv

from sb3_rmarl import M3DDPG, MADDPG, MAPPO, RMARL
from sb3_rmarl.common.buffers import MultiAgentReplayBuffer, agent_mean
from sb3_rmarl.mappo.buffer import MultiAgentRolloutBuffer
from sb3_rmarl.rmarl import recommended_options
from sb3_rmarl.training.resume import load_run_state, save_run_state
from sb3_rmarl.wrappers import MultiAgentJointEnv, get_agent_layout, make_marl_env, register_env

# agent -> (the step at which it ends, how); "c" never ends early: it is truncated at the time limit
ENDS = {"a": (2, "terminated"), "b": (3, "truncated")}
HORIZON = 5


class Relay(ParallelEnv):
    """Three agents of different sizes; "a" terminates after 2 steps, "b" is truncated after 3, "c" lasts 5.
    Each agent's reward is its action's first entry; observations count the steps. An action for an agent that
    has left is an error, as it is in PettingZoo's own envs."""

    metadata = {"name": "relay_v0"}

    def __init__(self, ends=None, obs_dim_c=3):
        self.possible_agents = ["a", "b", "c"]
        self.ends = ENDS if ends is None else ends
        self._obs = {"a": spaces.Box(-9, 9, (2,)), "b": spaces.Box(-9, 9, (1,)), "c": spaces.Box(-9, 9, (obs_dim_c,))}
        self._act = {name: spaces.Box(-1, 1, (1,)) for name in self.possible_agents}
        self.received = []

    def observation_space(self, agent):
        return self._obs[agent]

    def action_space(self, agent):
        return self._act[agent]

    def _observe(self):
        return {name: np.full(self._obs[name].shape, self.t + 1, dtype=np.float32) for name in self.agents}

    def reset(self, seed=None, options=None):
        self.agents, self.t = list(self.possible_agents), 0
        return self._observe(), {name: {} for name in self.agents}

    def step(self, actions):
        if set(actions) != set(self.agents):
            raise RuntimeError(f"actions for {sorted(actions)}, agents in the episode {self.agents}")
        self.received.append(sorted(actions))
        self.t += 1
        rewards = {name: float(actions[name][0]) for name in self.agents}
        terminations = {name: self.ends.get(name, (None,))[:2] == (self.t, "terminated") for name in self.agents}
        truncations = {
            name: self.ends.get(name, (None,))[:2] == (self.t, "truncated") or self.t == HORIZON for name in self.agents
        }
        observations = self._observe()
        self.agents = [name for name in self.agents if not (terminations[name] or truncations[name])]
        return observations, rewards, terminations, truncations, {name: {} for name in observations}


if "relay_v0" not in __import__("sb3_rmarl.wrappers", fromlist=["registered_env_ids"]).registered_env_ids():
    register_env("relay_v0", Relay, agents_leave=True)


def test_departed_agents_have_zero_rows_zero_reward_and_no_action():
    env = MultiAgentJointEnv(Relay(), agents_leave=True)
    layout = env.agent_layout
    assert layout.agents_leave and layout.obs_dims == (3, 2, 4)  # each row ends with the alive flag
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [[1, 1, 1, 0], [1, 1, 0, 0], [1, 1, 1, 1]])
    action = np.full((3, 1), 0.5, dtype=np.float32)
    rows, ends, last = [], [], {}
    for step in range(1, HORIZON + 1):
        obs, reward, terminated, truncated, info = env.step(action)
        rows.append(obs)
        if "last_observation" in info:
            last[step] = info["last_observation"]
        ends.append((info["agent_terminated"].tolist(), info["agent_truncated"].tolist()))
        expected_reward = 0.5 * sum(step <= ENDS.get(name, (HORIZON,))[0] for name in "abc")
        assert reward == pytest.approx(expected_reward)
        assert (terminated, truncated) == ((False, True) if step == HORIZON else (False, False))
    # a's last observation (step 2) comes in the info, with its flag; the observation has its row as zeros
    assert sorted(last) == [2, 3, 5]
    np.testing.assert_array_equal(last[2][0], [3, 3, 1, 0])
    np.testing.assert_array_equal(last[2][1:], rows[1][1:])
    np.testing.assert_array_equal(rows[1][0], [0, 0, 0, 0])
    np.testing.assert_array_equal(rows[3][1], [0, 0, 0, 0])
    np.testing.assert_array_equal(rows[4][2], [0, 0, 0, 0])
    np.testing.assert_array_equal(last[5][2], [6, 6, 6, 1])
    assert ends[1] == ([1, 0, 0], [0, 0, 0]) and ends[2] == ([0, 0, 0], [0, 1, 0]) and ends[4] == ([0, 0, 0], [0, 0, 1])
    assert env.parallel_env.received == [["a", "b", "c"]] * 2 + [["b", "c"]] + [["c"]] * 2


def test_agents_ending_apart_need_agents_leave():
    env = MultiAgentJointEnv(Relay())
    env.reset(seed=0)
    env.step(np.zeros((3, 1), dtype=np.float32))
    with pytest.raises(ValueError, match=r"agents \['a'\] ended at step 2 while \['b', 'c'\] go on: register the env "):
        env.step(np.zeros((3, 1), dtype=np.float32))


class Drifting(Relay):
    """Its third agent's observation space grows at the second reset, or its observations leave their shape."""

    def __init__(self, drift="space"):
        super().__init__(ends={})
        self.drift, self.resets = drift, 0

    def reset(self, seed=None, options=None):
        self.resets += 1
        if self.drift == "space" and self.resets == 2:
            self._obs["c"] = spaces.Box(-9, 9, (4,))
        return super().reset(seed, options)

    def _observe(self):
        observations = super()._observe()
        if self.drift == "shape" and self.t == 1:
            observations["c"] = np.zeros(5, dtype=np.float32)
        return observations


def test_spaces_that_change_between_resets_and_observations_outside_their_shape_are_named():
    env = MultiAgentJointEnv(Drifting("space"))
    env.reset(seed=0)
    with pytest.raises(
        ValueError, match=r"agent 'c' changed its spaces between resets: observation Box\(-9.0, 9.0, \(3,\)"
    ):
        env.reset(seed=1)
    env = MultiAgentJointEnv(Drifting("shape"))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"agent 'c' returned an observation of shape \(5,\), outside its observation"):
        env.step(np.zeros((3, 1), dtype=np.float32))


def collected_buffer():
    """The replay buffer after the two episodes of a MADDPG run, and the model."""
    env = make_marl_env("relay_v0", seed=0)
    model = MADDPG("MlpPolicy", env, learning_starts=10_000, buffer_size=100, train_freq=1, seed=0)
    model.learn(2 * HORIZON)
    return model, model.replay_buffer


def test_the_replay_buffer_keeps_each_agents_end_and_alive_flags():
    model, buffer = collected_buffer()
    assert buffer.pos == 2 * HORIZON
    batch = buffer._get_samples(np.arange(HORIZON))
    # a terminates at step 2 (index 1); b is truncated at step 3, c at the time limit: both bootstrap
    np.testing.assert_array_equal(batch.dones.numpy()[:, 0], [0, 1, 0, 0, 0])
    assert batch.dones.numpy()[:, 1:].sum() == 0
    np.testing.assert_array_equal(batch.alive.numpy(), [[1, 1, 1], [1, 1, 1], [0, 1, 1], [0, 0, 1], [0, 0, 1]])
    np.testing.assert_array_equal(batch.next_alive.numpy()[:, 0], [1, 1, 0, 0, 0])
    # a departed agent's action is stored as zeros: it never ran
    assert np.abs(batch.actions.numpy()[2:, 0]).sum() == 0 and np.abs(batch.actions.numpy()[3:, 1]).sum() == 0
    assert np.abs(batch.actions.numpy()[:2, 0]).sum() > 0
    # the buffer round-trips through its file with the terminations
    other = MultiAgentReplayBuffer(100, buffer.layout, n_envs=1)
    path = __import__("tempfile").mkdtemp() + "/buffer.npz"
    buffer.save(path)
    other.load(path)
    np.testing.assert_array_equal(other.agent_dones[: buffer.pos], buffer.agent_dones[: buffer.pos])


def test_targets_bootstrap_truncation_not_termination_and_losses_skip_departed_agents():
    model, buffer = collected_buffer()
    batch = buffer._get_samples(np.arange(HORIZON))
    target = model._target_q(batch)
    with th.no_grad():
        next_actions = model._target_actions(batch.next_observations) * batch.next_alive[..., None]
        next_q = model.policy.q_values(batch.next_observations, next_actions[None], target=True)
    expected = batch.rewards.T + model.gamma * (1 - batch.dones.T) * next_q
    th.testing.assert_close(target, expected)
    assert target[0, 1] == batch.rewards[1, 0]  # a's terminal step: its reward alone
    # what a departed agent's samples hold does not reach its losses
    loss, per_agent = model._critic_loss(batch, target)
    changed = batch._replace(rewards=batch.rewards.clone())
    changed.rewards[2:, 0] += 100.0
    _, per_agent_changed = model._critic_loss(changed, model._target_q(changed))
    th.testing.assert_close(per_agent_changed[0], per_agent[0])
    q_values = model.policy.q_values(batch.observations, batch.actions[None])
    manual = F.mse_loss(q_values[0, :2], target[0, :2])
    th.testing.assert_close(per_agent[0], manual.detach())


def test_agent_mean_weights_only_the_samples_in_the_episode():
    values = th.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    alive = th.tensor([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    th.testing.assert_close(agent_mean(values, alive), th.tensor([1.5, 5.5]))
    th.testing.assert_close(agent_mean(values.T, alive, batch_dim=0), th.tensor([1.5, 5.5]))
    th.testing.assert_close(agent_mean(values, None), values.mean(dim=1))
    th.testing.assert_close(agent_mean(values, th.zeros(3, 2)), th.zeros(2))  # an agent never in: no loss


def test_gae_cuts_each_agents_trajectory_where_it_leaves():
    layout = get_agent_layout(make_marl_env("relay_v0"))
    buffer = MultiAgentRolloutBuffer(4, layout, "cpu", gae_lambda=1.0, gamma=0.5, n_envs=1, discrete=False)
    obs = np.zeros((1, 3, layout.max_obs_dim), dtype=np.float32)
    for step in range(4):
        for agent, dim in enumerate(layout.obs_dims):
            obs[0, agent, dim - 1] = float(not (agent == 0 and step >= 2))
        buffer.add(
            obs.copy(),
            th.as_tensor(obs),
            th.zeros(1, 3, 1),
            np.ones((1, 3), dtype=np.float32),
            np.zeros(1, dtype=np.float32),
            th.zeros(1, 3),
            th.full((1, 3), 10.0),
            th.zeros(1, 3),
            np.array([[float(step == 1), 0.0, 0.0]], dtype=np.float32),
        )
    buffer.compute_returns_and_advantage(th.full((1, 3), 10.0), np.zeros(1))
    # agent a ends at step 1: its return there is its reward alone; the others bootstrap through to the end
    np.testing.assert_allclose(buffer.returns[:2, 0, 0], [1.5, 1.0])
    np.testing.assert_allclose(buffer.returns[:, 0, 1], [1.875 + 0.625, 1.75 + 1.25, 1.5 + 2.5, 1.0 + 5.0])
    np.testing.assert_array_equal(buffer.alive[:, 0, 0], [1, 1, 0, 0])


@pytest.mark.parametrize(
    "algo, options",
    [(MADDPG, {}), (RMARL, {}), (RMARL, recommended_options("relay_v0")), (M3DDPG, {}), (MAPPO, {})],
    ids=["maddpg", "rmarl", "rmarl-recommended", "m3ddpg", "mappo"],
)
def test_every_algorithm_trains_saves_and_loads_on_an_env_whose_agents_leave(algo, options, tmp_path):
    env = make_marl_env("relay_v0", n_envs=2, seed=0)
    kwargs = {"n_steps": 20, "batch_size": 20} if algo is MAPPO else {"learning_starts": 20, "batch_size": 16}
    kwargs.update(options, **({"gda_steps": 3} if algo is RMARL else {}))
    if algo is not MAPPO:
        kwargs["train_freq"] = 5
    model = algo("MlpPolicy", env, seed=0, **kwargs)
    if algo is RMARL:
        assert model.active_gda_backend == "autograd"  # the fused step has no per-sample masks
    model.learn(200)
    model.save(tmp_path / "model.zip")
    loaded = algo.load(tmp_path / "model.zip", env=env)
    assert get_agent_layout(loaded.env).agents_leave and loaded.layout == model.layout
    obs = env.reset()
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


class RelayState:
    """The relay's dynamic state: its step counter and the agents still in the episode."""

    def capture(self, env, encoder):
        return {"t": int(env.unwrapped.t), "agents": list(env.unwrapped.agents)}

    def restore(self, env, state, decoder):
        env.unwrapped.t, env.unwrapped.agents = int(state["t"]), list(state["agents"])


if "relay_exact_v0" not in __import__("sb3_rmarl.wrappers", fromlist=["registered_env_ids"]).registered_env_ids():
    register_env("relay_exact_v0", Relay, agents_leave=True, env_state=RelayState())


def test_a_run_state_taken_after_an_agent_left_resumes_exactly(tmp_path):
    def build():
        env = make_marl_env("relay_exact_v0", seed=0)
        return MADDPG("MlpPolicy", env, learning_starts=10, batch_size=8, train_freq=1, seed=0)

    uninterrupted = build().learn(33)
    first = build().learn(17)  # two steps into the fourth episode: "a" has left, "b" and "c" go on
    assert first.env.envs[0].env._live == {"b", "c"}
    save_run_state(first, tmp_path / "run")
    resumed = load_run_state(tmp_path / "run", device="cpu")
    assert resumed.env.envs[0].env._live == {"b", "c"}
    resumed.learn(16, reset_num_timesteps=False)
    for name, tensor in uninterrupted.policy.state_dict().items():
        th.testing.assert_close(resumed.policy.state_dict()[name], tensor, rtol=0, atol=0)
    for name in ("observations", "next_observations", "actions", "rewards", "agent_dones"):
        np.testing.assert_array_equal(getattr(resumed.replay_buffer, name), getattr(uninterrupted.replay_buffer, name))
