"""``python -m sb3_rmarl.zoo reproduce``: the paper's whole protocol as one resumable grid of jobs.

For every scenario and seed: RMARL first (its saved adversary is chi*), then MADDPG, M3DDPG and
MAPPO each clean, trained under the paper's truncated-normal noise ("w/ N") and trained from scratch
under the frozen chi* of the same seed's RMARL run ("w/ chi*"); then tests of every trained model
(2000 episodes by default): clean models clean, "w/ N" models and RMARL under the noise (Table III),
"w/ chi*" models and RMARL under chi* (Table IV). MAPPO is skipped on competitive scenarios, as in
the paper. Tables II-IV (paper numbers beside ours), Figure 2 and a JSON of every number are written
from whatever has finished.

Every job writes its result file atomically when it finishes; a job whose result exists is never
redone, so rerunning the same command after an interruption picks up where the grid stopped. A
training interrupted by SIGINT / SIGTERM saves its run state and continues from it on the rerun.

Backends: ``local`` (a process pool of ``-j`` workers) or ``ray`` (the same jobs as Ray tasks on
``--ray-address`` or on a local Ray instance; ``pip install sb3-rmarl[ray]``).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from sb3_rmarl.robustness import evaluate_robustness
from sb3_rmarl.zoo import grid, paper_report
from sb3_rmarl.zoo.attacks import attack_config
from sb3_rmarl.zoo.config import (
    HYPERPARAMS_DIR,
    PAPER_BUDGET_STEPS,
    algorithm_class,
    check_env_id,
    load_hyperparams,
)
from sb3_rmarl.zoo.driver import train_run
from sb3_rmarl.zoo.train import train_perturbation_config

PAPER_ALGOS = ("rmarl", "maddpg", "m3ddpg", "mappo")
BASELINE_CONDITIONS = ("clean", "noise", "chi")


@dataclass(frozen=True)
class Job:
    """One unit of the grid: a training run or a test of a trained run under one attack.

    :param kind: ``"train"`` or ``"test"``.
    :param condition: how the run trains: ``clean``, ``noise`` (w/ N), ``chi`` (w/ chi*), or
        ``adversary`` (RMARL with its own adversary).
    :param attack: for a test: ``none``, ``noise`` or ``chi`` (the same seed's RMARL chi*).
    """

    kind: str
    env_id: str
    algo: str
    condition: str
    seed: int
    attack: str = ""

    @property
    def run_name(self) -> str:
        return f"{self.algo}_{self.condition}_s{self.seed}"

    @property
    def key(self) -> str:
        suffix = f"@{self.attack}" if self.kind == "test" else ""
        return f"{self.kind}:{self.env_id}/{self.run_name}{suffix}"

    def requires(self) -> tuple[Job, ...]:
        """The jobs whose results this one needs."""
        rmarl = Job("train", self.env_id, "rmarl", "adversary", self.seed)
        if self.kind == "test":
            trained = Job("train", self.env_id, self.algo, self.condition, self.seed)
            return (trained, rmarl) if self.attack == "chi" and trained != rmarl else (trained,)
        return (rmarl,) if self.condition == "chi" else ()

    def result_path(self, output: str | Path) -> Path:
        if self.kind == "train":
            return run_dir(output, self) / "train.json"
        return Path(output) / "tests" / self.env_id / f"{self.run_name}@{self.attack}.json"

    def execute(self, settings: Settings) -> bool:
        return train_job(self, settings) if self.kind == "train" else test_job(self, settings)


@dataclass
class Settings:
    """What every job of one grid shares; stored in ``grid.json`` so a rerun cannot mix settings."""

    output: str
    budget: str = "paper"
    test_episodes: int = 2000
    deterministic: bool = False
    yaml_dir: str = ""
    threads: int = 1
    test_envs: int = grid.TEST_ENVS

    def timesteps(self, hyperparams: dict[str, Any]) -> int:
        if self.budget == "paper":
            return PAPER_BUDGET_STEPS
        if self.budget == "zoo":
            return int(hyperparams["n_timesteps"])
        return int(self.budget)

    def yaml_path(self, algo: str) -> Path:
        return (Path(self.yaml_dir) if self.yaml_dir else HYPERPARAMS_DIR) / f"{algo}.yml"


def plan_grid(env_ids: Iterable[str], algos: Iterable[str], seeds: Iterable[int]) -> list[Job]:
    """Every job of the protocol, dependencies before dependants."""
    algos = list(algos)
    if "rmarl" not in algos and any(algo != "rmarl" for algo in algos):
        raise ValueError("reproduce needs rmarl in --algos: its chi* is what the 'w/ chi*' baselines train under")
    # RMARL runs first: they are the longest and every "w/ chi*" run waits for one; then the other
    # trainings, then the tests (a worker that is free takes the first ready job of this list)
    trains_first = [Job("train", env_id, "rmarl", "adversary", seed) for env_id in env_ids for seed in seeds]
    tests: list[Job] = []
    for env_id in env_ids:
        baselines = [algo for algo in paper_report.scenario_algos(env_id, algos) if algo != "rmarl"]
        for seed in seeds:
            trains = [Job("train", env_id, "rmarl", "adversary", seed)]
            for algo in baselines:
                trains += [Job("train", env_id, algo, condition, seed) for condition in BASELINE_CONDITIONS]
            trains_first += trains[1:]
            for train in trains:
                attacks = {"clean": ("none",), "noise": ("noise",), "chi": ("chi",)}.get(
                    train.condition,
                    ("none", "noise", "chi"),  # RMARL: clean cost, Table III and Table IV
                )
                tests += [Job("test", env_id, train.algo, train.condition, seed, attack) for attack in attacks]
    return trains_first + tests


# ---------------------------------------------------------------------------------------------
# Paths inside the output folder


def run_dir(output: str | Path, job: Job) -> Path:
    return Path(output) / "runs" / job.env_id / job.run_name


def chi_path(output: str | Path, env_id: str, seed: int) -> Path:
    return run_dir(output, Job("train", env_id, "rmarl", "adversary", seed)) / "chi.zip"


# ---------------------------------------------------------------------------------------------
# Jobs (run inside worker processes)


def job_hyperparams(job: Job, settings: Settings) -> dict[str, Any]:
    hyperparams = load_hyperparams(job.algo, job.env_id, settings.yaml_path(job.algo))
    hyperparams["n_timesteps"] = settings.timesteps(hyperparams)
    if job.condition == "noise":
        hyperparams["train_perturbation"] = train_perturbation_config("noise")
    elif job.condition == "chi":
        hyperparams["train_perturbation"] = train_perturbation_config(
            f"chi:{chi_path(settings.output, job.env_id, job.seed)}"
        )
    return hyperparams


def train_job(job: Job, settings: Settings) -> bool:
    """Train one run of the grid into its folder; ``False`` if a stop request ended it early."""
    hyperparams = job_hyperparams(job, settings)
    summary = train_run(run_dir(settings.output, job), job.algo, job.env_id, job.seed, hyperparams, settings.output)
    if summary is None:
        return False
    grid.write_json(job.result_path(settings.output), {"job": asdict(job), **summary})
    return True


def test_job(job: Job, settings: Settings) -> bool:
    """Test one trained run under one attack on ``test_episodes`` seeded episodes."""
    start = time.perf_counter()
    trained = Job("train", job.env_id, job.algo, job.condition, job.seed)
    model = algorithm_class(job.algo).load(run_dir(settings.output, trained) / "model.zip")
    spec = f"chi:{chi_path(settings.output, job.env_id, job.seed)}" if job.attack == "chi" else job.attack
    config = json.loads((run_dir(settings.output, trained) / "train.json").read_text())
    hyperparams = job_hyperparams(trained, settings)
    report = evaluate_robustness(
        model,
        job.env_id,
        {job.attack: attack_config(spec, radius=1.0)},
        n_episodes=settings.test_episodes,
        seed=10_000 + job.seed,
        deterministic=settings.deterministic,
        env_kwargs=hyperparams.get("env_kwargs"),
        n_envs=settings.test_envs,
        batched=bool(hyperparams.get("batched_env", False)),
    )
    result = {
        "job": asdict(job),
        "algo": config["algo"],
        **asdict(report.results[0]),
        "wall_time_s": time.perf_counter() - start,
    }
    grid.write_json(job.result_path(settings.output), result)
    return True


# ---------------------------------------------------------------------------------------------
# Command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--envs", nargs="+", default=["simple_spread_v3"], help="registered env ids (the paper's are mpe2 scenarios)"
    )
    parser.add_argument("--algos", nargs="+", default=list(PAPER_ALGOS), help="rmarl plus any of maddpg m3ddpg mappo")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument(
        "--budget",
        default="paper",
        help="paper (Table I: 10k episodes = 250k steps for every algorithm), zoo (each YAML's n_timesteps), "
        "or a number of steps",
    )
    parser.add_argument("--test-episodes", type=int, default=2000, help="test episodes per trained run and attack")
    grid.add_test_envs_argument(parser)
    parser.add_argument(
        "--deterministic", action="store_true", help="test with deterministic actions (default: sampled, as the paper)"
    )
    parser.add_argument("--yaml-dir", default="", help="a folder of <algo>.yml files instead of zoo/hyperparams/")
    grid.add_backend_arguments(parser, default_output="results/reproduce")


def check_arguments(args: argparse.Namespace) -> tuple[list[str], list[str], list[int], Settings]:
    env_ids = [check_env_id(env_id) for env_id in args.envs]
    for algo in args.algos:
        algorithm_class(algo)
        if algo not in PAPER_ALGOS:
            raise ValueError(f"--algos: {algo!r} is not part of the paper's protocol; valid: {list(PAPER_ALGOS)}")
    if args.budget not in ("paper", "zoo") and not (args.budget.isdigit() and int(args.budget) > 0):
        raise ValueError(f"--budget must be paper, zoo or a positive number of steps, got {args.budget!r}")
    if args.test_episodes < 1:
        raise ValueError(f"--test-episodes must be >= 1, got {args.test_episodes}")
    test_envs = grid.check_test_envs(args.test_envs, args.test_episodes)
    if args.n_jobs < 1:
        raise ValueError(f"-j must be >= 1, got {args.n_jobs}")
    if len(set(args.seeds)) != len(args.seeds):
        raise ValueError(f"--seeds has duplicates: {args.seeds}")
    settings = Settings(
        output=str(Path(args.output).resolve()),
        budget=args.budget,
        test_episodes=args.test_episodes,
        deterministic=args.deterministic,
        yaml_dir=str(Path(args.yaml_dir).resolve()) if args.yaml_dir else "",
        threads=getattr(args, "threads", 1),
        test_envs=test_envs,
    )
    for algo in PAPER_ALGOS:
        if not settings.yaml_path(algo).is_file():
            raise ValueError(f"--yaml-dir: {str(settings.yaml_path(algo))!r} does not exist")
    return env_ids, list(args.algos), list(args.seeds), settings


def check_grid_settings(settings: Settings) -> None:
    """A grid folder keeps the settings it was started with: a rerun that differs would mix results."""
    shared = {key: value for key, value in asdict(settings).items() if key not in ("output", "threads")}
    grid.check_settings_file(Path(settings.output), shared, absent={"test_envs": grid.TEST_ENVS_OF_OLDER_GRIDS})


def reproduce(args: argparse.Namespace) -> dict[str, Any]:
    """Run (or resume) the grid, then write ``tables.md``, ``figure2.png`` and ``results.json``."""
    env_ids, algos, seeds, settings = check_arguments(args)
    output = Path(settings.output)
    output.mkdir(parents=True, exist_ok=True)
    check_grid_settings(settings)
    jobs = plan_grid(env_ids, algos, seeds)
    finished = [job for job in jobs if job.kind == "train" and grid.is_done(job, output)]
    grid.check_trained_with(
        [(job.key, run_dir(output, job) / "config.yml", job_hyperparams(job, settings)) for job in finished]
    )
    start = time.perf_counter()
    failures, signum = grid.execute_grid("reproduce", jobs, settings, args)
    summary = paper_report.collect(output, env_ids, algos, seeds)
    wall_time = grid.accumulated_wall_time(output / "results.json", start)
    report_settings = {
        **asdict(settings),
        "envs": env_ids,
        "algos": algos,
        "seeds": seeds,
        "timesteps_note": f"{PAPER_BUDGET_STEPS} steps" if settings.budget == "paper" else f"{settings.budget}",
    }
    (output / "tables.md").write_text(
        paper_report.to_markdown(summary, algos, report_settings, wall_time, getattr(args, "n_jobs", None))
    )
    if any(summary[env]["train"] for env in summary):
        paper_report.plot_learning_curves(output, env_ids, algos, seeds, output / "figure2.png")
    statuses = grid.statuses_of(jobs, output)
    grid.write_json(
        output / "results.json",
        {
            "settings": report_settings,
            "results": summary,
            "jobs": statuses,
            "wall_time_s": wall_time,
            "n_workers": getattr(args, "n_jobs", None),
        },
    )
    print(f"Wrote {output / 'tables.md'}, {output / 'figure2.png'} and {output / 'results.json'}")
    grid.conclude("reproduce", statuses, failures, signum)
    return summary
