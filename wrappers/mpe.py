"""mpe2's scenarios as single joint-team Gymnasium envs: their ids, modules, keyword arguments and teams.

The ids are those the INSTALLED mpe2 ships (its own registry, ``mpe2.all_modules``), so a new mpe2 release needs
no code change, plus the paper's names of scenarios a later release renamed (:data:`RENAMED_IN_MPE2_1_2`).
:mod:`~sb3_rmarl.wrappers.mpe_registration` registers them all.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable, Sequence
from functools import cache
from types import ModuleType
from typing import Any

from mpe2.all_modules import mpe_environments

from sb3_rmarl.common.reward_scale import has_paper_scale

from .mpe_state import MPE2_ENV_STATE
from .registry import EnvRegistration

# mpe2's own registry names its scenarios "mpe/<module>"
_ID_PREFIX = "mpe/"

# mpe2 1.2 gave four scenarios new version numbers with the same episodes for the default options (the
# episodes recorded on mpe2 1.1.1 in tests/test_mpe2_releases.py replay bit for bit); the paper's ids stay
# valid names of the new modules
RENAMED_IN_MPE2_1_2: dict[str, str] = {
    "simple_formation_v1": "simple_formation_v2",
    "simple_line_v1": "simple_line_v2",
    "simple_spread_v3": "simple_spread_v4",
    "simple_tag_v3": "simple_tag_v4",
}


def _installed_scenarios() -> dict[str, ModuleType]:
    modules = {key.removeprefix(_ID_PREFIX): module for key, module in mpe_environments.items()}
    for paper_id, new_id in RENAMED_IN_MPE2_1_2.items():
        if paper_id not in modules and new_id in modules:
            modules[paper_id] = modules[new_id]
    return modules


_SCENARIOS: dict[str, ModuleType] = _installed_scenarios()
MPE_ENV_IDS: tuple[str, ...] = tuple(_SCENARIOS)

# Scenarios whose agents do not share one objective (adversaries, eavesdroppers, predators and prey), by name
# without the version: each agent's team is its role, "adversary" (adversary_*, leadadversary_*, eve_*) or
# "agent" (every other agent).
COMPETITIVE_SCENARIOS: frozenset[str] = frozenset(
    {"simple_adversary", "simple_crypto", "simple_push", "simple_tag", "simple_world_comm"}
)
_ADVERSARY_ROLES = ("adversary", "leadadversary", "eve")

# Named observation entries, by scenario name: the speaker of speaker_listener observes the goal landmark's colour
# (3: one channel 0.65, the others 0.15); the listener its velocity (2), the three landmarks' relative positions (6)
# and then the speaker's message (dim_c = 3), in that order
OBSERVATION_FIELDS: dict[str, dict[str, dict[str, tuple[int, ...]]]] = {
    "simple_speaker_listener": {"speaker_0": {"goal_colour": (0, 1, 2)}, "listener_0": {"message": (8, 9, 10)}},
}
# the fields that are codes read by their largest entry: the message (one word of three, exactly one-hot in
# deterministic play) and the goal's colour (its bright channel names the landmark)
ONE_HOT_FIELDS: dict[str, tuple[str, ...]] = {"simple_speaker_listener": ("goal_colour", "message")}


def scenario_name(env_id: str) -> str:
    """The scenario without its version: ``simple_spread_v3`` -> ``simple_spread``."""
    name = normalize_env_id(env_id)
    return name.rsplit("_v", 1)[0]


def adversary_teams(names: Sequence[str]) -> dict[str, list[str]]:
    """A competitive scenario's two teams, by the role in each agent's name (``<role>_<index>``)."""
    adversaries = [name for name in names if name.rsplit("_", 1)[0] in _ADVERSARY_ROLES]
    return {"adversary": adversaries, "agent": [name for name in names if name not in adversaries]}


def scenario_teams(env_id: str) -> Callable[[Sequence[str]], dict[str, list[str]]] | None:
    """The scenario's teams (its registration's): the adversary split where it is competitive, else one team."""
    return adversary_teams if scenario_name(env_id) in COMPETITIVE_SCENARIOS else None


def normalize_env_id(env_id: str) -> str:
    if not isinstance(env_id, str):
        raise ValueError(f"env_id must be a string such as 'simple_spread_v3', got {env_id!r}")
    name = env_id[len(_ID_PREFIX) :] if env_id.startswith(_ID_PREFIX) else env_id
    if name not in _SCENARIOS:
        raise ValueError(f"unknown env id {env_id!r}; valid ids: {', '.join(MPE_ENV_IDS)} (optionally prefixed 'mpe/')")
    return name


def scenario_module(env_id: str) -> ModuleType:
    """The installed mpe2's module of a scenario (on mpe2 >= 1.2 the renamed module of a paper id).

    :param env_id: mpe2 scenario id, e.g. ``"simple_spread_v3"`` or ``"mpe/simple_spread_v3"``.
    """
    return _SCENARIOS[normalize_env_id(env_id)]


def env_kwarg_defaults(env_id: str) -> dict[str, Any]:
    """The scenario's keyword arguments with their defaults (read from mpe2's ``raw_env.__init__``).

    :param env_id: mpe2 scenario id, e.g. ``"simple_spread_v3"`` or ``"mpe/simple_spread_v3"``.
    :return: name -> default, in signature order (``inspect.Parameter.empty`` for a required one).
    """
    signature = inspect.signature(scenario_module(env_id).raw_env.__init__)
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


@cache
def scenario_registration(env_id: str) -> EnvRegistration:
    """What the library knows of a scenario (its factory, teams, dynamic state for exact resume, reward scale,
    action modes), the registration :mod:`~sb3_rmarl.wrappers.mpe_registration` registers (with its batched env
    where it has one)."""
    name = normalize_env_id(env_id)
    return EnvRegistration(
        name,
        functools.partial(scenario_factory, name),
        teams=scenario_teams(name),
        env_state=MPE2_ENV_STATE,
        reward_scale=name if has_paper_scale(name) else None,
        action_modes=True,
        observation_fields=OBSERVATION_FIELDS.get(scenario_name(name)),
        one_hot_fields=ONE_HOT_FIELDS.get(scenario_name(name), ()),
    )


def make_parallel_env(env_id: str, continuous_actions: bool = True, env_kwargs: dict[str, Any] | None = None) -> Any:
    """The scenario's PettingZoo parallel env, its keyword arguments checked against its signature."""
    name = normalize_env_id(env_id)
    return _SCENARIOS[name].parallel_env(**scenario_kwargs(name, continuous_actions, env_kwargs))


def scenario_factory(env_id: str, continuous_actions: bool = True, **env_kwargs: Any) -> Any:
    """The registered factory of a scenario (``functools.partial(scenario_factory, env_id)``)."""
    return make_parallel_env(env_id, continuous_actions, env_kwargs)
