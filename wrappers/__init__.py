"""Multi-agent envs packed for SB3: a whole PettingZoo team as one Gymnasium env, VecEnv builders, a batched mpe2
and a subprocess VecEnv with several envs per process."""

from sb3_rmarl.common.layout import get_agent_layout

from .batched_mpe import BATCHED_SCENARIOS, BatchedMPEVecEnv
from .factory import make_marl_env
from .grouped_subproc import GroupedSubprocVecEnv
from .joint_env import MultiAgentJointEnv
from .mpe import COMPETITIVE_SCENARIOS, MPE_ENV_IDS, make_joint_env, valid_env_kwargs
from .perturbation import PerturbedObservation

__all__ = [
    "BATCHED_SCENARIOS",
    "COMPETITIVE_SCENARIOS",
    "BatchedMPEVecEnv",
    "GroupedSubprocVecEnv",
    "MPE_ENV_IDS",
    "MultiAgentJointEnv",
    "PerturbedObservation",
    "get_agent_layout",
    "make_joint_env",
    "make_marl_env",
    "valid_env_kwargs",
]
