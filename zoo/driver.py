"""The zoo's resumable training driver for grid jobs (``reproduce``, ``robustness``): one run into its folder.

A run writes ``config.yml``, ``model.zip`` (and RMARL's ``chi.zip``) and every training episode's reward
(``episodes.npz``). A grid's stop request ends it at a collection boundary with its run state and the
episodes recorded so far; the next attempt continues from them, bit-identically.
"""

from __future__ import annotations

import io
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from sb3_rmarl.common.reward_scale import has_paper_scale, to_paper_scale
from sb3_rmarl.common.save_util import atomic_write
from sb3_rmarl.training.callbacks import EpisodeRecorder
from sb3_rmarl.training.resume import has_run_state, load_run_state, remaining_timesteps, save_run_state
from sb3_rmarl.zoo import grid
from sb3_rmarl.zoo.config import algorithm_class, make_run_env, split_run_keys
from sb3_rmarl.zoo.experiment import write_yaml

RUN_STATE_DIR, RECORDER_FILE = "run_state", "episodes_so_far.npz"


def train_run(
    folder: Path, algo_name: str, env_id: str, seed: int, hyperparams: dict[str, Any], grid_output: str
) -> dict[str, Any] | None:
    """Train ``algo_name`` with ``hyperparams`` into ``folder`` (``model.zip``, RMARL's ``chi.zip``, every
    training episode's reward in ``episodes.npz``); returns the training summary, or ``None`` when the
    grid's stop request ended it early.

    A stopped run leaves its run state (:func:`~sb3_rmarl.training.resume.save_run_state`) and the
    episodes recorded so far; the next attempt continues from them, bit-identically.
    """
    folder.mkdir(parents=True, exist_ok=True)
    write_yaml(folder / "config.yml", hyperparams)
    run, kwargs = split_run_keys(hyperparams)

    def make_env():
        return make_run_env(env_id, run, seed)

    algo = algorithm_class(algo_name)
    recorder, earlier_seconds, model = EpisodeRecorder(), 0.0, None
    saved = _saved_episodes(folder)
    if saved is not None:
        model = load_run_state(folder / RUN_STATE_DIR, env=make_env(), verbose=0)
        if model.num_timesteps != int(saved["num_timesteps"]):
            model = None  # killed between the two writes of a stop: the files disagree, start over
        else:
            recorder.restore(saved)
            earlier_seconds = float(saved["seconds"])
            n_steps, reset = remaining_timesteps(model), False
    if model is None:
        model = algo("MlpPolicy", make_env(), seed=seed, verbose=0, **kwargs)
        n_steps, reset = int(run["n_timesteps"]), True
    start = time.perf_counter()
    model.learn(n_steps, callback=[recorder, grid.stop_callback(grid_output)], reset_num_timesteps=reset)
    wall_time = earlier_seconds + time.perf_counter() - start
    if remaining_timesteps(model) > 0:  # stopped on request, at a collection boundary
        save_run_state(model, folder / RUN_STATE_DIR)
        arrays = {**recorder.state_arrays(), "num_timesteps": model.num_timesteps, "seconds": wall_time}
        atomic_write(folder / RECORDER_FILE, _npz_bytes(arrays))
        return None
    model.save(folder / "model.zip")
    if hasattr(model, "save_adversary"):
        model.save_adversary(folder / "chi.zip")
    shutil.rmtree(folder / RUN_STATE_DIR, ignore_errors=True)  # its replay buffer alone can be 100+ MB
    (folder / RECORDER_FILE).unlink(missing_ok=True)
    team = np.asarray(recorder.team_rewards)
    np.savez(folder / "episodes.npz", team_rewards=team, timesteps=np.asarray(recorder.timesteps))
    last = team[-1000:]
    summary = {
        "algo": algo.__name__,
        "n_timesteps": int(run["n_timesteps"]),
        "wall_time_s": wall_time,
        "resumed": not reset,
        "train_episodes": len(team),
        "train_last1000_mean": float(last.mean()),
        "train_last1000_std": float(last.std()),
        "train_last1000_agent_means": np.mean(recorder.agent_rewards[-1000:], axis=0).tolist(),
    }
    if has_paper_scale(env_id) and not run.get("env_kwargs"):
        summary["train_last1000_paper_mean"] = float(np.mean(to_paper_scale(env_id, last)))
    return summary


def _saved_episodes(folder: Path) -> dict[str, Any] | None:
    """What a stopped attempt recorded, if it left a run state too."""
    if not (has_run_state(folder / RUN_STATE_DIR) and (folder / RECORDER_FILE).is_file()):
        return None
    with np.load(folder / RECORDER_FILE, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


def _npz_bytes(arrays: dict[str, Any]) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()
