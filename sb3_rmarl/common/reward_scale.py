"""Episode rewards on the paper's scale.

The RMARL paper reports the openai/maddpg ``train.py`` figure: the sum over agents and over the 25
steps of an episode, with the ORIGINAL multi-agent particle envs' rewards. mpe2's rewards differ by
exact formulas (checked numerically on random policies, see the project's REFERENCE notes):

- simple_spread (N=3): original per-agent reward -D - collisions (self-collision counted), shared by
  the agents, so ``paper = 6 * mpe2_team_sum - 225``.
- simple_speaker_listener: ``paper = 2 * mpe2_team_sum``.
- simple_push: identical.
"""

from __future__ import annotations

import numpy as np

_LINEAR_MAPS = {
    "simple_spread_v3": (6.0, -225.0),
    "simple_speaker_listener_v4": (2.0, 0.0),
    "simple_push_v3": (1.0, 0.0),
}

# Test-time means of the paper (Table III: clean and truncated normal noise; Table IV: the learned
# adversary chi*), paper scale, for side-by-side reports. CN, CC, KA = spread, speaker_listener, push.
PAPER_TEST_REWARDS = {
    "simple_spread_v3": {
        "MADDPG": -388.59,
        "M3DDPG": -390.94,
        "MAPPO": -381.70,
        "MADDPG w/ N": -487.67,
        "M3DDPG w/ N": -478.96,
        "MAPPO w/ N": -523.83,
        "RMARL w/ N": -437.42,
        "MADDPG w/ chi*": -537.56,
        "M3DDPG w/ chi*": -515.85,
        "MAPPO w/ chi*": -572.39,
        "RMARL w/ chi*": -395.3,
    },
    "simple_speaker_listener_v4": {
        "MADDPG": -45.79,
        "M3DDPG": -39.55,
        "MAPPO": -37.62,
        "MADDPG w/ N": -55.79,
        "M3DDPG w/ N": -54.40,
        "MAPPO w/ N": -86.51,
        "RMARL w/ N": -52.89,
        "MADDPG w/ chi*": -71.65,
        "M3DDPG w/ chi*": -70.68,
        "MAPPO w/ chi*": -109.26,
        "RMARL w/ chi*": -47.53,
    },
    "simple_push_v3": {
        "MADDPG": -8.8,
        "M3DDPG": -8.54,
        "MADDPG w/ N": -11.21,
        "M3DDPG w/ N": -11.28,
        "RMARL w/ N": -9.89,
        "MADDPG w/ chi*": -14.72,
        "M3DDPG w/ chi*": -13.51,
        "RMARL w/ chi*": -9.19,
    },
}


def has_paper_scale(env_id: str) -> bool:
    return env_id.removeprefix("mpe/") in _LINEAR_MAPS


def to_paper_scale(env_id: str, mpe2_team_reward: float | np.ndarray) -> float | np.ndarray:
    """Convert an mpe2 team-sum episode reward to the paper's scale (default env kwargs only).

    :raises ValueError: for a scenario without a known conversion.
    """
    env_id = env_id.removeprefix("mpe/")
    if env_id not in _LINEAR_MAPS:
        raise ValueError(f"No paper-scale conversion for {env_id!r}; known: {sorted(_LINEAR_MAPS)}")
    scale, offset = _LINEAR_MAPS[env_id]
    return scale * mpe2_team_reward + offset


# Table II: mean team reward of the last 1000 TRAINING episodes, paper scale.
PAPER_TRAIN_REWARDS = {
    "simple_spread_v3": {
        "RMARL": -401.7,
        "MADDPG w/ N": -506.48,
        "M3DDPG w/ N": -506.54,
        "MAPPO w/ N": -569.07,
        "MADDPG w/ chi*": -548.80,
        "M3DDPG w/ chi*": -547.99,
        "MAPPO w/ chi*": -585.83,
    },
    "simple_speaker_listener_v4": {
        "RMARL": -47.02,
        "MADDPG w/ N": -63.76,
        "M3DDPG w/ N": -61.71,
        "MAPPO w/ N": -94.28,
        "MADDPG w/ chi*": -77.01,
        "M3DDPG w/ chi*": -75.87,
        "MAPPO w/ chi*": -113.19,
    },
    "simple_push_v3": {
        "RMARL": -8.93,
        "MADDPG w/ N": -13.76,
        "M3DDPG w/ N": -13.45,
        "MADDPG w/ chi*": -16.30,
        "M3DDPG w/ chi*": -16.26,
    },
}

# Standard deviations over the 2000 test episodes x 10 runs of Tables III and IV, paper scale.
PAPER_TEST_STDS = {
    "simple_spread_v3": {
        "MADDPG": 60.72,
        "M3DDPG": 59.83,
        "MAPPO": 54.06,
        "MADDPG w/ N": 72.28,
        "M3DDPG w/ N": 70.27,
        "MAPPO w/ N": 78.45,
        "RMARL w/ N": 65.15,
        "MADDPG w/ chi*": 72.28,
        "M3DDPG w/ chi*": 74.58,
        "MAPPO w/ chi*": 79.34,
        "RMARL w/ chi*": 63.52,
    },
    "simple_speaker_listener_v4": {
        "MADDPG": 23.5,
        "M3DDPG": 20.53,
        "MAPPO": 18.94,
        "MADDPG w/ N": 26.78,
        "M3DDPG w/ N": 26.64,
        "MAPPO w/ N": 30.86,
        "RMARL w/ N": 25.09,
        "MADDPG w/ chi*": 42.50,
        "M3DDPG w/ chi*": 41.54,
        "MAPPO w/ chi*": 47.07,
        "RMARL w/ chi*": 27.64,
    },
    "simple_push_v3": {
        "MADDPG": 5.07,
        "M3DDPG": 5.04,
        "MADDPG w/ N": 6.82,
        "M3DDPG w/ N": 6.71,
        "RMARL w/ N": 5.92,
        "MADDPG w/ chi*": 5.44,
        "M3DDPG w/ chi*": 5.30,
        "RMARL w/ chi*": 5.10,
    },
}
