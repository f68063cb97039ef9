"""The attacks added for the radius sweep: PGD on the critic with restarts, and learned attackers fitted to the
victim's test mode (its sampled actions)."""

import numpy as np
import pytest
import torch as th

from sb3_rmarl import MADDPG
from sb3_rmarl.common.layout import get_agent_layout
from sb3_rmarl.perturbations import GradientAttack, make_perturbation
from sb3_rmarl.training import AttackerEnv
from sb3_rmarl.training.attacker import train_learned_attacker
from sb3_rmarl.wrappers import make_marl_env
from sb3_rmarl.zoo.attacks import STRONG_PGD, attack_config


@pytest.fixture(scope="module")
def victim():
    """A MADDPG trained briefly on simple_spread: its critic and policy already depend on the observation."""
    model = MADDPG(
        "MlpPolicy",
        make_marl_env("simple_spread_v3", seed=0),
        seed=0,
        learning_starts=300,
        batch_size=64,
        train_freq=10,
    )
    return model.learn(1_500)


def _team_q(victim, attack, obs):
    """Per sample, the sum of every agent's critic at the actions the victim takes on the attacked observation."""
    with th.no_grad():
        actions = victim.policy.action_probabilities(
            victim.policy.actor_output(attack(obs, th.Generator().manual_seed(0)))
        )
        return victim.policy.q_values(obs, actions[None]).sum(0)


def test_the_strong_pgd_lowers_the_critic_at_least_as_much_as_plain_pgd(victim):
    obs = th.as_tensor(victim.replay_buffer.observations[:256, 0])
    plain = make_perturbation(attack_config("pgd-critic", 0.5), victim.layout, victim=victim)
    strong = make_perturbation(attack_config("pgd-critic-strong", 0.5), victim.layout, victim=victim)
    assert (strong.steps, strong.restarts) == (STRONG_PGD["steps"], STRONG_PGD["restarts"]) == (40, 4)
    clean, plain_q, strong_q = (
        _team_q(victim, lambda o, g: o, obs),
        _team_q(victim, plain, obs),
        _team_q(victim, strong, obs),
    )
    assert strong_q.mean() <= plain_q.mean() < clean.mean()
    delta = strong(obs, th.Generator().manual_seed(0)) - obs
    assert delta.abs().max() <= 0.5 * (1 + 1e-5) + 1e-5
    # the first restart starts where one run from the same generator does, and each sample keeps its best
    # iterate of every restart: never above what that one run ends at
    single = _team_q(victim, GradientAttack(victim.layout, victim, 0.5, "critic", steps=40), obs)
    assert (strong_q <= single + 1e-4).all()


def test_restarts_keep_the_per_sample_best_and_round_trip(victim):
    obs = th.as_tensor(victim.replay_buffer.observations[:64, 0])
    attack = GradientAttack(victim.layout, victim, 0.3, "critic", steps=5, restarts=3)
    first, again = attack.delta(obs, th.Generator().manual_seed(1)), attack.delta(obs, th.Generator().manual_seed(1))
    assert th.equal(first, again) and first.shape == obs.shape
    config = attack.to_config()
    assert config["restarts"] == 3 and make_perturbation(config, victim.layout).to_config() == config
    assert "restarts" not in GradientAttack(victim.layout, victim, 0.3, "critic").to_config()  # as before restarts
    with pytest.raises(ValueError, match="attack restarts must be an integer >= 1, got 0"):
        GradientAttack(victim.layout, victim, 0.3, "critic", restarts=0)
    with pytest.raises(ValueError, match="attack restarts=2 need random_start=True"):
        GradientAttack(victim.layout, victim, 0.3, "critic", restarts=2, random_start=False)


class _RecordingVictim:
    """A victim that stays still and records how it was asked to act."""

    def __init__(self, action_space):
        self.action_space, self.calls = action_space, []

    def predict(self, obs, deterministic=True):
        self.calls.append((deterministic, obs.copy()))
        return np.zeros((len(obs), *self.action_space.shape), dtype=np.float32), None


def test_the_attacker_trains_against_the_victim_acting_as_it_will_be_tested(victim):
    for deterministic in (True, False):
        recorder = _RecordingVictim(victim.action_space)
        env = AttackerEnv(
            make_marl_env("simple_spread_v3", n_envs=3, seed=0), recorder, 0.5, deterministic=deterministic
        )
        env.reset()
        env.step(env.action_space.sample()[None].repeat(3, axis=0))
        assert [call[0] for call in recorder.calls] == [deterministic]  # one predict for the 3 envs
    venv = make_marl_env("simple_spread_v3", seed=0)
    assert AttackerEnv(venv, _RecordingVictim(victim.action_space), 0.5).deterministic is True  # the default
    with pytest.raises(ValueError, match="deterministic must be True or False, got 'sampled'"):
        AttackerEnv(venv, victim, 0.5, deterministic="sampled")
    with pytest.raises(ValueError, match=r"agents \['nobody'\] are not agents of the env"):
        AttackerEnv(venv, victim, 0.5, agents=["nobody"])
    # a sampled victim acts differently on the same observations: the attacker meets what the tests meet
    fitted = train_learned_attacker(victim, "simple_spread_v3", 0.5, 300, seed=0, deterministic=False)
    assert fitted.radius == 0.5 and fitted.layout.obs_dims == victim.layout.obs_dims


def test_the_attackers_env_perturbs_inside_the_ball_and_pays_minus_the_victims_rewards(victim):
    recorder = _RecordingVictim(victim.action_space)
    victim_env, reference = (
        make_marl_env("simple_spread_v3", n_envs=4, seed=3),
        make_marl_env("simple_spread_v3", n_envs=4, seed=3),
    )
    env = AttackerEnv(victim_env, recorder, 0.5, agents=["agent_1"])
    obs, true_obs = env.reset(), reference.reset()
    np.testing.assert_array_equal(obs, true_obs)  # the attackers see the true observations
    assert list(get_agent_layout(env).names) == ["attacker_agent_0", "attacker_agent_1", "attacker_agent_2"]
    assert tuple(get_agent_layout(env).act_dims) == tuple(get_agent_layout(reference).obs_dims)
    episodes = 0
    for step in range(30):  # past an episode's end (25 steps): Monitor's return is the attackers'
        direction = np.random.default_rng(step).uniform(-3.0, 3.0, size=(4, *env.action_space.shape))
        obs, rewards, dones, infos = env.step(direction)
        shift = recorder.calls[-1][1] - true_obs
        assert np.abs(shift).max() <= 0.5 + 1e-6  # clipped to the ball
        assert np.all(shift[:, [0, 2]] == 0) and np.abs(shift[:, 1]).max() > 0  # only agent_1 is attacked
        true_obs, victim_rewards, victim_dones, victim_infos = reference.step(np.zeros((4, *victim.action_space.shape)))
        np.testing.assert_array_equal(obs, true_obs)
        np.testing.assert_array_equal(rewards, -victim_rewards)
        np.testing.assert_array_equal(dones, victim_dones)
        for k, (info, victim_info) in enumerate(zip(infos, victim_infos)):
            assert info["victim_reward"] == float(victim_rewards[k])
            np.testing.assert_array_equal(info["agent_rewards"], -np.asarray(victim_info["agent_rewards"]))
            if "episode" in victim_info:
                episodes += 1
                assert info["episode"]["r"] == -victim_info["episode"]["r"]
    assert episodes == 4


def test_an_attacker_collected_in_the_batched_env_is_the_one_collected_in_mpe2_envs(victim):
    fitted = {
        batched: train_learned_attacker(
            victim, "simple_spread_v3", 0.5, 600, seed=1, n_envs=10, batched=batched, learning_starts=200, batch_size=32
        )
        for batched in (False, True)
    }
    for name, weights in fitted[False].network.state_dict().items():
        assert th.equal(weights, fitted[True].network.state_dict()[name]), name
    with pytest.raises(ValueError, match="n_envs must be an integer >= 1, got 0"):
        train_learned_attacker(victim, "simple_spread_v3", 0.5, 100, n_envs=0)
