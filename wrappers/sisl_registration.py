"""PettingZoo's SISL envs registered as ``sisl/<name>_v<N>`` where the optional ``sisl`` extra is installed.

Every SISL env of the installed PettingZoo is registered when ``sb3_rmarl.wrappers`` is imported, under
PettingZoo's module name: those of its env registry (``pettingzoo.parallel_registry``, PettingZoo >= 1.27:
``sisl/multiwalker_v10`` on 1.28, ``sisl/multiwalker_v9`` on 1.27), or on a PettingZoo without one, those its
``pettingzoo.sisl.all_modules`` lists (1.25: ``sisl/multiwalker_v9``, ``sisl/pursuit_v4``, ``sisl/waterworld_v4``).
Without the extra's Box2D (``pip install "sb3-rmarl[sisl]"``) nothing is registered and nothing fails.

What the envs are, as the joint env sees them:

- ``multiwalker``: 3 walkers (``n_walkers``), each a 31-feature Box observation and 4 joint torques in
  ``[-1, 1]``, one team; each walker's reward is the team's mean (``shared_reward=True``). With its defaults the
  episode ends for every walker at once when one falls or the package drops (``-100`` each), and is truncated
  at ``max_cycles=500`` (v10; v9 reports the time limit as a termination). With ``terminate_on_fall=False`` a
  fallen walker leaves the episode while the others go on: the registration then declares that agents leave
  (their rows zeros with an alive flag, masked out of the losses).
- ``pursuit``: image-like observations (a ``(7, 7, 3)`` grid around each pursuer): registered, and refused in
  one line when built (the per-agent MLPs take feature vectors).
- ``waterworld``: 2 pursuers (``n_pursuers``), each a 242-feature Box observation (30 sensors) and a thrust in
  ``[-1, 1]^2``, one team, truncated at ``max_cycles=500``. PettingZoo removed it in 1.26 (it needs pymunk < 7), so
  it exists only on PettingZoo 1.25: ``pip install "pettingzoo==1.25.0" "pymunk<7" box2d``.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import re
import warnings
from collections.abc import Callable
from typing import Any

import pettingzoo

from .registry import register_env

SISL_INSTALLED = importlib.util.find_spec("Box2D") is not None

ID_PREFIX = "sisl/"
# SISL envs of a PettingZoo release this project supports that newer releases dropped (waterworld: 1.25 only): the
# zoo keeps their YAML blocks on any install
DROPPED_SISL_ENV_IDS: tuple[str, ...] = ("sisl/waterworld_v4",)


def walkers_leave(env_kwargs: dict[str, Any]) -> bool:
    """multiwalker's ``terminate_on_fall=False``: a fallen walker leaves the episode while the others go on."""
    return env_kwargs.get("terminate_on_fall", True) is False


def sisl_id(pettingzoo_id: str) -> str:
    """Our id of a PettingZoo registry id: ``sisl/multiwalker-v10`` -> ``sisl/multiwalker_v10`` (its module name)."""
    return re.sub(r"-v(\d+)$", r"_v\1", pettingzoo_id)


def make_sisl_env(factory: Callable[..., Any], env_id: str, **env_kwargs: Any) -> Any:
    """One SISL parallel env from PettingZoo's factory, its keyword arguments checked first."""
    try:
        return factory(**env_kwargs)
    except TypeError as error:
        if "unexpected keyword argument" not in str(error):
            raise
        raise ValueError(f"unknown env_kwargs for {env_id!r}: {error}") from None


def pettingzoo_sisl_factories() -> dict[str, Callable[..., Any]]:
    """PettingZoo's id -> parallel env factory, for every SISL env of the installed PettingZoo."""
    registry = getattr(pettingzoo, "parallel_registry", None)
    if registry is not None:
        return {
            key: functools.partial(pettingzoo.make, "parallel", key)
            for key in sorted(registry)
            if key.startswith(ID_PREFIX)
        }
    try:  # PettingZoo <= 1.26: no registry, a module per family lists its envs
        modules = importlib.import_module("pettingzoo.sisl.all_modules").sisl_environments
    except ImportError as error:
        warnings.warn(
            f"SISL envs not registered: PettingZoo {pettingzoo.__version__}'s SISL envs do not import: {error}",
            stacklevel=3,
        )
        return {}
    return {key: modules[key].parallel_env for key in sorted(modules)}


def register_sisl() -> tuple[str, ...]:
    """Register ``sisl/<name>_v<N>`` for every SISL env of the installed PettingZoo; the ids (none without the
    extra)."""
    if not SISL_INSTALLED:
        return ()
    env_ids = []
    for pettingzoo_id, factory in pettingzoo_sisl_factories().items():
        env_id = sisl_id(pettingzoo_id)
        leave = walkers_leave if env_id.startswith(f"{ID_PREFIX}multiwalker") else False
        register_env(env_id, functools.partial(make_sisl_env, factory, env_id), agents_leave=leave)
        env_ids.append(env_id)
    return tuple(env_ids)


SISL_ENV_IDS: tuple[str, ...] = register_sisl()
