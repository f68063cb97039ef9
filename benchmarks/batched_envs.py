"""Env frames/s of the batched mpe2 envs against ``make_marl_env``'s DummyVecEnv, per paper scenario, in one run.

    .venv/bin/python benchmarks/batched_envs.py [--envs simple_spread_v3 ...] [--n-envs 1 10 100]
        [--frames 20000] [--repeats 3] [--name batched_envs]

A frame is one team step of one env. Both VecEnvs are stepped with the same pre-drawn random actions
(continuous, slightly outside the action bounds so that clipping is exercised), Monitor included, auto-resets
included; no policy runs. Each (scenario, VecEnv, n_envs) cell is timed ``--repeats`` times after a warm-up
and reported as its best time (the least disturbed by other processes) with the median beside it. Env
construction is outside the timings. Writes ``benchmarks/results/<name>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import time

import common  # benchmarks/common.py, next to this script
import numpy as np

from sb3_rmarl.wrappers import BATCHED_SCENARIOS, make_marl_env


def time_env(env_id: str, n_envs: int, batched: bool, frames: int, repeats: int) -> dict[str, float]:
    env = make_marl_env(env_id, n_envs=n_envs, seed=0, batched=batched)
    steps = max(frames // n_envs, 1)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.1, 1.1, size=(min(steps, 1000), n_envs, *env.action_space.shape)).astype(np.float32)
    env.reset()
    for index in range(min(steps, 200)):  # warm-up
        env.step(actions[index % len(actions)])
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for index in range(steps):
            env.step(actions[index % len(actions)])
        times.append(time.perf_counter() - start)
    env.close()
    best, median = min(times), sorted(times)[len(times) // 2]
    return {"frames": steps * n_envs, "best_s": best, "median_s": median, "frames_per_s": steps * n_envs / best}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(BATCHED_SCENARIOS))
    parser.add_argument("--n-envs", nargs="+", type=int, default=[1, 10, 100])
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--name", default="batched_envs")
    common.add_common_options(parser)
    args = parser.parse_args()
    meta = common.setup(args)
    cells = []
    table = [
        "| scenario | n_envs | DummyVecEnv frames/s | batched frames/s | speed-up |",
        "|---|---|---|---|---|",
    ]
    for env_id in args.envs:
        for n_envs in args.n_envs:
            dummy = time_env(env_id, n_envs, False, args.frames, args.repeats)
            batched = time_env(env_id, n_envs, True, args.frames, args.repeats)
            ratio = batched["frames_per_s"] / dummy["frames_per_s"]
            cells.append({"env_id": env_id, "n_envs": n_envs, "dummy": dummy, "batched": batched, "speedup": ratio})
            speeds = f"{dummy['frames_per_s']:,.0f} | {batched['frames_per_s']:,.0f}"
            table.append(f"| {env_id} | {n_envs} | {speeds} | {ratio:.1f}x |")
            print(table[-1], flush=True)
    common.write(args.name, common.finish(meta), {"cells": cells}, table)


if __name__ == "__main__":
    main()
