"""Build mpe2 scenarios as :class:`MultiAgentJointEnv` and vectorise them for SB3."""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from functools import cache
from types import ModuleType
from typing import Any

import gymnasium as gym
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_rmarl.common.validation import check_integer

from .joint_env import MultiAgentJointEnv

# The mpe2 scenario modules (kept as a literal so importing this package does not import all twelve;
# tests check it against mpe2's own registry, mpe2.all_modules.mpe_environments).
MPE_ENV_IDS: tuple[str, ...] = (
    "collect_treasure_v1",
    "simple_v3",
    "simple_adversary_v3",
    "simple_crypto_v3",
    "simple_formation_v1",
    "simple_line_v1",
    "simple_push_v3",
    "simple_reference_v3",
    "simple_speaker_listener_v4",
    "simple_spread_v3",
    "simple_tag_v3",
    "simple_world_comm_v3",
)

# Scenarios whose agents do not share one objective (adversaries, eavesdroppers, predators and prey):
# cooperative-only learners such as MAPPO refuse them unless told to train everyone on the team sum.
COMPETITIVE_SCENARIOS: frozenset[str] = frozenset(
    {"simple_adversary_v3", "simple_crypto_v3", "simple_push_v3", "simple_tag_v3", "simple_world_comm_v3"}
)

# mpe2's own registry names its scenarios "mpe/<module>"
_ID_PREFIX = "mpe/"


def _normalize_env_id(env_id: str) -> str:
    if not isinstance(env_id, str):
        raise ValueError(f"env_id must be a string such as 'simple_spread_v3', got {env_id!r}")
    name = env_id[len(_ID_PREFIX) :] if env_id.startswith(_ID_PREFIX) else env_id
    if name not in MPE_ENV_IDS:
        raise ValueError(f"unknown env id {env_id!r}; valid ids: {', '.join(MPE_ENV_IDS)} (optionally prefixed 'mpe/')")
    return name


# mpe2 1.2 gave four scenarios new version numbers with the same episodes for the default options (the
# episodes recorded on mpe2 1.1.1 in tests/test_mpe2_releases.py replay bit for bit); the paper's ids stay the
# names used here
RENAMED_IN_MPE2_1_2: dict[str, str] = {
    "simple_formation_v1": "simple_formation_v2",
    "simple_line_v1": "simple_line_v2",
    "simple_spread_v3": "simple_spread_v4",
    "simple_tag_v3": "simple_tag_v4",
}


@cache
def _scenario_module(name: str) -> ModuleType:
    try:
        return importlib.import_module(f"mpe2.{name}")
    except ModuleNotFoundError as error:
        if error.name != f"mpe2.{name}" or name not in RENAMED_IN_MPE2_1_2:
            raise
        return importlib.import_module(f"mpe2.{RENAMED_IN_MPE2_1_2[name]}")


def scenario_module(env_id: str) -> ModuleType:
    """The installed mpe2's module of a scenario (on mpe2 >= 1.2 the renamed module of a paper id).

    :param env_id: mpe2 scenario id, e.g. ``"simple_spread_v3"`` or ``"mpe/simple_spread_v3"``.
    """
    return _scenario_module(_normalize_env_id(env_id))


def valid_env_kwargs(env_id: str) -> tuple[str, ...]:
    """Keyword arguments the scenario's constructor accepts (read from mpe2's ``raw_env.__init__``).

    :param env_id: mpe2 scenario id, e.g. ``"simple_spread_v3"`` or ``"mpe/simple_spread_v3"``.
    :return: the keyword names, in signature order.
    """
    signature = inspect.signature(_scenario_module(_normalize_env_id(env_id)).raw_env.__init__)
    return tuple(name for name in signature.parameters if name != "self")


def _scenario_kwargs(name: str, continuous_actions: bool, env_kwargs: dict[str, Any] | None) -> dict[str, Any]:
    """Check ``env_kwargs`` against the scenario's signature and add ``continuous_actions``."""
    kwargs = dict(env_kwargs or {})
    valid = valid_env_kwargs(name)
    unknown = sorted(set(kwargs) - set(valid))
    if unknown:
        raise ValueError(f"unknown env_kwargs {unknown} for {name}; valid keyword names: {', '.join(valid)}")
    if "continuous_actions" in kwargs and bool(kwargs["continuous_actions"]) != bool(continuous_actions):
        raise ValueError(
            f"env_kwargs['continuous_actions']={kwargs['continuous_actions']!r} conflicts with "
            f"continuous_actions={continuous_actions!r}; pass it once, as the continuous_actions argument"
        )
    kwargs["continuous_actions"] = bool(continuous_actions)
    return kwargs


def make_joint_env(
    env_id: str, continuous_actions: bool = True, env_kwargs: dict[str, Any] | None = None
) -> MultiAgentJointEnv:
    """Build one mpe2 scenario as a single joint-team Gymnasium env (no Monitor).

    :param env_id: mpe2 scenario id, e.g. ``"simple_spread_v3"`` (``"mpe/simple_spread_v3"`` works too).
    :param continuous_actions: Box actions in [0, 1] if True, else one discrete choice per agent.
    :param env_kwargs: keyword arguments for the scenario (e.g. ``N``, ``max_cycles``, ``render_mode``).
    :return: the joint env.
    """
    name = _normalize_env_id(env_id)
    kwargs = _scenario_kwargs(name, continuous_actions, env_kwargs)
    joint_env = MultiAgentJointEnv(_scenario_module(name).parallel_env(**kwargs))
    joint_env.env_id = name  # reports convert rewards to the paper's scale by scenario
    return joint_env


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
    name = _normalize_env_id(env_id)
    _scenario_kwargs(name, continuous_actions, env_kwargs)  # validate here, not inside a subprocess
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
        from .batched_mpe import BatchedMPEVecEnv  # local: it builds a template env through this module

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
