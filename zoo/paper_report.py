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
from pathlib import Path
from typing import Any

import numpy as np

from sb3_rmarl.common.reward_scale import (
    PAPER_TEST_REWARDS,
    PAPER_TEST_STDS,
    PAPER_TRAIN_REWARDS,
    has_paper_scale,
    to_paper_scale,
)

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
        paper_scale = has_paper_scale(env_id)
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
                "wall_time_s": [run["wall_time_s"] for run in runs],
                "train_episodes": [run["train_episodes"] for run in runs],
            }
            if paper_scale:
                paper = np.asarray(to_paper_scale(env_id, means))
                entry.update(paper_mean=float(paper.mean()), paper_std_over_seeds=float(paper.std()))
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


def to_markdown(summary: dict[str, Any], algos: list[str], settings: dict[str, Any]) -> str:
    env_ids = list(summary)
    lines = [
        "# The paper's Tables II-IV, reproduced",
        "",
        f"Budget: {settings['budget']} ({settings['timesteps_note']}); test episodes per seed: "
        f"{settings['test_episodes']} (played in {settings.get('test_envs', 1)} envs side by side); "
        f"test actions: {'deterministic' if settings['deterministic'] else 'sampled'}; "
        f"seeds: {settings['seeds']}.",
        "Cells: ours (paper). Table II: mean over seeds +- std over seeds. Tables III/IV: mean and std over all "
        "test episodes of all seeds. Paper scale = the openai/maddpg figure (see sb3_rmarl/common/reward_scale.py).",
        "Table III's rows without a suffix are the clean models tested clean (the paper's no-perturbation "
        "reference); 'RMARL (clean)' is RMARL tested clean (not in the paper: its clean cost).",
        "",
    ]
    for table, rows in table_rows(algos).items():
        section = "train" if table == "II" else "test"
        for scale in ("paper", "mpe2"):
            envs = [env for env in env_ids if scale == "mpe2" or has_paper_scale(env)]
            if not envs:
                continue
            lines += [f"## {TABLE_TITLES[table]} ({scale} scale)", ""]
            lines += ["| | " + " | ".join(envs) + " |", "|---|" + "---|" * len(envs)]
            for row in rows:
                label = train_label(*row) if table == "II" else test_label(*row)
                cells = [_cell(summary[env][section].get(label), section, scale) for env in envs]
                if any(cell != "-" for cell in cells):
                    lines.append(f"| {label} | " + " | ".join(cells) + " |")
            lines.append("")
    return "\n".join(lines)


def _cell(entry: dict[str, Any] | None, section: str, scale: str) -> str:
    if entry is None:
        return "-"
    if scale == "mpe2":
        spread = entry["std_over_seeds"] if section == "train" else entry["std"]
        return f"{entry['mean']:.2f} +- {spread:.2f}"
    spread = entry["paper_std_over_seeds"] if section == "train" else entry["paper_std"]
    reported = entry.get("paper_reported")
    ours = f"{entry['paper_mean']:.2f} +- {spread:.2f}"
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
            if has_paper_scale(env_id):
                blocks = np.asarray(to_paper_scale(env_id, blocks))
            x = (np.arange(blocks.shape[1]) + 1) * block
            style = "--" if condition == "clean" else "-"
            (line,) = axis.plot(x, blocks.mean(axis=0), style, label=train_label(algo, condition), linewidth=1.2)
            axis.fill_between(x, blocks.min(axis=0), blocks.max(axis=0), color=line.get_color(), alpha=0.15)
        scale = "paper scale" if has_paper_scale(env_id) else "mpe2 team sum"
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
