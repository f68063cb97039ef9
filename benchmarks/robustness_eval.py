"""The robustness table of trained models: clean, paper noise, chi*, PGD, and a learned attacker.

    .venv/bin/python benchmarks/robustness_eval.py --env simple_spread_v3 \\
        --model maddpg=logs/paper_budget/maddpg_simple_spread_v3_s0.zip \\
        --model rmarl=logs/paper_budget/rmarl_simple_spread_v3_s0.zip \\
        --chi logs/paper_budget/rmarl_simple_spread_v3_s0_chi.zip --episodes 300 --attacker-steps 50000

Per model: clean; the paper's truncated normal (std 0.5 in [-1, 1], d = 1); the given chi*; PGD
(10 steps, d = 1) on the victim's critic and on its action distribution; and an ATLA-style attacker
trained against that frozen victim for ``--attacker-steps`` (0 skips it). Deterministic actions and
the same env seeds everywhere. Writes ``benchmarks/results/robustness/<name>_<env>.{md,json,csv}``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch as th

import sb3_rmarl
from sb3_rmarl.robustness import evaluate_robustness
from sb3_rmarl.training import train_learned_attacker

RESULTS = Path(__file__).parent / "results" / "robustness"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="simple_spread_v3")
    parser.add_argument("--model", action="append", required=True, help="algo=path of a saved model")
    parser.add_argument("--chi", help="a saved chi* (RMARL.save_adversary)")
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--attacker-steps", type=int, default=50_000)
    parser.add_argument("--radius", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=20_000)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    algorithms = {algo.__name__.lower(): algo for algo in sb3_rmarl.ALGORITHMS}
    d = args.radius
    for spec in args.model:
        algo_name, path = spec.split("=", 1)
        model = algorithms[algo_name].load(path)
        attacks = {
            "clean": None,
            f"truncated normal (std 0.5, d={d:g})": {"name": "truncated_normal", "std": 0.5, "radius": d},
        }
        if args.chi:
            attacks[f"chi* ({Path(args.chi).stem})"] = {"name": "learned_adversary", "path": args.chi}
        if hasattr(model.policy, "q_values"):  # MAPPO's value function takes no action: no critic attack
            attacks[f"PGD critic (10 steps, d={d:g})"] = {"name": "pgd", "objective": "critic", "radius": d}
        attacks[f"PGD action (10 steps, d={d:g})"] = {"name": "pgd", "objective": "action", "radius": d}
        if args.attacker_steps > 0:
            start = time.perf_counter()
            attacker = train_learned_attacker(model, args.env, radius=d, total_timesteps=args.attacker_steps, seed=0)
            label = f"learned attacker ({args.attacker_steps} steps, {time.perf_counter() - start:.0f} s)"
            attacks[label] = attacker
        report = evaluate_robustness(model, args.env, attacks, n_episodes=args.episodes, seed=args.seed)
        report.model = f"{type(model).__name__} ({Path(path).stem})"
        report.save(RESULTS / f"{Path(path).stem}")
        print(report.to_markdown(), flush=True)


if __name__ == "__main__":
    main()
