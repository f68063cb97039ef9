"""One env of a vectorised env (VMAS) as a Gymnasium joint env: what ``make_joint_env`` gives for such an id.

An env registered with a ``vec_env`` builder (:func:`~sb3_rmarl.wrappers.register_env`) exists only as a
VecEnv. Code that plays a single joint env (``make_joint_env`` of such an id) gets a VecEnv of one env seen
through :class:`VecEnvJointEnv`: the same spaces, ``agent_layout`` and ``env_id``, and an episode
that ends where the VecEnv's does.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from sb3_rmarl.common.layout import get_agent_layout


class VecEnvJointEnv(gym.Env):
    """A VecEnv of one env as a Gymnasium env.

    The VecEnv resets a finished env itself; this env returns the final observation (``terminal_observation``)
    at the last step and the already started episode's first observation at the next ``reset()`` without a
    seed (a seed, or options, reset the VecEnv again).

    :param vec_env: a VecEnv with ``num_envs == 1`` and an ``agent_layout`` (e.g. a ``VMASVecEnv``).
    """

    metadata = {"render_modes": []}

    def __init__(self, vec_env: VecEnv) -> None:
        super().__init__()
        if not isinstance(vec_env, VecEnv) or vec_env.num_envs != 1:
            raise ValueError(f"VecEnvJointEnv needs a VecEnv of one env, got {vec_env!r}")
        self.vec_env = vec_env
        self.agent_layout = get_agent_layout(vec_env)
        self.env_id = getattr(vec_env, "env_id", None)
        self.observation_space = vec_env.observation_space
        self.action_space = vec_env.action_space
        self.render_mode = None
        self._next_obs: np.ndarray | None = None  # the VecEnv's auto-reset observation, for the next reset()
        self._needs_reset = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if seed is None and not options and self._next_obs is not None:
            obs = self._next_obs
        else:
            if seed is not None:
                self.vec_env.seed(seed)
            if options:
                self.vec_env.set_options(options)
            obs = self.vec_env.reset()[0]
        self._next_obs, self._needs_reset = None, False
        return obs, dict(self.vec_env.reset_infos[0])

    def step(self, action: np.ndarray) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._needs_reset:
            raise RuntimeError("step() called before reset() or after the episode ended; call reset() first")
        obs, rewards, dones, infos = self.vec_env.step(np.asarray(action)[None])
        info = dict(infos[0])
        truncated = bool(info.pop("TimeLimit.truncated", False))
        terminated = bool(dones[0]) and not truncated
        observation = obs[0]
        if dones[0]:
            self._next_obs, self._needs_reset = observation, True
            observation = info.pop("terminal_observation")
        return observation, float(rewards[0]), terminated, truncated, info

    def close(self) -> None:
        self.vec_env.close()
