"""mpe2's scenarios as single joint-team Gymnasium envs: their ids, modules, keyword arguments and teams."""

from __future__ import annotations

import importlib
import inspect
from functools import cache
from types import ModuleType
from typing import Any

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


def normalize_env_id(env_id: str) -> str:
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
    return _scenario_module(normalize_env_id(env_id))


def env_kwarg_defaults(env_id: str) -> dict[str, Any]:
    """The scenario's keyword arguments with their defaults (read from mpe2's ``raw_env.__init__``).

    :param env_id: mpe2 scenario id, e.g. ``"simple_spread_v3"`` or ``"mpe/simple_spread_v3"``.
    :return: name -> default, in signature order (``inspect.Parameter.empty`` for a required one).
    """
    signature = inspect.signature(_scenario_module(normalize_env_id(env_id)).raw_env.__init__)
    return {name: parameter.default for name, parameter in signature.parameters.items() if name != "self"}


def valid_env_kwargs(env_id: str) -> tuple[str, ...]:
    """Keyword arguments the scenario's constructor accepts (read from mpe2's ``raw_env.__init__``).

    :param env_id: mpe2 scenario id, e.g. ``"simple_spread_v3"`` or ``"mpe/simple_spread_v3"``.
    :return: the keyword names, in signature order.
    """
    return tuple(env_kwarg_defaults(env_id))


def scenario_kwargs(name: str, continuous_actions: bool, env_kwargs: dict[str, Any] | None) -> dict[str, Any]:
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
    name = normalize_env_id(env_id)
    kwargs = scenario_kwargs(name, continuous_actions, env_kwargs)
    joint_env = MultiAgentJointEnv(_scenario_module(name).parallel_env(**kwargs))
    joint_env.env_id = name  # reports convert rewards to the paper's scale by scenario
    return joint_env
