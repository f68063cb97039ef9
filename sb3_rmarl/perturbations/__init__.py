"""Observation perturbations: one object, used on the actor-input path in training and by a wrapper at test.

Every :class:`Perturbation` maps true observations ``[batch, n_agents, max_obs_dim]`` to perturbed
ones inside the l_inf ball of radius ``d`` (raw observation units, every real entry, padding never
touched, optionally only some agents). Build them from YAML-style dicts with :func:`make_perturbation`.
"""

from __future__ import annotations

import inspect
from typing import Any

from sb3_rmarl.common.layout import AgentLayout
from sb3_rmarl.perturbations.base import (
    ObservationAblation,
    Perturbation,
    TruncatedNormal,
    UniformBall,
    sample_truncated_normal,
)
from sb3_rmarl.perturbations.gradient import FGSM, GradientAttack, VictimAttack
from sb3_rmarl.perturbations.learned import LearnedAdversary, make_adversary_network
from sb3_rmarl.perturbations.search import RandomSearchAttack
from sb3_rmarl.perturbations.victims import CallableVictim, SB3Victim, single_agent_layout

PERTURBATIONS: dict[str, type[Perturbation]] = {
    "truncated_normal": TruncatedNormal,
    "uniform": UniformBall,
    "learned_adversary": LearnedAdversary,
    "pgd": GradientAttack,
    "fgsm": FGSM,
    "random_search": RandomSearchAttack,
    "ablation": ObservationAblation,
}


def make_perturbation(config: dict[str, Any] | Perturbation, layout: AgentLayout, victim: Any = None) -> Perturbation:
    """Build a perturbation from a plain dict such as ``{"name": "truncated_normal", "std": 0.5}``.

    - ``{"name": "learned_adversary", "path": "chi.zip"}`` loads a saved adversary (chi*).
    - ``{"name": "pgd", "objective": "critic", "steps": 10}`` attacks ``victim`` (a model of this package or a
      stock SB3 model; or bind it later), as does
      the gradient-free ``{"name": "random_search", "objective": "critic", "candidates": 16, "rounds": 8}``.

    :raises ValueError: unknown name or setting, invalid value, or an adversary of another team.
    """
    if isinstance(config, Perturbation):
        return config
    if not isinstance(config, dict):
        raise ValueError(f"a perturbation is configured by a dict with a 'name', got {config!r}")
    settings = dict(config)
    name = settings.pop("name", None)
    if name not in PERTURBATIONS:
        raise ValueError(f"Unknown perturbation {name!r}; valid names: {sorted(PERTURBATIONS)}")
    if name == "learned_adversary":
        if "path" in settings:
            path = settings.pop("path")
            if settings:
                raise ValueError(f"learned_adversary from a file takes only 'path', got also {sorted(settings)}")
            adversary = LearnedAdversary.load(path)
            if not adversary.layout.observes_like(layout):
                raise ValueError(f"adversary {path!r} was trained for another team: {adversary.layout.to_dict()}")
            # it perturbs observations only: adopt this team's action mode
            return LearnedAdversary(
                layout,
                adversary.network,
                adversary.radius,
                adversary.net_arch,
                adversary.activation_fn,
                adversary.agents,
            )
        valid = {"net_arch", "activation_fn", "radius", "agents"}
        unknown = sorted(set(settings) - valid)
        if unknown:
            raise ValueError(f"unknown settings {unknown} for learned_adversary; valid: {sorted(valid | {'path'})}")
        return LearnedAdversary.from_config(layout, settings)
    cls = PERTURBATIONS[name]
    valid = set(inspect.signature(cls.__init__).parameters) - {"self", "layout", "victim"}
    unknown = sorted(set(settings) - valid)
    if unknown:
        raise ValueError(f"unknown settings {unknown} for perturbation {name!r}; valid: {sorted(valid)}")
    if issubclass(cls, VictimAttack):
        return cls(layout, victim=victim, **settings)
    return cls(layout, **settings)


__all__ = [
    "FGSM",
    "CallableVictim",
    "SB3Victim",
    "PERTURBATIONS",
    "GradientAttack",
    "RandomSearchAttack",
    "LearnedAdversary",
    "ObservationAblation",
    "Perturbation",
    "TruncatedNormal",
    "UniformBall",
    "VictimAttack",
    "make_adversary_network",
    "make_perturbation",
    "sample_truncated_normal",
    "single_agent_layout",
]
