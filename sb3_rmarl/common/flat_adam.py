"""Adam on one flat buffer per batched module: the updates of ``th.optim.Adam``, bit for bit, in fewer passes."""

from __future__ import annotations

import torch as th
from torch import nn
from torch.optim.adam import adam


def flat_adam_unsupported(module: nn.Module, optimizer: th.optim.Optimizer) -> str | None:
    """Why :class:`FlatAdam` cannot step ``module`` with ``optimizer``, or ``None`` if it can."""
    if type(optimizer) is not th.optim.Adam:
        return f"the optimizer is {type(optimizer).__name__}, not th.optim.Adam"
    if len(optimizer.param_groups) != 1:
        return "the optimizer has several parameter groups"
    group = optimizer.param_groups[0]
    params = list(module.parameters())
    if len(group["params"]) != len(params) or any(a is not b for a, b in zip(group["params"], params)):
        return "the optimizer's parameters are not the module's, in order"
    for option in ("amsgrad", "fused", "capturable", "differentiable"):
        if group.get(option):
            return f"Adam's {option} option is set"
    if isinstance(group["lr"], th.Tensor) or any(isinstance(beta, th.Tensor) for beta in group["betas"]):
        return "the learning rate or the betas are tensors"
    if len({param.shape[0] for param in params}) != 1 or any(param.dim() < 2 for param in params):
        return "the parameters do not all have the same leading agent axis"
    return None


class FlatAdam:
    """Adam steps of a batched module as one tensor, the same updates as the module's ``th.optim.Adam``.

    ``th.optim.Adam`` runs its handful of elementwise passes once per parameter tensor: six tensors for
    a two-hidden-layer MLP, a few thousand floats each, so that dispatch and not arithmetic is most of
    the cost (a micro-benchmark beside other work on the 2-core machine: about 165 us a step against
    about 40 us for one tensor of the same 17k floats; ``benchmarks/gda_flops.py``'s GDA step went from
    5.51 ms to 4.92 ms, two runs on the same host at a 163 GFLOP/s GEMM peak, with this and the skipped
    logged values). Here the module's parameters and the optimiser's two moments are rows of
    ``[n_agents, parameters per agent]`` buffers, each agent's weights and biases in
    ``module.parameters()`` order (the layout of the fused GDA step's flat gradients), and the tensors
    that the module and the optimiser hold are views into them; a step is one call of the functional
    ``th.optim.adam.adam`` on the three buffers (elementwise, so bitwise what the per-tensor step
    computes: ``tests/test_flat_adam.py``).

    The optimiser stays the source of truth: its parameter group (the learning rate that SB3's
    schedule sets is read at every step), its ``state_dict`` (checkpoints unchanged) and every
    parameter's step count, kept up to date. Whatever replaces one of the viewed tensors (a loaded
    optimiser state, a device move) is noticed at the next step, and the buffers are rebuilt from the
    current values. The first step of a fresh optimiser is its own ``step()`` (it creates the state
    as it always does), on the parameters' ``.grad``.

    :param module: the batched module (each parameter with the agent axis first).
    :param optimizer: its ``th.optim.Adam`` over exactly ``module.parameters()``, one group, none of
        the options :func:`flat_adam_unsupported` names.
    """

    def __init__(self, module: nn.Module, optimizer: th.optim.Optimizer):
        reason = flat_adam_unsupported(module, optimizer)
        if reason is not None:
            raise ValueError(f"FlatAdam cannot step this module: {reason}")
        self.module, self.optimizer = module, optimizer
        self.params = list(module.parameters())
        self._bound: list[tuple[nn.Parameter, int, th.Tensor, th.Tensor]] | None = None

    def _flat(self, tensors: list[th.Tensor]) -> th.Tensor:
        n_agents = self.params[0].shape[0]
        return th.cat([tensor.detach().reshape(n_agents, -1) for tensor in tensors], dim=1)

    def _views(self, flat: th.Tensor) -> list[th.Tensor]:
        sizes = [param[0].numel() for param in self.params]
        return [chunk.view(param.shape) for chunk, param in zip(flat.split(sizes, dim=1), self.params)]

    def _bind(self) -> None:
        """Copy the parameters and both moments into flat buffers; make the originals views of them."""
        state = self.optimizer.state
        self.flat_params = self._flat(self.params)
        self.exp_avg = self._flat([state[param]["exp_avg"] for param in self.params])
        self.exp_avg_sq = self._flat([state[param]["exp_avg_sq"] for param in self.params])
        for param, view in zip(self.params, self._views(self.flat_params)):
            param.data = view
        for name, flat in (("exp_avg", self.exp_avg), ("exp_avg_sq", self.exp_avg_sq)):
            for param, view in zip(self.params, self._views(flat)):
                state[param][name] = view
        self._bound = [
            (param, param.data_ptr(), state[param]["exp_avg"], state[param]["exp_avg_sq"]) for param in self.params
        ]

    def _intact(self) -> bool:
        """Whether the module and the optimiser still hold exactly the views made by :meth:`_bind`."""
        state = self.optimizer.state
        return self._bound is not None and all(
            param.data_ptr() == pointer and state[param].get("exp_avg") is mean and state[param].get("exp_avg_sq") is sq
            for param, pointer, mean, sq in self._bound
        )

    @th.no_grad()
    def step(self, flat_grad: th.Tensor) -> None:
        """One Adam step on the gradient ``flat_grad`` (``[n_agents, parameters per agent]``, this layout).

        :param flat_grad: every parameter's gradient; the parameters' ``.grad`` must be views of it
            (as :class:`~sb3_rmarl.rmarl.fused_gda.FusedGDAStep` sets them) for a fresh optimiser's
            first step, which is the optimiser's own.
        """
        if not self._intact():  # the first step, or something replaced the viewed tensors
            if any(len(self.optimizer.state[param]) == 0 for param in self.params):
                self.optimizer.step()  # creates the state as Adam does; the buffers follow at the next step
                return
            self._bind()
        if flat_grad.shape != self.flat_params.shape:
            raise ValueError(
                f"flat_grad has shape {tuple(flat_grad.shape)}; the module's flat parameters have "
                f"{tuple(self.flat_params.shape)}"
            )
        group, state = self.optimizer.param_groups[0], self.optimizer.state
        steps = [state[param]["step"] for param in self.params]
        beta1, beta2 = group["betas"]
        adam(
            [self.flat_params],
            [flat_grad],
            [self.exp_avg],
            [self.exp_avg_sq],
            [],
            steps[:1],
            foreach=False,  # one tensor: the single-tensor loop is the same arithmetic, less overhead
            decoupled_weight_decay=group.get("decoupled_weight_decay", False),
            amsgrad=False,
            beta1=beta1,
            beta2=beta2,
            lr=group["lr"],
            weight_decay=group["weight_decay"],
            eps=group["eps"],
            maximize=group["maximize"],
        )
        for other in steps[1:]:  # every parameter has its own count, as with the per-tensor step
            other.copy_(steps[0])
