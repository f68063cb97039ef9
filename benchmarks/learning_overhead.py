"""B1, learning overhead, and frames/s with vectorised envs, at the paper's update ratio, in one run.

    .venv/bin/python benchmarks/learning_overhead.py [--steps 30000] [--learning-starts 5000] [--n-envs 1 2 4]
        [--vec-envs subproc grouped dummy batched] [--workers 2] [--benchmarl] [--name learning_overhead]
        [--threads 1] [--device cpu]

simple_spread (3 agents, continuous actions, 25-step episodes). A frame is one team step of one env.
Every learner does one update of batch 1024 every 100 frames once ``--learning-starts`` frames are
collected (SB3's ``train_freq`` counts vec-env steps: ``train_freq = 100 / n_envs``).

- learning overhead (B1): the wall time of ``learn(steps)`` of MADDPG and of RMARL (20 GDA steps)
  with one env, divided by the wall time of stepping the same env (same wrappers, Monitor included)
  the same number of frames with random actions;
- vectorised envs: MADDPG and random actions with ``n_envs`` envs, as ``SubprocVecEnv`` (one
  process per env), as ``DummyVecEnv`` (stepped in turn in this process; the policy runs once per
  vec-env step for all envs), with ``--vec-envs ... grouped``, as ``GroupedSubprocVecEnv`` (the envs
  split into ``--workers`` processes, each stepping its group as a ``DummyVecEnv``: one pipe round trip
  per worker and vec-env step) and, with ``--vec-envs ... batched``, as ``BatchedMPEVecEnv`` (all envs
  stepped together as NumPy array operations, ``make_marl_env(batched=True)``), frames per second
  (``subproc`` and ``grouped`` only for ``n_envs > 1``; ``grouped`` with ``min(--workers, n_envs)`` workers);
- ``--benchmarl``: BenchMARL's MADDPG on VMAS simple_spread with 10 envs, same budget, run now from its
  own venv (``make benchmarl-venv``; ``benchmarks/peers_benchmarl.py``, whose own results file is left
  as it was), for the issue's target (MADDPG frames/s >= 1.5 x BenchMARL's).

Env construction (and subprocess start-up) is outside the timings. Writes
``benchmarks/results/<name>.json`` and ``.md`` (``--name``, ``learning_overhead`` by default).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from pathlib import Path

import common  # benchmarks/common.py, next to this script
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from sb3_rmarl import MADDPG, RMARL
from sb3_rmarl.wrappers import GroupedSubprocVecEnv, make_marl_env

ROOT = Path(__file__).resolve().parent.parent
BENCHMARL_PYTHON = ROOT / ".venv-benchmarl" / "bin" / "python"
UPDATE_EVERY = 100  # frames per update (the paper's ratio)


VEC_ENVS = {  # None: make_marl_env(batched=True)
    "dummy": DummyVecEnv,
    "subproc": SubprocVecEnv,
    "grouped": GroupedSubprocVecEnv,
    "batched": None,
}
SUBPROCESS_VEC_ENVS = ("subproc", "grouped")  # timed only with several envs
WORKERS = 2  # GroupedSubprocVecEnv worker processes by default (--workers): one per core of these machines


def _env(n_envs: int, vec_env: str, workers: int = WORKERS):
    if vec_env == "batched":
        return make_marl_env("simple_spread_v3", n_envs=n_envs, seed=0, batched=True)
    kwargs = {"n_workers": min(workers, n_envs)} if vec_env == "grouped" else None
    return make_marl_env(
        "simple_spread_v3", n_envs=n_envs, seed=0, vec_env_cls=VEC_ENVS[vec_env], vec_env_kwargs=kwargs
    )


def time_random(steps: int, n_envs: int, vec_env: str, workers: int = WORKERS) -> float:
    """Seconds to step ``steps`` frames with random joint actions (``steps / n_envs`` vec-env steps)."""
    env = _env(n_envs, vec_env, workers)
    env.action_space.seed(0)
    env.reset()
    actions = [np.stack([env.action_space.sample() for _ in range(n_envs)]) for _ in range(steps // n_envs)]
    start = time.perf_counter()
    for action in actions:
        env.step(action)
    seconds = time.perf_counter() - start
    env.close()
    return seconds


def time_learn(
    algo, steps: int, learning_starts: int, n_envs: int, vec_env: str, device: str, workers: int = WORKERS
) -> tuple[float, int, int]:
    """Seconds of ``learn(steps)``, frames collected and updates done."""
    if UPDATE_EVERY % n_envs:
        raise ValueError(f"n_envs must divide {UPDATE_EVERY} to keep one update per {UPDATE_EVERY} frames")
    env = _env(n_envs, vec_env, workers)
    model = algo(
        "MlpPolicy",
        env,
        seed=0,
        learning_starts=learning_starts,
        batch_size=1024,
        train_freq=UPDATE_EVERY // n_envs,
        device=device,
    )
    start = time.perf_counter()
    model.learn(steps)
    seconds = time.perf_counter() - start
    env.close()
    return seconds, model.num_timesteps, model._n_updates


def benchmarl_row(steps: int, learning_starts: int) -> dict | None:
    """BenchMARL MADDPG, 10 VMAS envs, run now; its results file is restored afterwards."""
    if not BENCHMARL_PYTHON.exists():
        print("no .venv-benchmarl (make benchmarl-venv): BenchMARL skipped")
        return None
    results_file = common.RESULTS / "peers_benchmarl.json"
    kept = results_file.read_text() if results_file.exists() else None
    script = Path(__file__).with_name("peers_benchmarl.py")
    command = [str(BENCHMARL_PYTHON), str(script), "--steps", str(steps), "--learning-starts", str(learning_starts)]
    try:
        if subprocess.run([*command, "--n-envs", "10"], stderr=subprocess.DEVNULL).returncode != 0:
            print("peers_benchmarl.py failed: BenchMARL skipped (run it by hand to see why)")
            return None
        row = json.loads(results_file.read_text())["rows"][0]
    finally:
        if kept is not None:
            results_file.write_text(kept)
    return {
        "frames_per_s": row["frames_per_s"],
        "seconds": row["seconds"],
        "frames": row["frames"],
        "notes": row["notes"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=30_000, help="frames per contestant")
    parser.add_argument("--learning-starts", type=int, default=5_000, help="frames before the first update")
    parser.add_argument("--n-envs", type=int, nargs="+", default=[1, 2, 4], help="env counts for MADDPG")
    parser.add_argument(
        "--vec-envs",
        nargs="+",
        choices=sorted(VEC_ENVS),
        default=["subproc", "dummy"],
        help="VecEnv kinds to time (subproc and grouped only for n_envs > 1; RMARL's B1 row with dummy, n_envs 1)",
    )
    parser.add_argument(
        "--workers", type=int, default=WORKERS, help="GroupedSubprocVecEnv worker processes (at most n_envs)"
    )
    parser.add_argument("--benchmarl", action="store_true", help="also run BenchMARL (its own venv)")
    parser.add_argument("--name", default="learning_overhead", help="results file name (e.g. for a smoke run)")
    common.add_common_options(parser)
    args = parser.parse_args()
    if args.workers < 1:
        parser.error(f"--workers must be at least 1, got {args.workers}")
    meta = common.setup(args)
    steps, warm_up = args.steps, args.learning_starts
    rows = []

    def add(contestant: str, n_envs: int, vec_env: str, seconds: float, frames: int, updates: int | None) -> None:
        rows.append(
            {
                "contestant": contestant,
                "n_envs": n_envs,
                "vec_env": vec_env,
                "seconds": seconds,
                "frames": frames,
                "updates": updates,
                "frames_per_s": frames / seconds,
            }
        )

    random_seconds = {}
    for n_envs in args.n_envs:
        for vec_env in [kind for kind in args.vec_envs if n_envs > 1 or kind not in SUBPROCESS_VEC_ENVS]:
            seconds = random_seconds[n_envs, vec_env] = time_random(steps, n_envs, vec_env, args.workers)
            add("random actions", n_envs, vec_env, seconds, steps // n_envs * n_envs, 0)
            maddpg = time_learn(MADDPG, steps, warm_up, n_envs, vec_env, args.device, args.workers)
            add("MADDPG", n_envs, vec_env, *maddpg)
            if n_envs == 1 and vec_env == "dummy":
                rmarl = time_learn(RMARL, steps, warm_up, n_envs, vec_env, args.device)
                add("RMARL (20 GDA steps)", n_envs, vec_env, *rmarl)
    for row in rows:
        random_time = random_seconds[row["n_envs"], row["vec_env"]]
        row["x_random_time"] = row["seconds"] / random_time * (steps / row["frames"])
    benchmarl = benchmarl_row(steps, warm_up) if args.benchmarl else None
    best_maddpg = max(row["frames_per_s"] for row in rows if row["contestant"] == "MADDPG")
    meta = common.finish(meta)
    table = [
        f"simple_spread, 3 agents, {steps} frames per contestant, one update of batch 1024 every {UPDATE_EVERY} "
        f"frames after {warm_up}; vec env: subproc = SubprocVecEnv (one process per env), "
        f"grouped = GroupedSubprocVecEnv (the envs split into min({args.workers}, n_envs) processes, one pipe round "
        "trip per process and step), dummy = DummyVecEnv, "
        "batched = BatchedMPEVecEnv (all envs stepped as NumPy arrays, bit-identical episodes)",
        "",
        "| contestant | n_envs | vec env | frames/s | wall s | updates | time / random-action time (same envs) |",
        "|---|---|---|---|---|---|---|",
    ]
    table += [
        f"| {r['contestant']} | {r['n_envs']} | {r['vec_env']} | {r['frames_per_s']:.0f} | {r['seconds']:.1f} | "
        f"{r['updates']} | {r['x_random_time']:.2f} |"
        for r in rows
    ]
    data: dict = {
        "steps": steps,
        "learning_starts": warm_up,
        "grouped_workers": args.workers,
        "rows": rows,
        "benchmarl": benchmarl,
    }
    if benchmarl is not None:
        data["best_maddpg_over_benchmarl"] = best_maddpg / benchmarl["frames_per_s"]
        table += [
            f"| BenchMARL MADDPG (VMAS) | 10 | VMAS batch | {benchmarl['frames_per_s']:.0f} | "
            f"{benchmarl['seconds']:.1f} | "
            f"{steps // UPDATE_EVERY - warm_up // UPDATE_EVERY} | - |",
            "",
            f"Best MADDPG frames/s / BenchMARL's (this run): {data['best_maddpg_over_benchmarl']:.2f} (target >= 1.5)",
        ]
    common.write(args.name, meta, data, table)


if __name__ == "__main__":
    main()
