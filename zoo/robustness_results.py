"""The robustness grid's results: the finished tests of a grid collected into one row per victim (mean and 95%
interval over seeds on both reward scales, the worst cases, the clean cost against MADDPG, the message's
value, each team's outcome), and judged: the bar's verdict per scenario and radius, and what to pick at a
threat radius."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from sb3_rmarl.wrappers import is_cooperative
from sb3_rmarl.zoo import grid
from sb3_rmarl.zoo.paper_report import ci95_of_difference, ci95_over_seeds
from sb3_rmarl.zoo.robustness_plan import (
    BASE_UNSEEN_ATTACKS,
    DOMINANCE_REFERENCES,
    GAIN_MAX_RADIUS,
    GRADIENT_ATTACKS,
    NEW_ATTACKS,
    PAPER_RADIUS,
    RECOMMENDED,
    REFERENCE_RMARL,
    UNSEEN_ATTACKS,
    MatrixJob,
    MatrixSettings,
    env_field_attacks,
    env_probes,
    radius_key,
    transfer_attack,
    victim_attacks,
    victim_test,
)


def collect_matrix(
    output: Path,
    env_ids: list[str],
    victims: list[str],
    seeds: list[int],
    actions: str = "deterministic",
    radius: float = PAPER_RADIUS,
    aliases: dict[str, str] | None = None,
    trainings: dict[str, tuple[str, float]] | None = None,
) -> dict[str, Any]:
    """Per scenario and victim, for the tests in ``actions`` at ``radius``: each attack's mean and 95% CI over
    seeds (mpe2 and paper scale), the worst case over the unseen attacks and over the base attacks, how much
    each new attack lowers the latter, the gradient-masking mark and the clean cost against MADDPG.

    A cell is a result once every seed has finished it; the others are listed in the row's ``waiting``
    (attack -> seeds finished), and what needs them (a worst case, a verdict) is left out. A victim none of
    whose attack tests has finished at ``radius`` (never planned there, or not started yet; its clean test,
    which a radius-free victim or a shared training runs once for every radius, does not count) is marked
    ``not_run``: a report may name victims that no grid planned at every radius, and those must not read as
    results on their way.

    :param aliases: victim -> the victim whose runs it uses (:func:`run_victims`); default: its own.
    :param trainings: victim -> the training it shares (:func:`shared_trainings`).
    """
    aliases = aliases or {}
    summary: dict[str, Any] = {}
    for env_id in env_ids:
        rows: dict[str, Any] = {}
        cooperative = is_cooperative(env_id)  # builds the env where its teams are a function of its agents
        for victim in victims:
            run_victim = aliases.get(victim, victim)
            attacks = victim_attacks(run_victim, actions)
            cells: dict[str, Any] = {}
            waiting: dict[str, int] = {}
            ran_here = False  # an attack test of this victim at this radius: its clean test may serve every radius
            for attack in attacks:
                tests = []
                for seed in seeds:
                    name = transfer_attack(seeds, seed) if attack == "chi-transfer" else attack
                    test = victim_test(env_id, run_victim, seed, name, actions, radius, trainings)
                    result = grid.read_result(test, output)
                    if result is not None:
                        tests.append(result)
                        own = attack != "clean" and test.victim == run_victim and test.radius == radius
                        ran_here = ran_here or own
                if len(tests) < len(seeds):
                    waiting[attack] = len(tests)
                    continue
                cell = {"seeds": len(tests), **_over_seeds([test["mean"] for test in tests])}
                if tests[0].get("paper_mean") is not None:
                    paper = _over_seeds([test["paper_mean"] for test in tests])
                    cell.update(paper_mean=paper["mean"], paper_ci95=paper["ci95"])
                if not cooperative:  # the team sum hides which team gains and which loses
                    teams = tests[0]["team_means"]
                    cell["teams"] = {team: _over_seeds([test["team_means"][team] for test in tests]) for team in teams}
                cells[attack] = cell
            row: dict[str, Any] = {"cells": cells}
            if waiting:
                row["waiting"] = waiting
                if not ran_here:
                    row["not_run"] = True
            _worst_cases(row, attacks)
            probe = victim_test(env_id, run_victim, 0, "message-zeroed", actions, radius, trainings)
            attacked = victim_test(env_id, run_victim, 0, "message-search", actions, radius, trainings)
            message = _message_use(output, env_id, probe, attacked, seeds, row)
            if message is not None:
                row["message_use"] = message
            rows[victim] = row
        reference = rows.get("maddpg", {}).get("cells", {}).get("clean")
        for row in rows.values():
            if reference is not None and "clean" in row["cells"]:
                row["clean_cost"] = _clean_cost(row["cells"]["clean"]["mean"], reference["mean"])
                if row is not rows.get("maddpg"):
                    row["clean_cost_ci95"] = _clean_cost_ci95(row["cells"]["clean"], reference)
                if "teams" in reference and "teams" in row["cells"]["clean"]:
                    row["team_clean_cost"] = {
                        team: _clean_cost(cell["mean"], reference["teams"][team]["mean"])
                        for team, cell in row["cells"]["clean"]["teams"].items()
                    }
        for victim, row in rows.items():
            if victim not in ("maddpg", REFERENCE_RMARL):
                for key, worst in (("outcome", "worst_unseen"), ("outcome_base", "worst_base")):
                    verdict = outcome_of(row, rows, worst)
                    if verdict is not None:
                        row[key] = verdict
                    team_verdicts = team_outcomes_of(row, rows, worst)
                    if team_verdicts:
                        row[f"team_{key}"] = team_verdicts
        summary[env_id] = rows
    return summary


def _message_use(
    output: Path, env_id: str, probe: MatrixJob, attacked: MatrixJob, seeds: list[int], row: dict[str, Any]
) -> dict[str, Any] | None:
    """Where the env has a message: the victim's reward with the message zeroed (``probe``'s test, at each of
    ``seeds``), the message's value (clean minus zeroed, paired over seeds), what the worst unseen attack
    leaves of it (worst unseen minus zeroed) and what the attack on the message alone leaves (``attacked``'s
    test minus zeroed, once its tests have run: grids made before it have none); ``uses``,
    ``kept_under_attack`` and ``kept_under_message_attack``: that difference's 95% interval lies above zero."""
    if "message-zeroed" not in env_probes(env_id):
        return None
    tests = [grid.read_result(replace(probe, seed=seed), output) for seed in seeds]
    clean = row["cells"].get("clean")
    if clean is None or any(test is None for test in tests):
        return {"waiting": True}
    zeroed = [test["mean"] for test in tests]
    value = _over_seeds([a - b for a, b in zip(clean["per_seed"], zeroed)])
    use: dict[str, Any] = {"zeroed": _over_seeds(zeroed), "value": value, "uses": _above_zero(value)}
    worst = row.get("worst_unseen")
    if worst is not None:
        left = _over_seeds([a - b for a, b in zip(worst["per_seed"], zeroed)])
        use.update(left_under_attack=left, kept_under_attack=_above_zero(left))
    if "message-search" not in env_field_attacks(env_id):
        return use
    message_tests = [grid.read_result(replace(attacked, seed=seed), output) for seed in seeds]
    if all(test is not None for test in message_tests):
        under = [test["mean"] for test in message_tests]
        left = _over_seeds([a - b for a, b in zip(under, zeroed)])
        use.update(
            message_attacked=_over_seeds(under),
            left_under_message_attack=left,
            kept_under_message_attack=_above_zero(left),
        )
    return use


def _above_zero(cell: dict[str, Any]) -> bool | None:
    """Whether a paired difference's 95% interval lies above zero (``None`` with one seed: no interval)."""
    return None if cell["ci95"] is None else cell["mean"] - cell["ci95"] > 0


def _worst_cases(row: dict[str, Any], attacks: tuple[str, ...]) -> None:
    """A row's worst cases (over the base and over all unseen attacks, each once all its cells are results),
    what each new attack lowers the base one by, and the gradient-masking mark."""
    cells = row["cells"]
    for key, candidates in (("worst_base", BASE_UNSEEN_ATTACKS), ("worst_unseen", UNSEEN_ATTACKS)):
        unseen = [attack for attack in candidates if attack in attacks]
        if unseen and all(attack in cells for attack in unseen):
            worst = min(unseen, key=lambda attack: cells[attack]["mean"])
            row[key] = {"attack": worst, **cells[worst]}
            if "teams" in cells.get("clean", {}):
                # each team's own worst attack (not necessarily the one that hurts the sum most)
                row[f"team_{key}"] = {
                    team: min(
                        ({"attack": attack, **cells[attack]["teams"][team]} for attack in unseen),
                        key=lambda cell: cell["mean"],
                    )
                    for team in cells["clean"]["teams"]
                }
    if "worst_base" in row:
        base = row["worst_base"]["mean"]
        row["new_attacks"] = {
            attack: {"mean": cells[attack]["mean"], "lowers_worst_by": max(0.0, base - cells[attack]["mean"])}
            for attack in NEW_ATTACKS
            if attack in cells
        }
    if "worst_unseen" not in row:
        return
    if "worst_base" in row:
        row["worst_lowered_by"] = row["worst_base"]["mean"] - row["worst_unseen"]["mean"]
    gradient = min(GRADIENT_ATTACKS, key=lambda attack: cells[attack]["mean"])
    row["gradient_worst"] = {"attack": gradient, **cells[gradient]}
    # masking's signature: an attack that never differentiates the victim does clearly better than every
    # attack that follows its gradients
    row["holds_only_against_gradient_attacks"] = row["worst_unseen"]["attack"] not in GRADIENT_ATTACKS and (
        clearly_better(cells[gradient], row["worst_unseen"])
    )


def collect_results(
    output: Path,
    env_ids: list[str],
    victims: list[str],
    settings: MatrixSettings,
    aliases: dict[str, str] | None,
    trainings: dict[str, tuple[str, float]] | None = None,
) -> dict[str, dict[str, Any]]:
    """:func:`collect_matrix` at every radius and in every test-action mode: radius key -> mode -> summary."""
    return {
        radius_key(radius): {
            actions: collect_matrix(output, env_ids, victims, settings.seeds, actions, radius, aliases, trainings)
            for actions in settings.test_actions
        }
        for radius in settings.radii
    }


def _over_seeds(values: list[float]) -> dict[str, Any]:
    """Per-seed values, their mean and the 95% CI of the mean over seeds."""
    per_seed = [float(value) for value in values]
    return {"per_seed": per_seed, "mean": float(np.mean(per_seed)), "ci95": ci95_over_seeds(per_seed)}


def clearly_better(better: dict[str, Any], worse: dict[str, Any]) -> bool:
    """Whether ``better``'s 95% interval over seeds lies wholly above ``worse``'s (the intervals do not
    overlap): the one test of "beyond the CIs" used throughout the report."""
    return better["mean"] - (better.get("ci95") or 0.0) > worse["mean"] + (worse.get("ci95") or 0.0)


# the bar a robust configuration must clear: more reward than MADDPG and than paper-RMARL
# under the worst unseen attack, at most this share of MADDPG's clean reward lost
MAX_CLEAN_COST = 0.05
OUTCOME_CRITERIA = ("beats_maddpg_worst_unseen", "beats_rmarl_worst_unseen", "clean_cost_at_most_5pct")


def _clean_cost(clean: float, reference: float) -> float:
    """The share of the reference's (MADDPG's) clean reward lost; rewards are negative: lower is worse."""
    return (reference - clean) / abs(reference)


def _clean_cost_ci95(clean: dict[str, Any], reference: dict[str, Any]) -> float | None:
    """The 95% half width of :func:`_clean_cost` over seeds: Welch's interval of the difference of the clean
    means, as a share of the reference's mean (taken as exact). Not :func:`paired_difference`: two victims'
    seed s share test episodes but not training, whose runs diverge, so their seeds do not pair."""
    half_width = ci95_of_difference(reference["per_seed"], clean["per_seed"])
    return None if half_width is None else half_width / abs(reference["mean"])


def clean_cost_text(cost: float, ci95: float | None) -> str:
    return f"{cost:+.1%}" if ci95 is None else f"{cost:+.1%} +- {ci95:.1%}"


def _verdict(worst: float, maddpg_worst: float, rmarl_worst: float, clean_cost: float) -> dict[str, bool]:
    passed = (worst > maddpg_worst, worst > rmarl_worst, clean_cost <= MAX_CLEAN_COST)
    verdict = dict(zip(OUTCOME_CRITERIA, passed))
    return {**verdict, "meets": all(verdict.values())}


def outcome_of(row: dict[str, Any], rows: dict[str, Any], worst: str = "worst_unseen") -> dict[str, Any] | None:
    """Whether a victim's row clears the bar, on the means over seeds; ``None`` while MADDPG's or
    paper-RMARL's worst case, or the row's own, is not measured yet.

    :param worst: the worst case judged: ``"worst_unseen"`` (every unseen attack) or ``"worst_base"`` (the
        first matrices' attacks, the verdicts those matrices gave).
    """
    references = [rows.get(name, {}).get(worst) for name in ("maddpg", REFERENCE_RMARL)]
    if row.get(worst) is None or row.get("clean_cost") is None or None in references:
        return None
    return _verdict(row[worst]["mean"], references[0]["mean"], references[1]["mean"], row["clean_cost"])


def team_outcomes_of(
    row: dict[str, Any], rows: dict[str, Any], worst: str = "worst_unseen"
) -> dict[str, dict[str, bool]]:
    """Competitive scenarios: the bar per team, each team's own worst attack (of ``worst``, as in
    :func:`outcome_of`) against MADDPG's and paper-RMARL's same team, its clean cost against MADDPG's same
    team; empty where anything is missing."""
    key = f"team_{worst}"
    references = [rows.get(name, {}).get(key) for name in ("maddpg", REFERENCE_RMARL)]
    if key not in row or "team_clean_cost" not in row or None in references:
        return {}
    return {
        team: _verdict(
            cell["mean"], references[0][team]["mean"], references[1][team]["mean"], row["team_clean_cost"][team]
        )
        for team, cell in row[key].items()
    }


def frontier_point(row: dict[str, Any] | None) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """A row's (clean cell, worst unseen cell), or ``None`` while either is waiting."""
    if row is None or "clean" not in row["cells"] or "worst_unseen" not in row:
        return None
    return row["cells"]["clean"], row["worst_unseen"]


def frontier_verdict(rows: dict[str, Any], radius: float, victim: str = RECOMMENDED) -> dict[str, Any] | None:
    """The bar at one scenario and radius, for ``victim`` (:data:`RECOMMENDED` unless another candidate is
    judged by the same bar; ``None`` where it is not a victim of the grid):

    (a) not dominated by MADDPG, M3DDPG or paper-RMARL: none of them has both a clean and a worst unseen
        reward clearly better than its own (:func:`clearly_better`: the 95% intervals over seeds do not
        overlap);
    (b) at ``radius <= 0.5`` only: its worst unseen reward clearly better than MADDPG's, at a clean cost of
        at most 5% (on the means over seeds).

    Each criterion is ``True`` or ``False`` once decided (a criterion that fails on what is measured fails),
    ``None`` while a row it needs is waiting or absent from the grid (``absent``); ``meets`` is both.
    """
    if victim not in rows or rows[victim].get("not_run"):
        return None
    own = frontier_point(rows[victim])
    absent = [reference for reference in DOMINANCE_REFERENCES if reference not in rows]
    not_dominated_by: dict[str, bool | None] = {}
    for reference in DOMINANCE_REFERENCES:
        other = frontier_point(rows.get(reference))
        if own is None or other is None:
            not_dominated_by[reference] = None
        else:
            not_dominated_by[reference] = not (clearly_better(other[0], own[0]) and clearly_better(other[1], own[1]))
    not_dominated = _all_of(list(not_dominated_by.values()))
    verdict: dict[str, Any] = {
        "victim": victim,
        "absent": absent,
        "not_dominated_by": not_dominated_by,
        "not_dominated": not_dominated,
        "gain_applies": radius <= GAIN_MAX_RADIUS,
        "worst_gain": _worst_gain(own, frontier_point(rows.get("maddpg"))),
    }
    gain: bool | None = True
    if radius <= GAIN_MAX_RADIUS:
        maddpg = frontier_point(rows.get("maddpg"))
        beats = None if own is None or maddpg is None else clearly_better(own[1], maddpg[1])
        cost = rows[victim].get("clean_cost")
        cheap = None if cost is None else cost <= MAX_CLEAN_COST
        gain = _all_of([beats, cheap])
        verdict.update(
            beats_maddpg_worst_unseen=beats,
            clean_cost=cost,
            clean_cost_ci95=rows[victim].get("clean_cost_ci95"),
            clean_cost_at_most_5pct=cheap,
            gain=gain,
        )
    verdict["meets"] = _all_of([not_dominated, gain])
    return verdict


def _worst_gain(own: tuple[dict, dict] | None, maddpg: tuple[dict, dict] | None) -> dict[str, Any] | None:
    """The worst unseen reward minus MADDPG's (means over seeds) with the 95% half width of Welch's interval
    of that difference (``ci95``; ``None`` with one seed): a test that sees a gain the bar's non-overlap test,
    the more conservative one, may leave undecided. ``None`` while either point is waiting."""
    if own is None or maddpg is None:
        return None
    mine, theirs = own[1], maddpg[1]
    ci95 = None
    if "per_seed" in mine and "per_seed" in theirs:
        ci95 = ci95_of_difference(mine["per_seed"], theirs["per_seed"])
    return {"mean": mine["mean"] - theirs["mean"], "ci95": ci95}


def _all_of(values: list[bool | None]) -> bool | None:
    """``False`` if any is ``False``, else ``None`` if any is undecided, else ``True``."""
    if False in values:
        return False
    return None if None in values else True


def frontier_verdicts(results: dict[str, dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """:func:`frontier_verdict` of every mode, scenario and radius of :func:`collect_results`' output:
    mode -> scenario -> radius key -> verdict."""
    verdicts: dict[str, dict[str, dict[str, Any]]] = {}
    for key, by_mode in results.items():
        for actions, summary in by_mode.items():
            for env_id, rows in summary.items():
                verdict = frontier_verdict(rows, float(key))
                if verdict is not None:
                    verdicts.setdefault(actions, {}).setdefault(env_id, {})[key] = verdict
    return verdicts


def threat_pick(rows: dict[str, Any]) -> dict[str, Any] | None:
    """What the measured frontier says to pick at one scenario and radius, among the victims of the grid:

    - ``cheap``: of the victims whose clean cost is at most :data:`MAX_CLEAN_COST` (on the means; MADDPG's own
      is 0, so there is always one), the one with the highest mean worst unseen reward;
    - ``most_robust``: the victim with the highest mean worst unseen reward, whatever its clean cost;

    each with its worst unseen cell, its clean cost and whether that worst case is clearly above MADDPG's
    (:func:`clearly_better`); ``waiting``: the victims whose clean or worst unseen cell still waits, left out (a
    pick so far, which one of them may beat); victims ``not_run`` at this radius are left out unnamed. ``None``
    while MADDPG is not a victim or waits itself.
    """
    unmeasured = [name for name, row in rows.items() if frontier_point(row) is None or "clean_cost" not in row]
    if "maddpg" not in rows or "maddpg" in unmeasured:
        return None
    waiting = [name for name in unmeasured if not rows[name].get("not_run")]
    rows = {name: row for name, row in rows.items() if name not in unmeasured}
    maddpg_worst = rows["maddpg"]["worst_unseen"]

    def best(victims: list[str]) -> dict[str, Any]:
        victim = max(victims, key=lambda name: rows[name]["worst_unseen"]["mean"])
        row = rows[victim]
        return {
            "victim": victim,
            "worst_unseen": row["worst_unseen"],
            "clean_cost": row["clean_cost"],
            "clean_cost_ci95": row.get("clean_cost_ci95"),
            "clearly_above_maddpg": victim != "maddpg" and clearly_better(row["worst_unseen"], maddpg_worst),
        }

    cheap = [victim for victim, row in rows.items() if row["clean_cost"] <= MAX_CLEAN_COST]
    return {"cheap": best(cheap), "most_robust": best(list(rows)), "waiting": waiting}


def pick_text(pick: dict[str, Any]) -> str:
    """The advice of a :func:`threat_pick`: a robust victim only where its worst case is clearly better."""
    cheap, robust = pick["cheap"], pick["most_robust"]
    if cheap["clearly_above_maddpg"]:
        text = f"{cheap['victim']} (a clearly better worst case at most {MAX_CLEAN_COST:.0%} clean cost)"
    elif robust["clearly_above_maddpg"]:
        cost = clean_cost_text(robust["clean_cost"], robust["clean_cost_ci95"])
        text = f"{robust['victim']} if its worst case is worth {cost} of clean reward, else maddpg"
    else:
        text = "maddpg (no victim's worst case is clearly above its)"
    waiting = pick.get("waiting")
    return f"{text}; so far: {', '.join(waiting)} waiting" if waiting else text
