"""The main job: a short RMARL training, a MADDPG reference, and their robustness table (a few minutes).

    python -m sb3_rmarl.zoo.demo [--timesteps 40000] [--test-episodes 100] [--seed 0]

On cooperative navigation (``simple_spread_v3``), with the paper's networks, optimiser and radius
d = 1 but a short budget (updates every 20 steps on batches of 256, 10 GDA steps instead of 20), it
trains RMARL and MADDPG, saves and reloads both (pickle-free checkpoints), saves RMARL's adversary
chi*, and tests both models clean, under the paper's truncated-normal noise, under chi* and under
PGD on the victim's own critic. The table is printed on the mpe2 scale and on the paper's scale and
saved under ``logs/demo/``. The paper-budget numbers are in docs/results/.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from sb3_rmarl import MADDPG, RMARL
from sb3_rmarl.common.evaluation import evaluate_team
from sb3_rmarl.robustness import evaluate_robustness
from sb3_rmarl.wrappers import make_marl_env

ENV_ID = "simple_spread_v3"
SHORT_BUDGET = {"learning_starts": 4_000, "batch_size": 256, "train_freq": 20}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=40_000)
    parser.add_argument("--test-episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="logs/demo")
    args = parser.parse_args()
    torch.set_num_threads(1)  # small per-agent networks: intra-op threads cost more than they give
    out = Path(args.out)

    models = {}
    for algo, extra in ((RMARL, {"perturbation_radius": 1.0, "gda_steps": 10}), (MADDPG, {})):
        model = algo("MlpPolicy", make_marl_env(ENV_ID, seed=args.seed), seed=args.seed, **SHORT_BUDGET, **extra)
        print(f"Training {algo.__name__} on {ENV_ID} for {args.timesteps} steps ...", flush=True)
        start = time.perf_counter()
        model.learn(args.timesteps)
        print(f"  done in {time.perf_counter() - start:.0f} s", flush=True)
        model.save(out / f"{algo.__name__.lower()}.zip")
        models[algo.__name__] = algo.load(out / f"{algo.__name__.lower()}.zip")
    models["RMARL"].save_adversary(out / "chi_star.zip")

    attacks = {
        "clean": None,
        "truncated normal (std 0.5, d=1)": {"name": "truncated_normal", "std": 0.5, "radius": 1.0},
        "RMARL's chi* (d=1)": {"name": "learned_adversary", "path": str(out / "chi_star.zip")},
        "PGD on own critic (d=1)": {"name": "pgd", "objective": "critic", "radius": 1.0},
    }
    random_policy = evaluate_team(None, make_marl_env(ENV_ID), args.test_episodes, seed=10_000)
    print(f"\nTest over {args.test_episodes} episodes, deterministic actions (team reward, higher is better);")
    print(f"a random policy scores {random_policy.mean:.2f} (mpe2 scale).\n")
    for name, model in models.items():
        report = evaluate_robustness(model, ENV_ID, attacks, n_episodes=args.test_episodes, seed=10_000)
        report.model = f"{name}, {args.timesteps} steps"
        report.save(out / f"robustness_{name.lower()}")
        print(report.to_markdown(), flush=True)
    print(f"Saved models, chi* and tables under {out}/.")


if __name__ == "__main__":
    main()
