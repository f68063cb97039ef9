"""Episode rewards of a team policy, per agent and summed, on a joint multi-agent VecEnv."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from sb3_rmarl.common.layout import get_agent_layout
from sb3_rmarl.common.validation import check_integer


@dataclass
class TeamEvaluation:
    """Returns of ``n_episodes`` evaluation episodes.

    :param team_rewards: ``[n_episodes]`` sum over agents and steps (the paper's episode reward, mpe2 scale).
    :param agent_rewards: ``[n_episodes, n_agents]`` each agent's own return.
    """

    team_rewards: np.ndarray
    agent_rewards: np.ndarray

    @property
    def mean(self) -> float:
        return float(self.team_rewards.mean())

    @property
    def std(self) -> float:
        return float(self.team_rewards.std())

    def ci95(self) -> float:
        """Half width of the normal-approximation 95% confidence interval of the mean."""
        return float(1.96 * self.team_rewards.std(ddof=1) / np.sqrt(len(self.team_rewards)))


def evaluate_team(
    model: Any,
    env: VecEnv,
    n_episodes: int = 100,
    deterministic: bool = True,
    seed: int | None = None,
) -> TeamEvaluation:
    """Play ``n_episodes`` and return team and per-agent returns.

    :param model: anything with SB3's ``predict(obs, deterministic=...)``, or ``None`` for uniformly
        random actions (the random-policy reference).
    :param env: a joint VecEnv (``info["agent_rewards"]`` in every step's info).
    :param seed: reseeds the env (and its action space) first, for reproducible comparisons.
    """
    check_integer("n_episodes", n_episodes, 1)
    if seed is not None:
        env.seed(seed)
        env.action_space.seed(seed)
    obs = env.reset()
    n_envs = env.num_envs
    running = np.zeros((n_envs, get_agent_layout(env).n_agents))
    team, agents = [], []
    # Each env contributes a fixed share of the episodes, whichever env finishes first.
    target_per_env = [(n_episodes + index) // n_envs for index in range(n_envs)]
    done_per_env = [0] * n_envs
    while sum(done_per_env) < n_episodes:
        if model is None:
            actions = np.stack([env.action_space.sample() for _ in range(n_envs)])
        else:
            actions, _ = model.predict(obs, deterministic=deterministic)
        obs, _, dones, infos = env.step(actions)
        step_rewards = np.stack([info["agent_rewards"] for info in infos])
        running += step_rewards
        for index, done in enumerate(dones):
            if done:
                if done_per_env[index] < target_per_env[index]:
                    agents.append(running[index].copy())
                    team.append(running[index].sum())
                    done_per_env[index] += 1
                running[index] = 0.0
    return TeamEvaluation(np.asarray(team), np.asarray(agents))
