"""Shared plumbing of the performance benchmarks (B1, B3, B4, B5, the profile): options, metadata, output.

Every benchmark takes ``--device`` (``cpu`` by default; ``cuda`` where the project runs on a GPU) and
``--threads`` (torch threads, 1 by default), records the machine's load before and after (these 2-core
machines are shared: a benchmark that ran beside another job says so in its metadata and table), and
writes ``benchmarks/results/<name>.json`` and ``<name>.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch as th

RESULTS = Path(__file__).resolve().parent / "results"


def add_common_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", default="cpu", help="torch device of the networks (default: cpu)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")


def setup(args: argparse.Namespace) -> dict[str, Any]:
    """Apply ``--threads``; return the run's metadata, completed by :func:`finish`."""
    th.set_num_threads(args.threads)
    return {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "device": args.device,
        "threads": args.threads,
        "torch": th.__version__,
        "python": platform.python_version(),
        "machine": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "loadavg_start": os.getloadavg(),
        "busy_cores_start": busy_cores(),
        "other_jobs_start": other_jobs(),
    }


def busy_cores(seconds: float = 1.0) -> float:
    """Cores kept busy by other processes while this one sleeps ``seconds`` (from ``/proc/stat``)."""

    def jiffies() -> tuple[int, int]:
        with open("/proc/stat") as stat:
            values = [int(value) for value in stat.readline().split()[1:]]
        return sum(values), values[3] + values[4]  # total, idle + iowait

    total_before, idle_before = jiffies()
    time.sleep(seconds)
    total_after, idle_after = jiffies()
    total = max(total_after - total_before, 1)
    return (os.cpu_count() or 1) * (1.0 - (idle_after - idle_before) / total)


def other_jobs() -> list[str]:
    """Command lines of the project's other jobs beside this one (zoo grids and evaluations, test runs)."""
    found = subprocess.run(["pgrep", "-af", "sb3_rmarl.zoo|pytest"], capture_output=True, text=True).stdout.splitlines()
    return [line for line in found if str(os.getpid()) not in line.split()[0]]


def finish(meta: dict[str, Any]) -> dict[str, Any]:
    """Close the metadata: load at the end, and the note ``machine busy`` when others shared the cores.

    Busy means: another project job (grid or tests) seen at the start or the end, or more than a third
    of a core busy with other processes at the start (measured while this one slept). Load averages
    are recorded but not judged: they include this benchmark's own processes and the previous run's.
    """
    meta["loadavg_end"] = os.getloadavg()
    meta["other_jobs_end"] = other_jobs()
    busy = meta["other_jobs_start"] or meta["other_jobs_end"] or meta["busy_cores_start"] > 0.33
    meta["note"] = "machine busy (other jobs on the cores): read the ratios, not the absolute times" if busy else ""
    return meta


def header(meta: dict[str, Any]) -> list[str]:
    """Markdown lines every table starts with: how it was run and on what."""
    lines = [
        f"Command: `{meta['command']}`; {meta['device']}, {meta['threads']} torch thread(s), torch {meta['torch']}, "
        f"{meta['cpus']} CPUs, started {meta['started']}, {meta['busy_cores_start']:.2f} cores busy with other "
        f"processes at the start, load average {meta['loadavg_start'][0]:.2f} -> {meta['loadavg_end'][0]:.2f}.",
    ]
    if meta.get("note"):
        lines.append(f"**Note: {meta['note']}.**")
    return [*lines, ""]


def write(name: str, meta: dict[str, Any], data: dict[str, Any], table: list[str]) -> None:
    """Write ``results/<name>.json`` (metadata + data) and ``results/<name>.md`` (header + table); print the table."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps({"meta": meta, **data}, indent=2) + "\n")
    text = "\n".join([*header(meta), *table]) + "\n"
    (RESULTS / f"{name}.md").write_text(text)
    print(text)


def best_and_median(times: list[float]) -> dict[str, float]:
    """Milliseconds: the minimum (least disturbed by other jobs) and the median."""
    ordered = sorted(times)
    return {"min_ms": 1e3 * ordered[0], "median_ms": 1e3 * ordered[len(ordered) // 2]}


def gemm_peak_gflops(device: str, size: int = 2048, repeats: int = 5) -> float:
    """GFLOP/s of a large square matrix product (``2 * size^3`` FLOPs), best of ``repeats``."""
    a = th.randn(size, size, device=device)
    b, out = th.randn(size, size, device=device), th.empty(size, size, device=device)
    best = float("inf")
    for _ in range(repeats + 1):
        synchronize(device)
        start = time.perf_counter()
        th.mm(a, b, out=out)
        synchronize(device)
        best = min(best, time.perf_counter() - start)
    return 2 * size**3 / best / 1e9


def synchronize(device: str) -> None:
    if th.device(device).type == "cuda":
        th.cuda.synchronize()
