"""Observation perturbations: one object, used on the actor-input path in training and by a wrapper at test.

A :class:`Perturbation` maps true agent observations ``[batch, n_agents, max_obs_dim]`` (torch) to
perturbed ones, always inside the l_inf ball of radius ``d`` around the truth, in raw observation
units, on every real observation entry (padding is never touched). The paper's conventions:

- :class:`TruncatedNormal`: the authors' random noise, ``scipy.stats.truncnorm(-1/std, 1/std,
  scale=std)`` times ``d``, i.e. std ``lambda = 0.5`` truncated to ``[-1, 1]`` before the factor ``d``.
- :class:`UniformBall`: uniform in the ball.
- :class:`LearnedAdversary`: a trained perturbation network ``o + d * tanh(P(o))`` (RMARL's chi*),
  frozen; it saves and loads on its own, without pickle.

One probe is not an attack: :class:`ObservationAblation` sets chosen entries to a constant (the listener's
message zeroed, say) to measure what an agent reads from them; it has no ball (its radius is infinite).

Everything is configured from plain numbers (:func:`make_perturbation` takes a YAML-style dict).
"""

from __future__ import annotations

from typing import Any

import torch as th

from sb3_rmarl.common.layout import AgentLayout
from sb3_rmarl.common.validation import check_number


def checked_entries(layout: AgentLayout, entries: Any, what: str) -> dict[str, list[int]]:
    """``entries`` (agent -> observation indices) checked against ``layout``: known agents, each with a
    non-empty list of indices inside its observation.

    :raises ValueError: naming ``what`` and the culprit.
    """
    if not isinstance(entries, dict) or not entries:
        raise ValueError(f"{what} entries must map agent names to observation indices, got {entries!r}")
    checked = {}
    for agent, indices in entries.items():
        if agent not in layout.names:
            raise ValueError(f"{what} entries name agent {agent!r}, not in the team {list(layout.names)}")
        dim = layout.obs_dims[list(layout.names).index(agent)]
        valid = isinstance(indices, list | tuple) and len(indices) > 0
        if not (valid and all(isinstance(i, int) and not isinstance(i, bool) and 0 <= i < dim for i in indices)):
            raise ValueError(f"{what} entries of {agent!r} must be indices in [0, {dim}), got {indices!r}")
        checked[str(agent)] = [int(i) for i in indices]
    return checked


def entries_mask(layout: AgentLayout, entries: dict[str, list[int]]) -> th.Tensor:
    """``[n_agents, max_obs_dim]``: 1 at the checked ``entries``, 0 elsewhere."""
    mask = th.zeros(layout.n_agents, layout.max_obs_dim)
    for agent, indices in entries.items():
        mask[list(layout.names).index(agent), indices] = 1.0
    return mask


class Perturbation:
    """Base class: ``perturbation(obs, generator) -> perturbed obs`` inside the l_inf ball of ``radius``.

    :param radius: the ball radius ``d`` in raw observation units.
    :param layout: the team layout; padded observation entries are never perturbed.
    :param agents: names of the attacked agents (default: all); the others observe the truth.
    :param entries: agent -> the indices of its observation entries the perturbation may change (default:
        every entry), e.g. an env registration's ``fields_named("message")``: an attack on one field alone.
    """

    def __init__(
        self,
        layout: AgentLayout,
        radius: float = 1.0,
        agents: list[str] | None = None,
        entries: dict[str, list[int]] | None = None,
    ):
        self.radius = check_number("perturbation radius", radius, minimum=0)
        self.layout = layout
        self.agents = None if agents is None else [str(name) for name in agents]
        obs_mask = th.as_tensor(layout.obs_mask())
        if self.agents is not None:
            unknown = sorted(set(self.agents) - set(layout.names))
            if unknown or not self.agents:
                raise ValueError(f"attacked agents {unknown or self.agents} not in the team {list(layout.names)}")
            attacked = th.tensor([name in self.agents for name in layout.names], dtype=th.float32)
            obs_mask = obs_mask * attacked[:, None]
        self.entries = None if entries is None else checked_entries(layout, entries, "perturbation")
        if self.entries is not None:
            spared = sorted(set(self.entries) - set(self.agents or layout.names))
            if spared:
                raise ValueError(f"perturbation entries name agents {spared} that it does not attack ({self.agents})")
            obs_mask = obs_mask * entries_mask(layout, self.entries)
        self.obs_mask = obs_mask  # [n_agents, max_obs_dim]: 1 where this perturbation may act

    def _base_config(self) -> dict[str, Any]:
        config: dict[str, Any] = {"radius": self.radius}
        if self.agents is not None:
            config["agents"] = list(self.agents)
        if self.entries is not None:
            config["entries"] = {agent: list(indices) for agent, indices in self.entries.items()}
        return config

    def delta(self, obs: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        """The perturbation in units of the radius, each entry in ``[-1, 1]``."""
        raise NotImplementedError

    def __call__(self, obs: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        mask = self.obs_mask.to(obs.device)
        return obs + self.radius * self.delta(obs, generator).clamp(-1.0, 1.0) * mask

    def to_config(self) -> dict[str, Any]:
        raise NotImplementedError


class TruncatedNormal(Perturbation):
    """Zero-mean normal noise of std ``std``, truncated to ``[low, high]``, times ``radius``.

    :param std: the uncertainty level lambda (paper: 0.5).
    :param low: lower truncation bound before the factor ``radius`` (paper: -1).
    :param high: upper truncation bound before the factor ``radius`` (paper: 1).
    :param radius: the ball radius ``d``.
    :param agents: attacked agents (default: all).
    :param entries: the observation entries it may change (default: all; see :class:`Perturbation`).
    """

    def __init__(
        self,
        layout: AgentLayout,
        std: float = 0.5,
        low: float = -1.0,
        high: float = 1.0,
        radius: float = 1.0,
        agents: list[str] | None = None,
        entries: dict[str, list[int]] | None = None,
    ):
        super().__init__(layout, radius, agents, entries)
        check_number("TruncatedNormal std", std, positive=True)
        if not low < high:
            raise ValueError(f"TruncatedNormal needs low < high, got low={low!r}, high={high!r}")
        if low < -1.0 or high > 1.0:
            raise ValueError(f"TruncatedNormal bounds must lie in [-1, 1] to stay in the ball, got [{low}, {high}]")
        self.std, self.low, self.high = float(std), float(low), float(high)

    def delta(self, obs: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        return sample_truncated_normal(obs.shape, self.std, self.low, self.high, generator).to(obs.device)

    def to_config(self) -> dict[str, Any]:
        return {"name": "truncated_normal", "std": self.std, "low": self.low, "high": self.high, **self._base_config()}


class UniformBall(Perturbation):
    """Uniform noise in the l_inf ball of ``radius`` (arguments as :class:`Perturbation`)."""

    def delta(self, obs: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        return th.rand(obs.shape, generator=generator).to(obs.device) * 2.0 - 1.0

    def to_config(self) -> dict[str, Any]:
        return {"name": "uniform", **self._base_config()}


class ObservationAblation(Perturbation):
    """Chosen observation entries replaced by ``value``: a probe of what agents read from them, not an attack.

    No ball bounds it (``radius`` is infinite): the entries become ``value`` whatever they were.

    :param entries: agent -> the indices of its observation entries to replace (e.g. an env registration's
        ``fields_named("message")``).
    :param value: what they become.
    """

    def __init__(self, layout: AgentLayout, entries: dict[str, list[int]], value: float = 0.0):
        checked = checked_entries(layout, entries, "ablation")
        super().__init__(layout, float("inf"), sorted(checked), checked)
        self.value = check_number("ablation value", value)

    def __call__(self, obs: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        mask = self.obs_mask.to(obs.device, obs.dtype)  # its entries: the base class's mask
        return obs * (1.0 - mask) + self.value * mask

    def to_config(self) -> dict[str, Any]:
        return {
            "name": "ablation",
            "entries": {agent: list(indices) for agent, indices in self.entries.items()},
            "value": self.value,
        }


def sample_truncated_normal(
    shape: tuple[int, ...] | th.Size, std: float, low: float, high: float, generator: th.Generator | None = None
) -> th.Tensor:
    """Samples of N(0, std^2) conditioned on ``[low, high]``, by inverse-CDF (exact, no rejection loop)."""
    normal = th.distributions.Normal(0.0, 1.0)
    cdf_low, cdf_high = normal.cdf(th.tensor(low / std)), normal.cdf(th.tensor(high / std))
    uniform = th.rand(shape, generator=generator)
    quantile = (cdf_low + uniform * (cdf_high - cdf_low)).clamp(1e-7, 1.0 - 1e-7)
    return (normal.icdf(quantile) * std).clamp(low, high)
