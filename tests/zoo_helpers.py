"""Tiny hyperparameter files for end-to-end tests of the zoo's grid commands (seconds per run)."""

from pathlib import Path

OFF_POLICY_TINY = """
default:
  n_timesteps: {steps}
  learning_starts: 100
  batch_size: 32
  train_freq: 50
  buffer_size: 5000
  policy_kwargs:
    net_arch: [16]
"""
RMARL_EXTRA = """
  gda_steps: 2
  adversary_net_arch: [16]
"""
MAPPO_TINY = """
default:
  n_timesteps: 400
  n_envs: 2
  n_steps: 100
  batch_size: 100
  n_epochs: 2
  continuous_actions: false
  policy_kwargs:
    net_arch: [16]
"""


def tiny_yaml_dir(folder: Path, steps: int = 400) -> Path:
    folder.mkdir()
    for algo in ("maddpg", "m3ddpg"):
        (folder / f"{algo}.yml").write_text(OFF_POLICY_TINY.format(steps=steps))
    (folder / "rmarl.yml").write_text(OFF_POLICY_TINY.format(steps=steps) + RMARL_EXTRA)
    (folder / "mappo.yml").write_text(MAPPO_TINY)
    return folder
