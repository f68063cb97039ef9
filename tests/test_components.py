"""RMARL's training components (sb3_rmarl.rmarl.components): what each changes, built from plain dicts."""

import numpy as np
import pytest
import torch as th

from sb3_rmarl import RMARL
from sb3_rmarl.rmarl import components as components_module
from sb3_rmarl.rmarl import gda as gda_module
from sb3_rmarl.rmarl.components import (
    COMPONENT_CLASSES,
    ActorTarget,
    AdversaryPopulation,
    AdversarySnapshots,
    CleanCriticData,
    CriticWorstCase,
    OwnAdversary,
    PerturbationSampling,
    PerturbedCriticData,
    Smoothness,
    critic_worst_case_direction,
    make_component,
    smoothness_delta,
    smoothness_penalty,
)
from sb3_rmarl.rmarl.fused_gda import FusedGDAStep
from sb3_rmarl.rmarl.gda import AutogradGDA
from sb3_rmarl.training.resume import load_run_state, save_run_state
from sb3_rmarl.wrappers import make_marl_env

TINY = {
    "learning_starts": 100,
    "batch_size": 32,
    "train_freq": 25,
    "buffer_size": 5000,
    "gda_steps": 3,
    "policy_kwargs": {"net_arch": [16]},
    "adversary_net_arch": [16],
}


def make_model(env_id="simple_spread_v3", **options):
    return RMARL("MlpPolicy", make_marl_env(env_id, seed=0), seed=0, **TINY, **options)


def input_mask(model):
    """``[1, n_agents, max_obs_dim]``: 1 on real observation entries, 0 on padding."""
    return model.policy.actor.input_mask.transpose(0, 1)


def observations(model, n=256):
    return th.randn(n, model.layout.n_agents, model.layout.max_obs_dim) * th.as_tensor(model.layout.obs_mask())


def test_the_defaults_are_the_papers_algorithm():
    model = make_model()
    assert model.components() == {
        "opponent": OwnAdversary(),
        "perturbation_sampling": PerturbationSampling(),
        "actor_losses": (),
        "critic_data": PerturbedCriticData(),
    }
    obs = observations(model)
    model.policy.set_training_mode(True)
    expected = obs + th.tanh(model.adversary(obs.transpose(0, 1)).transpose(0, 1)) * input_mask(model)
    assert th.equal(model.policy.perturb(obs), expected)
    assert th.equal(model._actor_input(obs), expected)  # the default sampling changes nothing, in training too
    assert model._sampling_draw(obs.shape) == (None, None)
    assert model.active_gda_backend == "fused" and model.policy.adversary_population is None


@pytest.mark.parametrize("family", sorted(COMPONENT_CLASSES))
def test_every_component_round_trips_through_its_config(family):
    for cls in COMPONENT_CLASSES[family].values():
        component = cls()
        assert make_component(family, component.to_config()) == component
        assert make_component(family, component) is component
    if family != "perturbation_sampling":
        name = next(iter(COMPONENT_CLASSES[family]))
        assert make_component(family, name) == COMPONENT_CLASSES[family][name]()  # a name alone: its defaults


def test_the_constructor_takes_objects_or_dicts_and_checkpoints_store_the_configs(tmp_path):
    as_dicts = make_model(
        opponent={"name": "critic_worst_case", "steps": 2},
        perturbation_sampling={"clean_prob": 0.5},
        actor_losses=[{"name": "smoothness", "coef": 0.2}],
        critic_data={"name": "clean"},
    )
    as_objects = make_model(
        opponent=CriticWorstCase(steps=2),
        perturbation_sampling=PerturbationSampling(clean_prob=0.5),
        actor_losses=[Smoothness(coef=0.2)],
        critic_data=CleanCriticData(),
    )
    assert as_dicts.components() == as_objects.components()
    assert as_dicts._init_kwargs["opponent"] == {"name": "critic_worst_case", "steps": 2}
    assert as_dicts._init_kwargs["actor_losses"] == [
        {"name": "smoothness", "coef": 0.2, "steps": 3, "adversary_candidate": False}
    ]
    as_objects.save(tmp_path / "model.zip")
    assert RMARL.load(tmp_path / "model.zip").components() == as_objects.components()


def test_clean_observations_are_shown_with_their_probability_during_training_only():
    model = make_model(perturbation_sampling={"clean_prob": 0.3})
    obs = observations(model, 20_000)
    model.policy.set_training_mode(True)
    changed = (model._actor_input(obs) != obs).flatten(1).any(dim=1).float().mean()
    assert 0.67 < float(changed) < 0.73
    model.policy.set_training_mode(False)  # rollouts and tests: the adversary's perturbation, every sample
    assert bool((model._actor_input(obs) != obs).flatten(1).any(dim=1).all())


def test_always_clean_training_leaves_the_adversary_without_gradient():
    model = make_model(perturbation_sampling={"clean_prob": 1.0})
    adversary_before = [p.detach().clone() for p in model.adversary.parameters()]
    actor_before = [p.detach().clone() for p in model.actor.parameters()]
    model.learn(400)
    assert model._n_updates > 0
    assert all(th.equal(a, b) for a, b in zip(adversary_before, model.adversary.parameters()))
    assert not all(th.equal(a, b) for a, b in zip(actor_before, model.actor.parameters()))


def test_random_radius_scales_each_sample_inside_the_ball():
    model = make_model(perturbation_sampling={"random_radius": True}, perturbation_radius=0.5)
    obs = observations(model, 4000)
    model.policy.set_training_mode(True)
    with th.no_grad():
        size = (model._actor_input(obs) - obs).abs().flatten(1).amax(dim=1)
    assert float(size.max()) <= 0.5 + 1e-6
    # sizes spread over [0, d] instead of sitting near d: quartiles of u * max|tanh(P(o))|
    assert float(size.quantile(0.25)) < 0.2 and float(size.quantile(0.75)) > 0.2


def test_the_sampling_noise_is_truncated_and_the_direction_stays_in_the_ball():
    sampling = PerturbationSampling(noise_std=0.5)
    direction = th.full((4000, 3, 18), 0.9)
    th.manual_seed(0)
    noise, scale = sampling.draw(direction.shape, direction.device)
    assert scale is None and noise.shape == direction.shape and float(noise.abs().max()) <= 1.0
    th.manual_seed(0)
    noisy = sampling.apply(direction)
    assert th.equal(noisy, (direction + noise).clamp(-1.0, 1.0))  # apply is draw, then the clip
    assert 0.3 < float((noisy == 1.0).float().mean()) < 0.7


def test_snapshots_are_kept_in_a_ring_and_drawn_uniformly():
    model = make_model()
    population = AdversarySnapshots(model.adversary, size=2)
    assert population.draw() is None  # empty: only the current adversary
    for value in (0.1, 0.2, 0.3):
        with th.no_grad():
            for parameter in model.adversary.parameters():
                parameter.fill_(value)
        population.add(model.adversary)
    assert int(population.filled) == 2 and int(population.next_slot) == 1
    # slot 0 was overwritten by the third snapshot, slot 1 holds the second
    assert all(bool((p == 0.3).all()) for p in population.snapshots[0].parameters())
    assert all(bool((p == 0.2).all()) for p in population.snapshots[1].parameters())
    th.manual_seed(0)
    draws = [population.draw() for _ in range(3000)]
    counts = [sum(d is None for d in draws), sum(d is population.snapshots[0] for d in draws)]
    assert all(900 < count < 1100 for count in counts)
    assert not any(p.requires_grad for p in population.snapshots.parameters())


def test_the_actors_face_the_drawn_snapshot_and_the_snapshots_stay_frozen():
    model = make_model(opponent={"name": "population", "size": 3, "snapshot_interval": 2})
    model.learn(600)  # 20 updates: 10 snapshots taken, the 3 newest kept
    population = model.policy.adversary_population
    assert int(population.filled) == 3 and model.opponent.snapshot_slots == 3
    th.manual_seed(0)
    drawn = {id(model.opponent.actor_target(model.policy, None).network) for _ in range(200)}
    assert drawn == {id(None), *(id(snapshot) for snapshot in population.snapshots)}
    snapshot = population.snapshots[0]
    obs = observations(model)
    model.policy.set_training_mode(False)
    expected = obs + th.tanh(snapshot(obs.transpose(0, 1)).transpose(0, 1)) * input_mask(model)
    assert th.equal(model.policy.perturb(obs, model.policy.adversary_direction(obs, network=snapshot)), expected)
    frozen = [p.detach().clone() for p in population.snapshots.parameters()]
    adversary = [p.detach().clone() for p in model.adversary.parameters()]
    batch = model.replay_buffer.sample(32)
    gda = model._gda_backend()
    gda.prepare(batch, model._gda_context(batch))
    gda.step(ActorTarget(network=snapshot))
    gda.finish()
    assert all(th.equal(a, b) for a, b in zip(frozen, population.snapshots.parameters()))
    assert not all(th.equal(a, b) for a, b in zip(adversary, model.adversary.parameters()))  # P trains on


def test_a_snapshot_is_taken_every_snapshot_interval_updates():
    model = make_model(opponent=AdversaryPopulation(size=4, snapshot_interval=3))
    for n_updates in range(7):
        model.opponent.after_update(model.policy, n_updates)
    assert int(model.policy.adversary_population.filled) == 2  # after updates 3 and 6


def test_smoothness_worst_case_stays_in_the_ball_and_beats_a_random_one():
    model = make_model("simple_speaker_listener_v4")  # padded observations (speaker 3, listener 11)
    obs = observations(model, 512)
    th.manual_seed(1)
    delta = smoothness_delta(model.policy, obs, radius=0.5, steps=5)
    assert float(delta.abs().max()) <= 0.5 + 1e-6
    assert bool((delta * (1 - input_mask(model)) == 0).all())  # padding untouched
    random_delta = (th.rand_like(obs) * 2 - 1) * 0.5 * input_mask(model)
    with th.no_grad():
        worst, random = (
            smoothness_penalty(model.policy, obs, delta),
            smoothness_penalty(model.policy, obs, random_delta),
        )
    assert bool((worst > random).all())
    assert all(p.grad is None for p in model.actor.parameters())  # finding it touched no gradient


def test_a_candidate_worst_case_is_kept_where_it_changes_the_action_more():
    model = make_model("simple_speaker_listener_v4")
    policy, obs = model.policy, observations(model, 512)
    # a stronger search on the even samples, no shift at all on the odd ones: a mix of winners
    candidate = smoothness_delta(policy, obs, 1.0, steps=5)
    candidate[1::2] = 0
    th.manual_seed(2)
    searched = smoothness_delta(policy, obs, 1.0, steps=1)
    th.manual_seed(2)
    combined = smoothness_delta(policy, obs, 1.0, steps=1, candidate=candidate)

    def change(delta):  # [batch, n_agents]
        with th.no_grad():
            reference = policy.action_probabilities(policy.actor_output(obs))
            return (policy.action_probabilities(policy.actor_output(obs + delta)) - reference).pow(2).sum(dim=-1)

    assert th.equal(change(combined), th.maximum(change(searched), change(candidate)))
    from_candidate = change(candidate) > change(searched)
    assert 0 < int(from_candidate.sum()) < from_candidate.numel() and not bool(from_candidate[1::2].any())
    assert th.equal(combined[from_candidate], candidate[from_candidate])
    assert th.equal(combined[~from_candidate], searched[~from_candidate])


@pytest.mark.parametrize("with_candidate", [True, False], ids=["adversary candidate", "search only"])
def test_the_adversary_perturbation_is_the_smoothness_candidate(monkeypatch, with_candidate):
    model = make_model(
        actor_losses=[{"name": "smoothness", "coef": 0.1, "adversary_candidate": with_candidate}],
        perturbation_sampling={"clean_prob": 0.5},
    )
    candidates = []

    def recording_delta(policy, obs, radius, steps, candidate=None):
        # called once per update, before its GDA steps: the adversary is the one the update starts from
        with th.no_grad():
            rho = policy.perturb(obs, th.tanh(policy.adversary(obs.transpose(0, 1)).transpose(0, 1)))
        candidates.append((candidate, rho - obs, radius, steps))
        return smoothness_delta(policy, obs, radius, steps, candidate)

    monkeypatch.setattr(components_module, "smoothness_delta", recording_delta)
    model.learn(150)  # two updates after learning_starts
    assert len(candidates) == 2
    for candidate, adversary_shift, radius, steps in candidates:
        assert (radius, steps) == (model.perturbation_radius, 3)
        if with_candidate:  # the adversary's own perturbation, none of the perturbation sampling (clean samples)
            assert th.equal(candidate, adversary_shift) and bool((candidate != 0).any(dim=-1).all())
        else:
            assert candidate is None


def test_the_smoothness_term_trains_the_actors_only_and_is_weighted_by_its_coefficient():
    model = make_model()
    obs = observations(model, 64)
    th.manual_seed(0)
    term = Smoothness(coef=1.0).prepare(model.policy, obs)
    th.manual_seed(0)
    half = Smoothness(coef=0.5).prepare(model.policy, obs)
    th.testing.assert_close(half(), 0.5 * term(), rtol=1e-6, atol=0)
    penalty = term().sum()
    actor_grads = th.autograd.grad(penalty, list(model.actor.parameters()), allow_unused=True)
    adversary_grads = th.autograd.grad(penalty, list(model.adversary.parameters()), allow_unused=True)
    assert any(grad is not None and bool(grad.abs().sum() > 0) for grad in actor_grads)
    assert all(grad is None for grad in adversary_grads)


def own_critic_values(model, obs, context, direction):
    """Mean over the batch of each agent's own critic at ``o + d * direction``: ``[n_agents]``."""
    actions = model.policy.to_actions(model.policy.actor_output(model.policy.perturb(obs, direction)))
    return model.policy.q_values_with_own_actions(context, actions).mean(dim=1)


def test_the_critic_worst_case_stays_in_the_ball_and_lowers_every_agents_value():
    model = make_model("simple_speaker_listener_v4")  # padded observations (speaker 3, listener 11)
    obs = observations(model, 512)
    buffer_actions = th.rand(512, model.layout.n_agents, model.layout.max_act_dim)
    context = model.policy.own_action_context(obs, buffer_actions)
    th.manual_seed(1)
    direction = critic_worst_case_direction(model.policy, obs, context, steps=5)
    assert float(direction.abs().max()) <= 1.0
    assert bool((direction * (1 - input_mask(model)) == 0).all())  # padding untouched
    random_direction = (th.rand_like(obs) * 2 - 1) * input_mask(model)
    with th.no_grad():
        worst = own_critic_values(model, obs, context, direction)
        random = own_critic_values(model, obs, context, random_direction)
        clean = own_critic_values(model, obs, context, th.zeros_like(obs))
    assert bool((worst < random).all()) and bool((worst < clean).all())
    assert all(p.grad is None for p in model.policy.parameters())  # finding it touched no gradient


def record_calls(monkeypatch, owner, name, log, pick):
    """Wrap ``owner.name`` so that each call appends ``pick(result, args, kwargs)`` to ``log``."""
    function = getattr(owner, name)

    def recorded(*args, **kwargs):
        result = function(*args, **kwargs)
        log.append(pick(result, args, kwargs))
        return result

    monkeypatch.setattr(owner, name, recorded)


@pytest.mark.parametrize("gda_backend", ["autograd", "fused"])
def test_worst_case_training_shows_the_actors_the_worst_case_and_trains_the_adversary_on_its_own(
    monkeypatch, gda_backend
):
    model = make_model(opponent={"name": "critic_worst_case", "steps": 2}, gda_backend=gda_backend)
    model.learn(150)  # fills the buffer past learning_starts
    worst_cases, directions = [], []
    # where each backend finds the worst case, and the call that perturbs the actor's input in each half-step
    if gda_backend == "autograd":
        finder = (gda_module, "critic_worst_case_direction")
        perturber = (AutogradGDA, "forward", lambda result, args, kwargs: args[1].direction)
    else:
        finder = (FusedGDAStep, "worst_case_direction")
        perturber = (FusedGDAStep, "step", lambda result, args, kwargs: kwargs["fixed_direction"])
    record_calls(monkeypatch, *finder, worst_cases, lambda result, args, kwargs: result)
    record_calls(monkeypatch, *perturber[:2], directions, perturber[2])
    actor, adversary = ([p.detach().clone() for p in module.parameters()] for module in (model.actor, model.adversary))
    model.train(gradient_steps=1, batch_size=32)
    assert model.active_gda_backend == gda_backend
    assert len(worst_cases) == 1  # once per update
    # each GDA step: the actor on the worst case, then the adversary on its own perturbation
    assert len(directions) == 2 * model.gda_steps
    assert all(direction is worst_cases[0] for direction in directions[0::2])
    assert all(direction is None for direction in directions[1::2])
    assert not all(th.equal(a, b) for a, b in zip(actor, model.actor.parameters()))
    assert not all(th.equal(a, b) for a, b in zip(adversary, model.adversary.parameters()))


@pytest.mark.parametrize("critic_data", ["perturbed", "clean"])
def test_clean_critic_data_takes_the_adversary_out_of_the_critics_data_only(critic_data):
    model = make_model(critic_data={"name": critic_data}, opponent={"name": "critic_worst_case", "steps": 2})
    clean = critic_data == "clean"
    assert isinstance(model.critic_data, CleanCriticData if clean else PerturbedCriticData)
    model.learn(150)
    model.policy.set_training_mode(False)  # as during collection
    next_obs = observations(model)
    th.manual_seed(1)
    target_actions = model._target_actions(next_obs)
    th.manual_seed(1)
    on_true_next_obs = model.policy.to_actions(model.policy.actor_output(next_obs, target=True))
    assert th.equal(target_actions, on_true_next_obs) == clean
    th.manual_seed(2)
    _, rollout_actions = model._sample_action(learning_starts=0)
    th.manual_seed(2)
    last_obs = th.as_tensor(model._last_obs, dtype=th.float32)
    with th.no_grad():
        on_true_obs = model.policy.to_actions(model.policy.actor_output(last_obs)).numpy()
    assert np.array_equal(rollout_actions, on_true_obs) == clean
    # the GDA steps still perturb: the adversary goes on training against the actors
    adversary = [p.detach().clone() for p in model.adversary.parameters()]
    model.train(gradient_steps=1, batch_size=32)
    assert not all(th.equal(a, b) for a, b in zip(adversary, model.adversary.parameters()))


def test_target_actions_see_the_target_adversary_through_the_sampling_in_training_mode():
    model = make_model(perturbation_sampling={"clean_prob": 0.5})
    model.policy.set_training_mode(True)
    next_obs = observations(model, 4000)
    with th.no_grad():
        seen = model._actor_input(next_obs, target=True)
        rho_target = model.policy.perturb(next_obs, target=True)
    clean = (seen == next_obs).flatten(1).all(dim=1)
    assert 0.45 < float(clean.float().mean()) < 0.55
    assert th.equal(seen[~clean], rho_target[~clean])


ALL_OPTIONS = {
    "perturbation_sampling": {"clean_prob": 0.3, "random_radius": True, "noise_std": 0.5},
    "opponent": {"name": "population", "size": 2, "snapshot_interval": 2},
    "actor_losses": [{"name": "smoothness", "coef": 0.5}],
}
# the other opponent, with the rest
WORST_CASE_OPTIONS = {**ALL_OPTIONS, "opponent": {"name": "critic_worst_case", "steps": 2}}
CLEAN_CRITIC_OPTIONS = {**WORST_CASE_OPTIONS, "critic_data": {"name": "clean"}}


@pytest.mark.parametrize(
    ("options", "backend"),
    [
        (ALL_OPTIONS, "fused"),
        (CLEAN_CRITIC_OPTIONS, "fused"),
        (ALL_OPTIONS, "autograd"),
        (WORST_CASE_OPTIONS, "autograd"),
    ],
    ids=["population", "worst_case, clean critic", "population, autograd", "worst_case, autograd"],
)
def test_a_run_with_every_component_resumes_bit_identically(tmp_path, options, backend):
    options = {**options, "gda_backend": backend}
    uninterrupted = make_model(**options)
    assert uninterrupted.active_gda_backend == backend
    uninterrupted.learn(500)
    stopped = make_model(**options)
    stopped.learn(250)
    save_run_state(stopped, tmp_path / "run_state")
    resumed = load_run_state(tmp_path / "run_state", env=make_marl_env("simple_spread_v3"))
    resumed.learn(250, reset_num_timesteps=False)
    expected, got = uninterrupted.policy.state_dict(), resumed.policy.state_dict()
    if options["opponent"]["name"] == "population":
        assert int(got["adversary_population.filled"]) == 2
    assert expected.keys() == got.keys() and all(th.equal(expected[key], got[key]) for key in expected)


def test_every_component_survives_save_and_load(tmp_path):
    model = make_model(**ALL_OPTIONS)
    model.learn(300)
    model.save(tmp_path / "model.zip")
    loaded = RMARL.load(tmp_path / "model.zip")
    assert loaded.components() == model.components()
    assert loaded.policy.adversary_population is not None
    saved, restored = model.policy.state_dict(), loaded.policy.state_dict()
    assert all(th.equal(saved[key], restored[key]) for key in saved)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"perturbation_sampling": {"clean_prob": 1.5}}, "perturbation_sampling clean_prob must be a probability in"),
        ({"perturbation_sampling": {"random_radius": "yes"}}, "perturbation_sampling random_radius must be True or"),
        ({"perturbation_sampling": {"noise_std": 0}}, "perturbation_sampling noise_std must be a positive number"),
        ({"opponent": {"name": "population", "size": 0}}, "opponent size must be an integer >= 1"),
        ({"opponent": {"name": "population", "snapshot_interval": 0}}, "opponent snapshot_interval must be an"),
        ({"opponent": {"name": "critic_worst_case", "steps": 0}}, "opponent steps must be an integer >= 1"),
        ({"opponent": {"name": "pgd"}}, r"unknown opponent 'pgd'; valid names: \['adversary', 'critic_worst_case'"),
        ({"opponent": {"name": "critic_worst_case", "stepz": 5}}, r"unknown settings \['stepz'\] of opponent"),
        ({"opponent": PerturbationSampling()}, r"opponent must be one of \['OwnAdversary'"),
        ({"opponent": 5}, "opponent must be a dict, a name or a component object, got 5"),
        ({"actor_losses": [{"name": "smoothness", "coef": -0.1}]}, "smoothness coef must be a positive number"),
        ({"actor_losses": [{"name": "smoothness", "steps": 0}]}, "smoothness steps must be an integer >= 1"),
        ({"actor_losses": [{"name": "smoothness", "adversary_candidate": 1}]}, "adversary_candidate must be True"),
        ({"actor_losses": {"name": "smoothness"}}, "actor_losses must be a list of dicts or actor-loss components"),
        ({"critic_data": {"name": "noisy"}}, r"unknown critic_data 'noisy'; valid names: \['clean', 'perturbed'\]"),
    ],
)
def test_bad_components_fail_in_one_line(options, message):
    with pytest.raises(ValueError, match=message):
        RMARL("MlpPolicy", make_marl_env("simple_spread_v3"), **options)


def test_robust_is_one_named_option_set_in_python_and_yaml():
    from sb3_rmarl.rmarl import ROBUST_OPTIONS
    from sb3_rmarl.zoo.config import load_hyperparams

    robust = load_hyperparams("rmarl", "simple_spread_v3", variant="robust")
    assert robust == load_hyperparams("rmarl", "simple_spread_v3", variant="worst_case_clean_critic")
    assert {key: robust[key] for key in ROBUST_OPTIONS} == ROBUST_OPTIONS


@pytest.mark.parametrize("env_id", ["simple_spread_v3", "simple_speaker_listener_v4"])
def test_the_recommended_configuration_is_what_the_zoo_trains_as_rmarl_recommended(env_id):
    from sb3_rmarl.rmarl import recommended_options
    from sb3_rmarl.zoo.config import load_hyperparams, model_kwargs, split_run_keys
    from sb3_rmarl.zoo.robustness_plan import RECOMMENDED

    hyperparams = load_hyperparams("rmarl", env_id, variant="recommended")
    assert hyperparams == load_hyperparams("rmarl", env_id, variant=RECOMMENDED.partition(":")[2])  # the grid's
    run, kwargs = split_run_keys(hyperparams)
    zoo = model_kwargs(run, kwargs, make_marl_env(env_id, seed=0), env_id)
    options = recommended_options(env_id)  # the YAML's radius is the one for the paper's d = 1
    codes = options.pop("policy_kwargs", {}).get("one_hot_inputs")
    assert (zoo.get("policy_kwargs") or {}).get("one_hot_inputs") == codes
    assert (codes is not None) == (env_id == "simple_speaker_listener_v4")  # only the speaker's env has codes
    assert {key: zoo[key] for key in options} == options
    assert recommended_options(env_id, threat_radius=0.25)["perturbation_radius"] == 0.25

    recommended = recommended_options(env_id, threat_radius=0.5)
    policy_kwargs = {**TINY["policy_kwargs"], **recommended.pop("policy_kwargs", {})}
    model = RMARL(
        "MlpPolicy", make_marl_env(env_id, seed=0), seed=0, **{**TINY, **recommended, "policy_kwargs": policy_kwargs}
    )
    assert model.opponent == CriticWorstCase(steps=5) and model.critic_data == CleanCriticData()
    assert model.perturbation_sampling == PerturbationSampling(clean_prob=0.75)
    assert model.learning_rate == 0.001 and model.perturbation_radius == 0.5
    assert model.policy.one_hot_inputs == (codes or {})
    assert model.active_gda_backend == "fused"


@pytest.mark.parametrize(
    "args, message",
    [
        (("simple_spread_v3", 0.0), "threat_radius must be a positive number, got 0.0"),
        (("simple_spread_v3", "1"), "threat_radius must be a positive number"),
        (("simple_sprad_v3", 1.0), "simple_sprad_v3"),
    ],
)
def test_recommended_options_refuse_bad_input_in_one_line(args, message):
    from sb3_rmarl.rmarl import recommended_options

    with pytest.raises(ValueError, match=message):
        recommended_options(*args)


def test_every_component_has_a_yaml_variant():
    from sb3_rmarl.zoo.config import load_hyperparams

    # the variant's component that departs from the paper, and what it is
    variants = {
        "noisy_adversary": ("perturbation_sampling", PerturbationSampling(noise_std=0.5)),
        "clean_mix": ("perturbation_sampling", PerturbationSampling(clean_prob=0.5)),
        "random_radius": ("perturbation_sampling", PerturbationSampling(random_radius=True)),
        "stochastic": ("perturbation_sampling", PerturbationSampling(noise_std=0.5, random_radius=True)),
        "league": ("opponent", AdversaryPopulation(size=10, snapshot_interval=50)),
        "smooth": ("actor_losses", (Smoothness(coef=0.1, steps=3),)),
        "smooth_light": ("actor_losses", (Smoothness(coef=0.01, steps=3),)),
        "smooth_strong": ("actor_losses", (Smoothness(coef=1.0, steps=3),)),
        "smooth_consistent": ("actor_losses", (Smoothness(coef=0.1, steps=3, adversary_candidate=True),)),
        "smooth_clean": ("critic_data", CleanCriticData()),
        "worst_case_half_clean": ("opponent", CriticWorstCase(steps=5)),
        "worst_case_quarter_clean": ("perturbation_sampling", PerturbationSampling(clean_prob=0.25)),
        "worst_case_mostly_clean": ("perturbation_sampling", PerturbationSampling(clean_prob=0.75)),
        "worst_case_half_radius": ("opponent", CriticWorstCase(steps=5)),
        "worst_case_clean_critic": ("critic_data", CleanCriticData()),
    }
    families = {"opponent", "perturbation_sampling", "actor_losses", "critic_data"}
    seen_classes = set()
    for variant, (family, expected) in variants.items():
        hyperparams = load_hyperparams("rmarl", "simple_spread_v3", variant=variant)
        model = make_model(**{key: value for key, value in hyperparams.items() if key in families})
        assert model.components()[family] == expected, variant
        for component in model.components().values():
            for item in component if isinstance(component, tuple) else (component,):
                seen_classes.add(type(item))
    every_class = {cls for classes in COMPONENT_CLASSES.values() for cls in classes.values()}
    assert every_class - {OwnAdversary, PerturbedCriticData} <= seen_classes
    assert np.isclose(load_hyperparams("rmarl", "simple_spread_v3")["perturbation_radius"], 1.0)
    half = load_hyperparams("rmarl", "simple_spread_v3", variant="worst_case_half_radius")
    assert np.isclose(half["perturbation_radius"], 0.5)


def test_a_checkpoint_with_the_earlier_flat_options_loads_as_components(tmp_path):
    """Checkpoints written before the components spelled them as flat constructor arguments."""
    import json
    import zipfile

    model = make_model(
        opponent={"name": "population", "size": 3, "snapshot_interval": 4},
        perturbation_sampling={"noise_std": 0.5, "clean_prob": 0.25, "random_radius": True},
        actor_losses=[{"name": "smoothness", "coef": 0.2, "steps": 2, "adversary_candidate": True}],
        critic_data={"name": "clean"},
    )
    model.save(tmp_path / "new.zip")
    with zipfile.ZipFile(tmp_path / "new.zip") as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(entries["data"])
    kwargs = data["init_kwargs"]
    for name in ("opponent", "perturbation_sampling", "actor_losses", "critic_data"):
        del kwargs[name]
    kwargs.update(
        adversary_noise_std=0.5,
        clean_observation_prob=0.25,
        random_radius=True,
        adversary_population=3,
        adversary_snapshot_interval=4,
        smoothness_coef=0.2,
        smoothness_steps=2,
        smoothness_adversary_candidate=True,
        worst_case_steps=0,
        clean_rollouts_and_targets=True,
    )
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(tmp_path / "old.zip", "w") as archive:
        for name, content in entries.items():
            archive.writestr(name, content)
    loaded = RMARL.load(tmp_path / "old.zip")
    assert loaded.components() == model.components()
    saved, restored = model.policy.state_dict(), loaded.policy.state_dict()
    assert saved.keys() == restored.keys() and all(th.equal(saved[key], restored[key]) for key in saved)
    # the paper's algorithm spelled flat: every option off
    defaults = {"adversary_population": 0, "worst_case_steps": 0, "smoothness_coef": 0.0, "random_radius": False}
    assert RMARL._upgrade_init_kwargs(dict(defaults))["opponent"] == {"name": "adversary"}
