"""Gradient attacks on a victim's observations: FGSM and PGD in the l_inf ball, two objectives.

``objective="action"`` (needs only the victim's policy): maximise how much the victim's action
distribution changes, ``sum_i KL(pi^i(o^i) || pi^i(o^i + delta^i))`` for choice distributions (the
Gumbel-Softmax head, MAPPO's categorical policy; for a MultiDiscrete agent the KL of its independent
components, the sum of theirs), the squared change of the action (or of the Gaussian mean) otherwise (the
"MAD" attack of the SA-MDP literature).

``objective="critic"`` (victims with centralized critics): each attacked agent's perturbation
minimises its own critic ``Q^i(x, a^i(o^i + delta^i), a^-i(o^-i + delta^-i))`` on the TRUE joint
observation ``x`` (the other agents' actions enter as constants), the quantity RMARL's adversary
minimises.

Steps are taken in units of the radius: ``delta <- clip(delta + step_size * sign(grad), -1, 1)``.

With ``restarts > 1`` (a stronger attack for robustness evaluation, Madry et al.'s restarts) the PGD runs
from that many independent random starts side by side (one batch), and each sample keeps, of every iterate of
every restart, the one with the best objective summed over its agents: the lowest critic value, or the
largest change of the actions. A single run returns its last iterate, as PGD does.
"""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.policies import BasePolicy

from sb3_rmarl.common.layout import AgentLayout
from sb3_rmarl.common.validation import check_integer, check_number
from sb3_rmarl.perturbations.base import Perturbation
from sb3_rmarl.perturbations.victims import SB3Victim

OBJECTIVES = ("action", "critic")
# policies whose action_probabilities are choice probabilities: the action objective is their KL
_CHOICE_HEADS = ("gumbel_softmax", "categorical")


class VictimAttack(Perturbation):
    """A perturbation computed from a victim model's outputs (the victim can be bound after construction).

    :param layout: the team layout.
    :param victim: the attacked model (an algorithm of this package, or a stock SB3 model on a single-agent
        env); can be bound later with :meth:`bind`, e.g. to attack the model an ``EvalCallback`` evaluates.
    :param radius: the ball radius ``d``.
    :param objective: ``"action"`` or ``"critic"`` (see the module docstring).
    :param agents: attacked agents (default: all).
    :param entries: the observation entries it may change (default: all; see :class:`Perturbation`).
    """

    name = "victim_attack"

    def __init__(
        self,
        layout: AgentLayout,
        victim: Any = None,
        radius: float = 1.0,
        objective: str = "action",
        agents: list[str] | None = None,
        entries: dict[str, list[int]] | None = None,
    ):
        super().__init__(layout, radius, agents, entries)
        if objective not in OBJECTIVES:
            raise ValueError(f"Unknown attack objective {objective!r}; valid objectives: {list(OBJECTIVES)}")
        self.objective = objective
        self.victim = None
        if victim is not None:
            self.bind(victim)

    def bind(self, victim: Any) -> VictimAttack:
        """Attack ``victim`` from now on; returns ``self``.

        :param victim: a model of this package, a stock SB3 model (wrapped in :class:`SB3Victim` here, as a
            team of one agent) or a :class:`CallableVictim` (gradient-free attacks only).
        """
        policy = getattr(victim, "policy", None)
        if isinstance(policy, BasePolicy) and not hasattr(policy, "actor_output"):
            victim = SB3Victim(victim)
            policy = victim.policy
        if not hasattr(policy, "actor_output"):
            raise ValueError(
                f"{self.name} attacks need a victim of sb3_rmarl (MADDPG, M3DDPG, RMARL, MAPPO), "
                f"a stock SB3 model or a CallableVictim, not {victim!r}"
            )
        victim_layout = getattr(policy, "layout", None)
        if isinstance(victim_layout, AgentLayout) and victim_layout.obs_dims != self.layout.obs_dims:
            raise ValueError(
                f"this {self.name} attack is for observation sizes {list(self.layout.obs_dims)}, "
                f"the victim {victim!r} observes {list(victim_layout.obs_dims)}"
            )
        if self.objective == "critic" and not hasattr(policy, "q_values"):
            reason = getattr(policy, "no_critic_reason", None)
            raise ValueError(
                reason or f"the critic objective needs a victim with centralized critics, {victim!r} has none"
            )
        self.victim = victim
        return self

    def _require_victim(self) -> Any:
        if self.victim is None:
            raise ValueError(f"this {self.name} attack has no victim: call attack.bind(model) first")
        return self.victim.policy

    def _joint_actions(self, probabilities: th.Tensor, others: th.Tensor) -> th.Tensor:
        """``[n_agents, batch, n_agents, act]``: critic i sees agent i's row of ``probabilities``, the others'
        rows of ``others``."""
        n_agents = self.layout.n_agents
        own_slot = th.eye(n_agents, dtype=th.bool, device=probabilities.device).view(n_agents, 1, n_agents, 1)
        return th.where(own_slot, probabilities[None], others[None])

    def _action_change(self, probabilities: th.Tensor, clean_probabilities: th.Tensor) -> th.Tensor:
        """Per sample and agent ``[batch, n_agents]``: the KL from the clean choice distribution, or the
        squared change of the action for other heads."""
        if self.victim.policy.action_head in _CHOICE_HEADS:
            # a row of per-component probabilities: summing over all its entries sums the components' KLs
            log_ratio = th.log(clean_probabilities + 1e-8) - th.log(probabilities + 1e-8)
            return (clean_probabilities * log_ratio).sum(-1)
        return (probabilities - clean_probabilities).pow(2).sum(-1)

    def _base_config(self) -> dict[str, Any]:
        return {"objective": self.objective, **super()._base_config()}


class GradientAttack(VictimAttack):
    """Projected gradient attack (PGD; FGSM is one full-size step) against ``victim``.

    :param layout: the team layout.
    :param victim: the attacked model (an algorithm of this package, or a stock SB3 model on a single-agent
        env); can be bound later with :meth:`bind`, e.g. to attack the model an ``EvalCallback`` evaluates.
    :param radius: the ball radius ``d``.
    :param objective: ``"action"`` or ``"critic"`` (see the module docstring).
    :param steps: gradient steps (PGD: 10 by default).
    :param step_size: step in units of the radius (default ``2.5 / steps``, as Madry et al.).
    :param random_start: start from a uniform point of the ball (needed by the action objective:
        its gradient is exactly zero at the clean observation).
    :param agents: attacked agents (default: all).
    :param entries: the observation entries it may change (default: all; see :class:`Perturbation`).
    :param restarts: independent random starts; above 1 each sample keeps the best iterate of all of them
        (see the module docstring; needs ``random_start``).
    """

    name = "pgd"

    def __init__(
        self,
        layout: AgentLayout,
        victim: Any = None,
        radius: float = 1.0,
        objective: str = "action",
        steps: int = 10,
        step_size: float | None = None,
        random_start: bool = True,
        agents: list[str] | None = None,
        restarts: int = 1,
        entries: dict[str, list[int]] | None = None,
    ):
        super().__init__(layout, victim, radius, objective, agents, entries)
        check_integer("attack steps", steps, 1)
        if step_size is not None:
            check_number("attack step_size", step_size, positive=True)
        self.restarts = check_integer("attack restarts", restarts, 1)
        if self.restarts > 1 and not random_start:
            raise ValueError(f"attack restarts={restarts} need random_start=True: every restart would be the same")
        self.steps, self.random_start = steps, bool(random_start)
        self.step_size = float(step_size) if step_size is not None else 2.5 / steps

    def bind(self, victim: Any) -> GradientAttack:
        """Attack ``victim`` from now on (it must be differentiable); returns ``self``."""
        if not getattr(getattr(victim, "policy", None), "differentiable", True):
            raise ValueError(
                f"{self.name} follows the victim's gradients, and {victim!r} is a black box: "
                "use {'name': 'random_search', 'objective': 'action'}"
            )
        super().bind(victim)
        return self

    def _objective(self, obs: th.Tensor, perturbed: th.Tensor, clean_probabilities: th.Tensor) -> th.Tensor:
        """The quantity the attack ascends (summed over the batch and the agents)."""
        return self._objective_per_sample(obs, perturbed, clean_probabilities).sum()

    def _objective_per_sample(self, obs: th.Tensor, perturbed: th.Tensor, clean_probabilities: th.Tensor) -> th.Tensor:
        """The objective of each sample, summed over its agents: ``[batch]``."""
        policy = self.victim.policy
        probabilities = policy.action_probabilities(policy.actor_output(perturbed))
        if self.objective == "action":
            return self._action_change(probabilities, clean_probabilities).sum(-1)
        return -policy.q_values(obs, self._joint_actions(probabilities, probabilities.detach())).sum(0)

    def delta(self, obs: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        policy = self._require_victim()
        if self.restarts > 1:
            return self._best_of_restarts(obs, generator)
        mask = self.obs_mask.to(obs.device)
        obs = obs.detach()
        if self.random_start:
            delta = (th.rand(obs.shape, generator=generator).to(obs.device) * 2.0 - 1.0) * mask
        else:
            delta = th.zeros_like(obs)
        with th.no_grad():
            clean_probabilities = policy.action_probabilities(policy.actor_output(obs))
        was_training = policy.training
        policy.set_training_mode(False)
        try:
            for _ in range(self.steps):
                delta.requires_grad_(True)
                with th.enable_grad():
                    objective = self._objective(obs, obs + self.radius * delta * mask, clean_probabilities)
                    (gradient,) = th.autograd.grad(objective, delta)
                delta = (delta.detach() + self.step_size * gradient.sign()).clamp(-1.0, 1.0) * mask
        finally:
            policy.set_training_mode(was_training)
        return delta.detach()

    def _best_of_restarts(self, obs: th.Tensor, generator: th.Generator | None) -> th.Tensor:
        """``restarts`` PGD runs side by side, as one batch of ``restarts * batch`` samples (restart-major);
        each sample keeps the iterate with the best objective over every step of every restart."""
        policy = self.victim.policy
        mask = self.obs_mask.to(obs.device)
        obs = obs.detach()
        batch = obs.shape[0]
        tiled = obs.repeat(self.restarts, *([1] * (obs.dim() - 1)))
        delta = (th.rand(tiled.shape, generator=generator).to(obs.device) * 2.0 - 1.0) * mask
        with th.no_grad():
            clean_probabilities = policy.action_probabilities(policy.actor_output(tiled))
        best = th.zeros_like(tiled)
        best_scores = th.full((tiled.shape[0],), -th.inf, device=obs.device)
        was_training = policy.training
        policy.set_training_mode(False)
        try:
            for step in range(self.steps + 1):
                delta.requires_grad_(True)
                with th.enable_grad():
                    scores = self._objective_per_sample(tiled, tiled + self.radius * delta * mask, clean_probabilities)
                    if step < self.steps:  # the last pass only scores the last iterate
                        (gradient,) = th.autograd.grad(scores.sum(), delta)
                with th.no_grad():
                    better = scores.detach() > best_scores
                    best = th.where(better.view(-1, *([1] * (obs.dim() - 1))), delta.detach(), best)
                    best_scores = th.where(better, scores.detach(), best_scores)
                if step < self.steps:
                    delta = (delta.detach() + self.step_size * gradient.sign()).clamp(-1.0, 1.0) * mask
        finally:
            policy.set_training_mode(was_training)
        # per sample, the restart whose best iterate scores highest
        chosen = best_scores.view(self.restarts, batch).argmax(dim=0)
        return best.view(self.restarts, batch, *obs.shape[1:])[chosen, th.arange(batch, device=obs.device)]

    def to_config(self) -> dict[str, Any]:
        config = {
            "name": self.name,
            "steps": self.steps,
            "step_size": self.step_size,
            "random_start": self.random_start,
            **self._base_config(),
        }
        if self.restarts > 1:  # a single run's config reads as it did before restarts existed
            config["restarts"] = self.restarts
        return config


class FGSM(GradientAttack):
    """One full-radius signed-gradient step (``steps=1``, ``step_size=1``).

    The critic objective starts at the clean observation; the action objective, whose gradient is
    zero there, starts from a small random point (``random_start`` scaled to 1% of the ball).
    """

    name = "fgsm"

    def __init__(
        self,
        layout: AgentLayout,
        victim: Any = None,
        radius: float = 1.0,
        objective: str = "action",
        agents: list[str] | None = None,
        entries: dict[str, list[int]] | None = None,
    ):
        super().__init__(
            layout,
            victim,
            radius,
            objective,
            steps=1,
            step_size=1.0,
            random_start=False,
            agents=agents,
            entries=entries,
        )

    def delta(self, obs: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        if self.objective == "critic":
            return super().delta(obs, generator)
        # a tiny random start breaks the zero gradient of the KL at the clean point; then one full step
        start = (th.rand(obs.shape, generator=generator).to(obs.device) * 2.0 - 1.0) * 0.01
        shifted = obs + self.radius * start * self.obs_mask.to(obs.device)
        return (start + super().delta(shifted, generator)).clamp(-1.0, 1.0)

    def to_config(self) -> dict[str, Any]:
        return {"name": self.name, **self._base_config()}
