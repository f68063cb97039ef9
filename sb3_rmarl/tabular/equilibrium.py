"""Definition 2 made checkable: exploitability, perception conflicts, and an equilibrium search.

For a profile ``(pi, chi)`` and each agent ``i``, let ``V^{i*}`` be the fixed point of eq. (9)/(13)
given ``(pi^-i, chi^-i)`` and ``Q^{i*}`` its look-ahead. In state ``s`` the one-step payoff of eq. (11)
is ``J^i_s = sum_h chi^i(h|s) pi^i(.|h) . Q^{i*}(s, .)``. The two inequalities of eq. (10) hold at ``s``
exactly when both gains below are zero:

- agent gain ``V^{i*}(s) - J^i_s`` (the best ``pi^i`` against ``chi^i`` reaches ``max_a Q^{i*}(s, a)``),
- adversary gain ``J^i_s - min_{h in B^i(s)} pi^i(.|h) . Q^{i*}(s, .)``.

Together they are zero iff ``pi^i(.|h)`` is optimal for true state ``s`` at EVERY admissible ``h``. A
perceived state ``h`` that two true states with disjoint optimal-action sets can both show is a
*perception conflict*: then no ``pi^i`` satisfies eq. (10) in both states, whatever ``chi`` does.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sb3_rmarl.common.validation import check_integer, check_number, describe
from sb3_rmarl.tabular.best_response import adversary_best_response
from sb3_rmarl.tabular.evaluation import evaluate, robust_value_fixed_point
from sb3_rmarl.tabular.game import (
    StateAdversarialGame,
    check_adversary_policies,
    check_agent_policies,
    effective_policies,
    joint_action_probabilities,
    marginalize_others,
    truthful_adversaries,
    uniform_agent_policies,
)
from sb3_rmarl.tabular.zero_sum import solve_matrix_game

OPTIMALITY_TOLERANCE = 1e-9


@dataclass(frozen=True)
class PerceptionConflict:
    """Perceived state ``perceived_state`` of agent ``agent`` can stand for true states whose optimal
    action sets (under eq. 13's ``Q^{i*}``) share no action.

    :param agent: the agent.
    :param perceived_state: the perceived state ``h``.
    :param true_states: the true states that can be shown as ``h``.
    :param optimal_actions: per true state, the actions attaining ``max_a Q^{i*}(s, a)``.
    :param minimax_regret: ``min_{pi(.|h)} max_s [V^{i*}(s) - pi(.|h) . Q^{i*}(s, .)]`` (exact LP): no
        policy row at ``h`` comes closer than this to optimal in all those true states.
    """

    agent: int
    perceived_state: int
    true_states: tuple[int, ...]
    optimal_actions: tuple[tuple[int, ...], ...]
    minimax_regret: float

    def describe(self, game: StateAdversarialGame) -> str:
        names, actions = game.state_names, game.action_names[self.agent]
        wants = ", ".join(
            f"true {names[s]} needs {{{', '.join(actions[a] for a in best)}}}"
            for s, best in zip(self.true_states, self.optimal_actions)
        )
        return (
            f"agent {self.agent} sees {names[self.perceived_state]} in true states "
            f"{{{', '.join(names[s] for s in self.true_states)}}}: {wants}; one action distribution there "
            f"stays >= {self.minimax_regret:.4f} below optimal in one of them"
        )


@dataclass(frozen=True)
class Exploitability:
    """How far ``(pi, chi)`` is from a robust perfect Nash equilibrium (Definition 2).

    :param agent_gain: ``[n, S]`` gain of agent ``i`` from deviating in eq. (10), left inequality.
    :param adversary_gain: ``[n, S]`` gain of adversary ``i`` from deviating, right inequality.
    :param values: ``[n, S]`` the profile's actual values (eq. 7).
    :param robust_values: ``[n, S]`` ``V^{i*}``, the eq. (13) fixed points given the others.
    :param adversary_policy_gain: ``[n, S]`` exact gain of a whole-policy adversary deviation.
    :param agent_policy_gain_bound: ``[n, S]`` ``V^{i*} - V^i``: an upper bound on any whole-policy
        agent deviation (a perceived-state policy cannot beat acting on the true state).
    :param conflicts: perception conflicts under the current ``pi^-i, chi^-i``.
    """

    agent_gain: np.ndarray
    adversary_gain: np.ndarray
    values: np.ndarray
    robust_values: np.ndarray
    adversary_policy_gain: np.ndarray
    agent_policy_gain_bound: np.ndarray
    conflicts: tuple[PerceptionConflict, ...]
    state_names: tuple[str, ...]

    @property
    def per_state(self) -> np.ndarray:
        """``[S]`` the largest gain any agent or adversary gets by deviating in each state."""
        return np.maximum(self.agent_gain, self.adversary_gain).max(axis=0)

    @property
    def value(self) -> float:
        """The largest gain anywhere: >= 0, and 0 exactly at a robust perfect Nash equilibrium."""
        return float(self.per_state.max())

    def is_equilibrium(self, tolerance: float = 1e-8) -> bool:
        return self.value <= tolerance

    def __str__(self) -> str:
        per_state = ", ".join(f"{name} {gap:.4g}" for name, gap in zip(self.state_names, self.per_state))
        lines = [f"exploitability {self.value:.4g} (per state: {per_state})"]
        for i in range(self.agent_gain.shape[0]):
            lines.append(
                f"  agent {i}: gain {np.round(self.agent_gain[i], 4).tolist()}, adversary gain "
                f"{np.round(self.adversary_gain[i], 4).tolist()}"
            )
        return "\n".join(lines)


def _conflicts(game: StateAdversarialGame, agent: int, robust: np.ndarray, q_values: np.ndarray):
    scale = OPTIMALITY_TOLERANCE * (1 + np.abs(q_values).max())
    optimal = q_values >= robust[:, None] - scale  # [s, a]
    found = []
    for h in range(game.num_states):
        sources = np.flatnonzero(game.admissible[agent][:, h])
        if len(sources) > 1 and not np.logical_and.reduce(optimal[sources], axis=0).any():
            # regret matrix: rows = own actions (maximiser, payoff minus regret), columns = true states
            payoff = (q_values[sources] - robust[sources, None]).T
            regret = -solve_matrix_game(payoff).value
            best = tuple(tuple(int(a) for a in np.flatnonzero(optimal[s])) for s in sources)
            found.append(PerceptionConflict(agent, h, tuple(int(s) for s in sources), best, max(regret, 0.0)))
    return found


def exploitability(game: StateAdversarialGame, pi: Sequence[np.ndarray], chi: Sequence[np.ndarray]) -> Exploitability:
    """Definition 2's gains from deviating, per agent, adversary and state (exact; see module docs).

    :param game: the game.
    :param pi: agent policies on perceived states.
    :param chi: adversary policies on true states.
    :return: the gains; ``.value`` is 0 exactly at a robust perfect Nash equilibrium.
    """
    pi, chi = check_agent_policies(game, pi), check_adversary_policies(game, chi)
    n, num_states = game.num_agents, game.num_states
    agent_gain, adversary_gain = np.zeros((n, num_states)), np.zeros((n, num_states))
    robust_values, adversary_policy_gain = np.zeros((n, num_states)), np.zeros((n, num_states))
    values = evaluate(game, pi, chi)
    conflicts = []
    for i in range(n):
        robust, q_values = robust_value_fixed_point(game, pi, chi, i)
        per_perception = q_values @ pi[i].T  # [s, h]
        payoff = (chi[i] * per_perception).sum(axis=1)
        worst = np.where(game.admissible[i], per_perception, np.inf).min(axis=1)
        # both gains are >= 0 in exact arithmetic; clip the rounding
        agent_gain[i] = np.clip(robust - payoff, 0, None)
        adversary_gain[i] = np.clip(payoff - worst, 0, None)
        robust_values[i] = robust
        adversary_policy_gain[i] = np.clip(adversary_best_response(game, pi, chi, i).gain, 0, None)
        conflicts += _conflicts(game, i, robust, q_values)
    return Exploitability(
        agent_gain=agent_gain,
        adversary_gain=adversary_gain,
        values=values,
        robust_values=robust_values,
        adversary_policy_gain=adversary_policy_gain,
        agent_policy_gain_bound=np.clip(robust_values - values, 0, None),
        conflicts=tuple(conflicts),
        state_names=game.state_names,
    )


@dataclass(frozen=True)
class EquilibriumSearch:
    """Result of :func:`solve_robust_equilibrium`: the best candidate found and an honest verdict.

    :param pi: candidate agent policies.
    :param chi: candidate adversary policies.
    :param exploitability: the candidate's exploitability (exact).
    :param found: True when its exploitability is at most ``tolerance``.
    :param tolerance: the tolerance asked for.
    :param iterations: value-iteration sweeps run.
    :param history: best exploitability so far after each sweep.
    :param method: ``"fictitious_play"`` or ``"best_response"``.
    """

    pi: list[np.ndarray]
    chi: list[np.ndarray]
    exploitability: Exploitability
    found: bool
    tolerance: float
    iterations: int
    history: np.ndarray
    method: str
    game: StateAdversarialGame

    @property
    def values(self) -> np.ndarray:
        return self.exploitability.values

    def __str__(self) -> str:
        verdict = (
            f"robust perfect Nash equilibrium found (exploitability {self.exploitability.value:.3g} <= "
            f"{self.tolerance:.3g})"
            if self.found
            else f"NO candidate with exploitability <= {self.tolerance:.3g} found; best {self.exploitability.value:.4g}"
        )
        lines = [f"{self.method} on {self.game.name}, {self.iterations} sweeps: {verdict}", str(self.exploitability)]
        lines.append(f"  values {np.round(self.values, 4).tolist()}")
        if self.exploitability.conflicts:
            lines.append("  why no policy satisfies eq. (10) in every state (perception conflicts at the candidate):")
            lines += [f"    {conflict.describe(self.game)}" for conflict in self.exploitability.conflicts]
        return "\n".join(lines)


def solve_robust_equilibrium(
    game: StateAdversarialGame,
    method: str = "fictitious_play",
    iterations: int = 300,
    stage_iterations: int = 50,
    tolerance: float | None = None,
    alternating: bool = True,
    averaging: str = "linear",
    initial_pi: Sequence[np.ndarray] | None = None,
    initial_chi: Sequence[np.ndarray] | None = None,
) -> EquilibriumSearch:
    """Search a robust perfect Nash equilibrium by value iteration plus best responses (Section V).

    Each sweep freezes continuation values ``V`` and plays the stage game of the proof of Theorem 1
    (``2n`` players, payoffs eq. 14 with ``Q^i = r^i + gamma P V^i``) for ``stage_iterations`` rounds:
    every agent answers with the best action per perceived state (summed over the true states the
    current adversary shows as it), every adversary shows the worst admissible state per true state.
    ``"fictitious_play"`` plays against the average of all replies so far (the average carries over
    between sweeps, as in Vrieze & Tijs's fictitious play for zero-sum stochastic games);
    ``"best_response"`` keeps only the last reply (plain iterated best response, which may cycle).
    ``V`` is then set to the stage payoff of the profile. After every sweep both the averaged profile
    and the last replies are scored with the exact :func:`exploitability`; the best one is returned.

    No convergence guarantee exists beyond radius-0 zero-sum games, and an equilibrium may not exist
    at all: read ``found`` and ``exploitability`` (its ``conflicts`` say why, where they apply).

    :param method: ``"fictitious_play"`` or ``"best_response"``.
    :param iterations: value-iteration sweeps.
    :param stage_iterations: best-response rounds per sweep.
    :param tolerance: exploitability at which to stop and report success; default ``1e-4`` times the
        value scale ``max |r| / (1 - gamma)`` (averages approach mixed equilibria slowly).
    :param alternating: agent/adversary pair ``i`` replies to the others' already updated policies
        (Gauss-Seidel) instead of all replying at once; much faster in practice.
    :param averaging: ``"linear"`` weighs round ``t`` by ``t`` (forgets the early rounds faster) or
        ``"uniform"`` (classic fictitious play; with ``alternating=False`` the proven variant).
    :param initial_pi: starting agent policies (default uniform).
    :param initial_chi: starting adversary policies (default truthful).
    :return: the best candidate and the verdict.
    """
    if method not in ("fictitious_play", "best_response"):
        raise ValueError(f"method must be 'fictitious_play' or 'best_response', got {describe(method)}")
    if averaging not in ("linear", "uniform"):
        raise ValueError(f"averaging must be 'linear' or 'uniform', got {describe(averaging)}")
    check_integer("iterations", iterations, 1)
    check_integer("stage_iterations", stage_iterations, 1)
    if tolerance is None:
        tolerance = 1e-4 * max(np.abs(game.rewards).max(), 1e-12) / (1 - game.gamma)
    check_number("tolerance", tolerance, minimum=0)
    pi = check_agent_policies(game, uniform_agent_policies(game) if initial_pi is None else initial_pi)
    chi = check_adversary_policies(game, truthful_adversaries(game) if initial_chi is None else initial_chi)
    n, num_states = game.num_agents, game.num_states
    values = np.zeros((n, num_states))
    reply_pi, reply_chi = list(pi), list(chi)
    best, best_score, history, rounds = None, np.inf, [], 1
    groups = [[i] for i in range(n)] if alternating else [list(range(n))]
    sweeps = 0
    for sweep in range(1, iterations + 1):
        sweeps = sweep
        look_ahead = [game.rewards[i] + game.gamma * game.transitions @ values[i] for i in range(n)]
        for _ in range(stage_iterations):
            rounds += 1
            weight = 1.0 if method == "best_response" else (1 / rounds if averaging == "uniform" else 2 / (rounds + 1))
            for group in groups:
                replies = _stage_replies(game, pi, chi, look_ahead, group)
                for i, (agent_reply, adversary_reply) in replies.items():
                    reply_pi[i], reply_chi[i] = agent_reply, adversary_reply
                    pi[i] = pi[i] + weight * (agent_reply - pi[i])
                    chi[i] = chi[i] + weight * (adversary_reply - chi[i])
        joint = joint_action_probabilities(effective_policies(pi, chi))
        values = np.stack([(joint * q.reshape(num_states, -1)).sum(axis=1) for q in look_ahead])
        for candidate in ((pi, chi), (reply_pi, reply_chi)):
            score = exploitability(game, *candidate)
            if score.value < best_score:
                best, best_score = (
                    ([p.copy() for p in candidate[0]], [c.copy() for c in candidate[1]], score),
                    score.value,
                )
        history.append(best_score)
        if best_score <= tolerance:
            break
    best_pi, best_chi, score = best
    return EquilibriumSearch(
        pi=best_pi,
        chi=best_chi,
        exploitability=score,
        found=score.value <= tolerance,
        tolerance=float(tolerance),
        iterations=sweeps,
        history=np.array(history),
        method=method,
        game=game,
    )


def _stage_replies(game: StateAdversarialGame, pi: list, chi: list, look_ahead: list, agents: list[int]) -> dict:
    """Pure best replies of agents and adversaries ``agents`` in the stage game with fixed look-ahead."""
    mus = effective_policies(pi, chi)
    replies = {}
    for i in agents:
        q_values = marginalize_others(look_ahead[i], mus, i)  # [s, a]
        shown = chi[i].T @ q_values  # [h, a]: summed over the true states shown as h
        unseen = chi[i].sum(axis=0) <= 0  # never shown: no reason to move
        best_actions = np.eye(q_values.shape[1])[shown.argmax(axis=1)]
        per_perception = np.where(game.admissible[i], q_values @ pi[i].T, np.inf)
        replies[i] = (
            np.where(unseen[:, None], pi[i], best_actions),
            np.eye(game.num_states)[per_perception.argmin(axis=1)],
        )
    return replies
