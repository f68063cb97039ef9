"""A variant that differs from another only by its YAML radius shares that one's trainings in the robustness grid:
at threat radius d it attacks the training of the other at (r / r') d, with attackers and tests of its own."""

import json

import pytest
import yaml

from sb3_rmarl.zoo import grid
from sb3_rmarl.zoo.cli import main
from sb3_rmarl.zoo.config import HYPERPARAMS_DIR
from sb3_rmarl.zoo.robustness_plan import (
    MatrixJob,
    MatrixSettings,
    plan_matrix,
    run_victims,
    shared_trainings,
    shown_trainings,
    trained_alone,
    victim_test,
)
from sb3_rmarl.zoo.robustness_report import (
    matrix_markdown,
)
from sb3_rmarl.zoo.robustness_results import (
    collect_results,
)

SPREAD = "simple_spread_v3"
LISTENER = "simple_speaker_listener_v4"
ROBUST = "rmarl:worst_case_clean_critic"  # rmarl:robust's runs
HALF = "rmarl:robust_half_radius"


def _settings(output="o", **kwargs):
    return MatrixSettings(output=str(output), seeds=[0, 1], **kwargs)


def test_the_zoo_variants_that_differ_only_by_their_radius_share_a_training():
    victims = ["maddpg", "rmarl", "rmarl:robust", HALF, "rmarl:worst_case_half_radius", "rmarl:robust_decoded"]
    runs = list(dict.fromkeys(run_victims(victims, _settings(), [SPREAD, LISTENER]).values()))
    assert shared_trainings(runs, _settings(), [SPREAD, LISTENER]) == {
        HALF: (ROBUST, 0.5),
        "rmarl:worst_case_half_radius": ("rmarl:worst_case_half_clean", 0.5),
    }


def test_a_shared_training_is_only_one_that_differs_by_the_radius_alone(tmp_path):
    variants = {
        "base": {"gda_steps": 5},
        "wide": {"gda_steps": 5, "perturbation_radius": 2.0},  # base at twice the radius
        "other": {"gda_steps": 5, "perturbation_radius": 2.0, "learning_rate": 0.001},  # one more change
        "narrow": {"perturbation_radius": 0.25},  # the algorithm's own options at a quarter of the radius
    }
    own = yaml.safe_load((HYPERPARAMS_DIR / "rmarl.yml").read_text())
    (tmp_path / "rmarl.yml").write_text(yaml.safe_dump({**own, "variants": variants}))
    settings = _settings(yaml_dir=str(tmp_path))
    names = [f"rmarl:{name}" for name in variants]
    assert shared_trainings(["rmarl", *names], settings, [SPREAD]) == {
        "rmarl:wide": ("rmarl:base", 2.0),
        "rmarl:narrow": ("rmarl", 0.25),
    }
    # radius-free algorithms and plain algorithms share nothing
    assert shared_trainings(["maddpg", "rmarl"], settings, [SPREAD]) == {}


def test_the_half_radius_victim_trains_nothing_of_its_own():
    trainings = {HALF: (ROBUST, 0.5)}
    jobs = plan_matrix([SPREAD], ["maddpg", ROBUST, HALF], [0, 1], ("deterministic",), [0.5, 0.25], trainings)
    trains = [job.key for job in jobs if job.kind == "train"]
    assert not [key for key in trains if "half_radius" in key]
    # d = 0.25's robust training serves the half-radius victim at d = 0.5; d = 0.125's is new (no grid radius)
    assert f"train:{SPREAD}/rmarl-worst_case_clean_critic_d0.125_s0" in trains
    assert len(trains) == len(set(trains)) == 2 * (2 + 1 + 3)  # rmarl and robust at two radii, maddpg, robust at 1/8
    attacker = next(job for job in jobs if job.kind == "attacker" and job.victim == HALF and job.radius == 0.5)
    assert attacker.key == f"attacker:{SPREAD}/rmarl-robust_half_radius_d0.5_s0"
    assert attacker.trained == MatrixJob("train", SPREAD, ROBUST, 0, radius=0.25)
    assert attacker.run_dir("o") == MatrixJob("train", SPREAD, ROBUST, 0, radius=0.25).run_dir("o")
    settings = _settings()
    # what it trains is what the variant would train on its own at d = 0.5: the robust options at radius 0.25
    alone = MatrixJob("train", SPREAD, HALF, 0, radius=0.5).hyperparams(settings)
    assert alone == attacker.trained.hyperparams(settings) == attacker.hyperparams(settings)
    assert alone["perturbation_radius"] == 0.25
    # its attacks are at the threat radius; its clean test is the training's; a learned attack needs its own attacker
    test = victim_test(SPREAD, HALF, 0, "pgd-critic", "deterministic", 0.5, trainings)
    assert test in jobs and test.key == f"test:{SPREAD}/rmarl-robust_half_radius_d0.5_s0@pgd-critic"
    assert test.radius == 0.5 and test.requires() == (attacker.trained,)
    assert victim_test(SPREAD, HALF, 0, "clean", "deterministic", 0.5, trainings) == victim_test(
        SPREAD, ROBUST, 0, "clean", "deterministic", 0.25
    )
    learned = victim_test(SPREAD, HALF, 0, "learned", "deterministic", 0.5, trainings)
    assert learned.requires() == (attacker.trained, attacker)
    position = {job: index for index, job in enumerate(jobs)}
    assert all(position[requirement] < position[job] for job in jobs for requirement in job.requires())


def test_the_report_reads_the_shared_training_clean_test(tmp_path):
    trainings = {HALF: (ROBUST, 0.5)}
    victims = ["maddpg", "rmarl", ROBUST, HALF]
    for job in plan_matrix([SPREAD], victims, [0, 1], radii=[0.5, 0.25], trainings=trainings):
        if job.kind == "test":
            trained = job.trained
            clean = -40.0 - 100 * trained.radius if trained.victim == ROBUST else -30.0
            mean = clean if job.attack == "clean" else -80.0 - 10 * (job.victim == HALF) - 0.1 * job.seed
            grid.write_json(job.result_path(tmp_path), {"job": {}, "mean": mean - 0.2 * job.seed, "team_means": {}})
    settings = _settings(tmp_path, radii=[0.5, 0.25])
    results = collect_results(tmp_path, [SPREAD], victims, settings, None, trainings)
    half, robust = (results["0.5"]["deterministic"][SPREAD][victim] for victim in (HALF, ROBUST))
    # at d = 0.5 the half-radius victim is clean as robust trained at d = 0.25, attacked at d = 0.5
    assert (
        half["cells"]["clean"]["per_seed"]
        == results["0.25"]["deterministic"][SPREAD][ROBUST]["cells"]["clean"]["per_seed"]
    )
    assert half["cells"]["clean"]["mean"] == pytest.approx(-65.1)
    assert robust["cells"]["clean"]["mean"] == pytest.approx(-90.1)
    assert half["worst_unseen"]["mean"] == pytest.approx(-90.15)
    text = matrix_markdown(results, settings, None, trainings)
    assert f"{HALF} at d: {ROBUST} trained at 0.5 d" in text
    # under the names the grid's victims were given
    aliases = {"rmarl:robust": ROBUST, HALF: HALF}
    assert shown_trainings(trainings, aliases) == {HALF: ("rmarl:robust", 0.5)}
    assert shown_trainings(trainings, {HALF: HALF}) == trainings  # robust not in the grid: its run's name


def test_a_folder_that_trained_the_variant_on_its_own_keeps_its_runs(tmp_path):
    settings = _settings(tmp_path, radii=[1.0])
    assert not trained_alone(tmp_path, "rmarl:worst_case_half_radius", [SPREAD], settings)
    own = MatrixJob("train", SPREAD, "rmarl:worst_case_half_radius", 1)
    grid.write_json(own.result_path(tmp_path), {"wall_time_s": 1.0})
    assert trained_alone(tmp_path, "rmarl:worst_case_half_radius", [SPREAD], settings)


def test_the_grid_records_the_trainings_its_victims_share(tmp_path):
    output = tmp_path / "grid"
    args = ["robustness", "--envs", SPREAD, "--victims", "maddpg", HALF, "--seeds", "0", "1"]
    args += ["--radii", "0.5", "--report-only", "-o", str(output)]
    main(args)
    data = json.loads((output / "matrix.json").read_text())
    assert data["trainings"] == {HALF: {"victim": ROBUST, "scale": 0.5}}
    assert f"train:{SPREAD}/rmarl-worst_case_clean_critic_d0.25_s1" in data["jobs"]
    assert not [key for key in data["jobs"] if key.startswith("train:") and "half_radius" in key]
