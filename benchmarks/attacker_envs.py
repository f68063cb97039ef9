"""Learned attackers collected in one env against attackers collected in several (batched) envs: time and strength.

    .venv/bin/python benchmarks/attacker_envs.py --models RUN/model.zip ... [--algo maddpg]
        [--env simple_spread_v3] [--radius 0.5] [--steps 50000] [--n-envs 1 10] [--test-episodes 500]
        [--name attacker_envs]

For each trained victim (``--models``, e.g. the seeds of a robustness grid's MADDPG runs), a learned attacker is
trained for each ``--n-envs`` (``1``: one mpe2 env, as the first robustness matrices trained them; more: that many
envs side by side, batched where the scenario has a batched env), with the same seed, the same number of steps and
the same number of gradient steps per transition (``train_learned_attacker``'s schedule). Each training is timed,
then the victim is tested clean and under each attacker on the same seeded test episodes (played in 100 envs).
Reported: seconds per attacker, the victim's reward under each attacker (mean over victims, 95% CI over victims)
and the paired difference against the one-env attacker (negative: the attacker with more envs is stronger).
Writes ``benchmarks/results/<name>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import common  # benchmarks/common.py, next to this script
import numpy as np

from sb3_rmarl.robustness import evaluate_robustness
from sb3_rmarl.training import train_learned_attacker
from sb3_rmarl.wrappers import BATCHED_SCENARIOS
from sb3_rmarl.zoo.config import algorithm_class
from sb3_rmarl.zoo.paper_report import ci95_over_seeds

TEST_ENVS = 100


def _over_victims(values: list[float]) -> str:
    ci = ci95_over_seeds(values)
    return f"{float(np.mean(values)):.2f}" + ("" if ci is None else f" +- {ci:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", nargs="+", required=True, help="model.zip files of trained victims")
    parser.add_argument("--algo", default="maddpg")
    parser.add_argument("--env", default="simple_spread_v3")
    parser.add_argument("--radius", type=float, default=0.5)
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--n-envs", nargs="+", type=int, default=[1, 10])
    parser.add_argument("--test-episodes", type=int, default=500)
    parser.add_argument("--name", default="attacker_envs")
    common.add_common_options(parser)
    args = parser.parse_args()
    if args.n_envs[0] != 1:
        raise ValueError(f"--n-envs must start with 1 (the reference the others are compared with), got {args.n_envs}")
    meta = common.setup(args)
    batched = args.env in BATCHED_SCENARIOS
    victims = []
    for index, path in enumerate(args.models):
        model = algorithm_class(args.algo).load(path)
        attackers, seconds = {}, {}
        for n_envs in args.n_envs:
            start = time.perf_counter()
            attackers[f"learned_{n_envs}"] = train_learned_attacker(
                model,
                args.env,
                args.radius,
                args.steps,
                seed=30_000 + index,
                n_envs=n_envs,
                batched=batched and n_envs > 1,
            )
            seconds[n_envs] = time.perf_counter() - start
            print(f"{path}: attacker with {n_envs} env(s) in {seconds[n_envs]:.0f} s", flush=True)
        report = evaluate_robustness(
            model,
            args.env,
            {"clean": None, **attackers},
            args.test_episodes,
            seed=20_000 + index,
            n_envs=min(TEST_ENVS, args.test_episodes),
            batched=batched,
        )
        rewards = {result.attack: result.mean for result in report.results}
        victims.append({"model": str(Path(path)), "seconds": seconds, "rewards": rewards})
        print(f"{path}: {rewards}", flush=True)
    reference = [victim["rewards"]["learned_1"] for victim in victims]
    table = [
        f"{args.env}, d = {args.radius:g}, {args.steps} attacker steps, {len(victims)} {args.algo} victims; "
        f"clean reward {_over_victims([victim['rewards']['clean'] for victim in victims])}.",
        "",
        "| envs collecting | seconds per attacker | victim's reward under the attacker | minus one env's (paired) |",
        "|---|---|---|---|",
    ]
    for n_envs in args.n_envs:
        under = [victim["rewards"][f"learned_{n_envs}"] for victim in victims]
        paired = [value - base for value, base in zip(under, reference)]
        difference = "-" if n_envs == 1 else _over_victims(paired)
        time_cell = f"{float(np.mean([victim['seconds'][n_envs] for victim in victims])):.0f}"
        envs = f"{n_envs}{' (batched)' if batched and n_envs > 1 else ''}"
        table.append(f"| {envs} | {time_cell} | {_over_victims(under)} | {difference} |")
    print("\n".join(table))
    common.write(args.name, common.finish(meta), {"settings": vars(args), "victims": victims}, table)


if __name__ == "__main__":
    main()
