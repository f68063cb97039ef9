"""``zoo reproduce``: the grid's plan, its tables and figure end to end at a tiny budget, resuming an
interrupted grid without redoing anything, and the Ray backend on a local Ray instance."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch as th
from zoo_helpers import tiny_yaml_dir

from sb3_rmarl.zoo.paper_report import _pooled
from sb3_rmarl.zoo.reproduce import Job, plan_grid


def reproduce_command(yaml_dir: Path, output: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "sb3_rmarl.zoo",
        "reproduce",
        "--budget",
        "zoo",
        "--yaml-dir",
        str(yaml_dir),
        "--test-episodes",
        "3",
        "--seeds",
        "0",
        "-j",
        "2",
        "--no-progress",
        "-o",
        str(output),
        *extra,
    ]


def run(command: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(command, capture_output=True, text=True, timeout=600)


def result_files(output: Path) -> dict[str, int]:
    """Every job result and trained model, with its modification time in ns."""
    paths = [*output.glob("runs/*/*/train.json"), *output.glob("runs/*/*/model.zip"), *output.glob("tests/*/*.json")]
    return {str(path.relative_to(output)): path.stat().st_mtime_ns for path in paths}


def test_plan_follows_the_paper_protocol():
    jobs = plan_grid(["simple_spread_v3", "simple_push_v3"], ["rmarl", "maddpg", "m3ddpg", "mappo"], [0, 1])
    trains = [job for job in jobs if job.kind == "train"]
    # spread: RMARL + 3 baselines x (clean, noise, chi); push: MAPPO is cooperative-only, as in the paper
    assert len([job for job in trains if job.env_id == "simple_spread_v3"]) == 2 * 10
    assert len([job for job in trains if job.env_id == "simple_push_v3"]) == 2 * 7
    assert not any(job.algo == "mappo" and job.env_id == "simple_push_v3" for job in jobs)
    chi_run = Job("train", "simple_spread_v3", "maddpg", "chi", 1)
    assert chi_run.requires() == (Job("train", "simple_spread_v3", "rmarl", "adversary", 1),)
    rmarl_tests = {job.attack for job in jobs if job.kind == "test" and job.algo == "rmarl" and job.seed == 0}
    assert rmarl_tests == {"none", "noise", "chi"}
    # every requirement comes earlier in the plan
    position = {job: index for index, job in enumerate(jobs)}
    assert all(position[requirement] < position[job] for job in jobs for requirement in job.requires())


def test_plan_needs_rmarl_for_chi_star():
    with pytest.raises(ValueError, match="needs rmarl in --algos"):
        plan_grid(["simple_spread_v3"], ["maddpg"], [0])


def test_pooled_statistics_equal_those_of_the_concatenated_episodes():
    rng = np.random.default_rng(0)
    seeds = [rng.normal(loc, scale, 50) for loc, scale in ((-40, 5), (-55, 9), (-47, 2))]
    stats = [{"mean": float(x.mean()), "std": float(x.std())} for x in seeds]
    pooled = _pooled(stats, "mean", "std", "mean", "std")
    everything = np.concatenate(seeds)
    assert pooled["mean"] == pytest.approx(everything.mean(), abs=1e-10)
    assert pooled["std"] == pytest.approx(everything.std(), abs=1e-10)


@pytest.mark.slow
def test_reproduce_writes_tables_figure_and_json_then_redoes_nothing(tmp_path):
    yaml_dir, output = tiny_yaml_dir(tmp_path / "yaml"), tmp_path / "grid"
    command = reproduce_command(yaml_dir, output, "--algos", "rmarl", "maddpg", "mappo")
    first = run(command)
    assert first.returncode == 0, first.stdout + first.stderr
    assert "16 jobs in the grid, 0 already done, 16 to run" in first.stdout

    tables = (output / "tables.md").read_text()
    for title in ("Table II", "Table III", "Table IV"):
        assert f"## {title}" in tables
    for row in ("| RMARL |", "| MADDPG w/ N |", "| MAPPO w/ chi* |", "| RMARL w/ chi* |", "| RMARL w/ N |"):
        assert row in tables
    assert "(-401.7)" in tables and "(-395.3 +- 63.52)" in tables  # the paper's numbers sit beside ours
    assert (output / "figure2.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    results = json.loads((output / "results.json").read_text())
    assert set(results["jobs"].values()) == {"done"} and len(results["jobs"]) == 16
    test = json.loads((output / "tests/simple_spread_v3/rmarl_adversary_s0@chi.json").read_text())
    table_iv = results["results"]["simple_spread_v3"]["test"]["RMARL w/ chi*"]
    assert table_iv["mean"] == test["mean"] and table_iv["paper_mean"] == test["paper_mean"]
    assert table_iv["n_episodes_per_seed"] == 3
    train = json.loads((output / "runs/simple_spread_v3/maddpg_noise_s0/train.json").read_text())
    with np.load(output / "runs/simple_spread_v3/maddpg_noise_s0/episodes.npz") as episodes:
        assert train["train_last1000_mean"] == pytest.approx(episodes["team_rewards"][-1000:].mean())
        assert train["train_episodes"] == len(episodes["team_rewards"]) == 400 // 25

    before = result_files(output)
    second = run(command)
    assert second.returncode == 0, second.stderr
    assert "16 already done, 0 to run" in second.stdout
    assert result_files(output) == before

    # --report-only on a grid with more seeds: the report of what exists, nothing run
    report = run(reproduce_command(yaml_dir, output, "--algos", "rmarl", "maddpg", "mappo", "--seeds", "0", "1",
                                   "--report-only"))  # fmt: skip
    assert report.returncode == 0, report.stderr
    assert "32 jobs in the grid, 16 done; --report-only runs none" in report.stdout
    assert result_files(output) == before
    assert json.loads((output / "results.json").read_text())["results"]["simple_spread_v3"]["train"]["RMARL"][
        "seeds"
    ] == [0]


@pytest.mark.slow
def test_a_rerun_with_other_settings_is_refused(tmp_path):
    yaml_dir, output = tiny_yaml_dir(tmp_path / "yaml"), tmp_path / "grid"
    assert run(reproduce_command(yaml_dir, output, "--algos", "rmarl")).returncode == 0
    changed = run(reproduce_command(yaml_dir, output, "--algos", "rmarl", "--deterministic"))
    assert changed.returncode == 2
    assert "holds a grid made with other settings (deterministic: False -> True)" in changed.stderr
    assert "Traceback" not in changed.stderr
    # an edited YAML would mix runs of two configurations: refused, naming the run and the key
    rmarl_yaml = yaml_dir / "rmarl.yml"
    rmarl_yaml.write_text(rmarl_yaml.read_text().replace("batch_size: 32", "batch_size: 64"))
    edited = run(reproduce_command(yaml_dir, output, "--algos", "rmarl"))
    assert edited.returncode == 2
    assert "train:simple_spread_v3/rmarl_adversary_s0 was trained with other hyperparameters (changed: batch_size)" in (
        edited.stderr
    )


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--budget", "lots"], "--budget must be paper, zoo or a positive number of steps, got 'lots'"),
        (["--algos", "rmarl", "ppo"], "Unknown algo 'ppo'"),
        (["--envs", "simple_sprad_v3"], "did you mean 'simple_spread_v3'"),
        (["--seeds", "0", "0"], "--seeds has duplicates"),
        (["--test-episodes", "10", "--test-envs", "11"], "--test-envs must be in [1, --test-episodes], got 11"),
    ],
)
def test_bad_reproduce_arguments_fail_in_one_line(tmp_path, arguments, message):
    result = run([sys.executable, "-m", "sb3_rmarl.zoo", "reproduce", "-o", str(tmp_path / "grid"), *arguments])
    assert result.returncode == 2
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1


SIGNAL_GRID = ("--algos", "rmarl", "maddpg", "-j", "1")


@pytest.fixture(scope="module")
def uninterrupted_grid(tmp_path_factory):
    """The grid of the signal tests, run without interruption: what a stopped-and-resumed grid must equal."""
    folder = tmp_path_factory.mktemp("reference")
    yaml_dir, output = tiny_yaml_dir(folder / "yaml", steps=1500), folder / "grid"
    result = run(reproduce_command(yaml_dir, output, *SIGNAL_GRID))
    assert result.returncode == 0, result.stdout + result.stderr
    return output


def trained_weights(output: Path, run_name: str) -> dict:
    from sb3_rmarl.zoo.config import algorithm_class

    model = algorithm_class(run_name.split("_")[0]).load(output / "runs/simple_spread_v3" / run_name / "model.zip")
    return model.policy.state_dict()


@pytest.mark.slow
@pytest.mark.parametrize("stop_signal", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_the_grid_cleanly_and_the_rerun_redoes_nothing(tmp_path, stop_signal, uninterrupted_grid):
    yaml_dir, output = tiny_yaml_dir(tmp_path / "yaml", steps=1500), tmp_path / "grid"
    command = reproduce_command(yaml_dir, output, *SIGNAL_GRID)
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    # a training finished and the next one in flight (config.yml is the first file a training writes):
    # a signal between two jobs would stop the grid with no run state to resume
    while time.monotonic() < deadline and not (
        list(output.glob("runs/*/*/train.json")) and len(list(output.glob("runs/*/*/config.yml"))) >= 2
    ):
        time.sleep(0.05)
    process.send_signal(stop_signal)
    stdout, stderr = process.communicate(timeout=300)
    assert process.returncode == 128 + stop_signal, stdout + stderr
    assert "rerun the same command to resume" in stdout
    assert "Traceback" not in stderr
    finished = result_files(output)
    assert 0 < len([name for name in finished if name.endswith("train.json")]) < 4  # half-finished
    # the training in flight stopped at a step boundary and left its run state
    assert list(output.glob("runs/*/*/run_state/LATEST")) and list(output.glob("runs/*/*/run_state/progress.npz"))

    resumed = run(command)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    after = result_files(output)
    assert {name: after[name] for name in finished} == finished  # nothing finished was redone
    assert json.loads((output / "results.json").read_text())["jobs"].keys() == {
        job.key for job in plan_grid(["simple_spread_v3"], ["rmarl", "maddpg"], [0])
    }
    # ... and the whole grid, the run continued from its run state included, equals the uninterrupted one
    trains = sorted(path.parent.name for path in output.glob("runs/*/*/train.json"))
    assert len(trains) == 4
    assert any(
        json.loads((output / "runs/simple_spread_v3" / name / "train.json").read_text())["resumed"] for name in trains
    )
    for name in trains:
        ours = np.load(output / "runs/simple_spread_v3" / name / "episodes.npz")["team_rewards"]
        reference = np.load(uninterrupted_grid / "runs/simple_spread_v3" / name / "episodes.npz")["team_rewards"]
        assert np.array_equal(ours, reference), name
        ours, reference = trained_weights(output, name), trained_weights(uninterrupted_grid, name)
        assert all(th.equal(ours[key], reference[key]) for key in reference), name
    assert not list(output.glob("runs/*/*/run_state"))  # finished runs drop their run state


@pytest.mark.slow
def test_ray_backend_runs_the_same_grid_on_a_local_ray_instance(tmp_path):
    pytest.importorskip("ray")
    yaml_dir, output = tiny_yaml_dir(tmp_path / "yaml"), tmp_path / "grid"
    result = run(reproduce_command(yaml_dir, output, "--algos", "rmarl", "--backend", "ray"))
    assert result.returncode == 0, result.stdout + result.stderr
    results = json.loads((output / "results.json").read_text())
    assert len(results["jobs"]) == 1 + 3 and set(results["jobs"].values()) == {"done"}
    assert "RMARL w/ chi*" in results["results"]["simple_spread_v3"]["test"]


def test_a_grid_recorded_before_test_envs_existed_played_its_tests_in_one_env(tmp_path):
    import argparse

    from sb3_rmarl.zoo.reproduce import add_arguments, check_arguments, check_grid_settings

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    output = tmp_path / "grid"
    output.mkdir()
    older = {"budget": "paper", "test_episodes": 2000, "deterministic": False, "yaml_dir": ""}
    (output / "grid.json").write_text(json.dumps(older))
    check_grid_settings(check_arguments(parser.parse_args(["-o", str(output), "--test-envs", "1"]))[-1])
    with pytest.raises(ValueError, match=r"other settings \(test_envs: 1 -> 100\)"):
        check_grid_settings(check_arguments(parser.parse_args(["-o", str(output)]))[-1])
