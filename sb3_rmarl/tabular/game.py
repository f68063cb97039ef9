"""Finite state-adversarial Markov games (paper, Section IV) and their policies.

A game has ``n`` agents, ``S`` true states and per-agent action sets. Agent ``i`` is attacked by its
own adversary ``i``: in true state ``s`` the adversary shows the perceived state ``s_hat ~ chi^i(.|s)``,
chosen from the admissible set ``B^i(s) = {s_hat : admissible[i, s, s_hat]}`` (Definition 1: the states
within distance ``d`` of ``s``), and agent ``i`` acts ``a^i ~ pi^i(.|s_hat)``. Rewards and transitions
use the TRUE state; adversary ``i`` minimises agent ``i``'s value (its reward is ``-r^i``).

The paper's adversary draws a whole perturbation function ``rho^i`` from ``chi^i(.|s)``, but in state
``s`` only ``rho^i(s)`` matters, so a distribution over perceived states per true state is the same
object with far fewer numbers: ``chi[i]`` has shape ``[S, S]``, rows on true states.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from sb3_rmarl.common.validation import describe, is_integer, is_number, require

PROBABILITY_TOLERANCE = 1e-8


def _names(names: Sequence[str] | None, count: int, prefix: str, what: str) -> tuple[str, ...]:
    if names is None:
        return tuple(f"{prefix}{k}" for k in range(count))
    names = tuple(str(name) for name in names)
    if len(names) != count:
        raise ValueError(f"{what} has {len(names)} names for {count} entries")
    return names


@dataclass(frozen=True, eq=False)
class StateAdversarialGame:
    """A finite state-adversarial Markov game.

    :param transitions: ``p(s'|s, a)`` with shape ``[S, A_1, ..., A_n, S]``.
    :param rewards: expected stage rewards ``r^i(s, a)`` with shape ``[n, S, A_1, ..., A_n]``.
    :param gamma: discount factor in ``[0, 1)``.
    :param admissible: boolean ``[n, S, S]``; ``admissible[i, s, s_hat]`` is True where adversary ``i``
        may show ``s_hat`` in true state ``s``. The true state itself must be admissible.
    :param state_names: optional names of the states (for printing).
    :param action_names: optional per-agent action names (for printing).
    :param name: optional name of the game.
    """

    transitions: np.ndarray
    rewards: np.ndarray
    gamma: float
    admissible: np.ndarray
    state_names: tuple[str, ...] | None = None
    action_names: tuple[tuple[str, ...], ...] | None = None
    name: str = "state-adversarial game"
    action_counts: tuple[int, ...] = field(init=False)

    def __post_init__(self) -> None:
        rewards = np.asarray(self.rewards, dtype=float)
        transitions = np.asarray(self.transitions, dtype=float)
        if rewards.ndim < 3:
            raise ValueError(f"rewards must have shape [n, S, A_1, ..., A_n], got shape {rewards.shape}")
        num_agents, num_states = rewards.shape[0], rewards.shape[1]
        action_counts = tuple(int(a) for a in rewards.shape[2:])
        if len(action_counts) != num_agents:
            raise ValueError(f"rewards has {num_agents} agents but {len(action_counts)} action axes: {rewards.shape}")
        if num_states < 1 or min(action_counts) < 1:
            raise ValueError(f"rewards needs at least one state and one action per agent, got shape {rewards.shape}")
        expected = (num_states, *action_counts, num_states)
        if transitions.shape != expected:
            raise ValueError(f"transitions must have shape {expected} to match rewards, got {transitions.shape}")
        for array, what in ((rewards, "rewards"), (transitions, "transitions")):
            if not np.all(np.isfinite(array)):
                raise ValueError(f"{what} contains non-finite values")
        if np.any(transitions < 0):
            index = tuple(int(k) for k in np.argwhere(transitions < 0)[0])
            raise ValueError(f"transitions has a negative probability at index {index}")
        sums = transitions.sum(axis=-1)
        if np.any(np.abs(sums - 1) > PROBABILITY_TOLERANCE):
            index = tuple(int(k) for k in np.argwhere(np.abs(sums - 1) > PROBABILITY_TOLERANCE)[0])
            raise ValueError(f"transitions[{index}] sums to {sums[index]:.6g}, not 1")
        require(is_number(self.gamma) and 0 <= self.gamma < 1, "gamma", "a number in [0, 1)", self.gamma)
        admissible = np.asarray(self.admissible)
        if admissible.shape != (num_agents, num_states, num_states):
            raise ValueError(
                f"admissible must have shape {(num_agents, num_states, num_states)}, got {admissible.shape}"
            )
        if admissible.dtype != bool:
            if not np.all((admissible == 0) | (admissible == 1)):
                raise ValueError("admissible must be boolean (or 0/1)")
            admissible = admissible.astype(bool)
        for i in range(num_agents):
            missing = np.flatnonzero(~np.diagonal(admissible[i]))
            if missing.size:
                raise ValueError(
                    f"admissible[{i}, {missing[0]}, {missing[0]}] is False: the true state must be admissible"
                )
        state_names = _names(self.state_names, num_states, "s", "state_names")
        if self.action_names is None:
            action_names = tuple(_names(None, count, "a", "") for count in action_counts)
        else:
            if len(self.action_names) != num_agents:
                raise ValueError(f"action_names has {len(self.action_names)} agents, the game has {num_agents}")
            action_names = tuple(
                _names(names, count, "a", f"action_names[{i}]")
                for i, (names, count) in enumerate(zip(self.action_names, action_counts))
            )
        # frozen dataclass: store the validated, read-only copies
        for key, value in (("rewards", rewards), ("transitions", transitions), ("admissible", admissible)):
            value = value.copy()
            value.setflags(write=False)
            object.__setattr__(self, key, value)
        object.__setattr__(self, "gamma", float(self.gamma))
        object.__setattr__(self, "state_names", state_names)
        object.__setattr__(self, "action_names", action_names)
        object.__setattr__(self, "action_counts", action_counts)

    @classmethod
    def from_radius(
        cls,
        transitions: np.ndarray,
        rewards: np.ndarray,
        gamma: float,
        radius: float | Sequence[float],
        distances: np.ndarray | None = None,
        state_coordinates: np.ndarray | None = None,
        norm_ord: float = np.inf,
        **kwargs,
    ) -> StateAdversarialGame:
        """Build the admissible sets of Definition 1: ``B^i(s) = {s_hat : ||s_hat - s|| <= d_i}``.

        :param transitions: see :class:`StateAdversarialGame`.
        :param rewards: see :class:`StateAdversarialGame`.
        :param gamma: discount factor.
        :param radius: the radius ``d`` (one number, or one per agent), >= 0.
        :param distances: a ``[S, S]`` matrix of state distances (give this or ``state_coordinates``).
        :param state_coordinates: ``[S, k]`` state vectors; distances are ``numpy.linalg.norm`` of
            their differences with order ``norm_ord`` (default: l_inf, as in the paper's experiments).
        :param norm_ord: the norm order for ``state_coordinates``.
        :param kwargs: names, passed on to the constructor.
        :return: the game.
        """
        num_agents, num_states = np.shape(rewards)[0], np.shape(rewards)[1]
        if (distances is None) == (state_coordinates is None):
            raise ValueError("give exactly one of distances or state_coordinates")
        if state_coordinates is not None:
            coordinates = np.asarray(state_coordinates, dtype=float)
            if coordinates.ndim == 1:
                coordinates = coordinates[:, None]
            if coordinates.ndim != 2 or coordinates.shape[0] != num_states:
                raise ValueError(f"state_coordinates must have shape [{num_states}, k], got {coordinates.shape}")
            difference = coordinates[:, None, :] - coordinates[None, :, :]
            distances = np.linalg.norm(difference, ord=norm_ord, axis=-1)
        distances = np.asarray(distances, dtype=float)
        if distances.shape != (num_states, num_states):
            raise ValueError(f"distances must have shape {(num_states, num_states)}, got {distances.shape}")
        if not np.all(np.isfinite(distances)) or np.any(distances < 0) or np.any(np.diagonal(distances) != 0):
            raise ValueError("distances must be finite, >= 0, with a zero diagonal")
        radii = np.broadcast_to(np.asarray(radius, dtype=float), (num_agents,)) if np.ndim(radius) == 0 else None
        if radii is None:
            radii = np.asarray(radius, dtype=float)
            if radii.shape != (num_agents,):
                raise ValueError(f"radius must be one number or one per agent ({num_agents}), got {describe(radius)}")
        if not np.all(np.isfinite(radii)) or np.any(radii < 0):
            raise ValueError(f"radius must be >= 0, got {describe(radius)}")
        # a small slack so that a radius equal to a distance counts as inside the ball despite rounding
        admissible = distances[None, :, :] <= radii[:, None, None] + 1e-12
        return cls(transitions=transitions, rewards=rewards, gamma=gamma, admissible=admissible, **kwargs)

    @property
    def num_agents(self) -> int:
        return self.rewards.shape[0]

    @property
    def num_states(self) -> int:
        return self.rewards.shape[1]

    @property
    def num_joint_actions(self) -> int:
        return int(np.prod(self.action_counts))

    @property
    def flat_transitions(self) -> np.ndarray:
        """``[S, J, S]`` with joint actions in C order."""
        return self.transitions.reshape(self.num_states, self.num_joint_actions, self.num_states)

    @property
    def flat_rewards(self) -> np.ndarray:
        """``[n, S, J]`` with joint actions in C order."""
        return self.rewards.reshape(self.num_agents, self.num_states, self.num_joint_actions)

    def admissible_states(self, agent: int, state: int) -> np.ndarray:
        """Indices of the perceived states adversary ``agent`` may show in true ``state``."""
        return np.flatnonzero(self.admissible[agent, state])

    def is_zero_sum(self) -> bool:
        """True for two agents whose rewards add up to zero everywhere."""
        return self.num_agents == 2 and bool(np.allclose(self.rewards[0], -self.rewards[1], atol=1e-12))

    def without_perturbation(self) -> StateAdversarialGame:
        """The same game with radius 0: every adversary must show the true state (a Markov game)."""
        truthful = np.broadcast_to(np.eye(self.num_states, dtype=bool), self.admissible.shape)
        return StateAdversarialGame(
            self.transitions, self.rewards, self.gamma, truthful, self.state_names, self.action_names, self.name
        )

    def __str__(self) -> str:
        lines = [
            f"{self.name}: {self.num_agents} agent(s), {self.num_states} states, actions {self.action_counts}, "
            f"gamma {self.gamma}"
        ]
        for i in range(self.num_agents):
            merged = [
                f"{self.state_names[s]}->{{{', '.join(self.state_names[h] for h in self.admissible_states(i, s))}}}"
                for s in range(self.num_states)
                if self.admissible[i, s].sum() > 1
            ]
            lines.append(f"  adversary {i} may show: {'; '.join(merged) if merged else 'only the true state'}")
        return "\n".join(lines)


def _check_agent_index(game: StateAdversarialGame, agent: int) -> int:
    require(is_integer(agent) and 0 <= agent < game.num_agents, "agent", f"an index in [0, {game.num_agents})", agent)
    return int(agent)


def _check_rows(policy: np.ndarray, what: str) -> None:
    if not np.all(np.isfinite(policy)):
        raise ValueError(f"{what} contains non-finite values")
    if np.any(policy < -PROBABILITY_TOLERANCE):
        row = int(np.argwhere(policy < -PROBABILITY_TOLERANCE)[0][0])
        raise ValueError(f"{what} has a negative probability in row {row}")
    sums = policy.sum(axis=-1)
    bad = np.flatnonzero(np.abs(sums - 1) > 1e-6)
    if bad.size:
        raise ValueError(f"{what} row {bad[0]} sums to {sums[bad[0]]:.6g}, not 1")


def _policy_arrays(
    game: StateAdversarialGame, policies: Sequence[np.ndarray], name: str, shape_text: str, shapes: list[tuple]
) -> list[np.ndarray]:
    """One float array per agent, of the expected shape, each row a probability distribution."""
    if not isinstance(policies, (list, tuple, np.ndarray)):
        raise ValueError(f"{name} must be a list with one array per agent, got {describe(policies)}")
    if isinstance(policies, np.ndarray) and policies.dtype != object and policies.ndim != 3:
        raise ValueError(
            f"{name} must be a list of {game.num_agents} arrays of shape {shape_text}, got one array {policies.shape}"
        )
    if len(policies) != game.num_agents:
        raise ValueError(f"{name} has {len(policies)} policies for {game.num_agents} agents")
    arrays = []
    for i, (policy, expected) in enumerate(zip(policies, shapes)):
        policy = np.array(policy, dtype=float)
        if policy.shape != expected:
            raise ValueError(f"{name}[{i}] must have shape {expected}, got {policy.shape}")
        _check_rows(policy, f"{name}[{i}]")
        arrays.append(policy)
    return arrays


def check_agent_policies(game: StateAdversarialGame, pi: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Validate agent policies: ``pi[i]`` has shape ``[S, A_i]``, rows on PERCEIVED states.

    :param game: the game.
    :param pi: one array per agent.
    :return: float copies, rows clipped at 0 and renormalised (to remove rounding only).
    """
    shapes = [(game.num_states, count) for count in game.action_counts]
    checked = []
    for policy in _policy_arrays(game, pi, "pi", "[S, A_i]", shapes):
        policy = np.clip(policy, 0, None)
        checked.append(policy / policy.sum(axis=1, keepdims=True))
    return checked


def check_adversary_policies(game: StateAdversarialGame, chi: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Validate adversary policies: ``chi[i]`` has shape ``[S, S]`` (true -> perceived), on admissible sets.

    :param game: the game.
    :param chi: one array per agent.
    :return: float copies, rows clipped at 0 and renormalised (to remove rounding only).
    """
    shapes = [(game.num_states, game.num_states)] * game.num_agents
    checked = []
    for i, policy in enumerate(_policy_arrays(game, chi, "chi", "[S, S]", shapes)):
        outside = (policy > PROBABILITY_TOLERANCE) & ~game.admissible[i]
        if outside.any():
            s, s_hat = (int(k) for k in np.argwhere(outside)[0])
            raise ValueError(f"chi[{i}] shows state {s_hat} in true state {s}, which is not admissible")
        policy = np.where(game.admissible[i], np.clip(policy, 0, None), 0.0)
        checked.append(policy / policy.sum(axis=1, keepdims=True))
    return checked


def uniform_agent_policies(game: StateAdversarialGame) -> list[np.ndarray]:
    """Every agent picks uniformly among its actions in every perceived state."""
    return [np.full((game.num_states, count), 1.0 / count) for count in game.action_counts]


def truthful_adversaries(game: StateAdversarialGame) -> list[np.ndarray]:
    """Every adversary shows the true state (no perturbation)."""
    return [np.eye(game.num_states) for _ in range(game.num_agents)]


def uniform_admissible_adversaries(game: StateAdversarialGame) -> list[np.ndarray]:
    """Every adversary shows a uniformly random admissible state."""
    return [mask / mask.sum(axis=1, keepdims=True) for mask in game.admissible.astype(float)]


def random_agent_policies(game: StateAdversarialGame, rng: np.random.Generator) -> list[np.ndarray]:
    """Random stochastic agent policies (Dirichlet(1) rows)."""
    return [rng.dirichlet(np.ones(count), size=game.num_states) for count in game.action_counts]


def random_admissible_adversaries(game: StateAdversarialGame, rng: np.random.Generator) -> list[np.ndarray]:
    """Random stochastic adversary policies supported on the admissible sets."""
    weights = rng.exponential(size=game.admissible.shape) * game.admissible
    return [w / w.sum(axis=1, keepdims=True) for w in weights]


def deterministic_policy(actions: Sequence[int], num_actions: int) -> np.ndarray:
    """One-hot policy rows from an action index per state.

    :param actions: action index per (perceived) state.
    :param num_actions: number of actions.
    :return: ``[len(actions), num_actions]``.
    """
    actions = np.asarray(actions, dtype=int)
    if actions.ndim != 1 or np.any(actions < 0) or np.any(actions >= num_actions):
        raise ValueError(f"actions must be indices in [0, {num_actions}), got {describe(actions.tolist())}")
    return np.eye(num_actions)[actions]


def effective_policies(pi: Sequence[np.ndarray], chi: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Action distribution of each agent in each TRUE state: ``mu^i(a|s) = sum_h chi^i(h|s) pi^i(a|h)``."""
    return [adversary @ policy for policy, adversary in zip(pi, chi)]


def joint_action_probabilities(mus: Sequence[np.ndarray]) -> np.ndarray:
    """``[S, J]`` product of independent per-agent action distributions, joint actions in C order."""
    joint = mus[0]
    for mu in mus[1:]:
        joint = (joint[:, :, None] * mu[:, None, :]).reshape(joint.shape[0], -1)
    return joint


def marginalize_others(tensor: np.ndarray, mus: Sequence[np.ndarray], agent: int) -> np.ndarray:
    """Average a ``[S, A_1, ..., A_n, *rest]`` tensor over every agent but ``agent``.

    Agent ``j``'s action in true state ``s`` is drawn from ``mus[j][s]``.

    :return: ``[S, A_agent, *rest]``.
    """
    out = tensor
    # from the last agent down, so that removing an axis never shifts the axes still to be removed
    for j in reversed(range(len(mus))):
        if j == agent:
            continue
        shape = [1] * out.ndim
        shape[0], shape[1 + j] = mus[j].shape
        out = (out * mus[j].reshape(shape)).sum(axis=1 + j)
    return out


def condition_on_perceptions(tensor: np.ndarray, pi: Sequence[np.ndarray]) -> np.ndarray:
    """Replace each action axis of a ``[S, A_1, ..., A_n, *rest]`` tensor by a perceived-state axis.

    Entry ``[s, h_1, ..., h_n, ...]`` is the expectation when agent ``i`` acts ``pi[i](.|h_i)``.

    :return: ``[S, S, ..., S, *rest]`` (``n`` perceived-state axes).
    """
    out = tensor
    for i, policy in enumerate(pi):
        out = np.moveaxis(np.tensordot(out, policy, axes=([1 + i], [1])), -1, 1 + i)
    return out
