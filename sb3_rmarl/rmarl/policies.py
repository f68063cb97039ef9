"""RMARL policy: the MADDPG networks plus per-agent adversaries P^i and their targets."""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import torch as th

from sb3_rmarl.maddpg.policies import MADDPGPolicy, adam_kwargs
from sb3_rmarl.perturbations import LearnedAdversary, make_adversary_network, sample_truncated_normal


class _ReverseGradient(th.autograd.Function):
    """Identity forward, negated gradient backward: one backward pass serves a min and a max player."""

    @staticmethod
    def forward(ctx: Any, tensor: th.Tensor) -> th.Tensor:
        return tensor.view_as(tensor)

    @staticmethod
    def backward(ctx: Any, grad_output: th.Tensor) -> th.Tensor:
        return -grad_output


class RMARLPolicy(MADDPGPolicy):
    """MADDPG policy with state adversaries: actor i acts on rho^i(o^i) = o^i + d * tanh(P^i(o^i)).

    :param perturbation_radius: ``d``, the l_inf radius in raw observation units.
    :param adversary_net_arch: hidden sizes of each adversary (paper: ``[64, 64]``, ReLU).
    :param adversary_learning_rate: Adam learning rate of the adversaries (``None``: the actors' rate).
    :param adversary_noise_std: if set, truncated-normal noise (this std, bounds ``[-1, 1]``) is added
        under the adversary's output before the clip to the ball, during training only.
    :param kwargs: :class:`MADDPGPolicy` arguments.
    """

    def __init__(
        self,
        *args: Any,
        perturbation_radius: float = 1.0,
        adversary_net_arch: Sequence[int] = (64, 64),
        adversary_learning_rate: float | None = None,
        adversary_noise_std: float | None = None,
        **kwargs: Any,
    ):
        self.perturbation_radius = float(perturbation_radius)
        self.adversary_net_arch = [int(size) for size in adversary_net_arch]
        self.adversary_learning_rate = adversary_learning_rate
        self.adversary_noise_std = adversary_noise_std
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        # The authors' adversary is a ReLU MLP whatever the actors use.
        self.adversary = make_adversary_network(self.layout, self.adversary_net_arch, "relu")
        self.adversary_target = copy.deepcopy(self.adversary).requires_grad_(False)
        learning_rate = self.adversary_learning_rate or lr_schedule(1)
        kwargs = adam_kwargs(self.optimizer_kwargs)
        self.adversary.optimizer = th.optim.Adam(self.adversary.parameters(), lr=learning_rate, **kwargs)

    def perturbation_direction(self, obs: th.Tensor, target: bool = False) -> th.Tensor:
        """``tanh(P(o))`` (plus training noise), each entry in ``[-1, 1]``: ``[batch, n_agents, obs]``."""
        adversary = self.adversary_target if target else self.adversary
        direction = th.tanh(adversary(obs.transpose(0, 1)).transpose(0, 1))
        if self.adversary_noise_std is not None and self.training:
            noise = sample_truncated_normal(direction.shape, self.adversary_noise_std, -1.0, 1.0).to(direction.device)
            direction = (direction + noise).clamp(-1.0, 1.0)
        return direction

    def perturb(self, obs: th.Tensor, target: bool = False, reverse_gradient: bool = False) -> th.Tensor:
        """rho(o) = o + d * tanh(P(o)), inside the l_inf ball of radius d; padding untouched.

        :param reverse_gradient: negate the gradient reaching the adversary, so that the descent
            step of the actor loss is an ascent step of the adversary's (simultaneous GDA).
        """
        direction = self.perturbation_direction(obs, target)
        if reverse_gradient:
            direction = _ReverseGradient.apply(direction)
        return obs + self.perturbation_radius * direction * self.actor.input_mask.transpose(0, 1)

    def set_training_mode(self, mode: bool) -> None:
        super().set_training_mode(mode)
        self.adversary.train(mode)

    def get_adversary(self) -> LearnedAdversary:
        """A frozen copy of the current adversaries, as a perturbation object (chi*)."""
        network = copy.deepcopy(self.adversary).cpu()
        return LearnedAdversary(self.layout, network, self.perturbation_radius, self.adversary_net_arch, "relu")

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            perturbation_radius=self.perturbation_radius,
            adversary_net_arch=self.adversary_net_arch,
            adversary_learning_rate=self.adversary_learning_rate,
            adversary_noise_std=self.adversary_noise_std,
        )
        return data
