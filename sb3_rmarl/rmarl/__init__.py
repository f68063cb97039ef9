"""RMARL: robust MARL under adversarial state perturbations (Algorithm 1)."""

from sb3_rmarl.rmarl.policies import RMARLPolicy
from sb3_rmarl.rmarl.remedies import RECOMMENDED_OPTIONS
from sb3_rmarl.rmarl.rmarl import GDA_MODES, RMARL, load_adversary

__all__ = ["GDA_MODES", "RECOMMENDED_OPTIONS", "RMARL", "RMARLPolicy", "load_adversary"]
