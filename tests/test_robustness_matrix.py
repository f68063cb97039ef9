"""``zoo robustness``: which attacks each victim meets, and the matrix end to end at a tiny budget."""

import json
import subprocess
import sys

import numpy as np
import pytest
from zoo_helpers import tiny_yaml_dir

from sb3_rmarl.zoo import grid
from sb3_rmarl.zoo.config import load_hyperparams
from sb3_rmarl.zoo.robustness_plan import (
    ATTACKS,
    BASE_ATTACKS,
    TEST_ACTIONS,
    UNSEEN_ATTACKS,
    MatrixJob,
    MatrixSettings,
    mode_attacks,
    plan_matrix,
)
from sb3_rmarl.zoo.robustness_report import (
    matrix_markdown,
)
from sb3_rmarl.zoo.robustness_results import (
    collect_matrix,
    outcome_of,
)


def test_plan_tests_every_victim_under_every_attack_it_never_saw():
    jobs = plan_matrix(["simple_spread_v3"], ["maddpg", "rmarl:alternating"], [0, 1, 2])
    trains = {job.victim for job in jobs if job.kind == "train"}
    assert trains == {"maddpg", "rmarl:alternating", "rmarl"}  # paper RMARL: the transfer chi* comes from it
    maddpg_attacks = {job.attack for job in jobs if job.kind == "test" and job.victim == "maddpg" and job.seed == 0}
    deterministic = set(mode_attacks("deterministic"))
    assert maddpg_attacks == deterministic - {"chi-own", "chi-transfer"} | {"chi-transfer:1"}
    # every new attack, except the attacker fitted to sampled actions (an attack of the sampled tests)
    assert deterministic == set(ATTACKS) - {"learned-sampled"} and set(BASE_ATTACKS) < deterministic
    # the transfer attack of seed 2 is seed 0's chi*, never the victim's own
    transfer = next(job for job in jobs if job.kind == "test" and job.seed == 2 and job.attack.startswith("chi-t"))
    assert transfer.transfer_from == 0
    assert MatrixJob("train", "simple_spread_v3", "rmarl", 0) in transfer.requires()
    learned = MatrixJob("test", "simple_spread_v3", "maddpg", 1, "learned")
    assert MatrixJob("attacker", "simple_spread_v3", "maddpg", 1) in learned.requires()
    assert "chi-own" not in UNSEEN_ATTACKS and "clean" not in UNSEEN_ATTACKS
    position = {job: index for index, job in enumerate(jobs)}
    assert all(position[requirement] < position[job] for job in jobs for requirement in job.requires())


def test_each_test_action_mode_is_its_own_set_of_tests():
    deterministic = plan_matrix(["simple_spread_v3"], ["maddpg"], [0, 1])
    both = plan_matrix(["simple_spread_v3"], ["maddpg"], [0, 1], ("deterministic", "sampled"))
    tests = [job for job in both if job.kind == "test"]
    kept = [job for job in both if job.kind != "test" and job.actions == "deterministic"]
    assert kept == [job for job in deterministic if job.kind != "test"]
    # the sampled tests add one attacker per seed, fitted to the sampled victim, and its attack
    sampled_attackers = [job.key for job in both if job.kind == "attacker" and job.actions == "sampled"]
    assert sampled_attackers == [
        "attacker:simple_spread_v3/maddpg_s0~sampled",
        "attacker:simple_spread_v3/maddpg_s1~sampled",
    ]
    assert len(tests) == 2 * sum(job.kind == "test" for job in deterministic) + 2
    assert len({job.key for job in tests}) == len(tests) and len({job.result_path("o") for job in tests}) == len(tests)
    sampled = MatrixJob("test", "simple_spread_v3", "maddpg", 0, "clean", "sampled")
    assert sampled.key == "test:simple_spread_v3/maddpg_s0@clean~sampled"
    # deterministic tests keep the names of grids made before the modes existed
    assert MatrixJob("test", "simple_spread_v3", "maddpg", 0, "clean").key == "test:simple_spread_v3/maddpg_s0@clean"
    with pytest.raises(
        ValueError, match=r"test actions must be some of \['deterministic', 'sampled'\], got \['mean'\]"
    ):
        plan_matrix(["simple_spread_v3"], ["maddpg"], [0, 1], ("mean",))


def test_the_transfer_attack_needs_two_seeds():
    with pytest.raises(ValueError, match="at least 2 --seeds"):
        plan_matrix(["simple_spread_v3"], ["maddpg"], [0])


def test_variants_are_named_option_sets_of_the_yaml():
    assert load_hyperparams("rmarl", "simple_spread_v3", variant="alternating")["gda_mode"] == "alternating"
    assert load_hyperparams("rmarl", "simple_spread_v3")["gda_mode"] == "simultaneous"
    # the smoothness victim under its literature name is smooth_clean's option set, so it reuses its runs
    sa_maddpg = load_hyperparams("rmarl", "simple_spread_v3", variant="sa_maddpg")
    assert sa_maddpg == load_hyperparams("rmarl", "simple_spread_v3", variant="smooth_clean")
    assert sa_maddpg["perturbation_sampling"] == {"clean_prob": 1.0} and sa_maddpg["critic_data"] == {"name": "clean"}
    with pytest.raises(ValueError, match="rmarl has no variant 'galaxy'"):
        load_hyperparams("rmarl", "simple_spread_v3", variant="galaxy")


@pytest.mark.slow
def test_robustness_matrix_end_to_end_reusing_a_reproduce_grid_growing_by_a_mode_and_a_radius(tmp_path):
    yaml_dir, output, reproduced = tiny_yaml_dir(tmp_path / "yaml"), tmp_path / "matrix", tmp_path / "reproduce"
    with open(yaml_dir / "rmarl.yml", "a") as file:
        file.write("\nvariants:\n  alternating:\n    gda_mode: alternating\n")
    shared = ["--budget", "zoo", "--yaml-dir", str(yaml_dir), "--test-episodes", "3", "--seeds", "0", "1", "-j", "2"]
    zoo = [sys.executable, "-m", "sb3_rmarl.zoo"]
    first = ["reproduce", *shared, "--algos", "rmarl", "maddpg", "--no-progress", "-o", str(reproduced)]
    assert subprocess.run(zoo + first, capture_output=True, timeout=600).returncode == 0
    command = zoo + ["robustness", *shared, "--attacker-steps", "300", "--no-progress", "--reuse", str(reproduced)]
    command += ["--victims", "maddpg", "rmarl:alternating", "-o", str(output)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    # the clean MADDPG and the paper RMARL runs come from the reproduce grid; only the variant trains
    assert "reused 4 trained runs" in result.stdout
    for victim, run in (("maddpg", "maddpg_clean"), ("rmarl", "rmarl_adversary")):
        ours = (output / f"runs/simple_spread_v3/{victim}_s1/model.zip").read_bytes()
        assert ours == (reproduced / f"runs/simple_spread_v3/{run}_s1/model.zip").read_bytes()
    assert "train:simple_spread_v3/rmarl-alternating_s0: done" in result.stdout

    matrix = json.loads((output / "matrix.json").read_text())
    assert set(matrix["jobs"].values()) == {"done"} and matrix["settings"]["radii"] == [1.0]
    rows = matrix["results_by_radius"]["1"]["deterministic"]["simple_spread_v3"]
    assert set(rows["maddpg"]["cells"]) == set(mode_attacks()) - {"chi-own"}
    assert set(rows["rmarl:alternating"]["cells"]) == set(mode_attacks())
    for victim, row in rows.items():
        unseen = {attack: row["cells"][attack]["mean"] for attack in UNSEEN_ATTACKS if attack in row["cells"]}
        assert row["worst_unseen"]["mean"] == min(unseen.values()), victim
        assert row["worst_unseen"]["attack"] == min(unseen, key=unseen.get)
        assert row["worst_base"]["mean"] == min(
            row["cells"][attack]["mean"] for attack in unseen if attack in BASE_ATTACKS
        )
        assert row["worst_lowered_by"] == pytest.approx(row["worst_base"]["mean"] - row["worst_unseen"]["mean"])
        clean = row["cells"]["clean"]
        assert clean["mean"] == pytest.approx(np.mean(clean["per_seed"])) and clean["seeds"] == 2
    maddpg_clean = rows["maddpg"]["cells"]["clean"]["mean"]
    cost = (maddpg_clean - rows["rmarl:alternating"]["cells"]["clean"]["mean"]) / abs(maddpg_clean)
    assert rows["rmarl:alternating"]["clean_cost"] == pytest.approx(cost) and rows["maddpg"]["clean_cost"] == 0
    table = (output / "matrix.md").read_text()
    assert "| rmarl:alternating |" in table and "other seed's chi*" in table and "(paper scale)" in table
    assert "## simple_spread_v3, d = 1: the new attacks" in table and "PGD critic strong (lowers it by)" in table
    assert (output / "matrix.png").read_bytes()[:4] == b"\x89PNG"
    assert (output / "frontier.png").read_bytes()[:4] == b"\x89PNG"
    assert (output / "runs/simple_spread_v3/maddpg_s1/attacker.zip").is_file()

    # the seeds only choose jobs (a grid may grow by seeds): the same seeds in another order are not
    # refused, and nothing is redone
    seeds_at = command.index("--seeds")
    reordered = [*command[: seeds_at + 1], "1", "0", *command[seeds_at + 3 :]]
    again = subprocess.run(reordered, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "0 to run" in again.stdout

    # the grid grows by the sampled test actions: only their tests and the attackers fitted to them run
    both = [*command, "--test-actions", "deterministic", "sampled"]
    grown = subprocess.run(both, capture_output=True, text=True, timeout=600)
    assert grown.returncode == 0, grown.stdout + grown.stderr
    victims, seeds = ["maddpg", "rmarl:alternating"], [0, 1]
    new = set(plan_matrix(["simple_spread_v3"], victims, seeds, TEST_ACTIONS)) - set(
        plan_matrix(["simple_spread_v3"], victims, seeds)
    )
    assert f"{len(new)} to run" in grown.stdout and "train:" not in grown.stdout
    assert "attacker:simple_spread_v3/maddpg_s0~sampled: done" in grown.stdout
    assert (output / "runs/simple_spread_v3/maddpg_s0/attacker_sampled.zip").is_file()
    sampled = json.loads((output / "tests/simple_spread_v3/maddpg_s0@clean~sampled.json").read_text())
    deterministic = json.loads((output / "tests/simple_spread_v3/maddpg_s0@clean.json").read_text())
    assert sampled["job"]["actions"] == "sampled" and sampled["mean"] != deterministic["mean"]
    matrix = json.loads((output / "matrix.json").read_text())
    by_mode = matrix["results_by_radius"]["1"]
    assert by_mode["sampled"]["simple_spread_v3"]["maddpg"]["cells"]["clean"]["per_seed"][0] == pytest.approx(
        sampled["mean"]
    )
    assert {"learned", "learned-sampled"} <= set(by_mode["sampled"]["simple_spread_v3"]["maddpg"]["cells"])
    assert "mpe2 scale, sampled test actions" in (output / "matrix.md").read_text()
    assert (output / "matrix_sampled.png").read_bytes()[:4] == b"\x89PNG"

    # ... and by a radius: the d = 1 jobs keep their names and count as done, MADDPG is not retrained,
    # the RMARL victims train at d = 0.5
    radii = [*both, "--radii", "0.5", "1"]
    widened = subprocess.run(radii, capture_output=True, text=True, timeout=600)
    assert widened.returncode == 0, widened.stdout + widened.stderr
    new = set(plan_matrix(["simple_spread_v3"], victims, seeds, TEST_ACTIONS, [0.5, 1.0])) - set(
        plan_matrix(["simple_spread_v3"], victims, seeds, TEST_ACTIONS)
    )
    assert f"{len(new)} to run" in widened.stdout and all(job.radius == 0.5 for job in new)
    assert "train:simple_spread_v3/maddpg" not in widened.stdout
    assert "train:simple_spread_v3/rmarl-alternating_d0.5_s0: done" in widened.stdout
    config = (output / "runs/simple_spread_v3/rmarl-alternating_d0.5_s0/config.yml").read_text()
    assert "perturbation_radius: 0.5" in config
    matrix = json.loads((output / "matrix.json").read_text())
    assert set(matrix["jobs"].values()) == {"done"} and matrix["settings"]["radii"] == [0.5, 1.0]
    half = matrix["results_by_radius"]["0.5"]["deterministic"]["simple_spread_v3"]
    # a radius-free victim's clean test is one test, the same cell at every radius
    assert half["maddpg"]["cells"]["clean"] == rows["maddpg"]["cells"]["clean"]
    assert (output / "tests/simple_spread_v3/maddpg_d0.5_s0@pgd-critic-strong.json").is_file()
    table = (output / "matrix.md").read_text()
    assert "## simple_spread_v3, d = 0.5 (mpe2 scale)" in table and "## simple_spread_v3, d = 1 (mpe2 scale)" in table
    assert (output / "matrix_d0.5.png").is_file() and (output / "frontier_sampled.png").is_file()


def _row(clean, worst, clean_cost=None):
    row = {"cells": {"clean": {"mean": clean}}, "worst_unseen": {"attack": "learned", "mean": worst}}
    return row if clean_cost is None else {**row, "clean_cost": clean_cost}


@pytest.mark.parametrize(
    ("clean_cost", "worst", "meets"),
    [(0.04, -100.0, True), (0.06, -100.0, False), (0.0, -125.0, False), (0.0, -150.0, False)],
    ids=["meets", "clean-cost", "maddpg-worse-case", "rmarl-worse-case"],
)
def test_the_bar_needs_both_worst_cases_beaten_and_at_most_5pct_clean_cost(clean_cost, worst, meets):
    rows = {"maddpg": _row(-50.0, -120.0, 0.0), "rmarl": _row(-60.0, -140.0, 0.2)}
    verdict = outcome_of(_row(-52.0, worst, clean_cost), rows)
    assert verdict["meets"] is meets
    assert verdict["beats_maddpg_worst_unseen"] is (worst > -120.0)
    assert verdict["beats_rmarl_worst_unseen"] is (worst > -140.0)
    assert verdict["clean_cost_at_most_5pct"] is (clean_cost <= 0.05)
    assert outcome_of(_row(-52.0, worst, clean_cost), {"maddpg": rows["maddpg"]}) is None  # no paper-RMARL yet


# the new attacks, milder than the base ones in the fakes below: the base attacks' worst cases stay the worst
MILD_NEW_ATTACKS = {"pgd-critic-strong": (-3.2, -9.0), "search-critic": (-3.1, -8.5), "search-action": (-3.3, -8.9)}


def _write_team_tests(output, env_id, team_rewards, victim="maddpg"):
    """Fake test results of ``victim``'s seeds 0 and 1: ``team_rewards[attack] = (adversary, agent)`` on
    seed 0, seed 1 one lower for both teams (attacks without rewards: no results)."""
    for job in plan_matrix([env_id], [victim], [0, 1]):
        if job.kind == "test" and job.attack.split(":")[0] in team_rewards:
            adversary, agent = team_rewards[job.attack.split(":")[0]]
            teams = {"adversary": adversary - job.seed, "agent": agent - job.seed}
            result = {"job": {}, "mean": sum(teams.values()), "team_means": teams}
            grid.write_json(job.result_path(output), result)


def test_competitive_scenarios_report_each_teams_own_worst_case(tmp_path):
    # the attack that hurts the team sum most (learned) is not the one that hurts the adversary most (noise)
    rewards = {
        "clean": (-3.0, -8.0),
        "noise": (-5.0, -11.0),
        "uniform": (-4.5, -12.0),
        "pgd-critic": (0.0, -37.0),
        "pgd-action": (-3.5, -17.0),
        "learned": (8.0, -47.0),
        "chi-transfer": (6.0, -30.0),
        **MILD_NEW_ATTACKS,
    }
    _write_team_tests(tmp_path, "simple_push_v3", rewards)
    summary = collect_matrix(tmp_path, ["simple_push_v3"], ["maddpg"], [0, 1])
    row = summary["simple_push_v3"]["maddpg"]
    assert row["worst_unseen"]["attack"] == "learned" and row["worst_unseen"]["mean"] == pytest.approx(-40.0)
    assert row["worst_base"] == row["worst_unseen"] and row["worst_lowered_by"] == 0.0
    assert row["new_attacks"]["search-critic"] == {"mean": pytest.approx(-12.6), "lowers_worst_by": 0.0}
    assert row["cells"]["noise"]["teams"]["adversary"]["per_seed"] == [-5.0, -6.0]
    assert row["cells"]["noise"]["teams"]["adversary"]["mean"] == pytest.approx(-5.5)
    worst = row["team_worst_unseen"]
    assert (worst["adversary"]["attack"], worst["adversary"]["mean"]) == ("noise", pytest.approx(-5.5))
    assert (worst["agent"]["attack"], worst["agent"]["mean"]) == ("learned", pytest.approx(-47.5))
    report = matrix_markdown({"1": {"deterministic": summary}}, MatrixSettings(output=str(tmp_path), seeds=[0, 1]))
    assert "## simple_push_v3, d = 1: per team (mpe2 scale;" in report
    adversary_line = next(line for line in report.splitlines() if line.startswith("| maddpg | adversary |"))
    assert adversary_line.endswith("| -5.5 +- 6.4 (truncated normal) | +0.0 |")


def test_competitive_scenarios_score_the_bar_per_team(tmp_path):
    # the remedy's good agent keeps its clean reward and loses least under attack; its adversary agent
    # plays worse clean, which fails the bar on the team sum
    maddpg = {"clean": (-3.0, -8.0), "noise": (-5.0, -11.0), "uniform": (-4.5, -12.0), "pgd-critic": (0.0, -37.0)}
    maddpg |= {"pgd-action": (-3.5, -17.0), "learned": (8.0, -47.0), "chi-transfer": (6.0, -30.0), **MILD_NEW_ATTACKS}
    paper_rmarl = {**maddpg, "clean": (-10.0, -15.0), "learned": (5.0, -50.0), "chi-own": (-3.0, -8.0)}
    remedy = {**maddpg, "clean": (-4.0, -8.2), "learned": (-1.0, -43.0), "chi-own": (-4.0, -9.0)}
    for victim, rewards in (("maddpg", maddpg), ("rmarl", paper_rmarl), ("rmarl:clean_mix", remedy)):
        _write_team_tests(tmp_path, "simple_push_v3", rewards, victim)
    summary = collect_matrix(tmp_path, ["simple_push_v3"], ["maddpg", "rmarl", "rmarl:clean_mix"], [0, 1])
    row = summary["simple_push_v3"]["rmarl:clean_mix"]
    assert row["clean_cost"] == pytest.approx(1.2 / 12.0) and not row["outcome"]["meets"]
    assert row["team_clean_cost"]["agent"] == pytest.approx(0.2 / 8.5)
    assert row["team_clean_cost"]["adversary"] == pytest.approx(1.0 / 3.5)
    assert row["team_outcome"]["agent"] == {
        "beats_maddpg_worst_unseen": True,  # -43.5 against -47.5
        "beats_rmarl_worst_unseen": True,  # against -50.5
        "clean_cost_at_most_5pct": True,
        "meets": True,
    }
    # the adversary agent is hurt most by the same noise as MADDPG's (equal is not better), and plays worse clean
    assert not row["team_outcome"]["adversary"]["beats_maddpg_worst_unseen"]
    assert not row["team_outcome"]["adversary"]["clean_cost_at_most_5pct"]
    assert not row["team_outcome"]["adversary"]["meets"]
    assert "team_outcome" not in summary["simple_push_v3"]["maddpg"]
    assert "team_outcome" not in summary["simple_push_v3"]["rmarl"]
    report = matrix_markdown({"1": {"deterministic": summary}}, MatrixSettings(output=str(tmp_path), seeds=[0, 1]))
    assert "## simple_push_v3, d = 1: the bar per team" in report
    assert "| rmarl:clean_mix | agent | yes | yes | yes | +2.4% | yes |" in report
    assert "| rmarl:clean_mix | adversary | no | no | no | +28.6% | no |" in report


def test_cooperative_scenarios_have_no_team_tables(tmp_path):
    _write_team_tests(tmp_path, "simple_spread_v3", dict.fromkeys(ATTACKS, (-3.0, -8.0)))
    summary = collect_matrix(tmp_path, ["simple_spread_v3"], ["maddpg"], [0, 1])
    assert "team_worst_unseen" not in summary["simple_spread_v3"]["maddpg"]
    assert "team_clean_cost" not in summary["simple_spread_v3"]["maddpg"]
    assert "teams" not in summary["simple_spread_v3"]["maddpg"]["cells"]["clean"]
    report = matrix_markdown({"1": {"deterministic": summary}}, MatrixSettings(output=str(tmp_path), seeds=[0, 1]))
    assert "per team" not in report


def test_a_grid_folder_with_results_whose_model_is_not_there_is_refused(tmp_path):
    """Committed tests without the model they tested: training it again would make another model, so the grid
    refuses the folder (naming the result and what it needs) rather than mixing results of two models."""
    jobs = plan_matrix(["simple_spread_v3"], ["maddpg"], [0, 1])
    test = next(job for job in jobs if job.kind == "test" and job.attack == "pgd-critic" and job.seed == 0)
    grid.check_results_have_their_inputs(jobs, tmp_path)  # an empty folder: nothing to refuse
    grid.write_json(test.result_path(tmp_path), {"mean": -1.0})
    with pytest.raises(ValueError, match=rf"{test.key} is done but {test.trained.key}, whose output it used, is not"):
        grid.check_results_have_their_inputs(jobs, tmp_path)
    grid.write_json(test.trained.result_path(tmp_path), {"seconds": 1.0})  # its model is there: nothing refused
    grid.check_results_have_their_inputs(jobs, tmp_path)
