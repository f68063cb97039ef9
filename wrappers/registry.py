"""Envs by id: what the library knows of an env lives with its registration.

``register_env(id, factory, teams=..., env_state=..., reward_scale=...)`` makes a PettingZoo env available by
id to everything downstream (:func:`~sb3_rmarl.wrappers.make_marl_env`, the algorithms, the robustness
evaluation, the zoo's commands and YAML blocks), as ``gymnasium.register`` does for single-agent envs. The
factory is a class or function returning a PettingZoo ``ParallelEnv`` (an AEC env is converted with
PettingZoo's own ``aec_to_parallel``), called with the env's keyword arguments. mpe2's scenarios register
themselves from mpe2's own registry (:mod:`~sb3_rmarl.wrappers.mpe`). A factory need not be registered:
``make_marl_env(my_factory)`` builds it as an env of one team.

A zoo command names a user's factory as ``--env my_pkg.envs:make_env``; :func:`resolve_env_id` imports it
(with importlib) and registers it under that id.

Exact resume: ``env_state`` (an :class:`EnvState`) captures and restores the env's dynamic state as arrays and
JSON, so that a run state (:mod:`sb3_rmarl.training.resume`) continues the env mid-episode exactly; mpe2's
scenarios register one (:mod:`~sb3_rmarl.wrappers.mpe_state`). A run state of an env without one still holds
everything else and resumes it at an episode boundary, from a fresh reset (:mod:`~sb3_rmarl.wrappers.env_state`).

Reward scales: ``reward_scale`` is the key of the env's paper reward scale in
:mod:`sb3_rmarl.common.reward_scale` (mpe2's three paper scenarios have one, a user adds one with
``register_reward_scale``); the reports show paper-scale columns only for an env registered with one
(:func:`reward_scale_of`).
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from pettingzoo.utils.conversions import aec_to_parallel
from pettingzoo.utils.env import AECEnv, ParallelEnv

from sb3_rmarl.common.layout import DEFAULT_TEAM
from sb3_rmarl.common.reward_scale import has_paper_scale, reward_scale_keys
from sb3_rmarl.common.state_codec import StateDecoder, StateEncoder
from sb3_rmarl.common.validation import describe

from .joint_env import MultiAgentJointEnv

# teams: a mapping team -> agent names, or a function of the agent names returning one
Teams = Mapping[str, Sequence[str]] | Callable[[Sequence[str]], Mapping[str, Sequence[str]]]


class EnvState(Protocol):
    """How a registered env's dynamic state is captured and restored for exact resume (``register_env``'s
    ``env_state``). Nothing is pickled: the state is JSON plus arrays.

    Both methods receive ``env``, the PettingZoo parallel env the registration's factory built for one env of
    the VecEnv (an AEC env: its ``aec_to_parallel`` conversion); ``env.unwrapped`` is the env under PettingZoo's
    wrappers. The joint env, SB3's ``Monitor`` and the PettingZoo / SuperSuit wrappers around the env are
    captured by the library (:mod:`~sb3_rmarl.wrappers.env_state`); the protocol captures what lives in the env
    itself: positions, counters, its random generators.
    """

    def capture(self, env: Any, encoder: StateEncoder) -> dict[str, Any]:
        """The env's dynamic state as a JSON-clean tree: numbers, strings, lists and dicts with string keys, and
        what ``encoder.encode(value, where)`` returns for arrays, tuples, NumPy scalars and generators (arrays go
        aside into the run state's npz). Anything else is refused with a ``ValueError`` naming the env id."""
        ...

    def restore(self, env: Any, state: dict[str, Any], decoder: StateDecoder) -> None:
        """Put ``env`` (built like the saved one, reset once) in ``state``, what :meth:`capture` returned, read back
        from JSON; ``decoder.decode(value, where)`` (or ``decoder.assign(obj, name, value, where)``, which sets a
        generator's state in place) rebuilds the encoded values."""
        ...


_ENV_STATE_METHODS = ("capture", "restore")


@dataclass(frozen=True)
class EnvRegistration:
    """One registered env.

    :param env_id: its id.
    :param factory: returns the PettingZoo env, called with the env's keyword arguments.
    :param teams: who is on which team (default: one team).
    :param env_state: how to capture and restore the env's dynamic state for exact resume (an :class:`EnvState`:
        ``capture(env, encoder)`` and ``restore(env, state, decoder)``); ``None``: run states resume the env at an
        episode boundary, from a fresh reset.
    :param reward_scale: the key of the env's paper reward scale (``sb3_rmarl.common.reward_scale``), if any;
        without one, reports have no paper-scale columns for the env.
    :param action_modes: the factory takes ``continuous_actions`` (mpe2's scenarios).
    :param batched: builds the env's batched VecEnv (``(env_id, n_envs, continuous_actions, env_kwargs,
        monitor) -> VecEnv``), if it has one.
    :param vec_env: for an env that is itself vectorised (VMAS): builds it as one VecEnv of ``n_envs`` envs
        (``(env_id, n_envs, seed, env_kwargs, monitor) -> VecEnv``, its layout carrying the teams), used by every
        ``make_marl_env`` call whatever ``batched`` says; the factory is then never called.
    :param agents_leave: agents may end before the others (PettingZoo removes them from ``env.agents``): their
        observations are then zeros, each row carries an alive flag, and the algorithms mask departed agents out
        of their losses (see :class:`~sb3_rmarl.common.AgentLayout`). Without it, agents ending apart is an error.
        A function of the env's keyword arguments where they decide it (multiwalker's ``terminate_on_fall``).
    :param observation_fields: named entries of agents' observations, agent -> field -> entry indices (e.g.
        speaker_listener's ``{"listener_0": {"message": (8, 9, 10)}}``), for diagnostics that ablate a field (the
        robustness grid's message-use table).
    :param one_hot_fields: the names of the fields that are codes read by their largest entry (speaker_listener's
        ``("goal_colour", "message")``):
        :meth:`one_hot_inputs` gives them to the policies, whose actors can decode them (``policy_kwargs=
        {"one_hot_inputs": ...}``, :mod:`sb3_rmarl.common.one_hot`).
    """

    env_id: str
    factory: Callable[..., Any]
    teams: Teams | None = None
    env_state: Any = None
    reward_scale: str | None = None
    action_modes: bool = False
    batched: Callable[..., Any] | None = None
    vec_env: Callable[..., Any] | None = None
    agents_leave: bool | Callable[[dict[str, Any]], bool] = False
    observation_fields: Mapping[str, Mapping[str, tuple[int, ...]]] | None = None
    one_hot_fields: tuple[str, ...] = ()

    def one_hot_inputs(self) -> dict[str, list[list[int]]]:
        """Agent -> the entry indices of each of its codes (``policy_kwargs={"one_hot_inputs": ...}``);
        empty where the env declares none."""
        codes: dict[str, list[list[int]]] = {}
        for field in self.one_hot_fields:
            for agent, entries in self.fields_named(field).items():
                codes.setdefault(agent, []).append(entries)
        return codes

    def fields_named(self, field: str) -> dict[str, list[int]]:
        """Agent -> the entry indices of ``field`` in its observation, for the agents whose observation has it."""
        fields = self.observation_fields or {}
        return {agent: list(named[field]) for agent, named in fields.items() if field in named}

    def leaves(self, env_kwargs: dict[str, Any]) -> bool:
        """Whether agents may leave early in the env built with ``env_kwargs``."""
        return bool(self.agents_leave(env_kwargs) if callable(self.agents_leave) else self.agents_leave)

    def team_of_each(self, names: Sequence[str]) -> tuple[str, ...]:
        """Each agent's team, in the order of ``names``."""
        return teams_per_agent(self.teams, names, self.env_id)

    def make_parallel_env(self, **kwargs: Any) -> ParallelEnv:
        """Call the factory and check what it returns (an AEC env becomes a parallel one)."""
        return as_parallel_env(self.factory(**kwargs), self.env_id)

    def make_joint_env(self, **kwargs: Any) -> MultiAgentJointEnv:
        """One joint-team env of this registration (no Monitor), its agents on their registered teams."""
        parallel_env = self.make_parallel_env(**kwargs)
        joint_env = MultiAgentJointEnv(
            parallel_env, teams=self.team_of_each(parallel_env.possible_agents), agents_leave=self.leaves(kwargs)
        )
        joint_env.env_id = self.env_id  # reports convert rewards to the paper's scale by scenario
        joint_env.env_state_protocol = self.env_state  # what run states capture the env with (env_state.py)
        return joint_env


_REGISTRY: dict[str, EnvRegistration] = {}
_ALIASES: dict[str, str] = {}


def teams_per_agent(teams: Teams | None, names: Sequence[str], env_id: str) -> tuple[str, ...]:
    """Each agent's team, in the order of ``names`` (one team without ``teams``); every agent must be on exactly
    one team."""
    if teams is None:
        return (DEFAULT_TEAM,) * len(names)
    members: dict[str, str] = {}
    for team, agents in (teams(names) if callable(teams) else teams).items():
        for name in agents:
            if name in members:
                raise ValueError(f"teams of {env_id!r}: agent {name!r} is on two teams, {members[name]!r} and {team!r}")
            members[name] = team
    unplaced = [name for name in names if name not in members]
    unknown = sorted(set(members) - set(names))
    if unplaced or unknown:
        raise ValueError(
            f"teams of {env_id!r} do not match its agents {list(names)}: "
            f"without a team {unplaced}, not agents {unknown}"
        )
    return tuple(members[name] for name in names)


def register_env(
    env_id: str,
    factory: Callable[..., Any],
    *,
    teams: Teams | None = None,
    env_state: Any = None,
    reward_scale: str | None = None,
    action_modes: bool = False,
    batched: Callable[..., Any] | None = None,
    vec_env: Callable[..., Any] | None = None,
    agents_leave: bool | Callable[[dict[str, Any]], bool] = False,
    observation_fields: Mapping[str, Mapping[str, Sequence[int]]] | None = None,
    one_hot_fields: Sequence[str] = (),
) -> EnvRegistration:
    """Register a PettingZoo env under ``env_id`` (see the module doc).

    Registering the same id again with the same factory replaces the registration's other settings;
    with another factory it is refused.
    """
    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"env id must be a non-empty string, got {describe(env_id)}")
    if not callable(factory):
        raise ValueError(
            f"factory of {env_id!r} must be a class or function returning a PettingZoo env, got {factory!r}"
        )
    if teams is not None and not (callable(teams) or isinstance(teams, Mapping)):
        raise ValueError(f"teams of {env_id!r} must be a dict team -> agent names or a function, got {teams!r}")
    if vec_env is not None and (teams is not None or batched is not None or env_state is not None):
        raise ValueError(
            f"{env_id!r}: a vec_env builder gives the env's layout, teams and state; do not pass teams, batched or "
            "env_state"
        )
    if env_state is not None and (
        isinstance(env_state, type) or not all(callable(getattr(env_state, name, None)) for name in _ENV_STATE_METHODS)
    ):
        raise ValueError(
            f"env_state of {env_id!r} must be an object with capture(env, encoder) and restore(env, state, decoder) "
            f"methods, got {describe(env_state)}"
        )
    if reward_scale is not None and not (isinstance(reward_scale, str) and has_paper_scale(reward_scale)):
        raise ValueError(
            f"reward_scale of {env_id!r} must be the key of a registered reward scale "
            f"({', '.join(reward_scale_keys())}; sb3_rmarl.common.reward_scale.register_reward_scale adds one), "
            f"got {describe(reward_scale)}"
        )
    if not (isinstance(agents_leave, bool) or callable(agents_leave)):
        raise ValueError(
            f"agents_leave of {env_id!r} must be True, False or a function of the env kwargs, got {agents_leave!r}"
        )
    fields = _check_observation_fields(env_id, observation_fields)
    named = {name for per_agent in (fields or {}).values() for name in per_agent}
    if isinstance(one_hot_fields, str) or not all(name in named for name in one_hot_fields):
        raise ValueError(
            f"one_hot_fields of {env_id!r} must be names of its observation_fields ({sorted(named)}), "
            f"got {one_hot_fields!r}"
        )
    existing = _REGISTRY.get(env_id)
    if existing is not None and existing.factory is not factory:
        raise ValueError(
            f"env id {env_id!r} is already registered with another factory ({_name(existing.factory)}); "
            "choose another id"
        )
    registration = EnvRegistration(
        env_id,
        factory,
        teams,
        env_state,
        reward_scale,
        action_modes,
        batched,
        vec_env,
        agents_leave,
        fields,
        tuple(one_hot_fields),
    )
    _REGISTRY[env_id] = registration
    return registration


def _check_observation_fields(
    env_id: str, fields: Mapping[str, Mapping[str, Sequence[int]]] | None
) -> dict[str, dict[str, tuple[int, ...]]] | None:
    if fields is None:
        return None

    def is_indices(value: Any) -> bool:
        return (
            isinstance(value, Sequence)
            and not isinstance(value, str)
            and len(value) > 0
            and all(isinstance(index, int) and not isinstance(index, bool) and index >= 0 for index in value)
        )

    if not isinstance(fields, Mapping) or not all(
        isinstance(named, Mapping) and all(isinstance(name, str) and is_indices(value) for name, value in named.items())
        for named in fields.values()
    ):
        raise ValueError(
            f"observation_fields of {env_id!r} must map agent -> field name -> non-empty entry indices (ints >= 0), "
            f"got {fields!r}"
        )
    return {str(agent): {name: tuple(value) for name, value in named.items()} for agent, named in fields.items()}


def is_cooperative(env_id: str) -> bool:
    """Whether the registered env has one team (its agents share one objective), with its default arguments."""
    registration = get_registration(env_id)
    if registration.vec_env is not None:  # a vectorised env (VMAS): one env of it has the teams in its layout
        vec_env = registration.vec_env(registration.env_id, 1, None, None, False)
        try:
            return vec_env.get_attr("agent_layout", indices=[0])[0].is_cooperative
        finally:
            vec_env.close()
    if registration.teams is None:
        return True
    if isinstance(registration.teams, Mapping):
        return len(registration.teams) == 1
    parallel_env = registration.make_parallel_env()
    try:
        return len(set(registration.team_of_each(parallel_env.possible_agents))) == 1
    finally:
        parallel_env.close()


def reward_scale_of(env_id: str) -> str | None:
    """The reward-scale key ``env_id`` is registered with (for ``sb3_rmarl.common.reward_scale``), or ``None``: an env
    registered without one, or an id that is not registered (nothing is imported or registered here)."""
    if not isinstance(env_id, str) or not is_registered(env_id):
        return None
    return get_registration(env_id).reward_scale


def register_alias(alias: str, env_id: str) -> None:
    """Another name of a registered env (mpe2's own ``mpe/<id>``); the env keeps its id."""
    if env_id not in _REGISTRY:
        raise ValueError(f"cannot alias {alias!r} to {env_id!r}: not registered")
    if _ALIASES.get(alias, env_id) != env_id or alias in _REGISTRY:
        raise ValueError(f"{alias!r} already names another env")
    _ALIASES[alias] = env_id


def registered_env_ids() -> tuple[str, ...]:
    return tuple(sorted(_REGISTRY))


def is_registered(env_id: str) -> bool:
    return env_id in _REGISTRY or env_id in _ALIASES


def get_registration(env_id: str) -> EnvRegistration:
    """The registration of ``env_id`` (a ``module:attr`` id is imported and registered first)."""
    return _REGISTRY[resolve_env_id(env_id)]


def resolve_env_id(env_id: str) -> str:
    """``env_id`` if registered; a ``my_pkg.envs:make_env`` path imported and registered under itself; else a
    ``ValueError`` that lists the registered ids (and the closest one)."""
    if not isinstance(env_id, str):
        raise ValueError(f"env must be a registered id, a 'module:attr' path or a factory, got {describe(env_id)}")
    if env_id in _REGISTRY:
        return env_id
    if env_id in _ALIASES:
        return _ALIASES[env_id]
    if ":" in env_id:
        register_env(env_id, import_factory(env_id))
        return env_id
    close = difflib.get_close_matches(env_id, list(_REGISTRY), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise ValueError(
        f"unknown env id {env_id!r}{hint}; registered ids: {', '.join(registered_env_ids())}, "
        "or give a factory as 'my_pkg.module:make_env'"
    )


def import_factory(path: str) -> Callable[..., Any]:
    """The factory ``module:attr`` names, imported with importlib (never evaluated)."""
    module_name, _, attribute = path.partition(":")
    if not module_name or not attribute:
        raise ValueError(f"env path {path!r} must be 'module:attr', e.g. 'my_pkg.envs:make_env'")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ValueError(f"env path {path!r}: module {module_name!r} does not import ({error})") from None
    factory: Any = module
    for part in attribute.split("."):
        if not hasattr(factory, part):
            raise ValueError(f"env path {path!r}: module {module_name!r} has no attribute {attribute!r}")
        factory = getattr(factory, part)
    if not callable(factory):
        raise ValueError(f"env path {path!r} names {factory!r}, which is not a class or function")
    return factory


def factory_path(factory: Callable[..., Any]) -> str | None:
    """``module:qualname`` of a factory that import can find again (run states rebuild envs from it), else ``None``."""
    module, qualname = getattr(factory, "__module__", None), getattr(factory, "__qualname__", None)
    if not module or not qualname or "<" in qualname or module == "__main__":
        return None
    try:
        found = import_factory(f"{module}:{qualname}")
    except ValueError:
        return None
    return f"{module}:{qualname}" if found is factory else None


def as_parallel_env(env: Any, source: str) -> ParallelEnv:
    """``env`` as a PettingZoo ``ParallelEnv`` (an AEC env converted by PettingZoo's ``aec_to_parallel``)."""
    if isinstance(env, ParallelEnv):
        return env
    if isinstance(env, AECEnv):
        return aec_to_parallel(env)
    raise ValueError(f"the factory of {source!r} returned {type(env).__name__}, not a PettingZoo ParallelEnv or AECEnv")


def _name(factory: Callable[..., Any]) -> str:
    return f"{getattr(factory, '__module__', '?')}.{getattr(factory, '__qualname__', repr(factory))}"
