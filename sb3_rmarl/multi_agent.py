"""What every algorithm of this package shares on top of SB3: the team, its perturbations, its statistics.

:class:`MultiAgentMixin` is mixed in before SB3's ``OffPolicyAlgorithm`` / ``OnPolicyAlgorithm``:

- the agent layout read from the env (:meth:`_read_env`), an mpe2 id string accepted as the env;
- the training-time perturbation of the actors (the paper's "w/ N" and "w/ chi*" baselines);
- each agent's own episode return, logged next to SB3's team-sum ``rollout/ep_rew_mean``;
- checks every algorithm needs (observation shape against the layout, an env before ``learn``).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.logger import Logger

from sb3_rmarl.common.batched import activation_name
from sb3_rmarl.common.checkpointing import noise_to_json, require_json
from sb3_rmarl.common.layout import AgentLayout, get_agent_layout
from sb3_rmarl.perturbations import LearnedAdversary, Perturbation, VictimAttack, make_perturbation
from sb3_rmarl.wrappers import make_marl_env


def build_train_perturbation(spec: dict[str, Any] | Perturbation | None, layout: AgentLayout) -> Perturbation | None:
    """The actors' training perturbation: noise or a frozen learned adversary of this team."""
    if spec is None:
        return None
    perturbation = make_perturbation(spec, layout)
    if isinstance(perturbation, VictimAttack):
        raise ValueError(
            f"train_perturbation must be noise or a learned adversary, not a {perturbation.name} attack on a victim"
        )
    if perturbation.layout != layout:
        raise ValueError(f"train_perturbation is for the team {perturbation.layout.to_dict()}, not this env's")
    return perturbation


class MultiAgentMixin:
    """Team layout, training perturbation, per-agent episode statistics and checks (see module doc)."""

    layout: AgentLayout
    train_perturbation: Perturbation | None
    _init_kwargs: dict[str, Any]

    def _check_policy(self, policy: Any, policy_base: type) -> None:
        if isinstance(policy, str):
            if policy not in self.policy_aliases:
                raise ValueError(f"Unknown policy {policy!r}; valid policies: {sorted(self.policy_aliases)}")
        elif not (isinstance(policy, type) and issubclass(policy, policy_base)):
            raise ValueError(f"policy must be 'MlpPolicy' or a {policy_base.__name__} subclass, got {policy!r}")

    def _record_init_kwargs(self, policy: Any, arguments: dict[str, Any]) -> dict[str, Any]:
        """Keep the constructor arguments JSON-clean in ``self._init_kwargs``; return the policy kwargs.

        Checkpoints rebuild the model from these numbers, never from pickles, so a value JSON cannot
        hold fails now with a clear error, not at save time after training. Activation classes (as
        SB3 users pass ``nn.ReLU``) are stored by name.
        """
        policy_kwargs = dict(arguments.get("policy_kwargs") or {})
        if "activation_fn" in policy_kwargs:
            policy_kwargs["activation_fn"] = activation_name(policy_kwargs["activation_fn"])
        self._init_kwargs = {
            "policy": policy if isinstance(policy, str) else "MlpPolicy",
            **arguments,
            "train_perturbation": self._train_perturbation_config(arguments.get("train_perturbation")),
            "policy_kwargs": policy_kwargs,
        }
        for name, value in self._init_kwargs.items():
            if name == "action_noise":
                noise_to_json(value)  # stored through its own JSON form
            else:
                require_json(name, value)
        return policy_kwargs

    def _read_env(self, env: Any, seed: int | None, train_perturbation: dict[str, Any] | Perturbation | None) -> Any:
        """Build the env from an mpe2 id if needed, read its layout and the training perturbation.

        Runs before SB3's own checks, which are bare asserts: a plain gym env gets a clear ValueError.
        """

        if isinstance(env, str):
            env = make_marl_env(env, seed=seed)
        self.train_perturbation = None
        if env is not None:
            self.layout = get_agent_layout(env)
            self.train_perturbation = build_train_perturbation(train_perturbation, self.layout)
        return env

    def _train_perturbation_config(self, spec: dict[str, Any] | Perturbation | None) -> Any:
        """What checkpoints store: the built perturbation's config (a chi*'s weights go with the model)."""
        return self.train_perturbation.to_config() if self.train_perturbation is not None else spec

    def _setup_team(self) -> None:
        """Start of ``_setup_model``: rebuild a loaded perturbation, check shapes, reset statistics."""
        if self.train_perturbation is None and self._init_kwargs.get("train_perturbation") is not None:
            # loading: rebuilt from its config; a learned adversary's weights come from the checkpoint
            self.train_perturbation = build_train_perturbation(self._init_kwargs["train_perturbation"], self.layout)
        expected_shape = (self.layout.n_agents, self.layout.max_obs_dim)
        if self.observation_space.shape != expected_shape:
            raise ValueError(
                f"observation space shape {self.observation_space.shape} does not match the agent layout "
                f"{expected_shape}"
            )
        if not hasattr(self, "_logger"):
            # train() may be called before learn() (e.g. right after load): log nowhere until learn sets it
            self._logger = Logger(folder=None, output_formats=[])
        self._agent_returns = np.zeros((self.n_envs, self.layout.n_agents), dtype=np.float64)
        self.ep_agent_info_buffer: deque[np.ndarray] = deque(maxlen=self._stats_window_size)
        self._stop_requested = False  # see request_stop
        self._stopped_mid_step = False  # learn was stopped by a callback's _on_step returning False
        self._clean_boundary = True  # between two steps: a run state taken now resumes exactly

    def _perturbation_save_params(self) -> list[str]:
        """A frozen chi* used for training travels inside the model's checkpoint."""
        return ["train_perturbation.network"] if isinstance(self.train_perturbation, LearnedAdversary) else []

    # ----- stopping between two steps ---------------------------------------------------------------
    def request_stop(self) -> None:
        """Make ``learn`` return at the next collection boundary, where a run state resumes exactly.

        The boundary is the start of the next collection (every ``train_freq`` steps for off-policy
        algorithms, every rollout for MAPPO): the previous steps are stored and their update done. Safe
        to call from a callback or a signal handler. A callback's ``_on_step`` returning ``False``
        stops SB3 in the middle of a step instead (its transition is dropped), which cannot be resumed.
        A request made outside ``learn`` stops the next ``learn`` at its first boundary.
        """
        self._stop_requested = True

    def _stop_at_boundary(self) -> bool:
        """Start of a collection: the state is clean here; consume a pending stop request."""
        self._clean_boundary = True
        stop, self._stop_requested = self._stop_requested, False
        return stop

    def learn(self, *args: Any, **kwargs: Any) -> Any:
        self._stopped_mid_step = False
        try:
            result = super().learn(*args, **kwargs)
        except BaseException:
            self._clean_boundary = False  # left in the middle of a step or an update
            raise
        # finished or stopped by request_stop: after an update or before a collection, both clean
        self._clean_boundary = not self._stopped_mid_step
        return result

    def _setup_learn(self, *args: Any, **kwargs: Any) -> Any:
        if self.env is None:
            raise ValueError("this model has no environment: pass env= when loading it to continue training")
        return super()._setup_learn(*args, **kwargs)

    def _check_finite(self, what: str, per_agent: Any) -> None:
        """Stop before an optimiser step that would write NaN/inf into the weights (and checkpoints).

        :param what: e.g. ``"critic loss"``; named in the error with the agents and the update number.
        """
        bad = ~th.isfinite(per_agent.detach())
        if bool(bad.any()):
            names = [self.layout.names[index] for index in bad.nonzero().flatten().tolist()]
            raise ValueError(
                f"{what} is not finite for agents {names} at update {self._n_updates}: training stopped "
                "before the weights changed (check rewards, observations and learning rates)"
            )

    def _record_per_agent(self, prefix: str, values: dict[str, Any]) -> None:
        """Log ``<prefix>/<key>/<agent name>`` for every key's per-agent values (in agent order)."""
        for key, per_agent in values.items():
            for name, value in zip(self.layout.names, per_agent):
                self.logger.record(f"{prefix}/{key}/{name}", float(value))

    # ----- each agent's own return ---------------------------------------------------------------
    def _update_info_buffer(self, infos: list[dict[str, Any]], dones: np.ndarray | None = None) -> None:
        super()._update_info_buffer(infos, dones)
        if self._agent_returns.shape[0] != len(infos):
            self._agent_returns = np.zeros((len(infos), self.layout.n_agents), dtype=np.float64)
        for env_index, info in enumerate(infos):
            if "agent_rewards" in info:
                self._agent_returns[env_index] += info["agent_rewards"]
            if dones is not None and dones[env_index]:
                self.ep_agent_info_buffer.append(self._agent_returns[env_index].copy())
                self._agent_returns[env_index] = 0.0

    def dump_logs(self, *args: Any) -> None:
        """SB3's rollout logs (``rollout/ep_rew_mean`` is the team sum) plus each agent's own return."""
        if len(self.ep_agent_info_buffer) > 0:
            self._record_per_agent(
                "rollout", {"agent_ep_rew_mean": np.mean(np.stack(self.ep_agent_info_buffer), axis=0)}
            )
        super().dump_logs(*args)
