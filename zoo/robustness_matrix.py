"""``python -m sb3_rmarl.zoo robustness``: the robustness matrix at every attack radius, judged on attacks a
model never saw.

For each scenario, victim, seed and attack radius d (``--radii``): train the victim, train ATLA-style learned
attackers against it (frozen), then test it clean and under every attack inside the l_inf ball of radius d:
truncated normal (the paper's noise), uniform in the ball, PGD on its own critic (10 steps from one random
start, and ``pgd-critic-strong``: 40 steps from 4 random starts, each sample keeping the iterate with the
lowest critic value), PGD on its action change, the gradient-free random searches for the lowest critic value
and the largest action change (``search-critic``, ``search-action``: only the victim's outputs, so a defence
that masks its gradients cannot hide from them), the learned attacker, the chi* of its own run (RMARL
victims) and the chi* of ANOTHER seed's paper-faithful RMARL run (transfer). Where the env's registration
names a ``message`` field (speaker_listener), each training is also tested with it zeroed (a probe, in no worst
case: the message-use table). Reported per victim: mean and
95% confidence interval over seeds on both reward scales, the worst case over the attacks it did not train
against ("unseen") beside the worst case over the first matrices' attacks (:data:`BASE_ATTACKS`), how much
each new attack lowers it, whether the victim holds only against gradient attacks, and the clean cost
against MADDPG. On competitive scenarios (keep-away, ...) the team sum, the paper's score, hides which team
gains and which loses: each team's own reward, worst unseen attack and clean change against MADDPG's same
team are tabled too.

The training radius rule. A victim whose training reads the radius (its algorithm takes
``perturbation_radius``: RMARL and its variants) is trained once per radius, its training radius following
the threat radius: ``perturbation_radius = d * r``, ``r`` the radius its YAML gives for the paper's d = 1
(RMARL's 1.0, so ``perturbation_radius = d``; a variant's own radius scaled by d, e.g.
``worst_case_half_radius``: ``0.5 * d``). Every radius-dependent part of its training (the adversary, the
per-sample worst case, the smoothness term) works in that ball. A variant whose hyperparameters differ from an
earlier variant's of its YAML (or from the algorithm's own) only by that radius trains nothing of its own: by the
rule, its training at d is that one's at ``(r / r') * d`` (``rmarl:robust_half_radius`` at d = 0.5 is
``rmarl:robust``'s d = 0.25 training), so training at a fraction of the threat radius is judged at the cost of
its attackers and tests, which are its own, at d (its clean test and probe are the training's). A grid folder
that trained such a variant on its own before trainings were shared keeps those runs.

A radius-free victim (MADDPG, M3DDPG, any algorithm without ``perturbation_radius``) is trained once and
attacked at every radius, and its clean test, the same at every radius, is run once. Job names and files at d =
1 are those of the grids made before radii existed (``maddpg_s0``, ``tests/<env>/maddpg_s0@learned.json``), so
their finished jobs count; at another radius the name of everything that depends on it carries a radius tag
(``rmarl_d0.5_s0``, ``maddpg_d0.5_s0@pgd-critic``; MADDPG's attackers at d = 0.5 in
``runs/<env>/maddpg_d0.5_s0/``).

A victim is an algorithm, or ``algo:variant`` for a named option set of its YAML's ``variants`` section
(e.g. ``rmarl:alternating``). Victims train clean (RMARL with its own adversary). Variants with exactly the
same options (``rmarl:robust`` is ``rmarl:worst_case_clean_critic``; ``rmarl:sa_maddpg`` is
``rmarl:smooth_clean``) are one training: their jobs and files are named after the variant the YAML declares
first, and the report shows the name given on the command line.

The victims act at test time in one or both of :data:`TEST_ACTIONS` (``--test-actions``): the mode of
their Gumbel-Softmax head (SB3's ``deterministic=True``, one-hot) and a sample of it (the MADDPG and
RMARL authors' protocol). With mpe2's continuous actions the env receives the soft vector during
training, so in the mode a policy whose logits stay flat makes moves (and sends messages) it never
made in training; the two reports side by side show where that matters. Each learned attacker is fitted to
a test mode: ``learned`` trains against the victim's mode, ``learned-sampled`` (a grid with sampled tests
only) against its sampled actions. The sampled tests report both: the attacker fitted to them, and the
mode's attacker transferred (today's ``learned~sampled`` results).

The report: per radius and test-action mode one table per scenario (``matrix.md``), the clean-vs-worst-case
frontier (``frontier.png``: one point per victim and radius, 95% intervals over seeds, a method's radii
joined), and the bar's verdict per scenario and radius (:func:`frontier_verdict`). Jobs not run yet are
shown as waiting, never as results; a cell is a result once every seed of the grid has finished it.

Same grid machinery as ``reproduce`` (:mod:`sb3_rmarl.zoo.grid`): resumable, ``local`` or ``ray``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import yaml

from sb3_rmarl.zoo import grid
from sb3_rmarl.zoo.config import (
    algorithm_class,
    check_env_id,
    load_hyperparams,
)
from sb3_rmarl.zoo.robustness_plan import (
    ATTACKER_ENVS,
    ATTACKER_ENVS_OF_OLDER_GRIDS,
    PAPER_RADIUS,
    REFERENCE_RMARL,
    TEST_ACTIONS,
    MatrixJob,
    MatrixSettings,
    check_radii,
    grid_timing,
    plan_matrix,
    radius_key,
    radius_tag,
    run_victims,
    shared_trainings,
    shown_trainings,
    trained_alone,
)
from sb3_rmarl.zoo.robustness_report import (
    matrix_markdown,
    plot_frontier,
    plot_matrix,
)
from sb3_rmarl.zoo.robustness_results import (
    collect_results,
    frontier_verdicts,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--envs", nargs="+", default=["simple_spread_v3"], help="registered env ids (the paper's are mpe2 scenarios)"
    )
    parser.add_argument(
        "--victims", nargs="+", default=["maddpg", "m3ddpg", "rmarl"], help="algo or algo:variant (YAML variants)"
    )
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--budget", default="paper", help="paper (250k steps), zoo (each YAML's), or a number of steps")
    parser.add_argument("--test-episodes", type=int, default=500, help="test episodes per victim, seed and attack")
    parser.add_argument("--attacker-steps", type=int, default=50_000, help="training steps of each learned attacker")
    parser.add_argument(
        "--attacker-envs",
        type=int,
        default=ATTACKER_ENVS,
        help="envs a learned attacker collects its steps in side by side (one gradient step per 10 steps either way)",
    )
    grid.add_test_envs_argument(parser)
    parser.add_argument(
        "--radii",
        nargs="+",
        type=float,
        default=[PAPER_RADIUS],
        help="attack radii d (every attack at each; RMARL victims trained per radius, the others once)",
    )
    parser.add_argument("--yaml-dir", default="", help="a folder of <algo>.yml files instead of zoo/hyperparams/")
    parser.add_argument(
        "--reuse", default="", help="a reproduce grid folder: its clean runs (and RMARL's) serve as trained victims"
    )
    parser.add_argument(
        "--test-actions",
        nargs="+",
        choices=TEST_ACTIONS,
        default=["deterministic"],
        help="how victims act in the tests: the mode of their action distribution, a sample of it, or both",
    )
    grid.add_backend_arguments(parser, default_output="results/robustness")


def check_matrix_arguments(args: argparse.Namespace) -> tuple[list[str], list[str], MatrixSettings]:
    env_ids = [check_env_id(env_id) for env_id in args.envs]
    if args.budget not in ("paper", "zoo") and not (args.budget.isdigit() and int(args.budget) > 0):
        raise ValueError(f"--budget must be paper, zoo or a positive number of steps, got {args.budget!r}")
    for name, value in (
        ("--test-episodes", args.test_episodes),
        ("--attacker-steps", args.attacker_steps),
        ("--attacker-envs", args.attacker_envs),
    ):
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    test_envs = grid.check_test_envs(args.test_envs, args.test_episodes)
    radii = check_radii(args.radii)
    if len(set(args.seeds)) != len(args.seeds):
        raise ValueError(f"--seeds has duplicates: {args.seeds}")
    settings = MatrixSettings(
        output=str(Path(args.output).resolve()),
        seeds=list(args.seeds),
        budget=args.budget,
        test_episodes=args.test_episodes,
        attacker_steps=args.attacker_steps,
        radii=radii,
        yaml_dir=str(Path(args.yaml_dir).resolve()) if args.yaml_dir else "",
        threads=getattr(args, "threads", 1),
        test_actions=tuple(dict.fromkeys(args.test_actions)),
        test_envs=test_envs,
        attacker_envs=args.attacker_envs,
    )
    for victim in dict.fromkeys([REFERENCE_RMARL, *args.victims]):
        algo, _, variant = victim.partition(":")
        algorithm_class(algo)
        load_hyperparams(algo, env_ids[0], settings.yaml_path(algo), variant or None)  # fails early on a bad variant
    return env_ids, list(dict.fromkeys(args.victims)), settings


def check_untagged_radius(output: Path) -> None:
    """Refuse a grid folder made before radii at another radius than d = 1: its names without a radius tag
    would read as d = 1."""
    path = output / "grid.json"
    if not path.is_file():
        return
    recorded = json.loads(path.read_text())
    radii = MatrixSettings.from_dict({**recorded, "output": str(output), "seeds": []}).radii
    if radii != [PAPER_RADIUS]:
        raise ValueError(
            f"{str(output)!r} holds a grid made at radius {radii[0]:g} before radius tags existed: its results "
            "without a tag are not at d = 1; give another -o"
        )


# a victim trained clean is the reproduce grid's clean run (RMARL: its only run)
_REPRODUCE_CONDITION = {"maddpg": "clean", "m3ddpg": "clean", "mappo": "clean", "rmarl": "adversary"}


def reuse_reproduce_runs(reproduce_dir: Path, jobs: list[MatrixJob], settings: MatrixSettings) -> list[str]:
    """Copy the finished trainings of a ``reproduce`` grid that are exactly the matrix's victims.

    A run qualifies when it trained the same algorithm (no variant) on the same scenario and seed with
    exactly the hyperparameters the matrix would use (its ``config.yml`` compared key by key; so only
    trainings at d = 1, the reproduce grid's radius); the others are trained as usual. Returns the keys of
    the reused trainings.
    """
    if not (reproduce_dir / "grid.json").is_file():
        raise ValueError(f"--reuse: {str(reproduce_dir)!r} is not a reproduce grid folder (no grid.json)")
    reused = []
    for job in jobs:
        if job.kind != "train" or ":" in job.victim or job.radius != PAPER_RADIUS or grid.is_done(job, settings.output):
            continue
        source = reproduce_dir / "runs" / job.env_id / f"{job.victim}_{_REPRODUCE_CONDITION[job.victim]}_s{job.seed}"
        if not (source / "train.json").is_file():
            continue
        expected = grid.learning_config(job.hyperparams(settings))
        if grid.learning_config(yaml.safe_load((source / "config.yml").read_text())) != expected:
            continue
        target = job.run_dir(settings.output)
        target.mkdir(parents=True, exist_ok=True)
        for name in ("model.zip", "chi.zip", "episodes.npz", "config.yml"):
            if (source / name).is_file():
                shutil.copy2(source / name, target / name)
        summary = json.loads((source / "train.json").read_text())
        summary.update(job=asdict(job), reused_from=str(source))
        grid.write_json(job.result_path(settings.output), summary)
        reused.append(job.key)
    return reused


def write_report(
    output: Path,
    env_ids: list[str],
    victims: list[str],
    settings: MatrixSettings,
    aliases: dict[str, str],
    timing: dict[str, Any] | None = None,
    trainings: dict[str, tuple[str, float]] | None = None,
) -> dict[str, dict[str, Any]]:
    """``matrix.md`` (with the wall times of :func:`grid_timing` where given) and the figures
    (``matrix[_d<r>][_<mode>].png``, ``frontier[_<mode>].png``) from the finished tests; returns
    :func:`collect_results`' output."""
    results = collect_results(output, env_ids, victims, settings, aliases, trainings)
    (output / "matrix.md").write_text(
        matrix_markdown(results, settings, timing, shown_trainings(trainings or {}, aliases))
    )
    for index, actions in enumerate(settings.test_actions):
        suffix = "" if index == 0 else f"_{actions}"
        for radius in settings.radii:
            summary = results[radius_key(radius)][actions]
            if any(row["cells"] for rows in summary.values() for row in rows.values()):
                plot_matrix(summary, output / f"matrix{radius_tag(radius)}{suffix}.png", actions, radius)
        plot_frontier(
            {key: by_mode[actions] for key, by_mode in results.items()}, output / f"frontier{suffix}.png", actions
        )
    return results


def robustness(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """Run (or resume) the matrix grid, then write ``matrix.md``, the figures and ``matrix.json``."""
    env_ids, victims, settings = check_matrix_arguments(args)
    output = Path(settings.output)
    output.mkdir(parents=True, exist_ok=True)
    check_untagged_radius(output)
    # the seeds, radii and modes only choose jobs (each result is one seed's at one radius; a transfer names
    # its source seed): a grid grows by more of them, while the settings every result depends on must stay
    chooses_jobs = ("output", "threads", "seeds", "test_actions", "radii")
    per_result = {key: value for key, value in asdict(settings).items() if key not in chooses_jobs}
    older = {"test_envs": grid.TEST_ENVS_OF_OLDER_GRIDS, "attacker_envs": ATTACKER_ENVS_OF_OLDER_GRIDS}
    grid.check_settings_file(output, per_result, absent=older)
    aliases = run_victims(victims, settings, env_ids)
    runs = list(dict.fromkeys(aliases.values()))
    # a victim this folder already trained on its own (a grid from before trainings were shared) keeps its runs
    trainings = {
        victim: training
        for victim, training in shared_trainings(runs, settings, env_ids).items()
        if not trained_alone(output, victim, env_ids, settings)
    }
    jobs = plan_matrix(env_ids, runs, settings.seeds, settings.test_actions, settings.radii, trainings)
    if args.reuse:
        grid.check_results_have_their_inputs(jobs, output)  # a reused run is another model than theirs
        reused = reuse_reproduce_runs(Path(args.reuse), jobs, settings)
        print(f"robustness: reused {len(reused)} trained runs of {args.reuse}: {', '.join(reused) or 'none'}")
    finished = [job for job in jobs if job.kind == "train" and grid.is_done(job, output)]
    grid.check_trained_with(
        [(job.key, job.run_dir(output) / "config.yml", job.hyperparams(settings)) for job in finished]
    )
    start = time.perf_counter()
    failures, signum = grid.execute_grid("robustness", jobs, settings, args)
    wall_time_s = grid.accumulated_wall_time(output / "matrix.json", start)
    timing = grid_timing(jobs, output, wall_time_s, aliases)
    results = write_report(output, env_ids, victims, settings, aliases, timing, trainings)
    statuses = grid.statuses_of(jobs, output)
    grid.write_json(
        output / "matrix.json",
        {
            "settings": asdict(settings),
            "victims": aliases,
            "trainings": {victim: {"victim": to, "scale": scale} for victim, (to, scale) in trainings.items()},
            "results_by_radius": results,
            "verdicts": frontier_verdicts(results),
            "jobs": statuses,
            "wall_time_s": wall_time_s,
        },
    )
    print((output / "matrix.md").read_text())
    grid.conclude("robustness", statuses, failures, signum)
    return results
