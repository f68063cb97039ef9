"""VMAS envs (``vmas/<scenario>``, the optional ``vmas`` extra): one VMASVecEnv over VMAS's batched torch world.

What it returns is checked against VMAS's own env stepped with the same seed and actions (observations,
rewards, done flags, the auto-reset of finished envs); MADDPG, RMARL and MAPPO train on it, save and load, and
the robustness evaluation (noise, PGD, RMARL's chi* and a learned attacker) runs on it. Without vmas these
tests are skipped, and ``import sb3_rmarl.wrappers`` still works (checked in a subprocess that hides vmas).
"""

import importlib.util
import json
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv
from vec_env_helpers import noise_for, train_save_load_and_attack

from sb3_rmarl import MADDPG, MAPPO, RMARL
from sb3_rmarl.common.evaluation import evaluate_team
from sb3_rmarl.robustness import evaluate_robustness
from sb3_rmarl.wrappers import (
    get_agent_layout,
    get_registration,
    is_cooperative,
    make_joint_env,
    make_marl_env,
    register_env,
)

HAS_VMAS = importlib.util.find_spec("vmas") is not None
needs_vmas = pytest.mark.skipif(not HAS_VMAS, reason="vmas is not installed (pip install 'sb3-rmarl[vmas]')")
if HAS_VMAS:
    import vmas

    from sb3_rmarl.training.attacker import train_learned_attacker
    from sb3_rmarl.training.resume import save_run_state
    from sb3_rmarl.wrappers.vmas import DEFAULT_MAX_STEPS, VMASVecEnv, vmas_scenarios
    from sb3_rmarl.wrappers.vmas_registration import VMAS_ENV_IDS

NAV = "vmas/navigation"
SHORT = {"max_steps": 20}  # short episodes: a few hundred steps hold several of them
FAST = {"learning_starts": 100, "batch_size": 32, "train_freq": 10, "buffer_size": 2_000}


def random_actions(venv, rng, outside=0.2):
    """Uniform actions a little outside each agent's bounds: the env must clip them quietly."""
    low, high = venv.action_space.low, venv.action_space.high
    span = high - low
    return rng.uniform(low - outside * span, high + outside * span, (venv.num_envs, *low.shape)).astype(np.float32)


def vmas_reference(scenario, n_envs, seed, max_steps, **kwargs):
    """VMAS's own env, as VMASVecEnv builds its world."""
    return vmas.make_env(
        scenario,
        num_envs=n_envs,
        continuous_actions=True,
        seed=seed,
        max_steps=max_steps,
        terminated_truncated=True,
        **kwargs,
    )


def packed(layout, observations):
    out = np.zeros((observations[0].shape[0], layout.n_agents, layout.max_obs_dim), dtype=np.float32)
    for row, observation in enumerate(observations):
        out[:, row, : observation.shape[1]] = observation.numpy()
    return out


# ----- registration -------------------------------------------------------------------------------------
def test_the_package_imports_without_vmas():
    hide_vmas = (  # None in sys.modules: import (and find_spec) see no vmas, as where it is not installed
        "import sys\n"
        "sys.modules['vmas'] = None\n"
        "from sb3_rmarl.wrappers import registered_env_ids\n"
        "from sb3_rmarl.wrappers.vmas_registration import VMAS_ENV_IDS\n"
        "assert VMAS_ENV_IDS == () and not any(i.startswith('vmas/') for i in registered_env_ids())\n"
        "assert 'simple_spread_v3' in registered_env_ids()\n"
    )
    subprocess.run([sys.executable, "-c", hide_vmas], check=True, timeout=120)


@needs_vmas
def test_every_vmas_scenario_is_registered_from_vmas_own_list():
    assert set(VMAS_ENV_IDS) == {f"vmas/{name}" for name in vmas.scenarios + vmas.mpe_scenarios}
    assert vmas_scenarios() and NAV in VMAS_ENV_IDS
    registration = get_registration(NAV)
    assert registration.vec_env is not None and registration.batched is None
    with pytest.raises(ValueError, match="no PettingZoo env"):
        registration.make_parallel_env()
    assert is_cooperative(NAV) and not is_cooperative("vmas/simple_tag")


@needs_vmas
@pytest.mark.parametrize("batched", [False, True])
def test_make_marl_env_builds_one_vmas_vec_env_whatever_batched_says(batched):
    env = make_marl_env(NAV, n_envs=3, seed=0, batched=batched)
    assert type(env) is VMASVecEnv and env.num_envs == 3 and env._env.num_envs == 3
    assert env.get_attr("env_id") == [NAV] * 3
    assert env.marl_env_spec == {
        "env_id": NAV,
        "n_envs": 3,
        "continuous_actions": True,
        "env_kwargs": {},
        "monitor": True,
    }
    assert env.max_steps == DEFAULT_MAX_STEPS


# ----- layout, spaces, padding ----------------------------------------------------------------------
@needs_vmas
def test_layout_spaces_and_padding_of_heterogeneous_agents():
    env = make_marl_env("vmas/simple_speaker_listener", n_envs=2, seed=0)
    raw = vmas_reference("simple_speaker_listener", 2, 0, DEFAULT_MAX_STEPS)
    layout = get_agent_layout(env)
    assert layout.names == ("speaker_0", "listener_0") and layout.is_cooperative
    assert layout.obs_dims == tuple(space.shape[0] for space in raw.observation_space)
    assert layout.act_dims == tuple(space.shape[0] for space in raw.action_space)
    assert env.observation_space.shape == (2, layout.max_obs_dim) and env.observation_space.dtype == np.float32
    for row, space in enumerate(raw.action_space):  # each agent's VMAS bounds, padding in its own range
        dim = layout.act_dims[row]
        assert np.array_equal(env.action_space.low[row, :dim], space.low)
        assert np.array_equal(env.action_space.high[row, :dim], space.high)
    obs = env.reset()
    assert obs.shape == (2, 2, layout.max_obs_dim) and obs.dtype == np.float32
    assert np.all(obs[:, 0, layout.obs_dims[0] :] == 0)  # the speaker's padding
    assert env.observation_space.contains(obs[0])
    # the deterministic head: VMAS's bounds are not mpe2's [0, 1]
    model = MADDPG("MlpPolicy", env, seed=0, **FAST)
    assert model.policy.action_head == "deterministic"


@needs_vmas
def test_teams_from_vmas_adversary_flags():
    layout = get_agent_layout(make_marl_env("vmas/simple_tag", seed=0))
    assert layout.teams == ("adversary", "adversary", "adversary", "agent")
    assert get_agent_layout(make_marl_env(NAV, seed=0)).team_names == ("team",)


# ----- the same as VMAS's own env ---------------------------------------------------------------------
@needs_vmas
@pytest.mark.parametrize("n_envs", [1, 4])
def test_steps_equal_vmas_own_env_with_auto_reset(n_envs):
    # balance: random actions drop the package (termination) at different steps in different envs, and
    # every env is truncated together at max_steps: both kinds of reset
    max_steps, seed = 60, 1
    ours = make_marl_env("vmas/balance", n_envs=n_envs, seed=seed, env_kwargs={"max_steps": max_steps})
    raw = vmas_reference("balance", n_envs, seed, max_steps)
    layout = get_agent_layout(ours)
    reference = packed(layout, raw.reset(seed=seed))
    assert np.array_equal(ours.reset(), reference)
    rng = np.random.default_rng(0)
    returns, lengths = np.zeros(n_envs), np.zeros(n_envs, dtype=int)
    partial_resets = terminations = truncations = 0
    for step in range(130):
        actions = random_actions(ours, rng)
        obs, rewards, dones, infos = ours.step(actions)
        clipped = np.clip(actions, ours.action_space.low, ours.action_space.high)
        raw_obs, raw_rewards, terminated, truncated, _ = raw.step(
            [th.as_tensor(clipped[:, row, :dim]) for row, dim in enumerate(layout.act_dims)]
        )
        agent_rewards = th.stack(raw_rewards, dim=1).numpy()
        raw_dones = (terminated | truncated).numpy()
        assert np.array_equal(np.stack([info["agent_rewards"] for info in infos]), agent_rewards), step
        assert np.array_equal(rewards, agent_rewards.sum(axis=1, dtype=np.float64).astype(np.float32)), step
        assert np.array_equal(dones, raw_dones), step
        returns += agent_rewards.sum(axis=1, dtype=np.float64)
        lengths += 1
        expected = packed(layout, raw_obs)
        finished = np.flatnonzero(raw_dones)
        for index in finished:
            info = infos[index]
            assert np.array_equal(info["terminal_observation"], expected[index]), step
            assert info["TimeLimit.truncated"] == bool(truncated[index] and not terminated[index])
            assert info["episode"]["l"] == lengths[index] and info["episode"]["r"] == round(returns[index], 6)
            terminations += int(terminated[index])
            truncations += int(truncated[index] and not terminated[index])
        if len(finished) == n_envs:  # VMAS's vectorised reset
            expected = packed(layout, raw.reset())
        else:
            for index in finished:
                expected[index] = packed(layout, raw.reset_at(int(index)))[index]
            partial_resets += len(finished) > 0
        returns[finished], lengths[finished] = 0.0, 0
        assert np.array_equal(obs, expected), step
        assert all("terminal_observation" not in infos[index] for index in np.flatnonzero(~raw_dones))
    assert terminations and truncations
    if n_envs > 1:
        assert partial_resets


@needs_vmas
def test_seeding_as_sb3_vec_envs_and_an_own_random_stream():
    def episode_start(env, seed):
        env.seed(seed)
        return env.reset()

    first, second = make_marl_env(NAV, n_envs=2, seed=5), make_marl_env(NAV, n_envs=2, seed=5)
    start = first.reset()
    assert np.array_equal(start, second.reset())
    # the seed is applied at the next reset only, and once
    first.seed(5)
    assert np.array_equal(first.reset(), start)
    assert not np.array_equal(first.reset(), start)
    assert not np.array_equal(episode_start(first, 6), start)
    # each env draws from its own stream: stepping and resetting another VMAS env does not change its episodes
    rng = np.random.default_rng(0)
    actions = [random_actions(first, rng) for _ in range(25)]
    episode_start(first, 7), episode_start(second, 7)
    other = make_marl_env(NAV, n_envs=2, seed=1)
    other.reset()
    for step_actions in actions:
        a = first.step(step_actions)[0]
        other.step(random_actions(other, rng))
        other.reset()
        assert np.array_equal(a, second.step(step_actions)[0])


# ----- SB3 sanity ------------------------------------------------------------------------------------
@needs_vmas
def test_sb3_sanity():
    env = make_marl_env(NAV, n_envs=2, seed=0, env_kwargs=SHORT)
    obs = env.reset()
    assert env.observation_space.contains(obs[0]) and env.reset_infos == [{}, {}]
    assert env.env_is_wrapped(Monitor) == [True, True]
    for _ in range(SHORT["max_steps"]):
        obs, rewards, dones, infos = env.step(np.stack([env.action_space.sample() for _ in range(2)]))
        assert rewards.dtype == np.float32 and dones.dtype == bool and obs.dtype == np.float32
        assert set(infos[0]["agent_infos"][0]) >= {"pos_rew", "final_rew"}  # VMAS's per-agent infos
    assert dones.all() and all("episode" in info for info in infos)
    assert env.env_method("get_episode_lengths") == [[SHORT["max_steps"]]] * 2
    assert env.env_method("get_total_steps", indices=[1]) == [SHORT["max_steps"]]
    assert not make_marl_env(NAV, seed=0, monitor=False).env_is_wrapped(Monitor)[0]
    # one env as a Gymnasium env (make_joint_env: the learned attacker's env) passes SB3's check_env
    joint = make_joint_env(NAV, env_kwargs=SHORT)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(joint, skip_render_check=True)
    # expected: the observation is 2-D ([n_agents, max_obs_dim]), read by the package's own policies
    assert [str(w.message) for w in caught if "unconventional shape" not in str(w.message)] == []
    joint.reset(seed=0)
    ends = []
    for _ in range(SHORT["max_steps"]):
        observation, reward, terminated, truncated, info = joint.step(joint.action_space.sample())
        assert isinstance(reward, float) and info["agent_rewards"].shape == (4,)
        assert joint.observation_space.contains(observation)
        ends.append((terminated, truncated))
    assert ends == [(False, False)] * (SHORT["max_steps"] - 1) + [(False, True)]
    with pytest.raises(RuntimeError, match="call reset"):
        joint.step(joint.action_space.sample())
    assert joint.observation_space.contains(joint.reset()[0])
    # evaluate_team counts episodes of the batched world
    evaluation = evaluate_team(None, make_marl_env(NAV, n_envs=3, seed=0, env_kwargs=SHORT), n_episodes=5, seed=0)
    assert evaluation.team_rewards.shape == (5,) and evaluation.agent_rewards.shape == (5, 4)


# ----- training, save/load, robustness -------------------------------------------------------------------
@needs_vmas
@pytest.mark.parametrize("algo", ["maddpg", "rmarl", "mappo"])
def test_each_family_trains_saves_loads_and_is_attacked(algo, tmp_path):
    train_save_load_and_attack(algo, NAV, tmp_path, SHORT, n_envs=2)


@needs_vmas
def test_a_learned_attacker_trains_and_attacks_on_vmas():
    env = make_marl_env(NAV, seed=0, env_kwargs=SHORT)
    victim = MADDPG("MlpPolicy", env, seed=0, action_noise=noise_for(env), **FAST).learn(200)
    attacker = train_learned_attacker(
        victim, NAV, radius=0.5, total_timesteps=200, learning_starts=100, env_kwargs=SHORT
    )
    report = evaluate_robustness(victim, NAV, {"clean": None, "learned": attacker}, n_episodes=2, env_kwargs=SHORT)
    assert [result.attack for result in report.results] == ["clean", "learned"]
    assert report.results[0].mean != report.results[1].mean


@needs_vmas
def test_run_states_of_vmas_envs_resume_at_an_episode_boundary(tmp_path):
    # the whole check (two loads continue alike, the warning line) is in tests/test_env_state_protocol.py
    env = make_marl_env(NAV, seed=0, env_kwargs=SHORT)
    model = MADDPG("MlpPolicy", env, seed=0, action_noise=noise_for(env), **FAST).learn(50)
    folder = save_run_state(model, tmp_path / "state")
    resume = json.loads((folder / "run_state.json").read_text())["resume"]
    assert resume["at"] == "episode boundary" and "VMAS's torch tensors" in resume["why"]


# ----- bad inputs ------------------------------------------------------------------------------------------
@needs_vmas
@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: make_marl_env("vmas/navigatoin"), "did you mean 'vmas/navigation'"),
        (lambda: VMASVecEnv("nope"), "unknown VMAS scenario 'nope'"),
        (lambda: make_marl_env(NAV, continuous_actions=False), "discrete VMAS actions are not supported"),
        (lambda: make_marl_env(NAV, env_kwargs={"continuous_actions": False}), "discrete VMAS actions"),
        (lambda: make_marl_env(NAV, vec_env_cls=DummyVecEnv), "do not pass vec_env_cls"),
        (lambda: make_marl_env(NAV, vec_env_kwargs={"n_workers": 2}), "do not pass vec_env_cls or"),
        (lambda: make_marl_env(NAV, env_kwargs={"n_agent": 3}), "unknown env_kwargs for 'vmas/navigation'"),
        (lambda: make_marl_env(NAV, env_kwargs={"num_envs": 3}), r"\['num_envs'\] .* are set by VMASVecEnv"),
        (lambda: make_marl_env(NAV, env_kwargs={"max_steps": None}), "max_steps.* must be an integer >= 1"),
        (lambda: make_marl_env(NAV, env_kwargs={"max_steps": 0}), "max_steps.* must be an integer >= 1"),
        (lambda: make_marl_env(NAV, env_kwargs=[("n_agents", 2)]), "env_kwargs must be a dict"),
        (lambda: VMASVecEnv(NAV, n_envs=0), "n_envs must be an integer >= 1"),
        (lambda: register_env("mine", dict, teams={"a": ["x"]}, vec_env=lambda *args: None), "do not pass teams"),
    ],
)
def test_bad_inputs_are_one_line_errors(build, match):
    with pytest.raises(ValueError, match=match) as error:
        build()
    assert "\n" not in str(error.value)


@needs_vmas
def test_bad_actions_and_calls():
    env = make_marl_env(NAV, n_envs=2, seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((2, 4, 2), dtype=np.float32))
    env.reset()
    for actions, match in (
        (np.zeros((2, 4, 3)), "shape"),
        (np.full((2, 4, 2), np.nan), "NaN"),
        (np.zeros((2, 4, 2), dtype=bool), "real numbers"),
    ):
        with pytest.raises(ValueError, match=match):
            env.step(actions)
    with pytest.raises(ValueError, match="all envs only"):
        env.set_attr("max_steps", 3, indices=[0])
    with pytest.raises(AttributeError, match="no method 'render'"):
        env.env_method("render")
    with pytest.raises(NotImplementedError, match="does not render"):
        env.get_images()


# ----- learning (slow) ---------------------------------------------------------------------------------------
@needs_vmas
@pytest.mark.slow
def test_maddpg_learns_vmas_navigation():
    """MADDPG beats a random policy clearly on vmas/navigation (VMAS's shaped reward: progress towards goals)."""
    kwargs = {"n_agents": 2, "max_steps": 50}
    env = make_marl_env(NAV, n_envs=10, seed=0, env_kwargs=kwargs)
    model = MADDPG(
        "MlpPolicy",
        env,
        seed=0,
        learning_rate=1e-3,
        batch_size=256,
        train_freq=1,
        gradient_steps=1,
        learning_starts=1_000,
        action_noise=noise_for(env, 0.3),
    )
    start = time.perf_counter()
    model.learn(40_000)
    seconds = time.perf_counter() - start
    random_policy = evaluate_team(None, make_marl_env(NAV, n_envs=10, seed=1, env_kwargs=kwargs), 50, seed=1)
    trained = evaluate_team(model, make_marl_env(NAV, n_envs=10, seed=1, env_kwargs=kwargs), 50, seed=1)
    print(f"random {random_policy.mean:.2f} +- {random_policy.ci95():.2f}, MADDPG {trained.mean:.2f} +- ", end="")
    print(f"{trained.ci95():.2f} after {model.num_timesteps} steps in {seconds:.0f} s")
    assert trained.mean > random_policy.mean + 3 * (random_policy.ci95() + trained.ci95())


def _learning_signal(model, steps, kwargs, name):
    """Train ``model``; its deterministic policy beats the better of a random and the untrained policy by more
    than three times the sum of their 95% confidence half-widths (the numbers printed)."""

    def evaluate(policy):  # 100 episodes: navigation's returns vary with the start positions
        return evaluate_team(policy, make_marl_env(NAV, n_envs=10, seed=1, env_kwargs=kwargs), 100, seed=1)

    random_policy, untrained = evaluate(None), evaluate(model)
    start = time.perf_counter()
    model.learn(steps)
    seconds = time.perf_counter() - start
    trained = evaluate(model)
    baseline = max(random_policy, untrained, key=lambda evaluation: evaluation.mean)
    print(
        f"random {random_policy.mean:.2f} +- {random_policy.ci95():.2f}, untrained {untrained.mean:.2f} +- "
        f"{untrained.ci95():.2f}, {name} {trained.mean:.2f} +- {trained.ci95():.2f} after {model.num_timesteps} "
        f"steps in {seconds:.0f} s"
    )
    assert trained.mean > baseline.mean + 3 * (baseline.ci95() + trained.ci95())


@needs_vmas
@pytest.mark.slow
def test_rmarl_learns_vmas_navigation():
    """RMARL (a small radius: the signal of the clean task) beats random and untrained policies on navigation."""
    kwargs = {"n_agents": 2, "max_steps": 50}
    env = make_marl_env(NAV, n_envs=10, seed=0, env_kwargs=kwargs)
    model = RMARL(
        "MlpPolicy",
        env,
        seed=0,
        learning_rate=1e-3,
        batch_size=256,
        train_freq=1,
        gradient_steps=1,
        learning_starts=1_000,
        gamma=0.99,
        gda_steps=5,
        perturbation_radius=0.1,
        action_noise=noise_for(env, 0.3),
    )
    _learning_signal(model, 40_000, kwargs, "RMARL")


@needs_vmas
@pytest.mark.slow
def test_mappo_learns_vmas_navigation():
    """MAPPO beats random and untrained policies on navigation (the team is cooperative)."""
    kwargs = {"n_agents": 2, "max_steps": 50}
    env = make_marl_env(NAV, n_envs=10, seed=0, env_kwargs=kwargs)
    model = MAPPO("MlpPolicy", env, seed=0, n_steps=50, batch_size=250, n_epochs=10, learning_rate=1e-3)
    _learning_signal(model, 40_000, kwargs, "MAPPO")
