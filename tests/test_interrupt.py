"""``zoo train`` under SIGTERM, SIGINT, SIGKILL: a clean exit, a run state, ``--resume`` finishing the same run."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch as th

from sb3_rmarl.common.save_util import load_checkpoint

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX signals")

N_TIMESTEPS = 3000
TRAIN = [
    "train",
    "--algo",
    "maddpg",
    "--env",
    "simple_spread_v3",
    "-n",
    str(N_TIMESTEPS),
    "--eval-freq",
    "500",
    "--eval-episodes",
    "2",
    "-params",
    "learning_starts:100",
    "batch_size:32",
    "train_freq:10",
    "buffer_size:5000",
]
EXPERIMENT = ("maddpg", "simple_spread_v3_1")
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}  # the test reads the progress lines as they are printed


def zoo(*args):
    command = [sys.executable, "-m", "sb3_rmarl.zoo", *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=300, env=ENV)


def _default_signal_handlers():
    # A test run launched in the background (nohup, `&`, some CI runners) inherits SIGINT ignored,
    # and `zoo train` rightly keeps an ignored signal ignored: give the child the terminal's default.
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def start(folder, *extra):
    command = [sys.executable, "-m", "sb3_rmarl.zoo", *TRAIN, "-f", str(folder), *extra]
    return subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        preexec_fn=_default_signal_handlers,
    )


def wait_for_line(process, text, timeout=120):
    """Read the process's stdout until a line contains ``text`` (training is then under way)."""
    deadline = time.monotonic() + timeout
    for line in process.stdout:
        if text in line:
            return
        assert time.monotonic() < deadline, f"no {text!r} within {timeout} s"
    raise AssertionError(f"the process ended without printing {text!r}: {process.wait()} {process.stderr.read()}")


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    folder = tmp_path_factory.mktemp("uninterrupted")
    result = zoo(*TRAIN, "-f", str(folder))
    assert result.returncode == 0, result.stderr
    return folder.joinpath(*EXPERIMENT)


def assert_same_outputs(expected, actual):
    """Final weights and optimisers, replay buffer and evaluation history are bit-identical."""
    (data_a, tensors_a), (data_b, tensors_b) = (load_checkpoint(d / "simple_spread_v3.zip") for d in (expected, actual))
    assert data_a["num_timesteps"] == data_b["num_timesteps"] == N_TIMESTEPS

    def equal(a, b):
        if isinstance(a, th.Tensor):
            return th.equal(a, b)
        if isinstance(a, dict):
            return a.keys() == b.keys() and all(equal(a[k], b[k]) for k in a)
        if isinstance(a, (list, tuple)):
            return len(a) == len(b) and all(equal(x, y) for x, y in zip(a, b))
        return a == b

    assert equal(tensors_a, tensors_b)  # policy and every optimiser
    for name in ("replay_buffer.npz", "evaluations.npz"):
        with np.load(expected / name) as a, np.load(actual / name) as b:
            assert a.files == b.files and all(np.array_equal(a[key], b[key]) for key in a.files), name


@pytest.mark.slow
@pytest.mark.parametrize(("signum", "status"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)], ids=["SIGTERM", "SIGINT"])
def test_a_signal_saves_the_run_state_and_resume_finishes_the_same_run(uninterrupted, tmp_path, signum, status):
    process = start(tmp_path)
    wait_for_line(process, "Eval num_timesteps=1000")  # updates and evaluations have happened
    process.send_signal(signum)
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == status, stderr
    assert "Traceback" not in stderr
    message = [line for line in stderr.splitlines() if line.startswith("Interrupted by")]
    assert message and f"Interrupted by {signal.Signals(signum).name}" in message[0] and "--resume" in message[0]
    exp_dir = tmp_path.joinpath(*EXPERIMENT)
    assert (exp_dir / "run_state" / "LATEST").is_file()

    resumed = zoo("train", "--resume", str(exp_dir))
    assert resumed.returncode == 0, resumed.stderr
    assert "Resuming MADDPG on simple_spread_v3 at step" in resumed.stdout
    assert not (exp_dir / "run_state").exists()  # finished: nothing left to resume
    assert_same_outputs(uninterrupted, exp_dir)


@pytest.mark.slow
def test_a_killed_run_resumes_from_its_last_periodic_run_state(uninterrupted, tmp_path):
    process = start(tmp_path, "--save-freq", "1000")
    wait_for_line(process, "Eval num_timesteps=1500")  # the run state of step 1000 is on disk
    process.kill()  # SIGKILL: nothing is saved on the way out
    process.communicate(timeout=60)
    exp_dir = tmp_path.joinpath(*EXPERIMENT)
    assert (exp_dir / "rl_model_1000_steps.zip").is_file()  # the rl-zoo model checkpoints are still written

    resumed = zoo("train", "--resume", str(exp_dir))
    assert resumed.returncode == 0, resumed.stderr
    assert "at step 1000 of 3000" in resumed.stdout
    assert_same_outputs(uninterrupted, exp_dir)


def test_resume_refusals_are_one_line_errors(uninterrupted, tmp_path):
    finished = zoo("train", "--resume", str(uninterrupted))
    assert finished.returncode == 2 and "has no run state to resume" in finished.stderr
    not_an_experiment = zoo("train", "--resume", str(tmp_path))
    assert not_an_experiment.returncode == 2 and "not an experiment folder" in not_an_experiment.stderr
    conflicting = zoo("train", "--resume", str(uninterrupted), "-n", "10")
    assert conflicting.returncode == 2 and "drop --n-timesteps" in conflicting.stderr
    for result in (finished, not_an_experiment, conflicting):
        assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr
