"""B4, the paper-scale run: one RMARL run of 250k steps on simple_spread, wall time and peak memory.

    timeout 3600 .venv/bin/python benchmarks/paper_scale_rmarl.py [--steps 250000] [--n-envs 1]
        [--vec-env dummy|subproc|batched] [--gda-backend auto] [--threads 1] [--device cpu]

The paper's Table I settings (the RMARL defaults: 20 simultaneous GDA steps, one update of batch 1024
every 100 frames once 1024 x 25 frames are collected, d = 1), so 2,475 updates in 250k frames. With
``--n-envs k > 1``, ``train_freq = 100 / k`` keeps one update per 100 frames; the envs are a ``DummyVecEnv``
(default for one env), ``SubprocVecEnv`` (default for several, one process per env) or, with ``--vec-env
batched``, one ``BatchedMPEVecEnv`` (all envs stepped as NumPy arrays, bit-identical episodes).
Reported: the wall time of ``learn`` (environment included), the part of it
spent in ``train``, peak resident memory of this process (and of its env subprocesses), and the mean
team reward of the last 100 training episodes (a sanity check, not a result). Writes
``benchmarks/results/<--name>.json`` and ``.md`` (``paper_scale_rmarl`` by default).
"""

from __future__ import annotations

import argparse
import resource
import time

import common  # benchmarks/common.py, next to this script
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from sb3_rmarl import RMARL
from sb3_rmarl.wrappers import make_marl_env

UPDATE_EVERY = 100


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=250_000)
    parser.add_argument("--n-envs", type=int, default=1)
    parser.add_argument("--vec-env", choices=["dummy", "subproc", "batched"], default=None)
    parser.add_argument("--gda-backend", default="auto", choices=["auto", "fused", "autograd"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--name", default="paper_scale_rmarl", help="results file name under benchmarks/results/")
    common.add_common_options(parser)
    args = parser.parse_args()
    if UPDATE_EVERY % args.n_envs:
        parser.error(f"--n-envs must divide {UPDATE_EVERY}")
    meta = common.setup(args)
    vec_env = args.vec_env or ("dummy" if args.n_envs == 1 else "subproc")
    if vec_env == "batched":
        env = make_marl_env("simple_spread_v3", n_envs=args.n_envs, seed=args.seed, batched=True)
    else:
        vec_env_cls = DummyVecEnv if vec_env == "dummy" else SubprocVecEnv
        env = make_marl_env("simple_spread_v3", n_envs=args.n_envs, seed=args.seed, vec_env_cls=vec_env_cls)
    model = RMARL(
        "MlpPolicy",
        env,
        seed=args.seed,
        train_freq=UPDATE_EVERY // args.n_envs,
        gda_backend=args.gda_backend,
        device=args.device,
    )
    train_seconds = 0.0
    train = model.train

    def timed_train(*train_args, **train_kwargs):
        nonlocal train_seconds
        start = time.perf_counter()
        try:
            return train(*train_args, **train_kwargs)
        finally:
            train_seconds += time.perf_counter() - start

    model.train = timed_train
    start = time.perf_counter()
    model.learn(args.steps)
    wall = time.perf_counter() - start
    env.close()
    episode_rewards = [info["r"] for info in model.ep_info_buffer]
    result = {
        "steps": model.num_timesteps,
        "updates": model._n_updates,
        "n_envs": args.n_envs,
        "vec_env": vec_env,
        "gda_backend": args.gda_backend,
        "wall_s": wall,
        "train_s": train_seconds,
        "collection_and_rest_s": wall - train_seconds,
        "frames_per_s": model.num_timesteps / wall,
        # ru_maxrss is in KiB on Linux
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "peak_rss_children_mib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024,
        "mean_reward_last_100_episodes": float(np.mean(episode_rewards)) if episode_rewards else None,
        "target_s": 360,
    }
    meta = common.finish(meta)
    verdict = "n/a (not 250k steps)" if args.steps != 250_000 else ("met" if wall < 360 else "not met")
    verdict = f"< 360 s: {verdict}"
    table = [
        f"One RMARL run (20 simultaneous GDA steps, Table I settings) on simple_spread, {result['steps']} frames, "
        f"{result['updates']} updates, n_envs {args.n_envs} ({vec_env}), GDA backend {args.gda_backend}",
        "",
        "| wall s | of which train s | collection + rest s | frames/s | peak RSS MiB (largest child process) | "
        "mean reward, last 100 episodes | target |",
        "|---|---|---|---|---|---|---|",
        f"| {wall:.0f} | {train_seconds:.0f} | {wall - train_seconds:.0f} | {result['frames_per_s']:.0f} | "
        f"{result['peak_rss_mib']:.0f} ({result['peak_rss_children_mib']:.0f}) | "
        f"{result['mean_reward_last_100_episodes']:.1f} | {verdict} |",
    ]
    common.write(args.name, meta, result, table)


if __name__ == "__main__":
    main()
