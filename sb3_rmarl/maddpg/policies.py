"""MADDPG policy: stacked per-agent actors and centralized critics, with their targets."""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from sb3_rmarl.common.action_heads import (
    ACTION_HEADS,
    actions_from_output,
    component_choices,
    component_softmax,
    masked_logits,
    register_action_components,
)
from sb3_rmarl.common.batched import BatchedMLP, activation_name, get_activation
from sb3_rmarl.common.layout import AgentLayout
from sb3_rmarl.common.one_hot import check_one_hot_inputs, decoded, one_hot_groups

# Adam's multi-tensor loop: bitwise the same updates as the per-tensor default, fewer dispatches
# (about 15% faster per step on CPU for these small networks).
ADAM_DEFAULTS: dict[str, Any] = {"foreach": True}


def adam_kwargs(optimizer_kwargs: dict[str, Any]) -> dict[str, Any]:
    """Adam's keyword arguments: ``optimizer_kwargs`` over :data:`ADAM_DEFAULTS` (``fused=True`` replaces foreach)."""
    if optimizer_kwargs.get("fused"):
        return dict(optimizer_kwargs)
    return {**ADAM_DEFAULTS, **optimizer_kwargs}


class CriticContext(NamedTuple):
    """The frozen critics' part that stays constant while only each agent's own action changes."""

    hidden: th.Tensor  # [n_agents, batch, h]: first-layer pre-activation without the own action
    own_weight: th.Tensor  # [n_agents, act, h]: critic i's first-layer rows for agent i's action


def default_action_head(action_space: spaces.Space, layout: AgentLayout) -> str:
    """The head an action space calls for: Gumbel-Softmax for discrete actions and for Box actions whose real
    entries all lie in ``[0, 1]`` (mpe2's), deterministic for any other Box."""
    if not isinstance(action_space, spaces.Box):
        return "gumbel_softmax"
    real = layout.act_mask().astype(bool)
    unit = np.all(action_space.low[real] == 0.0) and np.all(action_space.high[real] == 1.0)
    return "gumbel_softmax" if unit else "deterministic"


class MADDPGPolicy(BasePolicy):
    """Per-agent actors pi^i(o^i) and centralized critics Q^i(x, a^1..a^n), each one batched module.

    The critic of agent i sees the TRUE joint observation x (every agent's padded observation,
    concatenated) and every agent's action. All tensors given to this policy have the layout of the
    joint env: observations ``[batch, n_agents, max_obs_dim]``, actions ``[batch, n_agents, max_act_dim]``.

    :param observation_space: the joint env's observation space ``Box(n_agents, max_obs_dim)``.
    :param action_space: the joint env's action space (``Box`` or ``MultiDiscrete``).
    :param lr_schedule: learning-rate schedule of actor and critic.
    :param layout: the team's agent layout.
    :param net_arch: hidden sizes of each actor (paper: ``[64, 64]``).
    :param critic_net_arch: hidden sizes of each critic (defaults to ``net_arch``).
    :param activation_fn: activation name (``"relu"``, ``"tanh"``, ...) or class.
    :param action_head: ``"gumbel_softmax"`` (the authors': a Gumbel-Softmax sample, for discrete actions and for
        mpe2's continuous actions, which are weights in ``[0, 1]``), ``"deterministic"`` (DDPG style, Box only: a
        tanh squashed to the bounds, explored with ``action_noise``), or ``"auto"`` (default: the Gumbel-Softmax
        head for discrete actions and for Box actions in ``[0, 1]``, the deterministic head for other Box bounds).
    :param optimizer_kwargs: extra keyword arguments of Adam (besides the learning rate).
    :param one_hot_inputs: observation entries that are codes read by their largest entry, agent -> list of each
        code's entry indices (an env registration's :meth:`~sb3_rmarl.wrappers.EnvRegistration.one_hot_inputs`):
        the actors read each code as the one-hot vector of its argmax, which no perturbation smaller than half the
        code's margin changes (:mod:`sb3_rmarl.common.one_hot`). Default: none; the critics read the raw observation.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box | spaces.MultiDiscrete,
        lr_schedule: Schedule,
        layout: AgentLayout,
        net_arch: Sequence[int] = (64, 64),
        critic_net_arch: Sequence[int] | None = None,
        activation_fn: str | type[nn.Module] = "relu",
        action_head: str = "auto",
        optimizer_kwargs: dict[str, Any] | None = None,
        one_hot_inputs: dict[str, list[list[int]]] | None = None,
    ):
        super().__init__(observation_space, action_space, optimizer_kwargs=optimizer_kwargs)
        if action_head not in (*ACTION_HEADS, "auto"):
            raise ValueError(f"Unknown action_head {action_head!r}; valid heads: {[*ACTION_HEADS, 'auto']}")
        self.discrete = isinstance(action_space, spaces.MultiDiscrete)
        if action_head == "auto":
            action_head = default_action_head(action_space, layout)
        if action_head == "deterministic" and self.discrete:
            raise ValueError("action_head='deterministic' needs continuous actions; use 'gumbel_softmax'")
        for name, arch in (("net_arch", net_arch), ("critic_net_arch", critic_net_arch or net_arch)):
            if len(arch) == 0 or any(int(size) < 1 for size in arch):
                raise ValueError(f"{name} must be a non-empty list of positive layer sizes, got {list(arch)}")
        self.layout = layout
        self.net_arch = [int(size) for size in net_arch]
        self.critic_net_arch = [int(size) for size in (critic_net_arch or net_arch)]
        self.activation_fn = activation_name(activation_fn)
        self.action_head = action_head
        self.one_hot_inputs = check_one_hot_inputs(one_hot_inputs, layout)
        self.one_hot_groups = one_hot_groups(self.one_hot_inputs, layout)

        n_agents, act_dim = layout.n_agents, layout.max_act_dim
        self.register_buffer("act_mask", th.as_tensor(layout.act_mask()))
        low, high = np.zeros((n_agents, act_dim), np.float32), np.ones((n_agents, act_dim), np.float32)
        if isinstance(action_space, spaces.Box):
            low, high = action_space.low.astype(np.float32), action_space.high.astype(np.float32)
        self.register_buffer("action_low", th.as_tensor(low))
        self.register_buffer("action_high", th.as_tensor(high))
        register_action_components(self, layout)  # MultiDiscrete agents: one one-hot per component
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        layout, activation = self.layout, get_activation(self.activation_fn)
        n_agents, obs_dim, act_dim = layout.n_agents, layout.max_obs_dim, layout.max_act_dim
        self.actor = BatchedMLP(
            n_agents,
            obs_dim,
            act_dim,
            self.net_arch,
            activation,
            input_mask=th.as_tensor(layout.obs_mask()),
            fan_in=layout.obs_dims,
        )
        joint_mask = np.concatenate([layout.obs_mask().ravel(), layout.act_mask().ravel()])
        self.critic = BatchedMLP(
            n_agents,
            n_agents * (obs_dim + act_dim),
            1,
            self.critic_net_arch,
            activation,
            input_mask=th.as_tensor(np.tile(joint_mask, (n_agents, 1))),
            fan_in=[sum(layout.obs_dims) + sum(layout.act_dims)] * n_agents,
        )
        self.actor_target = copy.deepcopy(self.actor)
        self.critic_target = copy.deepcopy(self.critic)
        for target in (self.actor_target, self.critic_target):
            target.requires_grad_(False)
        kwargs = adam_kwargs(self.optimizer_kwargs)
        self.actor.optimizer = th.optim.Adam(self.actor.parameters(), lr=lr_schedule(1), **kwargs)
        self.critic.optimizer = th.optim.Adam(self.critic.parameters(), lr=lr_schedule(1), **kwargs)

    # ----- actors ------------------------------------------------------------------------------
    def actor_output(self, obs: th.Tensor, target: bool = False) -> th.Tensor:
        """Raw actor outputs (logits, or pre-tanh values): ``[batch, n_agents, max_act_dim]``."""
        actor = self.actor_target if target else self.actor
        return actor(decoded(obs, self.one_hot_groups).transpose(0, 1)).transpose(0, 1)

    def to_actions(self, raw: th.Tensor, deterministic: bool = False) -> th.Tensor:
        """Critic-side actions from raw actor outputs (see :mod:`sb3_rmarl.common.action_heads`)."""
        return actions_from_output(
            raw,
            self.action_head,
            self.act_mask,
            self.action_low,
            self.action_high,
            self.discrete,
            deterministic,
            self.component_mask,
        )

    def action_probabilities(self, raw: th.Tensor) -> th.Tensor:
        """Noise-free, differentiable actions: softmax of the logits (Gumbel head; per component for MultiDiscrete
        agents) or the deterministic action.

        Gradient attacks differentiate through this (the sampled and the argmax actions are not smooth).
        """
        if self.action_head == "gumbel_softmax":
            return component_softmax(masked_logits(raw, self.act_mask), self.component_mask)
        return self.to_actions(raw, deterministic=True)

    def to_env_actions(self, actions: th.Tensor) -> th.Tensor:
        """Critic-side actions -> what the env takes (choice indices for discrete actions: one per agent, or one
        per component, agent after agent, where agents have MultiDiscrete actions)."""
        if not self.discrete:
            return actions
        if self.component_mask is None:
            return actions.argmax(dim=-1)
        return component_choices(actions, self.component_mask, self.component_starts, self.component_slots)

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return self.to_env_actions(self.to_actions(self.actor_output(observation), deterministic))

    def forward(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return self._predict(observation, deterministic=deterministic)

    # ----- critics -----------------------------------------------------------------------------
    def q_values(self, obs: th.Tensor, joint_actions: th.Tensor, target: bool = False) -> th.Tensor:
        """Every critic on the true joint observation: ``[n_agents, batch]``.

        :param obs: true observations ``[batch, n_agents, max_obs_dim]``.
        :param joint_actions: ``[k, batch, n_agents, max_act_dim]`` with ``k == 1`` (every critic sees
            the same joint action) or ``k == n_agents`` (critic i sees its own joint action).
        """
        n_agents, batch = self.layout.n_agents, obs.shape[0]
        joint_obs = obs.reshape(1, batch, -1).expand(n_agents, -1, -1)
        flat_actions = joint_actions.reshape(joint_actions.shape[0], batch, -1).expand(n_agents, -1, -1)
        critic = self.critic_target if target else self.critic
        return critic(th.cat([joint_obs, flat_actions], dim=-1)).squeeze(-1)

    def own_action_context(self, obs: th.Tensor, fixed_actions: th.Tensor) -> CriticContext:
        """What each critic's first layer gets from everything but its OWN agent's action.

        Inner loops that only change each agent's own action (RMARL's descent-ascent steps, with the
        critics frozen) compute this once per minibatch; :meth:`q_values_with_own_actions` then adds
        the own-action term. Exactly ``q_values`` with critic i's own slot replaced, re-associated.

        :param obs: true observations ``[batch, n_agents, obs]``.
        :param fixed_actions: the other agents' actions ``[batch, n_agents, act]`` (e.g. from the buffer).
        """
        n_agents, batch = self.layout.n_agents, obs.shape[0]
        first_layer = self.critic.net[0]
        rows = self._own_action_rows()  # [n, act]: where critic i reads agent i's action
        others = th.ones(n_agents, first_layer.in_features, device=obs.device).scatter_(1, rows, 0.0)
        joint = th.cat([obs.reshape(batch, -1), fixed_actions.reshape(batch, -1)], dim=-1)
        mask = self.critic.input_mask * others[:, None, :]  # [n, 1, D]
        hidden = th.baddbmm(first_layer.bias, joint[None] * mask, first_layer.weight)
        own_weight = first_layer.weight[th.arange(n_agents, device=obs.device)[:, None], rows]  # [n, act, h]
        return CriticContext(hidden, own_weight)

    def q_values_with_own_actions(self, context: CriticContext, own_actions: th.Tensor) -> th.Tensor:
        """Critic values ``[n_agents, batch]`` from :meth:`own_action_context` and each agent's own action."""
        own = (own_actions * self.act_mask).transpose(0, 1)
        return self.critic.net[1:](th.baddbmm(context.hidden, own, context.own_weight)).squeeze(-1)

    def _own_action_rows(self) -> th.Tensor:
        """``[n_agents, max_act_dim]`` critic-input indices of agent i's own action, for critic i."""
        n_agents, act_dim = self.layout.n_agents, self.layout.max_act_dim
        agents = th.arange(n_agents, device=self.act_mask.device)[:, None]
        return n_agents * self.layout.max_obs_dim + agents * act_dim + th.arange(act_dim, device=agents.device)

    def set_training_mode(self, mode: bool) -> None:
        self.actor.train(mode)
        self.critic.train(mode)
        self.training = mode

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            layout=self.layout,
            net_arch=self.net_arch,
            critic_net_arch=self.critic_net_arch,
            activation_fn=self.activation_fn,
            action_head=self.action_head,
            optimizer_kwargs=self.optimizer_kwargs,
        )
        if self.one_hot_inputs:
            data["one_hot_inputs"] = self.one_hot_inputs
        return data
