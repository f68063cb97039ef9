"""Vectorise mpe2 scenarios for SB3: a VecEnv of joint-team envs, or one batched env."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_rmarl.common.validation import check_integer

from .batched_mpe import BatchedMPEVecEnv
from .mpe import make_joint_env, normalize_env_id, scenario_kwargs


def make_marl_env(
    env_id: str,
    n_envs: int = 1,
    seed: int | None = None,
    continuous_actions: bool = True,
    env_kwargs: dict[str, Any] | None = None,
    vec_env_cls: type[VecEnv] | None = None,
    monitor: bool = True,
    batched: bool = False,
    vec_env_kwargs: dict[str, Any] | None = None,
) -> VecEnv:
    """Build a VecEnv of joint-team mpe2 envs, seeded like SB3's ``make_vec_env``.

    Env ``k`` gets seed ``seed + k`` at its first reset (its action space is seeded the same way).
    With ``batched=True`` the envs are one :class:`~sb3_rmarl.wrappers.BatchedMPEVecEnv` (all envs
    stepped as NumPy array operations; ``simple_spread_v3`` only), whose trajectories, rewards and
    infos are those of the default ``DummyVecEnv`` for the same seed and actions.

    :param env_id: mpe2 scenario id, e.g. ``"simple_spread_v3"`` (``"mpe/simple_spread_v3"`` works too).
    :param n_envs: number of envs in the VecEnv.
    :param seed: base seed; ``None`` for random seeds.
    :param continuous_actions: Box actions in [0, 1] if True, else one discrete choice per agent.
    :param env_kwargs: keyword arguments for the scenario (e.g. ``N``, ``max_cycles``, ``render_mode``).
    :param vec_env_cls: VecEnv class, called as ``vec_env_cls(env_fns, **vec_env_kwargs)``: ``DummyVecEnv``
        by default, ``SubprocVecEnv`` (one process per env) or
        :class:`~sb3_rmarl.wrappers.GroupedSubprocVecEnv` (several envs per process).
    :param monitor: wrap each env in SB3's ``Monitor`` (episode return/length in ``info["episode"]``).
    :param batched: build a :class:`~sb3_rmarl.wrappers.BatchedMPEVecEnv` instead of ``vec_env_cls``.
    :param vec_env_kwargs: keyword arguments for the ``vec_env_cls`` constructor, as in SB3's ``make_vec_env``
        (e.g. ``{"n_workers": 2}`` for ``GroupedSubprocVecEnv``, ``{"start_method": "fork"}`` for either
        subprocess VecEnv).
    :return: the VecEnv.
    """
    check_integer("n_envs", n_envs, 1)
    name = normalize_env_id(env_id)
    scenario_kwargs(name, continuous_actions, env_kwargs)  # validate here, not inside a subprocess
    if batched and vec_env_cls is not None:
        raise ValueError(f"batched=True builds its own VecEnv; do not pass vec_env_cls={vec_env_cls!r} with it")
    if vec_env_kwargs is not None and not isinstance(vec_env_kwargs, dict):
        raise ValueError(f"vec_env_kwargs must be a dict of VecEnv constructor arguments, got {vec_env_kwargs!r}")
    if batched and vec_env_kwargs:
        raise ValueError(f"batched=True builds its own VecEnv; do not pass vec_env_kwargs={vec_env_kwargs!r} with it")

    # SB3's make_vec_env always adds a Monitor, so the (small) loop is ours to make `monitor` optional
    def make_env(rank: int) -> Callable[[], gym.Env]:
        def _init() -> gym.Env:
            env: gym.Env = make_joint_env(name, continuous_actions, env_kwargs)
            if seed is not None:
                env.action_space.seed(seed + rank)
            return Monitor(env) if monitor else env

        return _init

    if batched:
        vec_env: VecEnv = BatchedMPEVecEnv(name, n_envs, continuous_actions, env_kwargs, monitor)
        if seed is not None:
            vec_env.action_space.seed(seed)  # as make_env seeds env 0's, which is the DummyVecEnv's
    else:
        vec_env = (vec_env_cls or DummyVecEnv)([make_env(rank) for rank in range(n_envs)], **(vec_env_kwargs or {}))
    # the env seeds are applied at the next reset (VecEnv.seed semantics)
    vec_env.seed(seed)
    # how to build this env again (run states rebuild it, then restore its dynamic state)
    vec_env.marl_env_spec = {
        "env_id": name,
        "n_envs": n_envs,
        "continuous_actions": bool(continuous_actions),
        "env_kwargs": dict(env_kwargs or {}),
        "monitor": monitor,
    }
    if batched:
        vec_env.marl_env_spec["batched"] = True  # only then: specs of the other envs stay as they were
    return vec_env
