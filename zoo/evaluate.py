"""``python -m sb3_rmarl.zoo evaluate``: the robustness matrix of trained models, as markdown, CSV and JSON."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any

from sb3_rmarl.robustness import evaluate_robustness
from sb3_rmarl.zoo.attacks import attack_config, attack_label
from sb3_rmarl.zoo.config import algorithm_class, check_env_id
from sb3_rmarl.zoo.experiment import find_experiment, model_path, read_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", required=True)
    parser.add_argument(
        "--models",
        nargs="+",
        required=True,
        help="algo:<model.zip | experiment folder> or algo:<exp-id> (from -f), e.g. maddpg:1 rmarl:logs/x.zip",
    )
    parser.add_argument("-f", "--folder", default="logs")
    parser.add_argument("--attacks", nargs="+", default=["none", "noise", "pgd-critic", "pgd-action"])
    parser.add_argument("--radius", type=float, default=1.0)
    parser.add_argument("-n", "--n-episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", default="", help="write <output>.md/.csv/.json")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _progress_bar(total: int, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # optional extra
        return None
    return tqdm(total=total, desc="evaluate", unit="cell")


def resolve_model(spec: str, folder: str, env_id: str) -> tuple[str, Any, dict[str, Any]]:
    """``algo:path`` -> (label, loaded model, env settings of its training)."""
    algo_name, separator, where = spec.partition(":")
    if not separator or not where:
        raise ValueError(f"--models entry {spec!r} must look like algo:<path or exp-id>")
    algo = algorithm_class(algo_name)
    path = Path(where)
    config: dict[str, Any] = {}
    if where.isdigit():
        path = find_experiment(folder, algo_name, env_id, int(where))
    if path.is_dir():
        config = read_config(path)
        path = model_path(path, env_id)
    if not path.is_file():
        raise ValueError(f"model {str(path)!r} does not exist")
    return f"{algo.__name__} ({path.parent.name}/{path.name})", algo.load(path), config


def evaluate(args: argparse.Namespace) -> dict[str, Any]:
    env_id = check_env_id(args.env)
    attacks = {attack_label(spec, args.radius): attack_config(spec, args.radius) for spec in args.attacks}
    matrix: dict[str, Any] = {"env_id": env_id, "n_episodes": args.n_episodes, "seed": args.seed, "rows": []}
    progress = _progress_bar(len(args.models) * len(attacks), enabled=not args.no_progress)
    for spec in args.models:
        label, model, config = resolve_model(spec, args.folder, env_id)
        results = []
        for name, attack in attacks.items():  # one cell at a time, for the progress bar; same seeds as all at once
            report = evaluate_robustness(
                model, env_id, {name: attack}, args.n_episodes, args.seed, env_kwargs=config.get("env_kwargs")
            )
            results += report.to_dict()["results"]
            if progress is not None:
                progress.update(1)
        matrix["rows"].append({"model": label, "results": results})
    if progress is not None:
        progress.close()
    markdown = to_markdown(matrix)
    print(markdown)
    if args.output:
        save(matrix, markdown, Path(args.output))
    return matrix


def to_markdown(matrix: dict[str, Any]) -> str:
    attacks = [result["attack"] for result in matrix["rows"][0]["results"]]
    paper = matrix["rows"][0]["results"][0]["paper_mean"] is not None
    lines = [
        f"Team reward on {matrix['env_id']}, {matrix['n_episodes']} episodes per cell, mean +- 95% CI (mpe2 scale"
        + ("; paper scale in brackets)" if paper else ")"),
        "",
        "| model | " + " | ".join(attacks) + " |",
        "|---|" + "---|" * len(attacks),
    ]
    for row in matrix["rows"]:
        cells = []
        for result in row["results"]:
            cell = f"{result['mean']:.2f} +- {result['ci95']:.2f}"
            if result["paper_mean"] is not None:
                cell += f" ({result['paper_mean']:.1f})"
            cells.append(cell)
        lines.append(f"| {row['model']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def save(matrix: dict[str, Any], markdown: str, output: Path) -> None:
    output.parent.mkdir(parents=True, exist_ok=True)
    output.with_suffix(".json").write_text(json.dumps(matrix, indent=2))
    output.with_suffix(".md").write_text(markdown)
    with open(output.with_suffix(".csv"), "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["model", "attack", "mean", "std", "ci95", "paper_mean", "n_episodes"])
        for row in matrix["rows"]:
            for result in row["results"]:
                writer.writerow(
                    [
                        row["model"],
                        result["attack"],
                        result["mean"],
                        result["std"],
                        result["ci95"],
                        result["paper_mean"],
                        result["n_episodes"],
                    ]
                )
    print(f"Saved {output.with_suffix('.md')}, .csv and .json")
