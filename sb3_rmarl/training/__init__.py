"""Training above the algorithms: exact run states, the callbacks and signal handling of a resumable run, and
the learned attacker (an RL attacker trained against a frozen victim with this package's MADDPG)."""

from sb3_rmarl.training.attacker import AttackerEnv, train_learned_attacker
from sb3_rmarl.training.callbacks import EpisodeRecorder
from sb3_rmarl.training.resume import has_run_state, load_run_state, remaining_timesteps, save_run_state

__all__ = [
    "AttackerEnv",
    "EpisodeRecorder",
    "has_run_state",
    "load_run_state",
    "remaining_timesteps",
    "save_run_state",
    "train_learned_attacker",
]
