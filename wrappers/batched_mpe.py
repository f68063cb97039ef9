"""N copies of an mpe2 scenario stepped as NumPy array operations over an env axis, in this process.

:func:`~sb3_rmarl.wrappers.make_marl_env` builds one mpe2 env per VecEnv slot and steps them in turn,
each step going through mpe2's per-entity Python loops, PettingZoo's AEC-to-parallel conversion,
SuperSuit's observation padding, :class:`~sb3_rmarl.wrappers.MultiAgentJointEnv` and SB3's
``Monitor``. :class:`BatchedMPEVecEnv` keeps the whole world of every env in arrays shaped
``[n_envs, n_entities, 2]`` and runs mpe2's physics, rewards and observations once for all envs.

It is a drop-in replacement: same spaces, same observations, rewards, dones and infos
(``agent_rewards``, ``agent_infos``, ``TimeLimit.truncated``, ``terminal_observation``, Monitor's
``episode``), same seeding (env ``k`` gets seed ``seed + k`` at its first reset and draws its reset
positions from its own generator, built as gymnasium builds mpe2's ``np_random``). The arithmetic
repeats mpe2's float64 operations in mpe2's order (force accumulation order included), so with the
same seed and actions the trajectories are bit-identical to the ``DummyVecEnv`` of ``make_marl_env``.

Only the scenarios in :data:`BATCHED_SCENARIOS` are simulated; others are refused at construction.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from sb3_rmarl.common.state_codec import StateDecoder, StateEncoder
from sb3_rmarl.common.validation import check_integer

# scenarios whose dynamics, rewards and observations this module reproduces
BATCHED_SCENARIOS: tuple[str, ...] = ("simple_spread_v3",)
# simple_spread keyword arguments whose non-default values change what is simulated, with the default
_UNSUPPORTED_KWARGS: dict[str, Any] = {
    "render_mode": None,
    "benchmark_data": False,
    "curriculum": False,
    "num_agent_neighbors": None,
    "num_landmark_neighbors": None,
}
# SB3 Monitor methods answered per env through env_method
_MONITOR_METHODS = ("get_episode_rewards", "get_episode_lengths", "get_episode_times", "get_total_steps")
_STATE_KIND = "batched_mpe"


class BatchedMPEVecEnv(VecEnv):
    """``n_envs`` mpe2 ``simple_spread_v3`` envs stepped together as NumPy arrays (see module doc).

    Prefer :func:`~sb3_rmarl.wrappers.make_marl_env` with ``batched=True``, which also seeds it.

    :param env_id: mpe2 scenario id; one of :data:`BATCHED_SCENARIOS` (``"mpe/"`` prefix allowed).
    :param n_envs: number of envs.
    :param continuous_actions: Box actions in [0, 1] if True, else one discrete choice per agent.
    :param env_kwargs: the scenario's keyword arguments (``N``, ``local_ratio``, ``max_cycles``,
        ``terminate_on_success``, ``dynamic_rescaling``); rendering, benchmark data, curriculum and
        partial observability are refused.
    :param monitor: behave as if each env were wrapped in SB3's ``Monitor`` (``info["episode"]``,
        ``env_is_wrapped(Monitor)``, ``env_method("get_episode_rewards")``...).
    """

    def __init__(
        self,
        env_id: str = "simple_spread_v3",
        n_envs: int = 1,
        continuous_actions: bool = True,
        env_kwargs: dict[str, Any] | None = None,
        monitor: bool = True,
    ) -> None:
        from .factory import _normalize_env_id, make_joint_env  # local: the factory imports this module lazily

        name = _normalize_env_id(env_id)
        if name not in BATCHED_SCENARIOS:
            raise ValueError(
                f"BatchedMPEVecEnv cannot simulate {name}; supported scenarios: {', '.join(BATCHED_SCENARIOS)} "
                "(build the others with make_marl_env(..., batched=False))"
            )
        check_integer("n_envs", n_envs, 1)
        for key, default in _UNSUPPORTED_KWARGS.items():
            if (env_kwargs or {}).get(key, default) != default:
                raise ValueError(
                    f"BatchedMPEVecEnv does not support env_kwargs[{key!r}]={env_kwargs[key]!r} "
                    f"(only {default!r}); build this env with make_marl_env(..., batched=False)"
                )
        # One real mpe2 env, built exactly as make_marl_env builds each of its envs, gives the spaces,
        # the agent layout and the world's constants: read from mpe2, not copied from its source.
        template = make_joint_env(name, continuous_actions, env_kwargs)
        try:
            self._read_template(template)
        finally:
            template.close()
        self.env_id = name
        self.agent_layout = template.agent_layout
        self.monitor = bool(monitor)
        self.render_mode = None
        super().__init__(n_envs, template.observation_space, template.action_space)
        self.metadata = template.metadata

        n_agents, n_landmarks = self._n_agents, self._n_landmarks
        self._agent_pos = np.zeros((n_envs, n_agents, 2))
        self._agent_vel = np.zeros((n_envs, n_agents, 2))
        self._landmark_pos = np.zeros((n_envs, n_landmarks, 2))
        self._steps = np.zeros(n_envs, dtype=np.int64)
        # each env's np_random as mpe2 creates it at construction (replaced by seeded ones at reset)
        self._rngs = [seeding.np_random(None)[0] for _ in range(n_envs)]
        self._needs_reset = True
        self._actions: np.ndarray | None = None
        # Monitor's bookkeeping, per env: this episode's team rewards (row t = step t), the history
        self._episode_rewards = np.zeros((self.max_cycles, n_envs))
        self._total_steps = np.zeros(n_envs, dtype=np.int64)
        self._t_start = [time.time()] * n_envs
        self._episode_returns: list[list[float]] = [[] for _ in range(n_envs)]
        self._episode_lengths: list[list[int]] = [[] for _ in range(n_envs)]
        self._episode_times: list[list[float]] = [[] for _ in range(n_envs)]

    # ----- what the scenario is ----------------------------------------------------------------------
    def _read_template(self, template: Any) -> None:
        """Take the world's constants from a real mpe2 env; refuse a world this module does not model."""
        raw = template.parallel_env.unwrapped
        world, scenario = raw.world, raw.scenario
        agents, landmarks = list(world.agents), list(world.landmarks)
        problems = []
        if world.dim_p != 2:
            problems.append(f"dim_p={world.dim_p}")
        for agent in agents:
            if not (agent.movable and agent.silent and agent.collide) or agent.action_callback is not None:
                problems.append(f"{agent.name} is not a movable, silent, colliding, policy-driven agent")
            if agent.u_noise or agent.max_speed is not None:
                problems.append(f"{agent.name} has motor noise or a maximum speed")
        for landmark in landmarks:
            if landmark.movable or landmark.collide:
                problems.append(f"{landmark.name} moves or collides")
        if raw.local_ratio is None or getattr(scenario, "curriculum", False):
            problems.append("no local_ratio or a curriculum")
        if problems:
            raise ValueError(f"BatchedMPEVecEnv does not model this mpe2 world: {'; '.join(problems)}")

        self._n_agents, self._n_landmarks, self._dim_c = len(agents), len(landmarks), int(world.dim_c)
        self.max_cycles = int(raw.max_cycles)
        self._continuous = bool(raw.continuous_actions)
        self._local_ratio = float(raw.local_ratio)
        self._terminate_on_success = bool(scenario.terminate_on_success)
        self._capture_radius = float(scenario.CAPTURE_RADIUS)
        self._dt, self._damping = float(world.dt), float(world.damping)
        self._contact_force, self._contact_margin = float(world.contact_force), float(world.contact_margin)
        # mpe2's _set_action: sensitivity 5.0 unless the agent has its own acceleration
        self._sensitivity = np.array([5.0 if agent.accel is None else float(agent.accel) for agent in agents])
        self._mass = np.array([float(agent.mass) for agent in agents])
        # others[i] = the other agents in index order: the order mpe2 visits collision pairs and observes
        n = self._n_agents
        self._others = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.int64).reshape(n, n - 1)
        sizes = np.array([float(agent.size) for agent in agents])
        self._dist_min = sizes[:, None] + sizes[self._others]  # entity_a.size + entity_b.size, per pair
        # fixed per step: cached (the layout builds new arrays at every call)
        self._real_actions = template.agent_layout.act_mask().astype(bool)
        self._n_choices = np.asarray(template.agent_layout.act_dims, dtype=np.int64)
        obs_dim = 4 + 2 * len(landmarks) + (2 + self._dim_c) * (n - 1)
        if template.agent_layout.obs_dims != (obs_dim,) * n:
            raise ValueError(
                f"BatchedMPEVecEnv does not model this mpe2 world: observations of {template.agent_layout.obs_dims}, "
                f"expected {obs_dim} each"
            )

    # ----- SB3 VecEnv API ------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        """Reset every env (a pending seed from :meth:`seed` is used once, as ``DummyVecEnv`` does).

        :return: the joint observations ``[n_envs, n_agents, max_obs_dim]`` (float32).
        """
        for index, seed in enumerate(self._seeds):
            if seed is not None:
                # exactly what mpe2's reset(seed) does with its np_random (gymnasium's seeding)
                self._rngs[index] = seeding.np_random(seed)[0]
                if index == 0:
                    # the VecEnv's action space is env 0's, which MultiAgentJointEnv.reset seeds
                    self.action_space.seed(seed)
        every_env = np.arange(self.num_envs)
        self._reset_envs(every_env)
        self._needs_reset = False
        self._reset_seeds()
        self._reset_options()  # accepted and dropped: mpe2's reset ignores options
        self.reset_infos = [self._reset_info() for _ in range(self.num_envs)]
        return self._observe(every_env)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._needs_reset or self._actions is None:
            raise RuntimeError("step() called before reset(): call reset() first")
        forces = self._action_forces(self._actions)
        self._actions = None
        pos, vel = self._agent_pos, self._agent_vel
        n_others = self._n_agents - 1

        # mpe2 World.apply_environment_force: a soft contact force between every pair of agents
        # (landmarks do not collide), added to agent i's force in the order j = 0, 1, ... (j != i).
        if n_others:
            # mpe2 computes each pair (a < b) once and gives b the negated force; p_b - p_a is exactly
            # -(p_a - p_b) and the products keep the sign, so every ordered pair gets its own formula
            delta = pos[:, :, None, :] - pos[:, self._others]  # p_i - p_j, [n_envs, n, n - 1, 2]
            # np.sqrt(np.sum(np.square(delta))) of a 2-vector is sqrt(dx * dx + dy * dy), bit for bit
            dist = np.sqrt(delta[..., 0] * delta[..., 0] + delta[..., 1] * delta[..., 1])
            k = self._contact_margin
            penetration = np.logaddexp(0.0, -(dist - self._dist_min) / k) * k
            contact = self._contact_force * delta / dist[..., None] * penetration[..., None]
            for m in range(n_others):
                forces = contact[:, :, m] + forces
        # mpe2 World.integrate_state (agents are the only movable entities)
        pos += vel * self._dt
        vel *= 1 - self._damping
        vel += (forces / self._mass[:, None]) * self._dt
        self._steps += 1
        self._total_steps += 1

        rel_landmarks, rel_others = self._relative_positions(pos, self._landmark_pos)
        agent_rewards = self._rewards(rel_landmarks, rel_others)
        team_rewards = agent_rewards.sum(axis=1)  # the joint env's float(agent_rewards.sum())
        obs = self._observation(vel, pos, rel_landmarks, rel_others)

        truncated = self._steps >= self.max_cycles
        # mpe2 checks the time limit first: an episode that succeeds at its last step is truncated
        terminated = np.zeros_like(truncated)
        if self._terminate_on_success:
            terminated = ~truncated & self._success(rel_landmarks)
        dones = terminated | truncated
        env_axis = np.arange(self.num_envs)
        self._episode_rewards[self._steps - 1, env_axis] = team_rewards

        agent_rewards32 = agent_rewards.astype(np.float32)
        infos: list[dict[str, Any]] = []
        for index in range(self.num_envs):
            info: dict[str, Any] = {"agent_rewards": agent_rewards32[index].copy(), "agent_infos": self._agent_infos()}
            if dones[index] and self.monitor:
                info["episode"] = self._finish_episode(index)
            info["TimeLimit.truncated"] = bool(truncated[index] and not terminated[index])
            if dones[index]:
                info["terminal_observation"] = obs[index].copy()
                self.reset_infos[index] = self._reset_info()
            infos.append(info)
        if dones.any():
            done_envs = np.flatnonzero(dones)
            self._reset_envs(done_envs)
            obs[done_envs] = self._observe(done_envs)
        return obs, team_rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        """Nothing to release: no processes, no rendering."""

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of each env: every env shares this object's (``agent_layout``, ``env_id`` ...)."""
        value = getattr(self, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute of every env (they share one object, so a subset of envs is refused)."""
        if sorted(self._get_indices(indices)) != list(range(self.num_envs)):
            raise ValueError("BatchedMPEVecEnv envs share their attributes: set_attr applies to all envs only")
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        """Per-env answers of SB3 ``Monitor``'s statistics methods (the only env methods there are)."""
        if method_name not in _MONITOR_METHODS or not self.monitor:
            raise AttributeError(
                f"BatchedMPEVecEnv envs have no method {method_name!r}; available: "
                f"{', '.join(_MONITOR_METHODS) if self.monitor else 'none (built with monitor=False)'}"
            )
        if method_args or method_kwargs:
            raise TypeError(f"{method_name}() takes no arguments")
        history = {
            "get_episode_rewards": self._episode_returns,
            "get_episode_lengths": self._episode_lengths,
            "get_episode_times": self._episode_times,
            "get_total_steps": [int(steps) for steps in self._total_steps],
        }[method_name]
        return [history[index] for index in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        """True where ``make_marl_env`` would have a wrapper of this class: ``Monitor`` when ``monitor``."""
        wrapped = self.monitor and issubclass(Monitor, wrapper_class)
        return [wrapped for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        raise NotImplementedError("BatchedMPEVecEnv does not render: build a make_marl_env env to watch episodes")

    # ----- mpe2, vectorised --------------------------------------------------------------------------
    def _reset_envs(self, envs: np.ndarray) -> None:
        """mpe2 ``reset_world`` (and Monitor's reset) for the given envs."""
        n_agents = self._n_agents
        for index in envs.tolist():
            # simple_spread draws uniform(-1, 1, 2) for every agent, then every landmark: one call
            # drawing them all in that order consumes the generator identically
            draws = self._rngs[index].uniform(-1, +1, (n_agents + self._n_landmarks, 2))
            self._agent_pos[index] = draws[:n_agents]
            self._landmark_pos[index] = draws[n_agents:]
        self._agent_vel[envs] = 0.0
        self._steps[envs] = 0

    def _action_forces(self, actions: Any) -> np.ndarray:
        """Check the joint actions like ``MultiAgentJointEnv`` and map them to forces like mpe2's ``_set_action``."""
        actions = np.asarray(actions)
        expected = (self.num_envs, *self.action_space.shape)
        if actions.shape != expected:
            raise ValueError(f"actions have shape {actions.shape} but this VecEnv expects {expected}")
        if actions.dtype.kind not in "iuf":  # integers and floats, what MultiAgentJointEnv accepts
            raise ValueError(f"actions must hold real numbers, got dtype {actions.dtype}")
        forces = np.zeros((self.num_envs, self._n_agents, 2))
        if self._continuous:
            actions = actions.astype(np.float32)
            if not np.isfinite(actions[:, self._real_actions]).all():
                raise ValueError("actions have NaN/inf entries")
            # the joint env clips quietly (float32, as its Box); mpe2 then takes [no-op, -x, +x, -y, +y]
            # and subtracts in float32, before adding to its float64 zeros
            actions = np.clip(actions, self.action_space.low, self.action_space.high)
            forces[..., 0] += actions[..., 2] - actions[..., 1]
            forces[..., 1] += actions[..., 4] - actions[..., 3]
        else:
            if actions.dtype.kind == "f" and not np.all(np.isfinite(actions) & (actions == np.round(actions))):
                raise ValueError("discrete actions must hold whole numbers")
            choices = actions.astype(np.int64)
            if ((choices < 0) | (choices >= self._n_choices)).any():
                raise ValueError(
                    f"discrete actions out of range (valid choices: 0 .. n-1 with n = {self._n_choices.tolist()})"
                )
            # mpe2: 1 -> -x, 2 -> +x, 3 -> -y, 4 -> +y, 0 -> no move
            forces[..., 0] = np.where(choices == 1, -1.0, np.where(choices == 2, 1.0, 0.0))
            forces[..., 1] = np.where(choices == 3, -1.0, np.where(choices == 4, 1.0, 0.0))
        forces *= self._sensitivity[:, None]
        return forces

    def _relative_positions(self, pos: np.ndarray, landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What the observations hold: landmark - agent ``[n_envs, n, n_landmarks, 2]`` and other agent -
        agent ``[n_envs, n, n - 1, 2]`` (the others in index order)."""
        return landmarks[:, None, :, :] - pos[:, :, None, :], pos[:, self._others] - pos[:, :, None, :]

    def _rewards(self, rel_landmarks: np.ndarray, rel_others: np.ndarray) -> np.ndarray:
        """Per-agent rewards ``[n_envs, n_agents]`` (float64), as mpe2 combines simple_spread's."""
        # |d| is sqrt(dx^2 + dy^2) whatever the sign of d, so these are mpe2's distances bit for bit
        landmark_dist = np.sqrt(rel_landmarks[..., 0] ** 2 + rel_landmarks[..., 1] ** 2)
        nearest = landmark_dist.min(axis=1)  # [n_envs, n_landmarks]
        global_reward = np.zeros(self.num_envs)
        for landmark in range(self._n_landmarks):  # mpe2 subtracts landmark by landmark
            global_reward = global_reward - nearest[:, landmark]
        other_dist = np.sqrt(rel_others[..., 0] ** 2 + rel_others[..., 1] ** 2)
        collisions = (other_dist < self._dist_min).sum(axis=2)
        agent_reward = 0.0 - collisions  # rew = 0; rew -= 1.0 per collision: whole numbers, exact
        ratio = self._local_ratio
        return global_reward[:, None] * (1 - ratio) + agent_reward * ratio

    def _success(self, rel_landmarks: np.ndarray) -> np.ndarray:
        """simple_spread ``is_terminal``: every landmark has an agent within the capture radius."""
        dist = np.sqrt(rel_landmarks[..., 0] ** 2 + rel_landmarks[..., 1] ** 2)
        return (dist.min(axis=1) < self._capture_radius).all(axis=1)

    def _observation(
        self, vel: np.ndarray, pos: np.ndarray, rel_landmarks: np.ndarray, rel_others: np.ndarray
    ) -> np.ndarray:
        """simple_spread's observation per agent, cast to float32 as mpe2's ``observe`` does."""
        n_envs, n_agents = pos.shape[:2]
        obs = np.zeros((n_envs, *self.observation_space.shape), dtype=np.float32)
        # [p_vel, p_pos, landmark - agent ..., other - agent ..., other's communication (zeros: silent)]
        obs[..., 0:2] = vel
        obs[..., 2:4] = pos
        end = 4 + 2 * self._n_landmarks
        obs[..., 4:end] = rel_landmarks.reshape(n_envs, n_agents, -1)
        obs[..., end : end + 2 * (n_agents - 1)] = rel_others.reshape(n_envs, n_agents, -1)
        return obs

    def _observe(self, envs: np.ndarray) -> np.ndarray:
        pos, landmarks = self._agent_pos[envs], self._landmark_pos[envs]
        return self._observation(self._agent_vel[envs], pos, *self._relative_positions(pos, landmarks))

    # ----- Monitor and info bookkeeping -------------------------------------------------------------
    def _agent_infos(self) -> list[dict[str, Any]]:
        return [{} for _ in range(self._n_agents)]  # mpe2's per-agent infos are empty dicts

    def _reset_info(self) -> dict[str, Any]:
        return {"agent_infos": self._agent_infos()}

    def _finish_episode(self, index: int) -> dict[str, Any]:
        """Monitor's end of episode: its ``info["episode"]`` and history, computed as Monitor does."""
        length = int(self._steps[index])
        episode_return = sum(self._episode_rewards[:length, index].tolist())  # Monitor's sum of a float list
        now = time.time()
        self._episode_returns[index].append(episode_return)
        self._episode_lengths[index].append(length)
        self._episode_times[index].append(now - self._t_start[index])
        return {"r": round(episode_return, 6), "l": length, "t": round(now - self._t_start[index], 6)}

    # ----- run states ------------------------------------------------------------------------------
    def get_state(self, encoder: StateEncoder) -> dict[str, Any]:
        """The dynamic state (world, generators, step counters, Monitor statistics), for :meth:`set_state`.

        :param encoder: receives the arrays; the returned tree is JSON-clean.
        """
        n_envs = self.num_envs
        return {
            "kind": _STATE_KIND,
            "env_id": self.env_id,
            "n_envs": n_envs,
            "layout": self.agent_layout.to_dict(),
            "seeds": encoder.encode(list(self._seeds), "VecEnv seeds"),
            "options": encoder.encode(list(self._options), "VecEnv reset options"),
            "needs_reset": self._needs_reset,
            "agent_pos": encoder.encode(self._agent_pos, "agent positions"),
            "agent_vel": encoder.encode(self._agent_vel, "agent velocities"),
            "landmark_pos": encoder.encode(self._landmark_pos, "landmark positions"),
            "steps": encoder.encode(self._steps, "step counters"),
            "rngs": [encoder.encode(rng, f"env {index} np_random") for index, rng in enumerate(self._rngs)],
            "action_space": encoder.encode(self.action_space._np_random, "action space random generator"),
            "observation_space": encoder.encode(self.observation_space._np_random, "observation space rng"),
            "monitor": {
                "episode_rewards": encoder.encode(self._episode_rewards, "running episode rewards"),
                "total_steps": encoder.encode(self._total_steps, "Monitor total steps"),
                "t_start": list(self._t_start),
                **{
                    key: [encoder.encode(np.asarray(history, dtype=dtype), key) for history in lists]
                    for key, lists, dtype in (
                        ("episode_returns", self._episode_returns, np.float64),
                        ("episode_lengths", self._episode_lengths, np.int64),
                        ("episode_times", self._episode_times, np.float64),
                    )
                },
            },
        }

    def set_state(self, state: dict[str, Any], decoder: StateDecoder) -> None:
        """Put this env (built with the same arguments as the saved one) in the state :meth:`get_state` gave."""
        if not isinstance(state, dict) or state.get("kind") != _STATE_KIND:
            raise ValueError(f"run state {decoder.source!r} holds the state of another VecEnv, not of a batched one")
        saved = (state.get("env_id"), state.get("n_envs"), state.get("layout"))
        mine = (self.env_id, self.num_envs, self.agent_layout.to_dict())
        if saved != mine:
            raise ValueError(f"run state {decoder.source!r} is of a batched env {saved}, this one is {mine}")

        def array(key: str, value: Any, like: np.ndarray) -> np.ndarray:
            decoded = decoder.decode(value, key)
            if not (isinstance(decoded, np.ndarray) and decoded.shape == like.shape and decoded.dtype == like.dtype):
                raise ValueError(f"run state {decoder.source!r}: {key} does not fit this env")
            return decoded

        self._seeds = decoder.decode(state["seeds"], "VecEnv seeds")
        self._options = decoder.decode(state["options"], "VecEnv reset options")
        self._needs_reset = bool(state["needs_reset"])
        for key, attribute in (
            ("agent_pos", "_agent_pos"),
            ("agent_vel", "_agent_vel"),
            ("landmark_pos", "_landmark_pos"),
            ("steps", "_steps"),
        ):
            setattr(self, attribute, array(key, state[key], getattr(self, attribute)))
        if len(state["rngs"]) != self.num_envs:
            raise ValueError(f"run state {decoder.source!r}: {len(state['rngs'])} generators for {self.num_envs} envs")
        self._rngs = [decoder.decode(rng, f"env {index} np_random") for index, rng in enumerate(state["rngs"])]
        decoder.assign(self.action_space, "_np_random", state["action_space"], "action space")
        decoder.assign(self.observation_space, "_np_random", state["observation_space"], "observation space")
        monitor = state["monitor"]
        self._episode_rewards = array("episode_rewards", monitor["episode_rewards"], self._episode_rewards)
        self._total_steps = array("total_steps", monitor["total_steps"], self._total_steps)
        self._t_start = [float(t) for t in monitor["t_start"]]
        for key in ("episode_returns", "episode_lengths", "episode_times"):
            setattr(self, f"_{key}", [decoder.decode(r, key).tolist() for r in monitor[key]])
