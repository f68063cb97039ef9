"""``zoo robustness --radii``: one grid over attack radii (names at d = 1 unchanged, radius-free victims trained
once), the new attacks' effect on the worst case, the frontier, and the bar's verdict per scenario and radius."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from sb3_rmarl.zoo import grid
from sb3_rmarl.zoo.cli import main
from sb3_rmarl.zoo.config import load_hyperparams
from sb3_rmarl.zoo.paper_report import ci95_over_seeds
from sb3_rmarl.zoo.robustness_matrix import (
    check_untagged_radius,
)
from sb3_rmarl.zoo.robustness_plan import (
    BASE_ATTACKS,
    RECOMMENDED,
    MatrixJob,
    MatrixSettings,
    grid_timing,
    mode_attacks,
    plan_matrix,
    run_victims,
    shared_trainings,
    victim_attacks,
)
from sb3_rmarl.zoo.robustness_report import (
    frontier_overview_markdown,
    frontier_zoom,
    matrix_markdown,
    plot_frontier,
)
from sb3_rmarl.zoo.robustness_results import (
    collect_matrix,
    collect_results,
    frontier_verdict,
    pick_text,
    threat_pick,
)

ROOT = Path(__file__).resolve().parent.parent
SPREAD = "simple_spread_v3"


def _jobs(kind, jobs, victim=None):
    return [job for job in jobs if job.kind == kind and (victim is None or job.victim == victim)]


def test_radius_free_victims_train_once_and_radius_trained_ones_per_radius():
    jobs = plan_matrix([SPREAD], ["maddpg", "rmarl:alternating"], [0, 1], radii=[0.5, 1.0])
    trains = [job.key for job in _jobs("train", jobs)]
    assert trains == [
        "train:simple_spread_v3/rmarl_d0.5_s0",
        "train:simple_spread_v3/rmarl_d0.5_s1",
        "train:simple_spread_v3/rmarl_s0",
        "train:simple_spread_v3/rmarl_s1",
        "train:simple_spread_v3/maddpg_s0",
        "train:simple_spread_v3/maddpg_s1",
        "train:simple_spread_v3/rmarl-alternating_d0.5_s0",
        "train:simple_spread_v3/rmarl-alternating_d0.5_s1",
        "train:simple_spread_v3/rmarl-alternating_s0",
        "train:simple_spread_v3/rmarl-alternating_s1",
    ]
    # an attacker for every victim, seed and radius; every attack at every radius; one clean test per training
    assert len(_jobs("attacker", jobs)) == 2 * 2 * 2
    attacks = len(mode_attacks()) - 1  # less clean
    assert len(_jobs("test", jobs, "maddpg")) == 2 * (1 + 2 * (attacks - 1))  # no own chi*
    assert len(_jobs("test", jobs, "rmarl:alternating")) == 2 * 2 * (1 + attacks)
    assert len(jobs) == len({job.key for job in jobs}) == len({job.result_path("o") for job in jobs})
    position = {job: index for index, job in enumerate(jobs)}
    assert all(position[requirement] < position[job] for job in jobs for requirement in job.requires())


def test_the_jobs_at_d_1_keep_the_names_of_the_grids_before_radii():
    victims, seeds, modes = ["maddpg", "m3ddpg", "rmarl:alternating"], [0, 1, 2], ("deterministic", "sampled")
    single = plan_matrix([SPREAD], victims, seeds, modes)
    swept = plan_matrix([SPREAD], victims, seeds, modes, [0.1, 0.25, 0.5, 1.0])
    assert set(single) <= set(swept)
    assert {job for job in swept if job.radius == 1.0} == set(single)
    assert all("_d0." in job.key for job in set(swept) - set(single))
    job = MatrixJob("test", SPREAD, "maddpg", 0, "learned")
    assert job.key == "test:simple_spread_v3/maddpg_s0@learned"
    assert job.result_path("out") == Path("out/tests/simple_spread_v3/maddpg_s0@learned.json")
    assert MatrixJob("attacker", SPREAD, "maddpg", 0).result_path("out") == Path(
        "out/runs/simple_spread_v3/maddpg_s0/attacker.json"
    )


def test_tests_at_another_radius_attack_the_one_training_of_a_radius_free_victim():
    half = MatrixJob("test", SPREAD, "maddpg", 0, "pgd-critic", radius=0.5)
    assert half.test_name == "maddpg_d0.5_s0@pgd-critic" and half.requires() == (
        MatrixJob("train", SPREAD, "maddpg", 0),
    )
    assert half.run_dir("out") == Path("out/runs/simple_spread_v3/maddpg_s0")
    learned = MatrixJob("test", SPREAD, "maddpg", 0, "learned", "sampled", 0.5)
    attacker = MatrixJob("attacker", SPREAD, "maddpg", 0, radius=0.5)
    assert learned.requires() == (MatrixJob("train", SPREAD, "maddpg", 0), attacker)
    assert attacker.attacker_path("out", "deterministic") == Path(
        "out/runs/simple_spread_v3/maddpg_d0.5_s0/attacker.zip"
    )
    # the transfer chi* at d = 0.5 is that of the paper RMARL trained at d = 0.5
    transfer = MatrixJob("test", SPREAD, "rmarl:alternating", 0, "chi-transfer:1", radius=0.5)
    assert transfer.requires() == (
        MatrixJob("train", SPREAD, "rmarl:alternating", 0, radius=0.5),
        MatrixJob("train", SPREAD, "rmarl", 1, radius=0.5),
    )


def test_the_sampled_attacker_is_its_own_job_and_its_own_attack():
    jobs = plan_matrix([SPREAD], ["maddpg"], [0, 1], ("deterministic", "sampled"), [0.25, 1.0])
    sampled = MatrixJob("attacker", SPREAD, "maddpg", 0, actions="sampled", radius=0.25)
    assert sampled in jobs and sampled.key == "attacker:simple_spread_v3/maddpg_d0.25_s0~sampled"
    assert sampled.result_path("out") == Path("out/runs/simple_spread_v3/maddpg_d0.25_s0/attacker_sampled.json")
    fitted = MatrixJob("test", SPREAD, "maddpg", 0, "learned-sampled", "sampled", 0.25)
    transferred = MatrixJob("test", SPREAD, "maddpg", 0, "learned", "sampled", 0.25)
    assert fitted in jobs and transferred in jobs
    assert fitted.requires()[1] == sampled and transferred.requires()[1].actions == "deterministic"
    # the deterministic tests are fitted by the deterministic attacker alone
    assert "learned-sampled" not in victim_attacks("maddpg", "deterministic")
    assert not [job for job in jobs if job.attack == "learned-sampled" and job.actions == "deterministic"]
    # a grid without sampled tests trains no sampled attacker
    assert not [job for job in plan_matrix([SPREAD], ["maddpg"], [0, 1]) if job.actions == "sampled"]


def test_the_training_radius_follows_the_threat_radius():
    at = lambda victim, radius: MatrixJob("train", SPREAD, victim, 0, radius=radius)  # noqa: E731
    settings = MatrixSettings(output="o", seeds=[0, 1])
    assert at("rmarl", 0.25).hyperparams(settings)["perturbation_radius"] == 0.25
    assert at("rmarl", 1.0).hyperparams(settings) == {**load_hyperparams("rmarl", SPREAD), "n_timesteps": 250_000}
    # a variant with its own radius: that radius scaled by d
    assert load_hyperparams("rmarl", SPREAD, variant="worst_case_half_radius")["perturbation_radius"] == 0.5
    assert at("rmarl:worst_case_half_radius", 0.5).hyperparams(settings)["perturbation_radius"] == 0.25
    # a radius-free victim has one training, whichever radius it is attacked at
    assert MatrixJob("test", SPREAD, "maddpg", 0, "noise", radius=0.1).trained == at("maddpg", 1.0)
    assert "perturbation_radius" not in at("maddpg", 1.0).hyperparams(settings)
    with pytest.raises(ValueError, match=r"--radii must be positive numbers, got \[0.5, 0.0\]"):
        plan_matrix([SPREAD], ["maddpg"], [0, 1], radii=[0.5, 0.0])
    with pytest.raises(ValueError, match=r"--radii has duplicates: \[0.5, 0.5\]"):
        plan_matrix([SPREAD], ["maddpg"], [0, 1], radii=[0.5, 0.5])


def test_a_grid_json_from_before_radii_loads_as_radius_1(tmp_path):
    recorded = {"budget": "paper", "test_episodes": 500, "attacker_steps": 50000, "radius": 1.0, "yaml_dir": ""}
    (tmp_path / "grid.json").write_text(json.dumps(recorded))
    settings = MatrixSettings.from_dict({**recorded, "output": str(tmp_path), "seeds": [0, 1]})
    assert settings.radii == [1.0] and settings.test_actions == ("deterministic",)
    check_untagged_radius(tmp_path)  # names without a tag are at d = 1: the folder is accepted
    (tmp_path / "grid.json").write_text(json.dumps({**recorded, "radius": 0.5}))
    with pytest.raises(ValueError, match="holds a grid made at radius 0.5 before radius tags existed"):
        check_untagged_radius(tmp_path)
    with pytest.raises(ValueError, match=r"unknown robustness grid settings \['radiuses'\]"):
        MatrixSettings.from_dict({"output": "o", "seeds": [0, 1], "radiuses": [1.0]})


def test_identical_variants_share_their_runs():
    settings = MatrixSettings(output="o", seeds=[0, 1])
    victims = ["maddpg", "rmarl", "rmarl:robust", "rmarl:sa_maddpg", "rmarl:smooth", "rmarl:robust_decoded"]
    aliases = run_victims(victims, settings, [SPREAD])
    assert aliases == {
        "maddpg": "maddpg",
        "rmarl": "rmarl",
        "rmarl:robust": "rmarl:worst_case_clean_critic",
        "rmarl:sa_maddpg": "rmarl:smooth_clean",
        "rmarl:smooth": "rmarl:smooth",
        # simple_spread declares no codes: decoding them trains what rmarl:robust trains
        "rmarl:robust_decoded": "rmarl:worst_case_clean_critic",
    }
    # the speaker's codes make the decoded variant another training, there and in any grid that holds it
    for env_ids in (["simple_speaker_listener_v4"], [SPREAD, "simple_speaker_listener_v4"]):
        decoded = run_victims(["rmarl:robust_decoded", "maddpg:decoded"], settings, env_ids)
        assert decoded == {"rmarl:robust_decoded": "rmarl:robust_decoded", "maddpg:decoded": "maddpg:decoded"}
    assert run_victims(["maddpg:decoded"], settings, [SPREAD]) == {"maddpg:decoded": "maddpg"}


def test_the_committed_d_1_results_read_as_done_in_a_swept_grid():
    """Planned over the committed simple_spread matrix with four radii: every test the first matrix ran for these
    victims reads as done under its old name (the recommended and the smoothness victims through the variants
    they equal), and each of their committed results is a job of the swept grid. (The trained models are not
    committed.)"""
    output = ROOT / "results" / "robustness" / "simple_spread"
    victims = ["maddpg", "m3ddpg", "rmarl", "rmarl:robust", "rmarl:sa_maddpg"]
    aliases = run_victims(victims, MatrixSettings(output=str(output), seeds=[0, 1, 2]), [SPREAD])
    jobs = plan_matrix([SPREAD], list(aliases.values()), [0, 1, 2], radii=[0.1, 0.25, 0.5, 1.0])
    tests = _jobs("test", jobs)
    base = {job for job in tests if job.radius == 1.0 and job.attack.split(":")[0] in BASE_ATTACKS}
    assert len(base) == 3 * (7 + 7 + 8 + 8 + 8) and all(grid.is_done(job, output) for job in base)
    runs = tuple(f"{victim.replace(':', '-')}_" for victim in aliases.values())
    committed = {path for path in (output / "tests" / SPREAD).glob("*.json") if path.name.startswith(runs)}
    assert committed and committed <= {job.result_path(output) for job in tests}
    summary = collect_matrix(output, [SPREAD], victims, [0, 1, 2], aliases=aliases)[SPREAD]
    assert summary["rmarl:robust"]["worst_base"]["mean"] == pytest.approx(-95.4, abs=0.05)
    assert summary["rmarl:sa_maddpg"]["worst_base"]["mean"] == pytest.approx(-170.7, abs=0.05)


# ----- the report on a synthetic matrix -------------------------------------------------------------------
VICTIMS = ["maddpg", "m3ddpg", "rmarl", RECOMMENDED]
CLEAN = {"maddpg": -50.0, "m3ddpg": -50.5, "rmarl": -70.0, RECOMMENDED: -51.0}
# each victim's worst attack: MADDPG and M3DDPG fall to the learned attacker, paper RMARL to PGD, the
# recommended one to the gradient-free search at d = 1 only
WORST = {
    ("maddpg", 0.5): ("learned", -90.0),
    ("m3ddpg", 0.5): ("learned", -92.0),
    ("rmarl", 0.5): ("pgd-critic", -100.0),
    (RECOMMENDED, 0.5): ("learned", -70.0),
    ("maddpg", 1.0): ("learned", -130.0),
    ("m3ddpg", 1.0): ("learned", -132.0),
    ("rmarl", 1.0): ("pgd-critic", -160.0),
    (RECOMMENDED, 1.0): ("search-critic", -150.0),
}


def _mean(job):
    """Seed 1 0.2 lower than seed 0: 95% intervals of +- 1.27 over the two seeds. Besides each victim's worst
    attack, PGD on the critic scores -62 - 10 d and every other attack -60 - 10 d."""
    if job.attack == "clean":
        return CLEAN[job.victim] - 0.2 * job.seed
    worst_attack, worst = WORST[(job.victim, job.radius)]
    attack = job.attack.split(":")[0]
    value = worst if attack == worst_attack else -60.0 - 10 * job.radius - 2.0 * (attack == "pgd-critic")
    return value - 0.2 * job.seed


def _synthetic_grid(output, radii=(0.5, 1.0)):
    for job in plan_matrix([SPREAD], VICTIMS, [0, 1], radii=list(radii)):
        if job.kind == "test":
            grid.write_json(job.result_path(output), {"job": {}, "mean": _mean(job), "team_means": {}})
    return MatrixSettings(output=str(output), seeds=[0, 1], radii=list(radii))


def test_the_new_attacks_effect_and_the_gradient_masking_mark(tmp_path):
    settings = _synthetic_grid(tmp_path)
    rows = collect_results(tmp_path, [SPREAD], VICTIMS, settings, None)["1"]["deterministic"][SPREAD]
    robust = rows[RECOMMENDED]
    assert robust["worst_base"]["attack"] == "pgd-critic" and robust["worst_base"]["mean"] == pytest.approx(-72.1)
    assert robust["worst_unseen"]["attack"] == "search-critic"
    assert robust["worst_lowered_by"] == pytest.approx(78.0)
    assert robust["new_attacks"]["search-critic"]["lowers_worst_by"] == pytest.approx(78.0)
    assert robust["new_attacks"]["pgd-critic-strong"]["lowers_worst_by"] == 0.0  # -70 is above the base worst
    # its worst attack never differentiates it and lies clearly below every gradient attack
    assert robust["gradient_worst"]["attack"] == "pgd-critic"
    assert robust["holds_only_against_gradient_attacks"] is True
    assert rows["rmarl"]["holds_only_against_gradient_attacks"] is False  # PGD is its worst attack
    # the learned attacker is gradient-free too: MADDPG's -130 is clearly below its PGD's -72
    assert rows["maddpg"]["holds_only_against_gradient_attacks"] is True


def _row(clean, worst, cost=None, ci=1.0):
    """A victim's row as collect_results gives it, with what the verdicts read."""
    cells = {"clean": {"mean": clean, "ci95": ci}}
    made = {"cells": cells, "worst_unseen": {"attack": "learned", "mean": worst, "ci95": ci}}
    return made if cost is None else {**made, "clean_cost": cost}


def _references():
    return {"maddpg": _row(-50.0, -120.0, 0.0), "m3ddpg": _row(-50.5, -125.0), "rmarl": _row(-70.0, -130.0)}


def test_the_frontier_verdict_on_hand_made_rows():
    references = _references()
    meets = frontier_verdict({**references, RECOMMENDED: _row(-51.0, -100.0, 0.02)}, 0.5)
    assert meets["not_dominated"] and meets["beats_maddpg_worst_unseen"] and meets["gain"] and meets["meets"]
    assert meets["not_dominated_by"] == {"maddpg": True, "m3ddpg": True, "rmarl": True}
    # MADDPG's clean and worst unseen intervals both lie wholly above: dominated, at any radius
    dominated = frontier_verdict({**references, RECOMMENDED: _row(-55.0, -125.0, 0.1)}, 1.0)
    assert dominated["not_dominated_by"]["maddpg"] is False and dominated["meets"] is False
    assert not dominated["gain_applies"] and "gain" not in dominated
    # overlapping intervals decide nothing: a better mean on both axes does not dominate
    close = frontier_verdict({**references, RECOMMENDED: _row(-51.5, -121.0, 0.03, ci=2.0)}, 0.25)
    assert close["not_dominated"] is True
    assert close["beats_maddpg_worst_unseen"] is False and close["meets"] is False  # not beyond the intervals
    # more than 5% clean cost fails (b), though the worst case is far better
    costly = frontier_verdict({**references, RECOMMENDED: _row(-60.0, -80.0, 0.2)}, 0.5)
    assert costly["not_dominated"] and costly["clean_cost_at_most_5pct"] is False and costly["meets"] is False
    # a reference still waiting leaves the verdict open; one that fails decides it
    waiting = {**references, "m3ddpg": {"cells": {}}, RECOMMENDED: _row(-51.0, -100.0, 0.02)}
    assert frontier_verdict(waiting, 0.5)["meets"] is None
    assert frontier_verdict({RECOMMENDED: _row(-51.0, -100.0, 0.2)}, 0.5)["meets"] is False
    assert frontier_verdict(references, 0.5) is None  # no recommended victim in the grid


def test_every_candidate_is_judged_by_the_recommended_configurations_bar():
    references = _references()
    cheap = _row(-51.0, -100.0, 0.02)  # meets the bar at d <= 0.5
    costly = _row(-60.0, -80.0, 0.2)  # a far better worst case at 20% clean cost: (b) fails
    at_half = {**references, RECOMMENDED: costly, "rmarl:cheap": cheap, "rmarl:late": {"cells": {}}}
    at_one = {**references, RECOMMENDED: costly, "rmarl:cheap": _row(-55.0, -125.0, 0.1)}
    results = {"0.5": {"deterministic": {SPREAD: at_half}}, "1": {"deterministic": {SPREAD: at_one}}}
    page = frontier_overview_markdown({"grid": results}).splitlines()
    start = page.index("## Every candidate against the same bar")
    table = [line for line in page[start:] if line.startswith("| rmarl")]
    # the references are judged by nobody; a candidate's own verdict is that of frontier_verdict(rows, d, victim)
    assert table == [
        f"| {RECOMMENDED} | yes / no | yes / n/a | 1 of 2 |",  # at d = 1 the bar asks only (a)
        "| rmarl:cheap | yes / yes | no / n/a | 1 of 2 |",  # MADDPG dominates it at d = 1
        "| rmarl:late | waiting / waiting | - | 0 of 2 (1 waiting) (1 not run) |",
    ]
    assert frontier_verdict(at_half, 0.5, "rmarl:cheap")["meets"] is True
    assert frontier_verdict(at_one, 1.0, "rmarl:late") is None


def test_what_to_pick_at_a_threat_radius_on_hand_made_rows():
    rows = {"maddpg": _row(-50.0, -120.0, 0.0), "m3ddpg": _row(-50.5, -119.0, 0.01), "rmarl": _row(-70.0, -90.0, 0.4)}
    # within 5% clean cost M3DDPG has the best worst case, not clearly above MADDPG's; paper-RMARL's is, at 40%
    pick = threat_pick({**rows, "rmarl:robust": _row(-54.0, -110.0, 0.08)})
    assert pick["cheap"]["victim"] == "m3ddpg" and pick["cheap"]["clearly_above_maddpg"] is False
    assert pick["most_robust"]["victim"] == "rmarl" and pick["most_robust"]["clearly_above_maddpg"] is True
    assert pick["most_robust"]["clean_cost"] == 0.4
    cheap_and_robust = threat_pick({**rows, "rmarl:robust": _row(-51.0, -100.0, 0.02)})
    assert cheap_and_robust["cheap"]["victim"] == "rmarl:robust" and cheap_and_robust["cheap"]["clearly_above_maddpg"]
    assert pick["waiting"] == [] and "waiting" not in pick_text(pick)
    # a victim whose worst case is still waiting could beat the pick: the pick over the others, said to be so far
    so_far = threat_pick({**rows, "rmarl:robust": {"cells": {"clean": {"mean": -51.0}}, "clean_cost": 0.02}})
    assert so_far["waiting"] == ["rmarl:robust"] and so_far["most_robust"]["victim"] == "rmarl"
    assert pick_text(so_far).endswith("; so far: rmarl:robust waiting")
    assert threat_pick({**rows, "maddpg": {"cells": {}}}) is None  # nothing to measure the others against
    assert threat_pick({"m3ddpg": rows["m3ddpg"]}) is None  # the clean cost's reference is not a victim
    # MADDPG alone: the pick is MADDPG, never "clearly above" itself
    alone = threat_pick({"maddpg": rows["maddpg"]})
    assert alone["cheap"]["victim"] == alone["most_robust"]["victim"] == "maddpg"
    assert alone["cheap"]["clearly_above_maddpg"] is False


def test_the_frontier_overview_over_grids_from_synthetic_matrices(tmp_path):
    settings = _synthetic_grid(tmp_path)
    results = collect_results(tmp_path, [SPREAD], VICTIMS, settings, None)
    page = frontier_overview_markdown({"frontier_simple_spread": results}).splitlines()
    assert page[0] == "# The clean-vs-worst-case frontier: every scenario and radius"
    lines = [line for line in page if line.startswith(f"| {SPREAD} |")]
    # radii ascending; the gain criterion only at d <= 0.5 (see the per-grid report's verdicts)
    assert lines[0] == (
        f"| {SPREAD} | 0.5 | -51.1 +- 1.3 | -70.1 +- 1.3 (learned attacker) | -50.1 +- 1.3 "
        "| -90.1 +- 1.3 (learned attacker) | yes | yes | 20.0 +- 0.6 | +2.0% +- 1.2% | yes |"
    )
    assert lines[1].startswith(f"| {SPREAD} | 1 | -51.1 +- 1.3 | -150.1 +- 1.3 (search critic) |")
    # the gain's Welch interval: the seeds are 0.2 apart in both, 4.303 * sqrt(0.02 / 2 + 0.02 / 2) on 2 dof
    assert lines[1].endswith("| yes | n/a (d > 0.5) | -20.0 +- 0.6 | +2.0% +- 1.2% | yes |")
    # at 0.5 the recommended victim's worst case is 20 above MADDPG's at 2% clean cost; at 1 the search finds
    # -150 for it, and no victim's worst case is above MADDPG's -130
    assert lines[2].startswith(f"| {SPREAD} | 0.5 | {RECOMMENDED} | -70.1 +- 1.3 (learned attacker) | +2.0% +- 1.2% |")
    assert lines[2].endswith(f"| {RECOMMENDED} (a clearly better worst case at most 5% clean cost) |")
    assert lines[3].startswith(f"| {SPREAD} | 1 | maddpg | -130.1 +- 1.3 (learned attacker) | +0.0% | maddpg |")
    assert lines[3].endswith("| maddpg (no victim's worst case is clearly above its) |")
    # one section pair per test-action mode of the grids
    assert sum(line.startswith("## The bar per scenario and radius") for line in page) == len(settings.test_actions)


def test_per_radius_tables_verdicts_and_the_frontier_from_a_synthetic_matrix(tmp_path):
    settings = _synthetic_grid(tmp_path)
    results = collect_results(tmp_path, [SPREAD], VICTIMS, settings, None)
    report = matrix_markdown(results, settings)
    for heading in (
        f"## simple_spread_v3: the bar at every radius ({RECOMMENDED})",
        "## simple_spread_v3, d = 0.5 (mpe2 scale)",
        "## simple_spread_v3, d = 1 (mpe2 scale)",
        "## simple_spread_v3, d = 0.5: the new attacks against each victim's worst case over the base attacks",
    ):
        assert heading in report
    verdicts = [line for line in report.splitlines() if line.startswith(("| 0.5 |", "| 1 |"))]
    # the clean cost's interval: Welch over two seeds 0.2 apart each (2 dof), 4.303 * sqrt(0.02 / 2 + 0.02 / 2),
    # as a share of MADDPG's 50.1
    assert results["0.5"]["deterministic"][SPREAD][RECOMMENDED]["clean_cost_ci95"] == pytest.approx(
        4.303 * 0.02**0.5 / 50.1
    )
    assert "clean_cost_ci95" not in results["0.5"]["deterministic"][SPREAD]["maddpg"]
    assert verdicts == [
        "| 0.5 | yes | yes | yes | yes | yes | 20.0 +- 0.6 | +2.0% +- 1.2% | yes | yes |",
        "| 1 | yes | yes | yes | yes | n/a (d > 0.5) | -20.0 +- 0.6 | n/a (d > 0.5) | n/a (d > 0.5) | yes |",
    ]
    robust = next(line for line in report.splitlines() if line.startswith(f"| {RECOMMENDED} | -72.1 +- 1.3 (PGD"))
    # the strong PGD finds -70 (lowers nothing), the search -150 (78 below the base worst)
    assert robust.startswith(f"| {RECOMMENDED} | -72.1 +- 1.3 (PGD critic) | -70.1 (0.0) | -150.1 (78.0) |")
    assert robust.endswith("| -150.1 +- 1.3 (search critic) | 78.0 | yes (PGD critic: -72.1 +- 1.3) |")
    path = plot_frontier({key: by_mode["deterministic"] for key, by_mode in results.items()}, tmp_path / "f.png")
    assert path.read_bytes()[:4] == b"\x89PNG"


def test_a_waiting_cell_is_never_a_result(tmp_path):
    settings = _synthetic_grid(tmp_path)
    MatrixJob("test", SPREAD, "maddpg", 1, "search-action", radius=0.5).result_path(tmp_path).unlink()
    results = collect_results(tmp_path, [SPREAD], VICTIMS, settings, None)
    rows = results["0.5"]["deterministic"][SPREAD]
    assert "search-action" not in rows["maddpg"]["cells"] and rows["maddpg"]["waiting"] == {"search-action": 1}
    assert "worst_unseen" not in rows["maddpg"] and "worst_base" in rows["maddpg"]
    assert frontier_verdict(rows, 0.5)["meets"] is None  # MADDPG's worst case is needed by both criteria
    report = matrix_markdown(results, settings)
    maddpg = next(line for line in report.splitlines() if line.startswith("| maddpg |") and "waiting (1/2" in line)
    assert maddpg.endswith("| waiting | +0.0% |")  # its worst unseen reward: waiting, the clean cost is measured
    assert "| 0.5 | waiting | yes | yes | waiting | waiting | waiting | +2.0% +- 1.2% | waiting | waiting |" in report
    # the frontier leaves the point out and names it
    by_radius = {key: by_mode["deterministic"] for key, by_mode in results.items()}
    assert plot_frontier(by_radius, tmp_path / "f.png").is_file()
    nothing = {"1": {SPREAD: {"maddpg": {"cells": {}}}}}
    assert plot_frontier(nothing, tmp_path / "none.png") is None and not (tmp_path / "none.png").exists()


def test_the_frontier_zooms_on_the_victims_near_the_best_clean_reward(tmp_path):
    def cell(mean, ci95=None):
        return {"mean": mean, "ci95": ci95}

    near = {
        "maddpg": [(0.5, cell(-10.0, 0.2), cell(-30.0, 1.0)), (1.0, cell(-10.0, 0.2), cell(-45.0, 2.0))],
        "rmarl:robust": [(0.5, cell(-11.0, 0.5), cell(-25.0, 1.0))],
    }
    # every point within 15% of the best clean reward: one panel says it all
    assert frontier_zoom(near) is None
    far = {**near, "rmarl": [(0.5, cell(-20.0, 5.0), cell(-41.0, 9.0)), (1.0, cell(-29.0, 4.0), cell(-55.0))]}
    (x_low, x_high), (y_low, y_high) = frontier_zoom(far)
    # the means kept: x from -11 to -10, y from -45 to -25, each with a tenth of its span on either side
    assert (x_low, x_high) == pytest.approx((-11.1, -9.9))
    assert (y_low, y_high) == pytest.approx((-47.0, -23.0))
    assert frontier_zoom(far, max_cost=2.0) is None  # a wider window holds paper-RMARL too
    by_radius = {
        key: {
            SPREAD: {
                victim: {"cells": {"clean": c}, "worst_unseen": w}
                for victim, series in far.items()
                for radius, c, w in series
                if radius == float(key)
            }
        }
        for key in ("0.5", "1")
    }
    assert plot_frontier(by_radius, tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"


def test_a_victim_never_run_at_a_radius_is_not_run_there_not_waiting(tmp_path):
    settings = _synthetic_grid(tmp_path)
    for job in plan_matrix([SPREAD], [RECOMMENDED], [0, 1], radii=[0.5]):
        if job.kind == "test" and job.radius == 0.5:
            job.result_path(tmp_path).unlink(missing_ok=True)
    MatrixJob("test", SPREAD, "m3ddpg", 1, "search-action", radius=0.5).result_path(tmp_path).unlink()
    results = collect_results(tmp_path, [SPREAD], VICTIMS, settings, None)
    rows = results["0.5"]["deterministic"][SPREAD]
    # no test of the recommended victim at d = 0.5 finished: not run; M3DDPG's seed 1 misses one attack: waiting
    assert rows[RECOMMENDED]["not_run"] is True and rows[RECOMMENDED]["cells"] == {}
    assert "not_run" not in rows["m3ddpg"] and rows["m3ddpg"]["waiting"] == {"search-action": 1}
    assert "not_run" not in results["1"]["deterministic"][SPREAD][RECOMMENDED]
    assert threat_pick(rows)["waiting"] == ["m3ddpg"]  # the pick so far names only what is on its way
    assert frontier_verdict(rows, 0.5) is None
    page = frontier_overview_markdown({"grid": results}).splitlines()
    start = page.index("## Every candidate against the same bar")
    assert f"| {RECOMMENDED} | - | yes / n/a | 1 of 2 (1 not run) |" in page[start:]
    bar = page[
        page.index(f"## The bar per scenario and radius ({RECOMMENDED})") : page.index(
            "## What to pick at each threat radius"
        )
    ]
    assert [line.split(" | ")[1] for line in bar if line.startswith(f"| {SPREAD} |")] == ["1"]  # no row for d = 0.5
    # the frontier still draws the measured radius
    by_radius = {key: by_mode["deterministic"] for key, by_mode in results.items()}
    assert plot_frontier(by_radius, tmp_path / "f.png").is_file()


def test_the_gain_over_maddpg_has_its_welch_interval_beside_the_stricter_bar():
    def cell(per_seed):
        return {"per_seed": per_seed, "mean": float(np.mean(per_seed)), "ci95": ci95_over_seeds(per_seed)}

    def row(clean, worst):
        return {"cells": {"clean": cell(clean)}, "worst_unseen": cell(worst), "clean_cost": 0.0}

    maddpg = row([-52.1, -47.1, -47.3], [-88.0, -88.2, -86.2])
    rows = {"maddpg": maddpg, "m3ddpg": maddpg, "rmarl": maddpg}
    rows[RECOMMENDED] = row([-50.3, -49.9, -48.3], [-84.1, -82.8, -81.9])
    verdict = frontier_verdict(rows, 0.25)
    # the two 95% intervals overlap (-85.7 .. -80.2 against -90.2 .. -84.7): (b) is not met ...
    assert verdict["beats_maddpg_worst_unseen"] is False and verdict["meets"] is False
    # ... while Welch's interval of the difference lies clear of zero: 4.53 +- 3.182 * 0.901 (Welch-Satterthwaite's
    # 3.9999 degrees of freedom rounded down to 3)
    gain = verdict["worst_gain"]
    assert gain["mean"] == pytest.approx(4.533, abs=1e-3) and gain["ci95"] == pytest.approx(2.868, abs=1e-3)
    one_seed = {**rows, RECOMMENDED: {**rows[RECOMMENDED], "worst_unseen": {"mean": -83.0}}}
    assert frontier_verdict(one_seed, 0.25)["worst_gain"] == {"mean": pytest.approx(4.467, abs=1e-3), "ci95": None}


def test_a_shared_clean_test_alone_does_not_make_a_victim_run(tmp_path):
    half = f"{RECOMMENDED}_half_radius"
    settings = _synthetic_grid(tmp_path)
    trainings = shared_trainings([*VICTIMS, half], settings, [SPREAD])
    assert trainings == {half: (RECOMMENDED, 0.5)}
    # the half-radius victim at d = 1 attacks the recommended training at 0.5, whose clean tests exist
    rows = collect_matrix(tmp_path, [SPREAD], [*VICTIMS, half], [0, 1], "deterministic", 1.0, None, trainings)
    assert rows[SPREAD][half]["cells"].keys() == {"clean"} and rows[SPREAD][half]["not_run"] is True
    # so does MADDPG's clean test at every radius: at d = 0.5 with no attack finished it is not run either
    for job in plan_matrix([SPREAD], ["maddpg"], [0, 1], radii=[0.5]):
        if job.kind == "test" and job.attack != "clean" and job.radius == 0.5:
            job.result_path(tmp_path).unlink(missing_ok=True)
    at_half = collect_matrix(tmp_path, [SPREAD], ["maddpg"], [0, 1], "deterministic", 0.5)[SPREAD]["maddpg"]
    assert "clean" in at_half["cells"] and at_half["not_run"] is True
    # nor at d = 1, where that one clean test carries the radius's own name
    for job in plan_matrix([SPREAD], ["maddpg"], [0, 1], radii=[1.0]):
        if job.kind == "test" and job.attack != "clean":
            job.result_path(tmp_path).unlink(missing_ok=True)
    at_one = collect_matrix(tmp_path, [SPREAD], ["maddpg"], [0, 1], "deterministic", 1.0)[SPREAD]["maddpg"]
    assert "clean" in at_one["cells"] and at_one["not_run"] is True
    # one attack test of its own at the radius and it is on its way: waiting, not "not run"
    job = MatrixJob("test", SPREAD, half, 0, "noise", radius=1.0)
    grid.write_json(job.result_path(tmp_path), {"job": {}, "mean": -60.0, "team_means": {}})
    rows = collect_matrix(tmp_path, [SPREAD], [*VICTIMS, half], [0, 1], "deterministic", 1.0, None, trainings)
    assert "not_run" not in rows[SPREAD][half] and rows[SPREAD][half]["waiting"]["noise"] == 1


def _results_pages():
    spec = importlib.util.spec_from_file_location("results_pages", ROOT / "scripts" / "results_pages.py")
    results_pages = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(results_pages)
    return results_pages


def _committed_grid(root, name):
    """A synthetic grid in ``root``'s results folder as a finished run leaves it: tests, matrix.json, figure."""
    folder = root / "results" / "robustness" / name
    settings = _synthetic_grid(folder)
    results = collect_results(folder, [SPREAD], VICTIMS, settings, None)
    matrix = {"settings": {**settings.__dict__, "output": str(folder)}, "victims": dict(zip(VICTIMS, VICTIMS))}
    grid.write_json(folder / "matrix.json", {**matrix, "results_by_radius": results})
    (folder / "frontier.png").write_bytes(b"\x89PNG")
    return settings, results


def test_the_results_page_of_a_swept_grid_is_its_report(tmp_path):
    settings, results = _committed_grid(tmp_path, "sweep")
    page = _results_pages().robustness_page("sweep")(tmp_path)
    title, _, body = matrix_markdown(results, settings).partition("\n")
    assert page.startswith(f"{title}: sweep\n") and page.rstrip("\n").endswith(body.rstrip("\n"))
    assert "[frontier.png](../../results/robustness/sweep/frontier.png)" in page
    assert "| 0.5 | yes | yes | yes | yes | yes | 20.0 +- 0.6 | +2.0% +- 1.2% | yes | yes |" in page


def test_the_frontier_overview_page_covers_every_frontier_grid(tmp_path):
    results_pages = _results_pages()
    assert results_pages.frontier_overview_page(tmp_path) is None  # no grid has written its matrix yet
    _, results = _committed_grid(tmp_path, "frontier_spread")
    page = results_pages.frontier_overview_page(tmp_path)
    title, _, body = frontier_overview_markdown({"frontier_spread": results}).partition("\n")
    assert page.startswith(f"{title}\n") and page.rstrip("\n").endswith(body.rstrip("\n"))
    links = "[frontier_spread](robustness_frontier_spread.md), [frontier.png](../../results/robustness/frontier_spread/"
    assert links in page


def test_the_wall_time_table_sums_what_the_finished_jobs_recorded(tmp_path):
    settings = _synthetic_grid(tmp_path, radii=(0.5,))
    jobs = plan_matrix([SPREAD], VICTIMS, [0, 1], radii=[0.5])
    # two trainings of the paper RMARL finished (one resumed: its seconds are every stint's), one attacker
    for seed, seconds in ((0, 1000.0), (1, 2600.0)):
        grid.write_json(
            MatrixJob("train", SPREAD, "rmarl", seed, radius=0.5).result_path(tmp_path), {"wall_time_s": seconds}
        )
    grid.write_json(MatrixJob("attacker", SPREAD, "maddpg", 0, radius=0.5).result_path(tmp_path), {"seconds": 140.0})
    # the synthetic tests recorded no time: finished, with no seconds to sum
    timing = grid_timing(jobs, tmp_path, 7200.0, {"robust": "rmarl"})
    groups = timing["groups"]
    assert groups["train robust"] == {"planned": 2, "done": 2, "seconds": [1000.0, 2600.0]}
    assert groups["learned attacker, deterministic victim"]["seconds"] == [140.0]
    assert groups["test clean"]["done"] == groups["test clean"]["planned"] > 0 and groups["test clean"]["seconds"] == []
    report = matrix_markdown(collect_results(tmp_path, [SPREAD], VICTIMS, settings, None), settings, timing)
    assert "| train robust | 2 / 2 | 1800 | 1.00 |" in report
    done = sum(group["done"] for group in groups.values())
    assert f"Job times summed: 1.04 h for {done} of {len(jobs)} jobs; the grid's wall time so far" in report
    assert report.rstrip().endswith("(every run of it): 2.00 h.")


def test_report_only_writes_the_report_of_the_finished_jobs_and_runs_nothing(tmp_path, capsys):
    _synthetic_grid(tmp_path, radii=(0.5,))
    # every training is missing: a grid that ran anything would train for minutes and write its train.json
    victims = [*VICTIMS, "rmarl:robust"]
    argv = ["robustness", "--envs", SPREAD, "--victims", *victims, "--seeds", "0", "1", "--radii", "0.5"]
    assert main([*argv, "-o", str(tmp_path), "--report-only", "--no-progress"]) == 0
    assert "--report-only runs none" in capsys.readouterr().out
    assert not list(tmp_path.glob("runs/*/*/train.json"))
    matrix = json.loads((tmp_path / "matrix.json").read_text())
    assert list(matrix["victims"]) == victims and "missing" in matrix["jobs"].values()
    report = (tmp_path / "matrix.md").read_text()
    assert "| maddpg | -50.1 +- 1.3 | -65.1 +- 1.3 |" in report  # the finished tests, over both seeds
    # rmarl:robust reads the runs of the variant it names (worst_case_clean_critic): none here, so it waits
    assert "| rmarl:robust | waiting | waiting |" in report
    assert "| train rmarl | 0 / 2 | - | 0.00 |" in report
