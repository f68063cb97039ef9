"""PettingZoo's SISL waterworld (``sisl/waterworld_v4``) through everything, where the installed PettingZoo has it.

PettingZoo removed waterworld in 1.26 (it needs pymunk < 7), so these tests run only where PettingZoo 1.25 is
installed with its SISL dependencies: ``make test-waterworld`` builds such a venv beside the project's and runs
this file in it (CI does). The registration reads PettingZoo 1.25's ``pettingzoo.sisl.all_modules`` (it has no
env registry); an episode of the joint env equals PettingZoo's own env stepped with the same seed and actions;
MADDPG, RMARL and MAPPO train a few hundred steps, save and load, and the robustness evaluation (noise, PGD,
RMARL's chi*, a learned attacker) runs on it.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from vec_env_helpers import noise_for, train_save_load_and_attack

from sb3_rmarl import MADDPG
from sb3_rmarl.robustness import evaluate_robustness
from sb3_rmarl.training.attacker import train_learned_attacker
from sb3_rmarl.wrappers import get_agent_layout, is_cooperative, make_marl_env, registered_env_ids
from sb3_rmarl.zoo.config import load_hyperparams

WATERWORLD = "sisl/waterworld_v4"
pytestmark = [
    pytest.mark.skipif(
        WATERWORLD not in registered_env_ids(),
        reason="this PettingZoo has no waterworld (1.25 has it: make test-waterworld)",
    ),
    # Box2D's SWIG bindings warn on import under Python 3.11+; nothing here to act on
    pytest.mark.filterwarnings("ignore:builtin type .* has no __module__ attribute:DeprecationWarning"),
]
SHORT = {"max_cycles": 30}
FAST = {"learning_starts": 100, "batch_size": 32, "train_freq": 10, "buffer_size": 2_000}


def test_the_registration_layout_and_action_head():
    env = make_marl_env(WATERWORLD, n_envs=2, seed=0)
    layout = get_agent_layout(env)
    assert layout.names == ("pursuer_0", "pursuer_1") and is_cooperative(WATERWORLD)
    assert layout.obs_dims == (242, 242) and layout.act_dims == (2, 2) and layout.continuous_actions
    assert np.all(env.action_space.low == -1.0) and np.all(env.action_space.high == 1.0)
    assert MADDPG("MlpPolicy", env, seed=0, **FAST).policy.action_head == "deterministic"
    three = get_agent_layout(make_marl_env(WATERWORLD, env_kwargs={"n_pursuers": 3}))
    assert three.names == ("pursuer_0", "pursuer_1", "pursuer_2")
    with pytest.raises(ValueError, match="unknown env_kwargs for 'sisl/waterworld_v4'"):
        make_marl_env(WATERWORLD, env_kwargs={"n_fish": 3})


def test_an_episode_equals_pettingzoo_own_and_ends_at_its_time_limit():
    from pettingzoo.sisl import waterworld_v4  # only where this module runs: PettingZoo 1.25

    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (SHORT["max_cycles"], 2, 2)).astype(np.float32)
    reference = waterworld_v4.parallel_env(**SHORT)
    observations, _ = reference.reset(seed=4)
    names = reference.possible_agents
    env = make_marl_env(WATERWORLD, seed=4, env_kwargs=SHORT)
    assert np.array_equal(env.reset()[0], np.stack([observations[name] for name in names]).astype(np.float32))
    total = 0.0
    for step, action in enumerate(actions):
        observations, rewards, terminations, truncations, _ = reference.step(
            {name: action[row] for row, name in enumerate(names)}
        )
        expected = np.array([rewards[name] for name in names])
        total += expected.sum()
        obs, team_reward, dones, infos = env.step(action[None])
        assert np.array_equal(infos[0]["agent_rewards"], expected.astype(np.float32)), step
        assert team_reward[0] == np.float32(expected.sum()), step
        truth = np.stack([observations[name] for name in names]).astype(np.float32)
        if step < SHORT["max_cycles"] - 1:
            assert not dones[0] and np.array_equal(obs[0], truth), step
            continue
        assert all(truncations.values()) and not any(terminations.values())
        assert dones[0] and infos[0]["TimeLimit.truncated"] is True
        assert np.array_equal(infos[0]["terminal_observation"], truth)
        assert infos[0]["episode"]["l"] == SHORT["max_cycles"] and infos[0]["episode"]["r"] == round(total, 6)


@pytest.mark.parametrize("algo", ["maddpg", "rmarl", "mappo"])
def test_each_family_trains_saves_loads_and_is_attacked(algo, tmp_path):
    results = train_save_load_and_attack(algo, WATERWORLD, tmp_path, SHORT, seed=3)
    assert all(results[name].mean != results["clean"].mean for name in results if name != "clean")


def test_a_learned_attacker_trains_and_attacks_on_waterworld():
    env = make_marl_env(WATERWORLD, seed=0, env_kwargs=SHORT)
    victim = MADDPG("MlpPolicy", env, seed=0, action_noise=noise_for(env), **FAST).learn(200)
    attacker = train_learned_attacker(
        victim, WATERWORLD, radius=0.5, total_timesteps=200, learning_starts=100, env_kwargs=SHORT, n_envs=2
    )
    report = evaluate_robustness(
        victim, WATERWORLD, {"clean": None, "learned": attacker}, n_episodes=2, env_kwargs=SHORT, seed=3
    )
    assert [result.attack for result in report.results] == ["clean", "learned"]
    assert report.results[0].mean != report.results[1].mean


def test_the_zoo_blocks_of_waterworld_are_the_benchmark_settings():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "learning_signal.py"
    spec = importlib.util.spec_from_file_location("learning_signal", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    for algo in ("maddpg", "rmarl", "mappo"):
        config = module.CONFIGS[f"{algo}_waterworld"]
        assert config["env"] == WATERWORLD
        block = load_hyperparams(algo, WATERWORLD)
        expected = {**config["kwargs"], "n_timesteps": config["timesteps"], "n_envs": config["n_envs"]}
        if "noise_std" in config:
            expected.update(noise_type="normal", noise_std=config["noise_std"])
        assert {key: block[key] for key in expected} == expected, algo
