"""Exact policy evaluation, the robust Bellman operator of eqs. (13)/(15), and Monte-Carlo checks.

Notation: ``V^i_{pi,chi}(s) = E[sum_t gamma^t r^i(s_t, a_t) | s_0 = s]`` (eq. 7) when every adversary ``j``
shows ``s_hat^j ~ chi^j(.|s_t)`` and every agent acts ``a^j ~ pi^j(.|s_hat^j)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sb3_rmarl.common.validation import check_integer
from sb3_rmarl.tabular.game import (
    StateAdversarialGame,
    _check_agent_index,
    check_adversary_policies,
    check_agent_policies,
    effective_policies,
    joint_action_probabilities,
    marginalize_others,
)
from sb3_rmarl.tabular.mdp import solve_mdp


def induced_chain(game: StateAdversarialGame, pi: Sequence[np.ndarray], chi: Sequence[np.ndarray]):
    """The Markov chain over true states that ``(pi, chi)`` induce.

    :return: ``(P [S, S], r [n, S])``: next-state matrix and expected stage reward of each agent.
    """
    pi, chi = check_agent_policies(game, pi), check_adversary_policies(game, chi)
    joint = joint_action_probabilities(effective_policies(pi, chi))
    chain = np.einsum("sj,sjt->st", joint, game.flat_transitions)
    rewards = np.einsum("sj,isj->is", joint, game.flat_rewards)
    return chain, rewards


def evaluate(game: StateAdversarialGame, pi: Sequence[np.ndarray], chi: Sequence[np.ndarray]) -> np.ndarray:
    """Exact values ``V[i, s]`` (eq. 7) by one linear solve of the induced chain.

    :param game: the game.
    :param pi: agent policies, ``pi[i]`` of shape ``[S, A_i]`` on perceived states.
    :param chi: adversary policies, ``chi[i]`` of shape ``[S, S]`` on true states.
    :return: ``[n, S]``.
    """
    chain, rewards = induced_chain(game, pi, chi)
    return np.linalg.solve(np.eye(game.num_states) - game.gamma * chain, rewards.T).T


def agent_induced_mdp(game: StateAdversarialGame, pi: Sequence[np.ndarray], chi: Sequence[np.ndarray], agent: int):
    """The MDP over TRUE states that agent ``agent`` faces when the others play ``(pi^-i, chi^-i)``.

    :return: ``(r [S, A_i], P [S, A_i, S])``: expected reward and transitions of each own action.
    """
    agent = _check_agent_index(game, agent)
    pi, chi = check_agent_policies(game, pi), check_adversary_policies(game, chi)
    mus = effective_policies(pi, chi)
    return marginalize_others(game.rewards[agent], mus, agent), marginalize_others(game.transitions, mus, agent)


def agent_action_values(
    game: StateAdversarialGame, pi: Sequence[np.ndarray], chi: Sequence[np.ndarray], agent: int, values: np.ndarray
) -> np.ndarray:
    """``Q^i(s, a^i) = E_{a^-i}[r^i(s, a) + gamma sum_s' p(s'|s, a) V(s')]`` with the others' actions
    drawn from their perceived-state policies under their adversaries (eq. 12 averaged over ``a^-i``).

    :param values: ``[S]`` continuation values ``V^i``.
    :return: ``[S, A_i]``.
    """
    rewards, transitions = agent_induced_mdp(game, pi, chi, agent)
    values = np.asarray(values, dtype=float)
    if values.shape != (game.num_states,):
        raise ValueError(f"values must have shape ({game.num_states},), got {values.shape}")
    return rewards + game.gamma * transitions @ values


@dataclass(frozen=True)
class RobustBellmanStep:
    """One application of the robust Bellman operator ``Psi^i`` (eq. 15) to a value vector.

    :param values: ``[S]`` the new values ``psi^i_s(v)``.
    :param action_values: ``[S, A_i]`` the look-ahead ``Q^i(s, a^i)`` that the max-min acts on.
    :param maximizing_actions: ``[S]`` an action that attains the maximum in each true state.
    """

    values: np.ndarray
    action_values: np.ndarray
    maximizing_actions: np.ndarray


def robust_bellman_operator(
    game: StateAdversarialGame, pi: Sequence[np.ndarray], chi: Sequence[np.ndarray], agent: int, values: np.ndarray
) -> RobustBellmanStep:
    """The robust Bellman operator ``Psi^i_{pi,chi}`` of eq. (15) for given ``pi^-i, chi^-i``.

    ``psi^i_s(v) = max_{pi^i} min_{chi^i} f^i_s(v, pi^i, pi^-i, chi^i, chi^-i)`` (eq. 14). In state ``s``
    the inner minimum picks the worst admissible perceived state ``h`` for the chosen ``pi^i(.|h)``;
    the outer maximum may choose ``pi^i(.|h)`` freely for every ``h``, e.g. the best action of state
    ``s`` for EVERY admissible ``h``, after which the adversary has nothing left to spoil. So state by
    state the max-min equals ``max_a Q^i(s, a)``: eq. (15) is the full-information Bellman optimality
    operator, and it ignores that one ``pi^i(.|h)`` must serve all true states that can look like ``h``
    (see :func:`adversarial_bellman_operator` for the operator with ``pi^i`` held fixed).

    ``agent``'s own entries of ``pi`` and ``chi`` are ignored (they are the operator's variables).

    :param values: ``[S]`` the vector ``v^i`` the operator acts on.
    :return: the new values with the maximising actions.
    """
    q_values = agent_action_values(game, pi, chi, agent, values)
    # max over pi^i of min over h in B^i(s): giving every admissible h the best action of s makes the
    # minimum over h equal to max_a Q(s, a), and no choice can beat that upper bound
    return RobustBellmanStep(q_values.max(axis=1), q_values, q_values.argmax(axis=1))


def adversarial_bellman_operator(
    game: StateAdversarialGame, pi: Sequence[np.ndarray], chi: Sequence[np.ndarray], agent: int, values: np.ndarray
) -> np.ndarray:
    """The robust operator with agent ``agent``'s policy FIXED: ``min_{chi^i} f^i_s(v, pi, chi^i, chi^-i)``.

    ``[T v](s) = min_{h in B^i(s)} sum_a pi^i(a|h) Q^i(s, a)``: the Bellman optimality operator of
    adversary ``agent``; its fixed point is ``agent``'s value against its best-responding adversary.

    :return: ``[S]``.
    """
    q_values = agent_action_values(game, pi, chi, agent, values)
    policy = check_agent_policies(game, pi)[agent]
    per_perception = q_values @ policy.T  # [s, h]: agent's look-ahead if it believes it is in h
    return np.where(game.admissible[agent], per_perception, np.inf).min(axis=1)


def robust_value_fixed_point(
    game: StateAdversarialGame, pi: Sequence[np.ndarray], chi: Sequence[np.ndarray], agent: int
) -> tuple[np.ndarray, np.ndarray]:
    """The unique fixed point ``V^i`` of eq. (13) (Theorem 2), exactly, by policy iteration.

    By the collapse explained in :func:`robust_bellman_operator` this is agent ``agent``'s optimal
    value when it could act on the TRUE state, the others playing ``(pi^-i, chi^-i)``; it bounds from
    above what any perceived-state policy can reach against any adversary.

    :return: ``(V [S], Q [S, A_i])``.
    """
    rewards, transitions = agent_induced_mdp(game, pi, chi, agent)
    solution = solve_mdp(rewards, transitions, game.gamma)
    return solution.values, solution.action_values


def monte_carlo_values(
    game: StateAdversarialGame,
    pi: Sequence[np.ndarray],
    chi: Sequence[np.ndarray],
    initial_state: int,
    num_episodes: int = 2000,
    horizon: int | None = None,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Estimate ``V[:, initial_state]`` by sampling perceived states, actions and transitions.

    :param horizon: episode length; default: long enough that the cut-off tail is below 1e-6 of the
        largest stage reward over ``1 - gamma``.
    :return: ``(mean [n], standard error [n])`` of the discounted returns.
    """
    pi, chi = check_agent_policies(game, pi), check_adversary_policies(game, chi)
    check_integer("initial_state", initial_state, 0)
    check_integer("num_episodes", num_episodes, 2)
    if initial_state >= game.num_states:
        raise ValueError(f"initial_state must be in [0, {game.num_states}), got {initial_state}")
    if horizon is None:
        horizon = 1 if game.gamma == 0 else int(np.ceil(np.log(1e-6) / np.log(game.gamma)))
    check_integer("horizon", horizon, 1)
    rng = np.random.default_rng(seed)
    n = game.num_agents
    states = np.full(num_episodes, initial_state)
    returns = np.zeros((num_episodes, n))
    discount = 1.0

    def sample(rows: np.ndarray) -> np.ndarray:  # one categorical draw per row
        return (rows.cumsum(axis=1) < rng.random((rows.shape[0], 1))).sum(axis=1).clip(max=rows.shape[1] - 1)

    for _ in range(horizon):
        actions = [sample(pi[i][sample(chi[i][states])]) for i in range(n)]
        joint = np.ravel_multi_index(actions, game.action_counts)
        returns += discount * game.flat_rewards[:, states, joint].T
        states = sample(game.flat_transitions[states, joint])
        discount *= game.gamma
    return returns.mean(axis=0), returns.std(axis=0, ddof=1) / np.sqrt(num_episodes)
