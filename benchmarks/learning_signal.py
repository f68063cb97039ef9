"""Learning evidence on PettingZoo SISL and VMAS: does each algorithm train to a learning signal? Written as JSON.

One run per (algorithm, env) configuration below, on one core:

    .venv/bin/python benchmarks/learning_signal.py                         # every configuration of this install
    .venv/bin/python benchmarks/learning_signal.py --runs maddpg_multiwalker rmarl_navigation
    .venv/bin/python benchmarks/learning_signal.py --runs mappo_multiwalker --timesteps 20000 --tag _short

Waterworld exists only on PettingZoo 1.25 (``make test-waterworld`` builds that venv): its runs go in
``.venv-waterworld/bin/python benchmarks/learning_signal.py --runs mappo_waterworld ...``; without ``--runs`` the
configurations whose env this install registers run.

Each run plays its ``eval_episodes`` (20 unless it says; ``--eval-episodes`` overrides every run's) seeded
evaluation episodes (the same episodes for every policy) with a random
policy (uniform actions), the untrained model's deterministic policy and, after ``timesteps`` training steps,
the trained deterministic policy. A learning signal: the trained mean team return above the better of the two
baselines by more than three times the sum of their 95% confidence half-widths (the bar of the slow learning
tests), and above it by more than the larger standard deviation of their episode returns. Results go to
``benchmarks/results/learning_signal/<run><tag>.json``: the configuration, the three evaluations (mean, std,
ci95, every episode's return), the margin, both verdicts, the training time (evaluations excluded) and a
learning curve (5 evaluation episodes every ``--curve-every`` steps, on other seeds than the final evaluation's);
``summary.md`` there tabulates them all.

A run whose configuration sets ``"keep": "best"`` keeps the policy of its best learning-curve point, as SB3's
``EvalCallback(best_model_save_path=...)`` and rl-baselines3-zoo's ``best_model`` do (the curve's episodes choose
it, the final evaluation's unseen episodes score it); its JSON also holds the last policy's evaluation
(``trained_last``), so what the choice adds is on record.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise

from sb3_rmarl import MADDPG, MAPPO, RMARL
from sb3_rmarl.common.evaluation import TeamEvaluation, evaluate_team
from sb3_rmarl.wrappers import make_marl_env, registered_env_ids

RESULTS = Path(__file__).resolve().parent / "results" / "learning_signal"
MULTIWALKER = "sisl/multiwalker_v10"
WATERWORLD = "sisl/waterworld_v4"  # PettingZoo 1.25 only
NAVIGATION = "vmas/navigation"
OFF_POLICY = {"learning_rate": 1e-3, "batch_size": 256, "train_freq": 1, "gradient_steps": 1, "gamma": 0.99}
# balancing the package: a slower actor and critic than on navigation
WALKER_OFF_POLICY = {
    **OFF_POLICY,
    "learning_rate": 5e-4,
    "tau": 0.005,
    "learning_starts": 1_000,
    "buffer_size": 100_000,
}
# where training rises and falls (off-policy walkers stand up and fall again, MAPPO's waterworld pursuers gain and
# lose their catch rate): keep the best curve point, as rl-baselines3-zoo keeps best_model
BEST_POINT = {"keep": "best", "curve_every": 5_000, "curve_episodes": 10}
NAVIGATION_RUN = {
    "env": NAVIGATION,
    "env_kwargs": {"n_agents": 2, "max_steps": 50},
    "n_envs": 10,
    "eval_envs": 10,
    "eval_episodes": 100,  # its returns vary with the start positions: more episodes for a tight interval
}

# waterworld's off-policy runs: one env; at the walkers' settings the actors thrust hard from the start and pay
# more in thrust penalties than the food they catch brings, so a stronger penalty on the actors' raw outputs, a
# shorter horizon and larger batches
WATERWORLD_OFF_POLICY_RUN = {
    "env": WATERWORLD,
    "env_kwargs": {},
    "n_envs": 1,
    "timesteps": 60_000,
    "noise_std": 0.1,
    **BEST_POINT,
    "curve_every": 10_000,
}
WATERWORLD_OFF_POLICY = {**WALKER_OFF_POLICY, "gamma": 0.95, "batch_size": 512, "actor_regularization": 0.1}
CONFIGS: dict[str, dict[str, Any]] = {
    "maddpg_multiwalker": {
        "algo": "maddpg",
        "env": MULTIWALKER,
        "env_kwargs": {},
        "n_envs": 1,
        "timesteps": 160_000,
        "noise_std": 0.1,
        **BEST_POINT,
        # its episodes end either way (the package carried or dropped): too bimodal for 20 to bound the mean
        "eval_episodes": 100,
        "kwargs": {**WALKER_OFF_POLICY},
    },
    "rmarl_multiwalker": {
        "algo": "rmarl",
        "env": MULTIWALKER,
        "env_kwargs": {},
        "n_envs": 1,
        "timesteps": 60_000,
        "noise_std": 0.1,
        **BEST_POINT,
        "kwargs": {
            **WALKER_OFF_POLICY,
            "gda_steps": 2,
            "perturbation_radius": 0.05,
        },
    },
    "mappo_multiwalker": {
        "algo": "mappo",
        "env": MULTIWALKER,
        "env_kwargs": {},
        "n_envs": 8,
        "timesteps": 100_000,
        "kwargs": {"n_steps": 256, "batch_size": 512, "n_epochs": 5, "learning_rate": 3e-4, "gamma": 0.99},
    },
    "maddpg_navigation": {
        "algo": "maddpg",
        **NAVIGATION_RUN,
        "timesteps": 40_000,
        "noise_std": 0.3,
        "kwargs": {**OFF_POLICY, "learning_starts": 1_000},
    },
    "rmarl_navigation": {
        "algo": "rmarl",
        **NAVIGATION_RUN,
        "timesteps": 40_000,
        "noise_std": 0.3,
        "kwargs": {**OFF_POLICY, "learning_starts": 1_000, "gda_steps": 5, "perturbation_radius": 0.1},
    },
    "mappo_navigation": {
        "algo": "mappo",
        **NAVIGATION_RUN,
        "timesteps": 60_000,
        "kwargs": {"n_steps": 50, "batch_size": 250, "n_epochs": 10, "learning_rate": 1e-3},
    },
    "mappo_waterworld": {
        "algo": "mappo",
        "env": WATERWORLD,
        "env_kwargs": {},
        "n_envs": 8,
        "timesteps": 200_000,
        **BEST_POINT,
        "curve_every": 10_000,
        "kwargs": {"n_steps": 250, "batch_size": 500, "n_epochs": 10, "learning_rate": 3e-4, "gamma": 0.99},
    },
    "maddpg_waterworld": {"algo": "maddpg", **WATERWORLD_OFF_POLICY_RUN, "kwargs": {**WATERWORLD_OFF_POLICY}},
    "rmarl_waterworld": {
        "algo": "rmarl",
        **WATERWORLD_OFF_POLICY_RUN,
        # one descent-ascent step per update, so its actors take MADDPG's steps (at 2 they peaked early, below
        # the signal bar, and fell back: the envs guide)
        "kwargs": {**WATERWORLD_OFF_POLICY, "gda_steps": 1, "perturbation_radius": 0.05},
    },
}
ALGORITHMS = {"maddpg": MADDPG, "rmarl": RMARL, "mappo": MAPPO}


def build_model(config: dict[str, Any], seed: int) -> Any:
    """The configuration's untrained model on its training env (env ``k`` seeded ``seed + k``)."""
    env = make_marl_env(config["env"], n_envs=config["n_envs"], seed=seed, env_kwargs=config["env_kwargs"])
    kwargs = dict(config["kwargs"])
    if "noise_std" in config:
        shape = env.action_space.shape  # the joint action [n_agents, max_act_dim], as the zoo sizes it
        kwargs["action_noise"] = NormalActionNoise(np.zeros(shape), config["noise_std"] * np.ones(shape))
    return ALGORITHMS[config["algo"]]("MlpPolicy", env, seed=seed, **kwargs)


def evaluate(model: Any, config: dict[str, Any], episodes: int, seed: int) -> TeamEvaluation:
    """``episodes`` seeded episodes of the deterministic policy (``model=None``: uniform random actions), on
    ``eval_envs`` envs side by side (VMAS steps them as one batch)."""
    env = make_marl_env(config["env"], n_envs=config.get("eval_envs", 1), seed=seed, env_kwargs=config["env_kwargs"])
    return evaluate_team(model, env, episodes, deterministic=True, seed=seed)


def summary(evaluation: TeamEvaluation) -> dict[str, Any]:
    return {
        "mean": evaluation.mean,
        "std": evaluation.std,
        "ci95": evaluation.ci95(),
        "returns": np.round(evaluation.team_rewards, 4).tolist(),
    }


def verdict(trained: TeamEvaluation, random_policy: TeamEvaluation, untrained: TeamEvaluation) -> dict[str, Any]:
    """The margin over the better baseline and the two verdicts of the module doc."""
    baseline = max((random_policy, untrained), key=lambda evaluation: evaluation.mean)
    margin = trained.mean - baseline.mean
    return {
        "baseline": "random" if baseline is random_policy else "untrained",
        "margin": margin,
        "signal_beyond_ci": bool(margin > 3 * (trained.ci95() + baseline.ci95())),
        "signal_beyond_std": bool(margin > max(trained.std, baseline.std)),
    }


class LearningCurve(BaseCallback):
    """A few evaluation episodes of the deterministic policy every ``every`` training steps (not timed); the
    policy's parameters at the best point so far in ``best_state``."""

    def __init__(self, config: dict[str, Any], every: int, episodes: int, seed: int) -> None:
        super().__init__()
        self.config, self.every, self.episodes, self.seed = config, every, episodes, seed
        self.next, self.points, self.eval_seconds = every, [], 0.0
        self.best_mean, self.best_timesteps, self.best_state = -np.inf, 0, None

    def _on_step(self) -> bool:
        if self.every > 0 and self.num_timesteps >= self.next:
            self.next += self.every
            start = time.perf_counter()
            evaluation = evaluate(self.model, self.config, self.episodes, self.seed)
            self.eval_seconds += time.perf_counter() - start
            self.points.append({"timesteps": self.num_timesteps, "mean": evaluation.mean, "std": evaluation.std})
            if evaluation.mean > self.best_mean:
                self.best_mean, self.best_timesteps = evaluation.mean, self.num_timesteps
                self.best_state = copy.deepcopy(self.model.policy.state_dict())
            print(f"  {self.num_timesteps} steps: {evaluation.mean:.1f} (std {evaluation.std:.1f})", flush=True)
        return True


def run(name: str, config: dict[str, Any], seed: int, episodes: int, curve_every: int) -> dict[str, Any]:
    eval_seed = 10_000 + seed
    model = build_model(config, seed)
    episodes = config.get("eval_episodes", episodes)
    random_policy = evaluate(None, config, episodes, eval_seed)
    untrained = evaluate(model, config, episodes, eval_seed)
    # the curve's episodes are not the final evaluation's: a policy it chooses is scored on unseen episodes
    curve_episodes = config.get("curve_episodes", max(5, config.get("eval_envs", 1)))
    curve_every = config.get("curve_every", curve_every)
    curve = LearningCurve(config, curve_every, curve_episodes, eval_seed + 100_000)
    start = time.perf_counter()
    model.learn(config["timesteps"], callback=curve)
    seconds = time.perf_counter() - start - curve.eval_seconds
    trained = last = evaluate(model, config, episodes, eval_seed)
    keep_best = config.get("keep") == "best" and curve.best_state is not None
    if keep_best:
        model.policy.load_state_dict(curve.best_state)
        trained = evaluate(model, config, episodes, eval_seed)
    result = {
        "run": name,
        "seed": seed,
        "config": config,
        "train_seconds": seconds,
        "curve": curve.points,
        "random": summary(random_policy),
        "untrained": summary(untrained),
        "trained": summary(trained),
        "kept": f"best curve point ({curve.best_timesteps} steps)" if keep_best else "last",
        **({"trained_last": summary(last)} if keep_best else {}),
        **verdict(trained, random_policy, untrained),
    }
    print(
        f"{name}: random {random_policy.mean:.1f} +- {random_policy.ci95():.1f} (std {random_policy.std:.1f}), "
        f"untrained {untrained.mean:.1f} +- {untrained.ci95():.1f}, trained {trained.mean:.1f} +- "
        f"{trained.ci95():.1f} (std {trained.std:.1f}) after {config['timesteps']} steps in {seconds:.0f} s: "
        f"signal beyond CI {result['signal_beyond_ci']}, beyond std {result['signal_beyond_std']}",
        flush=True,
    )
    return result


def kept_last(result: dict[str, Any]) -> str:
    last = result.get("trained_last")
    return "" if last is None else f" (last: {last['mean']:.1f} ({last['ci95']:.1f}))"


def table(folder: Path) -> str:
    """The markdown table of every result in ``folder`` (``summary.md``, rewritten after each run)."""
    lines = [
        "# Learning signal on SISL and VMAS",
        "",
        "Written by `benchmarks/learning_signal.py` from the JSON results beside it: mean team return (95% CI) of",
        "the deterministic policy on the same seeded evaluation episodes; a signal is the margin over the better",
        "baseline beyond 3x the summed CIs, and beyond the larger std of the episode returns.",
        "",
        "| run | env | steps | train s | random | untrained | trained | policy kept | margin | signal (CI / std) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for path in sorted(folder.glob("*.json")):
        result = json.loads(path.read_text())

        def cell(name: str, result: dict[str, Any] = result) -> str:
            return f"{result[name]['mean']:.1f} ({result[name]['ci95']:.1f})"

        verdicts = " / ".join("yes" if result[key] else "no" for key in ("signal_beyond_ci", "signal_beyond_std"))
        lines.append(
            f"| {path.stem} | `{result['config']['env']}` | {result['config']['timesteps']} | "
            f"{result['train_seconds']:.0f} | {cell('random')} | {cell('untrained')} | {cell('trained')} | "
            f"{result.get('kept', 'last')}{kept_last(result)} | "
            f"{result['margin']:.1f} | {verdicts} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    installed = [name for name in sorted(CONFIGS) if CONFIGS[name]["env"] in registered_env_ids()]
    parser.add_argument("--runs", nargs="+", choices=sorted(CONFIGS), default=installed)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--eval-episodes",
        type=int,
        default=None,
        help="override every run's evaluation episodes (default: its own, else 20)",
    )
    parser.add_argument("--timesteps", type=int, default=0, help="override every run's training steps")
    parser.add_argument("--tag", default="", help="suffix of the result file names")
    parser.add_argument("--curve-every", type=int, default=10_000, help="steps between learning-curve points")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 leaves the other core alone)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="folder of the JSON results")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.runs:
        config = dict(CONFIGS[name])
        if args.timesteps > 0:
            config["timesteps"] = args.timesteps
        if args.eval_episodes is not None:
            config["eval_episodes"] = args.eval_episodes
        result = run(name, config, args.seed, 20, args.curve_every)
        path = args.out / f"{name}{args.tag}.json"
        path.write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {path}", flush=True)
    (args.out / "summary.md").write_text(table(args.out))


if __name__ == "__main__":
    main()
