"""A gradient-free attack: random search in the l_inf ball, using only the victim's outputs.

Gradient attacks follow the victim's gradients; a defence trained against them can flatten or obscure
those gradients without being robust (gradient masking). This attack never differentiates: it evaluates
the victim's actions (and critics) at candidate perturbations and keeps the best, so masking cannot hide
a perturbation it finds. Per sample and attacked agent it runs a (1 + lambda) evolution strategy:

1. ``candidates`` points of the ball, half of them corners (every entry at +-1, where an l_inf attack is
   often strongest), half uniform;
2. ``rounds - 1`` times: ``candidates`` mutations of the best point so far, ``best + sigma * U(-1, 1)``
   clipped to the ball, ``sigma`` shrinking from 1 by half every three rounds;

keeping at every round, for each sample and agent, the candidate with the highest score if it beats the
best so far (the clean observation scores zero change). The objectives are those of the gradient attacks,
per agent: ``"action"``, the KL change of agent i's action distribution; ``"critic"``, minus agent i's own
critic with the other agents acting on their true observations (each agent's perturbation is then chosen
independently of the others').
"""

from __future__ import annotations

from typing import Any

import torch as th

from sb3_rmarl.common.layout import AgentLayout
from sb3_rmarl.common.validation import check_integer
from sb3_rmarl.perturbations.gradient import VictimAttack


class RandomSearchAttack(VictimAttack):
    """Random search for the perturbation that changes the victim most (see the module doc).

    :param layout: the team layout.
    :param victim: the attacked model (an algorithm of this package, a stock SB3 model on a single-agent env,
        or a black-box :class:`~sb3_rmarl.perturbations.CallableVictim`), or bound later with :meth:`bind`.
    :param radius: the ball radius ``d``.
    :param objective: ``"action"`` or ``"critic"``.
    :param candidates: points evaluated per round, per sample (at least 2).
    :param rounds: rounds of the search (the first samples the ball, the others mutate the best point).
    :param agents: attacked agents (default: all).
    :param entries: the observation entries it may change (default: all; see :class:`Perturbation`).
    """

    name = "random_search"

    def __init__(
        self,
        layout: AgentLayout,
        victim: Any = None,
        radius: float = 1.0,
        objective: str = "critic",
        candidates: int = 16,
        rounds: int = 8,
        agents: list[str] | None = None,
        entries: dict[str, list[int]] | None = None,
    ):
        super().__init__(layout, victim, radius, objective, agents, entries)
        self.candidates = check_integer("random search candidates", candidates, 2)
        self.rounds = check_integer("random search rounds", rounds, 1)

    def _scores(self, obs: th.Tensor, deltas: th.Tensor, clean_probabilities: th.Tensor) -> th.Tensor:
        """Per candidate, sample and agent ``[k, batch, n_agents]``: what the attacker maximises."""
        policy = self.victim.policy
        k, batch = deltas.shape[:2]
        flat_obs = obs.unsqueeze(0).expand(k, -1, -1, -1).reshape(k * batch, *obs.shape[1:])
        clean = (
            clean_probabilities.unsqueeze(0).expand(k, -1, -1, -1).reshape(k * batch, *clean_probabilities.shape[1:])
        )
        perturbed = flat_obs + self.radius * deltas.reshape(k * batch, *obs.shape[1:])
        probabilities = policy.action_probabilities(policy.actor_output(perturbed))
        if self.objective == "action":
            scores = self._action_change(probabilities, clean)
        else:
            scores = -policy.q_values(flat_obs, self._joint_actions(probabilities, clean)).transpose(0, 1)
        return scores.reshape(k, batch, -1)

    def delta(self, obs: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        policy = self._require_victim()
        mask = self.obs_mask.to(obs.device)
        obs = obs.detach()
        batch, n_agents = obs.shape[:2]
        shape = (self.candidates, *obs.shape)
        was_training = policy.training
        policy.set_training_mode(False)
        try:
            with th.no_grad():
                clean_probabilities = policy.action_probabilities(policy.actor_output(obs))
                best = th.zeros_like(obs)
                best_scores = self._scores(obs, best.unsqueeze(0), clean_probabilities)[0]
                samples, agents = th.arange(batch, device=obs.device)[:, None], th.arange(n_agents, device=obs.device)
                for round_index in range(self.rounds):
                    noise = th.rand(shape, generator=generator).to(obs.device) * 2.0 - 1.0
                    if round_index == 0:
                        half = self.candidates // 2
                        candidates = th.cat([th.where(noise[:half] >= 0, 1.0, -1.0), noise[half:]])
                    else:
                        sigma = 2.0 ** (-(round_index - 1) / 3)
                        candidates = (best.unsqueeze(0) + sigma * noise).clamp(-1.0, 1.0)
                    candidates = candidates * mask
                    scores = self._scores(obs, candidates, clean_probabilities)  # [k, batch, n_agents]
                    top_scores, top = scores.max(dim=0)
                    chosen = candidates[top, samples, agents]  # each sample's and agent's best candidate
                    better = top_scores > best_scores
                    best = th.where(better[..., None], chosen, best)
                    best_scores = th.where(better, top_scores, best_scores)
        finally:
            policy.set_training_mode(was_training)
        return best

    def to_config(self) -> dict[str, Any]:
        return {"name": self.name, "candidates": self.candidates, "rounds": self.rounds, **self._base_config()}
