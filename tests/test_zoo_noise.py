"""The zoo's exploration noise keys, as rl-baselines3-zoo's: ``noise_type`` (``normal``, ``ornstein-uhlenbeck``)
and ``noise_std`` in a YAML block or ``-params`` become the off-policy algorithms' ``action_noise``, sized to the
env's joint action shape; bad values are one-line errors; checkpoints keep the noise."""

import numpy as np
import pytest
import yaml
from gymnasium import spaces
from pettingzoo import ParallelEnv
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

from sb3_rmarl import MADDPG, RMARL
from sb3_rmarl.wrappers import make_marl_env, register_env
from sb3_rmarl.zoo.cli import main
from sb3_rmarl.zoo.config import action_noise, algorithms, load_hyperparams, model_kwargs, validate_keys

ENV_ID = "noise_drift_v0"


class Drift(ParallelEnv):
    """Two agents with their own Box actions outside [0, 1] (3 forces in [-2, 2], 2 in [-1, 1]), 10 steps."""

    metadata, possible_agents, render_mode = {"name": ENV_ID}, ["pusher", "steerer"], None
    widths = {"pusher": (3, 2.0), "steerer": (2, 1.0)}

    def observation_space(self, agent):
        return spaces.Box(-np.inf, np.inf, (2,), np.float32)

    def action_space(self, agent):
        size, bound = self.widths[agent]
        return spaces.Box(-bound, bound, (size,), np.float32)

    def reset(self, seed=None, options=None):
        self.rng, self.t, self.agents = np.random.default_rng(seed), 0, list(self.possible_agents)
        self.position = self.rng.uniform(-1, 1, 2)
        return self.observe(), {agent: {} for agent in self.agents}

    def observe(self):
        return {agent: self.position.astype(np.float32) for agent in self.possible_agents}

    def step(self, actions):
        self.position += 0.05 * (actions["pusher"][:2] + actions["steerer"])
        self.t += 1
        done = self.t >= 10
        self.agents = [] if done else self.agents
        reward = -float(np.abs(self.position).sum())
        every = self.possible_agents
        return (
            self.observe(),
            dict.fromkeys(every, reward),
            dict.fromkeys(every, False),
            dict.fromkeys(every, done),
            {agent: {} for agent in every},
        )


register_env(ENV_ID, Drift)

TINY = """
default:
  n_timesteps: 200
  learning_starts: 50
  batch_size: 16
  train_freq: 10
  buffer_size: 1000
  policy_kwargs:
    net_arch: [16]
{block}
"""


def tiny_yaml(tmp_path, block):
    path = tmp_path / "maddpg.yml"
    path.write_text(TINY.format(block=block))
    return path


def test_the_noise_keys_become_action_noise_sized_to_the_joint_action_shape(tmp_path):
    path = tiny_yaml(tmp_path, f"{ENV_ID}:\n  noise_type: normal\n  noise_std: 0.1\n")
    hyperparams = load_hyperparams("maddpg", ENV_ID, path)
    assert hyperparams["noise_type"] == "normal" and hyperparams["noise_std"] == 0.1
    env = make_marl_env(ENV_ID, seed=0)
    assert env.action_space.shape == (2, 3)  # [n_agents, max_act_dim]
    noise = action_noise(hyperparams, env.action_space, ENV_ID)
    assert type(noise) is NormalActionNoise
    assert np.array_equal(noise._mu, np.zeros((2, 3))) and np.array_equal(noise._sigma, np.full((2, 3), 0.1))
    ou = action_noise({"noise_type": "ornstein-uhlenbeck", "noise_std": 0.3}, env.action_space, ENV_ID)
    assert type(ou) is OrnsteinUhlenbeckActionNoise and np.array_equal(ou._sigma, np.full((2, 3), 0.3))
    # without the keys: no noise, the constructor arguments as they were
    assert action_noise({"n_timesteps": 5}, env.action_space, ENV_ID) is None
    assert model_kwargs({}, {"batch_size": 3}, env, ENV_ID) == {"batch_size": 3}
    built = model_kwargs({"noise_type": "normal", "noise_std": 0.2}, {"batch_size": 3}, env, ENV_ID)
    assert built["batch_size"] == 3 and np.array_equal(built["action_noise"]._sigma, np.full((2, 3), 0.2))


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (
            lambda: validate_keys({"noise_type": "gaussian"}, algorithms()["maddpg"], "x.yml [default]"),
            r"^x.yml \[default\]: unknown noise_type 'gaussian'; valid: normal, ornstein-uhlenbeck$",
        ),
        (
            lambda: validate_keys({"noise_std": -0.1}, algorithms()["rmarl"], "x"),
            r"^x: noise_std must be a finite number >= 0, got -0.1$",
        ),
        (lambda: validate_keys({"noise_std": "big"}, algorithms()["maddpg"], "x"), "got 'big'"),
        (lambda: validate_keys({"noise_std": True}, algorithms()["maddpg"], "x"), "got True"),
        (
            lambda: validate_keys({"noise_type": "normal"}, algorithms()["mappo"], "x"),
            r"^x: 'noise_type' is the action noise of the off-policy algorithms; MAPPO explores with its own",
        ),
        (
            lambda: validate_keys({"action_noise": {"std": 1}}, algorithms()["maddpg"], "x"),
            r"^x: give action_noise as noise_type and noise_std",
        ),
        (
            lambda: action_noise({"noise_type": "normal"}, spaces.Box(-1, 1, (2, 3)), ENV_ID),
            rf"^'{ENV_ID}': noise_type is given without noise_std; set both",
        ),
        (
            lambda: action_noise({"noise_std": 0.1}, spaces.Box(-1, 1, (2, 3)), ENV_ID),
            rf"^'{ENV_ID}': noise_std is given without noise_type; set both",
        ),
        (
            lambda: action_noise({"noise_type": "normal", "noise_std": 0.1}, spaces.MultiDiscrete([5, 5]), "x"),
            r"^'x': noise_type needs Box actions, the env's are MultiDiscrete\(\[5 5\]\)",
        ),
    ],
)
def test_bad_noise_settings_are_one_line_errors(call, message):
    with pytest.raises(ValueError, match=message) as error:
        call()
    assert "\n" not in str(error.value)


def test_a_bad_noise_type_in_a_file_names_the_file_and_block(tmp_path):
    path = tiny_yaml(tmp_path, f"{ENV_ID}:\n  noise_type: uniform\n  noise_std: 0.1\n")
    with pytest.raises(ValueError, match=rf"maddpg.yml \[{ENV_ID}\]: unknown noise_type 'uniform'"):
        load_hyperparams("maddpg", ENV_ID, path)


def test_blocks_of_envs_of_a_missing_extra_are_kept_other_unknown_ones_refused(tmp_path, monkeypatch):
    from sb3_rmarl.zoo import config

    path = tiny_yaml(tmp_path, "sisl/multiwlker_v10:\n  noise_type: normal\n  noise_std: 0.1\n")
    monkeypatch.setitem(config.OPTIONAL_ENV_PREFIXES, "sisl/", False)  # as where the sisl extra is missing
    assert load_hyperparams("maddpg", ENV_ID, path)["n_timesteps"] == 200
    monkeypatch.setitem(config.OPTIONAL_ENV_PREFIXES, "sisl/", True)  # installed: the id must be registered
    with pytest.raises(ValueError, match=r"unknown env section 'sisl/multiwlker_v10'"):
        load_hyperparams("maddpg", ENV_ID, path)


def test_blocks_of_another_release_of_a_registered_env_are_kept(tmp_path):
    # the zoo's files carry blocks of envs at the newest release (sisl/multiwalker_v10 of PettingZoo 1.28); an
    # install with another release of the env (1.27's multiwalker_v9) reads them, and they apply to no env here
    path = tiny_yaml(tmp_path, "simple_spread_v99:\n  batch_size: 7\nsimple_sprad_v3:\n  batch_size: 7\n")
    with pytest.raises(ValueError, match=r"unknown env section 'simple_sprad_v3'"):
        load_hyperparams("maddpg", ENV_ID, path)
    path = tiny_yaml(tmp_path, "simple_spread_v99:\n  batch_size: 7\nsisl/waterworld_v4:\n  batch_size: 7\n")
    # waterworld's block too, on a PettingZoo that dropped it (1.26 on)
    assert load_hyperparams("maddpg", ENV_ID, path)["batch_size"] != 7


@pytest.mark.parametrize(
    ("algo", "settings", "noise_class"),
    [
        ("maddpg", ["noise_type:normal", "noise_std:0.1"], NormalActionNoise),
        ("rmarl", ["noise_type:ornstein-uhlenbeck", "noise_std:0.2", "gda_steps:2"], OrnsteinUhlenbeckActionNoise),
    ],
)
def test_zoo_train_explores_with_the_noise_and_its_checkpoint_keeps_it(tmp_path, algo, settings, noise_class):
    path = tiny_yaml(tmp_path, "")
    arguments = ["train", "--algo", algo, "--env", ENV_ID, "-f", str(tmp_path / "logs"), "-yaml", str(path)]
    # 205 steps in collections of 5: the run stops inside an episode, where the Ornstein-Uhlenbeck process is not
    # at its reset value
    settings = [*settings, "train_freq:5"]
    assert main([*arguments, "-n", "205", "--eval-freq", "0", "--verbose", "0", "-params", *settings]) == 0
    run = tmp_path / "logs" / algo / f"{ENV_ID}_1"
    config = yaml.safe_load((run / "config.yml").read_text())
    assert {key: config[key] for key in ("noise_type", "noise_std")} == {
        key: yaml.safe_load(value) for key, value in (item.split(":", 1) for item in settings[:2])
    }
    loaded = (RMARL if algo == "rmarl" else MADDPG).load(run / f"{ENV_ID}.zip")
    noise = loaded.action_noise
    std = float(settings[1].split(":")[1])
    assert type(noise) is noise_class and np.array_equal(noise._sigma, np.full((2, 3), std))
    assert np.array_equal(noise._mu, np.zeros((2, 3)))
    if noise_class is OrnsteinUhlenbeckActionNoise:
        # the process ran during training, and the checkpoint goes on from where it stood
        assert np.any(noise.noise_prev != 0)
        again = RMARL.load(run / f"{ENV_ID}.zip").action_noise
        assert np.array_equal(again.noise_prev, noise.noise_prev) and again._theta == noise._theta


def test_a_noise_type_for_mappo_fails_the_zoo_command_in_one_line(tmp_path, capsys):
    path = tmp_path / "mappo.yml"
    path.write_text("default:\n  n_timesteps: 100\n  noise_type: normal\n  noise_std: 0.1\n")
    arguments = ["train", "--algo", "mappo", "--env", ENV_ID, "-f", str(tmp_path), "-yaml", str(path)]
    assert main([*arguments, "--eval-freq", "0"]) == 2
    assert capsys.readouterr().err == (
        "error: mappo.yml [default]: 'noise_type' is the action noise of the off-policy algorithms; MAPPO explores "
        "with its own stochastic policy\n"
    )
