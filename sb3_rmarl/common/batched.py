"""Per-agent networks stacked into one module.

``n`` agents with their own weights are one ``BatchedLinear`` with ``weight[n, in, out]``: a single
``torch.baddbmm`` computes every agent's layer, so one forward and one backward serve the whole team
and no training step loops over agents in Python. Adam is elementwise, so one optimiser over the
stacked weights is exactly one optimiser per agent; gradient-norm clipping is the one thing that must
be done per agent (:func:`clip_grad_norm_per_agent`).

Inputs and outputs have the agent axis first: ``[n_agents, batch, features]``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import torch as th
from torch import nn

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "leaky_relu": nn.LeakyReLU,
    "silu": nn.SiLU,
}


def get_activation(name: str) -> type[nn.Module]:
    """Activation class by name (checkpoints store names, never classes)."""
    if name not in ACTIVATIONS:
        raise ValueError(f"Unknown activation_fn {name!r}; valid names: {sorted(ACTIVATIONS)}")
    return ACTIVATIONS[name]


def activation_name(activation_fn: str | type[nn.Module]) -> str:
    """Checkpoints store activations by name; accept a class too, as SB3 users pass ``nn.ReLU``."""
    if isinstance(activation_fn, str):
        get_activation(activation_fn)
        return activation_fn
    for name, cls in ACTIVATIONS.items():
        if activation_fn is cls:
            return name
    raise ValueError(f"Unsupported activation_fn {activation_fn!r}; valid names: {sorted(ACTIVATIONS)}")


class BatchedLinear(nn.Module):
    """``n_agents`` independent linear layers evaluated with one ``baddbmm``.

    Each agent's weights are initialised as ``nn.Linear`` would initialise a layer with that agent's
    own fan-in, so a batched network is distributed exactly like a list of per-agent networks.

    :param n_agents: number of stacked layers.
    :param in_features: (padded) input size shared by all agents.
    :param out_features: (padded) output size shared by all agents.
    :param fan_in: true input size of each agent, used for the initialisation bound (defaults to
        ``in_features`` for everyone).
    """

    def __init__(self, n_agents: int, in_features: int, out_features: int, fan_in: Sequence[int] | None = None):
        super().__init__()
        self.n_agents, self.in_features, self.out_features = n_agents, in_features, out_features
        self.weight = nn.Parameter(th.empty(n_agents, in_features, out_features))
        self.bias = nn.Parameter(th.empty(n_agents, 1, out_features))
        self.fan_in = list(fan_in) if fan_in is not None else [in_features] * n_agents
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # nn.Linear's default (kaiming_uniform with a=sqrt(5)) reduces to U(-1/sqrt(fan_in), 1/sqrt(fan_in))
        # for both weight and bias.
        with th.no_grad():
            for agent, fan_in in enumerate(self.fan_in):
                bound = 1.0 / math.sqrt(max(fan_in, 1))
                self.weight[agent].uniform_(-bound, bound)
                self.bias[agent].uniform_(-bound, bound)

    def forward(self, x: th.Tensor) -> th.Tensor:
        """:param x: ``[n_agents, batch, in_features]`` (a stride-0 ``expand`` is fine)."""
        return th.baddbmm(self.bias, x, self.weight)

    def extra_repr(self) -> str:
        return f"n_agents={self.n_agents}, in_features={self.in_features}, out_features={self.out_features}"


class BatchedMLP(nn.Module):
    """Per-agent MLPs, stacked: ``[n_agents, batch, in] -> [n_agents, batch, out]``.

    :param n_agents: number of agents.
    :param in_features: padded input size.
    :param out_features: padded output size.
    :param net_arch: hidden layer sizes (the paper: ``[64, 64]``).
    :param activation_fn: activation class between layers.
    :param input_mask: optional ``[n_agents, in_features]`` 0/1 mask; padded inputs are zeroed so
        that whatever sits in the padding changes nothing.
    :param output_mask: optional ``[n_agents, out_features]`` 0/1 mask; padded outputs are zeroed.
    :param fan_in: true input size per agent (initialisation of the first layer).
    """

    def __init__(
        self,
        n_agents: int,
        in_features: int,
        out_features: int,
        net_arch: Sequence[int] = (64, 64),
        activation_fn: type[nn.Module] = nn.ReLU,
        input_mask: th.Tensor | None = None,
        output_mask: th.Tensor | None = None,
        fan_in: Sequence[int] | None = None,
    ):
        super().__init__()
        self.n_agents = n_agents
        sizes = [in_features, *net_arch, out_features]
        layers: list[nn.Module] = []
        for depth, (size_in, size_out) in enumerate(zip(sizes[:-1], sizes[1:])):
            layers.append(BatchedLinear(n_agents, size_in, size_out, fan_in=fan_in if depth == 0 else None))
            if depth < len(sizes) - 2:
                layers.append(activation_fn())
        self.net = nn.Sequential(*layers)
        # Masks are buffers: they move with .to(device) and are checked by load_state_dict.
        self.register_buffer("input_mask", None if input_mask is None else input_mask[:, None, :].float())
        self.register_buffer("output_mask", None if output_mask is None else output_mask[:, None, :].float())

    def forward(self, x: th.Tensor) -> th.Tensor:
        if self.input_mask is not None:
            x = x * self.input_mask
        out = self.net(x) if th.is_grad_enabled() else self._forward_without_graph(x)
        if self.output_mask is not None:
            out = out * self.output_mask
        return out

    def _forward_without_graph(self, x: th.Tensor) -> th.Tensor:
        """The same layers without the per-module call overhead, ReLU in place (nothing keeps the graph).

        Rollouts run the actors (and RMARL's adversaries) once per env step on a batch of one: there
        the module calls cost about as much as the arithmetic (about 12% of ``_sample_action``).
        """
        out = x
        for module in self.net:
            if type(module) is BatchedLinear:
                out = th.baddbmm(module.bias, out, module.weight)
            elif type(module) is nn.ReLU:
                out = th.relu_(out)  # ``out`` is a fresh product, never the caller's tensor
            else:
                out = module(out)
        return out


def agent_grad_norms(parameters: Iterable[nn.Parameter], n_agents: int) -> th.Tensor:
    """l2 norm of each agent's gradient over all stacked parameters: ``[n_agents]``."""
    squared = None
    for param in parameters:
        if param.grad is None:
            continue
        per_agent = param.grad.reshape(n_agents, -1).pow(2).sum(dim=1)
        squared = per_agent if squared is None else squared + per_agent
    if squared is None:
        return th.zeros(n_agents)
    return squared.sqrt()


def clip_grad_norm_per_agent(parameters: Iterable[nn.Parameter], max_norm: float, n_agents: int) -> th.Tensor:
    """``clip_grad_norm_`` applied to each agent's slice of stacked parameters separately.

    Equivalent to calling ``nn.utils.clip_grad_norm_`` on every agent's own network: one agent's
    large gradient never shrinks another agent's step. Every parameter must have the agent axis first.

    :return: the per-agent gradient norms before clipping.
    """
    parameters = [param for param in parameters if param.grad is not None]
    norms = agent_grad_norms(parameters, n_agents)
    # same formula as torch.nn.utils.clip_grad_norm_
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for param in parameters:
        param.grad.mul_(scale.to(param.grad.device).view(n_agents, *([1] * (param.grad.dim() - 1))))
    return norms


def clip_flat_grad_norm_per_agent(flat_grad: th.Tensor, max_norm: float) -> th.Tensor:
    """:func:`clip_grad_norm_per_agent` for gradients kept in one ``[n_agents, parameters per agent]`` buffer.

    One norm and one scaling over the buffer instead of a few operations per parameter: the same
    result as clipping each agent's parameters (up to the summation order of the squares).

    :param flat_grad: every gradient of a module, row ``i`` holding agent ``i``'s (modified in place).
    :return: the per-agent gradient norms before clipping.
    """
    norms = th.linalg.vector_norm(flat_grad, dim=1)
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    flat_grad.mul_(scale[:, None])
    return norms
