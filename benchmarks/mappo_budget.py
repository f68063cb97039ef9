"""Clean MAPPO at a converged budget, evaluated as the paper reports it, written as JSON.

Closing-note evidence of the MAPPO issue (one core, DummyVecEnv):

    .venv/bin/python benchmarks/mappo_budget.py --env simple_spread_v3 --timesteps 1000000
    .venv/bin/python benchmarks/mappo_budget.py --env simple_speaker_listener_v4 --timesteps 1000000

Discrete mpe2 actions by default (the MAPPO reference plays MPE with discrete actions;
``--continuous`` for Box actions). Reported: the mean team reward of the last 1000 training episodes
(the paper's Table II metric; the stochastic policy that is trained), deterministic and stochastic
test rewards over ``--test-episodes`` episodes, all on the mpe2 scale and the paper's scale, the
paper's clean MAPPO next to them, the wall time, and the learning curve (mean team reward of each
block of ``--curve-block`` training episodes). Results go to
``benchmarks/results/mappo/mappo_<env>_s<seed><tag>.json``, the model to ``logs/mappo_budget/``.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import numpy as np
import torch as th

from sb3_rmarl import MAPPO
from sb3_rmarl.common.evaluation import TeamEvaluation, evaluate_team
from sb3_rmarl.common.reward_scale import PAPER_TEST_REWARDS, has_paper_scale, to_paper_scale
from sb3_rmarl.training.callbacks import EpisodeRecorder
from sb3_rmarl.wrappers import make_marl_env

RESULTS = Path(__file__).parent / "results" / "mappo"


def summary(env_id: str, evaluation: TeamEvaluation) -> dict:
    result = {"mean": evaluation.mean, "std": evaluation.std, "ci95": evaluation.ci95()}
    result["agent_means"] = evaluation.agent_rewards.mean(axis=0).tolist()
    if has_paper_scale(env_id):
        paper = np.asarray(to_paper_scale(env_id, evaluation.team_rewards))
        result.update(paper_mean=float(paper.mean()), paper_ci95=float(1.96 * paper.std(ddof=1) / np.sqrt(len(paper))))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="simple_spread_v3")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timesteps", type=int, default=1_000_000)
    parser.add_argument("--n-envs", type=int, default=16)
    parser.add_argument("--continuous", action="store_true", help="Box actions instead of discrete ones")
    parser.add_argument("--test-episodes", type=int, default=300)
    parser.add_argument("--curve-block", type=int, default=1000, help="training episodes per learning-curve point")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 leaves the other core alone)")
    parser.add_argument("--kwargs", default="{}", help="JSON dict of extra MAPPO constructor arguments")
    parser.add_argument("--tag", default="", help="suffix of the result file name")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    kwargs = json.loads(args.kwargs)
    env = make_marl_env(args.env, n_envs=args.n_envs, seed=args.seed, continuous_actions=args.continuous)
    model = MAPPO("MlpPolicy", env, seed=args.seed, **kwargs)
    recorder = EpisodeRecorder()
    start = time.perf_counter()
    model.learn(args.timesteps, callback=recorder)
    wall_time = time.perf_counter() - start
    name = f"mappo_{args.env}_s{args.seed}{args.tag}"
    Path("logs/mappo_budget").mkdir(parents=True, exist_ok=True)
    model.save(f"logs/mappo_budget/{name}.zip")

    team = np.asarray(recorder.team_rewards)
    block = args.curve_block
    result = {
        "algo": "MAPPO",
        "env": args.env,
        "seed": args.seed,
        "timesteps": args.timesteps,
        "n_envs": args.n_envs,
        "continuous_actions": args.continuous,
        "kwargs": kwargs,
        "init_kwargs": model._init_kwargs,
        "share_parameters": model.policy.share_parameters,
        "wall_time_s": wall_time,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "train_episodes": len(team),
        "train_last1000_mean": float(team[-1000:].mean()),
        "train_last1000_agent_means": np.mean(recorder.agent_rewards[-1000:], axis=0).tolist(),
        "train_curve_block_episodes": block,
        "train_curve": [float(team[i : i + block].mean()) for i in range(0, len(team), block)],
        "train_curve_end_timesteps": [
            recorder.timesteps[min(i + block, len(team)) - 1] for i in range(0, len(team), block)
        ],
        "paper_reference": PAPER_TEST_REWARDS.get(args.env, {}).get("MAPPO"),
    }
    if has_paper_scale(args.env):
        result["train_last1000_paper_mean"] = float(to_paper_scale(args.env, team[-1000:]).mean())
    test_env = make_marl_env(args.env, seed=10_000 + args.seed, continuous_actions=args.continuous)
    for mode, deterministic in (("test_deterministic", True), ("test_stochastic", False)):
        evaluation = evaluate_team(model, test_env, args.test_episodes, deterministic, seed=10_000)
        result[mode] = summary(args.env, evaluation)
    result["test_random_policy"] = summary(args.env, evaluate_team(None, test_env, args.test_episodes, seed=10_000))
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(result, indent=2))
    shown = {key: value for key, value in result.items() if not key.startswith("train_curve")}
    shown["train_curve"] = [round(value, 2) for value in result["train_curve"]]
    print(json.dumps(shown, indent=2))


if __name__ == "__main__":
    main()
