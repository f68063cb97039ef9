"""M3DDPG (Li et al., 2019): MADDPG with a minimax step over the other agents' actions."""

from __future__ import annotations

from typing import Any

import torch as th
import torch.nn.functional as F

from sb3_rmarl.common.buffers import MultiAgentReplayBufferSamples
from sb3_rmarl.common.validation import check_number
from sb3_rmarl.maddpg.maddpg import MADDPG


class M3DDPG(MADDPG):
    """MADDPG where each critic judges the worst nearby actions of the OTHER agents.

    For critic i, the other agents' actions a^-i are moved one step of length ``eps`` along the
    l2-normalised gradient that lowers Q^i (each agent's action vector normalised on its own, per
    sample), as in the M3DDPG authors' code; agent i's own action is left alone. This happens in the
    critic target (``adversarial_eps_target``, their ``adv_eps_s``) and in the actor loss
    (``adversarial_eps``, their ``adv_eps``). Everything else is :class:`~sb3_rmarl.maddpg.MADDPG`.

    :param adversarial_eps: step length of the other agents' actions in the actor update (1e-3).
    :param adversarial_eps_target: step length in the critic target (1e-5).
    :param kwargs: every :class:`~sb3_rmarl.maddpg.MADDPG` argument.
    """

    def __init__(
        self,
        policy: Any,
        env: Any,
        adversarial_eps: float = 1e-3,
        adversarial_eps_target: float = 1e-5,
        **kwargs: Any,
    ):
        for name, value in (("adversarial_eps", adversarial_eps), ("adversarial_eps_target", adversarial_eps_target)):
            check_number(name, value, minimum=0)
        self.adversarial_eps, self.adversarial_eps_target = float(adversarial_eps), float(adversarial_eps_target)
        super().__init__(policy, env, **kwargs)
        self._init_kwargs.update(adversarial_eps=adversarial_eps, adversarial_eps_target=adversarial_eps_target)

    def worst_case_others(self, obs: th.Tensor, joint_actions: th.Tensor, eps: float, target: bool) -> th.Tensor:
        """Move every critic's view of the OTHER agents' actions by ``eps`` along -grad Q^i (normalised).

        :param obs: true observations ``[batch, n_agents, obs]``.
        :param joint_actions: ``[n_agents (critic), batch, n_agents, act]``; gradients through agent
            i's own slot are kept (the actor loss needs them), the step itself is a constant.
        :return: the perturbed joint actions, same shape.
        """
        n_agents = self.layout.n_agents
        probe = joint_actions.detach().requires_grad_(True)
        with th.enable_grad():
            q_values = self.policy.q_values(obs, probe, target=target)
            (gradient,) = th.autograd.grad(q_values.sum(), probe)
        # l2-normalise each agent's action gradient per sample, as tf.nn.l2_normalize(axis=1) does
        direction = -F.normalize(gradient, dim=-1, eps=1e-12)
        others = ~th.eye(n_agents, dtype=th.bool, device=obs.device).view(n_agents, 1, n_agents, 1)
        return joint_actions + eps * direction * others

    def _target_joint_actions(self, next_obs: th.Tensor, next_actions: th.Tensor) -> th.Tensor:
        joint = next_actions[None].expand(self.layout.n_agents, *next_actions.shape)
        return self.worst_case_others(next_obs, joint, self.adversarial_eps_target, target=True)

    def _joint_actions_for_actor_loss(self, batch: MultiAgentReplayBufferSamples, own_actions: th.Tensor) -> th.Tensor:
        joint = super()._joint_actions_for_actor_loss(batch, own_actions)
        return self.worst_case_others(batch.observations, joint, self.adversarial_eps, target=False)
