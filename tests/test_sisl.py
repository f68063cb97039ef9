"""PettingZoo's SISL envs (``sisl/<name>_v<N>``, the optional ``sisl`` extra) through everything.

The ids come from the installed PettingZoo's own registry; what the joint env returns is checked against
PettingZoo's env stepped with the same seed and actions (observations, team rewards, every walker ending at once
when one falls, the time limit as a truncation). MADDPG, RMARL and MAPPO train a few hundred steps on
multiwalker, save and load, and the robustness evaluation (noise, PGD, RMARL's chi*, a learned attacker) runs
on it. Without the extra these tests are skipped, and ``import sb3_rmarl.wrappers`` still works (checked in a
subprocess that hides Box2D). The learning evidence is ``benchmarks/learning_signal.py`` and the slow tests
below.
"""

import importlib.util
import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.noise import NormalActionNoise
from vec_env_helpers import noise_for, train_save_load_and_attack

from sb3_rmarl import MADDPG, MAPPO, RMARL
from sb3_rmarl.common.evaluation import evaluate_team
from sb3_rmarl.robustness import evaluate_robustness
from sb3_rmarl.wrappers import get_agent_layout, get_registration, is_cooperative, make_joint_env, make_marl_env

HAS_SISL = importlib.util.find_spec("Box2D") is not None
needs_sisl = pytest.mark.skipif(not HAS_SISL, reason="the sisl extra is not installed (pip install 'sb3-rmarl[sisl]')")
if HAS_SISL:
    import pettingzoo

    from sb3_rmarl.training.attacker import train_learned_attacker
    from sb3_rmarl.wrappers.sisl_registration import SISL_ENV_IDS, sisl_id

    MULTIWALKER = next(env_id for env_id in SISL_ENV_IDS if env_id.startswith("sisl/multiwalker_v"))
    PURSUIT = next(env_id for env_id in SISL_ENV_IDS if env_id.startswith("sisl/pursuit_v"))
    PZ_MULTIWALKER = MULTIWALKER.replace("_v", "-v")  # PettingZoo's own id

# Box2D's SWIG bindings warn on import under Python 3.11+; nothing here to act on
pytestmark = pytest.mark.filterwarnings("ignore:builtin type .* has no __module__ attribute:DeprecationWarning")
SHORT = {"max_cycles": 40}  # short episodes: a few hundred steps hold several of them
FAST = {"learning_starts": 100, "batch_size": 32, "train_freq": 10, "buffer_size": 2_000}


# ----- registration -------------------------------------------------------------------------------------
def test_the_package_imports_without_the_sisl_extra():
    hide_box2d = (  # None in sys.modules: import (and find_spec) see no Box2D, as where the extra is missing
        "import sys\n"
        "sys.modules['Box2D'] = None\n"
        "from sb3_rmarl.wrappers import registered_env_ids\n"
        "from sb3_rmarl.wrappers.sisl_registration import SISL_ENV_IDS\n"
        "assert SISL_ENV_IDS == () and not any(i.startswith('sisl/') for i in registered_env_ids())\n"
        "assert 'simple_spread_v3' in registered_env_ids()\n"
    )
    subprocess.run([sys.executable, "-c", hide_box2d], check=True, timeout=120)


@needs_sisl
def test_every_sisl_env_of_pettingzoo_registry_is_registered():
    expected = {sisl_id(key) for key in pettingzoo.parallel_registry if key.startswith("sisl/")}
    assert set(SISL_ENV_IDS) == expected and MULTIWALKER in expected and PURSUIT in expected
    assert sisl_id("sisl/multiwalker-v10") == "sisl/multiwalker_v10"
    # PettingZoo removed waterworld in 1.26, so a PettingZoo with a registry has none (1.25's: test_waterworld.py)
    assert not any(env_id.startswith("sisl/waterworld") for env_id in SISL_ENV_IDS)
    assert is_cooperative(MULTIWALKER)
    assert get_registration(MULTIWALKER).vec_env is None and get_registration(MULTIWALKER).batched is None


# ----- what the env is --------------------------------------------------------------------------------
@needs_sisl
def test_multiwalker_layout_spaces_and_action_head():
    env = make_marl_env(MULTIWALKER, n_envs=2, seed=0)
    layout = get_agent_layout(env)
    assert layout.names == ("walker_0", "walker_1", "walker_2") and layout.is_cooperative
    assert layout.obs_dims == (31, 31, 31) and layout.act_dims == (4, 4, 4) and layout.continuous_actions
    assert env.observation_space.shape == (3, 31) and env.observation_space.dtype == np.float32
    assert np.all(env.action_space.low == -1.0) and np.all(env.action_space.high == 1.0)
    assert env.action_space.shape == (3, 4)
    model = MADDPG("MlpPolicy", env, seed=0, **FAST)
    assert model.policy.action_head == "deterministic"  # torques in [-1, 1], not mpe2's [0, 1] weights
    two = get_agent_layout(make_marl_env(MULTIWALKER, env_kwargs={"n_walkers": 2}))
    assert two.names == ("walker_0", "walker_1")


def _pettingzoo_episode(seed, actions, **kwargs):
    """PettingZoo's own multiwalker, stepped with ``actions`` until the episode ends."""
    env = pettingzoo.make("parallel", PZ_MULTIWALKER, **kwargs)
    observations, _ = env.reset(seed=seed)
    steps = [(np.stack([observations[name] for name in env.possible_agents]), None, None, None)]
    for action in actions:
        observations, rewards, terminations, truncations, _ = env.step(
            {name: action[row] for row, name in enumerate(env.possible_agents)}
        )
        names = env.possible_agents
        steps.append(
            (
                np.stack([observations[name] for name in names]),
                np.array([rewards[name] for name in names]),
                [terminations[name] for name in names],
                [truncations[name] for name in names],
            )
        )
        if not env.agents:
            break
    env.close()
    return steps


@needs_sisl
def test_an_episode_equals_pettingzoo_own_and_ends_for_every_walker_when_one_falls():
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (500, 3, 4)).astype(np.float32)
    reference = _pettingzoo_episode(3, actions)
    # random torques drop a walker long before the time limit: every walker is terminated at that same step,
    # each with the team's mean reward, which carries PettingZoo's -100 for the failure
    *_, (_, last_rewards, terminations, truncations) = reference
    assert len(reference) - 1 < 500 and all(terminations) and not any(truncations)
    assert np.all(last_rewards == last_rewards[0]) and last_rewards[0] <= -100
    assert all(not any(step[2]) for step in reference[1:-1])

    env = make_marl_env(MULTIWALKER, seed=3)
    assert np.array_equal(env.reset()[0], reference[0][0])
    total = 0.0
    for step, (action, (observation, rewards, _, _)) in enumerate(zip(actions, reference[1:])):
        obs, team_reward, dones, infos = env.step(action[None])
        total += rewards.sum()
        assert np.array_equal(infos[0]["agent_rewards"], rewards.astype(np.float32)), step
        assert team_reward[0] == np.float32(rewards.sum()), step
        if dones[0]:
            assert step == len(reference) - 2
            assert np.array_equal(infos[0]["terminal_observation"], observation.astype(np.float32))
            assert infos[0]["TimeLimit.truncated"] is False
            assert infos[0]["episode"]["l"] == step + 1 and infos[0]["episode"]["r"] == round(total, 6)
            break
        assert np.array_equal(obs[0], observation), step
    else:
        pytest.fail("the joint env did not end the episode")


@needs_sisl
def test_the_time_limit_is_a_truncation():
    # zero torques hold the walkers up: the episode runs to max_cycles, which PettingZoo reports as truncation
    reference = _pettingzoo_episode(0, np.zeros((SHORT["max_cycles"], 3, 4), np.float32), **SHORT)
    assert len(reference) - 1 == SHORT["max_cycles"] and all(reference[-1][3]) and not any(reference[-1][2])
    env = make_marl_env(MULTIWALKER, seed=0, env_kwargs=SHORT)
    env.reset()
    for step in range(SHORT["max_cycles"]):
        _, _, dones, infos = env.step(np.zeros((1, 3, 4), np.float32))
        assert bool(dones[0]) == (step == SHORT["max_cycles"] - 1)
    assert infos[0]["TimeLimit.truncated"] is True and infos[0]["episode"]["l"] == SHORT["max_cycles"]


@needs_sisl
def test_sb3_check_env_and_seeding():
    joint = make_joint_env(MULTIWALKER, env_kwargs=SHORT)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(joint, skip_render_check=True)
    # expected: the observation is 2-D ([n_agents, max_obs_dim]), read by the package's own policies
    assert [str(w.message) for w in caught if "unconventional shape" not in str(w.message)] == []
    first, second = make_marl_env(MULTIWALKER, n_envs=2, seed=5), make_marl_env(MULTIWALKER, n_envs=2, seed=5)
    assert np.array_equal(first.reset(), second.reset())
    actions = np.stack([first.action_space.sample() for _ in range(2)])
    assert np.array_equal(first.step(actions)[0], second.step(actions)[0])
    assert not np.array_equal(make_marl_env(MULTIWALKER, seed=6).reset()[0], first.reset()[0])


# ----- training, save/load, robustness -------------------------------------------------------------------
@needs_sisl
@pytest.mark.parametrize("algo", ["maddpg", "rmarl", "mappo"])
def test_each_family_trains_saves_loads_and_is_attacked(algo, tmp_path):
    results = train_save_load_and_attack(algo, MULTIWALKER, tmp_path, SHORT, seed=3)
    # the same seeded episodes: every attack changed what the team did
    assert all(results[name].mean != results["clean"].mean for name in results if name != "clean")


@needs_sisl
def test_a_learned_attacker_trains_and_attacks_on_multiwalker():
    env = make_marl_env(MULTIWALKER, seed=0, env_kwargs=SHORT)
    victim = MADDPG("MlpPolicy", env, seed=0, action_noise=noise_for(env), **FAST).learn(200)
    attacker = train_learned_attacker(
        victim, MULTIWALKER, radius=0.5, total_timesteps=200, learning_starts=100, env_kwargs=SHORT
    )
    report = evaluate_robustness(
        victim, MULTIWALKER, {"clean": None, "learned": attacker}, n_episodes=2, env_kwargs=SHORT, seed=3
    )
    assert [result.attack for result in report.results] == ["clean", "learned"]
    assert report.results[0].mean != report.results[1].mean


@needs_sisl
def test_a_random_policy_is_evaluated_over_whole_episodes():
    evaluation = evaluate_team(None, make_marl_env(MULTIWALKER, n_envs=2, seed=0, env_kwargs=SHORT), 4, seed=0)
    assert evaluation.team_rewards.shape == (4,) and evaluation.agent_rewards.shape == (4, 3)
    # the shared reward: every walker's return is the team's mean
    assert np.allclose(evaluation.agent_rewards, evaluation.agent_rewards[:, :1], atol=1e-3)


@needs_sisl
def test_the_zoo_trains_multiwalker_from_its_block_with_its_noise(tmp_path):
    from sb3_rmarl.zoo.cli import main

    arguments = ["train", "--algo", "maddpg", "--env", MULTIWALKER, "-f", str(tmp_path), "-n", "300"]
    arguments += ["--eval-freq", "0", "--verbose", "0", "--env-kwargs", "max_cycles:40", "-params"]
    assert main([*arguments, "learning_starts:100", "buffer_size:2000", "batch_size:32", "train_freq:10"]) == 0
    name = MULTIWALKER.replace("/", "-")  # the zoo's file name of a namespaced id
    model = MADDPG.load(tmp_path / "maddpg" / f"{name}_1" / f"{name}.zip")
    # the block's noise_type: normal, noise_std: 0.1, over the joint action [3 walkers, 4 torques]
    assert type(model.action_noise) is NormalActionNoise
    assert np.array_equal(model.action_noise._sigma, np.full((3, 4), 0.1))
    assert model.learning_rate == 5e-4 and model.gamma == 0.99 and model.num_timesteps == 300


# ----- walkers that leave ------------------------------------------------------------------------------------
@needs_sisl
def test_with_terminate_on_fall_false_fallen_walkers_leave_and_every_family_trains():
    kwargs = {"terminate_on_fall": False}
    env = make_marl_env(MULTIWALKER, n_envs=2, seed=0, env_kwargs=kwargs)
    layout = get_agent_layout(env)
    assert layout.agents_leave and layout.obs_dims == (32, 32, 32)  # 31 features and the alive flag
    assert not get_agent_layout(make_marl_env(MULTIWALKER)).agents_leave  # the default: all end together
    joint = make_marl_env(MULTIWALKER, seed=1, env_kwargs=kwargs).envs[0].env
    obs, _ = joint.reset(seed=1)
    rng = np.random.default_rng(0)
    departed = None
    for _ in range(500):  # random torques: a walker falls within a few dozen steps
        obs, _, terminated, truncated, info = joint.step(rng.uniform(-1, 1, (3, 4)).astype(np.float32))
        if info["agent_terminated"].any() and not (terminated or truncated):
            departed = int(np.argmax(info["agent_terminated"]))
            break
        if terminated or truncated:
            obs, _ = joint.reset()
    assert departed is not None, "no walker fell while the others went on"
    assert info["last_observation"][departed, 31] == 1.0 and not obs[departed].any()
    assert obs[[i for i in range(3) if i != departed], 31].tolist() == [1.0, 1.0]
    off_policy = {"learning_starts": 50, "batch_size": 32, "train_freq": 10}
    for cls, algo_kwargs in ((MADDPG, off_policy), (RMARL, {**off_policy, "gda_steps": 3}), (MAPPO, {"n_steps": 50})):
        model = cls("MlpPolicy", env, seed=0, **algo_kwargs)
        assert model.learn(200).num_timesteps >= 200


# ----- bad inputs ------------------------------------------------------------------------------------------
@needs_sisl
def test_bad_inputs_are_one_line_errors():
    cases = [
        (
            lambda: make_marl_env(PURSUIT),
            r"agent 'pursuer_0' has an image-like observation space Box\(0.0, 30.0, \(7, 7, 3\)",
        ),
        (
            lambda: make_marl_env(MULTIWALKER, env_kwargs={"n_walker": 2}),
            rf"unknown env_kwargs for '{MULTIWALKER}': .*unexpected keyword argument 'n_walker'",
        ),
        (
            lambda: make_marl_env("sisl/multiwalker_v8"),
            rf"unknown env id 'sisl/multiwalker_v8' \(did you mean '{MULTIWALKER}'",
        ),
        (lambda: make_marl_env("sisl/waterworld_v4"), r"unknown env id 'sisl/waterworld_v4'"),
        (lambda: make_marl_env(MULTIWALKER, continuous_actions=False), "chooses between mpe2's action modes"),
    ]
    for build, match in cases:
        with pytest.raises(ValueError, match=match) as error:
            build()
        assert "\n" not in str(error.value)


# ----- learning evidence: benchmarks/learning_signal.py and its committed results ----------------------------
ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "learning_signal"


def _learning_signal_module():
    spec = importlib.util.spec_from_file_location("learning_signal", ROOT / "benchmarks" / "learning_signal.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _check_result(result):
    """A result's numbers agree with its episode returns, and its verdicts with its numbers."""
    evaluations = {name: result[name] for name in ("random", "untrained", "trained")}
    # a run that keeps its best curve point also holds its last policy's evaluation
    assert ("trained_last" in result) == result.get("kept", "last").startswith("best curve point")
    for evaluation in (*evaluations.values(), *([result["trained_last"]] if "trained_last" in result else [])):
        returns = np.asarray(evaluation["returns"])
        assert evaluation["mean"] == pytest.approx(returns.mean(), abs=1e-3)
        assert evaluation["std"] == pytest.approx(returns.std(), abs=1e-3)
        assert evaluation["ci95"] == pytest.approx(1.96 * returns.std(ddof=1) / np.sqrt(len(returns)), abs=1e-3)
    baseline = max(("random", "untrained"), key=lambda name: evaluations[name]["mean"])
    margin = evaluations["trained"]["mean"] - evaluations[baseline]["mean"]
    assert result["baseline"] == baseline and result["margin"] == pytest.approx(margin)
    ci = 3 * (evaluations["trained"]["ci95"] + evaluations[baseline]["ci95"])
    assert result["signal_beyond_ci"] == bool(margin > ci)
    assert result["signal_beyond_std"] == bool(
        margin > max(evaluations["trained"]["std"], evaluations[baseline]["std"])
    )


def test_the_committed_learning_results_agree_with_their_returns():
    paths = sorted(RESULTS.glob("*.json"))
    assert paths, "no committed results of benchmarks/learning_signal.py"
    configs = _learning_signal_module().CONFIGS
    for path in paths:
        result = json.loads(path.read_text())
        _check_result(result)
        # each result is of the script's own settings for its run
        assert path.stem == result["run"] and result["config"] == configs[result["run"]], path.name
        assert result["config"]["timesteps"] > 0 and result["train_seconds"] > 0, path.name
    # the table beside them is theirs
    assert (RESULTS / "summary.md").read_text() == _learning_signal_module().table(RESULTS)


@needs_sisl
def test_the_zoo_blocks_of_multiwalker_are_the_benchmark_settings():
    from sb3_rmarl.zoo.config import load_hyperparams

    configs = _learning_signal_module().CONFIGS
    for algo in ("maddpg", "rmarl", "mappo"):
        config = configs[f"{algo}_multiwalker"]
        assert config["env"] == MULTIWALKER
        block = load_hyperparams(algo, MULTIWALKER)
        expected = {**config["kwargs"], "n_timesteps": config["timesteps"], "n_envs": config["n_envs"]}
        if "noise_std" in config:
            expected.update(noise_type="normal", noise_std=config["noise_std"])
        assert {key: block[key] for key in expected} == expected, algo


@needs_sisl
@pytest.mark.slow
def test_the_learning_benchmark_runs_a_short_version(tmp_path):
    """The script end to end at a short budget (its full runs are the committed results)."""
    command = [sys.executable, str(ROOT / "benchmarks" / "learning_signal.py"), "--runs", "maddpg_multiwalker"]
    command += ["rmarl_multiwalker", "--timesteps", "1500", "--eval-episodes", "3", "--out", str(tmp_path)]
    subprocess.run(command, check=True, timeout=900, capture_output=True)
    for name in ("maddpg_multiwalker", "rmarl_multiwalker"):
        result = json.loads((tmp_path / f"{name}.json").read_text())
        assert result["run"] == name and result["config"]["timesteps"] == 1500
        assert all(len(result[key]["returns"]) == 3 for key in ("random", "untrained", "trained"))
        _check_result(result)
