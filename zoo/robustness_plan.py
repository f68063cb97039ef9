"""The robustness grid's plan: its attacks, its settings, its jobs (train, attacker, test) and how they run, and
which victims share a training. The rules (test-action modes, the training-radius rule, shared trainings, job
names per radius) are those of the ``robustness`` command (:mod:`sb3_rmarl.zoo.robustness_matrix`)."""

from __future__ import annotations

import inspect
import math
import time
from dataclasses import asdict, dataclass, field, fields, replace
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from sb3_rmarl.robustness import evaluate_robustness
from sb3_rmarl.training import train_learned_attacker
from sb3_rmarl.wrappers import get_registration
from sb3_rmarl.zoo import grid
from sb3_rmarl.zoo.attacks import attack_config
from sb3_rmarl.zoo.config import (
    HYPERPARAMS_DIR,
    PAPER_BUDGET_STEPS,
    VARIANTS_SECTION,
    algorithm_class,
    constructor_arguments,
    load_hyperparams,
    options_on,
    read_yaml,
)
from sb3_rmarl.zoo.driver import train_run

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
    "message-search": "search critic, message only",
}
# probes, not attacks (no ball, in no worst case): what a victim reads from a named field of its observation, on
# the envs whose registration names it (speaker_listener's message); like the clean test, one per training
PROBES = ("message-zeroed",)
PROBE_FIELDS = {"message-zeroed": "message"}
# attacks on one named field alone, inside the same ball (at every radius, in no worst case: they are weaker
# than the attack on the whole ball by construction): the gradient-free search, which a decoded code cannot
# mask, on the message only says whether the attack can take the message's value or only the rest of the
# observation can
FIELD_ATTACKS = {"message-search": ("search-critic", "message")}
# the attacks that follow the victim's gradients; every other attack uses only its outputs (or none of it)
GRADIENT_ATTACKS = ("pgd-critic", "pgd-critic-strong", "pgd-action")
# an attacker fitted to the sampled victim is an attack of the sampled tests only
SAMPLED_ONLY_ATTACKS = ("learned-sampled",)
REFERENCE_RMARL = "rmarl"  # the paper-faithful RMARL whose chi* the transfer attack uses
# the configuration the bar is about: the YAML's `recommended` (sb3_rmarl.rmarl.recommended_options)
RECOMMENDED = "rmarl:robust_decoded_low_lr_mostly_clean"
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


def env_field_attacks(env_id: str) -> tuple[str, ...]:
    """The field attacks of ``env_id``: those whose field its registration names."""
    registration = get_registration(env_id)
    return tuple(name for name, (_, field) in FIELD_ATTACKS.items() if registration.fields_named(field))


def field_attack_config(env_id: str, name: str, radius: float) -> dict[str, Any]:
    """The perturbation config of a field attack: its attack at ``radius``, on its field's entries only."""
    spec, field = FIELD_ATTACKS[name]
    return {**attack_config(spec, radius), "entries": get_registration(env_id).fields_named(field)}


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
        elif name in FIELD_ATTACKS:
            config = field_attack_config(self.env_id, name, self.radius)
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
    tests sampled actions), then tests (every attack at every radius, in each of ``test_actions``, the env's
    probes and its field attacks)."""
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
                        for attack in (*victim_attacks(victim, actions), *env_probes(env), *env_field_attacks(env)):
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
