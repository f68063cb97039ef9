"""Profile of the hot paths: where the time of a training run and of one RMARL update goes.

    .venv/bin/python benchmarks/profile_hot_path.py [--steps 15000] [--learning-starts 5000] [--updates 10]
        [--threads 1] [--device cpu]

1. A training run (``learn``) of MADDPG and of RMARL on simple_spread at the paper's update ratio (one
   update of batch 1024 every 100 frames), its wall time split by timing the pieces of SB3's loop in
   place: the vec env's ``step`` (mpe2, the joint-env wrapper, Monitor), ``_sample_action`` (the
   policy on the current observation, numpy <-> torch), ``_store_transition`` (replay buffer),
   ``train`` (the updates); the rest is SB3's loop (callbacks, logging, bookkeeping).
2. ``torch.profiler`` over ``--updates`` RMARL ``train`` calls (batch 1024, 20 GDA steps) per GDA
   backend: self CPU time per operator category (matrix products, elementwise, reductions, the Adam
   step, the rest) and the top operators.
3. The env step's layers, interleaved on random actions: mpe2's own ``parallel_env``, the project's
   joint-env wrapper around it (SuperSuit padding, action checks), and the VecEnv with Monitor.

Writes ``benchmarks/results/profile.json`` and ``profile.md``.
"""

from __future__ import annotations

import argparse
import functools
import time

import common  # benchmarks/common.py, next to this script
import numpy as np
from torch.profiler import ProfilerActivity, profile

from sb3_rmarl import MADDPG, RMARL
from sb3_rmarl.wrappers import make_marl_env

GEMM_OPS = {"aten::bmm", "aten::baddbmm", "aten::mm", "aten::addmm", "aten::matmul", "aten::linear"}
REDUCTION_OPS = {"aten::sum", "aten::mean", "aten::amax", "aten::max", "aten::argmax", "aten::linalg_vector_norm"}
BOOKKEEPING_OPS = {
    "aten::empty",
    "aten::empty_strided",
    "aten::as_strided",
    "aten::view",
    "aten::transpose",
    "aten::expand",
    "aten::to",
    "aten::_to_copy",
    "aten::select",
    "aten::slice",
    "aten::reshape",
    "aten::unsqueeze",
    "aten::squeeze",
    "aten::detach",
    "aten::t",
    "aten::permute",
    "aten::resize_",
}


def category(name: str) -> str:
    if name in GEMM_OPS:
        return "matrix products (bmm, baddbmm, mm)"
    if name.startswith("Optimizer.") or name.startswith("aten::_foreach") or name in {"aten::lerp_", "aten::addcdiv_"}:
        return "Adam (step and foreach kernels)"
    if name in REDUCTION_OPS:
        return "reductions (sums, means, maxima)"
    if name in BOOKKEEPING_OPS:
        return "views, casts, allocations"
    if name.startswith("aten::"):
        return "elementwise and other kernels"
    return "autograd engine and Python-side records"


def timed_learn(algo, steps: int, learning_starts: int, device: str) -> dict[str, float]:
    """Seconds of a ``learn`` run, split into the timed pieces of SB3's loop (and the rest)."""
    model = algo(
        "MlpPolicy",
        make_marl_env("simple_spread_v3", seed=0),
        seed=0,
        learning_starts=learning_starts,
        batch_size=1024,
        train_freq=100,
        device=device,
    )
    spent: dict[str, float] = {}

    def timed(owner, attribute: str, label: str) -> None:
        function = getattr(owner, attribute)

        @functools.wraps(function)
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                spent[label] = spent.get(label, 0.0) + time.perf_counter() - start

        setattr(owner, attribute, wrapper)

    timed(model.env, "step", "env step (mpe2 + joint-env wrapper + Monitor)")
    timed(model, "_sample_action", "policy on the current observation (_sample_action)")
    timed(model, "_store_transition", "replay buffer (_store_transition)")
    timed(model, "train", "updates (train)")
    start = time.perf_counter()
    model.learn(steps)
    total = time.perf_counter() - start
    spent["SB3 loop, callbacks, logging (the rest)"] = total - sum(spent.values())
    spent["total"] = total
    return spent


def env_layers(steps: int = 3_000) -> dict[str, float]:
    """Median microseconds of one step of each layer of the env stack (random continuous actions)."""
    from sb3_rmarl.wrappers.mpe import make_joint_env, scenario_module

    parallel = scenario_module("simple_spread_v3").parallel_env(continuous_actions=True)
    parallel.reset(seed=0)
    joint = make_joint_env("simple_spread_v3")
    joint.reset(seed=0)
    vec_env = make_marl_env("simple_spread_v3", seed=0)
    vec_env.reset()
    actions = np.random.default_rng(0).random((steps, 1, len(parallel.possible_agents), 5)).astype(np.float32)
    times: dict[str, list[float]] = {"mpe2 parallel_env": [], "joint env (padding, checks)": [], "VecEnv + Monitor": []}
    for action in actions:
        start = time.perf_counter()
        _, _, terminations, truncations, _ = parallel.step(dict(zip(parallel.possible_agents, action[0])))
        if any(terminations.values()) or any(truncations.values()):
            parallel.reset()
        times["mpe2 parallel_env"].append(time.perf_counter() - start)
        start = time.perf_counter()
        _, _, terminated, truncated, _ = joint.step(action[0])
        if terminated or truncated:
            joint.reset()
        times["joint env (padding, checks)"].append(time.perf_counter() - start)
        start = time.perf_counter()
        vec_env.step(action)  # resets by itself
        times["VecEnv + Monitor"].append(time.perf_counter() - start)
    return {name: 1e6 * float(np.median(samples)) for name, samples in times.items()}


def profile_updates(backend: str, updates: int, device: str) -> dict:
    """Self CPU time by operator and by category over ``updates`` RMARL train calls."""
    filler = MADDPG("MlpPolicy", make_marl_env("simple_spread_v3", seed=0), seed=0, learning_starts=10**9)
    filler.learn(3_000)
    model = RMARL("MlpPolicy", make_marl_env("simple_spread_v3", seed=0), seed=0, gda_backend=backend, device=device)
    model.replay_buffer = filler.replay_buffer
    model.train(1, 1024)  # warm-up
    start = time.perf_counter()
    with profile(activities=[ProfilerActivity.CPU]) as profiler:
        for _ in range(updates):
            model.train(1, 1024)
    wall = time.perf_counter() - start
    events = profiler.key_averages()
    by_op = {event.key: (event.self_cpu_time_total / 1e3, event.count) for event in events}
    total = sum(ms for ms, _ in by_op.values())
    by_category: dict[str, float] = {}
    for name, (ms, _) in by_op.items():
        by_category[category(name)] = by_category.get(category(name), 0.0) + ms
    top = sorted(by_op.items(), key=lambda item: -item[1][0])[:12]
    return {
        "updates": updates,
        "wall_ms_per_update_profiled": 1e3 * wall / updates,
        "self_cpu_ms_per_update": total / updates,
        "categories_ms_per_update": {name: ms / updates for name, ms in by_category.items()},
        "top_ops": [
            {"op": name, "ms_per_update": ms / updates, "calls_per_update": n / updates} for name, (ms, n) in top
        ],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=15_000, help="frames of each profiled learn run")
    parser.add_argument("--learning-starts", type=int, default=5_000)
    parser.add_argument("--updates", type=int, default=10, help="profiled RMARL train calls per backend")
    common.add_common_options(parser)
    args = parser.parse_args()
    meta = common.setup(args)
    runs = {
        name: timed_learn(algo, args.steps, args.learning_starts, args.device)
        for name, algo in (("MADDPG", MADDPG), ("RMARL", RMARL))
    }
    updates = {backend: profile_updates(backend, args.updates, args.device) for backend in ("fused", "autograd")}
    layers = env_layers()
    meta = common.finish(meta)
    updates_done = args.steps // 100 - args.learning_starts // 100
    table = [
        f"## 1. A training run: {args.steps} frames of simple_spread, {updates_done} updates "
        "(batch 1024, every 100 frames)",
        "",
        "| piece | MADDPG s | MADDPG share | MADDPG ms/frame | RMARL s | RMARL share | RMARL ms/frame |",
        "|---|---|---|---|---|---|---|",
    ]
    for piece in runs["MADDPG"]:
        cells = []
        for name in ("MADDPG", "RMARL"):
            seconds = runs[name][piece]
            cells += [f"{seconds:.2f}", f"{seconds / runs[name]['total']:.0%}", f"{1e3 * seconds / args.steps:.3f}"]
        table.append(f"| {piece} | " + " | ".join(cells) + " |")
    table += [
        "",
        "## 2. One RMARL update (train call: critic step, 20 GDA steps, targets), "
        f"torch.profiler over {args.updates} calls",
        "",
        "Self CPU ms per update, by operator category (the profiler's own overhead inflates the many small ops):",
        "",
        "| category | fused ms | fused share | autograd ms | autograd share |",
        "|---|---|---|---|---|",
    ]
    categories = sorted(
        updates["autograd"]["categories_ms_per_update"],
        key=lambda c: -updates["autograd"]["categories_ms_per_update"][c],
    )
    for name in categories:
        cells = []
        for backend in ("fused", "autograd"):
            result = updates[backend]
            ms = result["categories_ms_per_update"].get(name, 0.0)
            cells += [f"{ms:.1f}", f"{ms / result['self_cpu_ms_per_update']:.0%}"]
        table.append(f"| {name} | " + " | ".join(cells) + " |")
    table.append(
        f"| total (wall ms per profiled update) | {updates['fused']['self_cpu_ms_per_update']:.1f} "
        f"({updates['fused']['wall_ms_per_update_profiled']:.1f}) | | "
        f"{updates['autograd']['self_cpu_ms_per_update']:.1f} "
        f"({updates['autograd']['wall_ms_per_update_profiled']:.1f}) | |"
    )
    for backend in ("fused", "autograd"):
        table += [
            "",
            f"Top operators, {backend} backend:",
            "",
            "| operator | ms / update | calls / update |",
            "|---|---|---|",
        ]
        table += [
            f"| `{op['op']}` | {op['ms_per_update']:.2f} | {op['calls_per_update']:.0f} |"
            for op in updates[backend]["top_ops"]
        ]
    table += [
        "",
        "## 3. One env step, layer by layer (random actions, median us; each layer includes the ones above it)",
        "",
        "| layer | us / step |",
        "|---|---|",
    ]
    table += [f"| {name} | {us:.0f} |" for name, us in layers.items()]
    data = {"learn_seconds": runs, "update_profiles": updates, "env_layers_us": layers}
    common.write("profile", meta, data, table)


if __name__ == "__main__":
    main()
