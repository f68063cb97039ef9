"""GroupedSubprocVecEnv: the same episodes, answers and training as make_marl_env's DummyVecEnv; errors; closing.

Equality is exact (``np.array_equal`` with equal dtypes, ``==`` and equal types on Python values):
each worker steps its envs as a DummyVecEnv, so nothing is recomputed, only carried through pipes.
Only Monitor's wall-clock ``episode["t"]`` is not compared.

Most tests start their workers with 'fork': 'forkserver' (the default) imports torch and SB3 again
in every worker, seconds each on a busy 2-core machine. The default start method is tested once
(:func:`test_close_twice_is_fine_and_leaves_no_live_child_process`).
"""

import multiprocessing as mp

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv
from vec_env_helpers import assert_identical, assert_same_training

from sb3_rmarl import MADDPG
from sb3_rmarl.common.state_codec import StateEncoder
from sb3_rmarl.wrappers import GroupedSubprocVecEnv, get_agent_layout, make_marl_env
from sb3_rmarl.wrappers.env_state import capture_vec_env_state

START = "fork"  # see the module docstring
EPISODE = 25  # mpe2's default max_cycles
MADDPG_KWARGS = {"learning_starts": 100, "batch_size": 32, "train_freq": 10, "buffer_size": 4000}


def both(env_id, n_envs, n_workers, seed=0, **kwargs):
    """The reference DummyVecEnv and the grouped env, built by make_marl_env with the same arguments."""
    reference = make_marl_env(env_id, n_envs=n_envs, seed=seed, **kwargs)
    grouped = make_marl_env(
        env_id,
        n_envs=n_envs,
        seed=seed,
        vec_env_cls=GroupedSubprocVecEnv,
        vec_env_kwargs={"n_workers": n_workers, "start_method": START},
        **kwargs,
    )
    return reference, grouped


@pytest.fixture
def closing():
    """Collects VecEnvs and closes them after the test, passed or failed (no worker outlives a test)."""
    envs = []
    yield envs.append
    for env in envs:
        env.close()


def random_actions(venv, rng):
    space = venv.action_space
    if hasattr(space, "nvec"):
        return rng.integers(0, space.nvec, size=(venv.num_envs, *space.shape))
    return rng.uniform(0, 1, size=(venv.num_envs, *space.shape)).astype(np.float32)


def play_both(reference, grouped, n_steps, rng_seed=0):
    """Step both with the same random actions; everything returned (and the reset infos) must be identical."""
    rng = np.random.default_rng(rng_seed)
    n_done = 0
    for step in range(n_steps):
        actions = random_actions(reference, rng)
        expected, actual = reference.step(actions), grouped.step(actions)
        for name, a, b in zip(("obs", "rewards", "dones", "infos"), expected, actual):
            assert_identical(a, b, f"step {step} {name}")
        assert_identical(reference.reset_infos, grouped.reset_infos, f"step {step} reset_infos")
        n_done += int(expected[2].sum())
    return n_done


# ----- the same episodes as the DummyVecEnv ----------------------------------------------------------
@pytest.mark.parametrize("n_envs, n_workers", [(1, 1), (3, 2), (4, 2), (3, 3), (4, 4)])
@pytest.mark.parametrize("continuous_actions", [True, False])
@pytest.mark.parametrize("env_id", ["simple_spread_v3", "simple_speaker_listener_v4"])
def test_same_episodes_as_dummy_vec_env(env_id, continuous_actions, n_envs, n_workers, closing):
    reference, grouped = both(env_id, n_envs, n_workers, seed=7, continuous_actions=continuous_actions)
    closing(grouped)
    assert grouped.n_workers == n_workers and [len(group) for group in grouped.groups] == [
        len(part) for part in np.array_split(np.arange(n_envs), n_workers)
    ]
    assert (grouped.observation_space, grouped.action_space) == (reference.observation_space, reference.action_space)
    assert get_agent_layout(grouped) == get_agent_layout(reference)
    assert grouped.render_mode is None and grouped.metadata == reference.metadata
    assert_identical(reference.reset(), grouped.reset(), "reset obs")
    assert_identical(reference.reset_infos, grouped.reset_infos, "reset infos")
    n_done = play_both(reference, grouped, 2 * EPISODE + 12)  # two auto-resets, the third episode under way
    assert n_done == 2 * n_envs
    for method in ("get_episode_rewards", "get_episode_lengths", "get_total_steps"):
        assert_identical(reference.env_method(method), grouped.env_method(method), method)


def test_reset_after_seed_and_options_equals_dummy_vec_env(closing):
    reference, grouped = both("simple_spread_v3", 3, 2, seed=1)
    closing(grouped)
    reference.reset(), grouped.reset()
    play_both(reference, grouped, 30)
    for k in (5, 123):
        assert reference.seed(k) == grouped.seed(k) == [k, k + 1, k + 2]
        reference.set_options({"unused": k}), grouped.set_options({"unused": k})  # mpe2 ignores options
        assert_identical(reference.reset(), grouped.reset(), f"reset after seed({k})")
        assert_identical(reference.reset_infos, grouped.reset_infos, f"reset infos after seed({k})")
        assert grouped._seeds == [None] * 3 and grouped._options == [{}] * 3  # used once
        # DummyVecEnv's action space is env 0's, reseeded by the seeded reset: the grouped one samples the same
        assert_identical(reference.action_space.sample(), grouped.action_space.sample(), "action sample")
        play_both(reference, grouped, 10, rng_seed=k)
    assert_identical(reference.reset(), grouped.reset(), "unseeded reset")  # the envs' own generators go on
    play_both(reference, grouped, 5)


class ToyDictEnv(gym.Env):
    """A Dict-observation env whose reset info echoes its options, and whose episodes last ``length`` steps."""

    observation_space = spaces.Dict({"position": spaces.Box(-10, 10, (2,), np.float32), "phase": spaces.Discrete(4)})
    action_space = spaces.Discrete(3)

    def __init__(self, length):
        self.length, self.t, self.total = length, 0, 0

    def _obs(self):
        return {"position": np.array([self.t, self.total], dtype=np.float32), "phase": self.t % 4}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = int(self.np_random.integers(0, 2))
        return self._obs(), {"options": options, "seed": seed}

    def step(self, action):
        self.t += 1
        self.total += int(action)
        return self._obs(), float(action) - 0.5, self.t >= self.length, False, {"t": self.t}


def test_dict_observations_and_per_env_options_match_dummy_vec_env(closing):
    env_fns = [lambda length=length: ToyDictEnv(length) for length in (2, 3, 4, 5, 6)]
    reference, grouped = DummyVecEnv(env_fns), GroupedSubprocVecEnv(env_fns, n_workers=2, start_method=START)
    closing(grouped)
    for venv in (reference, grouped):
        venv.seed(3)
        venv.set_options([{"env": k} for k in range(5)])
    assert_identical(reference.reset(), grouped.reset(), "reset obs")
    assert_identical(reference.reset_infos, grouped.reset_infos, "reset infos")
    assert grouped.reset_infos[4] == {"options": {"env": 4}, "seed": 7}
    rng = np.random.default_rng(0)
    for step in range(9):
        actions = rng.integers(0, 3, size=5)
        for name, a, b in zip(("obs", "rewards", "dones", "infos"), reference.step(actions), grouped.step(actions)):
            assert_identical(a, b, f"step {step} {name}")
        assert_identical(reference.reset_infos, grouped.reset_infos, f"step {step} reset infos")


# ----- attributes, methods, wrappers, images ---------------------------------------------------------
def test_attributes_methods_and_wrappers_follow_the_requested_indices(closing):
    reference, grouped = both("simple_spread_v3", 4, 2)  # envs 0, 1 in worker 0; 2, 3 in worker 1
    closing(grouped)
    reference.reset(), grouped.reset()
    play_both(reference, grouped, EPISODE + 3)
    for venv in (reference, grouped):
        venv.set_attr("marker", "a", indices=[3, 0])
        venv.set_attr("marker", "b", indices=[2, 1])
        venv.set_attr("marker", "c", indices=-1)
    for indices in ([2, 0, 3, 1], [3, 3, 0], 1, -2, None, []):
        assert_identical(reference.get_attr("marker", indices), grouped.get_attr("marker", indices), f"{indices}")
    assert grouped.get_attr("marker", [2, 0, 3, 1]) == ["b", "a", "c", "b"]
    assert_identical(
        reference.env_method("get_episode_rewards", indices=[3, 1, 2]),
        grouped.env_method("get_episode_rewards", indices=[3, 1, 2]),
        "Monitor episode rewards",
    )
    # positional and keyword arguments reach the method
    assert grouped.env_method("get_wrapper_attr", "marker", indices=[1, 3]) == ["b", "c"]
    assert grouped.env_method("get_wrapper_attr", name="marker", indices=[3, 0]) == ["c", "a"]
    for wrapper in (Monitor, gym.Wrapper, TimeLimit):
        assert reference.env_is_wrapped(wrapper, [2, 0]) == grouped.env_is_wrapped(wrapper, [2, 0])
    assert grouped.env_is_wrapped(Monitor, indices=[3, 1]) == [True, True]
    assert grouped.has_attr("agent_layout") and not grouped.has_attr("no_such_attribute")
    for venv in (reference, grouped):
        venv.set_attr("only_env_0", 1, indices=0)
    with pytest.raises(AttributeError, match="only_env_0"):
        grouped.get_attr("only_env_0", indices=[3, 0])  # raised in worker 1 (env 3); worker 0 answered
    with pytest.raises(IndexError, match="env index 4 is out of range for 4 envs"):
        grouped.get_attr("marker", indices=[0, 4])
    play_both(reference, grouped, 3)  # the pipes are still in step after the errors


def test_rgb_images_and_render_match_dummy_vec_env(closing):
    reference, grouped = both("simple_spread_v3", 3, 2, env_kwargs={"render_mode": "rgb_array"})
    closing(grouped)
    reference.reset(), grouped.reset()
    assert grouped.render_mode == "rgb_array"
    assert_identical(list(reference.get_images()), list(grouped.get_images()), "images")
    assert_identical(reference.render(), grouped.render(), "tiled image")
    _, plain = both("simple_spread_v3", 2, 2)
    closing(plain)
    with pytest.warns(UserWarning, match="render mode is None"):
        assert plain.get_images() == [None, None]


# ----- training --------------------------------------------------------------------------------------
def test_maddpg_fills_the_same_replay_buffer_and_learns_the_same_weights(closing):
    envs = both("simple_spread_v3", 4, 2)
    closing(envs[1])
    models = [MADDPG("MlpPolicy", env, seed=0, device="cpu", **MADDPG_KWARGS).learn(400) for env in envs]
    assert models[0]._n_updates > 0 and models[0].replay_buffer.pos == 100  # 400 frames in 4 envs
    assert_same_training(*models)


def test_run_states_of_grouped_envs_are_refused(closing):
    _, grouped = both("simple_spread_v3", 2, 2)
    closing(grouped)
    grouped.reset()
    with pytest.raises(ValueError, match="only capture a DummyVecEnv.*not a GroupedSubprocVecEnv"):
        capture_vec_env_state(grouped, StateEncoder())


# ----- bad input, closing ------------------------------------------------------------------------------
def toy_env_fns(n):
    return [lambda: ToyDictEnv(3) for _ in range(n)]


@pytest.mark.parametrize(
    "n_workers, message",
    [
        (0, r"n_workers must be between 1 and the number of envs \(3\), got 0"),
        (4, r"n_workers must be between 1 and the number of envs \(3\), got 4"),
        (1.5, "n_workers must be an integer, got 1.5"),
        ("2", "n_workers must be an integer, got '2'"),
        (True, "n_workers must be an integer, got True"),
    ],
)
def test_bad_worker_counts_are_refused_in_one_line(n_workers, message):
    before = set(mp.active_children())
    with pytest.raises(ValueError, match=message) as error:
        GroupedSubprocVecEnv(toy_env_fns(3), n_workers=n_workers, start_method=START)
    assert "\n" not in str(error.value)
    assert set(mp.active_children()) == before  # refused before any worker started


def test_other_bad_input_is_refused(closing):
    with pytest.raises(ValueError, match="at least one env function"):
        GroupedSubprocVecEnv([])
    with pytest.raises(ValueError, match="start_method 'bogus' is not available"):
        GroupedSubprocVecEnv(toy_env_fns(2), start_method="bogus")
    with pytest.raises(ValueError, match="vec_env_kwargs must be a dict"):
        make_marl_env("simple_spread_v3", vec_env_cls=GroupedSubprocVecEnv, vec_env_kwargs=2)
    with pytest.raises(ValueError, match="do not pass vec_env_kwargs"):
        make_marl_env("simple_spread_v3", batched=True, vec_env_kwargs={"n_workers": 1})
    _, grouped = both("simple_spread_v3", 3, 2)
    closing(grouped)
    grouped.reset()
    good = np.full((3, *grouped.action_space.shape), 0.5, dtype=np.float32)
    for bad, got in ((good[:2], "got 2"), (np.concatenate([good, good[:1]]), "got 4"), (0.5, "got an unsized float")):
        with pytest.raises(ValueError, match=f"expected one action per env \\(3\\), {got}") as error:
            grouped.step(bad)
        assert "\n" not in str(error.value)
    with pytest.raises(RuntimeError, match="call step_async first"):
        grouped.step_wait()
    grouped.step(good)  # nothing was sent for the refused actions


def failing_env():
    raise OSError("no such scenario file")


def test_an_env_that_fails_to_build_fails_the_constructor_and_stops_the_workers():
    before = set(mp.active_children())
    with pytest.raises(OSError, match="no such scenario file"):
        GroupedSubprocVecEnv([lambda: ToyDictEnv(3), lambda: ToyDictEnv(3), failing_env], start_method=START)
    assert set(mp.active_children()) == before


def test_close_twice_is_fine_and_leaves_no_live_child_process():
    env = make_marl_env("simple_spread_v3", n_envs=3, seed=0, vec_env_cls=GroupedSubprocVecEnv)  # default start
    assert env.n_workers == min(3, mp.cpu_count())
    assert env.processes[0]._start_method == ("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
    env.reset()
    env.step_async(np.full((3, *env.action_space.shape), 0.5, dtype=np.float32))
    env.close()  # with a step pending: its results are read and dropped
    env.close()
    assert all(not process.is_alive() and process.exitcode == 0 for process in env.processes)
    assert not set(env.processes) & set(mp.active_children())
    with pytest.raises(RuntimeError, match="closed"):
        env.reset()


def test_a_dead_worker_is_reported_with_its_envs(closing):
    env = GroupedSubprocVecEnv(toy_env_fns(3), n_workers=2, start_method=START)
    closing(env)
    env.reset()
    env.processes[1].kill()
    env.processes[1].join()
    with pytest.raises(RuntimeError, match=r"worker 1 \(envs 2\.\.2\) has exited \(exit code -9\)"):
        env.step(np.zeros(3, dtype=np.int64))
    env.close()
    assert not any(process.is_alive() for process in env.processes)
