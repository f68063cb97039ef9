"""The paper's three mpe2 scenarios as array operations over an env axis: goals, rewards, observations, success.

:class:`~sb3_rmarl.wrappers.BatchedMPEVecEnv` runs what mpe2's scenarios share (the particle physics,
actions, communication, resets of positions, time limits, Monitor); a :class:`BatchedScenario` adds what
one scenario defines in mpe2 (``reset_world``'s goal, ``reward``, ``observation``, ``is_terminal``), in
mpe2's float64 operations and order, so that the episodes are mpe2's bit for bit. Constants are read
from a real mpe2 env of the scenario (sizes, colours, options), not copied from mpe2's source.

Distances are ``sqrt(dx * dx + dy * dy)``: mpe2's ``np.sqrt(np.sum(np.square(delta)))`` of a 2-vector,
bit for bit, and the same for ``delta`` and ``-delta``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np


@dataclass
class ParticleWorld:
    """The dynamic state of ``n_envs`` mpe2 worlds, float64 as mpe2 keeps it.

    :param agent_pos: ``[n_envs, n_agents, 2]``.
    :param agent_vel: ``[n_envs, n_agents, 2]``.
    :param landmark_pos: ``[n_envs, n_landmarks, 2]``.
    :param comm: ``[n_envs, n_agents, dim_c]``: each agent's utterance (zeros for silent agents).
    :param goal: ``[n_envs]``: the goal landmark's index (0 in scenarios without one).
    """

    agent_pos: np.ndarray
    agent_vel: np.ndarray
    landmark_pos: np.ndarray
    comm: np.ndarray
    goal: np.ndarray

    def subset(self, envs: np.ndarray) -> ParticleWorld:
        return ParticleWorld(
            self.agent_pos[envs], self.agent_vel[envs], self.landmark_pos[envs], self.comm[envs], self.goal[envs]
        )

    def landmark_offsets(self) -> np.ndarray:
        """landmark - agent, ``[n_envs, n_agents, n_landmarks, 2]`` (mpe2's ``entity_pos``)."""
        return self.landmark_pos[:, None, :, :] - self.agent_pos[:, :, None, :]

    def goal_offsets(self, offsets: np.ndarray) -> np.ndarray:
        """goal - agent, ``[n_envs, n_agents, 2]``, taken from :meth:`landmark_offsets`."""
        return offsets[np.arange(len(self.goal)), :, self.goal]


def distance(delta: np.ndarray) -> np.ndarray:
    """Length of the 2-vectors on the last axis, as mpe2 computes it (see the module doc)."""
    return np.sqrt(delta[..., 0] * delta[..., 0] + delta[..., 1] * delta[..., 1])


def other_agents(n_agents: int) -> np.ndarray:
    """``[n_agents, n_agents - 1]``: row i lists the other agents in index order, mpe2's order of ``others``."""
    return np.array([[j for j in range(n_agents) if j != i] for i in range(n_agents)], dtype=np.int64).reshape(
        n_agents, n_agents - 1
    )


class BatchedScenario:
    """What one mpe2 scenario adds to the shared particle world (see the module doc).

    :param raw: the unwrapped mpe2 env of a template, after its construction-time reset.
    :param max_obs_dim: the joint observation's row length (observations are zero-padded to it).
    """

    name: ClassVar[str]
    # mpe2 keyword arguments this class models at any value; every other one only at mpe2's default
    modeled_kwargs: ClassVar[frozenset[str]] = frozenset({"max_cycles", "continuous_actions", "dynamic_rescaling"})
    # reset_world draws the goal landmark (np_random.integers(n_landmarks)) before the positions
    draws_goal: ClassVar[bool] = False
    # the rewards blend each agent's with a global one by mpe2's local_ratio (simple_spread does)
    blends_rewards: ClassVar[bool] = False

    def __init__(self, raw: Any, max_obs_dim: int) -> None:
        world = raw.world
        self.n_agents, self.n_landmarks, self.dim_c = len(world.agents), len(world.landmarks), int(world.dim_c)
        self.max_obs_dim = max_obs_dim
        self.problems: list[str] = []
        if (raw.local_ratio is not None) != self.blends_rewards:
            self.problems.append(f"local_ratio={raw.local_ratio!r}, but {self.name} rewards are modelled without it")

    def obs_dims(self) -> tuple[int, ...]:
        """The observation length of each agent, to check against mpe2's spaces."""
        raise NotImplementedError

    def evaluate(self, world: ParticleWorld) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """After a physics step: per-agent rewards ``[n_envs, n_agents]`` (float64), the joint observations
        ``[n_envs, n_agents, max_obs_dim]`` (float32), and which envs succeeded (None: never ends early)."""
        raise NotImplementedError

    def observe(self, world: ParticleWorld) -> np.ndarray:
        """The joint observations ``[n_envs, n_agents, max_obs_dim]`` (float32), after a reset."""
        raise NotImplementedError

    def _observations(self, world: ParticleWorld) -> np.ndarray:
        return np.zeros((len(world.goal), self.n_agents, self.max_obs_dim), dtype=np.float32)


class SimpleSpread(BatchedScenario):
    """Cooperative navigation: N agents cover N landmarks and avoid colliding."""

    name = "simple_spread_v3"
    modeled_kwargs = BatchedScenario.modeled_kwargs | {"N", "local_ratio", "terminate_on_success"}
    blends_rewards = True

    def __init__(self, raw: Any, max_obs_dim: int) -> None:
        super().__init__(raw, max_obs_dim)
        scenario = raw.scenario
        if getattr(scenario, "curriculum", False):
            self.problems.append("a curriculum")
        self.local_ratio = float(raw.local_ratio or 0.0)
        self.terminate_on_success = bool(scenario.terminate_on_success)
        self.capture_radius = float(scenario.CAPTURE_RADIUS)
        self.others = other_agents(self.n_agents)
        sizes = np.array([float(agent.size) for agent in raw.world.agents])
        self.dist_min = sizes[:, None] + sizes[self.others]  # is_collision's agent1.size + agent2.size
        # silent agents' utterances stay zero: the zeros the observations start from
        self.any_speaker = any(not agent.silent for agent in raw.world.agents)

    def obs_dims(self) -> tuple[int, ...]:
        return (4 + 2 * self.n_landmarks + (2 + self.dim_c) * (self.n_agents - 1),) * self.n_agents

    def evaluate(self, world: ParticleWorld) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        offsets, others = world.landmark_offsets(), self._other_offsets(world)
        landmark_dist = distance(offsets)  # [n_envs, n_agents, n_landmarks]
        nearest = landmark_dist.min(axis=1)
        global_reward = np.zeros(len(world.goal))
        for landmark in range(self.n_landmarks):  # global_reward subtracts landmark by landmark
            global_reward = global_reward - nearest[:, landmark]
        collisions = (distance(others) < self.dist_min).sum(axis=2)
        agent_reward = 0.0 - collisions  # rew = 0; rew -= 1.0 per collision: whole numbers, exact
        ratio = self.local_ratio
        rewards = global_reward[:, None] * (1 - ratio) + agent_reward * ratio
        success = (nearest < self.capture_radius).all(axis=1) if self.terminate_on_success else None
        return rewards, self._fill(world, offsets, others), success

    def observe(self, world: ParticleWorld) -> np.ndarray:
        return self._fill(world, world.landmark_offsets(), self._other_offsets(world))

    def _other_offsets(self, world: ParticleWorld) -> np.ndarray:
        """other - agent, ``[n_envs, n_agents, n_agents - 1, 2]``."""
        return world.agent_pos[:, self.others] - world.agent_pos[:, :, None, :]

    def _fill(self, world: ParticleWorld, offsets: np.ndarray, others: np.ndarray) -> np.ndarray:
        # [p_vel, p_pos, landmark - agent ..., other - agent ..., other's utterance ...]
        obs = self._observations(world)
        n_envs, n_agents = obs.shape[:2]
        obs[..., 0:2] = world.agent_vel
        obs[..., 2:4] = world.agent_pos
        end = 4 + 2 * self.n_landmarks
        obs[..., 4:end] = offsets.reshape(n_envs, n_agents, -1)
        obs[..., end : end + 2 * (n_agents - 1)] = others.reshape(n_envs, n_agents, -1)
        if self.any_speaker:
            start = end + 2 * (n_agents - 1)
            obs[..., start : start + self.dim_c * (n_agents - 1)] = world.comm[:, self.others].reshape(
                n_envs, n_agents, -1
            )
        return obs


class SimpleSpeakerListener(BatchedScenario):
    """Cooperative communication: an immobile speaker sees the goal's colour, a listener hears it and moves."""

    name = "simple_speaker_listener_v4"
    draws_goal = True

    def __init__(self, raw: Any, max_obs_dim: int) -> None:
        super().__init__(raw, max_obs_dim)
        agents = raw.world.agents
        if self.n_agents != 2 or agents[0].movable or agents[0].silent or not (agents[1].movable and agents[1].silent):
            self.problems.append("not one immobile speaker (agent 0) and one silent listener (agent 1)")
        # the landmarks' colours are fixed at every reset: the speaker observes the goal's
        self.landmark_colors = np.stack([np.asarray(mark.color, dtype=np.float64) for mark in raw.world.landmarks])

    def obs_dims(self) -> tuple[int, ...]:
        return (self.landmark_colors.shape[1], 2 + 2 * self.n_landmarks + self.dim_c)

    def evaluate(self, world: ParticleWorld) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        offsets = world.landmark_offsets()
        # both agents: minus the squared distance of the listener to the goal
        goal = world.goal_offsets(offsets)[:, 1]
        dist2 = goal[:, 0] * goal[:, 0] + goal[:, 1] * goal[:, 1]
        rewards = np.repeat((-dist2)[:, None], self.n_agents, axis=1)
        return rewards, self._fill(world, offsets), None

    def observe(self, world: ParticleWorld) -> np.ndarray:
        return self._fill(world, world.landmark_offsets())

    def _fill(self, world: ParticleWorld, offsets: np.ndarray) -> np.ndarray:
        obs = self._observations(world)
        n_colors = self.landmark_colors.shape[1]
        obs[:, 0, :n_colors] = self.landmark_colors[world.goal]  # speaker: [goal colour]
        # listener: [p_vel, landmark - listener ..., the speaker's utterance]
        obs[:, 1, 0:2] = world.agent_vel[:, 1]
        end = 2 + 2 * self.n_landmarks
        obs[:, 1, 2:end] = offsets[:, 1].reshape(len(world.goal), -1)
        obs[:, 1, end : end + self.dim_c] = world.comm[:, 0]
        return obs


class SimplePush(BatchedScenario):
    """Keep-away: a good agent reaches its goal landmark, an adversary that does not know which one pushes it off."""

    name = "simple_push_v3"
    draws_goal = True

    def __init__(self, raw: Any, max_obs_dim: int) -> None:
        super().__init__(raw, max_obs_dim)
        agents = raw.world.agents
        adversary = np.array([bool(agent.adversary) for agent in agents])
        self.adversaries, self.good = np.flatnonzero(adversary), np.flatnonzero(~adversary)
        if not (len(self.adversaries) and len(self.good)):
            self.problems.append("no adversary or no good agent")
        self.others = other_agents(self.n_agents)
        # reset_world's colours: landmark i is [0.1, 0.1, 0.1] + 0.8 on channel i + 1; a good agent is
        # [0.25, 0.25, 0.25] + 0.5 on the goal's channel (the same float64 operations as mpe2's)
        self.landmark_colors = np.stack([self._tinted(0.1, i + 1, 0.8) for i in range(self.n_landmarks)])
        self.good_colors = np.stack([self._tinted(0.25, i + 1, 0.5) for i in range(self.n_landmarks)])

    @staticmethod
    def _tinted(base: float, channel: int, tint: float) -> np.ndarray:
        color = np.array([base, base, base])
        color[channel] += tint
        return color

    def obs_dims(self) -> tuple[int, ...]:
        n_others = self.n_agents - 1
        adversary = 2 + 2 * self.n_landmarks + 2 * n_others
        good = 2 + 2 + 3 + 2 * self.n_landmarks + 3 * self.n_landmarks + 2 * n_others
        return tuple(adversary if index in self.adversaries else good for index in range(self.n_agents))

    def evaluate(self, world: ParticleWorld) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        offsets = world.landmark_offsets()
        goal = world.goal_offsets(offsets)
        to_goal = distance(goal)  # [n_envs, n_agents]
        rewards = np.empty_like(to_goal)
        rewards[:, self.good] = -to_goal[:, self.good]
        # the adversary: the nearest good agent's distance to the goal minus its own
        nearest_good = to_goal[:, self.good].min(axis=1)
        rewards[:, self.adversaries] = nearest_good[:, None] - to_goal[:, self.adversaries]
        return rewards, self._fill(world, offsets, goal), None

    def observe(self, world: ParticleWorld) -> np.ndarray:
        offsets = world.landmark_offsets()
        return self._fill(world, offsets, world.goal_offsets(offsets))

    def _fill(self, world: ParticleWorld, offsets: np.ndarray, goal: np.ndarray) -> np.ndarray:
        obs = self._observations(world)
        n_envs = len(world.goal)
        others = world.agent_pos[:, self.others] - world.agent_pos[:, :, None, :]
        n_l, n_o = 2 * self.n_landmarks, 2 * (self.n_agents - 1)
        # adversary: [p_vel, landmark - agent ..., other - agent ...]
        adv = self.adversaries
        obs[:, adv, 0:2] = world.agent_vel[:, adv]
        obs[:, adv, 2 : 2 + n_l] = offsets[:, adv].reshape(n_envs, len(adv), -1)
        obs[:, adv, 2 + n_l : 2 + n_l + n_o] = others[:, adv].reshape(n_envs, len(adv), -1)
        # good agent: [p_vel, goal - agent, own colour, landmark - agent ..., landmark colours ..., other - agent ...]
        good = self.good
        obs[:, good, 0:2] = world.agent_vel[:, good]
        obs[:, good, 2:4] = goal[:, good]
        obs[:, good, 4:7] = self.good_colors[world.goal][:, None, :]
        obs[:, good, 7 : 7 + n_l] = offsets[:, good].reshape(n_envs, len(good), -1)
        colors = 7 + n_l + 3 * self.n_landmarks
        obs[:, good, 7 + n_l : colors] = self.landmark_colors.reshape(-1)
        obs[:, good, colors : colors + n_o] = others[:, good].reshape(n_envs, len(good), -1)
        return obs


BATCHED_SCENARIO_CLASSES: dict[str, type[BatchedScenario]] = {
    cls.name: cls for cls in (SimpleSpread, SimpleSpeakerListener, SimplePush)
}
