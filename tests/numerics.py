"""Comparisons that are determined up to rounding, whatever kernels torch picks on the CPU it runs on.

Two implementations of the same maths (the fused GDA step and autograd, RMARL at d = 0 and MADDPG) agree
to rounding in their gradients, but not in their weights after Adam: Adam divides by sqrt(v), so a
gradient entry that sits at rounding level becomes a full learning-rate step whose sign is whatever the
last bit says, and every later gradient departs from there. Under plain SGD two runs' weights stay within
``lr`` times rounding of each other, so the gradients of every step of a whole training stay equal up to
rounding too: :class:`RecordingSGD` keeps them, and the tests compare those. The equality of
:class:`~sb3_rmarl.common.flat_adam.FlatAdam` and ``th.optim.Adam`` is tested bit for bit on its own
(tests/test_flat_adam.py).
"""

import torch as th

# float32 rounding of differently ordered sums, far below any gradient's scale
ROUNDING = {"rtol": 1e-4, "atol": 1e-7}

# (step, agent) slices per module allowed past rounding in a whole training (see assert_same_gradients)
KINKED_SLICES = 2


class RecordingSGD(th.optim.SGD):
    """Plain SGD that keeps a copy of the gradients of every step (as the algorithm clipped them)."""

    def __init__(self, params, lr: float):
        super().__init__(params, lr=lr)
        self.recorded: list[list[th.Tensor]] = []

    @th.no_grad()
    def step(self, closure=None):
        self.recorded.append([param.grad.clone() for group in self.param_groups for param in group["params"]])
        return super().step(closure)


def use_sgd(model, lr: float = 0.01) -> dict[str, RecordingSGD]:
    """Give every trained module of ``model`` (actor, critic, adversary where present) a :class:`RecordingSGD`.

    The algorithms step ``module.optimizer`` (the fused GDA step too: FlatAdam does not take SGD, so it falls
    back to the optimiser's own ``step``), so only the update rule changes.
    """
    optimizers = {}
    for name in ("actor", "critic", "adversary"):
        module = getattr(model, name, None)
        if module is not None:
            module.optimizer = optimizers[name] = RecordingSGD(module.parameters(), lr=lr)
    return optimizers


def assert_same_gradients(reference: dict[str, RecordingSGD], got: dict[str, RecordingSGD], batch_size: int) -> None:
    """The same number of steps per module, and every step's gradients equal up to rounding, agent by agent.

    Tolerances are relative to each agent's slice of each gradient tensor (``[n_agents, ...]``): a sum of
    terms of mixed signs is exact only to the rounding of its largest terms, not of its result. One
    allowance: where a ReLU's input sits at rounding level for one sample (its output is ~0 either way),
    the two implementations may pass or stop that sample's gradient through it, a jump of at most that
    sample's share of the batch mean (at most ``1 / sqrt(batch_size)`` of its scale, where the samples
    cancel). Such events are rare (a ReLU input has to land within rounding of zero), so at most
    :data:`KINKED_SLICES` (step, agent) slices per module may differ that much; a wrong term in any step's
    maths shows in every step.
    """
    assert reference.keys() == got.keys()
    kink = 1.0 / batch_size**0.5
    for name in reference:
        steps, got_steps = reference[name].recorded, got[name].recorded
        assert len(steps) == len(got_steps) > 0, name
        kinked = []
        for index, (expected, values) in enumerate(zip(steps, got_steps)):
            for agent in range(expected[0].shape[0]):
                worst = 0.0
                for tensor, (want, have) in enumerate(zip(expected, values)):
                    want, have = want[agent], have[agent]
                    scale = float(want.abs().max())
                    where = f"{name} step {index} agent {agent} tensor {tensor}"
                    if scale == 0:
                        assert th.equal(have, want), where
                        continue
                    excess = float(((have - want).abs() - ROUNDING["rtol"] * want.abs()).max()) / scale
                    assert excess <= kink, f"{where}: off by {excess:.2e} of its scale"
                    worst = max(worst, excess)
                if worst > 1e-5:
                    kinked.append((index, agent, worst))
        assert len(kinked) <= KINKED_SLICES, f"{name}: (step, agent, excess) beyond rounding: {kinked}"
