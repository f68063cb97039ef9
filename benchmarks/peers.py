"""Frames per second of this project's MADDPG and RMARL next to their peers, at one budget, in one run.

    timeout 3600 .venv/bin/python benchmarks/peers.py [--steps 30000] [--learning-starts 5000] [--no-benchmarl]
    make benchmarl-venv   # optional, once: adds BenchMARL's MADDPG (benchmarks/peers_benchmarl.py)

A frame is one team step of simple_spread (3 agents, continuous actions, 25-step episodes); frames/s
is frames over the wall time of ``learn`` (collection AND training). Every learner does one update of
batch 1024 every 100 frames once ``--learning-starts`` frames are collected (250 updates at the defaults):

- (a) MADDPG and (b) RMARL (20 GDA steps) of this project on the joint mpe2 env;
- (c) SB3 TD3 with SuperSuit parameter sharing, as SB3 users do today: each agent is one env of the vec
  env, so one vec-env step is one frame (3 transitions). SB3's ``train_freq`` counts vec-env steps, so
  ``train_freq=100`` is one update per 100 frames; ``learning_starts`` and ``total_timesteps`` count
  transitions, so they are multiplied by 3. A batch holds 1024 agent transitions (MADDPG: 1024 joint
  ones). Run with hidden layers (64, 64), as MADDPG, and with SB3's default (400, 300);
- (d) random actions on the joint env (the floor);
- BenchMARL's MADDPG on VMAS simple_spread, run here by ``.venv-benchmarl/bin/python
  benchmarks/peers_benchmarl.py`` when that venv exists (VMAS is another implementation of the scenario).

Read the ratios to (a): they come from this one run on one machine (absolute numbers depend on its load).
Writes ``benchmarks/results/peers.json`` and ``peers.md``.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import mpe2
import numpy as np
import stable_baselines3
import supersuit as ss
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.utils import set_random_seed

from sb3_rmarl import MADDPG, RMARL
from sb3_rmarl.wrappers import make_marl_env
from sb3_rmarl.wrappers.mpe import scenario_module

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
BENCHMARL_PYTHON = ROOT / ".venv-benchmarl" / "bin" / "python"


def row(contestant: str, frames: int, seconds: float, updates: int | None, notes: str) -> dict:
    return {
        "contestant": contestant,
        "frames_per_s": frames / seconds,
        "seconds": seconds,
        "frames": frames,
        "updates": updates,
        "notes": notes,
    }


def run_project(algo, steps: int, learning_starts: int, label: str, notes: str) -> dict:
    """Time ``learn(steps)`` of one of this project's algorithms on the joint env.

    :param algo: :class:`MADDPG` or :class:`RMARL`.
    :param steps: frames to collect.
    :param learning_starts: frames collected before the first update.
    :param label: the table's name of the contestant.
    :param notes: the table's notes.
    :return: the table row.
    """
    env = make_marl_env("simple_spread_v3", seed=0)
    model = algo("MlpPolicy", env, seed=0, learning_starts=learning_starts, batch_size=1024, train_freq=100)
    start = time.perf_counter()
    model.learn(steps)
    return row(label, model.num_timesteps, time.perf_counter() - start, model._n_updates, notes)


def supersuit_vec_env():
    """simple_spread as SB3 users share parameters: one vec-env entry per agent (SuperSuit).

    :return: the SB3 VecEnv and its number of agents.
    """
    env = scenario_module("simple_spread_v3").parallel_env(continuous_actions=True)
    env = ss.pad_action_space_v0(ss.pad_observations_v0(env))  # no-ops here: all agents alike
    venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 1, num_cpus=0, base_class="stable_baselines3")
    return venv, venv.num_envs


def run_td3(steps: int, learning_starts: int, net_arch: list[int] | None, label: str) -> dict:
    """Time SB3 TD3 with parameter sharing for ``steps`` frames (``steps * n_agents`` transitions).

    :param steps: frames (team steps) to collect.
    :param learning_starts: frames collected before the first update.
    :param net_arch: hidden layers of actor and critic; ``None`` for SB3's default.
    :param label: the table's name of the contestant.
    :return: the table row.
    """
    venv, n_agents = supersuit_vec_env()
    # SuperSuit's ConcatVecEnv has no ``seed`` (TD3(seed=...) raises): seed by hand instead
    set_random_seed(0)
    venv.action_space.seed(0)
    venv.venv.reset(seed=0)
    n_actions = venv.action_space.shape[0]
    model = TD3(
        "MlpPolicy",
        venv,
        batch_size=1024,
        train_freq=(100, "step"),  # vec-env steps: one update per 100 frames
        gradient_steps=1,
        learning_starts=learning_starts * n_agents,  # transitions
        action_noise=NormalActionNoise(np.zeros(n_actions), 0.1 * np.ones(n_actions)),
        policy_kwargs=None if net_arch is None else {"net_arch": net_arch},
    )
    start = time.perf_counter()
    model.learn(steps * n_agents)
    arch = net_arch or "SB3 default (400, 300)"
    notes = f"parameter sharing (SuperSuit), hidden {arch}, batch of 1024 agent transitions, policy_delay 2"
    return row(label, model.num_timesteps // n_agents, time.perf_counter() - start, model._n_updates, notes)


def run_random(steps: int) -> dict:
    """Time ``steps`` random joint actions on the project's joint env (Monitor included): the floor.

    :param steps: frames to step.
    :return: the table row.
    """
    env = make_marl_env("simple_spread_v3", seed=0)
    env.action_space.seed(0)
    env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        env.step(np.stack([env.action_space.sample()]))
    return row("(d) random actions, joint mpe2 env", steps, time.perf_counter() - start, 0, "env + Monitor only")


def benchmarl_rows(steps: int, learning_starts: int) -> list[dict]:
    """BenchMARL's rows: run ``peers_benchmarl.py`` now if its venv exists, else none.

    :param steps: frames to collect.
    :param learning_starts: frames collected before the first update.
    :return: its rows (empty without ``.venv-benchmarl`` or if it failed).
    """
    if not BENCHMARL_PYTHON.exists():
        print("no .venv-benchmarl (make benchmarl-venv): BenchMARL skipped")
        return []
    script = Path(__file__).with_name("peers_benchmarl.py")
    command = [str(BENCHMARL_PYTHON), str(script), "--steps", str(steps), "--learning-starts", str(learning_starts)]
    if subprocess.run(command, stderr=subprocess.DEVNULL).returncode != 0:
        print("peers_benchmarl.py failed: BenchMARL skipped (run it by hand to see why)")
        return []
    return json.loads((RESULTS / "peers_benchmarl.json").read_text())["rows"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=30_000, help="frames (team steps) per contestant")
    parser.add_argument("--learning-starts", type=int, default=5_000, help="frames before the first update")
    parser.add_argument("--no-benchmarl", action="store_true", help="leave BenchMARL out")
    args = parser.parse_args()
    th.set_num_threads(1)
    steps, warm_up = args.steps, args.learning_starts
    rows = [
        run_project(MADDPG, steps, warm_up, "(a) sb3-rmarl MADDPG", "per-agent nets (64, 64), batched"),
        run_project(RMARL, steps, warm_up, "(b) sb3-rmarl RMARL", "20 GDA steps per update (simultaneous)"),
        run_td3(steps, warm_up, [64, 64], "(c) SB3 TD3 + SuperSuit sharing"),
        run_td3(steps, warm_up, None, "(c') SB3 TD3 + SuperSuit sharing, default net"),
        run_random(steps),
    ]
    if not args.no_benchmarl:
        rows += benchmarl_rows(steps, warm_up)
    for entry in rows:
        entry["ratio_to_maddpg"] = entry["frames_per_s"] / rows[0]["frames_per_s"]
    meta = {
        "steps": steps,
        "learning_starts": warm_up,
        "threads": 1,
        "python": sys.version.split()[0],
        "torch": th.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "supersuit": ss.__version__ if hasattr(ss, "__version__") else "?",
        "mpe2": getattr(mpe2, "__version__", "?"),
        "machine": platform.processor() or platform.machine(),
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "peers.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    lines = [
        f"simple_spread, 3 agents, {steps} frames (team steps) each, one update of batch 1024 every 100 frames "
        f"after {warm_up}; 1 torch thread; one run on one machine",
        "",
        "| contestant | frames/s | x MADDPG | updates | s | notes |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['contestant']} | {r['frames_per_s']:.0f} | {r['ratio_to_maddpg']:.2f} | {r['updates']} | "
        f"{r['seconds']:.1f} | {r['notes']} |"
        for r in rows
    ]
    (RESULTS / "peers.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
