"""A process killed (SIGKILL) at any moment while saving leaves the previous checkpoint loadable."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from sb3_rmarl import RMARL
from sb3_rmarl.wrappers import make_marl_env

# Saves the same model over and over, each time with a new step counter, as fast as it can.
SAVER = """
import sys, torch
torch.set_num_threads(1)
from sb3_rmarl import RMARL
from sb3_rmarl.wrappers import make_marl_env
model = RMARL("MlpPolicy", make_marl_env("simple_spread_v3"), seed=0, buffer_size=1000)
model.save(sys.argv[1])
print("ready", flush=True)
step = 0
while True:
    step += 1
    model.num_timesteps = step
    model.save(sys.argv[1])
"""


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX signals")
def test_sigkill_while_saving_never_leaves_a_broken_checkpoint(tmp_path):
    path = tmp_path / "model.zip"
    rng = np.random.default_rng(0)
    counters = []
    for _ in range(5):
        saver = subprocess.Popen([sys.executable, "-c", SAVER, str(path)], stdout=subprocess.PIPE, text=True)
        assert saver.stdout.readline().strip() == "ready"
        time.sleep(float(rng.uniform(0.05, 0.6)))  # somewhere inside some save
        os.kill(saver.pid, signal.SIGKILL)
        saver.wait()
        model = RMARL.load(path, env=make_marl_env("simple_spread_v3"))  # never raises
        counters.append(model.num_timesteps)
        leftovers = [p.name for p in tmp_path.iterdir() if p.name != "model.zip"]
        assert all(name.startswith(".model.zip.tmp-") for name in leftovers)  # only a dead temp file, if any
    assert max(counters) > 0  # saves really were interrupted mid-stream, not before the first one
