"""The recommended robust configuration: RMARL's keyword arguments for one env and one threat radius.

``RMARL("MlpPolicy", env, **recommended_options(env_id, threat_radius=d))`` trains what the zoo trains as
``rmarl:recommended`` at attack radius d (the robustness grid's ``rmarl:robust_decoded_low_lr_mostly_clean``):

- the actors face the per-sample worst case on their own critics (PGD, 5 steps) on a quarter of the samples,
  the other three quarters clean (:class:`~sb3_rmarl.rmarl.components.CriticWorstCase`,
  :class:`~sb3_rmarl.rmarl.components.PerturbationSampling`);
- the critics learn from clean rollouts and targets (:class:`~sb3_rmarl.rmarl.components.CleanCriticData`);
- a tenth of Table I's learning rate, and the actors read the codes the env's registration declares (the
  speaker's message, a goal's colour) decoded, so that a perturbation below half a code's gap cannot change
  them: together these keep simple_speaker_listener's speakers speaking, which every robust training at Table
  I's learning rate silences;
- trained inside the ball it is to resist: ``perturbation_radius = threat_radius``.

Why this one and what it costs at each radius is measured, not claimed here: ``docs/results/robustness_frontier.md``
judges it and every other candidate against the same bar on the paper's three scenarios.
:data:`ROBUST_OPTIONS` is the configuration without the last three changes (``rmarl:robust``).
"""

from __future__ import annotations

import copy
from typing import Any

from sb3_rmarl.common.validation import check_number
from sb3_rmarl.rmarl.components import ROBUST_OPTIONS
from sb3_rmarl.wrappers import get_registration

_RECOMMENDED: dict[str, Any] = {
    **ROBUST_OPTIONS,
    "perturbation_sampling": {"clean_prob": 0.75},
    "learning_rate": 0.001,
}


def recommended_options(env_id: str, threat_radius: float = 1.0) -> dict[str, Any]:
    """RMARL's constructor arguments for the recommended configuration on ``env_id`` (a registered id or a
    ``module:attr`` path; its registration names the codes to decode) against perturbations of l_inf radius
    ``threat_radius`` (the paper's d)."""
    options = copy.deepcopy(_RECOMMENDED)
    options["perturbation_radius"] = check_number("threat_radius", threat_radius, positive=True)
    codes = get_registration(env_id).one_hot_inputs()
    if codes:
        options["policy_kwargs"] = {"one_hot_inputs": codes}
    return options
