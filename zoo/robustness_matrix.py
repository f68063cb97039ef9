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
import inspect
import json
import math
import shutil
import time
from dataclasses import asdict, dataclass, field, fields, replace
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sb3_rmarl.robustness import evaluate_robustness
from sb3_rmarl.training import train_learned_attacker
from sb3_rmarl.wrappers import get_registration, is_cooperative
from sb3_rmarl.zoo import grid
from sb3_rmarl.zoo.attacks import attack_config
from sb3_rmarl.zoo.config import (
    HYPERPARAMS_DIR,
    PAPER_BUDGET_STEPS,
    VARIANTS_SECTION,
    algorithm_class,
    check_env_id,
    constructor_arguments,
    load_hyperparams,
    options_on,
    read_yaml,
)
from sb3_rmarl.zoo.driver import train_run
from sb3_rmarl.zoo.paper_report import ci95_of_difference, ci95_over_seeds, save_figure

# the attacks of the first matrices (d = 1): the worst case over them is what the new attacks are measured against
BASE_ATTACKS = ("clean", "noise", "uniform", "pgd-critic", "pgd-action", "learned", "chi-own", "chi-transfer")
NEW_ATTACKS = ("pgd-critic-strong", "search-critic", "search-action", "learned-sampled")
ATTACKS = (
    "clean",
    "noise",
    "uniform",
    "pgd-critic",
    "pgd-critic-strong",
    "pgd-action",
    "search-critic",
    "search-action",
    "learned",
    "learned-sampled",
    "chi-own",
    "chi-transfer",
)
ATTACK_LABELS = {
    "clean": "clean",
    "noise": "truncated normal",
    "uniform": "uniform",
    "pgd-critic": "PGD critic",
    "pgd-critic-strong": "PGD critic strong",
    "pgd-action": "PGD action",
    "search-critic": "search critic",
    "search-action": "search action",
    "learned": "learned attacker",
    "learned-sampled": "learned attacker (sampled victim)",
    "chi-own": "own chi*",
    "chi-transfer": "other seed's chi*",
    "message-zeroed": "message zeroed",
}
# probes, not attacks (no ball, in no worst case): what a victim reads from a named field of its observation, on
# the envs whose registration names it (speaker_listener's message); like the clean test, one per training
PROBES = ("message-zeroed",)
PROBE_FIELDS = {"message-zeroed": "message"}
# the attacks that follow the victim's gradients; every other attack uses only its outputs (or none of it)
GRADIENT_ATTACKS = ("pgd-critic", "pgd-critic-strong", "pgd-action")
# an attacker fitted to the sampled victim is an attack of the sampled tests only
SAMPLED_ONLY_ATTACKS = ("learned-sampled",)
REFERENCE_RMARL = "rmarl"  # the paper-faithful RMARL whose chi* the transfer attack uses
RECOMMENDED = "rmarl:robust"  # the configuration the bar is about (sb3_rmarl.rmarl.RECOMMENDED_OPTIONS)
DOMINANCE_REFERENCES = ("maddpg", "m3ddpg", REFERENCE_RMARL)
GAIN_MAX_RADIUS = 0.5  # at these radii and below the bar also asks for a gain over MADDPG's worst case
PAPER_RADIUS = 1.0  # the paper's d: job names without a radius tag are at this radius
# a learned attacker collects its transitions in this many envs side by side (batched where the victim trained
# on a batched env); grids started before --attacker-envs existed collected in one
ATTACKER_ENVS = 10
ATTACKER_ENVS_OF_OLDER_GRIDS = 1
TEST_ACTIONS = ("deterministic", "sampled")


def is_robust_victim(victim: str) -> bool:
    """Victims that train against their own adversary (RMARL and its variants)."""
    return victim.split(":")[0] == "rmarl"


# what no victim trained against: everything but clean and (RMARL) the victim's own chi*
UNSEEN_ATTACKS = tuple(attack for attack in ATTACKS if attack not in ("clean", "chi-own"))
BASE_UNSEEN_ATTACKS = tuple(attack for attack in BASE_ATTACKS if attack in UNSEEN_ATTACKS)


def transfer_attack(seeds: list[int], seed: int) -> str:
    """The test name of the transfer attack on ``seed``'s victims: the next seed's RMARL chi*, cyclically."""
    return f"chi-transfer:{seeds[(seeds.index(seed) + 1) % len(seeds)]}"


def mode_attacks(actions: str = "deterministic") -> tuple[str, ...]:
    """The matrix's attacks (clean included) in the tests of ``actions``."""
    return tuple(attack for attack in ATTACKS if actions == "sampled" or attack not in SAMPLED_ONLY_ATTACKS)


def victim_attacks(victim: str, actions: str = "deterministic") -> tuple[str, ...]:
    return tuple(attack for attack in mode_attacks(actions) if attack != "chi-own" or is_robust_victim(victim))


def env_probes(env_id: str) -> tuple[str, ...]:
    """The probes of ``env_id``: those whose field its registration names."""
    registration = get_registration(env_id)
    return tuple(probe for probe in PROBES if registration.fields_named(PROBE_FIELDS[probe]))


def probe_config(env_id: str, probe: str) -> dict[str, Any]:
    """The perturbation config of a probe: its field's entries zeroed."""
    return {"name": "ablation", "entries": get_registration(env_id).fields_named(PROBE_FIELDS[probe]), "value": 0.0}


def radius_key(radius: float) -> str:
    """How a radius is written in names and JSON keys: ``0.25``, ``1``."""
    return f"{radius:g}"


def radius_tag(radius: float) -> str:
    """The name tag of a radius: none at the paper's d = 1 (the names of the grids before radii)."""
    return "" if radius == PAPER_RADIUS else f"_d{radius_key(radius)}"


@cache
def reads_radius(victim: str) -> bool:
    """Whether the victim's training depends on the attack radius (its algorithm takes ``perturbation_radius``)."""
    return "perturbation_radius" in constructor_arguments(algorithm_class(victim.split(":")[0]))


def training_radius(victim: str, radius: float) -> float:
    """The radius key of the training a victim is attacked with at ``radius``: the radius itself for a victim
    trained per radius, the paper's d = 1 (one training) for a radius-free one."""
    return radius if reads_radius(victim) else PAPER_RADIUS


@dataclass
class MatrixSettings:
    """What every job of one matrix grid shares (stored in ``grid.json``, less what only chooses jobs)."""

    output: str
    seeds: list[int]
    budget: str = "paper"
    test_episodes: int = 500
    attacker_steps: int = 50_000
    radii: list[float] = field(default_factory=lambda: [PAPER_RADIUS])
    yaml_dir: str = ""
    threads: int = 1
    test_actions: tuple[str, ...] = ("deterministic",)  # chooses test jobs: a grid may grow by a mode
    # a grid's record without these is one made before they existed: tests in one env, attackers in one env
    test_envs: int = grid.TEST_ENVS_OF_OLDER_GRIDS
    attacker_envs: int = ATTACKER_ENVS_OF_OLDER_GRIDS

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MatrixSettings:
        """Settings from a ``matrix.json`` (or a ``grid.json`` with ``output`` and ``seeds`` added); those of a
        grid made before radii existed, with one ``"radius": 1.0``, read as ``radii`` ``[1.0]``."""
        data = dict(data)
        if "radius" in data:
            data.setdefault("radii", [float(data.pop("radius"))])
        unknown = sorted(set(data) - {item.name for item in fields(cls)})
        if unknown:
            raise ValueError(f"unknown robustness grid settings {unknown}")
        data["test_actions"] = tuple(data.get("test_actions", ("deterministic",)))
        return cls(**data)

    def yaml_path(self, algo: str) -> Path:
        return (Path(self.yaml_dir) if self.yaml_dir else HYPERPARAMS_DIR) / f"{algo}.yml"


@dataclass(frozen=True)
class MatrixJob:
    """A victim's training, a learned attacker's training, or a victim's test under one attack.

    ``radius``: a test's or an attacker's attack radius d; a training's radius key (:func:`training_radius`).
    ``actions``: a test's victim actions, one of :data:`TEST_ACTIONS`; for an attacker, how the victim acts
    while it trains. ``trained_as`` and ``training_scale``: an attacker's or a test's victim whose training is
    another victim's (:func:`shared_trainings`): that victim's training at ``training_scale`` times the radius.
    """

    kind: str  # "train", "attacker" or "test"
    env_id: str
    victim: str
    seed: int
    attack: str = ""
    actions: str = "deterministic"
    radius: float = PAPER_RADIUS
    trained_as: str = ""
    training_scale: float = 1.0

    @property
    def cell_name(self) -> str:
        """``<victim>[_d<radius>]_s<seed>``: the name of this victim, seed and radius."""
        return f"{self.victim.replace(':', '-')}{radius_tag(self.radius)}_s{self.seed}"

    @property
    def trained(self) -> MatrixJob:
        """The training whose model this job attacks (a training: itself)."""
        victim = self.trained_as or self.victim
        radius = training_radius(victim, self.radius * self.training_scale)
        return MatrixJob("train", self.env_id, victim, self.seed, radius=radius)

    @property
    def test_name(self) -> str:
        """``<cell>@<attack>``, with ``~sampled`` for sampled test actions (older grids' names stay valid)."""
        return f"{self.cell_name}@{self.attack}" + _mode_suffix(self.actions)

    @property
    def key(self) -> str:
        if self.kind == "test":
            return f"test:{self.env_id}/{self.test_name}"
        if self.kind == "attacker":
            return f"attacker:{self.env_id}/{self.cell_name}{_mode_suffix(self.actions)}"
        return f"train:{self.env_id}/{self.cell_name}"

    def run_dir(self, output: str | Path) -> Path:
        """The folder of the trained model (and RMARL's chi*)."""
        return Path(output) / "runs" / self.env_id / self.trained.cell_name

    def attacker_path(self, output: str | Path, actions: str, suffix: str = ".zip") -> Path:
        """The learned attacker of this victim, seed and radius fitted to ``actions``."""
        name = "attacker" if actions == "deterministic" else f"attacker_{actions}"
        return Path(output) / "runs" / self.env_id / self.cell_name / f"{name}{suffix}"

    def result_path(self, output: str | Path) -> Path:
        if self.kind == "train":
            return self.run_dir(output) / "train.json"
        if self.kind == "attacker":
            return self.attacker_path(output, self.actions, ".json")
        return Path(output) / "tests" / self.env_id / f"{self.test_name}.json"

    def requires(self) -> tuple[MatrixJob, ...]:
        if self.kind == "train":
            return ()
        attack = self.attack.split(":")[0]
        if self.kind == "attacker" or attack not in ("learned", "learned-sampled", "chi-transfer"):
            return (self.trained,)
        if attack != "chi-transfer":
            actions = "sampled" if attack == "learned-sampled" else "deterministic"
            return (self.trained, replace(self, kind="attacker", attack="", actions=actions))
        source = MatrixJob("test", self.env_id, REFERENCE_RMARL, self.transfer_from, radius=self.radius)
        return (self.trained, source.trained)

    @property
    def transfer_from(self) -> int:
        """For a chi-transfer test: the seed of the RMARL run whose chi* is used (``chi-transfer:<seed>``)."""
        return int(self.attack.split(":")[1]) if ":" in self.attack else self.seed

    def execute(self, settings: MatrixSettings) -> bool:
        if self.kind == "train":
            return self._train(settings)
        if self.kind == "attacker":
            return self._train_attacker(settings)
        return self._test(settings)

    def hyperparams(self, settings: MatrixSettings) -> dict[str, Any]:
        """What the victim's training uses (that of the training it shares, if it shares one): its YAML block,
        its variant, the grid's budget and, trained at another radius than d = 1, its YAML radius scaled by that
        radius (the module doc's rule)."""
        trained = self.trained
        algo, _, variant = trained.victim.partition(":")
        hyperparams = load_hyperparams(algo, self.env_id, settings.yaml_path(algo), variant or None)
        if settings.budget != "zoo":
            hyperparams["n_timesteps"] = PAPER_BUDGET_STEPS if settings.budget == "paper" else int(settings.budget)
        radius = trained.radius
        if radius != PAPER_RADIUS:  # at d = 1 the hyperparameters stay exactly the YAML's
            own = hyperparams.get("perturbation_radius", _default_radius(algo))
            hyperparams["perturbation_radius"] = float(own) * radius
        return hyperparams

    def _train(self, settings: MatrixSettings) -> bool:
        algo = self.victim.split(":")[0]
        hyperparams = self.hyperparams(settings)
        summary = train_run(self.run_dir(settings.output), algo, self.env_id, self.seed, hyperparams, settings.output)
        if summary is None:
            return False
        grid.write_json(self.result_path(settings.output), {"job": asdict(self), **summary})
        return True

    def _victim(self, settings: MatrixSettings):
        return algorithm_class(self.victim.split(":")[0]).load(self.run_dir(settings.output) / "model.zip")

    def _envs(self, settings: MatrixSettings) -> dict[str, Any]:
        """How the victim's env is built for its attackers and tests: its training's env options and, where it
        trained on a batched env, that env."""
        hyperparams = self.hyperparams(settings)
        return {"env_kwargs": hyperparams.get("env_kwargs"), "batched": bool(hyperparams.get("batched_env", False))}

    def _train_attacker(self, settings: MatrixSettings) -> bool:
        start = time.perf_counter()
        attacker = train_learned_attacker(
            self._victim(settings),
            self.env_id,
            self.radius,
            settings.attacker_steps,
            seed=30_000 + self.seed,
            deterministic=self.actions == "deterministic",
            n_envs=settings.attacker_envs,
            **self._envs(settings),
        )
        attacker.save(self.attacker_path(settings.output, self.actions))
        summary = {
            "job": asdict(self),
            "attacker_steps": settings.attacker_steps,
            "seconds": time.perf_counter() - start,
        }
        grid.write_json(self.result_path(settings.output), summary)
        return True

    def _test(self, settings: MatrixSettings) -> bool:
        start = time.perf_counter()
        name = self.attack.split(":")[0]
        if name in ("learned", "learned-sampled"):
            actions = "sampled" if name == "learned-sampled" else "deterministic"
            config = {"name": "learned_adversary", "path": str(self.attacker_path(settings.output, actions))}
        elif name == "chi-own":
            config = {"name": "learned_adversary", "path": str(self.run_dir(settings.output) / "chi.zip")}
        elif name in PROBES:
            config = probe_config(self.env_id, name)
        elif name == "chi-transfer":
            source = MatrixJob("test", self.env_id, REFERENCE_RMARL, self.transfer_from, radius=self.radius)
            config = {"name": "learned_adversary", "path": str(source.run_dir(settings.output) / "chi.zip")}
        else:
            config = attack_config("none" if name == "clean" else name, self.radius)
        report = evaluate_robustness(
            self._victim(settings),
            self.env_id,
            {name: config},
            settings.test_episodes,
            seed=20_000 + self.seed,
            deterministic=self.actions == "deterministic",
            n_envs=settings.test_envs,
            **self._envs(settings),
        )
        result = {"job": asdict(self), **asdict(report.results[0]), "wall_time_s": time.perf_counter() - start}
        grid.write_json(self.result_path(settings.output), result)
        return True


def job_seconds(job: MatrixJob, output: str | Path) -> float | None:
    """The seconds a finished job ran (a resumed training: every stint), ``None`` before it finished or where
    an older grid did not record them."""
    result = grid.read_result(job, output)
    if result is None:
        return None
    seconds = result.get("seconds" if job.kind == "attacker" else "wall_time_s")
    return None if seconds is None else float(seconds)


def _timing_group(job: MatrixJob, names: dict[str, str]) -> str:
    if job.kind == "train":
        return f"train {names.get(job.victim, job.victim)}"
    if job.kind == "attacker":
        return f"learned attacker, {job.actions} victim"
    return f"test {ATTACK_LABELS[job.attack.split(':')[0]]}"


def grid_timing(
    jobs: list[MatrixJob], output: str | Path, wall_time_s: float | None, aliases: dict[str, str] | None = None
) -> dict[str, Any]:
    """Per group of jobs (each victim's trainings, the attackers per victim mode, the tests per attack): jobs
    planned, finished, and the seconds of those that recorded them; and the grid's wall time so far.

    :param aliases: victim -> the victim whose runs it uses (:func:`run_victims`): trainings are named by the
        first victim that uses them.
    """
    names = shown_names(aliases)
    groups: dict[str, dict[str, Any]] = {}
    for job in jobs:
        group = groups.setdefault(_timing_group(job, names), {"planned": 0, "done": 0, "seconds": []})
        group["planned"] += 1
        if grid.is_done(job, output):
            group["done"] += 1
            seconds = job_seconds(job, output)
            if seconds is not None:
                group["seconds"].append(seconds)
    return {"groups": groups, "wall_time_s": wall_time_s}


def timing_markdown(timing: dict[str, Any]) -> list[str]:
    """The wall-time table of :func:`grid_timing`."""
    lines = [
        "## Wall time",
        "",
        "Seconds per finished job (one core and one torch thread each, beside the grid's other workers; a "
        "resumed training counts every stint) and their sum per group.",
        "",
        "| jobs | finished / planned | mean s per job | summed h |",
        "|---|---|---|---|",
    ]
    total = 0.0
    for name, group in timing["groups"].items():
        seconds = group["seconds"]
        total += sum(seconds)
        mean = f"{np.mean(seconds):.0f}" if seconds else "-"
        lines.append(f"| {name} | {group['done']} / {group['planned']} | {mean} | {sum(seconds) / 3600:.2f} |")
    done = sum(group["done"] for group in timing["groups"].values())
    planned = sum(group["planned"] for group in timing["groups"].values())
    summed = f"Job times summed: {total / 3600:.2f} h for {done} of {planned} jobs"
    if timing.get("wall_time_s") is not None:
        summed += f"; the grid's wall time so far (every run of it): {timing['wall_time_s'] / 3600:.2f} h"
    return [*lines, "", summed + ".", ""]


def _mode_suffix(actions: str) -> str:
    return "" if actions == "deterministic" else f"~{actions}"


def _default_radius(algo: str) -> float:
    """The algorithm's own default ``perturbation_radius`` (a YAML without the key trains with it)."""
    return float(inspect.signature(algorithm_class(algo)).parameters["perturbation_radius"].default)


def victim_test(
    env_id: str,
    victim: str,
    seed: int,
    attack: str,
    actions: str,
    radius: float,
    trainings: dict[str, tuple[str, float]] | None = None,
) -> MatrixJob:
    """The test of ``victim`` under ``attack`` at ``radius``: the clean test and the probes belong to the training
    (one of each for a radius-free victim at every radius, and one for the victims that share a training), every
    attack to its radius.

    :param trainings: victim -> the training it shares (:func:`shared_trainings`).
    """
    job = victim_job("test", env_id, victim, seed, trainings, attack, actions, radius)
    if attack not in ("clean", *PROBES):
        return job
    trained = job.trained
    return MatrixJob("test", env_id, trained.victim, seed, attack, actions, trained.radius)


def victim_job(
    kind: str,
    env_id: str,
    victim: str,
    seed: int,
    trainings: dict[str, tuple[str, float]] | None = None,
    attack: str = "",
    actions: str = "deterministic",
    radius: float = PAPER_RADIUS,
) -> MatrixJob:
    """An attacker or a test of ``victim``, attacking the training it shares where :func:`shared_trainings` says
    it shares one."""
    trained_as, scale = (trainings or {}).get(victim, ("", 1.0))
    return MatrixJob(kind, env_id, victim, seed, attack, actions, radius, trained_as, scale)


def check_radii(radii: list[float] | tuple[float, ...]) -> list[float]:
    """``radii`` as floats, refused unless they are positive, finite and distinct."""
    values = [float(radius) for radius in radii]
    if not values or not all(math.isfinite(radius) and radius > 0 for radius in values):
        raise ValueError(f"--radii must be positive numbers, got {list(radii)}")
    if len(set(values)) != len(values):
        raise ValueError(f"--radii has duplicates: {list(radii)}")
    return values


def plan_matrix(
    env_ids: list[str],
    victims: list[str],
    seeds: list[int],
    test_actions: tuple[str, ...] = ("deterministic",),
    radii: list[float] | tuple[float, ...] = (PAPER_RADIUS,),
    trainings: dict[str, tuple[str, float]] | None = None,
) -> list[MatrixJob]:
    """Trainings first (the reference RMARL too: its chi* is the transfer attack; a victim trained per radius
    once per radius; one that shares another's training (``trainings``, :func:`shared_trainings`) has none of
    its own), then attackers (every victim, seed and radius; fitted to the sampled victim too where the grid
    tests sampled actions), then tests (every attack at every radius, in each of ``test_actions``, and the
    env's probes)."""
    if len(seeds) < 2:
        raise ValueError("robustness needs at least 2 --seeds: the transfer attack uses another seed's chi*")
    unknown = [actions for actions in test_actions if actions not in TEST_ACTIONS]
    if unknown or not test_actions:
        raise ValueError(f"test actions must be some of {list(TEST_ACTIONS)}, got {list(test_actions)}")
    radii = check_radii(radii)
    trained_victims = list(dict.fromkeys([REFERENCE_RMARL, *victims]))
    trains = [
        victim_job("attacker", env, victim, seed, trainings, radius=radius).trained
        for env in env_ids
        for victim in trained_victims
        for radius in radii
        for seed in seeds
    ]
    attacker_modes = ["deterministic", *(["sampled"] if "sampled" in test_actions else [])]
    attackers = [
        victim_job("attacker", env, victim, seed, trainings, actions=actions, radius=radius)
        for env in env_ids
        for victim in victims
        for radius in radii
        for seed in seeds
        for actions in attacker_modes
    ]
    tests = []
    for actions in dict.fromkeys(test_actions):
        for env in env_ids:
            for victim in victims:
                for radius in radii:
                    for seed in seeds:
                        for attack in (*victim_attacks(victim, actions), *env_probes(env)):
                            name = transfer_attack(seeds, seed) if attack == "chi-transfer" else attack
                            tests.append(victim_test(env, victim, seed, name, actions, radius, trainings))
    return list(dict.fromkeys(trains + attackers + tests))  # a radius-free victim's one clean test, once


def run_victims(victims: list[str], settings: MatrixSettings, env_ids: list[str]) -> dict[str, str]:
    """Each victim -> the victim whose runs it uses: itself, or for a variant whose options are exactly an
    earlier variant's of the same YAML (``robust: *robust``), the first of them (one training, not two), and for
    one whose options change nothing, the algorithm itself.

    :param env_ids: the grid's scenarios: options are compared as they act on each of them
        (:func:`~sb3_rmarl.zoo.config.options_on`; ``decode_one_hot`` on an env without codes trains what the
        variant without it trains), and two variants share runs only where they train the same on all of them.
    """
    aliases = {}
    for victim in victims:
        algo, _, variant = victim.partition(":")
        aliases[victim] = victim
        if variant:
            variants = read_yaml(settings.yaml_path(algo)).get(VARIANTS_SECTION) or {}
            if variant not in variants:
                continue  # the zoo names the unknown variant when it is trained
            candidates = {"": {}, **variants}  # the algorithm's own options first: a variant may train just them
            same = [
                name
                for name, options in candidates.items()
                if all(options_on(options, env) == options_on(variants[variant], env) for env in env_ids)
            ]
            aliases[victim] = f"{algo}:{same[0]}" if same[0] else algo
    return aliases


def shared_trainings(victims: list[str], settings: MatrixSettings, env_ids: list[str]) -> dict[str, tuple[str, float]]:
    """Victim -> (victim, scale) for each variant whose hyperparameters differ from an earlier variant's of the
    same YAML (or from the algorithm's own) only by ``perturbation_radius``: under the training radius rule,
    its training at d IS that one's at ``scale * d`` (``scale``: the ratio of their YAML radii), so it trains
    nothing of its own; its attackers and tests stay its own, at d.

    ``rmarl:robust_half_radius`` at d = 0.5 attacks the training of ``rmarl:robust`` at d = 0.25: what a user
    who trains at half the threat radius gets, at no training of its own where the grid has that radius.

    :param victims: the grid's victims after :func:`run_victims` (no two with the same options).
    :param env_ids: hyperparameters are compared on each of them (:func:`~sb3_rmarl.zoo.config.options_on`);
        a training is shared only where it is the same on all of them, at one scale.
    """
    trainings = {}
    for victim in victims:
        algo, _, variant = victim.partition(":")
        if not variant or not reads_radius(algo):
            continue
        variants = read_yaml(settings.yaml_path(algo)).get(VARIANTS_SECTION) or {}
        if variant not in variants:
            continue  # the zoo names the unknown variant when it is trained
        for candidate in ("", *variants):
            if candidate == variant:
                break
            scales = {_radius_scale(algo, variant, candidate, env_id, settings) for env_id in env_ids}
            if len(scales) == 1 and None not in scales:
                trainings[victim] = (f"{algo}:{candidate}" if candidate else algo, scales.pop())
                break
    return trainings


def shown_names(aliases: dict[str, str] | None) -> dict[str, str]:
    """Run -> the name the report gives it: the first victim of :func:`run_victims`' ``aliases`` that uses it."""
    return {run: victim for victim, run in reversed(list((aliases or {}).items()))}


def shown_trainings(
    trainings: dict[str, tuple[str, float]], aliases: dict[str, str] | None
) -> dict[str, tuple[str, float]]:
    """``trainings`` under the names the report gives (the first victim of :func:`run_victims`' ``aliases`` that
    uses a run; a run no victim of the grid uses keeps its own name)."""
    names = shown_names(aliases)
    return {names.get(victim, victim): (names.get(to, to), scale) for victim, (to, scale) in trainings.items()}


def trained_alone(output: Path, victim: str, env_ids: list[str], settings: MatrixSettings) -> bool:
    """Whether ``output`` holds a finished training of ``victim`` under its own name, at any of the grid's
    scenarios, seeds and radii."""
    return any(
        grid.is_done(MatrixJob("train", env_id, victim, seed, radius=training_radius(victim, radius)), output)
        for env_id in env_ids
        for seed in settings.seeds
        for radius in settings.radii
    )


def _radius_scale(algo: str, variant: str, candidate: str, env_id: str, settings: MatrixSettings) -> float | None:
    """Where ``variant`` trains on ``env_id`` what ``candidate`` ("": the algorithm's own options) trains, but for
    its YAML radius: the ratio of the two radii; otherwise ``None``."""
    own, other = (
        dict(options_on(load_hyperparams(algo, env_id, settings.yaml_path(algo), name or None), env_id))
        for name in (variant, candidate)
    )
    default = _default_radius(algo)
    radius, other_radius = (float(options.pop("perturbation_radius", default)) for options in (own, other))
    return radius / other_radius if own == other else None


# ---------------------------------------------------------------------------------------------
# The report


def collect_matrix(
    output: Path,
    env_ids: list[str],
    victims: list[str],
    seeds: list[int],
    actions: str = "deterministic",
    radius: float = PAPER_RADIUS,
    aliases: dict[str, str] | None = None,
    trainings: dict[str, tuple[str, float]] | None = None,
) -> dict[str, Any]:
    """Per scenario and victim, for the tests in ``actions`` at ``radius``: each attack's mean and 95% CI over
    seeds (mpe2 and paper scale), the worst case over the unseen attacks and over the base attacks, how much
    each new attack lowers the latter, the gradient-masking mark and the clean cost against MADDPG.

    A cell is a result once every seed has finished it; the others are listed in the row's ``waiting``
    (attack -> seeds finished), and what needs them (a worst case, a verdict) is left out.

    :param aliases: victim -> the victim whose runs it uses (:func:`run_victims`); default: its own.
    :param trainings: victim -> the training it shares (:func:`shared_trainings`).
    """
    aliases = aliases or {}
    summary: dict[str, Any] = {}
    for env_id in env_ids:
        rows: dict[str, Any] = {}
        cooperative = is_cooperative(env_id)  # builds the env where its teams are a function of its agents
        for victim in victims:
            run_victim = aliases.get(victim, victim)
            attacks = victim_attacks(run_victim, actions)
            cells: dict[str, Any] = {}
            waiting: dict[str, int] = {}
            for attack in attacks:
                tests = []
                for seed in seeds:
                    name = transfer_attack(seeds, seed) if attack == "chi-transfer" else attack
                    test = victim_test(env_id, run_victim, seed, name, actions, radius, trainings)
                    result = grid.read_result(test, output)
                    if result is not None:
                        tests.append(result)
                if len(tests) < len(seeds):
                    waiting[attack] = len(tests)
                    continue
                cell = {"seeds": len(tests), **_over_seeds([test["mean"] for test in tests])}
                if tests[0].get("paper_mean") is not None:
                    paper = _over_seeds([test["paper_mean"] for test in tests])
                    cell.update(paper_mean=paper["mean"], paper_ci95=paper["ci95"])
                if not cooperative:  # the team sum hides which team gains and which loses
                    teams = tests[0]["team_means"]
                    cell["teams"] = {team: _over_seeds([test["team_means"][team] for test in tests]) for team in teams}
                cells[attack] = cell
            row: dict[str, Any] = {"cells": cells}
            if waiting:
                row["waiting"] = waiting
            _worst_cases(row, attacks)
            probe = victim_test(env_id, run_victim, 0, "message-zeroed", actions, radius, trainings)
            message = _message_use(output, env_id, probe, seeds, row)
            if message is not None:
                row["message_use"] = message
            rows[victim] = row
        reference = rows.get("maddpg", {}).get("cells", {}).get("clean")
        for row in rows.values():
            if reference is not None and "clean" in row["cells"]:
                row["clean_cost"] = _clean_cost(row["cells"]["clean"]["mean"], reference["mean"])
                if row is not rows.get("maddpg"):
                    row["clean_cost_ci95"] = _clean_cost_ci95(row["cells"]["clean"], reference)
                if "teams" in reference and "teams" in row["cells"]["clean"]:
                    row["team_clean_cost"] = {
                        team: _clean_cost(cell["mean"], reference["teams"][team]["mean"])
                        for team, cell in row["cells"]["clean"]["teams"].items()
                    }
        for victim, row in rows.items():
            if victim not in ("maddpg", REFERENCE_RMARL):
                for key, worst in (("outcome", "worst_unseen"), ("outcome_base", "worst_base")):
                    verdict = outcome_of(row, rows, worst)
                    if verdict is not None:
                        row[key] = verdict
                    team_verdicts = team_outcomes_of(row, rows, worst)
                    if team_verdicts:
                        row[f"team_{key}"] = team_verdicts
        summary[env_id] = rows
    return summary


def _message_use(
    output: Path, env_id: str, probe: MatrixJob, seeds: list[int], row: dict[str, Any]
) -> dict[str, Any] | None:
    """Where the env has a message: the victim's reward with the message zeroed (``probe``'s test, at each of
    ``seeds``), the message's value (clean minus zeroed, paired over seeds) and what the worst unseen attack
    leaves of it (worst unseen minus zeroed); ``uses`` and ``kept_under_attack``: that difference's 95% interval
    lies above zero."""
    if "message-zeroed" not in env_probes(env_id):
        return None
    tests = [grid.read_result(replace(probe, seed=seed), output) for seed in seeds]
    clean = row["cells"].get("clean")
    if clean is None or any(test is None for test in tests):
        return {"waiting": True}
    zeroed = [test["mean"] for test in tests]
    value = _over_seeds([a - b for a, b in zip(clean["per_seed"], zeroed)])
    use: dict[str, Any] = {"zeroed": _over_seeds(zeroed), "value": value, "uses": _above_zero(value)}
    worst = row.get("worst_unseen")
    if worst is not None:
        left = _over_seeds([a - b for a, b in zip(worst["per_seed"], zeroed)])
        use.update(left_under_attack=left, kept_under_attack=_above_zero(left))
    return use


def _above_zero(cell: dict[str, Any]) -> bool | None:
    """Whether a paired difference's 95% interval lies above zero (``None`` with one seed: no interval)."""
    return None if cell["ci95"] is None else cell["mean"] - cell["ci95"] > 0


def _worst_cases(row: dict[str, Any], attacks: tuple[str, ...]) -> None:
    """A row's worst cases (over the base and over all unseen attacks, each once all its cells are results),
    what each new attack lowers the base one by, and the gradient-masking mark."""
    cells = row["cells"]
    for key, candidates in (("worst_base", BASE_UNSEEN_ATTACKS), ("worst_unseen", UNSEEN_ATTACKS)):
        unseen = [attack for attack in candidates if attack in attacks]
        if unseen and all(attack in cells for attack in unseen):
            worst = min(unseen, key=lambda attack: cells[attack]["mean"])
            row[key] = {"attack": worst, **cells[worst]}
            if "teams" in cells.get("clean", {}):
                # each team's own worst attack (not necessarily the one that hurts the sum most)
                row[f"team_{key}"] = {
                    team: min(
                        ({"attack": attack, **cells[attack]["teams"][team]} for attack in unseen),
                        key=lambda cell: cell["mean"],
                    )
                    for team in cells["clean"]["teams"]
                }
    if "worst_base" in row:
        base = row["worst_base"]["mean"]
        row["new_attacks"] = {
            attack: {"mean": cells[attack]["mean"], "lowers_worst_by": max(0.0, base - cells[attack]["mean"])}
            for attack in NEW_ATTACKS
            if attack in cells
        }
    if "worst_unseen" not in row:
        return
    if "worst_base" in row:
        row["worst_lowered_by"] = row["worst_base"]["mean"] - row["worst_unseen"]["mean"]
    gradient = min(GRADIENT_ATTACKS, key=lambda attack: cells[attack]["mean"])
    row["gradient_worst"] = {"attack": gradient, **cells[gradient]}
    # masking's signature: an attack that never differentiates the victim does clearly better than every
    # attack that follows its gradients
    row["holds_only_against_gradient_attacks"] = row["worst_unseen"]["attack"] not in GRADIENT_ATTACKS and (
        clearly_better(cells[gradient], row["worst_unseen"])
    )


def collect_results(
    output: Path,
    env_ids: list[str],
    victims: list[str],
    settings: MatrixSettings,
    aliases: dict[str, str] | None,
    trainings: dict[str, tuple[str, float]] | None = None,
) -> dict[str, dict[str, Any]]:
    """:func:`collect_matrix` at every radius and in every test-action mode: radius key -> mode -> summary."""
    return {
        radius_key(radius): {
            actions: collect_matrix(output, env_ids, victims, settings.seeds, actions, radius, aliases, trainings)
            for actions in settings.test_actions
        }
        for radius in settings.radii
    }


def _over_seeds(values: list[float]) -> dict[str, Any]:
    """Per-seed values, their mean and the 95% CI of the mean over seeds."""
    per_seed = [float(value) for value in values]
    return {"per_seed": per_seed, "mean": float(np.mean(per_seed)), "ci95": ci95_over_seeds(per_seed)}


def clearly_better(better: dict[str, Any], worse: dict[str, Any]) -> bool:
    """Whether ``better``'s 95% interval over seeds lies wholly above ``worse``'s (the intervals do not
    overlap): the one test of "beyond the CIs" used throughout the report."""
    return better["mean"] - (better.get("ci95") or 0.0) > worse["mean"] + (worse.get("ci95") or 0.0)


# the bar a robust configuration must clear: more reward than MADDPG and than paper-RMARL
# under the worst unseen attack, at most this share of MADDPG's clean reward lost
MAX_CLEAN_COST = 0.05
OUTCOME_CRITERIA = ("beats_maddpg_worst_unseen", "beats_rmarl_worst_unseen", "clean_cost_at_most_5pct")


def _clean_cost(clean: float, reference: float) -> float:
    """The share of the reference's (MADDPG's) clean reward lost; rewards are negative: lower is worse."""
    return (reference - clean) / abs(reference)


def _clean_cost_ci95(clean: dict[str, Any], reference: dict[str, Any]) -> float | None:
    """The 95% half width of :func:`_clean_cost` over seeds: Welch's interval of the difference of the clean
    means, as a share of the reference's mean (taken as exact). Not :func:`paired_difference`: two victims'
    seed s share test episodes but not training, whose runs diverge, so their seeds do not pair."""
    half_width = ci95_of_difference(reference["per_seed"], clean["per_seed"])
    return None if half_width is None else half_width / abs(reference["mean"])


def _cost_text(cost: float, ci95: float | None) -> str:
    return f"{cost:+.1%}" if ci95 is None else f"{cost:+.1%} +- {ci95:.1%}"


def _verdict(worst: float, maddpg_worst: float, rmarl_worst: float, clean_cost: float) -> dict[str, bool]:
    passed = (worst > maddpg_worst, worst > rmarl_worst, clean_cost <= MAX_CLEAN_COST)
    verdict = dict(zip(OUTCOME_CRITERIA, passed))
    return {**verdict, "meets": all(verdict.values())}


def outcome_of(row: dict[str, Any], rows: dict[str, Any], worst: str = "worst_unseen") -> dict[str, Any] | None:
    """Whether a victim's row clears the bar, on the means over seeds; ``None`` while MADDPG's or
    paper-RMARL's worst case, or the row's own, is not measured yet.

    :param worst: the worst case judged: ``"worst_unseen"`` (every unseen attack) or ``"worst_base"`` (the
        first matrices' attacks, the verdicts those matrices gave).
    """
    references = [rows.get(name, {}).get(worst) for name in ("maddpg", REFERENCE_RMARL)]
    if row.get(worst) is None or row.get("clean_cost") is None or None in references:
        return None
    return _verdict(row[worst]["mean"], references[0]["mean"], references[1]["mean"], row["clean_cost"])


def team_outcomes_of(
    row: dict[str, Any], rows: dict[str, Any], worst: str = "worst_unseen"
) -> dict[str, dict[str, bool]]:
    """Competitive scenarios: the bar per team, each team's own worst attack (of ``worst``, as in
    :func:`outcome_of`) against MADDPG's and paper-RMARL's same team, its clean cost against MADDPG's same
    team; empty where anything is missing."""
    key = f"team_{worst}"
    references = [rows.get(name, {}).get(key) for name in ("maddpg", REFERENCE_RMARL)]
    if key not in row or "team_clean_cost" not in row or None in references:
        return {}
    return {
        team: _verdict(
            cell["mean"], references[0][team]["mean"], references[1][team]["mean"], row["team_clean_cost"][team]
        )
        for team, cell in row[key].items()
    }


def _frontier_point(row: dict[str, Any] | None) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """A row's (clean cell, worst unseen cell), or ``None`` while either is waiting."""
    if row is None or "clean" not in row["cells"] or "worst_unseen" not in row:
        return None
    return row["cells"]["clean"], row["worst_unseen"]


def frontier_verdict(rows: dict[str, Any], radius: float) -> dict[str, Any] | None:
    """The bar at one scenario and radius, for :data:`RECOMMENDED` (``None`` where it is not a victim):

    (a) not dominated by MADDPG, M3DDPG or paper-RMARL: none of them has both a clean and a worst unseen
        reward clearly better than its own (:func:`clearly_better`: the 95% intervals over seeds do not
        overlap);
    (b) at ``radius <= 0.5`` only: its worst unseen reward clearly better than MADDPG's, at a clean cost of
        at most 5% (on the means over seeds).

    Each criterion is ``True`` or ``False`` once decided (a criterion that fails on what is measured fails),
    ``None`` while a row it needs is waiting or absent from the grid (``absent``); ``meets`` is both.
    """
    if RECOMMENDED not in rows:
        return None
    own = _frontier_point(rows[RECOMMENDED])
    absent = [reference for reference in DOMINANCE_REFERENCES if reference not in rows]
    not_dominated_by: dict[str, bool | None] = {}
    for reference in DOMINANCE_REFERENCES:
        other = _frontier_point(rows.get(reference))
        if own is None or other is None:
            not_dominated_by[reference] = None
        else:
            not_dominated_by[reference] = not (clearly_better(other[0], own[0]) and clearly_better(other[1], own[1]))
    not_dominated = _all_of(list(not_dominated_by.values()))
    verdict: dict[str, Any] = {
        "victim": RECOMMENDED,
        "absent": absent,
        "not_dominated_by": not_dominated_by,
        "not_dominated": not_dominated,
        "gain_applies": radius <= GAIN_MAX_RADIUS,
    }
    gain: bool | None = True
    if radius <= GAIN_MAX_RADIUS:
        maddpg = _frontier_point(rows.get("maddpg"))
        beats = None if own is None or maddpg is None else clearly_better(own[1], maddpg[1])
        cost = rows[RECOMMENDED].get("clean_cost")
        cheap = None if cost is None else cost <= MAX_CLEAN_COST
        gain = _all_of([beats, cheap])
        verdict.update(
            beats_maddpg_worst_unseen=beats,
            clean_cost=cost,
            clean_cost_ci95=rows[RECOMMENDED].get("clean_cost_ci95"),
            clean_cost_at_most_5pct=cheap,
            gain=gain,
        )
    verdict["meets"] = _all_of([not_dominated, gain])
    return verdict


def _all_of(values: list[bool | None]) -> bool | None:
    """``False`` if any is ``False``, else ``None`` if any is undecided, else ``True``."""
    if False in values:
        return False
    return None if None in values else True


def frontier_verdicts(results: dict[str, dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """:func:`frontier_verdict` of every mode, scenario and radius of :func:`collect_results`' output:
    mode -> scenario -> radius key -> verdict."""
    verdicts: dict[str, dict[str, dict[str, Any]]] = {}
    for key, by_mode in results.items():
        for actions, summary in by_mode.items():
            for env_id, rows in summary.items():
                verdict = frontier_verdict(rows, float(key))
                if verdict is not None:
                    verdicts.setdefault(actions, {}).setdefault(env_id, {})[key] = verdict
    return verdicts


def threat_pick(rows: dict[str, Any]) -> dict[str, Any] | None:
    """What the measured frontier says to pick at one scenario and radius, among the victims of the grid:

    - ``cheap``: of the victims whose clean cost is at most :data:`MAX_CLEAN_COST` (on the means; MADDPG's own
      is 0, so there is always one), the one with the highest mean worst unseen reward;
    - ``most_robust``: the victim with the highest mean worst unseen reward, whatever its clean cost;

    each with its worst unseen cell, its clean cost and whether that worst case is clearly above MADDPG's
    (:func:`clearly_better`); ``waiting``: the victims whose clean or worst unseen cell still waits, left out (a
    pick so far, which one of them may beat). ``None`` while MADDPG is not a victim or waits itself.
    """
    waiting = [name for name, row in rows.items() if _frontier_point(row) is None or "clean_cost" not in row]
    if "maddpg" not in rows or "maddpg" in waiting:
        return None
    rows = {name: row for name, row in rows.items() if name not in waiting}
    maddpg_worst = rows["maddpg"]["worst_unseen"]

    def best(victims: list[str]) -> dict[str, Any]:
        victim = max(victims, key=lambda name: rows[name]["worst_unseen"]["mean"])
        row = rows[victim]
        return {
            "victim": victim,
            "worst_unseen": row["worst_unseen"],
            "clean_cost": row["clean_cost"],
            "clean_cost_ci95": row.get("clean_cost_ci95"),
            "clearly_above_maddpg": victim != "maddpg" and clearly_better(row["worst_unseen"], maddpg_worst),
        }

    cheap = [victim for victim, row in rows.items() if row["clean_cost"] <= MAX_CLEAN_COST]
    return {"cheap": best(cheap), "most_robust": best(list(rows)), "waiting": waiting}


def pick_text(pick: dict[str, Any]) -> str:
    """The advice of a :func:`threat_pick`: a robust victim only where its worst case is clearly better."""
    cheap, robust = pick["cheap"], pick["most_robust"]
    if cheap["clearly_above_maddpg"]:
        text = f"{cheap['victim']} (a clearly better worst case at most {MAX_CLEAN_COST:.0%} clean cost)"
    elif robust["clearly_above_maddpg"]:
        cost = _cost_text(robust["clean_cost"], robust["clean_cost_ci95"])
        text = f"{robust['victim']} if its worst case is worth {cost} of clean reward, else maddpg"
    else:
        text = "maddpg (no victim's worst case is clearly above its)"
    waiting = pick.get("waiting")
    return f"{text}; so far: {', '.join(waiting)} waiting" if waiting else text


def frontier_overview_markdown(grids: dict[str, dict[str, dict[str, Any]]]) -> str:
    """One page over several grids (name -> :func:`collect_results`' output, e.g. one grid per scenario): per
    test-action mode, the bar's verdict (:func:`frontier_verdict`) and what to pick (:func:`threat_pick`) at
    every scenario and radius, radii ascending."""
    points = [
        (actions, env_id, float(key), rows)
        for results in grids.values()
        for key, by_mode in results.items()
        for actions, summary in by_mode.items()
        for env_id, rows in summary.items()
    ]
    modes = list(dict.fromkeys(actions for actions, *_ in points))
    lines = [
        "# The clean-vs-worst-case frontier: every scenario and radius",
        "",
        f"Per scenario and attack radius d: {RECOMMENDED}'s bar ((a) not dominated by "
        f"{', '.join(DOMINANCE_REFERENCES)}: none has both a clearly better clean and a clearly better worst "
        f"unseen reward; (b) at d <= {GAIN_MAX_RADIUS:g} only: a worst unseen reward clearly above MADDPG's at a "
        f"clean cost of at most {MAX_CLEAN_COST:.0%}), and what the measured points say to pick: of the victims "
        f"within {MAX_CLEAN_COST:.0%} of MADDPG's clean reward (means), the one with the best worst unseen reward; "
        "the victim with the best worst unseen reward of all and its clean cost; a robust victim is advised only "
        "where its worst case is clearly above MADDPG's (the 95% intervals over seeds do not overlap); a pick "
        "made before every victim has finished says which still wait (one of them may beat it). Rewards: "
        "team sum, mpe2 scale, mean over seeds +- 95% CI.",
        "",
    ]
    for actions in modes:
        mode_text = _TEST_ACTIONS_SUFFIX[actions]
        chosen = sorted((point for point in points if point[0] == actions), key=lambda point: point[1:3])
        lines += [
            f"## The bar per scenario and radius ({RECOMMENDED}{mode_text})",
            "",
            f"| scenario | d | {RECOMMENDED} clean | {RECOMMENDED} worst unseen | maddpg clean | maddpg worst unseen "
            "| (a) not dominated | (b) worst unseen clearly above MADDPG's | clean cost | meets the bar |",
            "|---" * 10 + "|",
        ]
        for _, env_id, radius, rows in chosen:
            verdict = frontier_verdict(rows, radius)
            if verdict is None:
                continue
            own, maddpg = rows[RECOMMENDED], rows.get("maddpg", {"cells": {}})
            cost = own.get("clean_cost")
            gain = [
                _mark(verdict["beats_maddpg_worst_unseen"])
                if verdict["gain_applies"]
                else f"n/a (d > {GAIN_MAX_RADIUS:g})",
                "waiting" if cost is None else _cost_text(cost, own.get("clean_cost_ci95")),
            ]
            cells = [
                text
                for victim_row in (own, maddpg)
                for text in (
                    _format(victim_row["cells"].get("clean"), missing="waiting"),
                    _worst_text(victim_row.get("worst_unseen")),
                )
            ]
            row = [env_id, f"{radius:g}", *cells, _mark(verdict["not_dominated"]), *gain, _mark(verdict["meets"])]
            lines.append("| " + " | ".join(row) + " |")
        lines += [
            "",
            f"## What to pick at each threat radius{mode_text}",
            "",
            f"| scenario | d | best worst case within {MAX_CLEAN_COST:.0%} clean cost | its worst unseen | its clean "
            "cost | most robust | its worst unseen | its clean cost | pick |",
            "|---" * 9 + "|",
        ]
        for _, env_id, radius, rows in chosen:
            pick = threat_pick(rows)
            if pick is None:
                lines.append(f"| {env_id} | {radius:g} |" + " waiting |" * 7)
                continue
            cells = [
                text
                for entry in (pick["cheap"], pick["most_robust"])
                for text in (
                    entry["victim"],
                    _worst_text(entry["worst_unseen"]),
                    _cost_text(entry["clean_cost"], entry["clean_cost_ci95"]),
                )
            ]
            lines.append("| " + " | ".join([env_id, f"{radius:g}", *cells, pick_text(pick)]) + " |")
        lines.append("")
    return "\n".join(lines)


# what a mode's section headers add (the deterministic tables keep the headers they had before the modes)
_TEST_ACTIONS_SUFFIX = {
    "deterministic": "",
    "sampled": ", sampled test actions (Gumbel-Softmax, the authors' protocol)",
}


def matrix_markdown(
    results: dict[str, dict[str, Any]],
    settings: MatrixSettings,
    timing: dict[str, Any] | None = None,
    trainings: dict[str, tuple[str, float]] | None = None,
) -> str:
    """The report of :func:`collect_results`' output (radius key -> test-action mode -> summary): the bar's
    verdict per scenario and radius, then per radius and mode the tables of every scenario, then the wall
    times of :func:`grid_timing` where given. ``trainings``: the victims that share a training
    (:func:`shown_trainings`), said in the header."""
    modes = list(dict.fromkeys(actions for by_mode in results.values() for actions in by_mode))
    radii = ", ".join(results)
    base = ", ".join(ATTACK_LABELS[attack] for attack in BASE_UNSEEN_ATTACKS)
    lines = [
        "# Robustness matrix: attacks the models never trained against, at every radius",
        "",
        f"Budget {settings.budget}; seeds {settings.seeds}; {settings.test_episodes} test episodes per seed, "
        f"attack, radius and test-action mode ({', '.join(modes)}), played in {settings.test_envs} env(s) side by "
        f"side; radii d = {radii}; learned attackers {settings.attacker_steps} steps collected in "
        f"{settings.attacker_envs} env(s) ('learned attacker': trained against the deterministic victim; "
        "'(sampled victim)': against its sampled actions). Victims whose training reads the radius (RMARL and "
        "its variants) are trained at every radius with perturbation_radius = d times their YAML radius; the "
        "others once. Cells: mean over seeds +- 95% CI (Student t over seeds); 'waiting': not every seed's "
        "test has run yet (k/n: seeds finished). 'worst unseen' = the lowest mean over every attack except "
        f"clean and the victim's own chi*; 'worst, base attacks' = the same over the first matrices' attacks "
        f"({base}); 'clean cost' = share of MADDPG's clean reward lost (+- the 95% half width of Welch's interval "
        "of the two clean means over seeds, as a share of MADDPG's: whether the seeds resolve the 5% of the bar, "
        "which is judged on the means). 'Clearly better' = the 95% intervals do not overlap.",
        "",
    ]
    if trainings:
        shared = "; ".join(
            f"{victim} at d: {trained_as} trained at {scale:g} d" for victim, (trained_as, scale) in trainings.items()
        )
        lines += [
            "Victims that differ from another only by their YAML radius attack that victim's training at their own "
            f"training radius (no training of their own; their attackers and tests are theirs, at d): {shared}.",
            "",
        ]
    verdicts = frontier_verdicts(results)
    for actions, by_env in verdicts.items():
        for env_id, by_radius in by_env.items():
            lines += _verdict_markdown(env_id, by_radius, _TEST_ACTIONS_SUFFIX[actions])
    for actions in modes:
        env_ids = dict.fromkeys(env_id for by_mode in results.values() for env_id in by_mode.get(actions, {}))
        for env_id in env_ids:
            lines += _message_markdown(
                env_id, {key: by_mode[actions][env_id] for key, by_mode in results.items()}, actions
            )
    for key, by_mode in results.items():
        for actions, summary in by_mode.items():
            lines += _summary_markdown(summary, key, actions, len(settings.seeds))
    if timing is not None:
        lines += timing_markdown(timing)
    return "\n".join(lines)


def _message_markdown(env_id: str, rows_by_radius: dict[str, dict[str, Any]], actions: str) -> list[str]:
    """Does each victim use the message, and what of its value does the worst unseen attack leave?"""
    uses = [row.get("message_use") for rows in rows_by_radius.values() for row in rows.values()]
    if not any(use is not None and not use.get("waiting") for use in uses):
        return []  # no probe has run yet (a grid made before them shows no table)
    lines = [
        f"## {env_id}: does each victim use the message?{' (sampled test actions)' if actions == 'sampled' else ''}",
        "",
        "The team reward with the listener's message zeroed (its observation's message entries set to 0) against "
        "clean, per victim and radius (a radius-free victim's training is one: the same numbers at every radius). "
        "Message value = clean minus zeroed, paired over seeds [95% CI]; 'uses it': that interval lies above zero. "
        "Left under attack = worst unseen minus zeroed: above zero, the worst attack inside the ball leaves some of "
        "the message's value ('keeps it'); at or below, the attack is as bad as having no message.",
        "",
        "| victim | d | clean | message zeroed | message value | uses it | worst unseen | left under attack "
        "| keeps it |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for key, rows in rows_by_radius.items():
        for victim, row in rows.items():
            use = row.get("message_use")
            if use is None:
                continue
            clean = _format(row["cells"].get("clean"))
            worst = _worst_text(row.get("worst_unseen"))
            if use.get("waiting"):
                lines.append(
                    f"| {victim} | {key} | {clean} | waiting | waiting | waiting | {worst} | waiting | waiting |"
                )
                continue
            left = use.get("left_under_attack")
            cells = [
                victim,
                key,
                clean,
                _format(use["zeroed"]),
                _format(use["value"]),
                _mark(use["uses"], "n/a (one seed)"),
                worst,
                "waiting" if left is None else _format(left),
                "waiting" if left is None else _mark(use["kept_under_attack"], "n/a (one seed)"),
            ]
            lines.append("| " + " | ".join(cells) + " |")
    return [*lines, ""]


def _verdict_markdown(env_id: str, by_radius: dict[str, dict[str, Any]], mode_text: str) -> list[str]:
    references = " | ".join(f"not dominated by {name}" for name in DOMINANCE_REFERENCES)
    lines = [
        f"## {env_id}: the bar at every radius ({RECOMMENDED}{mode_text})",
        "",
        f"(a) {RECOMMENDED} is not dominated: none of {', '.join(DOMINANCE_REFERENCES)} has both a clearly better "
        f"clean and a clearly better worst unseen reward; (b) at d <= {GAIN_MAX_RADIUS:g} only: its worst unseen "
        f"reward is clearly better than MADDPG's, with a clean cost of at most {MAX_CLEAN_COST:.0%} (means).",
        "",
        f"| d | {references} | (a) not dominated | (b) worst unseen clearly above MADDPG's | clean cost "
        "| (b) met | meets the bar |",
        "|---" * (len(DOMINANCE_REFERENCES) + 6) + "|",
    ]
    for key, verdict in by_radius.items():
        marks = [
            "not in the grid" if name in verdict["absent"] else _mark(verdict["not_dominated_by"][name])
            for name in DOMINANCE_REFERENCES
        ]
        if verdict["gain_applies"]:
            cost = verdict["clean_cost"]
            cost_text = "waiting" if cost is None else _cost_text(cost, verdict.get("clean_cost_ci95"))
            gain = [_mark(verdict["beats_maddpg_worst_unseen"]), cost_text]
            gain.append(_mark(verdict["gain"]))
        else:
            gain = [f"n/a (d > {GAIN_MAX_RADIUS:g})"] * 3
        # a verdict short of a reference victim stays open for good, not until a job runs
        open_text = f"open ({', '.join(verdict['absent'])} not in the grid)" if verdict["absent"] else "waiting"
        row = [key, *marks, _mark(verdict["not_dominated"], open_text), *gain, _mark(verdict["meets"], open_text)]
        lines.append("| " + " | ".join(row) + " |")
    return [*lines, ""]


def _mark(value: bool | None, undecided: str = "waiting") -> str:
    return undecided if value is None else ("yes" if value else "no")


def _summary_markdown(summary: dict[str, Any], key: str, actions: str, n_seeds: int) -> list[str]:
    mode_text = _TEST_ACTIONS_SUFFIX[actions]
    attacks = mode_attacks(actions)
    lines: list[str] = []
    for env_id, rows in summary.items():
        for scale in ("mpe2", "paper"):
            value, ci_key = ("mean", "ci95") if scale == "mpe2" else ("paper_mean", "paper_ci95")
            if scale == "paper" and not any(value in cell for row in rows.values() for cell in row["cells"].values()):
                continue
            header = [
                "victim",
                *[ATTACK_LABELS[attack] for attack in attacks],
                "worst, base attacks",
                "worst unseen",
                "clean cost",
            ]
            lines += [
                f"## {env_id}, d = {key} ({scale} scale{mode_text})",
                "",
                "| " + " | ".join(header) + " |",
                "|---" * len(header) + "|",
            ]
            for victim, row in rows.items():
                cells = [_cell_text(row, attack, value, ci_key, n_seeds) for attack in attacks]
                worst = [_worst_text(row.get(name), value, ci_key) for name in ("worst_base", "worst_unseen")]
                cost = row.get("clean_cost")
                # no clean cost without MADDPG in the grid; waiting while a clean test is
                cost_text = (
                    ("waiting" if "maddpg" in rows else "-")
                    if cost is None
                    else _cost_text(cost, row.get("clean_cost_ci95"))
                )
                lines.append(f"| {victim} | " + " | ".join([*cells, *worst, cost_text]) + " |")
            lines.append("")
        lines += _new_attacks_markdown(env_id, rows, key, actions)
        for outcome, over in (("outcome", "worst unseen"), ("outcome_base", "worst over the base attacks")):
            verdicts = {victim: row[outcome] for victim, row in rows.items() if outcome in row}
            if not verdicts:
                continue
            lines += [
                f"## {env_id}, d = {key}: the bar on the means ({over} above MADDPG's and paper-RMARL's, "
                f"clean cost <= {MAX_CLEAN_COST:.0%}; means over seeds{mode_text})",
                "",
                f"| victim | beats MADDPG's {over} | beats paper-RMARL's | clean cost <= 5% | meets the bar |",
                "|---|---|---|---|---|",
            ]
            for victim, verdict in verdicts.items():
                lines.append(f"| {victim} | " + " | ".join(_marks(verdict)) + " |")
            lines.append("")
        lines += _teams_markdown(env_id, rows, key, actions, n_seeds)
        for outcome, over in (("team_outcome", "worst unseen"), ("team_outcome_base", "worst over the base attacks")):
            team_verdicts = {victim: row[outcome] for victim, row in rows.items() if outcome in row}
            if not team_verdicts:
                continue
            lines += [
                f"## {env_id}, d = {key}: the bar per team (each team's own {over} and clean reward against "
                f"the same team of MADDPG and paper-RMARL; means over seeds{mode_text}). Both teams are the "
                "victim's policies and both are attacked, so a team's reward also depends on how the other team "
                "plays.",
                "",
                f"| victim | team | beats MADDPG's {over} | beats paper-RMARL's | clean cost <= 5% "
                "| clean cost | meets the bar |",
                "|---|---|---|---|---|---|---|",
            ]
            for victim, verdicts_by_team in team_verdicts.items():
                for team, verdict in verdicts_by_team.items():
                    marks = _marks(verdict)
                    cost = rows[victim]["team_clean_cost"][team]
                    lines.append(f"| {victim} | {team} | " + " | ".join(marks[:-1]) + f" | {cost:+.1%} | {marks[-1]} |")
            lines.append("")
    return lines


def _cell_text(row: dict[str, Any], attack: str, key: str, ci_key: str, n: int) -> str:
    if attack in row["cells"]:
        return _format(row["cells"][attack], key, ci_key)
    finished = row.get("waiting", {}).get(attack)
    if finished is None:
        return "-"  # not an attack on this victim (a chi* of its own)
    return "waiting" if finished == 0 else f"waiting ({finished}/{n} seeds)"


def _worst_text(worst: dict[str, Any] | None, key: str = "mean", ci_key: str = "ci95") -> str:
    return "waiting" if worst is None else f"{_format(worst, key, ci_key)} ({ATTACK_LABELS[worst['attack']]})"


def _new_attacks_markdown(env_id: str, rows: dict[str, Any], key: str, actions: str) -> list[str]:
    """What each new attack does to each victim's worst case over the base attacks, and the masking mark."""
    new = [attack for attack in NEW_ATTACKS if attack in mode_attacks(actions)]
    header = [
        "victim",
        "worst, base attacks",
        *[f"{ATTACK_LABELS[attack]} (lowers it by)" for attack in new],
        "worst unseen",
        "lowered by",
        "holds only against gradient attacks",
    ]
    lines = [
        f"## {env_id}, d = {key}: the new attacks against each victim's worst case over the base attacks "
        f"(mpe2 scale{_TEST_ACTIONS_SUFFIX[actions]})",
        "",
        "'holds only against gradient attacks': its worst unseen attack never differentiates the victim and is "
        "clearly below every gradient attack (PGD critic, PGD critic strong, PGD action): the signature of "
        "gradient masking.",
        "",
        "| " + " | ".join(header) + " |",
        "|---" * len(header) + "|",
    ]
    for victim, row in rows.items():
        cells = []
        for attack in new:
            effect = row.get("new_attacks", {}).get(attack)
            if attack not in row["cells"]:
                cells.append("waiting")
            elif effect is None:  # measured, but the worst case it is compared with is waiting
                cells.append(f"{row['cells'][attack]['mean']:.1f} (waiting)")
            else:
                cells.append(f"{effect['mean']:.1f} ({effect['lowers_worst_by']:.1f})")
        lowered = row.get("worst_lowered_by")
        masking = row.get("holds_only_against_gradient_attacks")
        if masking is None:
            masked = "waiting"
        elif masking:
            gradient = row["gradient_worst"]
            masked = f"yes ({ATTACK_LABELS[gradient['attack']]}: {_format(gradient, 'mean', 'ci95')})"
        else:
            masked = "no"
        row_cells = [
            _worst_text(row.get("worst_base"), "mean", "ci95"),
            *cells,
            _worst_text(row.get("worst_unseen"), "mean", "ci95"),
            "waiting" if lowered is None else f"{lowered:.1f}",
            masked,
        ]
        lines.append(f"| {victim} | " + " | ".join(row_cells) + " |")
    return [*lines, ""]


def _marks(verdict: dict[str, bool]) -> list[str]:
    return ["yes" if verdict[key] else "no" for key in (*OUTCOME_CRITERIA, "meets")]


def _teams_markdown(env_id: str, rows: dict[str, Any], key: str, actions: str, n_seeds: int) -> list[str]:
    """Competitive scenarios: each team's own reward per attack, its own worst unseen attack, and its
    clean reward against MADDPG's same team (a difference: a team's reward may be near zero)."""
    teamed = {victim: row for victim, row in rows.items() if "teams" in row["cells"].get("clean", {})}
    if not teamed:
        return []
    attacks = mode_attacks(actions)
    worst_columns = ["worst, base attacks", "worst unseen"]
    header = ["victim", "team", *[ATTACK_LABELS[attack] for attack in attacks], *worst_columns, "clean vs MADDPG"]
    lines = [
        f"## {env_id}, d = {key}: per team (mpe2 scale{_TEST_ACTIONS_SUFFIX[actions]}; the tables above score "
        "the sum of both teams)",
        "",
        "| " + " | ".join(header) + " |",
        "|---" * len(header) + "|",
    ]
    maddpg_clean = rows.get("maddpg", {}).get("cells", {}).get("clean", {}).get("teams", {})
    for victim, row in teamed.items():
        for team, clean_cell in row["cells"]["clean"]["teams"].items():
            cells = []
            for attack in attacks:
                cell = row["cells"].get(attack, {}).get("teams", {}).get(team)
                cells.append(_cell_text(row, attack, "mean", "ci95", n_seeds) if cell is None else _format(cell))
            worst = [_worst_text(row.get(f"team_{name}", {}).get(team)) for name in ("worst_base", "worst_unseen")]
            change = "-" if team not in maddpg_clean else f"{clean_cell['mean'] - maddpg_clean[team]['mean']:+.1f}"
            lines.append(f"| {victim} | {team} | " + " | ".join([*cells, *worst, change]) + " |")
    return [*lines, ""]


def _format(cell: dict[str, Any] | None, key: str = "mean", ci_key: str = "ci95", missing: str = "-") -> str:
    if cell is None or key not in cell:
        return missing
    ci = cell.get(ci_key)
    return f"{cell[key]:.1f}" + ("" if ci is None else f" +- {ci:.1f}")


def _pyplot():
    import matplotlib  # an optional dependency (extra "extra"), for the figures only

    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    return plt


def plot_matrix(summary: dict[str, Any], path: Path, actions: str = "deterministic", radius: float = 1.0) -> Path:
    """Grouped bars per attack (one bar per victim, 95% CI over seeds), one panel per scenario."""
    plt = _pyplot()
    attacks = mode_attacks(actions)
    figure, axes = plt.subplots(len(summary), 1, figsize=(13, 4.2 * len(summary)), squeeze=False)
    for axis, (env_id, rows) in zip(axes[:, 0], summary.items()):
        width = 0.8 / max(len(rows), 1)
        for index, (victim, row) in enumerate(rows.items()):
            means = [row["cells"].get(attack, {}).get("mean", np.nan) for attack in attacks]
            errors = [row["cells"].get(attack, {}).get("ci95") or 0.0 for attack in attacks]
            axis.bar(np.arange(len(attacks)) + index * width, means, width, yerr=errors, label=victim, capsize=2)
        axis.set_xticks(np.arange(len(attacks)) + 0.4 - width / 2, [ATTACK_LABELS[a] for a in attacks], rotation=20)
        title = f"{env_id}: robustness under unseen attacks at d = {radius:g} ({actions} test actions)"
        axis.set(ylabel="test team reward (mpe2 scale)", title=title)
        axis.legend(fontsize=8)
    return save_figure(figure, path)


def plot_frontier(by_radius: dict[str, dict[str, Any]], path: Path, actions: str = "deterministic") -> Path | None:
    """The clean-vs-worst-case frontier, one panel per scenario: x the clean team reward, y the worst unseen
    team reward, one point per victim and radius with 95% CI bars over seeds, each victim's radii joined and
    labelled with d; victims and radii still waiting are named under the panel. ``None`` (no file) while no
    point is measured.

    :param by_radius: radius key -> :func:`collect_matrix`'s summary (one test-action mode).
    """
    env_ids = list(dict.fromkeys(env_id for summary in by_radius.values() for env_id in summary))
    # every victim's series in the order of the report's rows, whichever of its radii is measured first
    points: dict[str, dict[str, list[tuple[float, dict, dict]]]] = {
        env_id: {victim: [] for summary in by_radius.values() for victim in summary.get(env_id, {})}
        for env_id in env_ids
    }
    waiting: dict[str, list[str]] = {env_id: [] for env_id in env_ids}
    for key in sorted(by_radius, key=float):
        for env_id, rows in by_radius[key].items():
            for victim, row in rows.items():
                point = _frontier_point(row)
                if point is None:
                    waiting[env_id].append(f"{victim} d={key}")
                else:
                    points[env_id][victim].append((float(key), *point))
    if not any(series for by_victim in points.values() for series in by_victim.values()):
        return None
    plt = _pyplot()
    figure, axes = plt.subplots(len(env_ids), 1, figsize=(8, 6 * len(env_ids)), squeeze=False)
    for axis, env_id in zip(axes[:, 0], env_ids):
        for victim, series in points[env_id].items():
            if not series:
                continue
            x = [clean["mean"] for _, clean, _ in series]
            y = [worst["mean"] for _, _, worst in series]
            xerr = [clean.get("ci95") or 0.0 for _, clean, _ in series]
            yerr = [worst.get("ci95") or 0.0 for _, _, worst in series]
            (line,) = axis.plot(x, y, marker="o", label=victim)
            axis.errorbar(x, y, xerr=xerr, yerr=yerr, fmt="none", ecolor=line.get_color(), capsize=3, alpha=0.6)
            for radius, x_value, y_value in zip((radius for radius, _, _ in series), x, y):
                axis.annotate(
                    f"d={radius:g}", (x_value, y_value), textcoords="offset points", xytext=(4, 4), fontsize=7
                )
        title = f"{env_id}: clean vs worst unseen reward ({actions} test actions)"
        axis.set(xlabel="clean team reward (mpe2 scale)", ylabel="worst unseen team reward (mpe2 scale)", title=title)
        if waiting[env_id]:
            note = "waiting: " + ", ".join(waiting[env_id])
            axis.text(0.0, -0.12, note, transform=axis.transAxes, fontsize=7, va="top", wrap=True)
        axis.legend(fontsize=8)
    return save_figure(figure, path)


# ---------------------------------------------------------------------------------------------
# Command line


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
