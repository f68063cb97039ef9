"""Tables II-IV, Figure 2 and the JSON of every number, from the result files of a ``reproduce`` grid.

Our numbers sit beside the paper's on the paper's reward scale (where a conversion exists, see
:mod:`sb3_rmarl.common.reward_scale`) and again on the mpe2 team-sum scale. Across seeds:

- Table II (training): the mean over seeds of each run's last-1000-training-episode mean, +- the
  standard deviation across seeds.
- Tables III / IV (tests): the mean over every test episode of every seed, and the standard deviation
  over those pooled episodes (the paper's "2000 episodes and 10 test runs"), from each seed's mean and
  standard deviation (equal episode counts, so the pooling is exact).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from sb3_rmarl.common.reward_scale import PAPER_TEST_REWARDS, PAPER_TEST_STDS, PAPER_TRAIN_REWARDS, to_paper_scale
from sb3_rmarl.wrappers.registry import is_cooperative, reward_scale_of

ALGO_LABELS = {"rmarl": "RMARL", "maddpg": "MADDPG", "m3ddpg": "M3DDPG", "mappo": "MAPPO"}
CONDITION_SUFFIX = {"clean": "", "noise": " w/ N", "chi": " w/ chi*", "adversary": ""}
ATTACK_SUFFIX = {"none": " (clean)", "noise": " w/ N", "chi": " w/ chi*"}
BASELINES = ("maddpg", "m3ddpg", "mappo")


def train_label(algo: str, condition: str) -> str:
    return ALGO_LABELS[algo] + CONDITION_SUFFIX[condition]


def test_label(algo: str, condition: str, attack: str) -> str:
    if algo == "rmarl":
        return "RMARL" + ATTACK_SUFFIX[attack]
    return train_label(algo, condition)


def table_rows(algos: list[str]) -> dict[str, list[tuple[str, ...]]]:
    """Row keys of each table in the paper's order: (algo, condition) or (algo, condition, attack)."""
    baselines = [algo for algo in BASELINES if algo in algos]
    return {
        "II": [("rmarl", "adversary")]
        + [(algo, "noise") for algo in baselines]
        + [(algo, "chi") for algo in baselines]
        + [(algo, "clean") for algo in baselines],
        "III": [(algo, "clean", "none") for algo in baselines]
        + [(algo, "noise", "noise") for algo in baselines]
        + [("rmarl", "adversary", "noise"), ("rmarl", "adversary", "none")],
        "IV": [(algo, "chi", "chi") for algo in baselines] + [("rmarl", "adversary", "chi")],
    }


TABLE_TITLES = {
    "II": "Table II: mean episode reward of the last 1000 training episodes",
    "III": "Table III: mean episode reward of the test episodes under random state noise (truncated normal)",
    "IV": "Table IV: mean episode reward of the test episodes under the well-trained adversary chi*",
}


def collect(output: Path, env_ids: list[str], algos: list[str], seeds: list[int]) -> dict[str, Any]:
    """Every finished number of the grid, aggregated over seeds: the content of ``results.json``."""
    summary: dict[str, Any] = {}
    for env_id in env_ids:
        scale_key = reward_scale_of(env_id)  # paper-scale numbers only for an env registered with a reward scale
        paper_scale = scale_key is not None
        per_env: dict[str, Any] = {"train": {}, "test": {}}
        for algo, condition in table_rows(algos)["II"]:
            runs = [_read(output / "runs" / env_id / f"{algo}_{condition}_s{seed}" / "train.json") for seed in seeds]
            runs = [run for run in runs if run is not None]
            if not runs:
                continue
            means = np.asarray([run["train_last1000_mean"] for run in runs])
            entry = {
                "seeds": [run["job"]["seed"] for run in runs],
                "per_seed_mean": means.tolist(),
                "mean": float(means.mean()),
                "std_over_seeds": float(means.std()),
                "ci95_over_seeds": ci95_over_seeds(means),
                "wall_time_s": [run["wall_time_s"] for run in runs],
                "train_episodes": [run["train_episodes"] for run in runs],
            }
            if paper_scale:
                paper = np.asarray(to_paper_scale(scale_key, means))
                entry.update(
                    paper_mean=float(paper.mean()),
                    paper_std_over_seeds=float(paper.std()),
                    paper_per_seed_mean=paper.tolist(),
                )
            entry["paper_reported"] = PAPER_TRAIN_REWARDS.get(env_id, {}).get(train_label(algo, condition))
            per_env["train"][train_label(algo, condition)] = entry
        for algo, condition, attack in table_rows(algos)["III"] + table_rows(algos)["IV"]:
            tests = [_read(output / "tests" / env_id / f"{algo}_{condition}_s{seed}@{attack}.json") for seed in seeds]
            tests = [test for test in tests if test is not None]
            if not tests:
                continue
            label = test_label(algo, condition, attack)
            entry = {"seeds": [test["job"]["seed"] for test in tests], "n_episodes_per_seed": tests[0]["n_episodes"]}
            entry.update(_pooled(tests, "mean", "std", "mean", "std"))
            entry["per_seed_mean"] = [test["mean"] for test in tests]
            entry["ci95_over_seeds"] = ci95_over_seeds([test["mean"] for test in tests])
            if paper_scale:
                entry.update(_pooled(tests, "paper_mean", "paper_std", "paper_mean", "paper_std"))
                entry["paper_per_seed_mean"] = [test["paper_mean"] for test in tests]
            entry["paper_reported"] = PAPER_TEST_REWARDS.get(env_id, {}).get(label)
            entry["paper_reported_std"] = PAPER_TEST_STDS.get(env_id, {}).get(label)
            entry["wall_time_s"] = [test.get("wall_time_s") for test in tests]
            entry["team_means"] = {
                team: float(np.mean([test["team_means"][team] for test in tests])) for team in tests[0]["team_means"]
            }
            per_env["test"][label] = entry
        summary[env_id] = per_env
    return summary


def _read(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _pooled(tests: list[dict[str, Any]], mean_key: str, std_key: str, out_mean: str, out_std: str) -> dict[str, float]:
    """Mean and population std of the union of equally sized episode sets, from their own means and stds."""
    means = np.asarray([test[mean_key] for test in tests])
    variances = np.asarray([test[std_key] for test in tests]) ** 2
    return {out_mean: float(means.mean()), out_std: float(np.sqrt(variances.mean() + means.var()))}


# Student-t 97.5% quantiles for a 95% interval over a few seeds (df = seeds - 1); 1.96 beyond
_T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262, 10: 2.228}


def ci95_over_seeds(values: list[float] | np.ndarray) -> float | None:
    """Half width of the Student-t 95% interval of the mean of per-seed values (``None`` for one seed)."""
    values = np.asarray(values, dtype=np.float64)
    if len(values) < 2:
        return None
    return float(_T975.get(len(values) - 1, 1.96) * values.std(ddof=1) / np.sqrt(len(values)))


def ci95_of_difference(values: list[float] | np.ndarray, others: list[float] | np.ndarray) -> float | None:
    """Half width of Welch's 95% interval of ``mean(values) - mean(others)``, two independent sets of per-seed
    values (``None`` where either has one value). The Welch-Satterthwaite degrees of freedom are rounded down
    (a wider interval); beyond 10 the normal's 1.96 is used, as in :func:`ci95_over_seeds`."""
    values, others = np.asarray(values, dtype=np.float64), np.asarray(others, dtype=np.float64)
    if len(values) < 2 or len(others) < 2:
        return None
    shares = values.var(ddof=1) / len(values), others.var(ddof=1) / len(others)
    variance = sum(shares)
    if variance == 0:
        return 0.0
    dof = variance**2 / (shares[0] ** 2 / (len(values) - 1) + shares[1] ** 2 / (len(others) - 1))
    return float(_T975.get(max(1, math.floor(dof)), 1.96) * math.sqrt(variance))


# The paper's three claims (its Section VI-C): RMARL's row of a table against the baselines' rows it is
# compared with (label suffixes), in training (Table II) or in the tests (Tables III, IV)
CLAIMS: dict[str, tuple[str, str, str, tuple[str, ...]]] = {
    "II": (
        "train",
        "RMARL's training reward, under its own adversary, is higher than every baseline's trained under the "
        "noise or under chi*",
        "RMARL",
        (" w/ N", " w/ chi*"),
    ),
    "III": (
        "test",
        "under the truncated-normal noise, RMARL is better than every baseline trained under the noise",
        "RMARL w/ N",
        (" w/ N",),
    ),
    "IV": (
        "test",
        "under chi*, RMARL is better than every baseline trained under chi*",
        "RMARL w/ chi*",
        (" w/ chi*",),
    ),
}
HOLDS, HOLDS_WEAKLY, NOT_REPRODUCED, NOT_RUN = "holds", "holds weakly", "not reproduced", "not run yet"


def paired_difference(ours: dict[str, Any], rival: dict[str, Any], key: str = "per_seed_mean") -> dict[str, Any]:
    """Our row minus a rival row over the seeds both have: the mean difference and the Student-t 95% interval
    of its mean over seeds (``None`` with one seed). Seed s of a "w/ chi*" baseline trains under the chi* of
    RMARL's seed s and every test of seed s plays the same episodes, so the seeds pair."""
    mine, theirs = dict(zip(ours["seeds"], ours[key])), dict(zip(rival["seeds"], rival[key]))
    seeds = sorted(set(mine) & set(theirs))
    differences = np.asarray([mine[seed] - theirs[seed] for seed in seeds], dtype=np.float64)
    return {
        "seeds": seeds,
        "difference": float(differences.mean()) if len(seeds) else None,
        "ci95": ci95_over_seeds(differences),
    }


def scenario_algos(env_id: str, algos: list[str]) -> list[str]:
    """The algorithms of ``algos`` the protocol runs on ``env_id``: the paper runs MAPPO on the cooperative
    scenarios only ("MAPPO only works in fully cooperative tasks")."""
    cooperative = is_cooperative(env_id)  # builds the env where its teams are a function of its agents
    return [algo for algo in algos if algo != "mappo" or cooperative]


def planned_labels(algos: list[str]) -> dict[str, set[str]]:
    """The row labels a grid of ``algos`` plans, per section (``train``, ``test``)."""
    rows = table_rows(algos)
    return {
        "train": {train_label(algo, condition) for algo, condition in rows["II"]},
        "test": {test_label(*row) for row in rows["III"] + rows["IV"]},
    }


def claim_verdicts(
    summary: dict[str, Any], env_id: str, algos: list[str] | None = None, seeds: list[int] | None = None
) -> dict[str, dict[str, Any]]:
    """Each claim's verdict on one scenario, with the numbers behind it.

    ``holds``: RMARL's mean is above every rival's and every paired 95% interval over seeds excludes zero;
    ``holds weakly``: above every rival's in the mean, but some interval includes zero (or one seed only);
    ``not reproduced``: some rival is as good or better in the mean. Differences are on the paper scale
    where the scenario has one (the verdict is the same on either scale: the conversion is increasing
    and affine), relative margins against the closest rival's mean.

    With the grid's ``algos`` and ``seeds`` a claim waits (``not run yet``, with what is missing) until our row
    and every planned rival row hold every seed: a verdict against the rows that happen to be finished could
    change when the others finish.
    """
    paper_scale = reward_scale_of(env_id) is not None
    key = "paper_per_seed_mean" if paper_scale else "per_seed_mean"
    verdicts = {}
    for table, (section, claim, ours_label, suffixes) in CLAIMS.items():
        entries = summary[env_id][section]
        ours = entries.get(ours_label)
        rivals = {
            label: entry
            for label, entry in entries.items()
            if not label.startswith("RMARL") and label.endswith(suffixes)
        }
        verdict: dict[str, Any] = {"claim": claim, "ours": ours_label, "scale": "paper" if paper_scale else "mpe2"}
        if algos is not None:
            planned = {ours_label} | {
                label
                for label in planned_labels(scenario_algos(env_id, algos))[section]
                if not label.startswith("RMARL") and label.endswith(suffixes)
            }
            unfinished = sorted(
                label
                for label in planned
                if label not in entries or (seeds is not None and sorted(entries[label]["seeds"]) != sorted(seeds))
            )
            if unfinished:
                verdicts[table] = {**verdict, "verdict": NOT_RUN, "waiting_for": unfinished}
                continue
        if ours is None or not rivals or any(key not in entry for entry in (ours, *rivals.values())):
            verdicts[table] = {**verdict, "verdict": NOT_RUN}
            continue
        comparisons = {label: paired_difference(ours, rival, key) for label, rival in rivals.items()}
        if any(comparison["difference"] is None for comparison in comparisons.values()):
            verdicts[table] = {**verdict, "verdict": NOT_RUN}
            continue
        closest = min(comparisons, key=lambda label: comparisons[label]["difference"])
        if comparisons[closest]["difference"] <= 0:
            outcome = NOT_REPRODUCED
        elif all(c["ci95"] is not None and c["difference"] - c["ci95"] > 0 for c in comparisons.values()):
            outcome = HOLDS
        else:
            outcome = HOLDS_WEAKLY
        mean_key = "paper_mean" if paper_scale else "mean"
        rival_mean = rivals[closest][mean_key]
        paper = PAPER_TRAIN_REWARDS if section == "train" else PAPER_TEST_REWARDS
        paper_rows = paper.get(env_id, {})
        paper_rivals = {label: paper_rows[label] for label in rivals if label in paper_rows}
        paper_margin = None
        if ours_label in paper_rows and paper_rivals:
            paper_closest = max(paper_rivals, key=paper_rivals.get)
            paper_margin = {
                "rival": paper_closest,
                "difference": paper_rows[ours_label] - paper_rivals[paper_closest],
                "relative": (paper_rows[ours_label] - paper_rivals[paper_closest]) / abs(paper_rivals[paper_closest]),
            }
        verdicts[table] = {
            **verdict,
            "verdict": outcome,
            "closest_rival": closest,
            "ours_mean": ours[mean_key],
            "rival_mean": rival_mean,
            "difference": comparisons[closest]["difference"],
            "ci95": comparisons[closest]["ci95"],
            "relative": comparisons[closest]["difference"] / abs(rival_mean),
            "seeds": comparisons[closest]["seeds"],
            "comparisons": comparisons,
            "paper": paper_margin,
        }
    return verdicts


def _signed(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:+.{digits}f}"


def verdict_lines(summary: dict[str, Any], algos: list[str] | None = None, seeds: list[int] | None = None) -> list[str]:
    """The verdict table: one row per claim and scenario."""
    lines = [
        "## The paper's claims, per scenario",
        "",
        "Difference = RMARL minus the closest rival (the baseline with the highest mean), mean over seeds with "
        "the 95% interval of the paired per-seed differences; relative = difference / |rival|. "
        "holds: above every rival with every interval excluding zero; holds weakly: above every rival in the mean "
        "only; not reproduced: a rival is as good or better.",
        "",
        "| table | claim | scenario | verdict | RMARL | closest rival | difference [95% CI] | relative | paper's |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for table in CLAIMS:
        for env_id in summary:
            verdict = claim_verdicts(summary, env_id, algos, seeds)[table]
            if verdict["verdict"] == NOT_RUN:
                waiting = verdict.get("waiting_for")
                status = NOT_RUN if not waiting else f"{NOT_RUN} (waiting for all seeds of: {', '.join(waiting)})"
                lines.append(f"| {table} | {verdict['claim']} | {env_id} | {status} | - | - | - | - | - |")
                continue
            ci = "no CI: one seed" if verdict["ci95"] is None else f"+-{verdict['ci95']:.2f}"
            paper = verdict["paper"]
            papers = "-"
            if paper is not None:
                papers = f"{paper['difference']:+.2f} ({paper['relative']:+.1%}) vs {paper['rival']}"
            lines.append(
                f"| {table} | {verdict['claim']} | {env_id} ({verdict['scale']} scale) | **{verdict['verdict']}** | "
                f"{verdict['ours_mean']:.2f} | {verdict['closest_rival']} {verdict['rival_mean']:.2f} | "
                f"{_signed(verdict['difference'])} [{ci}] | {verdict['relative']:+.1%} | {papers} |"
            )
    return [*lines, ""]


def timing_lines(summary: dict[str, Any], wall_time_s: float | None, n_workers: int | None) -> list[str]:
    """Per-job wall times (mean over seeds, seconds) per scenario, their sum, and the grid's wall time."""
    env_ids = list(summary)
    labels: list[str] = []
    for env_id in env_ids:
        labels += [label for label in summary[env_id]["train"] if label not in labels]
    lines = [
        "## Wall time",
        "",
        "Seconds per job, mean over seeds (each job on one core, one torch thread; the tests: every test job "
        "of the scenario).",
        "",
        "| job | " + " | ".join(env_ids) + " |",
        "|---|" + "---|" * len(env_ids),
    ]
    total = 0.0
    for label in labels:
        cells = []
        for env_id in env_ids:
            times = summary[env_id]["train"].get(label, {}).get("wall_time_s", [])
            total += float(sum(times))
            cells.append(f"{np.mean(times):.0f}" if times else "-")
        lines.append(f"| train {label} | " + " | ".join(cells) + " |")
    cells = []
    for env_id in env_ids:
        times = [t for entry in summary[env_id]["test"].values() for t in entry.get("wall_time_s", []) if t is not None]
        total += float(sum(times))
        cells.append(f"{np.mean(times):.0f} ({len(times)} jobs)" if times else "-")
    lines += ["| test (each) | " + " | ".join(cells) + " |", ""]
    summed = f"Job times summed: {total / 3600:.2f} h"
    if wall_time_s is not None:
        workers = f" with {n_workers} workers" if n_workers else ""
        summed += f"; the grid's wall time so far{workers}: {wall_time_s / 3600:.2f} h (goal: at most 8 h)."
    return [*lines, summed, ""]


def calibration_lines(
    summary: dict[str, Any], calibration: dict[str, Any], converged_mappo: dict[str, Any]
) -> list[str]:
    """Where the paper's clean cooperative-navigation numbers stand: beside the reference implementation's
    public learning curves on the paper's own environment, our clean runs, and our MAPPO run to convergence.

    :param calibration: ``results/reproduce/calibration.json`` (the paper's set-up, the public curves).
    :param converged_mappo: the result file of a MAPPO run to its plateau (``benchmarks/mappo_budget.py``).
    """
    env_id = "simple_spread_v3"
    if env_id not in summary:
        return []
    setup, curves = calibration["paper_setup"], calibration["openai_maddpg_public_curves"]
    paper = PAPER_TEST_REWARDS.get(env_id, {})
    train, test = summary[env_id]["train"], summary[env_id]["test"]

    def ours(entries: dict[str, Any], label: str) -> str:
        entry = entries.get(label)
        if entry is None or "paper_mean" not in entry:
            return "not run yet"
        ci = ci95_over_seeds(entry.get("paper_per_seed_mean", []))
        return f"{entry['paper_mean']:.2f}" + ("" if ci is None else f" [+-{ci:.2f}, {len(entry['seeds'])} seeds]")

    mappo_budget = converged_mappo["timesteps"] // setup["episode_steps"]
    mappo_test = converged_mappo["test_stochastic"]
    lines = [
        "## Calibration: the paper's clean numbers on cooperative navigation",
        "",
        f'The paper\'s set-up: "{setup["quote"]}" ({setup["environment"]}); {setup["training_episodes"]:,} '
        f"training episodes of {setup['episode_steps']} steps for every algorithm; tests of {setup['test']}.",
        "",
        "| paper scale | clean MADDPG | clean MAPPO |",
        "|---|---|---|",
        f"| the paper, Table III (test, {setup['training_episodes']:,} training episodes) | "
        f"{paper.get('MADDPG', '-')} | {paper.get('MAPPO', '-')} |",
        f"| {curves['what']}: {curves['n_curves']} curves of {curves['training_episodes_each']:,} episodes each, "
        f"final mean (range) | {curves['final_mean']:.1f} ({curves['final_min']:.0f} to {curves['final_max']:.0f}) "
        "| - |",
        f"| ours, this grid, test | {ours(test, 'MADDPG')} | {ours(test, 'MAPPO')} |",
        f"| ours, this grid, last 1000 training episodes | {ours(train, 'MADDPG')} | {ours(train, 'MAPPO')} |",
        f"| ours, MAPPO run to its plateau ({mappo_budget:,} episodes, seed {converged_mappo['seed']}): "
        "last 1000 training episodes / test with sampled actions | - | "
        f"{converged_mappo['train_last1000_paper_mean']:.2f} / {mappo_test['paper_mean']:.2f} "
        f"[+-{mappo_test['paper_ci95']:.2f}] |",
        "",
    ]
    gap = paper.get("MADDPG", curves["final_mean"]) - curves["final_mean"]
    budget_ratio = curves["training_episodes_each"] / setup["training_episodes"]
    lines += [
        f"The paper's clean MADDPG after {setup['training_episodes']:,} episodes is {gap:.1f} points above the mean "
        f"that the reference implementation reaches on the paper's own environment after {budget_ratio:g} times "
        f"that budget, and {paper.get('MADDPG', 0) - curves['final_max']:.1f} above the best of its "
        f"{curves['n_curves']} curves. Its clean numbers are beyond what the reference implementation reaches, so "
        "clean baselines below them are what a faithful implementation is expected to show (ours run on mpe2, not "
        "the original MPE; the paper scale converts mpe2's rewards, see sb3_rmarl/common/reward_scale.py).",
    ]
    if "MAPPO" in paper:
        lines.append(
            f"The same holds for MAPPO: the paper's clean MAPPO is {paper['MAPPO'] - mappo_test['paper_mean']:.1f} "
            f"points above our MAPPO run to its plateau with {mappo_budget / setup['training_episodes']:g} times "
            "the paper's budget."
        )
    return [*lines, ""]


def to_markdown(
    summary: dict[str, Any],
    algos: list[str],
    settings: dict[str, Any],
    wall_time_s: float | None = None,
    n_workers: int | None = None,
) -> str:
    env_ids = list(summary)
    lines = [
        "# The paper's Tables II-IV, reproduced",
        "",
        f"Budget: {settings['budget']} ({settings['timesteps_note']}); test episodes per seed: "
        f"{settings['test_episodes']} ({_played_in(settings.get('test_envs', 1))}); "
        f"test actions: {'deterministic' if settings['deterministic'] else 'sampled'}; "
        f"seeds: {settings['seeds']}.",
        "Cells: ours +- std [+- 95% CI of the mean over seeds] (paper). Table II: mean over seeds, std over seeds. "
        "Tables III/IV: mean and std over all test episodes of all seeds. Paper scale = the openai/maddpg figure "
        "(see sb3_rmarl/common/reward_scale.py).",
        "Table III's rows without a suffix are the clean models tested clean (the paper's no-perturbation "
        "reference); 'RMARL (clean)' is RMARL tested clean (not in the paper: its clean cost).",
        "",
        *verdict_lines(summary, algos, settings["seeds"]),
    ]
    for table, rows in table_rows(algos).items():
        section = "train" if table == "II" else "test"
        for scale in ("paper", "mpe2"):
            envs = [env for env in env_ids if scale == "mpe2" or reward_scale_of(env) is not None]
            if not envs:
                continue
            body = []
            for row in rows:
                label = train_label(*row) if table == "II" else test_label(*row)
                cells = [_cell(summary[env][section].get(label), section, scale) for env in envs]
                if any(cell != "-" for cell in cells):
                    body.append(f"| {label} | " + " | ".join(cells) + " |")
            if body:
                lines += [f"## {TABLE_TITLES[table]} ({scale} scale)", ""]
                lines += ["| | " + " | ".join(envs) + " |", "|---|" + "---|" * len(envs), *body, ""]
    lines += coadaptation_lines(summary)
    lines += timing_lines(summary, wall_time_s, n_workers)
    return "\n".join(lines)


def coadaptation_lines(summary: dict[str, Any]) -> list[str]:
    """RMARL tested with and without the adversary it trained against, beside clean MADDPG: where its clean test
    is clearly below its test under its own chi*, its actors are tuned to the observations that adversary
    makes, and Table III's noise (far from both) finds them off the distribution they trained on."""
    lines = [
        "## RMARL with and without its own adversary (mpe2 scale)",
        "",
        "Mean over seeds [95% CI]; difference = RMARL tested clean minus RMARL tested under its own chi*, paired "
        "over seeds. Clearly below zero: the actors do better under the adversary they trained against than on "
        "clean observations, i.e. they co-adapted to it.",
        "",
        "| scenario | RMARL training (under its adversary) | RMARL test under its chi* | RMARL test clean | "
        "MADDPG test clean | clean minus own chi* [95% CI] | reading |",
        "|---|---|---|---|---|---|---|",
    ]
    rows = 0
    for env_id, sections in summary.items():
        entries = (
            sections["train"].get("RMARL"),
            sections["test"].get("RMARL w/ chi*"),
            sections["test"].get("RMARL (clean)"),
            sections["test"].get("MADDPG"),
        )
        if any(entry is None for entry in entries[1:3]):
            continue
        cells = []
        for entry in entries:
            ci = None if entry is None else ci95_over_seeds(entry["per_seed_mean"])
            cells.append("-" if entry is None else f"{entry['mean']:.2f}" + ("" if ci is None else f" [+-{ci:.2f}]"))
        difference = paired_difference(entries[2], entries[1], "per_seed_mean")
        if difference["difference"] is None:
            continue
        ci = difference["ci95"]
        if ci is not None and difference["difference"] + ci < 0:
            reading = "co-adapted: worse without its adversary"
        elif ci is not None and difference["difference"] - ci > 0:
            reading = "better clean than under its adversary"
        else:
            reading = "no clear difference"
        interval = "no CI: one seed" if ci is None else f"+-{ci:.2f}"
        lines.append(
            f"| {env_id} | " + " | ".join(cells) + f" | {difference['difference']:+.2f} [{interval}] | {reading} |"
        )
        rows += 1
    return [*lines, ""] if rows else []


def _played_in(n_envs: int) -> str:
    return "played in one env" if n_envs == 1 else f"played in {n_envs} envs side by side"


def _cell(entry: dict[str, Any] | None, section: str, scale: str) -> str:
    if entry is None:
        return "-"
    per_seed = entry.get("per_seed_mean" if scale == "mpe2" else "paper_per_seed_mean")
    ci = ci95_over_seeds(per_seed) if per_seed else None
    interval = "" if ci is None else f" [+-{ci:.2f}]"
    if scale == "mpe2":
        spread = entry["std_over_seeds"] if section == "train" else entry["std"]
        return f"{entry['mean']:.2f} +- {spread:.2f}{interval}"
    spread = entry["paper_std_over_seeds"] if section == "train" else entry["paper_std"]
    reported = entry.get("paper_reported")
    ours = f"{entry['paper_mean']:.2f} +- {spread:.2f}{interval}"
    if reported is None:
        return f"{ours} (-)"
    reported_std = entry.get("paper_reported_std")
    return f"{ours} ({reported:g}{'' if reported_std is None else f' +- {reported_std:g}'})"


def plot_learning_curves(output: Path, env_ids: list[str], algos: list[str], seeds: list[int], path: Path) -> Path:
    """Figure 2: training episode reward against episodes, mean over seeds, shaded min-max (the paper's
    "100% confidence interval"), per scenario; paper scale where it exists."""
    import matplotlib

    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(env_ids), figsize=(6.5 * len(env_ids), 4.5), squeeze=False)
    for axis, env_id in zip(axes[0], env_ids):
        scale_key = reward_scale_of(env_id)
        for algo, condition in table_rows(algos)["II"]:
            curves = []
            for seed in seeds:
                episodes = output / "runs" / env_id / f"{algo}_{condition}_s{seed}" / "episodes.npz"
                if episodes.is_file():
                    with np.load(episodes) as data:
                        curves.append(data["team_rewards"])
            if not curves:
                continue
            length = min(len(curve) for curve in curves)
            block = max(length // 100, 1)  # about 100 points per curve
            blocks = np.stack([curve[: length - length % block].reshape(-1, block).mean(axis=1) for curve in curves])
            if scale_key is not None:
                blocks = np.asarray(to_paper_scale(scale_key, blocks))
            x = (np.arange(blocks.shape[1]) + 1) * block
            style = "--" if condition == "clean" else "-"
            (line,) = axis.plot(x, blocks.mean(axis=0), style, label=train_label(algo, condition), linewidth=1.2)
            axis.fill_between(x, blocks.min(axis=0), blocks.max(axis=0), color=line.get_color(), alpha=0.15)
        scale = "paper scale" if scale_key is not None else "mpe2 team sum"
        axis.set(xlabel="training episodes", ylabel=f"mean episode reward ({scale})", title=env_id)
        axis.legend(fontsize=7)
    return save_figure(figure, path)


def save_figure(figure: Any, path: Path) -> Path:
    """Write a matplotlib figure as PNG (folders created) and free it."""
    import matplotlib.pyplot as plt

    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
