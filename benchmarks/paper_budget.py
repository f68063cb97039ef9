"""One training run at the paper's budget, evaluated as the paper reports it, written as JSON.

Reproduces the closing-note evidence of the foundation and RMARL issues:

    .venv/bin/python benchmarks/paper_budget.py --algo maddpg --env simple_spread_v3 --seed 0
    .venv/bin/python benchmarks/paper_budget.py --algo maddpg --env simple_speaker_listener_v4
    .venv/bin/python benchmarks/paper_budget.py --algo maddpg --env simple_push_v3

Defaults are the paper's Table I (10k episodes = 250k steps, one update of batch 1024 every 100
steps). Reported: mean team reward of the last 1000 training episodes (the paper's Table II metric)
and test rewards (``--test-episodes``: deterministic and stochastic actions, and deterministic under the
paper's truncated-normal noise, std 0.5 in [-1, 1] times d = 1), on the mpe2 scale and
on the paper's scale, the wall time, and per-agent returns (keep-away's sum hides who wins).
Results go to ``benchmarks/results/paper_budget/<algo>_<env>_s<seed>.json``, the model to ``logs/``.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import numpy as np
import torch as th

from sb3_rmarl.common.evaluation import TeamEvaluation, evaluate_team
from sb3_rmarl.common.reward_scale import PAPER_TEST_REWARDS, has_paper_scale, to_paper_scale
from sb3_rmarl.perturbations import TruncatedNormal
from sb3_rmarl.training.callbacks import EpisodeRecorder
from sb3_rmarl.wrappers import PerturbedObservation, get_agent_layout, make_marl_env

RESULTS = Path(__file__).parent / "results" / "paper_budget"


def algorithm_class(name: str):
    import sb3_rmarl

    classes = {algo.__name__.lower(): algo for algo in sb3_rmarl.ALGORITHMS}
    if name not in classes:
        raise SystemExit(f"unknown --algo {name!r}; valid: {sorted(classes)}")
    return classes[name]


def summary(env_id: str, evaluation: TeamEvaluation) -> dict:
    result = {
        "mean": evaluation.mean,
        "std": evaluation.std,
        "ci95": evaluation.ci95(),
        "agent_means": evaluation.agent_rewards.mean(axis=0).tolist(),
    }
    if has_paper_scale(env_id):
        paper = to_paper_scale(env_id, evaluation.team_rewards)
        result.update(paper_mean=float(paper.mean()), paper_std=float(paper.std()))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", default="maddpg")
    parser.add_argument("--env", default="simple_spread_v3")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timesteps", type=int, default=250_000)
    parser.add_argument("--test-episodes", type=int, default=300)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 lets two runs share 2 cores)")
    parser.add_argument("--kwargs", default="{}", help="JSON dict of extra constructor arguments")
    parser.add_argument("--tag", default="", help="suffix of the result file name")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    algo = algorithm_class(args.algo)
    env = make_marl_env(args.env, seed=args.seed)
    model = algo("MlpPolicy", env, seed=args.seed, **json.loads(args.kwargs))
    recorder = EpisodeRecorder()
    start = time.perf_counter()
    model.learn(args.timesteps, callback=recorder)
    wall_time = time.perf_counter() - start
    name = f"{args.algo}_{args.env}_s{args.seed}{args.tag}"
    Path("logs/paper_budget").mkdir(parents=True, exist_ok=True)
    model.save(f"logs/paper_budget/{name}.zip")
    if hasattr(model, "save_adversary"):  # RMARL: keep chi* for the baselines' "w/ chi*" evaluations
        model.save_adversary(f"logs/paper_budget/{name}_chi.zip")

    train_last = np.asarray(recorder.team_rewards[-1000:])
    result = {
        "algo": type(model).__name__,
        "env": args.env,
        "seed": args.seed,
        "timesteps": args.timesteps,
        "kwargs": json.loads(args.kwargs),
        "wall_time_s": wall_time,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "train_episodes": len(recorder.team_rewards),
        "train_last1000_mean": float(train_last.mean()),
        "train_last1000_agent_means": np.mean(recorder.agent_rewards[-1000:], axis=0).tolist(),
        # learning curve: mean of each block of 100 training episodes
        "train_curve_100ep": [
            float(np.mean(recorder.team_rewards[i : i + 100])) for i in range(0, len(recorder.team_rewards), 100)
        ],
        "paper_reference": PAPER_TEST_REWARDS.get(args.env, {}),
    }
    if has_paper_scale(args.env):
        result["train_last1000_paper_mean"] = float(to_paper_scale(args.env, train_last).mean())
    test_env = make_marl_env(args.env, seed=10_000 + args.seed)
    for mode, deterministic in (("test_deterministic", True), ("test_stochastic", False)):
        result[mode] = summary(args.env, evaluate_team(model, test_env, args.test_episodes, deterministic, seed=10_000))
    noise = TruncatedNormal(get_agent_layout(test_env), std=0.5, low=-1.0, high=1.0, radius=1.0)
    noisy_env = PerturbedObservation(make_marl_env(args.env, seed=10_000 + args.seed), noise, seed=args.seed)
    result["test_truncated_normal_deterministic"] = summary(
        args.env, evaluate_team(model, noisy_env, args.test_episodes, True, seed=10_000)
    )
    result["test_random_policy"] = summary(args.env, evaluate_team(None, test_env, args.test_episodes, seed=10_000))
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(result, indent=2))
    print(json.dumps({k: v for k, v in result.items() if k != "train_curve_100ep"}, indent=2))


if __name__ == "__main__":
    main()
