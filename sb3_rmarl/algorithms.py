"""Every algorithm of the package, in one place: the zoo and run states find an algorithm here by name."""

from sb3_rmarl.m3ddpg import M3DDPG
from sb3_rmarl.maddpg import MADDPG
from sb3_rmarl.mappo import MAPPO
from sb3_rmarl.rmarl import RMARL

ALGORITHMS = (MADDPG, M3DDPG, RMARL, MAPPO)
