"""What varies in RMARL's training: small objects passed to the constructor, in SB3's manner.

A faithful RMARL run is best under the one deterministic adversary it trained with, and no better (or worse)
than MADDPG under attacks it never saw: the actors learn to decode a single perturbation pattern. Each
component below changes one thing about the GDA steps of Algorithm 1; the defaults are the paper's algorithm.
Like ``action_noise`` or ``replay_buffer_class`` each is an object, built from a plain dict by
:func:`make_component` (what YAML files and checkpoints hold) and written back by ``to_config()``:

- ``opponent``, whom the actors face in the GDA steps: :class:`OwnAdversary` (the paper: the adversary
  network ``P``), :class:`AdversaryPopulation` (one of ``P``'s past snapshots or ``P`` itself, drawn per
  update, league style), :class:`CriticWorstCase` (the per-sample worst case in the ball on the actors' own
  critics, by PGD once per update: Madry-style adversarial training). ``P`` trains against the actors in
  every case: it stays the critics' target-side adversary (line 9) and is the run's chi*.
- ``perturbation_sampling``, what each training sample sees of its perturbation
  (:class:`PerturbationSampling`): truncated-normal noise under ``tanh(P(o))`` (the authors' option), the
  sample shown clean with a probability, or its perturbation scaled by ``u ~ U(0, 1)`` (a random radius,
  so the size carries no information). It acts in training mode only, wherever the actors see a
  perturbation (GDA steps and target actions), as the authors' noise does.
- ``actor_losses``, terms added to the actor loss of every GDA step: :class:`Smoothness` (SA-PPO / SA-DDPG:
  the squared change of the actors' action distribution between ``o`` and a worst case ``o + delta`` in the
  ball).
- ``critic_data``, which observations the rollouts (line 6) and the critics' target actions (line 9) use:
  :class:`PerturbedCriticData` (the paper) or :class:`CleanCriticData` (the true ones: the critics learn the
  unperturbed joint policy's values, MADDPG's critic data, and perturbations enter the actors' GDA steps only).

A component hands the two GDA backends (:mod:`~sb3_rmarl.rmarl.gda`) only what the fused step takes: an
opponent module or a fixed direction (:class:`ActorTarget`), a per-sample noise and scale
(:meth:`PerturbationSampling.draw`), an extra loss (:meth:`ActorLoss.prepare`); neither backend knows a
component's name.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar, Protocol

import torch as th
from torch import nn

from sb3_rmarl.common.buffers import agent_mean
from sb3_rmarl.common.validation import check_bool, check_integer, check_number, check_probability
from sb3_rmarl.perturbations.base import sample_truncated_normal

# ``rmarl:robust`` (= ``worst_case_clean_critic``): the actors train against the per-sample worst case on their
# critics on half the samples, and the critics learn from clean rollouts and targets. The recommended
# configuration (:func:`sb3_rmarl.rmarl.recommended.recommended_options`) starts from it.
ROBUST_OPTIONS: dict[str, Any] = {
    "opponent": {"name": "critic_worst_case", "steps": 5},
    "perturbation_sampling": {"clean_prob": 0.5},
    "critic_data": {"name": "clean"},
}


class _GDABackend(Protocol):
    """What a component may ask of the prepared GDA backend (:mod:`~sb3_rmarl.rmarl.gda`)."""

    def worst_case_direction(self, steps: int) -> th.Tensor: ...


@dataclass(frozen=True)
class ActorTarget:
    """The perturbation the actors face in one update's GDA steps: the current adversary (both ``None``),
    an adversary ``network`` of the same shapes (a snapshot), or a fixed ``direction`` ``[batch, n_agents, obs]``
    in ``[-1, 1]`` (the per-sample worst case)."""

    network: nn.Module | None = None
    direction: th.Tensor | None = None

    @property
    def own_adversary(self) -> bool:
        return self.network is None and self.direction is None


@dataclass(frozen=True)
class Component:
    """A component's fields are its config; ``name`` tells the classes of one family apart."""

    family: ClassVar[str]
    name: ClassVar[str]

    def to_config(self) -> dict[str, Any]:
        return {"name": self.name, **asdict(self)}


# ----- who the actors face ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Opponent(Component):
    family: ClassVar[str] = "opponent"

    @property
    def snapshot_slots(self) -> int:
        """How many adversary snapshots the policy keeps for this opponent (saved with the policy)."""
        return 0

    def actor_target(self, policy: Any, gda: _GDABackend) -> ActorTarget:
        """What the actors face in this update (called once per update, the backend prepared)."""
        raise NotImplementedError

    def after_update(self, policy: Any, n_updates: int) -> None:
        """After the update's GDA steps; ``n_updates`` counts the updates before this one."""


@dataclass(frozen=True)
class OwnAdversary(Opponent):
    """The paper: the actors face the adversary network ``P`` they train with."""

    name: ClassVar[str] = "adversary"

    def actor_target(self, policy: Any, gda: _GDABackend) -> ActorTarget:
        return ActorTarget()


@dataclass(frozen=True)
class AdversaryPopulation(Opponent):
    """Keep ``size`` past snapshots of ``P`` (one every ``snapshot_interval`` updates); per update the actors
    face one drawn uniformly from the snapshots and ``P`` itself (league style)."""

    name: ClassVar[str] = "population"
    size: int = 10
    snapshot_interval: int = 10

    def __post_init__(self) -> None:
        check_integer("opponent size", self.size, 1)
        check_integer("opponent snapshot_interval", self.snapshot_interval, 1)

    @property
    def snapshot_slots(self) -> int:
        return self.size

    def actor_target(self, policy: Any, gda: _GDABackend) -> ActorTarget:
        return ActorTarget(network=policy.adversary_population.draw())

    def after_update(self, policy: Any, n_updates: int) -> None:
        if (n_updates + 1) % self.snapshot_interval == 0:
            policy.adversary_population.add(policy.adversary)


@dataclass(frozen=True)
class CriticWorstCase(Opponent):
    """The actors face the per-sample worst case in the ball: ``steps`` PGD steps on their own critics, once per
    update, from the actors as they start it (:func:`critic_worst_case_direction`)."""

    name: ClassVar[str] = "critic_worst_case"
    steps: int = 5

    def __post_init__(self) -> None:
        check_integer("opponent steps", self.steps, 1)

    def actor_target(self, policy: Any, gda: _GDABackend) -> ActorTarget:
        return ActorTarget(direction=gda.worst_case_direction(self.steps))


# ----- what each sample sees ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class PerturbationSampling(Component):
    """Per training sample: ``noise_std`` truncated-normal noise (bounds ``[-1, 1]``) under ``tanh(P(o))`` before
    the clip to the ball; then the sample clean with probability ``clean_prob``, or (``random_radius``) its
    perturbation scaled by ``u ~ U(0, 1)``. The defaults change nothing (the paper's perturbation)."""

    family: ClassVar[str] = "perturbation_sampling"
    name: ClassVar[str] = "sampling"
    noise_std: float | None = None
    clean_prob: float = 0.0
    random_radius: bool = False

    def __post_init__(self) -> None:
        if self.noise_std is not None:
            check_number("perturbation_sampling noise_std", self.noise_std, positive=True)
        check_probability("perturbation_sampling clean_prob", self.clean_prob)
        check_bool("perturbation_sampling random_radius", self.random_radius)

    def to_config(self) -> dict[str, Any]:
        return asdict(self)  # one class: no name needed

    def draw(self, shape: Sequence[int], device: th.device) -> tuple[th.Tensor | None, th.Tensor | None]:
        """The noise ``shape`` (``[batch, n_agents, obs]``) and the per-sample scale ``[batch, 1, 1]`` of one
        perturbation, ``None`` each where the option is off; the noise is drawn first, on the CPU generator."""
        noise = None
        if self.noise_std is not None:
            noise = sample_truncated_normal(tuple(shape), self.noise_std, -1.0, 1.0).to(device)
        if self.clean_prob <= 0 and not self.random_radius:
            return noise, None
        batch_size = shape[0]
        scale = th.ones(batch_size, 1, 1, device=device)
        if self.random_radius:
            scale = th.rand(batch_size, 1, 1, device=device)
        if self.clean_prob > 0:
            scale = scale * (th.rand(batch_size, 1, 1, device=device) >= self.clean_prob)
        return noise, scale

    def apply(self, direction: th.Tensor) -> th.Tensor:
        """``direction`` ``[batch, n_agents, obs]`` as one training sample sees it (the reference of the fused
        step's use of :meth:`draw`)."""
        noise, scale = self.draw(direction.shape, direction.device)
        if noise is not None:
            direction = (direction + noise).clamp(-1.0, 1.0)
        if scale is not None:
            direction = direction * scale
        return direction


# ----- extra actor losses ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class ActorLoss(Component):
    family: ClassVar[str] = "actor_loss"

    def prepare(self, policy: Any, observations: th.Tensor, alive: th.Tensor | None = None) -> Callable[[], th.Tensor]:
        """Once per update (before its GDA steps, from the policy as it starts it): the term for this
        minibatch, a function of the current actor weights returning ``[n_agents]``, called at every step;
        ``alive`` (``[batch, n_agents]``, where agents leave): the samples each agent's term averages over."""
        raise NotImplementedError


@dataclass(frozen=True)
class Smoothness(ActorLoss):
    """``coef`` times the squared change of each actor's noise-free action distribution between ``o`` and
    ``o + delta``, ``delta`` the worst case in the ball found by ``steps`` PGD steps once per update (SA-PPO,
    SA-DDPG: the actors' local Lipschitz constant around the observations they train on). With
    ``adversary_candidate`` the adversary's own perturbation is a candidate worst case too (per sample and agent
    the larger change of the two): without it, actors can be flat around ``o`` where the search looks and still
    decode ``rho(o)``."""

    name: ClassVar[str] = "smoothness"
    coef: float = 0.1
    steps: int = 3
    adversary_candidate: bool = False

    def __post_init__(self) -> None:
        check_number("smoothness coef", self.coef, positive=True)
        check_integer("smoothness steps", self.steps, 1)
        check_bool("smoothness adversary_candidate", self.adversary_candidate)

    def prepare(self, policy: Any, observations: th.Tensor, alive: th.Tensor | None = None) -> Callable[[], th.Tensor]:
        candidate = None
        if self.adversary_candidate:  # the adversary's own rho(o) - o, without the perturbation sampling
            with th.no_grad():
                candidate = policy.perturb(observations) - observations
        delta = smoothness_delta(policy, observations, policy.perturbation_radius, self.steps, candidate)
        return lambda: self.coef * smoothness_penalty(policy, observations, delta, alive)


# ----- which data the critics learn from ---------------------------------------------------------------------
@dataclass(frozen=True)
class CriticData(Component):
    family: ClassVar[str] = "critic_data"

    def actor_input(self, perturbed: Callable[[th.Tensor, bool], th.Tensor], obs: th.Tensor, target: bool) -> th.Tensor:
        """What the actors see in rollouts (``target=False``) and target actions (``target=True``);
        ``perturbed(obs, target)`` is rho(o) with the current or target adversary."""
        raise NotImplementedError


@dataclass(frozen=True)
class PerturbedCriticData(CriticData):
    """The paper: rollouts on rho(o) of the current adversary, target actions on rho(o') of the target one."""

    name: ClassVar[str] = "perturbed"

    def actor_input(self, perturbed: Callable[[th.Tensor, bool], th.Tensor], obs: th.Tensor, target: bool) -> th.Tensor:
        return perturbed(obs, target)


@dataclass(frozen=True)
class CleanCriticData(CriticData):
    """Rollouts and target actions on the true observations."""

    name: ClassVar[str] = "clean"

    def actor_input(self, perturbed: Callable[[th.Tensor, bool], th.Tensor], obs: th.Tensor, target: bool) -> th.Tensor:
        return obs


# ----- construction ---------------------------------------------------------------------------------------
COMPONENT_CLASSES: dict[str, dict[str, type[Component]]] = {
    "opponent": {cls.name: cls for cls in (OwnAdversary, AdversaryPopulation, CriticWorstCase)},
    "perturbation_sampling": {PerturbationSampling.name: PerturbationSampling},
    "actor_loss": {Smoothness.name: Smoothness},
    "critic_data": {cls.name: cls for cls in (PerturbedCriticData, CleanCriticData)},
}
_DEFAULTS: dict[str, type[Component]] = {
    "opponent": OwnAdversary,
    "perturbation_sampling": PerturbationSampling,
    "critic_data": PerturbedCriticData,
}


def make_component(family: str, spec: Component | Mapping[str, Any] | str | None) -> Component:
    """The component of ``family`` from an instance, a plain dict (``{"name": ..., **fields}``; the sampling has
    one class and needs no name), a name alone (its defaults) or ``None`` (the paper's default)."""
    classes = COMPONENT_CLASSES[family]
    if spec is None and family in _DEFAULTS:
        return _DEFAULTS[family]()
    if isinstance(spec, Component):
        if spec.family != family:
            raise ValueError(f"{family} must be one of {[cls.__name__ for cls in classes.values()]}, got {spec!r}")
        return spec
    if isinstance(spec, str):
        spec = {"name": spec}
    if not isinstance(spec, Mapping):
        raise ValueError(f"{family} must be a dict, a name or a component object, got {spec!r}")
    config = dict(spec)
    name = config.pop("name", None if len(classes) > 1 else next(iter(classes)))
    if name not in classes:
        raise ValueError(f"unknown {family} {name!r}; valid names: {sorted(classes)}")
    cls = classes[name]
    valid = sorted(field.name for field in fields(cls))
    unknown = sorted(set(config) - set(valid))
    if unknown:
        raise ValueError(f"unknown settings {unknown} of {family} {name!r}; valid settings: {valid}")
    return cls(**config)


def make_actor_losses(specs: Sequence[ActorLoss | Mapping[str, Any]] | None) -> tuple[ActorLoss, ...]:
    if specs is None:
        return ()
    if isinstance(specs, (Mapping, Component)) or not isinstance(specs, Sequence):
        raise ValueError(f"actor_losses must be a list of dicts or actor-loss components, got {specs!r}")
    return tuple(make_component("actor_loss", spec) for spec in specs)  # type: ignore[misc]


# ----- the searches the components run -------------------------------------------------------------------
class AdversarySnapshots(nn.Module):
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


def smoothness_penalty(policy: Any, obs: th.Tensor, delta: th.Tensor, alive: th.Tensor | None = None) -> th.Tensor:
    """Per-agent mean squared change of the action distribution between ``o`` and ``o + delta`` (over the samples
    where the agent is in the episode, ``alive``; ``None``: all): ``[n_agents]``."""
    clean = policy.action_probabilities(policy.actor_output(obs))
    shifted = policy.action_probabilities(policy.actor_output(obs + delta))
    return agent_mean((shifted - clean).pow(2).sum(dim=-1), alive, batch_dim=0)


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
        own_actions = policy.to_actions(policy.actor_output(policy.perturb(obs, direction)))
        q_values = policy.q_values_with_own_actions(context, own_actions)
        (gradient,) = th.autograd.grad(q_values.sum(), direction)
        with th.no_grad():
            direction = ((direction - step_size * gradient.sign()).clamp(-1.0, 1.0) * mask).detach()
    return direction
