"""RMARL policy: the MADDPG networks plus per-agent adversaries P^i and their targets."""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import torch as th

from sb3_rmarl.maddpg.policies import MADDPGPolicy, adam_kwargs
from sb3_rmarl.perturbations import LearnedAdversary, make_adversary_network, sample_truncated_normal
from sb3_rmarl.rmarl.remedies import AdversaryPopulation, training_perturbation_scale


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
    :param clean_observation_prob: during training, each sample is left unperturbed with this probability.
    :param random_radius: during training, each sample's perturbation is scaled by ``u ~ U(0, 1)``.
    :param adversary_population: number of past adversary snapshots kept (:class:`AdversaryPopulation`).
    :param kwargs: :class:`MADDPGPolicy` arguments.
    """

    def __init__(
        self,
        *args: Any,
        perturbation_radius: float = 1.0,
        adversary_net_arch: Sequence[int] = (64, 64),
        adversary_learning_rate: float | None = None,
        adversary_noise_std: float | None = None,
        clean_observation_prob: float = 0.0,
        random_radius: bool = False,
        adversary_population: int = 0,
        **kwargs: Any,
    ):
        self.perturbation_radius = float(perturbation_radius)
        self.adversary_net_arch = [int(size) for size in adversary_net_arch]
        self.adversary_learning_rate = adversary_learning_rate
        self.adversary_noise_std = adversary_noise_std
        self.clean_observation_prob, self.random_radius = float(clean_observation_prob), bool(random_radius)
        self.adversary_population_size = int(adversary_population)
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        # The authors' adversary is a ReLU MLP whatever the actors use.
        self.adversary = make_adversary_network(self.layout, self.adversary_net_arch, "relu")
        self.adversary_target = copy.deepcopy(self.adversary).requires_grad_(False)
        learning_rate = self.adversary_learning_rate or lr_schedule(1)
        kwargs = adam_kwargs(self.optimizer_kwargs)
        self.adversary.optimizer = th.optim.Adam(self.adversary.parameters(), lr=learning_rate, **kwargs)
        self.adversary_population = (
            AdversaryPopulation(self.adversary, self.adversary_population_size)
            if self.adversary_population_size > 0
            else None
        )

    def perturbation_direction(
        self, obs: th.Tensor, target: bool = False, network: th.nn.Module | None = None
    ) -> th.Tensor:
        """``tanh(P(o))`` (plus the training options), each entry in ``[-1, 1]``: ``[batch, n_agents, obs]``.

        :param network: another adversary module to use (a population snapshot) instead of ``P``.
        """
        return self.training_direction(self.adversary_direction(obs, target, network))

    def adversary_direction(
        self, obs: th.Tensor, target: bool = False, network: th.nn.Module | None = None
    ) -> th.Tensor:
        """``tanh(P(o))`` alone, without the training options (no random numbers drawn)."""
        adversary = network if network is not None else (self.adversary_target if target else self.adversary)
        return th.tanh(adversary(obs.transpose(0, 1)).transpose(0, 1))

    def training_direction(self, direction: th.Tensor) -> th.Tensor:
        """``direction`` with the training options applied (noise, clean samples, random radius) in
        training mode; unchanged otherwise."""
        if self.training:
            if self.adversary_noise_std is not None:
                noise = sample_truncated_normal(direction.shape, self.adversary_noise_std, -1.0, 1.0)
                direction = (direction + noise.to(direction.device)).clamp(-1.0, 1.0)
            scale = training_perturbation_scale(
                direction.shape[0], self.clean_observation_prob, self.random_radius, direction.device
            )
            if scale is not None:
                direction = direction * scale
        return direction

    def perturb(
        self,
        obs: th.Tensor,
        target: bool = False,
        reverse_gradient: bool = False,
        network: th.nn.Module | None = None,
    ) -> th.Tensor:
        """rho(o) = o + d * tanh(P(o)), inside the l_inf ball of radius d; padding untouched.

        :param reverse_gradient: negate the gradient reaching the adversary, so that the descent
            step of the actor loss is an ascent step of the adversary's (simultaneous GDA).
        :param network: perturb with this adversary module (a population snapshot) instead.
        """
        direction = self.perturbation_direction(obs, target, network)
        if reverse_gradient:
            direction = _ReverseGradient.apply(direction)
        return self.perturb_along(obs, direction)

    def perturb_along(self, obs: th.Tensor, direction: th.Tensor) -> th.Tensor:
        """``o + d * direction`` on the observation entries (padding untouched); ``direction`` in ``[-1, 1]``."""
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
            clean_observation_prob=self.clean_observation_prob,
            random_radius=self.random_radius,
            adversary_population=self.adversary_population_size,
        )
        return data
