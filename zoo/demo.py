"""The main job, what the library is for in a few minutes: a robust team against attacks it never saw.

    python -m sb3_rmarl.zoo.demo [--timesteps 250000] [--test-episodes 200] [--seed 0] [-j 2]

On cooperative navigation (``simple_spread_v3``, the batched env) it trains MADDPG and RMARL's recommended
robust configuration (``sb3_rmarl.rmarl.recommended_options``, the zoo's ``rmarl:recommended``) side by side,
one process each, at the paper's budget of 250k steps with the paper's networks and radius d = 1; to fit the
time, updates use a quarter of the paper's batch and half its GDA steps (``DEMO_SETTINGS``). Both models are
saved and reloaded (pickle-free checkpoints), then tested on the same seeded episodes clean and under
perturbations of radius 1: the paper's truncated-normal noise, uniform noise, PGD on the victim's actions, a
gradient-free random search on the victim's actions, PGD on the victim's own critic and RMARL's learned
adversary chi*. The table gives a random policy's score, each model's reward under each attack, its worst case
over the attacks it never trained against (RMARL's configuration trains against PGD on its own critics and
against its own chi*, so those two do not count for it), the clean cost against MADDPG and a one-line verdict.
Everything is saved under ``logs/demo/``; the paper-budget grids over seeds are in docs/results/.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import torch

from sb3_rmarl import MADDPG, RMARL
from sb3_rmarl.common.evaluation import evaluate_team
from sb3_rmarl.robustness import evaluate_robustness
from sb3_rmarl.wrappers import make_marl_env
from sb3_rmarl.zoo.attacks import attack_config
from sb3_rmarl.zoo.config import load_hyperparams, split_run_keys

ENV_ID = "simple_spread_v3"
DEMO_SETTINGS = {"batch_size": 256, "learning_starts": 6_400}  # learning_starts: batch_size * 25, as the paper's
DEMO_RMARL_SETTINGS = {"gda_steps": 10}
ROBUST = "RMARL (recommended)"
# attack -> perturbation config; the victims that trained against it
ATTACKS: dict[str, tuple[str, tuple[str, ...]]] = {
    "truncated normal": ("noise", ()),
    "uniform": ("uniform", ()),
    "PGD action": ("pgd-action", ()),
    "search action": ("search-action", ()),
    "PGD critic": ("pgd-critic", (ROBUST,)),
    "RMARL's chi*": ("chi", (ROBUST,)),
}


def model_settings(algo: str) -> dict[str, Any]:
    """The zoo's hyperparameters of ``algo`` on the scenario (the paper's), with the demo's changes."""
    variant = "recommended" if algo == "rmarl" else None
    run, kwargs = split_run_keys(load_hyperparams(algo, ENV_ID, variant=variant))
    kwargs.update(DEMO_SETTINGS)
    if algo == "rmarl":
        kwargs.update(DEMO_RMARL_SETTINGS)
    return kwargs


def train(algo: str, timesteps: int, seed: int, out: str) -> float:
    """Train one model into ``out`` (a worker process); returns its training seconds."""
    torch.set_num_threads(1)  # small per-agent networks: intra-op threads cost more than they give
    cls = RMARL if algo == "rmarl" else MADDPG
    env = make_marl_env(ENV_ID, seed=seed, batched=True)
    model = cls("MlpPolicy", env, seed=seed, **model_settings(algo))
    start = time.perf_counter()
    model.learn(timesteps)
    seconds = time.perf_counter() - start
    model.save(Path(out) / f"{algo}.zip")
    if algo == "rmarl":
        model.save_adversary(Path(out) / "chi_star.zip")
    return seconds


def verdict(rows: dict[str, dict[str, Any]]) -> str:
    """One line: does the robust configuration beat MADDPG's worst unseen case by more than the CIs, at a clean
    cost of at most 5%, and under which unseen attacks does it still do worse than MADDPG (beyond the CIs)?"""
    maddpg, robust = rows["MADDPG"], rows[ROBUST]
    gap = robust["worst"]["mean"] - maddpg["worst"]["mean"]
    margin = robust["worst"]["ci95"] + maddpg["worst"]["ci95"]
    cost = robust["clean_cost"]
    worse = [
        attack
        for attack, (_, seen_by) in ATTACKS.items()
        if ROBUST not in seen_by
        and robust["cells"][attack]["mean"] + robust["cells"][attack]["ci95"]
        < maddpg["cells"][attack]["mean"] - maddpg["cells"][attack]["ci95"]
    ]
    worst_case = f"worst unseen case {gap:+.1f} against MADDPG's (CIs {margin:.1f})"
    clean = f"clean cost {100 * cost:+.1f}%"
    weaker = f"; worse than MADDPG under {', '.join(worse)}" if worse else ""
    if gap > margin and cost <= 0.05:
        holds = "holds" if not worse else "holds for the worst case only"
        return f"verdict: the robust configuration {holds}: {worst_case}, {clean}{weaker}."
    return f"verdict: not shown on this run: {worst_case}, {clean}{weaker}; one seed, see docs/results/ for seeds."


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=250_000)
    parser.add_argument("--test-episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("-j", "--n-jobs", type=int, default=2, help="training processes (1: one after the other)")
    parser.add_argument("--out", default="logs/demo")
    args = parser.parse_args()
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    print(f"Training MADDPG and {ROBUST} on {ENV_ID} for {args.timesteps} steps each ...", flush=True)
    with ProcessPoolExecutor(max_workers=max(args.n_jobs, 1)) as pool:
        futures = {algo: pool.submit(train, algo, args.timesteps, args.seed, str(out)) for algo in ("rmarl", "maddpg")}
        seconds = {algo: future.result() for algo, future in futures.items()}
    print(f"  trained in {seconds['maddpg']:.0f} s (MADDPG) and {seconds['rmarl']:.0f} s (RMARL)", flush=True)
    models = {"MADDPG": MADDPG.load(out / "maddpg.zip"), ROBUST: RMARL.load(out / "rmarl.zip")}

    attacks: dict[str, Any] = {"clean": None}
    for name, (spec, _) in ATTACKS.items():
        attacks[name] = attack_config(f"chi:{out / 'chi_star.zip'}" if spec == "chi" else spec, radius=1.0)
    test = {"n_episodes": args.test_episodes, "seed": 10_000, "n_envs": min(100, args.test_episodes), "batched": True}
    random_policy = evaluate_team(None, make_marl_env(ENV_ID), args.test_episodes, seed=10_000)
    rows: dict[str, dict[str, Any]] = {}
    for name, model in models.items():
        report = evaluate_robustness(model, ENV_ID, attacks, **test)
        report.model = name
        report.save(out / f"robustness_{'maddpg' if name == 'MADDPG' else 'rmarl'}")
        cells = {result.attack: {"mean": result.mean, "ci95": result.ci95} for result in report.results}
        unseen = [attack for attack, (_, seen_by) in ATTACKS.items() if name not in seen_by]
        worst = min(unseen, key=lambda attack: cells[attack]["mean"])
        rows[name] = {"cells": cells, "worst": {"attack": worst, **cells[worst]}}
    clean = rows["MADDPG"]["cells"]["clean"]["mean"]
    for row in rows.values():
        row["clean_cost"] = (clean - row["cells"]["clean"]["mean"]) / abs(clean)

    columns = ["clean", *ATTACKS]
    print(f"\n{ENV_ID}, team reward over {args.test_episodes} test episodes (mpe2 scale, higher is better, +- 95% CI)")
    print(f"radius d = 1 for every attack; a random policy scores {random_policy.mean:.1f}.\n")
    print("| model | " + " | ".join(columns) + " | worst unseen | clean cost |")
    print("|---" * (len(columns) + 3) + "|")
    for name, row in rows.items():
        cells = []
        for attack in columns:
            cell = f"{row['cells'][attack]['mean']:.1f} +- {row['cells'][attack]['ci95']:.1f}"
            seen = attack in ATTACKS and name in ATTACKS[attack][1]
            cells.append(cell + (" (trained on)" if seen else ""))
        worst = row["worst"]
        worst_cell = f"{worst['mean']:.1f} +- {worst['ci95']:.1f} ({worst['attack']})"
        print(f"| {name} | " + " | ".join(cells) + f" | {worst_cell} | {100 * row['clean_cost']:+.1f}% |")
    line = verdict(rows)
    print(f"\n{line}")
    summary = {
        "env": ENV_ID,
        "timesteps": args.timesteps,
        "seed": args.seed,
        "settings": {"maddpg": model_settings("maddpg"), "rmarl": model_settings("rmarl")},
        "training_seconds": seconds,
        "random_policy": random_policy.mean,
        "rows": rows,
        "verdict": line,
        "wall_time_s": time.perf_counter() - start,
    }
    (out / "demo.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    print(f"Done in {summary['wall_time_s'] / 60:.1f} min; models, chi*, tables and demo.json under {out}/.")


if __name__ == "__main__":
    main()
