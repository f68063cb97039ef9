"""A resumable grid of jobs on a process pool or a Ray cluster (what ``reproduce`` and ``robustness`` run).

A job is a frozen dataclass with ``key`` (unique name), ``requires()`` (the jobs whose results it
needs), ``result_path(output)`` (written atomically when, and only when, it finished) and
``execute(settings) -> bool`` (``False``: it stopped early on request). Its settings carry at least
``output`` (the grid folder) and ``threads`` (torch threads per job). A job whose result file exists
is never run again, so rerunning a grid after an interruption picks up where it stopped.

Stopping: a SIGINT or SIGTERM to the scheduler writes the ``STOP`` file into the grid folder. Workers
ignore the signals themselves (Ctrl-C reaches the whole process group) and the jobs poll the file:
a training then stops at its next collection boundary and saves its run state, so no update is cut
in half and the rerun continues exactly.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import torch as th
import yaml

from sb3_rmarl.common.save_util import atomic_write

STOP_FILE = "STOP"
# test episodes are played this many envs side by side (batched where the run trained on a batched env)
TEST_ENVS = 100
# grids started before --test-envs existed played their tests in one env
TEST_ENVS_OF_OLDER_GRIDS = 1


def write_json(path: Path, data: dict[str, Any]) -> None:
    atomic_write(path, (json.dumps(data, indent=1) + "\n").encode())


def is_done(job: Any, output: str | Path) -> bool:
    return job.result_path(output).is_file()


def check_results_have_their_inputs(jobs: list[Any], output: str | Path) -> None:
    """Refuse a grid folder holding a finished job whose requirement is not finished there (a folder whose
    committed tests came without the models they tested): running the requirement again would make another
    model, and the grid would report results of two models as one."""
    for job in jobs:
        if not is_done(job, output):
            continue
        missing = next((requirement for requirement in job.requires() if not is_done(requirement, output)), None)
        if missing is not None:
            raise ValueError(
                f"{output}: {job.key} is done but {missing.key}, whose output it used, is not: running that again "
                f"would make another model than {job.key} used; start a new grid folder (or move "
                f"{job.result_path(output)} and the results like it away)"
            )


def read_result(job: Any, output: str | Path) -> dict[str, Any] | None:
    path = job.result_path(output)
    return json.loads(path.read_text()) if path.is_file() else None


def stop_requested(output: str | Path) -> bool:
    return (Path(output) / STOP_FILE).exists()


def stop_signal(output: str | Path) -> int:
    """The signal that stopped the grid (0 if none did)."""
    path = Path(output) / STOP_FILE
    if not path.exists():
        return 0
    return int(path.read_text() or signal.SIGINT)


def run_job(job: Any, settings: Any) -> dict[str, Any]:
    """Execute one job in this process; returns ``{"key", "status", "seconds"}``.

    ``status`` is ``done`` (its result file is written), ``interrupted`` (a stop was requested; a
    training saved its run state) or ``failed`` (with ``error``: one line).
    """
    th.set_num_threads(max(settings.threads, 1))
    start = time.perf_counter()
    try:
        status = {"status": "done" if job.execute(settings) else "interrupted"}
    except Exception as error:  # one failed job must not take the grid down; the report names it
        status = {"status": "failed", "error": f"{type(error).__name__}: {error}".splitlines()[0]}
    return {"key": job.key, **status, "seconds": time.perf_counter() - start}


def stop_callback(output: str, check_every: int = 250):
    """An SB3 callback asking the model to stop (at its next collection boundary, where a run state
    resumes exactly) once the grid's stop file exists."""
    from stable_baselines3.common.callbacks import BaseCallback

    class StopWhenRequested(BaseCallback):
        def _on_step(self) -> bool:
            # a file check every few hundred calls costs nothing next to the env step
            if self.n_calls % check_every == 0 and stop_requested(output):
                self.model.request_stop()
            return True

    return StopWhenRequested()


# ---------------------------------------------------------------------------------------------
# Backends: submit ready jobs, collect finished ones; the scheduler below is the same for both


class LocalBackend:
    """A process pool on this machine; workers ignore SIGINT/SIGTERM (the scheduler asks them to stop)."""

    def __init__(self, n_workers: int):
        self.pool = ProcessPoolExecutor(
            n_workers, mp_context=multiprocessing.get_context("spawn"), initializer=_ignore_signals
        )
        self.n_workers = n_workers

    def submit(self, job: Any, settings: Any):
        return self.pool.submit(run_job, job, settings)

    def wait(self, handles: list) -> tuple[list[dict[str, Any]], list]:
        from concurrent.futures import FIRST_COMPLETED, wait

        done, pending = wait(handles, timeout=1.0, return_when=FIRST_COMPLETED)
        return [future.result() for future in done], list(pending)

    def close(self) -> None:
        self.pool.shutdown(wait=True)


class RayBackend:
    """The same jobs as Ray tasks (one CPU each) on a cluster, or on a local Ray instance."""

    def __init__(self, n_workers: int, address: str | None):
        try:
            import ray
        except ImportError:
            raise ValueError("--backend ray needs Ray: pip install 'sb3-rmarl[ray]'") from None
        self.ray = ray
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=n_workers, include_dashboard=False, log_to_driver=False)
        self.n_workers = n_workers
        self.remote_job = ray.remote(num_cpus=1, max_retries=0)(_ray_job)

    def submit(self, job: Any, settings: Any):
        return self.remote_job.remote(job, settings)

    def wait(self, handles: list) -> tuple[list[dict[str, Any]], list]:
        done, pending = self.ray.wait(handles, num_returns=1, timeout=1.0)
        return [self.ray.get(ref) for ref in done], list(pending)

    def close(self) -> None:
        self.ray.shutdown()


def make_backend(name: str, n_workers: int, ray_address: str = "") -> LocalBackend | RayBackend:
    if name == "local":
        return LocalBackend(n_workers)
    if name == "ray":
        return RayBackend(n_workers, ray_address or None)
    raise ValueError(f"unknown backend {name!r}; valid: local, ray")


def _ray_job(job: Any, settings: Any) -> dict[str, Any]:
    _ignore_signals()
    return run_job(job, settings)


def _ignore_signals() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def run_grid(
    jobs: list[Any],
    settings: Any,
    backend: LocalBackend | RayBackend,
    on_finish: Callable[[Any, dict[str, Any]], None] = lambda job, status: None,
) -> dict[str, str]:
    """Run every job whose result is missing, each once its requirements are met.

    A SIGINT or SIGTERM writes the stop file: running jobs end at a step boundary (a training saves
    its run state), no new job starts, and this returns. Returns each attempted job's final status.
    """
    output = Path(settings.output)
    check_results_have_their_inputs(jobs, output)
    (output / STOP_FILE).unlink(missing_ok=True)
    pending = [job for job in jobs if not is_done(job, output)]
    statuses: dict[str, str] = {}
    in_flight: dict[Any, Any] = {}
    previous = {sig: signal.signal(sig, _request_stop(output)) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        while pending or in_flight:
            if not stop_requested(output):
                for job in list(pending):
                    if len(in_flight) >= backend.n_workers:
                        break
                    blocked = [r for r in job.requires() if not is_done(r, output)]
                    if any(statuses.get(r.key, "") in ("failed", "skipped") for r in blocked):
                        statuses[job.key] = "skipped"  # a requirement failed: report it, run the rest
                        pending.remove(job)
                        on_finish(job, {"status": "skipped"})
                    elif not blocked:
                        in_flight[backend.submit(job, settings)] = job
                        pending.remove(job)
            elif not in_flight:
                break
            if not in_flight:
                if pending and all(_blocked(job, output) for job in pending):
                    break  # everything left waits on a job that never finished
                continue
            results, still_running = backend.wait(list(in_flight))
            for handle in set(in_flight) - set(still_running):
                job = in_flight.pop(handle)
                status = next(result for result in results if result["key"] == job.key)
                statuses[job.key] = status["status"]
                on_finish(job, status)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return statuses


def _blocked(job: Any, output: Path) -> bool:
    return any(not is_done(requirement, output) for requirement in job.requires())


def _request_stop(output: Path):
    def handler(signum, frame):
        (output / STOP_FILE).write_text(str(signum))  # the exit status will say which signal ended the grid

    return handler


# ---------------------------------------------------------------------------------------------
# Command-line plumbing shared by the grid commands


def add_backend_arguments(parser: Any, default_output: str) -> None:
    parser.add_argument("--backend", choices=("local", "ray"), default="local")
    parser.add_argument("-j", "--n-jobs", type=int, default=max(os.cpu_count() or 1, 1), help="parallel jobs")
    parser.add_argument("--ray-address", default="", help="an existing Ray cluster (default: start a local one)")
    parser.add_argument("-o", "--output", default=default_output, help="grid folder (reruns resume it)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="write the report (tables, figures, JSON) of the finished jobs; run nothing",
    )


def add_test_envs_argument(parser: Any) -> None:
    parser.add_argument(
        "--test-envs",
        type=int,
        default=None,
        help=f"envs the test episodes are played in side by side (default: {TEST_ENVS}, or --test-episodes if "
        "fewer; env k is seeded seed + k)",
    )


def check_test_envs(test_envs: int | None, test_episodes: int) -> int:
    """``--test-envs`` as given, or its default for ``test_episodes``; refused outside ``[1, test_episodes]``."""
    value = min(TEST_ENVS, test_episodes) if test_envs is None else test_envs
    if not 1 <= value <= test_episodes:
        raise ValueError(f"--test-envs must be in [1, --test-episodes], got {value}")
    return value


def check_settings_file(output: Path, shared: dict[str, Any], absent: dict[str, Any] | None = None) -> None:
    """A grid folder keeps the settings it was started with: a rerun that differs would mix results.

    :param absent: the value a setting had in grids recorded before it existed.
    """
    path = output / "grid.json"
    if path.is_file():
        recorded = {**(absent or {}), **json.loads(path.read_text())}
        changed = sorted(key for key in shared if recorded.get(key) != shared[key])
        if changed:
            details = ", ".join(f"{key}: {recorded.get(key)!r} -> {shared[key]!r}" for key in changed)
            raise ValueError(
                f"{str(output)!r} holds a grid made with other settings ({details}); "
                "rerun with the same settings or give another -o"
            )
    else:
        write_json(path, shared)


def accumulated_wall_time(report: Path, start: float) -> float:
    """Seconds of every invocation of a grid: the report's earlier total plus this one's since ``start``."""
    earlier = json.loads(report.read_text()).get("wall_time_s", 0.0) if report.is_file() else 0.0
    return float(earlier) + time.perf_counter() - start


# run keys that change how a training executes, never what it learns (a batched env steps the same
# episodes bit for bit): a finished run counts as trained with the current hyperparameters without them
EXECUTION_ONLY_KEYS = ("batched_env",)


def learning_config(hyperparams: dict[str, Any] | None) -> dict[str, Any] | None:
    """``hyperparams`` as YAML reads them back, without :data:`EXECUTION_ONLY_KEYS`."""
    if hyperparams is None:
        return None
    normalised = yaml.safe_load(yaml.safe_dump(hyperparams))
    return {key: value for key, value in normalised.items() if key not in EXECUTION_ONLY_KEYS}


def check_trained_with(runs: list[tuple[str, Path, dict[str, Any]]]) -> None:
    """Refuse a rerun whose hyperparameters differ from those a finished training was run with.

    :param runs: ``(job key, the run's config.yml, the hyperparameters it would get now)`` of the
        finished trainings.
    """
    for key, config_path, expected in runs:
        recorded = learning_config(yaml.safe_load(config_path.read_text())) if config_path.is_file() else None
        expected = learning_config(expected)  # the same normalisation as the file
        if recorded != expected:
            changed = sorted(k for k in {**(recorded or {}), **expected} if (recorded or {}).get(k) != expected.get(k))
            raise ValueError(
                f"{key} was trained with other hyperparameters (changed: {', '.join(changed)}); "
                "rerun with the same settings and YAML files, or give another -o"
            )


def execute_grid(name: str, jobs: list[Any], settings: Any, args: Any) -> tuple[list[str], int]:
    """Run the missing jobs of ``jobs`` with a progress bar; returns (failures, stopping signal or 0)."""
    output = Path(settings.output)
    todo = [job for job in jobs if not is_done(job, output)]
    if getattr(args, "report_only", False):
        print(f"{name}: {len(jobs)} jobs in the grid, {len(jobs) - len(todo)} done; --report-only runs none")
        return [], 0
    print(f"{name}: {len(jobs)} jobs in the grid, {len(jobs) - len(todo)} already done, {len(todo)} to run")
    progress = None if args.no_progress else _progress_bar(name, len(todo))
    failures: list[str] = []

    def on_finish(job: Any, status: dict[str, Any]) -> None:
        message = f"{job.key}: {status['status']}"
        if "seconds" in status:
            message += f" in {status['seconds']:.0f} s"
        if status["status"] in ("failed", "skipped"):
            reason = status.get("error", "a job it needs did not finish")
            failures.append(f"{job.key}: {reason}")
            message += f" ({reason})"
        _say(progress, message)
        if progress is not None and status["status"] != "interrupted":
            progress.update(1)

    if todo:
        backend = make_backend(args.backend, args.n_jobs, args.ray_address)
        try:
            run_grid(jobs, settings, backend, on_finish)
        finally:
            backend.close()
            if progress is not None:
                progress.close()
    return failures, stop_signal(output)


def statuses_of(jobs: list[Any], output: Path) -> dict[str, str]:
    return {job.key: "done" if is_done(job, output) else "missing" for job in jobs}


def conclude(name: str, statuses: dict[str, str], failures: list[str], signum: int) -> None:
    """After the report is written: exit 128 + signal after a stop, raise after failed jobs."""
    if signum:
        left = sum(status == "missing" for status in statuses.values())
        print(f"{name}: interrupted with {left} jobs left; rerun the same command to resume", flush=True)
        raise SystemExit(128 + signum)  # the shell's convention for "ended by this signal"
    if failures:
        raise ValueError(f"{len(failures)} jobs did not finish; first: {failures[0]}")


def _progress_bar(name: str, total: int):
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is an optional extra: plain lines then
        return None
    return tqdm(total=total, desc=name, unit="job")


def _say(progress: Any, message: str) -> None:
    if progress is None:
        print(message, flush=True)
    else:
        progress.write(message)
