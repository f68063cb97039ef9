"""RMARL: robust MARL under adversarial state perturbations (Algorithm 1), with its training components."""

from sb3_rmarl.rmarl.components import (
    ROBUST_OPTIONS,
    AdversaryPopulation,
    CleanCriticData,
    CriticWorstCase,
    OwnAdversary,
    PerturbationSampling,
    PerturbedCriticData,
    Smoothness,
    make_component,
)
from sb3_rmarl.rmarl.policies import RMARLPolicy
from sb3_rmarl.rmarl.recommended import recommended_options
from sb3_rmarl.rmarl.rmarl import GDA_MODES, RMARL, load_adversary

__all__ = [
    "GDA_MODES",
    "RMARL",
    "ROBUST_OPTIONS",
    "AdversaryPopulation",
    "CleanCriticData",
    "CriticWorstCase",
    "OwnAdversary",
    "PerturbationSampling",
    "PerturbedCriticData",
    "RMARLPolicy",
    "Smoothness",
    "load_adversary",
    "make_component",
    "recommended_options",
]
