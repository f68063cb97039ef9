"""RMARL: robust MARL under adversarial state perturbations (Algorithm 1 of the paper), batched over agents."""

from __future__ import annotations

import functools
import os
from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.utils import polyak_update

from sb3_rmarl.common.action_heads import logit_regularizer
from sb3_rmarl.common.batched import clip_flat_grad_norm_per_agent
from sb3_rmarl.common.buffers import MultiAgentReplayBufferSamples
from sb3_rmarl.common.flat_adam import FlatAdam, flat_adam_unsupported
from sb3_rmarl.common.validation import check_integer, check_number
from sb3_rmarl.maddpg.maddpg import MADDPG
from sb3_rmarl.maddpg.policies import CriticContext
from sb3_rmarl.perturbations import LearnedAdversary
from sb3_rmarl.rmarl.fused_gda import FusedGDAStep, fused_gda_unsupported
from sb3_rmarl.rmarl.policies import RMARLPolicy
from sb3_rmarl.rmarl.remedies import (
    RobustnessOptions,
    critic_worst_case_direction,
    smoothness_delta,
    smoothness_penalty,
)

GDA_MODES = ("simultaneous", "alternating")
GDA_BACKENDS = ("auto", "fused", "autograd")


class RMARL(MADDPG):
    """MADDPG whose actors act on adversarially perturbed observations, trained by descent-ascent.

    Each agent i has a centralized critic Q^i on the TRUE joint observation, an actor pi^i acting on
    rho^i(o^i) = o^i + d * tanh(P^i(o^i)), and an adversary P^i that minimises Q^i. One update
    (:meth:`_train_step`) follows Algorithm 1 of the paper:

    - line 6 (rollouts): the agents act on observations perturbed by the CURRENT adversaries
      (:meth:`_actor_input` is used by ``_sample_action``); the buffer stores the true ones.
    - line 8: one minibatch, shared by every step below.
    - line 9: ``y^i = r^i + gamma * Q^i'(x', a')`` with ``a'^j = pi^j'(rho^j'(o'^j))``: target actors on
      next observations perturbed by the TARGET adversaries (:meth:`_target_actions` through
      :meth:`_actor_input` with ``target=True``).
    - line 10: one critic step (:meth:`_critic_update`, inherited).
    - lines 11-15: ``gda_steps`` descent-ascent steps on the same minibatch (:meth:`_policy_update`):
      the actor ascends Q^i(x, a^i = pi^i(rho^i(o^i)), a^-i from the buffer) (line 13; the actor loss
      also has the authors' ``1e-3 * mean(logits^2)`` term), the adversary descends on the same Q term
      (line 14).
    - lines 17-18: Polyak updates of critics, actors AND adversaries (:meth:`_update_targets`).

    ``gda_mode``:

    - ``"simultaneous"`` (default): eq. (4) and lines 13-14 as written: both players step on gradients
      of the same forward pass, one backward for all agents and both players (the adversary's
      gradient comes through a gradient-reversal on its output). It is the algorithm the paper states
      and the cheaper one.
    - ``"alternating"``: the authors' code: an actor step, then an adversary step against the refreshed
      actor (two forward and backward passes per GDA step).

    The authors update agents one after another; here all agents update together in one batched
    step (agent i+1's target does not see agent i's fresh target networks), a negligible deviation.

    :param perturbation_radius: ``d``, the l_inf radius of the perturbation in raw observation units
        (paper: 1.0); ``0`` gives MADDPG with ``gda_steps`` actor steps.
    :param gda_steps: descent-ascent steps per update (paper: 20).
    :param gda_mode: ``"simultaneous"`` or ``"alternating"``, see above.
    :param gda_backend: how a GDA step computes its gradients, the same maths either way:
        ``"fused"`` (:class:`~sb3_rmarl.rmarl.fused_gda.FusedGDAStep`: a hand-derived backward in
        preallocated buffers, one actor forward per step, Adam on one flat buffer per module
        (:class:`~sb3_rmarl.common.flat_adam.FlatAdam`), the values computed only at the first and
        last step, which are logged; about 1.8x faster per step on CPU, see ``benchmarks/gda_flops.py``),
        ``"autograd"`` (the reference: :meth:`_gda_forward` and ``backward``), or ``"auto"``
        (default: fused where it supports the policy, else autograd).
    :param adversary_learning_rate: Adam learning rate of the adversaries (default: ``learning_rate``).
    :param adversary_net_arch: hidden sizes of each adversary P^i (paper: ``[64, 64]``, ReLU).
    :param adversary_noise_std: optional truncated-normal noise (this std, bounds ``[-1, 1]``) under
        the adversary's output during training, clipped to the ball (the authors' option; off by default).
    :param clean_observation_prob: options against co-adaptation to the own adversary, all off by
        default (:mod:`sb3_rmarl.rmarl.remedies`): the probability that a training sample is shown clean;
    :param random_radius: scale each training sample's perturbation by ``u ~ U(0, 1)``;
    :param adversary_population: keep this many past adversary snapshots (one every
        ``adversary_snapshot_interval`` updates); each update the actors train against one drawn
        uniformly from them and the current adversary;
    :param adversary_snapshot_interval: updates between two snapshots;
    :param smoothness_coef: weight of the SA-PPO-style smoothness term (the squared change of the
        action distribution between ``o`` and a PGD worst case in the ball) in the actor loss;
    :param smoothness_steps: PGD steps of that worst case (once per update);
    :param smoothness_adversary_candidate: the adversary network's perturbation of the minibatch is a
        candidate worst case of the smoothness term too (the larger change per sample and agent);
    :param worst_case_steps: when > 0, the actors train against the per-sample worst case in the
        ball (this many PGD steps on their critics, once per update) instead of the adversary
        network, which goes on training against them (Madry-style adversarial training).
    :param clean_rollouts_and_targets: the rollouts (line 6) and the critics' target actions (line 9)
        use the true observations: the critics learn the unperturbed policy's values, and only the
        actors' GDA steps see perturbations.
    :param kwargs: every :class:`~sb3_rmarl.maddpg.MADDPG` argument.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": RMARLPolicy}
    policy: RMARLPolicy

    def __init__(
        self,
        policy: str | type[RMARLPolicy],
        env: Any,
        perturbation_radius: float = 1.0,
        gda_steps: int = 20,
        gda_mode: str = "simultaneous",
        gda_backend: str = "auto",
        adversary_learning_rate: float | None = None,
        adversary_net_arch: list[int] | tuple[int, ...] = (64, 64),
        adversary_noise_std: float | None = None,
        clean_observation_prob: float = 0.0,
        random_radius: bool = False,
        adversary_population: int = 0,
        adversary_snapshot_interval: int = 10,
        smoothness_coef: float = 0.0,
        smoothness_steps: int = 3,
        worst_case_steps: int = 0,
        clean_rollouts_and_targets: bool = False,
        smoothness_adversary_candidate: bool = False,
        **kwargs: Any,
    ):
        self.robustness_options = RobustnessOptions(
            clean_observation_prob,
            random_radius,
            adversary_population,
            adversary_snapshot_interval,
            smoothness_coef,
            smoothness_steps,
            worst_case_steps,
            clean_rollouts_and_targets,
            smoothness_adversary_candidate,
        )
        check_number("perturbation_radius", perturbation_radius, minimum=0)
        check_integer("gda_steps", gda_steps, 1)
        if gda_mode not in GDA_MODES:
            raise ValueError(f"Unknown gda_mode {gda_mode!r}; valid modes: {list(GDA_MODES)}")
        if gda_backend not in GDA_BACKENDS:
            raise ValueError(f"Unknown gda_backend {gda_backend!r}; valid backends: {list(GDA_BACKENDS)}")
        if adversary_learning_rate is not None:
            check_number("adversary_learning_rate", adversary_learning_rate, positive=True)
        if len(adversary_net_arch) == 0 or any(int(size) < 1 for size in adversary_net_arch):
            raise ValueError(f"adversary_net_arch must be a non-empty list of positive sizes, got {adversary_net_arch}")
        if adversary_noise_std is not None:
            check_number("adversary_noise_std", adversary_noise_std, positive=True)
        if kwargs.get("train_perturbation") is not None:
            raise ValueError("RMARL perturbs with its own adversary: use adversary_noise_std, not train_perturbation")
        self.perturbation_radius = float(perturbation_radius)
        self.gda_steps, self.gda_mode, self.gda_backend = gda_steps, gda_mode, gda_backend
        self._fused_gda: FusedGDAStep | None = None
        self._flat_adams: dict[str, tuple[th.optim.Optimizer, FlatAdam | None]] = {}
        self.adversary_settings = {
            "perturbation_radius": self.perturbation_radius,
            "adversary_net_arch": [int(size) for size in adversary_net_arch],
            "adversary_learning_rate": adversary_learning_rate,
            "adversary_noise_std": adversary_noise_std,
            "clean_observation_prob": self.robustness_options.clean_observation_prob,
            "random_radius": self.robustness_options.random_radius,
            "adversary_population": self.robustness_options.adversary_population,
        }
        self._smoothness_delta: th.Tensor | None = None
        super().__init__(policy, env, **kwargs)
        self._init_kwargs.update(
            self.adversary_settings,
            **self.robustness_options.to_dict(),
            gda_steps=gda_steps,
            gda_mode=gda_mode,
            gda_backend=gda_backend,
        )

    def _setup_model(self) -> None:
        super()._setup_model()
        # here, not in __init__: a loaded model builds its policy only now
        unsupported = fused_gda_unsupported(self.policy)
        if self.gda_backend == "fused" and unsupported is not None:
            raise ValueError(f"gda_backend='fused' does not support this policy: {unsupported}")

    def _policy_extra_kwargs(self) -> dict[str, Any]:
        return dict(self.adversary_settings)

    def _create_aliases(self) -> None:
        super()._create_aliases()
        self.adversary, self.adversary_target = self.policy.adversary, self.policy.adversary_target

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "adversary",
            "adversary_target",
            "_fused_gda",
            "_flat_adams",
            "robustness_options",
            "_smoothness_delta",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "adversary.optimizer"], variables

    # ----- Algorithm 1 ---------------------------------------------------------------------------
    def _actor_input(self, obs: th.Tensor, target: bool = False) -> th.Tensor:
        """rho(o) with the current adversary (rollouts, line 6) or the target adversary (line 9);
        ``o`` itself with ``clean_rollouts_and_targets``."""
        if self.robustness_options.clean_rollouts_and_targets:
            return obs
        return self.policy.perturb(obs, target=target)

    def _gda_forward(
        self,
        batch: MultiAgentReplayBufferSamples,
        context: CriticContext,
        reverse_gradient: bool = False,
        regularize: bool = True,
        opponent: th.nn.Module | None = None,
        actor_direction: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """Mean Q^i(x, a^i = pi^i(rho^i(o^i)), a^-i from the buffer) per agent, and the actor regulariser.

        ``context`` (:meth:`_gda_context`) holds what the frozen critics get from the true joint
        observation and the other agents' buffer actions: constant over the GDA loop, computed once.
        The regulariser is computed on a branch where the perturbation is detached, so that the
        adversary's gradient is the gradient of the Q term alone (line 14). ``opponent``: perturb with
        this population snapshot instead of the current adversary; ``actor_direction``: perturb along
        this fixed direction (the per-sample worst case, training options applied) instead.
        """
        if actor_direction is not None:
            direction = self.policy.training_direction(actor_direction)
            perturbed = self.policy.perturb_along(batch.observations, direction)
        else:
            perturbed = self.policy.perturb(batch.observations, reverse_gradient=reverse_gradient, network=opponent)
        own_actions = self.policy.to_actions(self.policy.actor_output(perturbed))
        q_values = self.policy.q_values_with_own_actions(context, own_actions)
        regularizer = None
        if regularize:
            raw = self.policy.actor_output(perturbed.detach())
            regularizer = logit_regularizer(raw, self.policy.act_mask)
        return q_values.mean(dim=1), regularizer

    def _gda_context(self, batch: MultiAgentReplayBufferSamples) -> CriticContext:
        """The critics' first-layer input from x and a^-i (the buffer's), for the whole GDA loop."""
        with th.no_grad():
            return self.policy.own_action_context(batch.observations, batch.actions)

    def _simultaneous_gda_step(
        self, batch: MultiAgentReplayBufferSamples, context: CriticContext
    ) -> tuple[th.Tensor, th.Tensor]:
        """Both players step on the gradients of one forward pass (eq. (4), lines 13-14)."""
        mean_q, regularizer = self._gda_forward(batch, context, reverse_gradient=True)
        actor_loss = self._gda_actor_loss(batch, mean_q, regularizer)
        self.actor.optimizer.zero_grad(set_to_none=True)
        self.adversary.optimizer.zero_grad(set_to_none=True)
        # actor: grad of -Q + reg (descent = ascent on Q); adversary: reversed grad of -Q = grad of +Q
        actor_loss.sum().backward()
        self._optimizer_step(self.actor)
        self._optimizer_step(self.adversary)
        return actor_loss.detach(), mean_q.detach()

    def _alternating_gda_step(
        self,
        batch: MultiAgentReplayBufferSamples,
        context: CriticContext,
        opponent: th.nn.Module | None = None,
        actor_direction: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """The authors' order: an actor step, then an adversary step against the refreshed actor.

        With ``opponent`` (a population snapshot) or ``actor_direction`` (the per-sample worst case)
        the actor steps against that perturbation; the current adversary's own ascent (line 14) goes
        on against the refreshed actor all the same.
        """
        self.adversary.requires_grad_(False)
        mean_q, regularizer = self._gda_forward(batch, context, opponent=opponent, actor_direction=actor_direction)
        self.adversary.requires_grad_(True)
        actor_loss = self._gda_actor_loss(batch, mean_q, regularizer)
        self._optimizer_step(self.actor, actor_loss.sum())
        self.actor.requires_grad_(False)
        adversary_q, _ = self._gda_forward(batch, context, regularize=False)
        self.actor.requires_grad_(True)
        self._check_finite("GDA adversary loss", adversary_q)
        self._optimizer_step(self.adversary, adversary_q.sum())
        return actor_loss.detach(), mean_q.detach()

    def _gda_actor_loss(
        self, batch: MultiAgentReplayBufferSamples, mean_q: th.Tensor, regularizer: th.Tensor
    ) -> th.Tensor:
        """Line 13's actor loss per agent: ``-Q + 1e-3 * mean(logits^2)`` (+ the smoothness term when on)."""
        actor_loss = -mean_q + self.actor_regularization * regularizer
        if self._smoothness_delta is not None:
            penalty = smoothness_penalty(self.policy, batch.observations, self._smoothness_delta)
            actor_loss = actor_loss + self.robustness_options.smoothness_coef * penalty
        self._check_finite("GDA actor loss", actor_loss)
        return actor_loss

    def _fused_gda_step(self) -> FusedGDAStep | None:
        """The fused GDA step for the current policy, or ``None`` where the autograd reference runs."""
        if self.gda_backend == "autograd" or fused_gda_unsupported(self.policy) is not None:
            return None
        if self._fused_gda is None or self._fused_gda.policy is not self.policy:
            self._fused_gda = FusedGDAStep(self.policy, self.actor_regularization)
        return self._fused_gda

    def _fused_optimizer_step(self, name: str, flat_grad: th.Tensor) -> None:
        """Adam on the fused step's gradient buffer of ``self.<name>`` (``"actor"`` or ``"adversary"``).

        :class:`~sb3_rmarl.common.flat_adam.FlatAdam` (the same updates in one pass per Adam operation)
        where it supports the optimiser, else the optimiser's own ``step``.
        """
        module = getattr(self, name)
        cached = self._flat_adams.get(name)
        if cached is None or cached[0] is not module.optimizer:  # (re)built with the model or its optimiser
            supported = flat_adam_unsupported(module, module.optimizer) is None
            cached = self._flat_adams[name] = (
                module.optimizer,
                FlatAdam(module, module.optimizer) if supported else None,
            )
        flat_adam = cached[1]
        if flat_adam is None:
            module.optimizer.step()
        else:
            flat_adam.step(flat_grad)

    def _fused_gda_iteration(
        self,
        fused: FusedGDAStep,
        opponent: th.nn.Module | None = None,
        actor_direction: th.Tensor | None = None,
        observations: th.Tensor | None = None,
        values: bool = True,
    ) -> tuple[th.Tensor | None, th.Tensor | None]:
        """One GDA step of ``gda_mode`` with :class:`FusedGDAStep` (prepared); actor losses and mean Q^i.

        The optimiser steps are :meth:`_optimizer_step`'s (per-agent clipping, then Adam), the clipping
        done on the step's one gradient buffer per module. With ``opponent`` or ``actor_direction`` the
        step alternates, as :meth:`_alternating_gda_step` does. Without ``values`` the step computes
        the same gradients but neither loss (``None, None``); what it checks for non-finite numbers
        before the weights change is then the gradient norms instead of the losses. ``observations``
        (the minibatch's) are needed only with the smoothness term, whose actor gradient autograd adds
        to the fused one.
        """
        simultaneous = self.gda_mode == "simultaneous" and opponent is None and actor_direction is None
        mean_q, _, actor_loss = fused.step(
            actor_grads=True,
            adversary_grads=simultaneous,
            regularize=True,
            opponent=opponent,
            fixed_direction=actor_direction,
            values=values,
        )
        if self._smoothness_delta is not None:
            smoothness = self._add_smoothness_gradient(observations)
            actor_loss = None if actor_loss is None else actor_loss + smoothness
        if values:
            self._check_finite("GDA actor loss", actor_loss)
        actor_norms = clip_flat_grad_norm_per_agent(fused.actor_flat_grad, self.max_grad_norm)
        if not values:
            self._check_finite("GDA actor gradient norm", actor_norms)
        self._fused_optimizer_step("actor", fused.actor_flat_grad)
        if not simultaneous:  # the authors' order: the adversary against the refreshed actor
            adversary_q, _, _ = fused.step(actor_grads=False, adversary_grads=True, regularize=False, values=values)
            if values:
                self._check_finite("GDA adversary loss", adversary_q)
        adversary_norms = clip_flat_grad_norm_per_agent(fused.adversary_flat_grad, self.max_grad_norm)
        if not values:
            self._check_finite("GDA adversary gradient norm", adversary_norms)
        self._fused_optimizer_step("adversary", fused.adversary_flat_grad)
        return actor_loss, mean_q

    def _add_smoothness_gradient(self, observations: th.Tensor) -> th.Tensor:
        """Add the weighted smoothness term's actor gradient to the fused step's (the actor's ``.grad``
        are views of its buffer, so the per-agent clipping sees the sum); returns the term per agent.

        The term is the same as in :meth:`_gda_actor_loss`; it draws no random numbers, so both paths
        keep the same random stream.
        """
        penalty = smoothness_penalty(self.policy, observations, self._smoothness_delta)
        weighted = self.robustness_options.smoothness_coef * penalty
        parameters = list(self.actor.parameters())
        for parameter, gradient in zip(parameters, th.autograd.grad(weighted.sum(), parameters)):
            parameter.grad.add_(gradient)
        return weighted.detach()

    def _policy_update(self, batch: MultiAgentReplayBufferSamples) -> dict[str, th.Tensor]:
        """Lines 11-15: ``gda_steps`` descent-ascent steps of actors and adversaries on one minibatch."""
        options, population = self.robustness_options, self.policy.adversary_population
        opponent = population.draw() if population is not None else None
        if options.smoothness_coef > 0:  # the worst case of this minibatch, for the whole GDA loop
            candidate = None
            if options.smoothness_adversary_candidate:  # the adversary's own rho(o) - o (no training options)
                with th.no_grad():
                    candidate = (
                        self.policy.perturb_along(
                            batch.observations, self.policy.adversary_direction(batch.observations)
                        )
                        - batch.observations
                    )
            self._smoothness_delta = smoothness_delta(
                self.policy, batch.observations, self.perturbation_radius, options.smoothness_steps, candidate
            )
        context = self._gda_context(batch)
        fused = self._fused_gda_step()
        if fused is not None:
            fused.prepare(batch.observations, context)
        worst_case = None
        if options.worst_case_steps > 0:  # against the actors as they start this update
            if fused is not None:
                worst_case = fused.worst_case_direction(options.worst_case_steps)
            else:
                worst_case = critic_worst_case_direction(
                    self.policy, batch.observations, context, options.worst_case_steps
                )
        if fused is not None:
            gda_step = functools.partial(self._fused_gda_iteration, fused, opponent, worst_case, batch.observations)
        elif opponent is not None or worst_case is not None:
            gda_step = functools.partial(
                self._alternating_gda_step, batch, context, opponent=opponent, actor_direction=worst_case
            )
        else:
            step = self._simultaneous_gda_step if self.gda_mode == "simultaneous" else self._alternating_gda_step
            gda_step = functools.partial(step, batch, context)
        first_q = None
        try:
            for index in range(self.gda_steps):
                if fused is not None:  # only the first and the last step's values are logged: the others skip them
                    actor_loss, mean_q = gda_step(values=index in (0, self.gda_steps - 1))
                else:
                    actor_loss, mean_q = gda_step()
                first_q = mean_q if first_q is None else first_q
        finally:
            self._smoothness_delta = None
            if fused is not None:  # the gradients are views of the fused step's buffers: none outlives the update
                self.actor.optimizer.zero_grad(set_to_none=True)
                self.adversary.optimizer.zero_grad(set_to_none=True)
        if population is not None and (self._n_updates + 1) % options.adversary_snapshot_interval == 0:
            population.add(self.adversary)
        return {"actor_loss": actor_loss, "q_value": mean_q, "q_value_first_gda_step": first_q}

    def _update_targets(self) -> None:
        """Lines 17-18: Polyak updates of critics, actors and adversaries."""
        super()._update_targets()
        polyak_update(self.adversary.parameters(), self.adversary_target.parameters(), self.tau)

    # ----- chi* ------------------------------------------------------------------------------------
    def get_adversary(self) -> LearnedAdversary:
        """The learned adversary chi* as a frozen perturbation object (usable on any model)."""
        return self.policy.get_adversary()

    def save_adversary(self, path: str | os.PathLike) -> None:
        """Save chi* alone (pickle-free zip); load it with :func:`load_adversary`."""
        self.get_adversary().save(path)


def load_adversary(path: str | os.PathLike, device: th.device | str = "cpu") -> LearnedAdversary:
    """Load a chi* saved by :meth:`RMARL.save_adversary`: exactly the saved weights."""
    return LearnedAdversary.load(path, device=device)
