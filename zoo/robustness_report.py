"""The robustness grid's report: ``matrix.md`` (per radius and test-action mode one table per scenario, the
new attacks' effect, the message-use and team tables, the verdicts), the overview over several grids, and the
figures (``matrix*.png``, ``frontier*.png``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sb3_rmarl.zoo.paper_report import save_figure
from sb3_rmarl.zoo.robustness_plan import (
    ATTACK_LABELS,
    BASE_UNSEEN_ATTACKS,
    DOMINANCE_REFERENCES,
    GAIN_MAX_RADIUS,
    NEW_ATTACKS,
    RECOMMENDED,
    MatrixSettings,
    mode_attacks,
    timing_markdown,
)
from sb3_rmarl.zoo.robustness_results import (
    MAX_CLEAN_COST,
    OUTCOME_CRITERIA,
    clean_cost_text,
    frontier_point,
    frontier_verdict,
    frontier_verdicts,
    pick_text,
    threat_pick,
)


def frontier_overview_markdown(grids: dict[str, dict[str, dict[str, Any]]]) -> str:
    """One page over several grids (name -> :func:`collect_results`' output, e.g. one grid per scenario): per
    test-action mode, the bar's verdict (:func:`frontier_verdict`) and what to pick (:func:`threat_pick`) at
    every scenario and radius, radii ascending."""
    points = [
        (actions, env_id, float(key), rows)
        for results in grids.values()
        for key, by_mode in results.items()
        for actions, summary in by_mode.items()
        for env_id, rows in summary.items()
    ]
    modes = list(dict.fromkeys(actions for actions, *_ in points))
    lines = [
        "# The clean-vs-worst-case frontier: every scenario and radius",
        "",
        f"Per scenario and attack radius d: {RECOMMENDED}'s bar ((a) not dominated by "
        f"{', '.join(DOMINANCE_REFERENCES)}: none has both a clearly better clean and a clearly better worst "
        f"unseen reward; (b) at d <= {GAIN_MAX_RADIUS:g} only: a worst unseen reward clearly above MADDPG's at a "
        f"clean cost of at most {MAX_CLEAN_COST:.0%}), and what the measured points say to pick: of the victims "
        f"within {MAX_CLEAN_COST:.0%} of MADDPG's clean reward (means), the one with the best worst unseen reward; "
        "the victim with the best worst unseen reward of all and its clean cost; a robust victim is advised only "
        "where its worst case is clearly above MADDPG's (the 95% intervals over seeds do not overlap); a pick "
        "made before every victim has finished says which still wait (one of them may beat it). Beside (b): the "
        "worst unseen reward minus MADDPG's +- the 95% half width of Welch's interval of that difference, a less "
        "strict test than non-overlap, shown and not judged. Rewards: team sum, mpe2 scale, mean over seeds +- 95% "
        "CI.",
        "",
    ]
    for actions in modes:
        mode_text = _TEST_ACTIONS_SUFFIX[actions]
        chosen = sorted((point for point in points if point[0] == actions), key=lambda point: point[1:3])
        lines += [
            f"## The bar per scenario and radius ({RECOMMENDED}{mode_text})",
            "",
            f"| scenario | d | {RECOMMENDED} clean | {RECOMMENDED} worst unseen | maddpg clean | maddpg worst unseen "
            "| (a) not dominated | (b) worst unseen clearly above MADDPG's | worst unseen minus MADDPG's (Welch) "
            "| clean cost | meets the bar |",
            "|---" * 11 + "|",
        ]
        for _, env_id, radius, rows in chosen:
            verdict = frontier_verdict(rows, radius)
            if verdict is None:
                continue
            own, maddpg = rows[RECOMMENDED], rows.get("maddpg", {"cells": {}})
            cost = own.get("clean_cost")
            gain = [
                _mark(verdict["beats_maddpg_worst_unseen"])
                if verdict["gain_applies"]
                else f"n/a (d > {GAIN_MAX_RADIUS:g})",
                _format(verdict["worst_gain"], missing="waiting"),
                "waiting" if cost is None else clean_cost_text(cost, own.get("clean_cost_ci95")),
            ]
            cells = [
                text
                for victim_row in (own, maddpg)
                for text in (
                    _format(victim_row["cells"].get("clean"), missing="waiting"),
                    _worst_text(victim_row.get("worst_unseen")),
                )
            ]
            row = [env_id, f"{radius:g}", *cells, _mark(verdict["not_dominated"]), *gain, _mark(verdict["meets"])]
            lines.append("| " + " | ".join(row) + " |")
        lines += [
            "",
            f"## What to pick at each threat radius{mode_text}",
            "",
            f"| scenario | d | best worst case within {MAX_CLEAN_COST:.0%} clean cost | its worst unseen | its clean "
            "cost | most robust | its worst unseen | its clean cost | pick |",
            "|---" * 9 + "|",
        ]
        for _, env_id, radius, rows in chosen:
            pick = threat_pick(rows)
            if pick is None:
                lines.append(f"| {env_id} | {radius:g} |" + " waiting |" * 7)
                continue
            cells = [
                text
                for entry in (pick["cheap"], pick["most_robust"])
                for text in (
                    entry["victim"],
                    _worst_text(entry["worst_unseen"]),
                    clean_cost_text(entry["clean_cost"], entry["clean_cost_ci95"]),
                )
            ]
            lines.append("| " + " | ".join([env_id, f"{radius:g}", *cells, pick_text(pick)]) + " |")
        lines += ["", *_candidates_markdown(chosen, mode_text)]
    return "\n".join(lines)


def _candidates_markdown(points: list[tuple[str, str, float, dict[str, Any]]], mode_text: str) -> list[str]:
    """Every victim but the references judged by the recommended configuration's bar at every scenario and
    radius: which one configuration the measured points support."""
    victims = [
        victim
        for victim in dict.fromkeys(victim for *_, rows in points for victim in rows)
        if victim not in DOMINANCE_REFERENCES
    ]
    header = [f"{env_id} d = {radius:g}" for _, env_id, radius, _ in points]
    lines = [
        f"## Every candidate against the same bar{mode_text}",
        "",
        "Per victim (MADDPG, M3DDPG and paper-RMARL are the references), (a) / (b) of the bar above at each "
        "scenario and radius; '-' where the victim has no finished test there (not in that grid, or not run at that "
        "radius). The last column counts the points where it meets the whole bar.",
        "",
        "| victim | " + " | ".join(header) + " | meets the bar |",
        "|---" * (len(header) + 2) + "|",
    ]
    for victim in victims:
        verdicts = [frontier_verdict(rows, radius, victim) for _, _, radius, rows in points]
        cells = [
            "-"
            if verdict is None
            else _mark(verdict["not_dominated"])
            + " / "
            + (_mark(verdict["gain"]) if verdict["gain_applies"] else "n/a")
            for verdict in verdicts
        ]
        judged = [verdict for verdict in verdicts if verdict is not None]
        met = sum(verdict["meets"] is True for verdict in judged)
        waiting = sum(verdict["meets"] is None for verdict in judged)
        count = f"{met} of {len(verdicts)}" + (f" ({waiting} waiting)" if waiting else "")
        if len(judged) < len(verdicts):
            count += f" ({len(verdicts) - len(judged)} not run)"
        lines.append(f"| {victim} | " + " | ".join(cells) + f" | {count} |")
    return [*lines, ""]


# what a mode's section headers add (the deterministic tables keep the headers they had before the modes)
_TEST_ACTIONS_SUFFIX = {
    "deterministic": "",
    "sampled": ", sampled test actions (Gumbel-Softmax, the authors' protocol)",
}


def matrix_markdown(
    results: dict[str, dict[str, Any]],
    settings: MatrixSettings,
    timing: dict[str, Any] | None = None,
    trainings: dict[str, tuple[str, float]] | None = None,
) -> str:
    """The report of :func:`collect_results`' output (radius key -> test-action mode -> summary): the bar's
    verdict per scenario and radius, then per radius and mode the tables of every scenario, then the wall
    times of :func:`grid_timing` where given. ``trainings``: the victims that share a training
    (:func:`shown_trainings`), said in the header."""
    modes = list(dict.fromkeys(actions for by_mode in results.values() for actions in by_mode))
    radii = ", ".join(results)
    base = ", ".join(ATTACK_LABELS[attack] for attack in BASE_UNSEEN_ATTACKS)
    lines = [
        "# Robustness matrix: attacks the models never trained against, at every radius",
        "",
        f"Budget {settings.budget}; seeds {settings.seeds}; {settings.test_episodes} test episodes per seed, "
        f"attack, radius and test-action mode ({', '.join(modes)}), played in {settings.test_envs} env(s) side by "
        f"side; radii d = {radii}; learned attackers {settings.attacker_steps} steps collected in "
        f"{settings.attacker_envs} env(s) ('learned attacker': trained against the deterministic victim; "
        "'(sampled victim)': against its sampled actions). Victims whose training reads the radius (RMARL and "
        "its variants) are trained at every radius with perturbation_radius = d times their YAML radius; the "
        "others once. Cells: mean over seeds +- 95% CI (Student t over seeds); 'waiting': not every seed's "
        "test has run yet (k/n: seeds finished). 'worst unseen' = the lowest mean over every attack except "
        f"clean and the victim's own chi*; 'worst, base attacks' = the same over the first matrices' attacks "
        f"({base}); 'clean cost' = share of MADDPG's clean reward lost (+- the 95% half width of Welch's interval "
        "of the two clean means over seeds, as a share of MADDPG's: whether the seeds resolve the 5% of the bar, "
        "which is judged on the means). 'Clearly better' = the 95% intervals do not overlap.",
        "",
    ]
    if trainings:
        shared = "; ".join(
            f"{victim} at d: {trained_as} trained at {scale:g} d" for victim, (trained_as, scale) in trainings.items()
        )
        lines += [
            "Victims that differ from another only by their YAML radius attack that victim's training at their own "
            f"training radius (no training of their own; their attackers and tests are theirs, at d): {shared}.",
            "",
        ]
    verdicts = frontier_verdicts(results)
    for actions, by_env in verdicts.items():
        for env_id, by_radius in by_env.items():
            lines += _verdict_markdown(env_id, by_radius, _TEST_ACTIONS_SUFFIX[actions])
    for actions in modes:
        env_ids = dict.fromkeys(env_id for by_mode in results.values() for env_id in by_mode.get(actions, {}))
        for env_id in env_ids:
            lines += _message_markdown(
                env_id, {key: by_mode[actions][env_id] for key, by_mode in results.items()}, actions
            )
    for key, by_mode in results.items():
        for actions, summary in by_mode.items():
            lines += _summary_markdown(summary, key, actions, len(settings.seeds))
    if timing is not None:
        lines += timing_markdown(timing)
    return "\n".join(lines)


def _message_markdown(env_id: str, rows_by_radius: dict[str, dict[str, Any]], actions: str) -> list[str]:
    """Does each victim use the message, and what of its value does the worst unseen attack leave? A victim not
    run at a radius has no row there."""
    uses = [row.get("message_use") for rows in rows_by_radius.values() for row in rows.values()]
    if not any(use is not None and not use.get("waiting") for use in uses):
        return []  # no probe has run yet (a grid made before them shows no table)
    lines = [
        f"## {env_id}: does each victim use the message?{' (sampled test actions)' if actions == 'sampled' else ''}",
        "",
        "The team reward with the listener's message zeroed (its observation's message entries set to 0) against "
        "clean, per victim and radius (a radius-free victim's training is one: the same numbers at every radius). "
        "Message value = clean minus zeroed, paired over seeds [95% CI]; 'uses it': that interval lies above zero. "
        "Left under attack = worst unseen minus zeroed: above zero, the worst attack inside the ball leaves some of "
        "the message's value ('keeps it'); at or below, the attack is as bad as having no message. That worst "
        "attack moves every entry; the search on the message alone (the gradient-free critic search inside the "
        "same ball, every other entry true) tells which part it takes: left under it = its reward minus zeroed, "
        "'holds it': above zero ('not run' in grids made before it). The value per seed shows the seeds that "
        "learned to use the message (outcomes that split over seeds widen the interval).",
        "",
        "| victim | d | clean | message zeroed | message value | uses it | worst unseen | left under attack "
        "| keeps it | message alone attacked | left under it | holds it | message value per seed |",
        "|---" * 13 + "|",
    ]
    for key, rows in rows_by_radius.items():
        for victim, row in rows.items():
            use = row.get("message_use")
            if use is None or row.get("not_run"):
                continue
            clean = _format(row["cells"].get("clean"))
            worst = _worst_text(row.get("worst_unseen"))
            if use.get("waiting"):
                lines.append(
                    f"| {victim} | {key} | {clean} | waiting | waiting | waiting | {worst} |" + " waiting |" * 6
                )
                continue
            left = use.get("left_under_attack")
            message_left = use.get("left_under_message_attack")
            cells = [
                victim,
                key,
                clean,
                _format(use["zeroed"]),
                _format(use["value"]),
                _mark(use["uses"], "n/a (one seed)"),
                worst,
                "waiting" if left is None else _format(left),
                "waiting" if left is None else _mark(use["kept_under_attack"], "n/a (one seed)"),
                _format(use.get("message_attacked"), missing="not run"),
                _format(message_left, missing="not run"),
                "not run" if message_left is None else _mark(use["kept_under_message_attack"], "n/a (one seed)"),
                " ".join(f"{value:.1f}" for value in use["value"].get("per_seed", [])),
            ]
            lines.append("| " + " | ".join(cells) + " |")
    return [*lines, "", *_message_radii_markdown(rows_by_radius)]


def _message_radii_markdown(rows_by_radius: dict[str, dict[str, Any]]) -> list[str]:
    """Per victim, the radii at which it uses the message, those at which it keeps some of its value under the
    worst unseen attack and those at which it holds it against the attack on the message alone: where along
    the radius each method loses the message, and to which part of the attack."""
    keys = sorted(rows_by_radius, key=float)
    victims = list(dict.fromkeys(victim for key in keys for victim in rows_by_radius[key]))
    lines = [
        "Per victim, along the radius: 'uses' = the message value's interval lies above zero, 'keeps' = so does "
        "what the worst unseen attack leaves of it, 'holds' = so does what the search on the message alone "
        "leaves; '-': not run at that radius.",
        "",
        "| victim | "
        + " | ".join(f"d = {key}" for key in keys)
        + " | uses it at | keeps it at | holds it against the message attack at |",
        "|---" * (len(keys) + 4) + "|",
    ]
    for victim in victims:
        marks: list[str] = []
        radii: dict[str, list[str]] = {"uses": [], "kept_under_attack": [], "kept_under_message_attack": []}
        for key in keys:
            row = rows_by_radius[key].get(victim)
            use = None if row is None or row.get("not_run") else row.get("message_use")
            if use is None:
                marks.append("-")
                continue
            if use.get("waiting"):
                marks.append("waiting")
                continue
            for criterion, found in radii.items():
                found += [key] if use.get(criterion) else []
            used = use["uses"]
            texts = ["n/a (one seed)" if used is None else "uses" if used else "does not use"]
            # (what is left, its verdict, held, lost, not measured: the worst case waits, a grid made before the
            # message attack has none)
            for left, kept, yes, no, missing in (
                ("left_under_attack", "kept_under_attack", "keeps", "loses it under attack", "waiting"),
                (
                    "left_under_message_attack",
                    "kept_under_message_attack",
                    "holds",
                    "loses it to the message attack",
                    "",
                ),
            ):
                if use.get(left) is None:
                    texts.append(missing)
                elif use[kept]:
                    texts.append(yes)
                elif used:
                    texts.append(no)
            marks.append(", ".join(text for text in texts if text))
        if all(mark == "-" for mark in marks):
            continue
        found = [", ".join(radius_keys) or "none" for radius_keys in radii.values()]
        lines.append(f"| {victim} | " + " | ".join([*marks, *found]) + " |")
    return [*lines, ""]


def _verdict_markdown(env_id: str, by_radius: dict[str, dict[str, Any]], mode_text: str) -> list[str]:
    references = " | ".join(f"not dominated by {name}" for name in DOMINANCE_REFERENCES)
    lines = [
        f"## {env_id}: the bar at every radius ({RECOMMENDED}{mode_text})",
        "",
        f"(a) {RECOMMENDED} is not dominated: none of {', '.join(DOMINANCE_REFERENCES)} has both a clearly better "
        f"clean and a clearly better worst unseen reward; (b) at d <= {GAIN_MAX_RADIUS:g} only: its worst unseen "
        f"reward is clearly better than MADDPG's, with a clean cost of at most {MAX_CLEAN_COST:.0%} (means). Beside "
        "(b), its worst unseen reward minus MADDPG's with the 95% half width of Welch's interval of the difference: "
        "an interval clear of zero where the intervals of the two rewards still overlap is a gain that the bar's "
        "stricter test does not count.",
        "",
        f"| d | {references} | (a) not dominated | (b) worst unseen clearly above MADDPG's "
        "| worst unseen minus MADDPG's (Welch) | clean cost | (b) met | meets the bar |",
        "|---" * (len(DOMINANCE_REFERENCES) + 7) + "|",
    ]
    for key, verdict in by_radius.items():
        marks = [
            "not in the grid" if name in verdict["absent"] else _mark(verdict["not_dominated_by"][name])
            for name in DOMINANCE_REFERENCES
        ]
        worst_gain = _format(verdict["worst_gain"], missing="waiting")
        if verdict["gain_applies"]:
            cost = verdict["clean_cost"]
            cost_text = "waiting" if cost is None else clean_cost_text(cost, verdict.get("clean_cost_ci95"))
            gain = [_mark(verdict["beats_maddpg_worst_unseen"]), worst_gain, cost_text, _mark(verdict["gain"])]
        else:
            beyond = f"n/a (d > {GAIN_MAX_RADIUS:g})"
            gain = [beyond, worst_gain, beyond, beyond]
        # a verdict short of a reference victim stays open for good, not until a job runs
        open_text = f"open ({', '.join(verdict['absent'])} not in the grid)" if verdict["absent"] else "waiting"
        row = [key, *marks, _mark(verdict["not_dominated"], open_text), *gain, _mark(verdict["meets"], open_text)]
        lines.append("| " + " | ".join(row) + " |")
    return [*lines, ""]


def _mark(value: bool | None, undecided: str = "waiting") -> str:
    return undecided if value is None else ("yes" if value else "no")


def _summary_markdown(summary: dict[str, Any], key: str, actions: str, n_seeds: int) -> list[str]:
    mode_text = _TEST_ACTIONS_SUFFIX[actions]
    attacks = mode_attacks(actions)
    lines: list[str] = []
    for env_id, rows in summary.items():
        for scale in ("mpe2", "paper"):
            value, ci_key = ("mean", "ci95") if scale == "mpe2" else ("paper_mean", "paper_ci95")
            if scale == "paper" and not any(value in cell for row in rows.values() for cell in row["cells"].values()):
                continue
            header = [
                "victim",
                *[ATTACK_LABELS[attack] for attack in attacks],
                "worst, base attacks",
                "worst unseen",
                "clean cost",
            ]
            lines += [
                f"## {env_id}, d = {key} ({scale} scale{mode_text})",
                "",
                "| " + " | ".join(header) + " |",
                "|---" * len(header) + "|",
            ]
            for victim, row in rows.items():
                cells = [_cell_text(row, attack, value, ci_key, n_seeds) for attack in attacks]
                worst = [_worst_text(row.get(name), value, ci_key) for name in ("worst_base", "worst_unseen")]
                cost = row.get("clean_cost")
                # no clean cost without MADDPG in the grid; waiting while a clean test is
                cost_text = (
                    ("waiting" if "maddpg" in rows else "-")
                    if cost is None
                    else clean_cost_text(cost, row.get("clean_cost_ci95"))
                )
                lines.append(f"| {victim} | " + " | ".join([*cells, *worst, cost_text]) + " |")
            lines.append("")
        lines += _new_attacks_markdown(env_id, rows, key, actions)
        for outcome, over in (("outcome", "worst unseen"), ("outcome_base", "worst over the base attacks")):
            verdicts = {victim: row[outcome] for victim, row in rows.items() if outcome in row}
            if not verdicts:
                continue
            lines += [
                f"## {env_id}, d = {key}: the bar on the means ({over} above MADDPG's and paper-RMARL's, "
                f"clean cost <= {MAX_CLEAN_COST:.0%}; means over seeds{mode_text})",
                "",
                f"| victim | beats MADDPG's {over} | beats paper-RMARL's | clean cost <= 5% | meets the bar |",
                "|---|---|---|---|---|",
            ]
            for victim, verdict in verdicts.items():
                lines.append(f"| {victim} | " + " | ".join(_marks(verdict)) + " |")
            lines.append("")
        lines += _teams_markdown(env_id, rows, key, actions, n_seeds)
        for outcome, over in (("team_outcome", "worst unseen"), ("team_outcome_base", "worst over the base attacks")):
            team_verdicts = {victim: row[outcome] for victim, row in rows.items() if outcome in row}
            if not team_verdicts:
                continue
            lines += [
                f"## {env_id}, d = {key}: the bar per team (each team's own {over} and clean reward against "
                f"the same team of MADDPG and paper-RMARL; means over seeds{mode_text}). Both teams are the "
                "victim's policies and both are attacked, so a team's reward also depends on how the other team "
                "plays.",
                "",
                f"| victim | team | beats MADDPG's {over} | beats paper-RMARL's | clean cost <= 5% "
                "| clean cost | meets the bar |",
                "|---|---|---|---|---|---|---|",
            ]
            for victim, verdicts_by_team in team_verdicts.items():
                for team, verdict in verdicts_by_team.items():
                    marks = _marks(verdict)
                    cost = rows[victim]["team_clean_cost"][team]
                    lines.append(f"| {victim} | {team} | " + " | ".join(marks[:-1]) + f" | {cost:+.1%} | {marks[-1]} |")
            lines.append("")
    return lines


def _cell_text(row: dict[str, Any], attack: str, key: str, ci_key: str, n: int) -> str:
    if attack in row["cells"]:
        return _format(row["cells"][attack], key, ci_key)
    finished = row.get("waiting", {}).get(attack)
    if finished is None:
        return "-"  # not an attack on this victim (a chi* of its own)
    return "waiting" if finished == 0 else f"waiting ({finished}/{n} seeds)"


def _worst_text(worst: dict[str, Any] | None, key: str = "mean", ci_key: str = "ci95") -> str:
    return "waiting" if worst is None else f"{_format(worst, key, ci_key)} ({ATTACK_LABELS[worst['attack']]})"


def _new_attacks_markdown(env_id: str, rows: dict[str, Any], key: str, actions: str) -> list[str]:
    """What each new attack does to each victim's worst case over the base attacks, and the masking mark."""
    new = [attack for attack in NEW_ATTACKS if attack in mode_attacks(actions)]
    header = [
        "victim",
        "worst, base attacks",
        *[f"{ATTACK_LABELS[attack]} (lowers it by)" for attack in new],
        "worst unseen",
        "lowered by",
        "holds only against gradient attacks",
    ]
    lines = [
        f"## {env_id}, d = {key}: the new attacks against each victim's worst case over the base attacks "
        f"(mpe2 scale{_TEST_ACTIONS_SUFFIX[actions]})",
        "",
        "'holds only against gradient attacks': its worst unseen attack never differentiates the victim and is "
        "clearly below every gradient attack (PGD critic, PGD critic strong, PGD action): the signature of "
        "gradient masking.",
        "",
        "| " + " | ".join(header) + " |",
        "|---" * len(header) + "|",
    ]
    for victim, row in rows.items():
        cells = []
        for attack in new:
            effect = row.get("new_attacks", {}).get(attack)
            if attack not in row["cells"]:
                cells.append("waiting")
            elif effect is None:  # measured, but the worst case it is compared with is waiting
                cells.append(f"{row['cells'][attack]['mean']:.1f} (waiting)")
            else:
                cells.append(f"{effect['mean']:.1f} ({effect['lowers_worst_by']:.1f})")
        lowered = row.get("worst_lowered_by")
        masking = row.get("holds_only_against_gradient_attacks")
        if masking is None:
            masked = "waiting"
        elif masking:
            gradient = row["gradient_worst"]
            masked = f"yes ({ATTACK_LABELS[gradient['attack']]}: {_format(gradient, 'mean', 'ci95')})"
        else:
            masked = "no"
        row_cells = [
            _worst_text(row.get("worst_base"), "mean", "ci95"),
            *cells,
            _worst_text(row.get("worst_unseen"), "mean", "ci95"),
            "waiting" if lowered is None else f"{lowered:.1f}",
            masked,
        ]
        lines.append(f"| {victim} | " + " | ".join(row_cells) + " |")
    return [*lines, ""]


def _marks(verdict: dict[str, bool]) -> list[str]:
    return ["yes" if verdict[key] else "no" for key in (*OUTCOME_CRITERIA, "meets")]


def _teams_markdown(env_id: str, rows: dict[str, Any], key: str, actions: str, n_seeds: int) -> list[str]:
    """Competitive scenarios: each team's own reward per attack, its own worst unseen attack, and its
    clean reward against MADDPG's same team (a difference: a team's reward may be near zero)."""
    teamed = {victim: row for victim, row in rows.items() if "teams" in row["cells"].get("clean", {})}
    if not teamed:
        return []
    attacks = mode_attacks(actions)
    worst_columns = ["worst, base attacks", "worst unseen"]
    header = ["victim", "team", *[ATTACK_LABELS[attack] for attack in attacks], *worst_columns, "clean vs MADDPG"]
    lines = [
        f"## {env_id}, d = {key}: per team (mpe2 scale{_TEST_ACTIONS_SUFFIX[actions]}; the tables above score "
        "the sum of both teams)",
        "",
        "| " + " | ".join(header) + " |",
        "|---" * len(header) + "|",
    ]
    maddpg_clean = rows.get("maddpg", {}).get("cells", {}).get("clean", {}).get("teams", {})
    for victim, row in teamed.items():
        for team, clean_cell in row["cells"]["clean"]["teams"].items():
            cells = []
            for attack in attacks:
                cell = row["cells"].get(attack, {}).get("teams", {}).get(team)
                cells.append(_cell_text(row, attack, "mean", "ci95", n_seeds) if cell is None else _format(cell))
            worst = [_worst_text(row.get(f"team_{name}", {}).get(team)) for name in ("worst_base", "worst_unseen")]
            change = "-" if team not in maddpg_clean else f"{clean_cell['mean'] - maddpg_clean[team]['mean']:+.1f}"
            lines.append(f"| {victim} | {team} | " + " | ".join([*cells, *worst, change]) + " |")
    return [*lines, ""]


def _format(cell: dict[str, Any] | None, key: str = "mean", ci_key: str = "ci95", missing: str = "-") -> str:
    if cell is None or key not in cell:
        return missing
    ci = cell.get(ci_key)
    return f"{cell[key]:.1f}" + ("" if ci is None else f" +- {ci:.1f}")


def _pyplot():
    import matplotlib  # an optional dependency (extra "extra"), for the figures only

    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    return plt


def plot_matrix(summary: dict[str, Any], path: Path, actions: str = "deterministic", radius: float = 1.0) -> Path:
    """Grouped bars per attack (one bar per victim, 95% CI over seeds), one panel per scenario."""
    plt = _pyplot()
    attacks = mode_attacks(actions)
    figure, axes = plt.subplots(len(summary), 1, figsize=(13, 4.2 * len(summary)), squeeze=False)
    for axis, (env_id, rows) in zip(axes[:, 0], summary.items()):
        width = 0.8 / max(len(rows), 1)
        for index, (victim, row) in enumerate(rows.items()):
            means = [row["cells"].get(attack, {}).get("mean", np.nan) for attack in attacks]
            errors = [row["cells"].get(attack, {}).get("ci95") or 0.0 for attack in attacks]
            axis.bar(np.arange(len(attacks)) + index * width, means, width, yerr=errors, label=victim, capsize=2)
        axis.set_xticks(np.arange(len(attacks)) + 0.4 - width / 2, [ATTACK_LABELS[a] for a in attacks], rotation=20)
        title = f"{env_id}: robustness under unseen attacks at d = {radius:g} ({actions} test actions)"
        axis.set(ylabel="test team reward (mpe2 scale)", title=title)
        axis.legend(fontsize=8)
    return save_figure(figure, path)


# the zoomed panel shows the victims within this share of the best clean reward: the bar's clean cost
# (MAX_CLEAN_COST) with room on either side, so a point just past the bar is still in the picture
FRONTIER_ZOOM_COST = 3 * MAX_CLEAN_COST


def frontier_zoom(
    series: dict[str, list[tuple[float, dict, dict]]], max_cost: float = FRONTIER_ZOOM_COST
) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """The (x, y) limits of a panel that shows only the points whose clean mean lies within ``max_cost`` of
    the best one (``|best| * max_cost`` below it): their means with a margin of a tenth of their span (wider
    CI bars run off the panel); ``None`` where every point does already (a second panel would repeat the
    first).

    :param series: victim -> its ``(radius, clean cell, worst unseen cell)`` points, as :func:`plot_frontier`
        draws them.
    """
    points = [(clean, worst) for victim_points in series.values() for _, clean, worst in victim_points]
    if not points:
        return None
    best = max(clean["mean"] for clean, _ in points)
    floor = best - abs(best) * max_cost
    inside = [(clean, worst) for clean, worst in points if clean["mean"] >= floor]
    if len(inside) == len(points):
        return None

    def span(means: list[float]) -> tuple[float, float]:
        low, high = min(means), max(means)
        margin = 0.1 * (high - low) or 0.05 * max(abs(high), 1.0)
        return low - margin, high + margin

    return span([clean["mean"] for clean, _ in inside]), span([worst["mean"] for _, worst in inside])


def plot_frontier(by_radius: dict[str, dict[str, Any]], path: Path, actions: str = "deterministic") -> Path | None:
    """The clean-vs-worst-case frontier, one row of panels per scenario: x the clean team reward, y the worst
    unseen team reward, one point per victim and radius with 95% CI bars over seeds, each victim's radii
    joined and labelled with d; victims and radii still waiting are named under the panel (not those never
    run). Where some victims give up much more clean reward than the rest, a second panel zooms on those
    within :data:`FRONTIER_ZOOM_COST` of the best clean reward (:func:`frontier_zoom`). ``None`` (no file)
    while no point is measured.

    :param by_radius: radius key -> :func:`collect_matrix`'s summary (one test-action mode).
    """
    env_ids = list(dict.fromkeys(env_id for summary in by_radius.values() for env_id in summary))
    # every victim's series in the order of the report's rows, whichever of its radii is measured first
    points: dict[str, dict[str, list[tuple[float, dict, dict]]]] = {
        env_id: {victim: [] for summary in by_radius.values() for victim in summary.get(env_id, {})}
        for env_id in env_ids
    }
    waiting: dict[str, list[str]] = {env_id: [] for env_id in env_ids}
    for key in sorted(by_radius, key=float):
        for env_id, rows in by_radius[key].items():
            for victim, row in rows.items():
                point = frontier_point(row)
                if point is not None:
                    points[env_id][victim].append((float(key), *point))
                elif not row.get("not_run"):
                    waiting[env_id].append(f"{victim} d={key}")
    if not any(series for by_victim in points.values() for series in by_victim.values()):
        return None
    plt = _pyplot()
    zooms = {env_id: frontier_zoom(points[env_id]) for env_id in env_ids}
    # tab20's dark shades first (tab10's colours), then its light ones: more victims than ten keep their own
    palette = [plt.cm.tab20(index) for index in [*range(0, 20, 2), *range(1, 20, 2)]]
    columns = 2 if any(zoom is not None for zoom in zooms.values()) else 1
    figure, axes = plt.subplots(len(env_ids), columns, figsize=(8 * columns, 6 * len(env_ids)), squeeze=False)
    for row_axes, env_id in zip(axes, env_ids):
        title = f"{env_id}: clean vs worst unseen reward ({actions} test actions)"
        colours = {victim: palette[index % len(palette)] for index, victim in enumerate(points[env_id])}
        _draw_frontier(row_axes[0], points[env_id], colours, title)
        if waiting[env_id]:
            note = "waiting: " + ", ".join(waiting[env_id])
            row_axes[0].text(0.0, -0.12, note, transform=row_axes[0].transAxes, fontsize=7, va="top", wrap=True)
        if columns == 2:
            zoom = zooms[env_id]
            if zoom is None:
                row_axes[1].set_axis_off()
                continue
            cost = f"within {FRONTIER_ZOOM_COST:.0%} of the best clean reward"
            # the colours are the first panel's, whose legend names them: a second one would hide points
            _draw_frontier(row_axes[1], points[env_id], colours, f"{env_id}: zoom on the victims {cost}", legend=False)
            row_axes[1].set(xlim=zoom[0], ylim=zoom[1])
    return save_figure(figure, path)


def _draw_frontier(
    axis, series: dict[str, list[tuple[float, dict, dict]]], colours: dict[str, Any], title: str, legend: bool = True
) -> None:
    for victim, victim_points in series.items():
        if not victim_points:
            continue
        x = [clean["mean"] for _, clean, _ in victim_points]
        y = [worst["mean"] for _, _, worst in victim_points]
        xerr = [clean.get("ci95") or 0.0 for _, clean, _ in victim_points]
        yerr = [worst.get("ci95") or 0.0 for _, _, worst in victim_points]
        axis.plot(x, y, marker="o", label=victim, color=colours[victim])
        axis.errorbar(x, y, xerr=xerr, yerr=yerr, fmt="none", ecolor=colours[victim], capsize=3, alpha=0.6)
        for radius, x_value, y_value in zip((radius for radius, _, _ in victim_points), x, y):
            axis.annotate(f"d={radius:g}", (x_value, y_value), textcoords="offset points", xytext=(4, 4), fontsize=7)
    axis.set(xlabel="clean team reward (mpe2 scale)", ylabel="worst unseen team reward (mpe2 scale)", title=title)
    if legend:
        axis.legend(fontsize=8)
