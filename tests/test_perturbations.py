"""Perturbation objects stay in the ball, follow the paper's noise, and attack any model via the wrapper."""

import numpy as np
import pytest
import torch as th

from sb3_rmarl import LearnedAdversary, TruncatedNormal, UniformBall, make_perturbation
from sb3_rmarl.perturbations import make_adversary_network, sample_truncated_normal
from sb3_rmarl.wrappers import PerturbedObservation, get_agent_layout, make_marl_env

SPEAKER_LISTENER = make_marl_env("simple_speaker_listener_v4")
LAYOUT = get_agent_layout(SPEAKER_LISTENER)  # obs dims 3 and 11: the speaker's row is padded


def _perturbations(radius):
    adversary = LearnedAdversary(LAYOUT, make_adversary_network(LAYOUT, [64, 64]), radius, [64, 64], "relu")
    return [TruncatedNormal(LAYOUT, radius=radius), UniformBall(LAYOUT, radius), adversary]


@pytest.mark.parametrize("radius", [0.0, 0.1, 1.0, 7.5])
def test_every_perturbation_stays_in_the_ball_and_leaves_padding_alone(radius):
    obs = th.as_tensor(np.random.default_rng(0).normal(scale=100.0, size=(512, 2, 11)), dtype=th.float32)
    obs[:, 0, 3:] = 0.0  # padding of the speaker
    for perturbation in _perturbations(radius):
        perturbed = perturbation(obs, th.Generator().manual_seed(0))
        # float32 rounding of o + delta at |o| ~ 100 is ~1e-5
        assert (perturbed - obs).abs().max() <= radius + 1e-4, type(perturbation).__name__
        assert th.equal(perturbed[:, 0, 3:], obs[:, 0, 3:])
        if radius > 0:
            assert (perturbed - obs).abs().max() > 0.05 * radius


def test_truncated_normal_matches_the_authors_noise():
    # scipy.stats.truncnorm(-1/0.5, 1/0.5, scale=0.5).std() == 0.4398 (the authors' setting)
    samples = sample_truncated_normal((400_000,), std=0.5, low=-1.0, high=1.0, generator=th.Generator().manual_seed(0))
    assert samples.min() >= -1.0 and samples.max() <= 1.0
    assert samples.std().item() == pytest.approx(0.4398, abs=0.002)
    assert samples.mean().item() == pytest.approx(0.0, abs=0.003)


def test_noise_is_reproducible_from_the_generator_seed():
    noise = TruncatedNormal(LAYOUT, radius=1.0)
    obs = th.zeros(4, 2, 11)
    first = noise(obs, th.Generator().manual_seed(5))
    assert th.equal(first, noise(obs, th.Generator().manual_seed(5)))
    assert not th.equal(first, noise(obs, th.Generator().manual_seed(6)))


@pytest.mark.parametrize(
    ("config", "message"),
    [
        ({"name": "truncated_normal", "std": 0.0}, "std must be a positive number"),
        ({"name": "truncated_normal", "low": 0.5, "high": 0.5}, "needs low < high"),
        ({"name": "truncated_normal", "low": -2.0}, r"bounds must lie in \[-1, 1\]"),
        ({"name": "uniform", "radius": -1.0}, "radius must be a number >= 0"),
        ({"name": "fgsm_typo"}, "Unknown perturbation 'fgsm_typo'"),
        ({"name": "uniform", "radius": 1.0, "sigma": 2}, r"unknown settings \['sigma'\] for perturbation 'uniform'"),
        ({"name": "pgd", "objective": "value"}, "Unknown attack objective 'value'"),
        ({"name": "pgd", "steps": 0}, "attack steps must be an integer >= 1"),
        ({"name": "uniform", "agents": ["agent_7"]}, r"attacked agents \['agent_7'\] not in the team"),
        ({"name": "learned_adversary", "path": "missing.zip"}, "does not exist"),
    ],
)
def test_bad_configs_raise_value_errors(config, message):
    with pytest.raises(ValueError, match=message):
        make_perturbation(config, LAYOUT)


def test_config_round_trip():
    for perturbation in _perturbations(0.7)[:2]:
        rebuilt = make_perturbation(perturbation.to_config(), LAYOUT)
        assert rebuilt.to_config() == perturbation.to_config()


def test_wrapper_feeds_perturbed_observations_but_keeps_true_dynamics():
    env = make_marl_env("simple_spread_v3", seed=3)
    layout = get_agent_layout(env)
    adversary = LearnedAdversary(layout, make_adversary_network(layout, [16]), 1.0, [16], "relu")
    attacked = PerturbedObservation(make_marl_env("simple_spread_v3", seed=3), adversary)
    clean_obs, attacked_obs = env.reset(), attacked.reset()
    rng = np.random.default_rng(0)
    for _ in range(30):
        assert np.allclose(attacked.true_observations, clean_obs)
        expected = adversary(th.as_tensor(clean_obs)).numpy()
        assert np.array_equal(attacked_obs, expected)
        assert np.abs(attacked_obs - clean_obs).max() <= 1.0 + 1e-5
        actions = rng.uniform(size=(1, 3, 5)).astype(np.float32)
        clean_obs, clean_reward, _, _ = env.step(actions)
        attacked_obs, attacked_reward, _, _ = attacked.step(actions)
        assert np.array_equal(clean_reward, attacked_reward)  # the state itself is not changed
