"""Finite state-adversarial Markov games: exact robust values, best responses and equilibrium checks.

The paper's Section IV / Appendix (Definitions 1-2, eqs. 13/15, Theorem 1) made computable for small
games, next to the later paper's robust agent policy (arXiv 2212.02705v5). See ``docs/tabular.md``.
"""

from sb3_rmarl.tabular.best_response import (
    AdversaryBestResponse,
    AgentBestResponse,
    WorstCaseAdversaries,
    adversary_best_response,
    agent_best_response,
    worst_case_adversaries,
)
from sb3_rmarl.tabular.certificate import NoEquilibriumCertificate, certify_no_equilibrium
from sb3_rmarl.tabular.equilibrium import (
    EquilibriumSearch,
    Exploitability,
    PerceptionConflict,
    exploitability,
    solve_robust_equilibrium,
)
from sb3_rmarl.tabular.evaluation import (
    RobustBellmanStep,
    adversarial_bellman_operator,
    agent_action_values,
    evaluate,
    induced_chain,
    monte_carlo_values,
    robust_bellman_operator,
    robust_value_fixed_point,
)
from sb3_rmarl.tabular.game import (
    StateAdversarialGame,
    check_adversary_policies,
    check_agent_policies,
    deterministic_policy,
    random_admissible_adversaries,
    random_agent_policies,
    truthful_adversaries,
    uniform_admissible_adversaries,
    uniform_agent_policies,
)
from sb3_rmarl.tabular.robust_policy import RobustAgentPolicy, robust_agent_policy, worst_case_objective
from sb3_rmarl.tabular.zero_sum import MatrixGameSolution, ShapleySolution, shapley_value_iteration, solve_matrix_game

_EXAMPLES = ("cooperative_grid_game", "guess_the_state_game", "zero_sum_game")


def __getattr__(name: str):
    if name in _EXAMPLES:
        from sb3_rmarl.tabular import examples  # lazy: `python -m sb3_rmarl.tabular.examples` would run it twice

        return getattr(examples, name)
    raise AttributeError(f"module 'sb3_rmarl.tabular' has no attribute {name!r}")


__all__ = [
    "AdversaryBestResponse",
    "AgentBestResponse",
    "EquilibriumSearch",
    "Exploitability",
    "MatrixGameSolution",
    "NoEquilibriumCertificate",
    "PerceptionConflict",
    "RobustAgentPolicy",
    "RobustBellmanStep",
    "ShapleySolution",
    "StateAdversarialGame",
    "WorstCaseAdversaries",
    "adversarial_bellman_operator",
    "adversary_best_response",
    "agent_action_values",
    "agent_best_response",
    "certify_no_equilibrium",
    "check_adversary_policies",
    "check_agent_policies",
    "cooperative_grid_game",
    "deterministic_policy",
    "evaluate",
    "exploitability",
    "guess_the_state_game",
    "induced_chain",
    "monte_carlo_values",
    "random_admissible_adversaries",
    "random_agent_policies",
    "robust_agent_policy",
    "robust_bellman_operator",
    "robust_value_fixed_point",
    "shapley_value_iteration",
    "solve_matrix_game",
    "solve_robust_equilibrium",
    "truthful_adversaries",
    "uniform_admissible_adversaries",
    "uniform_agent_policies",
    "worst_case_adversaries",
    "worst_case_objective",
    "zero_sum_game",
]
