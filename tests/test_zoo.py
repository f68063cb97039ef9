"""The zoo: hyperparameter validation, and the CLI end to end at tiny budgets (subprocesses)."""

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from sb3_rmarl.wrappers import MPE_ENV_IDS
from sb3_rmarl.wrappers.mpe import RENAMED_IN_MPE2_1_2
from sb3_rmarl.zoo.attacks import attack_config
from sb3_rmarl.zoo.config import HYPERPARAMS_DIR, algorithms, load_hyperparams, parse_overrides, validate_keys

TINY = ["-params", "learning_starts:200", "batch_size:32", "train_freq:10", "buffer_size:5000"]


def zoo(*args, check=True):
    result = subprocess.run([sys.executable, "-m", "sb3_rmarl.zoo", *args], capture_output=True, text=True, timeout=600)
    if check and result.returncode != 0:
        raise AssertionError(f"zoo {args} failed:\n{result.stdout}\n{result.stderr}")
    return result


@pytest.mark.parametrize("algo", sorted(algorithms()))
def test_every_hyperparameter_file_covers_all_scenarios_and_builds(algo):
    path = HYPERPARAMS_DIR / f"{algo}.yml"
    if not path.exists():
        pytest.skip(f"no hyperparameter file for {algo} yet")
    sections = set(yaml.safe_load(path.read_text()))
    # a block per scenario under its paper id; mpe2's own new names of renamed scenarios take the default block
    renamed = set(RENAMED_IN_MPE2_1_2.values())
    assert sections >= {"default", *(env_id for env_id in MPE_ENV_IDS if env_id not in renamed)}
    for env_id in MPE_ENV_IDS:
        assert load_hyperparams(algo, env_id)["n_timesteps"] > 0


def test_paper_scenarios_use_table_one():
    for env_id in ("simple_spread_v3", "simple_speaker_listener_v4", "simple_push_v3"):
        rmarl = load_hyperparams("rmarl", env_id)
        expected = {
            "learning_rate": 0.01,
            "gamma": 0.95,
            "batch_size": 1024,
            "tau": 0.01,
            "gda_steps": 20,
            "perturbation_radius": 1.0,
            "buffer_size": 1_000_000,
            "n_timesteps": 250_000,
        }
        assert {key: rmarl[key] for key in expected} == expected
        assert rmarl["policy_kwargs"] == {"net_arch": [64, 64]}


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: validate_keys({"batch_sise": 3}, algorithms()["rmarl"], "x"), "did you mean 'batch_size'"),
        (lambda: validate_keys({"seed": 3}, algorithms()["maddpg"], "x"), "'seed' is set by the zoo command line"),
        (lambda: validate_keys({"gda_steps": 3}, algorithms()["maddpg"], "x"), "unknown hyperparameter 'gda_steps'"),
        (lambda: load_hyperparams("maddpgg", "simple_spread_v3"), "Unknown algo 'maddpgg'"),
        (lambda: load_hyperparams("maddpg", "simple_sprad_v3"), "did you mean 'simple_spread_v3'"),
        (lambda: parse_overrides(["batch_size=3"]), "must look like key:value"),
        (lambda: parse_overrides(["net_arch:[64, 64"]), "not valid YAML"),
        (lambda: attack_config("pgd-value"), "Unknown attack 'pgd-value'"),
    ],
)
def test_config_errors_name_the_culprit(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_bad_yaml_files_are_refused(tmp_path):
    empty, broken, typo = tmp_path / "empty.yml", tmp_path / "broken.yml", tmp_path / "typo.yml"
    empty.write_text("")
    broken.write_text("default: [unclosed\n")
    typo.write_text("simple_sprad_v3:\n  batch_size: 3\n")
    for path, message in ((empty, "is empty"), (broken, "not valid YAML"), (typo, "unknown env section")):
        with pytest.raises(ValueError, match=message):
            load_hyperparams("maddpg", "simple_spread_v3", path)


def test_overrides_are_parsed_safely_never_evaluated():
    parsed = parse_overrides(["policy_kwargs:{net_arch: [32, 32]}", "learning_rate:1e-3", "x:__import__('os')"])
    assert parsed["policy_kwargs"] == {"net_arch": [32, 32]}
    assert parsed["learning_rate"] == pytest.approx(1e-3)
    assert parsed["x"] == "__import__('os')"  # a string, never code


@pytest.mark.slow
def test_cli_train_continue_enjoy_evaluate_plot(tmp_path):
    logs = str(tmp_path / "logs")
    zoo(
        "train",
        "--algo",
        "rmarl",
        "--env",
        "simple_spread_v3",
        "-f",
        logs,
        "-n",
        "400",
        *TINY,
        "gda_steps:2",
        "--eval-freq",
        "200",
        "--eval-episodes",
        "2",
        "--save-freq",
        "200",
        "--verbose",
        "0",
    )
    run = tmp_path / "logs" / "rmarl" / "simple_spread_v3_1"
    for name in (
        "simple_spread_v3.zip",
        "best_model.zip",
        "evaluations.npz",
        "config.yml",
        "args.yml",
        "command.txt",
        "rl_model_200_steps.zip",
        "replay_buffer.npz",
        "simple_spread_v3_chi.zip",
    ):
        assert (run / name).exists(), name
    assert yaml.safe_load((run / "config.yml").read_text())["gda_steps"] == 2
    assert np.load(run / "evaluations.npz")["results"].shape == (2, 2)

    zoo(
        "train",
        "--algo",
        "rmarl",
        "--env",
        "simple_spread_v3",
        "-f",
        logs,
        "-n",
        "200",
        "--eval-freq",
        "0",
        "-i",
        str(run / "simple_spread_v3.zip"),
        "--verbose",
        "0",
    )
    from sb3_rmarl import RMARL

    continued = RMARL.load(tmp_path / "logs" / "rmarl" / "simple_spread_v3_2" / "simple_spread_v3.zip")
    assert continued.num_timesteps == 600

    enjoyed = zoo(
        "enjoy",
        "--algo",
        "rmarl",
        "--env",
        "simple_spread_v3",
        "-f",
        logs,
        "--exp-id",
        "1",
        "-n",
        "1",
        "--attack",
        f"chi:{run / 'simple_spread_v3_chi.zip'}",
    )
    assert "mean team reward" in enjoyed.stdout
    gif = run / "simple_spread_v3_chi.gif"
    assert gif.exists() and gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")

    evaluated = zoo(
        "evaluate",
        "--env",
        "simple_spread_v3",
        "-f",
        logs,
        "--models",
        "rmarl:1",
        "rmarl:2",
        "--attacks",
        "none",
        "noise",
        "pgd-critic",
        "search-action",
        "-n",
        "2",
        "--output",
        str(tmp_path / "rob"),
    )
    assert "| RMARL (simple_spread_v3_1/simple_spread_v3.zip) |" in evaluated.stdout
    assert "search-action (d=1)" in evaluated.stdout
    assert (tmp_path / "rob.csv").exists() and (tmp_path / "rob.json").exists()

    zoo("plot", "--env", "simple_spread_v3", "-f", logs, "--algos", "rmarl", "-o", str(tmp_path / "curves.png"))
    zoo("plot", "--robustness", str(tmp_path / "rob.json"), "-o", str(tmp_path / "bars.png"))
    assert (tmp_path / "curves.png").read_bytes()[:4] == b"\x89PNG"


def test_cli_errors_are_one_line_with_exit_status_2(tmp_path):
    result = zoo("train", "--algo", "rmarl", "--env", "simple_spread_v3", "-params", "batch_sise:3", check=False)
    assert result.returncode == 2
    assert (
        result.stderr.strip()
        == "error: -params: unknown hyperparameter 'batch_sise' for RMARL; did you mean 'batch_size'?"
    )
    missing = zoo("enjoy", "--algo", "maddpg", "--env", "simple_spread_v3", "-f", str(tmp_path), check=False)
    assert missing.returncode == 2 and "no experiment of maddpg on simple_spread_v3" in missing.stderr


def test_main_job_runs_end_to_end_at_a_tiny_budget(tmp_path):
    """`make run`'s job (python -m sb3_rmarl.zoo.demo), shrunk: trains both, reloads, attacks, prints the table."""
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "sb3_rmarl.zoo.demo",
            "--timesteps",
            "300",
            "--test-episodes",
            "2",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    header = next(line for line in lines if line.startswith("| model |"))
    assert header.split(" | ")[1:3] == ["clean", "truncated normal"] and "worst unseen" in header
    rows = {line.split(" | ")[0]: line for line in lines if line.startswith(("| MADDPG |", "| RMARL (recommended) |"))}
    assert len(rows) == 2 and rows["| RMARL (recommended)"].count("(trained on)") == 2
    assert "(trained on)" not in rows["| MADDPG"]
    assert any(line.startswith("verdict: ") for line in lines) and "a random policy scores" in result.stdout
    summary = json.loads((tmp_path / "demo.json").read_text())
    assert summary["timesteps"] == 300 and set(summary["training_seconds"]) == {"maddpg", "rmarl"}
    assert (tmp_path / "chi_star.zip").exists() and (tmp_path / "robustness_rmarl.json").exists()


def test_the_main_job_trains_the_recommended_configuration_and_states_its_verdict_honestly():
    from sb3_rmarl.rmarl import recommended_options
    from sb3_rmarl.zoo import demo

    settings = demo.model_settings("rmarl")
    recommended = recommended_options(demo.ENV_ID)  # the demo's env declares no codes: no policy_kwargs to decode
    assert {key: settings[key] for key in recommended} == recommended
    assert demo.model_settings("maddpg")["batch_size"] == settings["batch_size"]  # the same budget for both

    def rows(robust_worst, robust_clean, robust_noise):
        cell = lambda mean: {"mean": mean, "ci95": 1.0}  # noqa: E731
        maddpg = {name: cell(-60.0) for name in ["clean", *demo.ATTACKS]}
        maddpg["PGD critic"] = cell(-120.0)
        robust = {name: cell(-70.0) for name in ["clean", *demo.ATTACKS]}
        robust.update({"clean": cell(robust_clean), "truncated normal": cell(robust_noise), "PGD action": cell(-70.0)})
        robust["search action"] = cell(robust_worst)
        return {
            "MADDPG": {"cells": maddpg, "worst": {"attack": "PGD critic", **cell(-120.0)}, "clean_cost": 0.0},
            demo.ROBUST: {
                "cells": robust,
                "worst": {"attack": "search action", **cell(robust_worst)},
                "clean_cost": (-60.0 - robust_clean) / 60.0,
            },
        }

    everywhere_better = rows(-59.0, -60.0, -59.0)
    for row in everywhere_better[demo.ROBUST]["cells"].values():
        row["mean"] = max(row["mean"], -59.0)
    assert demo.verdict(everywhere_better).startswith("verdict: the robust configuration holds:")
    mixed = demo.verdict(rows(-80.0, -60.0, -90.0))
    assert "holds for the worst case only" in mixed and "worse than MADDPG under truncated normal" in mixed
    assert demo.verdict(rows(-119.5, -60.0, -60.0)).startswith("verdict: not shown on this run")
    costly = demo.verdict(rows(-80.0, -66.0, -60.0))
    assert costly.startswith("verdict: not shown on this run") and "clean cost +10.0%" in costly
