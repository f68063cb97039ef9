"""mpe2's scenarios registered, each with what the library knows of it: teams, dynamic state (exact resume),
reward scale, batched env.

Every id the installed mpe2 ships (and the paper's names of renamed scenarios) is registered when
``sb3_rmarl.wrappers`` is imported.
"""

from __future__ import annotations

from typing import Any

from .batched_mpe import BATCHED_SCENARIOS, BatchedMPEVecEnv
from .mpe import MPE_ENV_IDS, scenario_registration
from .registry import register_alias, register_env


def _batched(env_id: str, n_envs: int, continuous_actions: bool, env_kwargs: dict[str, Any] | None, monitor: bool):
    return BatchedMPEVecEnv(env_id, n_envs, continuous_actions, env_kwargs, monitor)


def register_mpe2() -> None:
    for env_id in MPE_ENV_IDS:
        scenario = scenario_registration(env_id)
        register_env(
            env_id,
            scenario.factory,
            teams=scenario.teams,
            env_state=scenario.env_state,
            reward_scale=scenario.reward_scale,
            action_modes=scenario.action_modes,
            batched=_batched if env_id in BATCHED_SCENARIOS else None,
            observation_fields=scenario.observation_fields,
            one_hot_fields=scenario.one_hot_fields,
        )
        register_alias(f"mpe/{env_id}", env_id)  # mpe2's own name


register_mpe2()
