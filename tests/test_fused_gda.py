"""The fused GDA step (hand-derived backward) computes what the autograd reference computes.

Values and gradients of one step are compared for every supported configuration (heads, activations,
padded heterogeneous teams, both GDA modes); whole updates are compared end to end; unsupported
configurations fall back to the reference.
"""

import copy

import numpy as np
import pytest
import torch as th
from numerics import ROUNDING, assert_same_gradients, use_sgd

from sb3_rmarl import RMARL
from sb3_rmarl.common.batched import clip_flat_grad_norm_per_agent, clip_grad_norm_per_agent
from sb3_rmarl.rmarl.components import ActorTarget, critic_worst_case_direction
from sb3_rmarl.rmarl.fused_gda import FusedGDAStep, fused_gda_unsupported
from sb3_rmarl.rmarl.gda import AutogradGDA, FusedGDA
from sb3_rmarl.wrappers import make_marl_env

DECODED_CODES = {"speaker_0": [[0, 1, 2]], "listener_0": [[8, 9, 10]]}  # the goal colour, the message
CONFIGS = {
    "spread, gumbel soft": ("simple_spread_v3", True, {}),
    "speaker-listener (padded), gumbel soft": ("simple_speaker_listener_v4", True, {}),
    "speaker-listener, discrete (straight-through)": ("simple_speaker_listener_v4", False, {}),
    "speaker-listener, codes decoded": ("simple_speaker_listener_v4", True, {"one_hot_inputs": DECODED_CODES}),
    "spread, deterministic head, tanh": (
        "simple_spread_v3",
        True,
        {"action_head": "deterministic", "activation_fn": "tanh"},
    ),
    "push (competitive), tanh": ("simple_push_v3", True, {"activation_fn": "tanh", "critic_net_arch": [32, 16, 8]}),
}


def _model(env_id, continuous=True, policy_kwargs=None, **kwargs):
    env = make_marl_env(env_id, seed=0, continuous_actions=continuous)
    settings = {"learning_starts": 100, "batch_size": 64, "train_freq": 10, "buffer_size": 5_000, "gda_steps": 2}
    model = RMARL("MlpPolicy", env, seed=0, policy_kwargs=policy_kwargs, **{**settings, **kwargs})
    model.learn(300)  # trained a little: weights and Adam states away from their initial values
    model.policy.set_training_mode(True)
    return model


def _grads(modules):
    return {
        f"{name}.{key}": param.grad.clone()
        for name, module in modules.items()
        for key, param in module.named_parameters()
    }


def _reference(model, batch, context):
    """The autograd backend, prepared on ``batch``."""
    reference = AutogradGDA(model)
    reference.prepare(batch, context)
    return reference


def _reference_simultaneous(model, batch, context, seed):
    """The autograd reference's gradients of one simultaneous step (as its ``step`` forms them)."""
    th.manual_seed(seed)
    model.actor.optimizer.zero_grad(set_to_none=True)
    model.adversary.optimizer.zero_grad(set_to_none=True)
    mean_q, regularizer = _reference(model, batch, context).forward(ActorTarget(), reverse_gradient=True)
    (-mean_q + model.actor_regularization * regularizer).sum().backward()
    return mean_q.detach(), regularizer.detach(), _grads({"actor": model.actor, "adversary": model.adversary})


@pytest.mark.parametrize("config", list(CONFIGS))
def test_one_simultaneous_step_equals_autograd(config):
    env_id, continuous, policy_kwargs = CONFIGS[config]
    model = _model(env_id, continuous, policy_kwargs)
    batch = model.replay_buffer.sample(128)
    context = model._gda_context(batch)
    model.critic.requires_grad_(False)
    mean_q, regularizer, expected = _reference_simultaneous(model, batch, context, seed=3)

    fused = FusedGDAStep(model.policy, model.actor_regularization)
    fused.prepare(batch.observations, context)
    th.manual_seed(3)  # the same Gumbel noise: drawn with the same call, shape and memory order
    fused_q, fused_regularizer, fused_loss = fused.step(actor_grads=True, adversary_grads=True, regularize=True)
    got = _grads({"actor": model.actor, "adversary": model.adversary})

    th.testing.assert_close(fused_q, mean_q, **ROUNDING)
    th.testing.assert_close(fused_regularizer, regularizer, **ROUNDING)
    th.testing.assert_close(fused_loss, -mean_q + model.actor_regularization * regularizer, **ROUNDING)
    assert expected.keys() == got.keys()
    for name in expected:
        assert expected[name].abs().max() > 0, name  # a real gradient, not a vacuous comparison
        th.testing.assert_close(got[name], expected[name], **ROUNDING, msg=name)


def test_alternating_half_steps_equal_autograd():
    """Actor half-step (adversary frozen, regulariser on) and adversary half-step (actor frozen, +Q)."""
    model = _model("simple_speaker_listener_v4", gda_mode="alternating")
    batch = model.replay_buffer.sample(128)
    context = model._gda_context(batch)
    model.critic.requires_grad_(False)
    fused = FusedGDAStep(model.policy, model.actor_regularization)
    fused.prepare(batch.observations, context)

    th.manual_seed(1)
    model.actor.optimizer.zero_grad(set_to_none=True)
    mean_q, regularizer = _reference(model, batch, context).forward(ActorTarget())
    (-mean_q + model.actor_regularization * regularizer).sum().backward()
    expected_actor = _grads({"actor": model.actor})
    th.manual_seed(1)
    fused_q, _, _ = fused.step(actor_grads=True, adversary_grads=False, regularize=True)
    th.testing.assert_close(fused_q, mean_q.detach(), **ROUNDING)
    for name, grad in _grads({"actor": model.actor}).items():
        th.testing.assert_close(grad, expected_actor[name], **ROUNDING, msg=name)

    th.manual_seed(2)
    model.actor.optimizer.zero_grad(set_to_none=True)
    model.adversary.optimizer.zero_grad(set_to_none=True)
    adversary_q, _ = _reference(model, batch, context).forward(ActorTarget(), regularize=False)
    adversary_q.sum().backward()
    expected_adversary = _grads({"adversary": model.adversary})
    th.manual_seed(2)
    fused_q, fused_regularizer, _ = fused.step(actor_grads=False, adversary_grads=True, regularize=False)
    th.testing.assert_close(fused_q, adversary_q.detach(), **ROUNDING)
    assert th.equal(fused_regularizer, th.zeros_like(fused_regularizer))
    for name, grad in _grads({"adversary": model.adversary}).items():
        th.testing.assert_close(grad, expected_adversary[name], **ROUNDING, msg=name)


# the components the fused step runs (population snapshots every update)
WORST_CASE = {"name": "critic_worst_case", "steps": 2}
COMPONENTS = {
    "clean half of the samples": {"perturbation_sampling": {"clean_prob": 0.5}},
    "random radius, alternating": {"perturbation_sampling": {"random_radius": True}, "gda_mode": "alternating"},
    "league": {"opponent": {"name": "population", "size": 2, "snapshot_interval": 1}},
    "worst case, clean quarter": {"opponent": WORST_CASE, "perturbation_sampling": {"clean_prob": 0.25}},
    "stochastic (noise, random radius)": {"perturbation_sampling": {"noise_std": 0.5, "random_radius": True}},
    "noise, alternating": {"perturbation_sampling": {"noise_std": 0.3}, "gda_mode": "alternating"},
    # the smoothness term's actor gradient comes from autograd, added to the fused step's before clipping
    "smoothness": {"actor_losses": [{"name": "smoothness", "coef": 0.5, "steps": 2}]},
    "smoothness, alternating, worst case": {
        "actor_losses": [{"name": "smoothness", "coef": 2.0, "steps": 2}],
        "opponent": WORST_CASE,
        "gda_mode": "alternating",
    },
    "smoothness, adversary candidate": {
        "actor_losses": [{"name": "smoothness", "coef": 0.5, "steps": 2, "adversary_candidate": True}]
    },
}


@pytest.mark.parametrize("noise_std", [None, 0.5], ids=["clean and random radius", "with adversary noise"])
def test_a_clean_and_random_radius_step_equals_autograd(noise_std):
    """The per-sample scale (and the adversary noise): drawn at the same point of the random stream,
    on the actor's input and on the adversary's gradient alike (padded team: the masks apply too)."""
    sampling = {"clean_prob": 0.4, "random_radius": True, "noise_std": noise_std}
    model = _model("simple_speaker_listener_v4", perturbation_sampling=sampling)
    batch = model.replay_buffer.sample(128)
    context = model._gda_context(batch)
    model.critic.requires_grad_(False)
    mean_q, regularizer, expected = _reference_simultaneous(model, batch, context, seed=5)
    fused = FusedGDAStep(model.policy, model.actor_regularization)
    fused.prepare(batch.observations, context)
    th.manual_seed(5)
    noise, scale = model._sampling_draw(batch.observations.shape)  # what the fused backend hands the step
    fused_q, fused_regularizer, _ = fused.step(
        actor_grads=True, adversary_grads=True, regularize=True, noise=noise, scale=scale
    )
    scale = fused.scale.flatten()
    assert 0.25 < float((scale == 0).float().mean()) < 0.55 and 0 < float(scale.max()) < 1  # both options drawn
    if noise_std is not None:  # the noise's clamp is active on some entries and gates their gradient
        assert 0 < float(fused.noise_pass.float().mean()) < 1
    th.testing.assert_close(fused_q, mean_q, **ROUNDING)
    th.testing.assert_close(fused_regularizer, regularizer, **ROUNDING)
    for name, grad in _grads({"actor": model.actor, "adversary": model.adversary}).items():
        assert expected[name].abs().max() > 0, name
        th.testing.assert_close(grad, expected[name], **ROUNDING, msg=name)


@pytest.mark.parametrize("against", ["opponent", "fixed direction"])
def test_an_actor_half_step_against_a_snapshot_or_a_fixed_direction_equals_autograd(against):
    model = _model("simple_speaker_listener_v4", perturbation_sampling={"clean_prob": 0.3})
    batch = model.replay_buffer.sample(128)
    context = model._gda_context(batch)
    model.critic.requires_grad_(False)
    opponent = copy.deepcopy(model.adversary).requires_grad_(False)
    for param in opponent.parameters():
        param.add_(th.randn_like(param))  # far from the current adversary
    direction = None
    if against == "fixed direction":
        direction = (th.rand_like(batch.observations) * 2 - 1) * model.policy.actor.input_mask.transpose(0, 1)
        opponent = None
    th.manual_seed(4)
    model.actor.optimizer.zero_grad(set_to_none=True)
    model.adversary.requires_grad_(False)
    target = ActorTarget(network=opponent, direction=direction)
    mean_q, regularizer = _reference(model, batch, context).forward(target)
    (-mean_q + model.actor_regularization * regularizer).sum().backward()
    model.adversary.requires_grad_(True)
    expected = _grads({"actor": model.actor})
    fused = FusedGDAStep(model.policy, model.actor_regularization)
    fused.prepare(batch.observations, context)
    th.manual_seed(4)
    noise, scale = model._sampling_draw(batch.observations.shape)
    fused_q, _, _ = fused.step(
        actor_grads=True,
        adversary_grads=False,
        regularize=True,
        opponent=opponent,
        fixed_direction=direction,
        noise=noise,
        scale=scale,
    )
    th.testing.assert_close(fused_q, mean_q.detach(), **ROUNDING)
    for name, grad in _grads({"actor": model.actor}).items():
        th.testing.assert_close(grad, expected[name], **ROUNDING, msg=name)
    with pytest.raises(ValueError, match="adversary gradients need the adversary's own perturbation"):
        fused.step(
            actor_grads=True, adversary_grads=True, regularize=True, opponent=opponent, fixed_direction=direction
        )


@pytest.mark.parametrize("policy_kwargs", [None, {"one_hot_inputs": DECODED_CODES}], ids=["raw", "codes decoded"])
def test_the_fused_worst_case_is_the_reference_worst_case(policy_kwargs):
    """The same PGD from the same random start and Gumbel draws: every sign agrees unless a gradient
    entry sits at rounding level, so the directions are equal (padded team: padding stays 0; decoded
    codes have no gradient, so their entries stay at their random start in both)."""
    model = _model(
        "simple_speaker_listener_v4", policy_kwargs=policy_kwargs, opponent={"name": "critic_worst_case", "steps": 3}
    )
    batch = model.replay_buffer.sample(128)
    context = model._gda_context(batch)
    model.critic.requires_grad_(False)
    th.manual_seed(6)
    expected = critic_worst_case_direction(model.policy, batch.observations, context, steps=3)
    stream_after_reference = th.rand(3)
    fused = FusedGDAStep(model.policy, model.actor_regularization)
    fused.prepare(batch.observations, context)
    th.manual_seed(6)
    got = fused.worst_case_direction(steps=3)
    assert th.equal(th.rand(3), stream_after_reference)  # the same draws, in the same order
    assert got.shape == batch.observations.shape
    padding = model.policy.actor.input_mask.transpose(0, 1) == 0
    assert bool(padding.any()) and bool((got.masked_select(padding.expand_as(got)) == 0).all())
    assert float(got.abs().max()) <= 1.0
    assert float((got == expected).float().mean()) > 0.999


# whole updates: the paper's algorithm in both GDA modes, then each component the fused step runs
UPDATE_SETTINGS = {"simultaneous": {}, "alternating": {"gda_mode": "alternating"}, **COMPONENTS}


@pytest.mark.parametrize("settings", list(UPDATE_SETTINGS))
def test_whole_updates_equal_autograd(settings):
    """Two models, same seed and buffer: four full updates (critic, 4 GDA steps, targets) compute the same
    gradients at every step; under the population, its snapshots and draws stay in step too.

    Every module steps with SGD and the gradients of each step are compared (tests/numerics.py: after Adam,
    the weights are not determined by the maths); Adam on the fused step's buffers is FlatAdam, bitwise
    torch's Adam (tests/test_flat_adam.py).
    """
    models, optimizers = {}, {}
    for backend in ("autograd", "fused"):
        model = RMARL(
            "MlpPolicy",
            make_marl_env("simple_spread_v3", seed=0),
            seed=0,
            gda_backend=backend,
            learning_starts=10**9,
            batch_size=128,
            gda_steps=4,
            max_grad_norm=1e-5,  # below every module's gradient norm here: the per-agent clipping acts at every step
            **UPDATE_SETTINGS[settings],
        )
        assert model.active_gda_backend == backend
        model.learn(400)  # collection only (learning_starts not reached): identical buffers
        optimizers[backend] = use_sgd(model)
        th.manual_seed(11)
        np.random.seed(11)
        model.train(4, 128)
        models[backend] = model
    assert [len(optimizers["autograd"][name].recorded) for name in ("critic", "actor", "adversary")] == [4, 16, 16]
    for optimizer in optimizers["autograd"].values():  # every step clipped (to 1e-5 / (1 + 1e-6 / norm))
        for gradients in optimizer.recorded:
            norms = th.stack([gradient.flatten(1).pow(2).sum(1) for gradient in gradients]).sum(0).sqrt()
            assert bool(((norms > 0.95e-5) & (norms < 1.0001e-5)).all()), norms
    assert_same_gradients(optimizers["autograd"], optimizers["fused"], batch_size=128)
    reference, fused = models["autograd"].policy.state_dict(), models["fused"].policy.state_dict()
    assert reference.keys() == fused.keys()
    for name in reference:  # snapshots and counters included
        th.testing.assert_close(fused[name], reference[name], **ROUNDING, msg=name)


def test_unsupported_policies_fall_back_to_autograd():
    elu = RMARL("MlpPolicy", make_marl_env("simple_spread_v3"), seed=0, policy_kwargs={"activation_fn": "elu"})
    assert "activation other than ReLU or tanh" in fused_gda_unsupported(elu.policy)
    assert elu.active_gda_backend == "autograd" and isinstance(elu._gda_backend(), AutogradGDA)
    with pytest.raises(ValueError, match="does not support this policy: the actor uses an activation"):
        RMARL("MlpPolicy", make_marl_env("simple_spread_v3"), policy_kwargs=elu.policy_kwargs, gda_backend="fused")
    with pytest.raises(ValueError, match="Unknown gda_backend"):
        RMARL("MlpPolicy", make_marl_env("simple_spread_v3"), gda_backend="jit")
    reference = RMARL("MlpPolicy", make_marl_env("simple_spread_v3"), gda_backend="autograd")
    assert reference.active_gda_backend == "autograd"


def test_a_model_built_with_the_fused_backend_loads(tmp_path):
    """The backend check needs the policy, which a loaded model builds only after its constructor."""
    smoothness = [{"name": "smoothness", "coef": 0.5}]
    model = RMARL("MlpPolicy", make_marl_env("simple_spread_v3"), seed=0, gda_backend="fused", actor_losses=smoothness)
    model.save(tmp_path / "model.zip")
    loaded = RMARL.load(tmp_path / "model.zip")
    assert loaded.gda_backend == "fused" and isinstance(loaded._gda_backend(), FusedGDA)


def test_default_adam_is_foreach_and_updates_bitwise_like_the_per_tensor_loop():
    model = RMARL("MlpPolicy", make_marl_env("simple_spread_v3"), seed=0)
    for module in (model.actor, model.critic, model.adversary):
        assert module.optimizer.defaults["foreach"] is True
    reference = copy.deepcopy(model.actor)
    reference.optimizer = th.optim.Adam(reference.parameters(), lr=1e-2, foreach=False)
    generator = th.Generator().manual_seed(0)
    for _ in range(5):
        for param, twin in zip(model.actor.parameters(), reference.parameters()):
            param.grad = th.randn(param.shape, generator=generator)
            twin.grad = param.grad.clone()
        model.actor.optimizer.step()
        reference.optimizer.step()
    for param, twin in zip(model.actor.parameters(), reference.parameters()):
        assert th.equal(param, twin)
    fused_adam = RMARL(
        "MlpPolicy", make_marl_env("simple_spread_v3"), policy_kwargs={"optimizer_kwargs": {"fused": True}}
    )
    assert fused_adam.adversary.optimizer.defaults["fused"] is True


def test_batched_mlp_without_graph_equals_the_module_path():
    """Rollouts (grad disabled) take a lean loop over the layers: the same outputs, bit for bit."""
    model = RMARL("MlpPolicy", make_marl_env("simple_speaker_listener_v4"), seed=0)
    for network in (model.actor, model.critic, model.adversary):
        x = th.randn(network.n_agents, 7, network.net[0].in_features)
        kept = x.clone()
        with th.no_grad():
            lean = network(x)
        assert th.equal(x, kept)  # the input is never modified in place
        assert th.equal(lean, network(x).detach())


def test_flat_gradient_clipping_equals_per_parameter_clipping():
    model = RMARL("MlpPolicy", make_marl_env("simple_speaker_listener_v4"), seed=0)
    fused = FusedGDAStep(model.policy, model.actor_regularization)
    batch = type("Batch", (), {})()
    batch.observations = th.randn(32, model.layout.n_agents, model.layout.max_obs_dim)
    batch.actions = th.rand(32, model.layout.n_agents, model.layout.max_act_dim)
    fused.prepare(batch.observations, model._gda_context(batch))
    fused.step(actor_grads=True, adversary_grads=True, regularize=True)
    for module, flat in ((model.actor, fused.actor_flat_grad), (model.adversary, fused.adversary_flat_grad)):
        flat.copy_(th.randn_like(flat))  # every agent far above the clip norm
        reference = [param.grad.clone() for param in module.parameters()]
        twins = [th.nn.Parameter(param.detach().clone()) for param in module.parameters()]
        for twin, grad in zip(twins, reference):
            twin.grad = grad
        expected_norms = clip_grad_norm_per_agent(twins, 0.5, model.layout.n_agents)
        norms = clip_flat_grad_norm_per_agent(flat, 0.5)
        th.testing.assert_close(norms, expected_norms, rtol=1e-5, atol=0)
        assert (norms > 0.5).all()
        for param, twin in zip(module.parameters(), twins):
            th.testing.assert_close(param.grad, twin.grad, rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("gda_mode", ["simultaneous", "alternating"])
def test_a_step_without_values_has_the_same_gradients_and_checks_them_before_the_weights_change(gda_mode):
    model = _model("simple_spread_v3", gda_mode=gda_mode)
    batch = model.replay_buffer.sample(64)
    context = model._gda_context(batch)
    backend = model._gda_backend()
    fused = backend.kernel
    fused.prepare(batch.observations, context)
    grads = {}
    for values in (True, False):
        th.manual_seed(3)
        losses = fused.step(actor_grads=True, adversary_grads=True, regularize=True, values=values)
        assert all((value is None) != values for value in losses)
        grads[values] = (fused.actor_flat_grad.clone(), fused.adversary_flat_grad.clone())
    assert all(th.equal(a, b) for a, b in zip(grads[True], grads[False]))
    # a non-finite observation of the first agent: no loss to check, its gradients are caught instead
    observations = batch.observations.clone()
    observations[:, 0, 0] = float("nan")
    backend.prepare(batch._replace(observations=observations), context)
    before = [param.detach().clone() for module in (model.actor, model.adversary) for param in module.parameters()]
    name = model.layout.names[0]
    with pytest.raises(ValueError, match=rf"GDA actor gradient norm is not finite for agents \['{name}'\]"):
        backend.step(ActorTarget(), values=False)
    after = [param.detach() for module in (model.actor, model.adversary) for param in module.parameters()]
    assert all(th.equal(a, b) for a, b in zip(before, after))
