"""A VecEnv's run state captured mid-episode and restored into a fresh env (test_resume, test_batched_mpe)."""

import json

import numpy as np

from sb3_rmarl.common.state_codec import StateDecoder, StateEncoder
from sb3_rmarl.wrappers.env_state import capture_vec_env_state, restore_vec_env_state


def capture_and_restore(original, make_copy, random_actions, steps=37):
    """Step ``original`` (reset here) ``steps`` random steps (by default mid-episode, after one auto-reset),
    capture its state through JSON as on disk and restore it into ``make_copy()``.

    :return: ``(copy, state, encoder)``; ``state`` and ``encoder.arrays`` restore it again.
    """
    original.reset()
    rng = np.random.default_rng(0)
    for _ in range(steps):
        original.step(random_actions(original, rng))
    encoder = StateEncoder()
    state = json.loads(json.dumps(capture_vec_env_state(original, encoder)))
    copy = make_copy()
    restore_vec_env_state(copy, state, StateDecoder(encoder.arrays, "test"))
    return copy, state, encoder
