"""One descent-ascent step of RMARL with a hand-derived backward pass, in preallocated buffers.

The reference step (:meth:`~sb3_rmarl.rmarl.gda.AutogradGDA.forward` and autograd) does more than the maths needs: a
second actor forward (and its backward) for the regulariser, whose branch detaches the perturbation;
a copy of the broadcast bias into every ``baddbmm`` output and a separate pass for each ReLU (at
batch 1024 an activation of 3 agents x 64 units is 768 KiB, so each pass goes to memory); the slow
``th.softmax`` over 5 entries; fresh allocations and the autograd graph at every step. This module
computes the same losses and gradients with one pass where the reference makes several:

- forward: adversary P^i -> rho^i(o^i) = o^i + d * tanh(P^i(o^i)) -> actor pi^i -> action head ->
  the frozen critics from the per-minibatch context (:meth:`MADDPGPolicy.own_action_context`);
- backward by the chain rule, written out layer by layer: the actor's weights get the gradient of
  ``-mean Q + c * regulariser``; the adversary gets the gradient of ``+mean Q`` alone (what the
  detached regulariser branch and the gradient reversal give in the reference). Both gradients come
  from ONE actor forward: the backward runs two delta chains through the actor (the total one for
  the actor's weights, the Q one down to its input for the adversary), by linearity of backprop;
- every tensor lives in a buffer allocated once per batch size and reused by all GDA steps; the
  gradients of a module share one buffer, so that per-agent clipping is one norm and one scaling.

The Gumbel noise is drawn with the same call, shape and memory order as the reference
(:func:`~sb3_rmarl.common.action_heads.gumbel_softmax_sample`), so both paths consume the random
stream identically and agree to float rounding (``tests/test_fused_gda.py``).

What the components of :mod:`~sb3_rmarl.rmarl.components` change reaches this step as tensors and
modules, never as option names: a per-sample noise under the adversary's direction (its clamp to
``[-1, 1]`` gates the adversary's gradient as autograd's clamp does) and a per-sample scale of the
perturbation, both drawn by the caller at the point of the random stream where the reference draws
them; an actor half-step against another adversary module (``opponent``: a snapshot) or against a
fixed direction (``fixed_direction``: the per-sample worst case).

Supported: ReLU or tanh actors and critics, the ``gumbel_softmax`` (soft or straight-through hard)
and ``deterministic`` heads, actors that decode codes of their input (``one_hot_inputs``: decoded
in the forward, no input gradient on the code's entries, as autograd's). :func:`fused_gda_unsupported`
names what is not; RMARL then uses the autograd reference. Extra actor losses are the caller's
(:class:`~sb3_rmarl.rmarl.gda.FusedGDA` adds their autograd gradient to this step's actor gradient
before the clipping).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch as th
from torch import nn

from sb3_rmarl.common.action_heads import _MASKED_LOGIT
from sb3_rmarl.common.batched import BatchedLinear, BatchedMLP
from sb3_rmarl.common.one_hot import decode_one_hot_, decoded_mask
from sb3_rmarl.maddpg.policies import CriticContext

if TYPE_CHECKING:
    from sb3_rmarl.rmarl.policies import RMARLPolicy

_ACTIVATIONS = {nn.ReLU: "relu", nn.Tanh: "tanh"}


def _activation_kinds(network: BatchedMLP) -> list[str] | None:
    """The activation name after each hidden layer, or ``None`` if one is not ReLU/tanh."""
    kinds = []
    for module in network.net:
        if isinstance(module, BatchedLinear):
            continue
        kind = _ACTIVATIONS.get(type(module))
        if kind is None:
            return None
        kinds.append(kind)
    return kinds


def fused_gda_unsupported(policy: RMARLPolicy) -> str | None:
    """Why the fused step cannot run this policy (``None``: it can)."""
    for name in ("actor", "critic", "adversary"):
        if _activation_kinds(getattr(policy, name)) is None:
            return f"the {name} uses an activation other than ReLU or tanh"
    if policy.action_head not in ("gumbel_softmax", "deterministic"):
        return f"action head {policy.action_head!r}"
    if policy.critic.output_mask is not None or policy.actor.output_mask is not None:
        return "actor or critic with an output mask"
    if policy.layout.agents_leave:
        return "agents that leave the episode (the losses are masked per sample)"
    if policy.component_mask is not None:
        return "MultiDiscrete actions (a softmax per action component)"
    return None


def _partial_mask(mask: th.Tensor | None) -> th.Tensor | None:
    """The mask, or ``None`` where it keeps everything (multiplying by ones is skipped: same values)."""
    return None if mask is None or bool(mask.all()) else mask


def _mask_(tensor: th.Tensor, mask: th.Tensor | None) -> th.Tensor:
    return tensor if mask is None else tensor.mul_(mask)


def _softmax_(logits: th.Tensor) -> th.Tensor:
    """In-place softmax over the last axis; ``th.softmax`` is several times slower on CPU for 5 entries."""
    logits -= logits.amax(dim=-1, keepdim=True)
    logits.exp_()
    return logits.div_(logits.sum(dim=-1, keepdim=True))


def _activate_(buffer: th.Tensor, kind: str) -> None:
    if kind == "relu":
        buffer.clamp_min_(0.0)
    else:
        buffer.tanh_()


def _linear_(out: th.Tensor, x: th.Tensor, weight: th.Tensor, offset: th.Tensor, kind: str | None) -> None:
    """``out = f(offset + x @ weight)``, ``f`` the activation ``kind`` (``None``: none).

    ReLU layers take the product alone and add the offset (bias, or the critics' context) in the
    ReLU's pass (``_add_relu_``): ``baddbmm`` would first copy the broadcast offset into ``out`` and
    then read it back, two more passes over a tensor too big for the cache.
    """
    if kind == "relu" and out.device.type == "cpu":  # _add_relu_ is a CPU kernel
        th.bmm(x, weight, out=out)
        th._add_relu_(out, offset)
        return
    th.baddbmm(offset, x, weight, out=out)
    if kind is not None:
        _activate_(out, kind)


def _activation_backward_(delta: th.Tensor, activated: th.Tensor, kind: str, out: th.Tensor | None = None) -> None:
    """``out = delta * f'(pre-activation)`` (``out=None``: in place), f' written through the activation's output."""
    out = delta if out is None else out
    if kind == "relu":
        th.ops.aten.threshold_backward.grad_input(delta, activated, 0.0, grad_input=out)
    else:
        th.ops.aten.tanh_backward.grad_input(delta, activated, grad_input=out)


class _DeltaPool:
    """Delta buffers shared by the networks' backward passes, which run one after another (the critic's,
    the actor's two chains, the adversary's): a few buffers instead of one per layer and network."""

    def __init__(self, device: th.device):
        self.device = device
        self.buffers: dict[tuple[int, ...], list[th.Tensor]] = {}

    def get(self, shape: tuple[int, ...], index: int) -> th.Tensor:
        """The ``index``-th buffer of this shape (distinct indices: distinct buffers)."""
        buffers = self.buffers.setdefault(shape, [])
        while len(buffers) <= index:
            buffers.append(th.empty(shape, device=self.device))
        return buffers[index]

    def chain(self, shapes: list[tuple[int, ...]]) -> list[th.Tensor]:
        """Buffers for one backward chain: one per shape, distinct within the chain."""
        used: dict[tuple[int, ...], int] = {}
        chain = []
        for shape in shapes:
            chain.append(self.get(shape, used.get(shape, 0)))
            used[shape] = used.get(shape, 0) + 1
        return chain


class _MLPBuffers:
    """Activations and deltas of one batched MLP at one batch size (layer inputs kept for the backward)."""

    def __init__(
        self,
        network: BatchedMLP,
        batch_size: int,
        device: th.device,
        pool: _DeltaPool,
        with_input: bool = True,
    ):
        self.linears = [module for module in network.net if isinstance(module, BatchedLinear)]
        self.kinds = _activation_kinds(network) or []
        n_agents = self.linears[0].n_agents
        sizes = [self.linears[0].in_features] + [layer.out_features for layer in self.linears]
        # inputs[l]: the input of linear l (inputs[0] is the masked network input); outputs: the last pre-activation
        # (without ``with_input``, as for the critics, the first layer's input is replaced by a context)
        input_size = sizes[0] if with_input else 0
        self.inputs = [th.empty(n_agents, batch_size, size, device=device) for size in [input_size, *sizes[1:-1]]]
        self.output = th.empty(n_agents, batch_size, sizes[-1], device=device)
        # (the actor backpropagates two losses, its own and the adversary's Q, one after the other)
        self.deltas = pool.chain([(n_agents, batch_size, size) for size in sizes[1:]])
        self.input_grad = th.empty(n_agents, batch_size, input_size, device=device)
        # every parameter's gradient is a view into one [n_agents, parameters per agent] buffer, so that
        # the per-agent gradient norms and the clipping are one operation each (clip_flat_grad_norm_per_agent)
        sizes_per_agent = [size for layer in self.linears for size in (layer.weight[0].numel(), layer.bias[0].numel())]
        self.flat_grad = th.empty(n_agents, sum(sizes_per_agent), device=device)
        views = [
            chunk.view(n_agents, *param.shape[1:])
            for chunk, param in zip(
                self.flat_grad.split(sizes_per_agent, dim=1),
                [param for layer in self.linears for param in (layer.weight, layer.bias)],
            )
        ]
        self.weight_grads, self.bias_grads = views[0::2], views[1::2]

    def forward(self, linears: list[BatchedLinear] | None = None) -> th.Tensor:
        """Run the network on ``inputs[0]`` (already filled and masked); return the last pre-activation.

        :param linears: the layers of another network of the same shapes (a population snapshot) to
            run instead; the buffers then hold its activations (no weight gradients from them).
        """
        for depth, layer in enumerate(linears or self.linears):
            last = depth == len(self.linears) - 1
            out = self.output if last else self.inputs[depth + 1]
            _linear_(out, self.inputs[depth], layer.weight, layer.bias, None if last else self.kinds[depth])
        return self.output

    def backward(self, delta_out: th.Tensor, deltas: list[th.Tensor], weights: bool, input_grad: bool) -> None:
        """Backpropagate ``delta_out`` (gradient at the last pre-activation) with the given delta buffers.

        :param weights: write the parameters' gradients into ``weight_grads`` / ``bias_grads``.
        :param input_grad: write the gradient of the network input into ``input_grad``.
        """
        delta = delta_out
        for depth in range(len(self.linears) - 1, -1, -1):
            layer = self.linears[depth]
            if weights:
                th.bmm(self.inputs[depth].transpose(1, 2), delta, out=self.weight_grads[depth])
                th.sum(delta, dim=1, keepdim=True, out=self.bias_grads[depth])
            if depth == 0:
                if input_grad:
                    th.bmm(delta, layer.weight.transpose(1, 2), out=self.input_grad)
                break
            previous = deltas[depth - 1]
            th.bmm(delta, layer.weight.transpose(1, 2), out=previous)
            _activation_backward_(previous, self.inputs[depth], self.kinds[depth - 1])
            delta = previous

    def set_grads(self) -> None:
        for layer, weight_grad, bias_grad in zip(self.linears, self.weight_grads, self.bias_grads):
            layer.weight.grad, layer.bias.grad = weight_grad, bias_grad


class FusedGDAStep:
    """Losses and gradients of one GDA step on one minibatch, without autograd (see the module docstring).

    :meth:`prepare` takes the minibatch and critic context once per update; each :meth:`step` then
    runs one forward and backward and writes the requested gradients into the parameters' ``.grad``
    (the optimiser step, with its per-agent clipping, stays the caller's). The gradients of the actor
    and of the adversary are views into :attr:`actor_flat_grad` / :attr:`adversary_flat_grad`.

    :param policy: the RMARL policy (its current weights are read at every step).
    :param actor_regularization: ``c``, the weight of the logit regulariser in the actor loss.
    """

    def __init__(self, policy: RMARLPolicy, actor_regularization: float):
        reason = fused_gda_unsupported(policy)
        if reason is not None:
            raise ValueError(f"the fused GDA step does not support this policy: {reason}")
        self.policy = policy
        self.actor_regularization = float(actor_regularization)
        self._batch_size: int | None = None

    @property
    def actor_flat_grad(self) -> th.Tensor:
        """``[n_agents, actor parameters per agent]``: every actor gradient of the last step, one buffer."""
        return self.actor_buffers.flat_grad

    @property
    def adversary_flat_grad(self) -> th.Tensor:
        """``[n_agents, adversary parameters per agent]``: every adversary gradient of the last step."""
        return self.adversary_buffers.flat_grad

    def _allocate(self, batch_size: int, device: th.device) -> None:
        policy = self.policy
        pool = _DeltaPool(device)
        self.adversary_buffers = _MLPBuffers(policy.adversary, batch_size, device, pool)
        self.actor_buffers = _MLPBuffers(policy.actor, batch_size, device, pool)
        self.critic_buffers = _MLPBuffers(policy.critic, batch_size, device, pool, with_input=False)
        n_agents, act_dim = policy.layout.n_agents, policy.layout.max_act_dim
        self.direction = th.empty(n_agents, batch_size, policy.layout.max_obs_dim, device=device)
        self.scaled_direction = th.empty_like(self.direction)
        self.noisy_direction = th.empty_like(self.direction)
        self.noise_pass: th.Tensor | None = None  # where the last step's noisy direction was inside [-1, 1]
        self.scale: th.Tensor | None = None  # the last step's per-sample perturbation scale, [1, batch, 1]
        shape = (n_agents, batch_size, act_dim)
        self.soft, self.actions, self.own = (th.empty(shape, device=device) for _ in range(3))
        # the reference draws its Gumbel noise batch-major (rand_like of a contiguous [batch, n, act]
        # tensor): draw it in that memory order too, so both paths see the same numbers
        self.noise = th.empty(batch_size, n_agents, act_dim, device=device)
        self.action_grad, self.raw_grad_q, self.raw_grad_total = (th.empty(shape, device=device) for _ in range(3))
        self._batch_size = batch_size
        # masks that keep everything (homogeneous teams) are skipped
        self.act_mask = _partial_mask(policy.act_mask[:, None, :])
        self.actor_mask = _partial_mask(policy.actor.input_mask)
        # the actor's input gradient, as the reference's: zero on padding and on decoded codes
        self.input_grad_mask = self.actor_mask
        self.codes_mask = None
        if policy.one_hot_groups:
            self.codes_mask = decoded_mask(policy.one_hot_groups, policy.layout, device)[:, None, :]
            self.input_grad_mask = self.codes_mask if self.actor_mask is None else self.codes_mask * self.actor_mask
        self.adversary_in_mask = _partial_mask(policy.adversary.input_mask)
        self.adversary_out_mask = _partial_mask(policy.adversary.output_mask)
        # the regulariser: mean over each agent's real action entries and the batch, and its gradient's scale
        self.regularizer_counts = policy.act_mask.sum(dim=1) * batch_size
        self.regularizer_grad_scale = (2.0 * self.actor_regularization / self.regularizer_counts).view(-1, 1, 1)

    @th.no_grad()
    def prepare(self, observations: th.Tensor, context: CriticContext) -> None:
        """Take the minibatch's true observations ``[batch, n_agents, obs]`` and the critics' context.

        The critics must stay frozen until the next ``prepare`` (as in the GDA loop): what depends on
        their weights alone is computed here once.
        """
        batch_size = observations.shape[0]
        if self._batch_size != batch_size:
            self._allocate(batch_size, observations.device)
        self.observations = observations.transpose(0, 1).contiguous()  # agent-major, as every network wants
        _mask_(self.adversary_buffers.inputs[0].copy_(self.observations), self.adversary_in_mask)
        self.context = context
        # the critics' last layer has one output and its gradient is the constant 1/batch: its input
        # gradient is the weight row times 1/batch for every sample (what a K=1 bmm would form)
        critic_top = self.critic_buffers.linears[-1]
        self.critic_top_rows = critic_top.weight.transpose(1, 2) * (1.0 / batch_size)

    # ----- forward ---------------------------------------------------------------------------------
    def _perturbation(
        self,
        opponent: nn.Module | None,
        fixed_direction: th.Tensor | None,
        noise: th.Tensor | None = None,
        scale: th.Tensor | None = None,
    ) -> th.Tensor:
        """The direction the actor's input moves along, ``[n_agents, batch, obs]`` in ``[-1, 1]``.

        ``tanh(P(o))`` of the adversary (or of ``opponent``), or ``fixed_direction``, kept in
        :attr:`direction` for the adversary's backward; then ``clamp(direction + noise, -1, 1)`` and
        ``direction * scale`` (``noise`` ``[batch, n_agents, obs]``, ``scale`` ``[batch, 1, 1]``, batch-major as
        the reference draws them).
        """
        if fixed_direction is not None:
            self.direction.copy_(fixed_direction.transpose(0, 1))
        else:
            linears = None if opponent is None else [m for m in opponent.net if isinstance(m, BatchedLinear)]
            adversary_out = _mask_(self.adversary_buffers.forward(linears), self.adversary_out_mask)
            th.tanh(adversary_out, out=self.direction)
        direction, self.noise_pass = self.direction, None
        if noise is not None:
            direction = self._add_noise(direction, noise)
        self.scale = None if scale is None else scale.transpose(0, 1)  # agent-major: [1, batch, 1]
        if self.scale is None:
            return direction
        return th.mul(direction, self.scale, out=self.scaled_direction)

    def _add_noise(self, direction: th.Tensor, noise: th.Tensor) -> th.Tensor:
        """``clamp(direction + noise, -1, 1)``; :attr:`noise_pass` keeps where the gradient passes the clamp
        (inside the bounds, inclusive, as autograd's)."""
        noisy = th.add(direction, noise.transpose(0, 1), out=self.noisy_direction)
        self.noise_pass = (noisy >= -1.0).logical_and_(noisy <= 1.0)
        return noisy.clamp_(-1.0, 1.0)

    def _forward(
        self,
        opponent: nn.Module | None = None,
        fixed_direction: th.Tensor | None = None,
        noise: th.Tensor | None = None,
        scale: th.Tensor | None = None,
        values: bool = True,
    ) -> tuple[th.Tensor | None, th.Tensor | None]:
        """Mean Q^i ``[n_agents]`` and the regulariser ``[n_agents]``; fills every buffer for the backward.

        :param values: compute those two (else ``None, None``): no gradient needs them (the critics'
            top layer has a constant gradient, the regulariser's is formed from the raw output), so
            a step that logs nothing skips the critics' last product, a pass over their last hidden layer.
        """
        policy = self.policy
        direction = self._perturbation(opponent, fixed_direction, noise, scale)
        actor_input = self.actor_buffers.inputs[0]
        # rho = o + d * tanh(P(o)) * mask, then the actor's own input mask: (rho * mask)
        if self.actor_mask is None:
            th.add(self.observations, direction, alpha=policy.perturbation_radius, out=actor_input)
        else:
            th.mul(direction, self.actor_mask, out=actor_input)
            actor_input.mul_(policy.perturbation_radius).add_(self.observations).mul_(self.actor_mask)
        if policy.one_hot_groups:
            decode_one_hot_(actor_input.transpose(0, 1), policy.one_hot_groups)
        raw = self.actor_buffers.forward()
        actions = self._action_head_forward(raw)
        critic = self.critic_buffers
        own = actions if self.act_mask is None else th.mul(actions, self.act_mask, out=self.own)
        # the critic's first layer: context (x, a^-i) + own action rows; then the rest of the critic
        _linear_(critic.inputs[1], own, self.context.own_weight, self.context.hidden, critic.kinds[0])
        for depth in range(1, len(critic.linears)):
            layer, last = critic.linears[depth], depth == len(critic.linears) - 1
            if last and not values:
                return None, None
            out = critic.output if last else critic.inputs[depth + 1]
            _linear_(out, critic.inputs[depth], layer.weight, layer.bias, None if last else critic.kinds[depth])
        mean_q = critic.output.mean(dim=(1, 2))
        masked_raw = raw if self.act_mask is None else raw * self.act_mask
        regularizer = masked_raw.square().sum(dim=(1, 2)) / self.regularizer_counts
        return mean_q, regularizer

    def _action_head_forward(self, raw: th.Tensor) -> th.Tensor:
        """The critic-side actions from the actor's raw output (the soft sample is kept for the backward)."""
        policy = self.policy
        if policy.action_head == "gumbel_softmax":
            # gumbel_softmax_sample: the same draw and formula (masked entries get a huge negative
            # logit after the noise instead of before: exactly zero probability either way)
            self.noise.uniform_().clamp_(1e-10, 1.0 - 1e-7)
            th.sub(raw, self.noise.log_().neg_().log_().transpose(0, 1), out=self.soft)
            if self.act_mask is not None:
                self.soft.masked_fill_(self.act_mask == 0, _MASKED_LOGIT)
            _softmax_(self.soft)
            if policy.discrete:  # straight-through: the value of the hard one-hot, the gradient of soft
                one_hot = th.nn.functional.one_hot(self.soft.argmax(dim=-1), raw.shape[-1]).to(raw.dtype)
                return th.add(one_hot - self.soft, self.soft, out=self.actions)
            return self.soft
        else:
            low, high = policy.action_low[:, None, :], policy.action_high[:, None, :]
            th.tanh(raw, out=self.soft)  # kept for the backward: 1 - tanh^2
            return _mask_(th.add(self.soft, 1.0, out=self.actions).mul_(0.5).mul_(high - low).add_(low), self.act_mask)

    # ----- backward --------------------------------------------------------------------------------
    def _action_head_backward(self, raw: th.Tensor) -> None:
        """``raw_grad_q`` = d(sum_i mean Q^i) / d raw, from ``action_grad`` = d(...) / d action."""
        policy = self.policy
        grad = self.action_grad
        if policy.action_head == "gumbel_softmax":
            # softmax backward: soft * (g - sum(g * soft)); masked logits get no gradient
            inner = th.linalg.vecdot(grad, self.soft).unsqueeze(-1)
            th.sub(grad, inner, out=self.raw_grad_q)
            _mask_(self.raw_grad_q.mul_(self.soft), self.act_mask)
        else:
            low, high = policy.action_low[:, None, :], policy.action_high[:, None, :]
            _mask_(self.raw_grad_q.copy_(grad), self.act_mask)
            self.raw_grad_q.mul_((high - low) * 0.5)
            th.ops.aten.tanh_backward.grad_input(self.raw_grad_q, self.soft, grad_input=self.raw_grad_q)

    def _q_backward(self) -> None:
        """From d(sum_i mean Q^i)/dQ = 1/batch through the frozen critics and the head to the actor output."""
        critic = self.critic_buffers
        deltas, last = critic.deltas, len(critic.linears) - 1
        previous = deltas[last - 1]
        top_rows = self.critic_top_rows.expand_as(previous)
        _activation_backward_(top_rows, critic.inputs[last], critic.kinds[last - 1], out=previous)
        delta = previous
        for depth in range(last - 1, 0, -1):
            previous = deltas[depth - 1]
            th.bmm(delta, critic.linears[depth].weight.transpose(1, 2), out=previous)
            _activation_backward_(previous, critic.inputs[depth], critic.kinds[depth - 1])
            delta = previous
        th.bmm(delta, self.context.own_weight.transpose(1, 2), out=self.action_grad)
        _mask_(self.action_grad, self.act_mask)
        self._action_head_backward(self.actor_buffers.output)

    @th.no_grad()
    def worst_case_direction(self, steps: int) -> th.Tensor:
        """:func:`~sb3_rmarl.rmarl.components.critic_worst_case_direction` on the prepared minibatch.

        The same signed-gradient descent on the agents' own critics from a uniform random start (drawn
        as the reference draws it, as are the Gumbel samples of each step), with each step's gradient
        from the hand-written chain: the Q chain through the frozen critics and the actor down to the
        actor's input. The signs equal the reference's except where a gradient entry is at rounding
        level (``tests/test_fused_gda.py``).

        :return: the direction ``u`` of ``o + d * u``, ``[batch, n_agents, obs]`` in ``[-1, 1]``.
        """
        policy = self.policy
        batch_size = self.observations.shape[1]
        mask = policy.actor.input_mask.transpose(0, 1)  # [1, n_agents, obs], as the reference
        direction = (th.rand(batch_size, *self.observations.shape[::2], device=mask.device) * 2 - 1) * mask
        step_size = 2.5 / steps
        actor = self.actor_buffers
        for _ in range(steps):
            self._forward(fixed_direction=direction, values=False)
            self._q_backward()
            actor.backward(self.raw_grad_q, actor.deltas, weights=False, input_grad=True)
            # d(sum_i mean Q^i)/d u is d * mask * the actor-input gradient: its sign is the input gradient's
            gradient_sign = _mask_(actor.input_grad, self.codes_mask).sign().transpose(0, 1)
            direction = (direction - step_size * gradient_sign).clamp_(-1.0, 1.0).mul_(mask)
        return direction

    @th.no_grad()
    def step(
        self,
        actor_grads: bool,
        adversary_grads: bool,
        regularize: bool,
        opponent: nn.Module | None = None,
        fixed_direction: th.Tensor | None = None,
        noise: th.Tensor | None = None,
        scale: th.Tensor | None = None,
        values: bool = True,
    ) -> tuple[th.Tensor | None, th.Tensor | None, th.Tensor | None]:
        """One forward and backward on the prepared minibatch.

        :param actor_grads: write the gradient of ``sum_i (-mean Q^i + c * reg^i)`` (``c = 0`` unless
            ``regularize``) into the actor's ``.grad``.
        :param adversary_grads: write the gradient of ``sum_i mean Q^i`` into the adversary's ``.grad``.
        :param regularize: include the regulariser in the actor's loss.
        :param opponent: perturb with this adversary module (a population snapshot) instead.
        :param fixed_direction: perturb along this direction ``[batch, n_agents, obs]`` instead (the
            per-sample worst case); with ``opponent``, only for an actor half-step.
        :param noise: ``[batch, n_agents, obs]`` noise under the direction, clamped to ``[-1, 1]`` after it.
        :param scale: ``[batch, 1, 1]`` per-sample factor on the direction (0: a clean sample).
        :param values: compute the returned values (the gradients are the same either way).
        :return: mean Q^i, the regulariser (zeros without ``regularize``) and the actor loss, each
            ``[n_agents]``; ``None`` each without ``values``.
        """
        if adversary_grads and (opponent is not None or fixed_direction is not None):
            raise ValueError(
                "adversary gradients need the adversary's own perturbation (no opponent, no fixed direction)"
            )
        policy = self.policy
        mean_q, regularizer = self._forward(opponent, fixed_direction, noise, scale, values=values)
        actor_loss = None
        if values:
            if not regularize:
                regularizer = th.zeros_like(regularizer)
            actor_loss = -mean_q + self.actor_regularization * regularizer
        self._q_backward()
        actor, raw = self.actor_buffers, self.actor_buffers.output
        if actor_grads:
            # d(actor loss)/d raw = -d(mean Q)/d raw + c * 2 * raw * mask / (count * batch)
            total = self.raw_grad_total
            th.neg(self.raw_grad_q, out=total)
            if regularize and self.actor_regularization != 0.0:
                masked_raw = raw if self.act_mask is None else raw * self.act_mask
                total.addcmul_(masked_raw, self.regularizer_grad_scale)
            actor.backward(total, actor.deltas, weights=True, input_grad=False)
            actor.set_grads()
        if adversary_grads:
            # the Q chain down to the actor's input: rho's gradient (times the masks and d), then P's
            actor.backward(self.raw_grad_q, actor.deltas, weights=False, input_grad=True)
            adversary = self.adversary_buffers
            direction_grad = _mask_(actor.input_grad, self.input_grad_mask).mul_(policy.perturbation_radius)
            _mask_(direction_grad, self.scale)  # the per-sample scale multiplies the direction
            _mask_(direction_grad, self.noise_pass)  # the noise's clamp
            out_grad = adversary.deltas[-1]
            th.ops.aten.tanh_backward.grad_input(direction_grad, self.direction, grad_input=out_grad)
            _mask_(out_grad, self.adversary_out_mask)
            adversary.backward(out_grad, adversary.deltas, weights=True, input_grad=False)
            adversary.set_grads()
        return mean_q, regularizer, actor_loss
