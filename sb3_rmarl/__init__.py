"""sb3-rmarl: robust multi-agent reinforcement learning under adversarial state perturbations.

Algorithms follow Stable-Baselines3's API (``model.learn()``, callbacks, ``save`` / ``load``) on a
joint multi-agent env built by :func:`sb3_rmarl.wrappers.make_marl_env`.
"""

from sb3_rmarl.algorithms import ALGORITHMS
from sb3_rmarl.common.layout import AgentLayout
from sb3_rmarl.m3ddpg import M3DDPG
from sb3_rmarl.maddpg import MADDPG, MADDPGPolicy
from sb3_rmarl.mappo import MAPPO, MAPPOPolicy
from sb3_rmarl.perturbations import LearnedAdversary, Perturbation, TruncatedNormal, UniformBall, make_perturbation
from sb3_rmarl.rmarl import RMARL, RMARLPolicy, load_adversary

__version__ = "0.1.0"

__all__ = [
    "ALGORITHMS",
    "M3DDPG",
    "MADDPG",
    "MAPPO",
    "RMARL",
    "AgentLayout",
    "LearnedAdversary",
    "MADDPGPolicy",
    "MAPPOPolicy",
    "Perturbation",
    "RMARLPolicy",
    "TruncatedNormal",
    "UniformBall",
    "__version__",
    "load_adversary",
    "make_perturbation",
]
