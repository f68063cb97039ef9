"""A proof by exhaustive search that a one-agent game has no robust perfect Nash equilibrium."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sb3_rmarl.common.validation import check_integer
from sb3_rmarl.tabular.evaluation import robust_value_fixed_point
from sb3_rmarl.tabular.game import StateAdversarialGame, truthful_adversaries, uniform_agent_policies


@dataclass(frozen=True)
class NoEquilibriumCertificate:
    """Exhaustive grid search showing that a single-agent game has no robust perfect Nash equilibrium.

    For one agent ``V^*`` and ``Q^*`` of eq. (13) do not depend on the policies, and for every ``chi``
    ``exploitability(pi, chi) >= gap(pi) / 2`` with ``gap(pi) = max_s [V^*(s) - min_{h in B(s)}
    pi(.|h) . Q^*(s, .)]`` (agent gain plus adversary gain). ``gap`` is Lipschitz in ``pi``, so its
    minimum over a grid minus the grid's Lipschitz margin bounds it over ALL policies.

    :param resolution: grid step ``1 / resolution`` on every policy row.
    :param grid_points: number of policies on the grid.
    :param minimum_gap_on_grid: smallest ``gap`` on the grid.
    :param lipschitz_margin: largest possible change of ``gap`` to the nearest grid point.
    :param minimizer: a grid policy attaining the minimum.
    """

    resolution: int
    grid_points: int
    minimum_gap_on_grid: float
    lipschitz_margin: float
    minimizer: np.ndarray

    @property
    def certified_gap(self) -> float:
        """``gap(pi) >= this`` for every policy; > 0 proves no equilibrium exists."""
        return self.minimum_gap_on_grid - self.lipschitz_margin

    @property
    def proven(self) -> bool:
        return self.certified_gap > 0

    def __str__(self) -> str:
        return (
            f"exhaustive search over {self.grid_points} policies (grid step 1/{self.resolution}): smallest "
            f"Definition-2 gap {self.minimum_gap_on_grid:.4f}, minus Lipschitz margin {self.lipschitz_margin:.4f} "
            f"= {self.certified_gap:.4f} for EVERY policy -> "
            + (
                "no robust perfect Nash equilibrium exists (exploitability >= half of that)"
                if self.proven
                else "inconclusive"
            )
        )


def certify_no_equilibrium(game: StateAdversarialGame, resolution: int = 100) -> NoEquilibriumCertificate:
    """Exhaustively search a policy grid of a single-agent game for a robust perfect Nash equilibrium.

    :param game: a one-agent game (with several agents ``V^*`` depends on the others' policies).
    :param resolution: grid denominator; the grid has ``C(resolution + A - 1, A - 1)^S`` policies.
    :return: the certificate (``proven`` True means no equilibrium exists).
    """
    if game.num_agents != 1:
        raise ValueError(f"certify_no_equilibrium needs a one-agent game, got {game.num_agents} agents")
    check_integer("resolution", resolution, 1)
    num_states, num_actions = game.num_states, game.action_counts[0]
    robust, q_values = robust_value_fixed_point(game, uniform_agent_policies(game), truthful_adversaries(game), 0)
    rows = np.array([c for c in _compositions(resolution, num_actions)], dtype=float) / resolution  # [R, A]
    if len(rows) ** num_states > 5_000_000:
        raise ValueError(f"the grid has {len(rows)}^{num_states} policies; lower the resolution")
    regret = robust[:, None] - q_values @ rows.T  # [s, row]: shortfall if h plays that row in true s
    # gap(pi) = max over (s, h in B(s)) of regret[s, row(h)]: per perceived h the worst true state
    per_perception = [np.where(game.admissible[0][:, h, None], regret, -np.inf).max(axis=0) for h in range(num_states)]
    index = np.indices((len(rows),) * num_states).reshape(num_states, -1)
    gaps = np.max([per_perception[h][index[h]] for h in range(num_states)], axis=0)
    k = int(gaps.argmin())
    # nearest grid row differs by < 1/resolution per entry (L1 < A/resolution); a difference summing to
    # zero changes pi . Q(s) by at most half its L1 norm times the spread of Q(s, .)
    spread = (q_values.max(axis=1) - q_values.min(axis=1)).max()
    margin = 0.5 * num_actions / resolution * spread
    return NoEquilibriumCertificate(resolution, gaps.size, float(gaps[k]), float(margin), rows[index[:, k]])


def _compositions(total: int, parts: int):
    """All tuples of ``parts`` non-negative integers summing to ``total``."""
    if parts == 1:
        yield (total,)
        return
    for first in range(total + 1):
        for rest in _compositions(total - first, parts - 1):
            yield (first, *rest)
