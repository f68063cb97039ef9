"""Options of RMARL against co-adaptation to its own adversary.

A faithful RMARL run is best under the one deterministic adversary it trained with, and no better
(or worse) than MADDPG under attacks it never saw: the actor learns to decode a single perturbation
pattern. Each option below attacks one cause; all are off by default (the paper's algorithm), each
is a constructor argument of :class:`~sb3_rmarl.rmarl.RMARL` and a YAML variant (``rmarl.yml``):

- ``clean_observation_prob``: each training sample is shown clean with this probability (the actor
  cannot rely on the perturbation being there; the adversary gets no gradient from those samples).
- ``random_radius``: each training sample's perturbation is scaled by ``u ~ U(0, 1)`` (a random
  radius in ``[0, d]``), so its size carries no information.
- ``adversary_population``: keep that many past adversary snapshots (one every
  ``adversary_snapshot_interval`` updates) and, per update, let the actors train against one drawn
  uniformly from the snapshots and the current adversary (league style); the current adversary keeps
  training against the actors.
- ``smoothness_coef``: an SA-PPO-style regulariser: the squared change of the actor's (noise-free)
  action distribution between ``o`` and ``o + delta``, ``delta`` the worst case in the ball found by
  ``smoothness_steps`` PGD steps once per update, added to every GDA step's actor loss. With
  ``smoothness_adversary_candidate`` the adversary network's own perturbation is a candidate worst case
  too (per sample and agent, the larger change of the two): the actors train on ``rho(o)``, and without
  it they can be flat around ``o`` where the PGD search looks and still decode the perturbation
  (measured: docs/results/robustness_simple_spread.md).
- ``worst_case_steps``: the actors train against the per-sample worst case in the ball, found by this
  many PGD steps on their own critics once per update (Madry-style adversarial training), instead of
  against the adversary network: a fresh worst case per sample and update leaves no fixed pattern to
  decode. The adversary network still trains against the actors (it stays the critics' target-side
  adversary, line 9, and is the run's chi*).
- ``clean_rollouts_and_targets``: the rollouts (line 6) and the critics' target actions (line 9) use
  the true observations, so the critics learn the values of the unperturbed joint policy (MADDPG's
  critics and data) and perturbations enter the actors' GDA steps only. It separates the cost of
  training the actors for the worst case from the cost of adversarial data in the critics: with
  ``worst_case_steps`` it is adversarial training of the actors against clean critics.

With ``adversary_noise_std`` (noise under the adversary's output, the authors' option) these make the
"stochastic adversary". They act inside the updates (the policy's training mode), as that noise does;
rollouts act on the current adversary's perturbation (clean with ``clean_rollouts_and_targets``). All run
the fused GDA step (:mod:`~sb3_rmarl.rmarl.fused_gda`), the adversary noise and the worst case's PGD included;
the smoothness term's actor gradient (its PGD worst case once per update, the term at every GDA step) comes
from autograd and is added to the fused step's.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass
from typing import Any

import torch as th
from torch import nn

from sb3_rmarl.common.validation import check_bool, check_integer, check_number, check_probability

# The recommended robust configuration: the actors train against the per-sample worst case on their critics
# on half the samples, and the critics learn from clean rollouts and targets. Chosen on the robustness matrices
# (results/robustness/, docs/results/), which say on which scenarios it meets the bar and on which it does not.
# YAML variant `robust` (= `worst_case_clean_critic`).
RECOMMENDED_OPTIONS: dict[str, Any] = {
    "clean_observation_prob": 0.5,
    "worst_case_steps": 5,
    "clean_rollouts_and_targets": True,
}


@dataclass(frozen=True)
class RobustnessOptions:
    """The anti-co-adaptation options of RMARL (see the module doc); the defaults are the paper's algorithm."""

    clean_observation_prob: float = 0.0
    random_radius: bool = False
    adversary_population: int = 0
    adversary_snapshot_interval: int = 10
    smoothness_coef: float = 0.0
    smoothness_steps: int = 3
    worst_case_steps: int = 0
    clean_rollouts_and_targets: bool = False
    smoothness_adversary_candidate: bool = False

    def __post_init__(self) -> None:
        check_probability("clean_observation_prob", self.clean_observation_prob)
        for name in ("random_radius", "clean_rollouts_and_targets", "smoothness_adversary_candidate"):
            check_bool(name, getattr(self, name))
        if self.smoothness_adversary_candidate and not self.smoothness_coef > 0:
            raise ValueError("smoothness_adversary_candidate needs the smoothness term: set smoothness_coef > 0")
        for name in ("adversary_population", "adversary_snapshot_interval", "smoothness_steps", "worst_case_steps"):
            check_integer(name, getattr(self, name), 0 if name in ("adversary_population", "worst_case_steps") else 1)
        check_number("smoothness_coef", self.smoothness_coef, minimum=0)
        if self.adversary_population > 0 and self.worst_case_steps > 0:
            raise ValueError(
                "adversary_population and worst_case_steps both choose what the actors train against: set one of them"
            )

    @property
    def active(self) -> bool:
        """Whether any option departs from the paper's algorithm."""
        return (
            self.clean_observation_prob > 0
            or self.random_radius
            or self.adversary_population > 0
            or self.smoothness_coef > 0
            or self.worst_case_steps > 0
            or self.clean_rollouts_and_targets
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def training_perturbation_scale(
    batch_size: int, clean_observation_prob: float, random_radius: bool, device: th.device
) -> th.Tensor | None:
    """Per-sample factor ``[batch, 1, 1]`` on the perturbation direction: 0 for a clean sample, ``u`` for a
    random radius; ``None`` when neither option is on (the paper's perturbation, untouched)."""
    if clean_observation_prob <= 0 and not random_radius:
        return None
    scale = th.ones(batch_size, 1, 1, device=device)
    if random_radius:
        scale = th.rand(batch_size, 1, 1, device=device)
    if clean_observation_prob > 0:
        scale = scale * (th.rand(batch_size, 1, 1, device=device) >= clean_observation_prob)
    return scale


class AdversaryPopulation(nn.Module):
    """Past snapshots of the adversaries, in a ring of ``size`` slots (saved with the policy).

    The slots are allocated up front so that a checkpoint's tensors always have the same names and
    shapes; ``filled`` says how many hold a snapshot.

    :param adversary: the adversaries (one batched module); its architecture is copied.
    :param size: number of snapshots kept.
    """

    def __init__(self, adversary: nn.Module, size: int):
        super().__init__()
        self.snapshots = nn.ModuleList(copy.deepcopy(adversary).requires_grad_(False) for _ in range(size))
        self.register_buffer("filled", th.zeros((), dtype=th.long))
        self.register_buffer("next_slot", th.zeros((), dtype=th.long))

    def add(self, adversary: nn.Module) -> None:
        """Copy the current adversaries into the next slot (the oldest snapshot goes first)."""
        slot = int(self.next_slot)
        self.snapshots[slot].load_state_dict(adversary.state_dict())
        self.next_slot.fill_((slot + 1) % len(self.snapshots))
        self.filled.fill_(min(int(self.filled) + 1, len(self.snapshots)))

    def draw(self) -> nn.Module | None:
        """One of the snapshots or (``None``) the current adversary, uniformly."""
        choice = int(th.randint(int(self.filled) + 1, ()))
        return None if choice == int(self.filled) else self.snapshots[choice]


def smoothness_delta(
    policy: Any, obs: th.Tensor, radius: float, steps: int, candidate: th.Tensor | None = None
) -> th.Tensor:
    """The worst-case ``delta`` (l_inf ball of ``radius``, padding untouched) for the actor's smoothness:
    ``steps`` signed-gradient ascent steps (step ``2.5 * radius / steps``) on the squared change of the
    action distribution, from a uniform random start. With ``candidate`` (a ``delta`` in the ball, e.g.
    the adversary's perturbation), each sample and agent keeps whichever of the two changes its action
    distribution more. Computed without touching any gradient."""
    mask = policy.actor.input_mask.transpose(0, 1)
    with th.no_grad():
        reference = policy.action_probabilities(policy.actor_output(obs))
    delta = (th.rand_like(obs) * 2 - 1) * radius * mask
    step_size = 2.5 * radius / steps
    for _ in range(steps):
        delta.requires_grad_(True)
        change = policy.action_probabilities(policy.actor_output(obs + delta)) - reference
        # the gradient with respect to delta alone: the networks' .grad stay untouched
        (gradient,) = th.autograd.grad(change.pow(2).sum(), delta)
        with th.no_grad():
            delta = ((delta + step_size * gradient.sign()).clamp(-radius, radius) * mask).detach()
    if candidate is not None:
        with th.no_grad():
            change = [
                (policy.action_probabilities(policy.actor_output(obs + shift)) - reference).pow(2).sum(dim=-1)
                for shift in (delta, candidate)
            ]
            delta = th.where((change[1] > change[0]).unsqueeze(-1), candidate, delta)
    return delta


def smoothness_penalty(policy: Any, obs: th.Tensor, delta: th.Tensor) -> th.Tensor:
    """Per-agent mean squared change of the action distribution between ``o`` and ``o + delta``: ``[n_agents]``."""
    clean = policy.action_probabilities(policy.actor_output(obs))
    shifted = policy.action_probabilities(policy.actor_output(obs + delta))
    return (shifted - clean).pow(2).sum(dim=-1).mean(dim=0)


def critic_worst_case_direction(policy: Any, obs: th.Tensor, context: Any, steps: int) -> th.Tensor:
    """Per-sample worst case of each actor's input: the direction ``u`` (``o + d * u``, ``u`` in
    ``[-1, 1]``, padding untouched) minimising the agent's own critic ``Q^i(x, pi^i(o^i + d u^i), a^-i)``
    (``context``: the true joint observation and the buffer's other actions, as in the GDA loop).

    ``steps`` signed-gradient descent steps on Q (step ``2.5 / steps``, Madry et al.) from a uniform
    random start: the quantity RMARL's adversary network amortises, solved per sample instead.
    Computed without touching any network's gradient.
    """
    mask = policy.actor.input_mask.transpose(0, 1)
    direction = (th.rand_like(obs) * 2 - 1) * mask
    step_size = 2.5 / steps
    for _ in range(steps):
        direction.requires_grad_(True)
        own_actions = policy.to_actions(policy.actor_output(policy.perturb_along(obs, direction)))
        q_values = policy.q_values_with_own_actions(context, own_actions)
        (gradient,) = th.autograd.grad(q_values.sum(), direction)
        with th.no_grad():
            direction = ((direction - step_size * gradient.sign()).clamp(-1.0, 1.0) * mask).detach()
    return direction
