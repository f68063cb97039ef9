"""Bad input gets a one-line ValueError naming the culprit."""

import gymnasium as gym
import numpy as np
import pytest

from sb3_rmarl import MADDPG
from sb3_rmarl.wrappers import make_marl_env


@pytest.fixture(scope="module")
def env():
    return make_marl_env("simple_spread_v3", seed=0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"learning_rate": 0.0}, "learning_rate must be a positive number, got 0.0"),
        ({"learning_rate": -1e-3}, "learning_rate must be a positive number"),
        ({"batch_size": 0}, "batch_size must be an integer >= 1, got 0"),
        ({"batch_size": 32.5}, "batch_size must be an integer >= 1"),
        ({"buffer_size": -1}, "buffer_size must be an integer >= 1"),
        ({"gamma": 1.0}, r"gamma must be a number in \[0, 1\), got 1.0"),
        ({"tau": 0.0}, r"tau must be a number in \(0, 1\], got 0.0"),
        ({"gradient_steps": 0}, "gradient_steps must be an integer >= 1"),
        ({"max_grad_norm": 0}, "max_grad_norm must be a positive number"),
        ({"policy_kwargs": {"net_arch": []}}, "net_arch must be a non-empty list"),
        ({"policy_kwargs": {"activation_fn": "sigmoidal"}}, "Unknown activation_fn 'sigmoidal'"),
        ({"policy_kwargs": {"action_head": "softmax"}}, "Unknown action_head 'softmax'"),
    ],
)
def test_bad_hyperparameters(env, kwargs, message):
    with pytest.raises(ValueError, match=message) as info:
        MADDPG("MlpPolicy", env, **kwargs)
    assert "\n" not in str(info.value)


def test_unknown_policy_and_env_id(env):
    with pytest.raises(ValueError, match="Unknown policy 'CnnPolicy'"):
        MADDPG("CnnPolicy", env)
    with pytest.raises(ValueError, match="simple_sprad_v3"):
        MADDPG("MlpPolicy", "simple_sprad_v3")


def test_env_id_string_builds_the_joint_env():
    model = MADDPG("MlpPolicy", "simple_v3", seed=0)
    assert model.layout.names == ("agent_0",)


def test_unsupported_env_without_agent_layout():
    with pytest.raises(ValueError, match="carries no agent layout"):
        MADDPG("MlpPolicy", gym.make("CartPole-v1"))


def test_deterministic_head_needs_continuous_actions():
    discrete_env = make_marl_env("simple_spread_v3", continuous_actions=False)
    with pytest.raises(ValueError, match="action_head='deterministic' needs continuous actions"):
        MADDPG("MlpPolicy", discrete_env, policy_kwargs={"action_head": "deterministic"})


def test_predict_with_wrong_observation_shape(env):
    model = MADDPG("MlpPolicy", env)
    with pytest.raises(ValueError, match=r"Unexpected observation shape \(3, 17\)"):
        model.predict(np.zeros((3, 17), dtype=np.float32))


def test_non_json_policy_kwargs_fail_at_construction(env):
    with pytest.raises(ValueError, match="policy_kwargs must hold only JSON values"):
        MADDPG("MlpPolicy", env, policy_kwargs={"optimizer_kwargs": {"betas": object()}})


def test_activation_class_is_stored_by_name(env):
    from torch import nn

    model = MADDPG("MlpPolicy", env, policy_kwargs={"activation_fn": nn.Tanh})
    assert model._init_kwargs["policy_kwargs"]["activation_fn"] == "tanh"
    assert isinstance(model.actor.net[1], nn.Tanh)


def test_learn_without_env_after_load(tmp_path, env):
    model = MADDPG("MlpPolicy", env)
    model.save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match="pass env= when loading"):
        MADDPG.load(tmp_path / "model.zip").learn(10)


def test_nan_observation_stops_training_naming_the_agent():
    env = make_marl_env("simple_spread_v3", seed=0)
    model = MADDPG("MlpPolicy", env, learning_starts=10, batch_size=8, train_freq=5)
    model.learn(20)
    obs = model.env.reset()
    obs[0, 1, 4] = np.nan
    infos = [{"agent_rewards": np.zeros(3, dtype=np.float32)}]
    with pytest.raises(ValueError, match="observation of agent agent_1 in env 0 is NaN/inf"):
        model.replay_buffer.add(obs, obs, np.zeros((1, 3, 5)), np.zeros(1), np.zeros(1), infos)


@pytest.mark.parametrize("algo_name", ["MADDPG", "RMARL", "MAPPO"])
def test_diverging_loss_stops_before_weights_change(algo_name):
    import torch as th

    import sb3_rmarl

    algo = getattr(sb3_rmarl, algo_name)
    kwargs = {"n_steps": 20, "batch_size": 20} if algo_name == "MAPPO" else {"learning_starts": 10, "batch_size": 8}
    model = algo("MlpPolicy", make_marl_env("simple_spread_v3", seed=0), seed=0, **kwargs)
    if algo_name == "MAPPO":
        model.learn(20)  # one rollout, one update
        model.rollout_buffer.returns[:] = np.inf  # a diverged reward
    else:
        model.learn(20)
        model.replay_buffer.rewards[:] = np.inf
    before = {key: value.clone() for key, value in model.policy.state_dict().items()}
    train = (lambda: model.train()) if algo_name == "MAPPO" else (lambda: model.train(1, 8))
    with pytest.raises(ValueError, match=r"is not finite for agents \['agent_0', 'agent_1', 'agent_2'\] at update"):
        train()
    for key, value in model.policy.state_dict().items():
        assert th.equal(value, before[key]), key
