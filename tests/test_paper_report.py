"""The reproduction report: paired intervals over seeds, the claims' verdicts, calibration, the generated page."""

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from sb3_rmarl.common.reward_scale import PAPER_TEST_REWARDS, to_paper_scale
from sb3_rmarl.zoo.paper_report import (
    HOLDS,
    HOLDS_WEAKLY,
    NOT_REPRODUCED,
    NOT_RUN,
    calibration_lines,
    ci95_of_difference,
    claim_verdicts,
    coadaptation_lines,
    paired_difference,
    timing_lines,
    to_markdown,
)
from sb3_rmarl.zoo.reproduce import plan_grid

ROOT = Path(__file__).resolve().parent.parent
ENV = "simple_spread_v3"
BASELINES = ("MADDPG", "M3DDPG", "MAPPO")


def entry(per_seed, seeds=None, wall=100.0):
    per_seed = np.asarray(per_seed, dtype=float)
    seeds = list(range(len(per_seed))) if seeds is None else seeds
    paper = np.asarray(to_paper_scale(ENV, per_seed))
    return {
        "seeds": seeds,
        "per_seed_mean": per_seed.tolist(),
        "mean": float(per_seed.mean()),
        "std": 1.0,
        "std_over_seeds": float(per_seed.std()),
        "paper_per_seed_mean": paper.tolist(),
        "paper_mean": float(paper.mean()),
        "paper_std": 6.0,
        "paper_std_over_seeds": float(paper.std()),
        "wall_time_s": [wall] * len(seeds),
    }


def summary_with(rmarl_test, rival_test, rmarl_train=None, rival_train=None):
    """A one-scenario summary: RMARL's rows and every baseline's rows given by per-seed values."""
    train = {"RMARL": entry(rmarl_train or rmarl_test)}
    test = {"RMARL w/ N": entry(rmarl_test), "RMARL w/ chi*": entry(rmarl_test)}
    for name in BASELINES:
        for suffix in (" w/ N", " w/ chi*"):
            train[name + suffix] = entry(rival_train or rival_test)
            test[name + suffix] = entry(rival_test)
    return {ENV: {"train": train, "test": test}}


def test_paired_difference_is_the_t_interval_of_the_per_seed_differences_over_common_seeds():
    ours = entry([-40.0, -42.0, -41.0, -45.0], seeds=[0, 1, 2, 3])
    rival = entry([-44.0, -43.0, -47.0], seeds=[0, 1, 3])
    result = paired_difference(ours, rival)
    differences = np.array([4.0, 1.0, 2.0])
    assert result["seeds"] == [0, 1, 3]
    assert result["difference"] == pytest.approx(differences.mean())
    assert result["ci95"] == pytest.approx(4.303 * differences.std(ddof=1) / math.sqrt(3))  # t(0.975, df=2)
    assert paired_difference(entry([-1.0]), entry([-2.0]))["ci95"] is None


@pytest.mark.parametrize(
    ("rmarl", "rival", "verdict"),
    [
        ([-40.0, -41.0, -40.5], [-50.0, -51.0, -50.2], HOLDS),
        ([-40.0, -52.0, -41.0], [-45.0, -44.0, -46.0], HOLDS_WEAKLY),  # above in the mean, not beyond the CI
        ([-40.0], [-41.0], HOLDS_WEAKLY),  # one seed: no interval
        ([-50.0, -51.0, -50.2], [-40.0, -41.0, -40.5], NOT_REPRODUCED),
        ([-45.0, -45.0], [-45.0, -45.0], NOT_REPRODUCED),  # a tie is not "better"
    ],
)
def test_each_claim_gets_the_verdict_its_numbers_give(rmarl, rival, verdict):
    verdicts = claim_verdicts(summary_with(rmarl, rival), ENV)
    assert {table: v["verdict"] for table, v in verdicts.items()} == {"II": verdict, "III": verdict, "IV": verdict}
    table_iv = verdicts["IV"]
    # the paper's own margin, against its closest rival (M3DDPG w/ chi* on CN)
    paper = PAPER_TEST_REWARDS[ENV]
    assert table_iv["paper"]["rival"] == "M3DDPG w/ chi*"
    assert table_iv["paper"]["difference"] == pytest.approx(paper["RMARL w/ chi*"] - paper["M3DDPG w/ chi*"])
    # ours on the paper scale: CN's conversion multiplies differences by 6
    assert table_iv["difference"] == pytest.approx(6 * (np.mean(rmarl) - np.mean(rival)))


def test_the_closest_rival_decides_and_missing_rows_are_not_run_yet():
    summary = summary_with([-40.0, -41.0], [-50.0, -41.5])
    summary[ENV]["test"]["M3DDPG w/ chi*"] = entry([-39.0, -40.0])  # one baseline beats RMARL under chi*
    verdicts = claim_verdicts(summary, ENV)
    assert verdicts["IV"]["verdict"] == NOT_REPRODUCED and verdicts["IV"]["closest_rival"] == "M3DDPG w/ chi*"
    assert verdicts["III"]["verdict"] == HOLDS_WEAKLY  # differences 10 and 0.5: above in the mean only
    del summary[ENV]["train"]["RMARL"]
    assert claim_verdicts(summary, ENV)["II"]["verdict"] == NOT_RUN
    text = to_markdown(summary, ["rmarl", "maddpg", "m3ddpg", "mappo"], settings(), 3600.0, 2)
    assert f"| II | {verdicts['II']['claim']} | {ENV} | {NOT_RUN} (waiting for all seeds of: RMARL) |" in text
    assert "**not reproduced** | -" in text


def test_a_claim_waits_for_every_planned_row_and_seed_of_the_grid():
    algos, seeds = ["rmarl", "maddpg", "m3ddpg", "mappo"], [0, 1]
    summary = summary_with([-40.0, -41.0], [-50.0, -51.0])
    assert {v["verdict"] for v in claim_verdicts(summary, ENV, algos, seeds).values()} == {HOLDS}
    # a rival row with one of its two seeds finished, and one not started: the verdicts against the rest wait
    summary[ENV]["test"]["MAPPO w/ chi*"] = entry([-39.0], seeds=[0])
    del summary[ENV]["test"]["M3DDPG w/ N"]
    verdicts = claim_verdicts(summary, ENV, algos, seeds)
    assert verdicts["IV"]["verdict"] == NOT_RUN and verdicts["IV"]["waiting_for"] == ["MAPPO w/ chi*"]
    assert verdicts["III"]["verdict"] == NOT_RUN and verdicts["III"]["waiting_for"] == ["M3DDPG w/ N"]
    assert verdicts["II"]["verdict"] == HOLDS  # its rows are all there
    # without the grid's plan, the finished rows decide (a partial verdict: what the report must not print)
    assert claim_verdicts(summary, ENV)["IV"]["verdict"] == NOT_REPRODUCED
    # a grid without MAPPO plans no MAPPO rows
    del summary[ENV]["test"]["MAPPO w/ chi*"]
    assert claim_verdicts(summary, ENV, ["rmarl", "maddpg", "m3ddpg"], seeds)["IV"]["verdict"] == HOLDS


def settings():
    return {"budget": "paper", "timesteps_note": "250000 steps", "test_episodes": 2000, "deterministic": False,
            "seeds": [0, 1], "test_envs": 100}  # fmt: skip


def test_timing_sums_every_job_and_states_the_goal():
    summary = summary_with([-40.0, -41.0], [-50.0, -51.0])
    text = "\n".join(timing_lines(summary, 7200.0, 2))
    n_jobs = len(summary[ENV]["train"]) * 2 + len(summary[ENV]["test"]) * 2
    assert f"Job times summed: {n_jobs * 100 / 3600:.2f} h" in text
    assert "with 2 workers: 2.00 h (goal: at most 8 h)" in text
    assert "| train RMARL | 100 |" in text and "| test (each) | 100 (" in text


def test_calibration_compares_the_paper_with_the_reference_curves_in_numbers_from_the_data():
    summary = summary_with([-40.0, -41.0], [-50.0, -51.0])
    summary[ENV]["test"]["MADDPG"] = entry([-48.0, -49.0])
    calibration = {
        "paper_setup": {"quote": "q", "environment": "e", "training_episodes": 10_000, "episode_steps": 25,
                        "test": "t"},
        "openai_maddpg_public_curves": {"what": "curves", "n_curves": 20, "training_episodes_each": 60_000,
                                        "final_mean": -415.1, "final_min": -438.0, "final_max": -394.0},
    }  # fmt: skip
    mappo = {"timesteps": 2_500_000, "seed": 0, "train_last1000_paper_mean": -465.0,
             "test_stochastic": {"paper_mean": -460.0, "paper_ci95": 7.0}}  # fmt: skip
    text = "\n".join(calibration_lines(summary, calibration, mappo))
    paper = PAPER_TEST_REWARDS[ENV]
    assert f"is {paper['MADDPG'] + 415.1:.1f} points above the mean" in text
    assert f"after 6 times that budget, and {paper['MADDPG'] + 394.0:.1f} above the best" in text
    assert f"| ours, this grid, test | {np.mean(to_paper_scale(ENV, np.array([-48.0, -49.0]))):.2f} [+-" in text
    assert f"MAPPO is {paper['MAPPO'] + 460.0:.1f} points above our MAPPO run to its plateau with 10 times" in text
    assert calibration_lines({"simple_push_v3": summary[ENV]}, calibration, mappo) == []


def test_the_committed_results_pages_are_what_their_data_gives():
    spec = importlib.util.spec_from_file_location("results_pages", ROOT / "scripts" / "results_pages.py")
    results_pages = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(results_pages)
    assert results_pages.main(["--check"]) == 0


def test_a_competitive_scenario_plans_no_mappo_rows_and_its_claims_do_not_wait_for_them():
    algos, seeds = ["rmarl", "maddpg", "m3ddpg", "mappo"], [0, 1]
    summary = summary_with([-10.0, -10.5], [-14.0, -14.2])
    push = summary["simple_push_v3"] = summary.pop(ENV)
    for section in ("train", "test"):
        for label in [label for label in push[section] if label.startswith("MAPPO")]:
            del push[section][label]
    verdicts = claim_verdicts(summary, "simple_push_v3", algos, seeds)
    assert {verdict["verdict"] for verdict in verdicts.values()} == {HOLDS}
    assert all("MAPPO" not in label for verdict in verdicts.values() for label in verdict["comparisons"])
    plan = plan_grid(["simple_push_v3", ENV], algos, [0])
    assert {job.algo for job in plan if job.env_id == "simple_push_v3"} == {"rmarl", "maddpg", "m3ddpg"}
    assert "mappo" in {job.algo for job in plan if job.env_id == ENV}


def test_the_coadaptation_table_reads_rmarl_clean_against_its_own_chi_paired_over_seeds():
    summary = summary_with([-40.0, -41.0, -40.5], [-50.0, -51.0, -50.2])
    summary[ENV]["test"]["RMARL w/ chi*"] = entry([-40.0, -41.0, -40.5])
    summary[ENV]["test"]["RMARL (clean)"] = entry([-60.0, -62.0, -61.0])
    summary[ENV]["test"]["MADDPG"] = entry([-45.0, -46.0, -45.5])
    text = "\n".join(coadaptation_lines(summary))
    difference = paired_difference(summary[ENV]["test"]["RMARL (clean)"], summary[ENV]["test"]["RMARL w/ chi*"])
    assert difference["difference"] == pytest.approx(-20.5)
    assert f"| {ENV} | -40.50 [+-" in text and f"{difference['difference']:+.2f} [+-{difference['ci95']:.2f}]" in text
    assert "co-adapted: worse without its adversary" in text
    summary[ENV]["test"]["RMARL (clean)"] = entry([-40.0, -41.5, -40.0])  # a paired interval across zero
    assert "no clear difference" in "\n".join(coadaptation_lines(summary))
    del summary[ENV]["test"]["RMARL (clean)"]
    assert coadaptation_lines(summary) == []


def test_welch_interval_of_a_difference_of_means_over_seeds():
    # variances 1 and 4 over 3 seeds each: se^2 = 1/3 + 4/3; Welch's dof (5/3)^2 / ((1/3)^2 / 2 + (4/3)^2 / 2)
    # = 2.94, rounded down to 2 (t = 4.303)
    assert ci95_of_difference([1.0, 2.0, 3.0], [2.0, 4.0, 6.0]) == pytest.approx(4.303 * math.sqrt(5 / 3))
    # equal spreads of 5 seeds: 8 dof (t = 2.306)
    values = [0.0, 1.0, 2.0, 3.0, 4.0]
    assert ci95_of_difference(values, [v + 10 for v in values]) == pytest.approx(2.306 * math.sqrt(2 * 2.5 / 5))
    assert ci95_of_difference([1.0], [2.0, 3.0]) is None and ci95_of_difference([1.0, 1.0], [2.0, 2.0]) == 0.0
