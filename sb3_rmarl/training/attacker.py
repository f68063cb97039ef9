"""An ATLA-style learned attacker: a perturbation policy trained by RL against a FROZEN victim.

The attacker's world is the victim's: it observes the true observations, chooses a perturbation
direction in ``[-1, 1]`` per observation entry, the victim acts (frozen) on ``o + d * direction``, and
each attacker is rewarded with minus its agent's reward. Any model with ``predict`` can be the victim. The
victim acts as it will be tested: the mode of its action distribution (``deterministic=True``, the default)
or samples of it (``deterministic=False``, e.g. the Gumbel-Softmax samples of the MADDPG and RMARL authors'
test protocol), so an attacker fitted to one test mode is not merely transferred to the other. The
attacker is trained with this package's MADDPG (deterministic head, Gaussian exploration): its actor is
exactly a ``tanh`` perturbation network, so the result is a :class:`~sb3_rmarl.perturbations.LearnedAdversary`
usable everywhere a perturbation is.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from sb3_rmarl.common.layout import AgentLayout, get_agent_layout
from sb3_rmarl.common.validation import check_bool, check_integer
from sb3_rmarl.maddpg import MADDPG
from sb3_rmarl.perturbations.learned import LearnedAdversary, make_adversary_network
from sb3_rmarl.wrappers import make_marl_env

# Attackers train on short budgets: warm up less and update more often than the paper's agents (one
# gradient step per UPDATE_EVERY transitions, whatever the number of envs collecting them).
ATTACKER_DEFAULTS = {"learning_starts": 2_000, "batch_size": 256}
UPDATE_EVERY = 10


class AttackerEnv(VecEnvWrapper):
    """The victim's envs seen by its attackers (one attacker per agent), as a VecEnv.

    Each attacker observes its agent's true observation and chooses a perturbation direction in ``[-1, 1]``
    per observation entry; the frozen victim acts on ``o + d * direction`` in every env at once (one
    ``predict`` for all envs) and each attacker is rewarded with minus its agent's reward
    (``info["agent_rewards"]`` negated, the victim's team reward kept as ``info["victim_reward"]``, Monitor's
    episode return negated).

    :param venv: the victim's VecEnv (:func:`~sb3_rmarl.wrappers.make_marl_env`: any number of envs, batched
        or not).
    :param victim: the frozen model (``predict(obs, deterministic=...)``).
    :param radius: the ball radius ``d``.
    :param agents: attacked agents (default: all); the others observe the truth.
    :param deterministic: the victim acts by the mode of its action distribution; ``False``: it samples.
    """

    def __init__(
        self,
        venv: VecEnv,
        victim: Any,
        radius: float,
        agents: list[str] | None = None,
        deterministic: bool = True,
    ):
        victim_layout = get_agent_layout(venv)
        shape = (victim_layout.n_agents, victim_layout.max_obs_dim)
        super().__init__(venv, action_space=spaces.Box(-1.0, 1.0, shape=shape, dtype=np.float32))
        self.victim, self.radius = victim, float(radius)
        self.deterministic = check_bool("deterministic", deterministic)
        mask = victim_layout.obs_mask()
        if agents is not None:
            unknown = sorted(set(agents) - set(victim_layout.names))
            if unknown:
                raise ValueError(f"agents {unknown} are not agents of the env (its agents: {victim_layout.names})")
            mask = mask * np.array([name in agents for name in victim_layout.names], dtype=np.float32)[:, None]
        self.mask = mask
        self.agent_layout = AgentLayout(
            names=[f"attacker_{name}" for name in victim_layout.names],
            obs_dims=victim_layout.obs_dims,
            act_dims=victim_layout.obs_dims,
            continuous_actions=True,
        )
        self._obs: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        self._obs = self.venv.reset()
        return self._obs

    def step_async(self, actions: np.ndarray) -> None:
        if self._obs is None:
            raise RuntimeError("step() called before reset(); call reset() first")
        direction = np.clip(np.asarray(actions, dtype=np.float32), -1.0, 1.0)
        perturbed = self._obs + self.radius * direction * self.mask
        victim_actions, _ = self.victim.predict(perturbed, deterministic=self.deterministic)
        self.venv.step_async(victim_actions)

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        self._obs = obs
        attacker_infos = []
        for reward, info in zip(rewards, infos):
            info = dict(info, victim_reward=float(reward))
            if "agent_rewards" in info:
                info["agent_rewards"] = -np.asarray(info["agent_rewards"], dtype=np.float32)
            if "episode" in info:
                info["episode"] = dict(info["episode"], r=-info["episode"]["r"])
            attacker_infos.append(info)
        return obs, -np.asarray(rewards, dtype=np.float32), dones, attacker_infos

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        if attr_name == "agent_layout":  # the attackers' layout, not the victim's
            return [self.agent_layout] * len(self._get_indices(indices))
        return self.venv.get_attr(attr_name, indices)


def train_learned_attacker(
    victim: Any,
    env: str | Callable[..., Any],
    radius: float = 1.0,
    total_timesteps: int = 50_000,
    agents: list[str] | None = None,
    seed: int | None = 0,
    env_kwargs: dict[str, Any] | None = None,
    exploration_std: float = 0.2,
    deterministic: bool = True,
    n_envs: int = 1,
    batched: bool = False,
    **maddpg_kwargs: Any,
) -> LearnedAdversary:
    """Train attackers against the frozen ``victim`` on ``env``; return them as a perturbation.

    :param victim: any model with ``predict`` (its action space decides the env's action mode).
    :param env: the env the victim plays: a registered id, a ``module:attr`` path or a factory
        (:func:`~sb3_rmarl.wrappers.make_marl_env`'s ``env``).
    :param radius: the ball radius ``d``.
    :param total_timesteps: attacker training steps (transitions, over all envs).
    :param agents: attacked agents (default: all).
    :param exploration_std: std of the Gaussian exploration noise, in units of the radius.
    :param deterministic: the victim acts by the mode of its action distribution (SB3's
        ``deterministic=True``); ``False``: it samples its actions, as in tests with sampled actions.
    :param n_envs: envs collecting transitions side by side (env ``k`` seeded ``seed + k``). The attackers
        take one gradient step per :data:`UPDATE_EVERY` transitions whatever ``n_envs`` is (``train_freq`` and
        ``gradient_steps`` follow it unless given), so more envs change the order of the data, not the
        amount of learning per transition.
    :param batched: collect in the env's batched VecEnv (:func:`~sb3_rmarl.wrappers.make_marl_env`).
    :param maddpg_kwargs: arguments of the attackers' MADDPG (Table I values, except
        :data:`ATTACKER_DEFAULTS`: warm-up 2000 steps, batch 256, an update every 10 transitions).
    """
    check_integer("n_envs", n_envs, 1)
    continuous = isinstance(victim.action_space, spaces.Box)
    venv = make_marl_env(
        env, n_envs=n_envs, seed=seed, continuous_actions=continuous, env_kwargs=env_kwargs, batched=batched
    )
    attacker_env = AttackerEnv(venv, victim, radius, agents, deterministic)
    shape = attacker_env.action_space.shape
    net_arch = list(maddpg_kwargs.pop("policy_kwargs", {}).get("net_arch", [64, 64]))
    # one gradient step per UPDATE_EVERY transitions: n_envs transitions per env step
    schedule = {"train_freq": max(1, UPDATE_EVERY // n_envs), "gradient_steps": max(1, n_envs // UPDATE_EVERY)}
    attacker = MADDPG(
        "MlpPolicy",
        attacker_env,
        seed=seed,
        action_noise=NormalActionNoise(np.zeros(shape), exploration_std * np.ones(shape)),
        policy_kwargs={"action_head": "deterministic", "net_arch": net_arch},
        **{**ATTACKER_DEFAULTS, **schedule, **maddpg_kwargs},
    )
    attacker.learn(total_timesteps)
    layout = get_agent_layout(venv)
    network = make_adversary_network(layout, net_arch, "relu")
    # the deterministic head with bounds [-1, 1] is tanh(actor output): the actor IS a tanh perturbation net
    network.net.load_state_dict(attacker.actor.net.state_dict())
    return LearnedAdversary(layout, network, radius, net_arch, "relu", agents)
