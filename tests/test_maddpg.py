"""MADDPG: the update's named steps, per-agent rewards, action heads, SB3 usage and learning."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.noise import NormalActionNoise

from sb3_rmarl import MADDPG
from sb3_rmarl.common.evaluation import evaluate_team
from sb3_rmarl.wrappers import make_marl_env


def _trained_briefly(env_id="simple_spread_v3", steps=1_000, fast=None, **kwargs):
    env = make_marl_env(env_id, seed=0, **kwargs.pop("env_args", {}))
    model = MADDPG("MlpPolicy", env, seed=0, **{**(fast or {}), **kwargs})
    model.learn(steps)
    return model


def test_buffer_keeps_per_agent_rewards_of_competitive_push(fast_kwargs):
    model = _trained_briefly("simple_push_v3", 300, fast_kwargs)
    buffer = model.replay_buffer
    rewards = buffer.rewards[: buffer.pos, 0]  # [steps, n_agents]: adversary_0, agent_0
    assert rewards.shape[1] == 2
    # keep-away is competitive: the adversary is rewarded for what costs the agent
    assert np.corrcoef(rewards[:, 0], rewards[:, 1])[0, 1] < 0
    assert not np.allclose(rewards[:, 0], rewards[:, 1])


def test_target_uses_each_agents_own_reward(fast_kwargs):
    model = _trained_briefly("simple_push_v3", 600, fast_kwargs)
    batch = model.replay_buffer.sample(32)
    th.manual_seed(3)
    target = model._target_q(batch)
    th.manual_seed(3)  # same Gumbel noise for the next actions
    next_actions = model._target_actions(batch.next_observations)
    next_q = model.policy.q_values(batch.next_observations, next_actions[None], target=True)
    expected = batch.rewards.T + model.gamma * next_q  # mpe2 only truncates: no terminal masking
    th.testing.assert_close(target, expected)
    assert target.shape == (2, 32)


def test_critic_step_reduces_td_error_and_actor_step_raises_q(fast_kwargs):
    model = _trained_briefly("simple_spread_v3", 600, fast_kwargs)
    batch = model.replay_buffer.sample(256)
    target = model._target_q(batch)
    before, _ = model._critic_loss(batch, target)
    for _ in range(20):
        loss, _ = model._critic_loss(batch, target)
        model._optimizer_step(model.critic, loss)
    after, _ = model._critic_loss(batch, target)
    assert after < 0.5 * before

    th.manual_seed(0)
    q_before = model._actor_loss(batch).q_values
    for _ in range(10):
        model._optimizer_step(model.actor, model._actor_loss(batch).loss)
    th.manual_seed(0)
    q_after = model._actor_loss(batch).q_values
    assert (q_after > q_before).all()


def test_actor_loss_replaces_only_the_own_action(fast_kwargs):
    model = _trained_briefly("simple_spread_v3", 600, fast_kwargs)
    batch = model.replay_buffer.sample(8)
    fresh = th.rand_like(batch.actions)
    joint = model._joint_actions_for_actor_loss(batch, fresh)
    for critic in range(3):
        for agent in range(3):
            expected = fresh[:, agent] if agent == critic else batch.actions[:, agent]
            assert th.equal(joint[critic, :, agent], expected)


@pytest.mark.parametrize("continuous_actions", [True, False])
def test_heterogeneous_speaker_listener_trains_with_zero_padding(fast_kwargs, continuous_actions):
    model = _trained_briefly(
        "simple_speaker_listener_v4", 700, fast_kwargs, env_args={"continuous_actions": continuous_actions}
    )
    actions = model.replay_buffer.actions[: model.replay_buffer.pos, 0]
    assert np.all(actions[:, 0, 3:] == 0)  # the speaker has 3 actions, padded to the listener's 5
    np.testing.assert_allclose(actions.sum(axis=-1), 1.0, rtol=1e-5)  # (soft) one-hot vectors
    if not continuous_actions:
        assert set(np.unique(actions)) <= {0.0, 1.0}  # executed discrete actions stored as one-hot
    assert model._n_updates > 0
    for name in model.layout.names:
        assert np.isfinite(model.logger.name_to_value.get(f"train/critic_loss/{name}", 0.0))


def test_deterministic_head_with_gaussian_noise(fast_kwargs):
    noise = NormalActionNoise(np.zeros((3, 5)), 0.1 * np.ones((3, 5)))
    model = _trained_briefly(
        "simple_spread_v3", 600, fast_kwargs, action_noise=noise, policy_kwargs={"action_head": "deterministic"}
    )
    actions = model.replay_buffer.actions[: model.replay_buffer.pos, 0]
    assert actions.min() >= 0.0 and actions.max() <= 1.0
    assert actions.std() > 0.05  # exploration noise is there
    obs = model.env.reset()
    first, _ = model.predict(obs, deterministic=True)
    again, _ = model.predict(obs, deterministic=True)
    assert np.array_equal(first, again)


def test_same_seed_gives_identical_training(fast_kwargs):
    first = _trained_briefly("simple_spread_v3", 700, fast_kwargs)
    second = _trained_briefly("simple_spread_v3", 700, fast_kwargs)
    for (name, a), (_, b) in zip(first.policy.state_dict().items(), second.policy.state_dict().items()):
        assert th.equal(a, b), name


def test_callbacks_progress_bar_and_per_agent_logging(tmp_path, fast_kwargs):
    env = make_marl_env("simple_spread_v3", seed=0)
    eval_env = make_marl_env("simple_spread_v3", seed=1)
    model = MADDPG("MlpPolicy", env, seed=0, tensorboard_log=str(tmp_path / "tb"), **fast_kwargs)
    eval_callback = EvalCallback(eval_env, n_eval_episodes=2, eval_freq=500, best_model_save_path=str(tmp_path))
    checkpoints = CheckpointCallback(save_freq=500, save_path=str(tmp_path / "ckpt"), save_replay_buffer=True)
    model.learn(1_000, callback=[eval_callback, checkpoints], progress_bar=True, log_interval=10)
    assert (tmp_path / "best_model.zip").exists()
    saved = sorted((tmp_path / "ckpt").glob("rl_model_*_steps.zip"), key=lambda path: int(path.stem.split("_")[2]))
    assert len(saved) == 2
    restored = MADDPG.load(saved[-1], env=env)
    assert restored.num_timesteps == 1_000
    assert list((tmp_path / "ckpt").glob("*replay_buffer*.npz"))
    assert list((tmp_path / "tb").rglob("events.out.tfevents.*"))

    model.set_logger(configure(str(tmp_path / "csv"), ["csv"]))
    model.learn(500, reset_num_timesteps=False, log_interval=10)
    model.logger.close()  # SB3's CSV writer holds its file open until closed
    header = (tmp_path / "csv" / "progress.csv").read_text().splitlines()[0].split(",")
    for name in ("agent_0", "agent_1", "agent_2"):
        for key in ("train/critic_loss", "train/actor_loss", "rollout/agent_ep_rew_mean"):
            assert f"{key}/{name}" in header


@pytest.mark.slow
def test_short_training_beats_random_policy():
    """The learning signal: 20k steps of MADDPG clearly beat uniform random actions."""
    env = make_marl_env("simple_spread_v3", seed=0)
    model = MADDPG("MlpPolicy", env, seed=0, learning_starts=2_000, batch_size=256, train_freq=10)
    model.learn(20_000)
    test_env = make_marl_env("simple_spread_v3", seed=123)
    trained = evaluate_team(model, test_env, 50, deterministic=True, seed=123)
    random = evaluate_team(None, test_env, 50, seed=123)
    assert trained.mean > random.mean + 10.0, (trained.mean, random.mean)


def test_several_envs_fill_the_buffer_per_env(fast_kwargs):
    env = make_marl_env("simple_spread_v3", n_envs=2, seed=0)
    noise = NormalActionNoise(np.zeros((3, 5)), 0.1 * np.ones((3, 5)))
    model = MADDPG(
        "MlpPolicy", env, seed=0, action_noise=noise, policy_kwargs={"action_head": "deterministic"}, **fast_kwargs
    )
    model.learn(1_000)
    assert model.replay_buffer.pos == 500 and model.replay_buffer.n_envs == 2
    assert not np.array_equal(model.replay_buffer.observations[:500, 0], model.replay_buffer.observations[:500, 1])
    assert model._n_updates > 0
