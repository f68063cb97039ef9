"""Search over agent policies on perceived states: exact gradients, projected ascent, enumeration.

Policies on perceived states are not optimised by dynamic programming: one row ``pi^i(.|h)`` acts in
every true state the adversary can make look like ``h``, so the value is a non-concave (rational)
function of the policy. These helpers are the honest fallbacks: enumerate deterministic policies
where that is small, then climb with exact gradients from the best of them (a local method).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence

import numpy as np

from sb3_rmarl.common.validation import describe
from sb3_rmarl.tabular.game import (
    StateAdversarialGame,
    effective_policies,
    joint_action_probabilities,
    marginalize_others,
)


def project_rows_to_simplex(matrix: np.ndarray) -> np.ndarray:
    """Euclidean projection of every row onto the probability simplex (sort-and-threshold method)."""
    matrix = np.asarray(matrix, dtype=float)
    width = matrix.shape[-1]
    ordered = -np.sort(-matrix, axis=-1)
    cumulative = np.cumsum(ordered, axis=-1) - 1.0
    positive = ordered - cumulative / np.arange(1, width + 1) > 0
    count = positive.sum(axis=-1, keepdims=True)  # >= 1: the largest entry always qualifies
    threshold = np.take_along_axis(cumulative, count - 1, axis=-1) / count
    return np.maximum(matrix - threshold, 0.0)


def check_distribution(game: StateAdversarialGame, distribution: np.ndarray | None, what: str) -> np.ndarray:
    """Validate an initial state distribution (default: uniform over states)."""
    if distribution is None:
        return np.full(game.num_states, 1.0 / game.num_states)
    distribution = np.asarray(distribution, dtype=float)
    if distribution.shape != (game.num_states,):
        raise ValueError(f"{what} must have shape ({game.num_states},), got {distribution.shape}")
    if not np.all(np.isfinite(distribution)) or np.any(distribution < 0) or abs(distribution.sum() - 1) > 1e-6:
        raise ValueError(f"{what} must be a probability vector over the {game.num_states} states")
    return distribution / distribution.sum()


def check_weights(game: StateAdversarialGame, weights: Sequence[float] | None) -> np.ndarray:
    """Validate per-agent objective weights (default: the mean over agents)."""
    if weights is None:
        return np.full(game.num_agents, 1.0 / game.num_agents)
    weights = np.asarray(weights, dtype=float)
    if weights.shape != (game.num_agents,) or not np.all(np.isfinite(weights)) or np.any(weights < 0):
        raise ValueError(f"weights must be {game.num_agents} finite numbers >= 0, got {describe(weights.tolist())}")
    if weights.sum() <= 0:
        raise ValueError("weights must not all be zero")
    return weights


def weighted_value_and_gradient(
    game: StateAdversarialGame,
    pi: Sequence[np.ndarray],
    chi: Sequence[np.ndarray],
    weights: np.ndarray,
    initial_distribution: np.ndarray,
) -> tuple[float, np.ndarray, list[np.ndarray]]:
    """Objective ``J = p0^T sum_i w_i V^i`` with ``chi`` fixed, and its exact gradient in every ``pi^i``.

    ``dJ / dpi^i(a|h) = sum_s d(s) chi^i(h|s) Q^i_w(s, a)``, with ``d = p0^T (I - gamma P)^-1`` the
    discounted state occupancy and ``Q^i_w`` the weighted look-ahead averaged over the others' actions.

    :return: ``(J, V_w [S], [dJ/dpi^i of shape [S, A_i]])``.
    """
    mus = effective_policies(pi, chi)
    joint = joint_action_probabilities(mus)
    weighted_rewards = np.tensordot(weights, game.rewards, axes=1)  # [S, A_1, ..., A_n]
    chain = np.einsum("sj,sjt->st", joint, game.flat_transitions)
    stage = np.einsum("sj,sj->s", joint, weighted_rewards.reshape(game.num_states, -1))
    system = np.eye(game.num_states) - game.gamma * chain
    values = np.linalg.solve(system, stage)
    occupancy = np.linalg.solve(system.T, initial_distribution)
    look_ahead = weighted_rewards + game.gamma * game.transitions @ values
    gradients = [
        chi[i].T @ (occupancy[:, None] * marginalize_others(look_ahead, mus, i)) for i in range(game.num_agents)
    ]
    return float(initial_distribution @ values), values, gradients


def projected_ascent(
    objective: Callable[[list[np.ndarray]], float],
    gradient: Callable[[list[np.ndarray]], list[np.ndarray]],
    start: Sequence[np.ndarray],
    max_steps: int = 200,
    min_step: float = 1e-7,
    frozen: Sequence[bool] | None = None,
) -> tuple[list[np.ndarray], float]:
    """Projected gradient ascent with a backtracking step, accepting only true improvements.

    :param objective: the function to maximise (it may include an inner minimisation).
    :param gradient: an ascent direction per policy (for a max-min: the gradient at the active minimiser).
    :param start: starting policies.
    :param max_steps: cap on accepted steps.
    :param min_step: stop when no step at least this long improves.
    :param frozen: per policy, True to keep it fixed.
    :return: ``(policies, objective value)``: a local optimum, never worse than the start.
    """
    policies = [np.array(p, dtype=float) for p in start]
    frozen = [False] * len(policies) if frozen is None else list(frozen)
    value, step = objective(policies), 1.0
    for _ in range(max_steps):
        directions = gradient(policies)
        scale = max(np.abs(d).max() for d, fixed in zip(directions, frozen) if not fixed)
        if scale <= 0:
            break
        improved = False
        while step >= min_step:
            candidate = [
                p if fixed else project_rows_to_simplex(p + step * d / scale)
                for p, d, fixed in zip(policies, directions, frozen)
            ]
            candidate_value = objective(candidate)
            if candidate_value > value + 1e-12 * (1 + abs(value)):
                policies, value, improved = candidate, candidate_value, True
                step = min(1.0, 2 * step)
                break
            step /= 2
        if not improved:
            break
    return policies, value


def all_deterministic_policies(num_states: int, num_actions: int) -> np.ndarray:
    """``[A^S, S]`` every map from states to actions (C order: the last state varies fastest)."""
    grid = np.array(list(itertools.product(range(num_actions), repeat=num_states)), dtype=int)
    return grid.reshape(-1, num_states)


def evaluate_deterministic_batch(
    rewards: np.ndarray, transitions: np.ndarray, adversary: np.ndarray, gamma: float, policies: np.ndarray
) -> np.ndarray:
    """Values in every TRUE state of many deterministic perceived-state policies of one agent.

    :param rewards: ``[S, A]`` the agent's induced stage rewards (others averaged out).
    :param transitions: ``[S, A, S]`` its induced transitions.
    :param adversary: ``[S, S]`` its adversary's policy (true -> perceived).
    :param policies: ``[K, S]`` action per perceived state.
    :return: ``[K, S]``.
    """
    num_states, num_actions = rewards.shape
    out = np.empty(policies.shape, dtype=float)
    for start in range(0, len(policies), 2048):
        chunk = policies[start : start + 2048]
        one_hot = np.eye(num_actions)[chunk]  # [K, h, a]
        mu = np.einsum("sh,kha->ksa", adversary, one_hot)
        chain = np.einsum("ksa,sat->kst", mu, transitions)
        stage = np.einsum("ksa,sa->ks", mu, rewards)
        out[start : start + 2048] = np.linalg.solve(np.eye(num_states) - gamma * chain, stage[..., None])[..., 0]
    return out
