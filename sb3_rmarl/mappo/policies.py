"""MAPPO policy: stochastic per-agent (or shared) actors and per-agent centralized value functions."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from sb3_rmarl.common.action_heads import (
    component_argmax,
    component_logits,
    component_softmax,
    masked_logits,
    register_action_components,
)
from sb3_rmarl.common.batched import BatchedLinear, BatchedMLP, activation_name, get_activation
from sb3_rmarl.common.layout import AgentLayout
from sb3_rmarl.common.one_hot import check_one_hot_inputs, decoded, one_hot_groups
from sb3_rmarl.common.validation import check_number

# the rollout buffer keeps each agent's action as one float32, which holds every whole number up to this exactly
MAX_JOINT_CHOICES = 2**24


class ValueNormalizer(nn.Module):
    """Running mean and variance of each agent's value targets (the reference's value normalisation).

    The value networks learn ``(return - mean) / std`` instead of raw returns, whose scale grows by
    orders of magnitude while the team improves (and differs between scenarios). Statistics are
    exponentially weighted with a debiasing term: with ``beta`` close to 1 they are the plain average
    of every batch seen so far. They live in buffers, so checkpoints carry them.

    :param n_agents: one set of statistics per agent.
    :param beta: weight of the past statistics per update.
    :param min_variance: lower bound of the variance (avoids dividing by ~0 before the first update).
    """

    def __init__(self, n_agents: int, beta: float = 0.99999, min_variance: float = 1e-2):
        super().__init__()
        self.beta, self.min_variance = beta, min_variance
        # float64: (1 - beta) = 1e-5 increments vanish in float32 accumulators
        self.register_buffer("running_mean", th.zeros(n_agents, dtype=th.float64))
        self.register_buffer("running_mean_sq", th.zeros(n_agents, dtype=th.float64))
        self.register_buffer("debiasing", th.zeros((), dtype=th.float64))

    @th.no_grad()
    def update(self, targets: th.Tensor, weights: th.Tensor | None = None) -> None:
        """:param targets: true-scale value targets ``[batch, n_agents]``.
        :param weights: which targets count ``[batch, n_agents]`` (where agents leave: those of agents in the
            episode); ``None``: all."""
        targets = targets.to(th.float64)
        if weights is None:
            mean, mean_sq = targets.mean(dim=0), targets.pow(2).mean(dim=0)
        else:
            weights = weights.to(th.float64)
            count = weights.sum(dim=0).clamp(min=1.0)
            mean, mean_sq = (targets * weights).sum(dim=0) / count, (targets.pow(2) * weights).sum(dim=0) / count
        self.running_mean.mul_(self.beta).add_((1.0 - self.beta) * mean)
        self.running_mean_sq.mul_(self.beta).add_((1.0 - self.beta) * mean_sq)
        self.debiasing.mul_(self.beta).add_(1.0 - self.beta)

    def mean_std(self) -> tuple[th.Tensor, th.Tensor]:
        """Per-agent ``(mean, std)`` as float32 ``[n_agents]`` (0 and 1 before the first update)."""
        if self.debiasing.item() == 0.0:
            return th.zeros_like(self.running_mean, dtype=th.float32), th.ones_like(self.running_mean, dtype=th.float32)
        mean = self.running_mean / self.debiasing
        variance = (self.running_mean_sq / self.debiasing - mean.pow(2)).clamp(min=self.min_variance)
        return mean.float(), variance.sqrt().float()

    def normalize(self, values: th.Tensor) -> th.Tensor:
        mean, std = self.mean_std()
        return (values - mean) / std

    def denormalize(self, values: th.Tensor) -> th.Tensor:
        mean, std = self.mean_std()
        return values * std + mean


def _orthogonal_init(network: BatchedMLP, output_gain: float) -> None:
    """Orthogonal weights (gain sqrt(2) between layers, ``output_gain`` at the output), zero biases.

    PPO implementations (SB3's ``ortho_init``, the MAPPO reference) start from a nearly uniform policy
    (output gain 0.01) and unit-scale values; each agent's slice is initialised like its own ``nn.Linear``.
    """
    layers = [module for module in network.net if isinstance(module, BatchedLinear)]
    with th.no_grad():
        for depth, layer in enumerate(layers):
            gain = output_gain if depth == len(layers) - 1 else math.sqrt(2.0)
            for agent in range(layer.n_agents):
                weight = th.empty(layer.out_features, layer.in_features)
                layer.weight[agent].copy_(nn.init.orthogonal_(weight, gain=gain).T)  # nn.Linear layout, transposed
            layer.bias.zero_()


class MAPPOPolicy(BasePolicy):
    """Per-agent actors pi^i(a^i | o^i) and per-agent centralized value functions V^i(x).

    The value function of agent i sees the TRUE joint observation x (every agent's padded observation,
    concatenated) and predicts agent i's (normalised) return. Discrete actions use a categorical
    distribution over each agent's own choices (one per component of a MultiDiscrete agent: its log-probability and
    entropy are the sums over them); continuous actions a diagonal Gaussian in the action box rescaled to [-1, 1]
    (state-independent log-std per agent), clipped to the box in the env.

    A sampled discrete action is one number per agent: its choice, or for a MultiDiscrete agent the index of its
    combination of choices (``numpy.ravel_multi_index`` order), which :meth:`to_env_actions` unpacks.

    With ``share_parameters`` every agent uses ONE actor and ONE value network, with a one-hot agent id
    appended to their inputs (the reference's parameter sharing for homogeneous teams); otherwise
    each agent has its own networks, stacked in one batched module.

    :param observation_space: the joint env's observation space ``Box(n_agents, max_obs_dim)``.
    :param action_space: the joint env's action space (``MultiDiscrete`` or ``Box``).
    :param lr_schedule: learning-rate schedule of the actors.
    :param layout: the team's agent layout.
    :param critic_lr_schedule: learning-rate schedule of the value networks (default: ``lr_schedule``).
    :param normalize_values: learn normalised value targets (:class:`ValueNormalizer`).
    :param net_arch: hidden sizes of each actor.
    :param critic_net_arch: hidden sizes of each value network (defaults to ``net_arch``).
    :param activation_fn: activation name (``"relu"``, ``"tanh"``, ...) or class.
    :param share_parameters: one network for all agents (with an agent-id input); ``None``: share
        when the team is homogeneous (equal observation and action sizes).
    :param ortho_init: orthogonal initialisation (see :func:`_orthogonal_init`); else ``nn.Linear``'s.
    :param log_std_init: initial log-std of the Gaussian, in the [-1, 1] action scale.
    :param optimizer_kwargs: extra keyword arguments of Adam (default ``eps=1e-5``, as SB3's PPO).
    :param one_hot_inputs: observation entries that are codes read by their largest entry, which the actors read
        decoded (as
        :class:`~sb3_rmarl.maddpg.MADDPGPolicy`'s; the value networks read the raw observation).
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.MultiDiscrete | spaces.Box,
        lr_schedule: Schedule,
        layout: AgentLayout,
        critic_lr_schedule: Schedule | None = None,
        normalize_values: bool = True,
        net_arch: Sequence[int] = (64, 64),
        critic_net_arch: Sequence[int] | None = None,
        activation_fn: str | type[nn.Module] = "relu",
        share_parameters: bool | None = None,
        ortho_init: bool = True,
        log_std_init: float = -0.5,
        optimizer_kwargs: dict[str, Any] | None = None,
        one_hot_inputs: dict[str, list[list[int]]] | None = None,
    ):
        super().__init__(observation_space, action_space, optimizer_kwargs={"eps": 1e-5, **(optimizer_kwargs or {})})
        for name, arch in (("net_arch", net_arch), ("critic_net_arch", critic_net_arch or net_arch)):
            if len(arch) == 0 or any(int(size) < 1 for size in arch):
                raise ValueError(f"{name} must be a non-empty list of positive layer sizes, got {list(arch)}")
        if share_parameters not in (None, True, False):
            raise ValueError(f"share_parameters must be True, False or None (auto), got {share_parameters!r}")
        check_number("log_std_init", log_std_init)
        self.layout = layout
        self.discrete = isinstance(action_space, spaces.MultiDiscrete)
        self.action_head = "categorical" if self.discrete else "gaussian"  # gradient attacks read this
        self.net_arch = [int(size) for size in net_arch]
        self.critic_net_arch = [int(size) for size in (critic_net_arch or net_arch)]
        self.activation_fn = activation_name(activation_fn)
        self.share_parameters = layout.is_homogeneous if share_parameters is None else share_parameters
        self.ortho_init, self.log_std_init = ortho_init, float(log_std_init)
        self.one_hot_inputs = check_one_hot_inputs(one_hot_inputs, layout)
        self.one_hot_groups = one_hot_groups(self.one_hot_inputs, layout)

        n_agents, act_dim = layout.n_agents, layout.max_act_dim
        self.register_buffer("obs_mask", th.as_tensor(layout.obs_mask()))
        self.register_buffer("act_mask", th.as_tensor(layout.act_mask()))
        self.register_buffer("agent_ids", th.eye(n_agents))
        # Gaussian actions live in [-1, 1]; the env's box is centre + half_span * action
        low, high = np.zeros((n_agents, act_dim), np.float32), np.ones((n_agents, act_dim), np.float32)
        if isinstance(action_space, spaces.Box):
            low, high = action_space.low.astype(np.float32), action_space.high.astype(np.float32)
        self.register_buffer("action_center", th.as_tensor((low + high) / 2))
        self.register_buffer("action_half_span", th.as_tensor((high - low) / 2))
        register_action_components(self, layout)
        self.register_buffer("component_strides", None, persistent=False)
        if self.component_sizes is not None:
            for name, sizes in zip(layout.names, layout.act_components or (), strict=True):
                if math.prod(sizes) > MAX_JOINT_CHOICES:
                    raise ValueError(
                        f"agent {name!r} has {math.prod(sizes)} combinations of its action components {list(sizes)}; "
                        f"MAPPO stores an agent's combination as one number and supports at most {MAX_JOINT_CHOICES}"
                    )
            # place value of each component in an agent's combination index: the product of the later sizes
            later = th.flip(th.cumprod(th.flip(self.component_sizes, [0]), dim=0), [0])
            self.component_strides = th.cat([later[1:], th.ones_like(later[:1])])
        self.value_normalizer = ValueNormalizer(n_agents) if normalize_values else None
        self._build(lr_schedule, critic_lr_schedule or lr_schedule)

    def _build(self, lr_schedule: Schedule, critic_lr_schedule: Schedule) -> None:
        layout, activation = self.layout, get_activation(self.activation_fn)
        n_agents, obs_dim, act_dim = layout.n_agents, layout.max_obs_dim, layout.max_act_dim
        n_nets = 1 if self.share_parameters else n_agents
        id_size = n_agents if self.share_parameters else 0
        self.actor = BatchedMLP(n_nets, obs_dim + id_size, act_dim, self.net_arch, activation)
        self.critic = BatchedMLP(n_nets, n_agents * obs_dim + id_size, 1, self.critic_net_arch, activation)
        if self.ortho_init:
            _orthogonal_init(self.actor, output_gain=0.01)
            _orthogonal_init(self.critic, output_gain=1.0)
        actor_parameters = list(self.actor.parameters())
        self.log_std = None
        if not self.discrete:  # agent axis first, like every stacked parameter (per-agent gradient clipping)
            self.log_std = nn.Parameter(th.full((n_nets, act_dim), self.log_std_init))
            actor_parameters.append(self.log_std)
        self.actor.optimizer = th.optim.Adam(actor_parameters, lr=lr_schedule(1), **self.optimizer_kwargs)
        self.critic.optimizer = th.optim.Adam(
            self.critic.parameters(), lr=critic_lr_schedule(1), **self.optimizer_kwargs
        )

    @property
    def n_networks(self) -> int:
        """Size of the stacked agent axis of every parameter: 1 with parameter sharing, else ``n_agents``."""
        return 1 if self.share_parameters else self.layout.n_agents

    def _stacked(self, network: BatchedMLP, inputs: th.Tensor) -> th.Tensor:
        """Run per-agent inputs ``[n_agents, batch, in]`` through separate or shared networks."""
        if not self.share_parameters:
            return network(inputs)
        n_agents, batch = inputs.shape[:2]
        ids = self.agent_ids[:, None, :].expand(-1, batch, -1)
        flat = th.cat([inputs, ids], dim=-1).reshape(1, n_agents * batch, -1)
        return network(flat).reshape(n_agents, batch, -1)

    # ----- actors ------------------------------------------------------------------------------
    def actor_output(self, obs: th.Tensor) -> th.Tensor:
        """Raw actor outputs (logits, or Gaussian means in [-1, 1] scale): ``[batch, n_agents, max_act_dim]``."""
        masked = (decoded(obs, self.one_hot_groups) * self.obs_mask).transpose(0, 1)
        return self._stacked(self.actor, masked).transpose(0, 1) * self.act_mask

    def _log_std(self) -> th.Tensor:
        return self.log_std.expand(self.layout.n_agents, -1)

    def _component_choices(self, actions: th.Tensor) -> th.Tensor:
        """Combination indices ``[..., n_agents]`` -> each component's choice ``[..., max_components, n_agents]``."""
        return (actions.long().unsqueeze(-2) // self.component_strides) % self.component_sizes

    def sample(self, raw: th.Tensor, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor]:
        """Actions (choices or combination indices ``[batch, n_agents]``, or Gaussian samples
        ``[batch, n_agents, act]``) and log-probs."""
        if self.discrete and self.component_mask is not None:
            if deterministic:
                entries = component_argmax(masked_logits(raw, self.act_mask), self.component_mask)
            else:
                logits = component_logits(masked_logits(raw, self.act_mask), self.component_mask)
                entries = th.distributions.Categorical(logits=logits).sample()
            # an agent's missing components (size 1) get choice 0: they add nothing to its combination index
            choices = (entries - self.component_starts) % self.component_sizes
            actions = (choices * self.component_strides).sum(dim=-2)
        elif self.discrete:
            logits = masked_logits(raw, self.act_mask)
            actions = logits.argmax(dim=-1) if deterministic else th.distributions.Categorical(logits=logits).sample()
        else:
            noise = 0.0 if deterministic else th.randn_like(raw) * self._log_std().exp()
            actions = (raw + noise) * self.act_mask
        log_prob, _ = self.evaluate_actions(raw, actions)
        return actions, log_prob

    def evaluate_actions(self, raw: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Each agent's log-probability of ``actions`` and its entropy: both ``[batch, n_agents]``."""
        if self.discrete and self.component_mask is not None:
            logits = component_logits(masked_logits(raw, self.act_mask), self.component_mask)
            log_probs = th.log_softmax(logits, dim=-1)  # [batch, components, n_agents, act]
            entries = self._component_choices(actions) + self.component_starts
            chosen = log_probs.gather(-1, entries.unsqueeze(-1)).squeeze(-1)
            present = self.component_mask.amax(dim=-1)  # an agent's missing components count for nothing
            entropy = -(log_probs.exp() * log_probs * self.component_mask).sum(dim=-1)
            return (chosen * present).sum(dim=-2), (entropy * present).sum(dim=-2)
        if self.discrete:
            log_probs = th.log_softmax(masked_logits(raw, self.act_mask), dim=-1)
            chosen = log_probs.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
            entropy = -(log_probs.exp() * log_probs * self.act_mask).sum(dim=-1)
            return chosen, entropy
        log_std = self._log_std()
        # diagonal Gaussian, summed over each agent's real action entries only
        log_density = -0.5 * ((actions - raw) / log_std.exp()).pow(2) - log_std - 0.5 * math.log(2 * math.pi)
        entropy = (0.5 + 0.5 * math.log(2 * math.pi) + log_std).expand_as(raw)
        return (log_density * self.act_mask).sum(dim=-1), (entropy * self.act_mask).sum(dim=-1)

    def to_env_actions(self, actions: th.Tensor) -> th.Tensor:
        """Sampled actions -> what the env takes (choices, one per component, agent after agent; or the box point,
        clipped by ``predict``/the algorithm)."""
        if self.discrete and self.component_mask is not None:
            choices = self._component_choices(actions).transpose(-1, -2).flatten(-2)
            return choices[..., self.component_slots]
        if self.discrete:
            return actions.long()
        return (self.action_center + self.action_half_span * actions) * self.act_mask

    def action_probabilities(self, raw: th.Tensor) -> th.Tensor:
        """Noise-free, differentiable action summary for gradient attacks: the choice probabilities
        (categorical; per component, concatenated, for MultiDiscrete agents) or the mean action in the env's box
        (Gaussian)."""
        if self.discrete:
            return component_softmax(masked_logits(raw, self.act_mask), self.component_mask)
        return self.to_env_actions(raw)

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        actions, _ = self.sample(self.actor_output(observation), deterministic)
        return self.to_env_actions(actions)

    def forward(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return self._predict(observation, deterministic=deterministic)

    # ----- centralized value functions -----------------------------------------------------------
    def value_outputs(self, obs: th.Tensor) -> th.Tensor:
        """Every agent's value network on the TRUE joint observation, normalised scale: ``[batch, n_agents]``."""
        n_agents, batch = self.layout.n_agents, obs.shape[0]
        joint = (obs * self.obs_mask).reshape(1, batch, -1).expand(n_agents, -1, -1)
        return self._stacked(self.critic, joint).squeeze(-1).transpose(0, 1)

    def to_true_scale(self, value_outputs: th.Tensor) -> th.Tensor:
        return value_outputs if self.value_normalizer is None else self.value_normalizer.denormalize(value_outputs)

    def to_normalized_scale(self, values: th.Tensor) -> th.Tensor:
        return values if self.value_normalizer is None else self.value_normalizer.normalize(values)

    def predict_values(self, obs: th.Tensor) -> th.Tensor:
        """Every agent's value on the true reward scale: ``[batch, n_agents]``."""
        return self.to_true_scale(self.value_outputs(obs))

    def set_training_mode(self, mode: bool) -> None:
        self.actor.train(mode)
        self.critic.train(mode)
        self.training = mode

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            layout=self.layout,
            normalize_values=self.value_normalizer is not None,
            net_arch=self.net_arch,
            critic_net_arch=self.critic_net_arch,
            activation_fn=self.activation_fn,
            share_parameters=self.share_parameters,
            ortho_init=self.ortho_init,
            log_std_init=self.log_std_init,
            optimizer_kwargs=self.optimizer_kwargs,
        )
        if self.one_hot_inputs:
            data["one_hot_inputs"] = self.one_hot_inputs
        return data
