"""What each trained speaker says: for every agent that observes nothing but a code (simple_speaker_listener's
speaker sees only the goal's colour), its deterministic action for each value the code takes in the env, and
whether its actor's output depends on its observation at all.

    .venv/bin/python scripts/speaker_words.py [results/robustness/frontier_simple_speaker_listener]

A listener can only use a message that changes with the goal. A speaker whose every hidden unit of some layer
gives the same output for every goal (ReLU units that never fire, "dead") says one word for all of them, and no
gradient can revive it: its actor's output is its last bias. Per run of the grid (``runs/<env>/<run>/model.zip``
with its ``train.json``): the word (argmax of the action) per goal, the number of distinct words, and per hidden
layer the units whose output varies over the goals. Writes ``speaker_words.json`` beside the grid's
``matrix.json``; ``scripts/results_pages.py`` renders it (``docs/results/speaker_words_<grid>.md``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch as th

from sb3_rmarl.common.one_hot import decoded
from sb3_rmarl.wrappers import get_agent_layout, get_registration, make_marl_env
from sb3_rmarl.zoo.config import algorithm_class

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_GRID = ROOT / "results" / "robustness" / "frontier_simple_speaker_listener"
RESETS = 200  # enough resets for every value of a three-valued code to appear


def code_observers(env_id: str, layout) -> list[int]:
    """The agents whose whole observation is one code of the env's registration."""
    codes = get_registration(env_id).one_hot_inputs()
    return [
        index
        for index, name in enumerate(layout.names)
        if any(sorted(code) == list(range(layout.obs_dims[index])) for code in codes.get(name, []))
    ]


def code_values(env_id: str, agent: int, obs_dim: int) -> np.ndarray:
    """``[k, obs_dim]``: the distinct observations of ``agent`` over the env's first resets, in sorted order."""
    env = make_marl_env(env_id, seed=0)
    rows = set()
    for seed in range(RESETS):
        env.seed(seed)
        rows.add(tuple(np.round(env.reset()[0, agent, :obs_dim].astype(np.float64), 6)))
    env.close()
    return np.array(sorted(rows))


def hidden_outputs(actor: th.nn.Module, obs: th.Tensor) -> list[th.Tensor]:
    """Each hidden layer's output (after its activation) of a :class:`~sb3_rmarl.common.batched.BatchedMLP`
    on ``obs`` ``[n_agents, batch, obs_dim]``: ``[n_agents, batch, units]`` per layer."""
    outputs, x = [], obs
    for layer in list(actor.net)[:-1]:
        x = layer(x)
        if not hasattr(layer, "weight"):  # an activation: the end of a hidden layer
            outputs.append(x)
    return outputs


def speaker_words(run: Path, agent: int, values: np.ndarray) -> dict:
    job = json.loads((run / "train.json").read_text())["job"]
    model = algorithm_class(job["victim"].split(":")[0]).load(run / "model.zip", device="cpu")
    layout = model.policy.layout
    obs = th.zeros(len(values), layout.n_agents, layout.max_obs_dim)
    obs[:, agent, : values.shape[1]] = th.as_tensor(values, dtype=th.float32)
    with th.no_grad():
        actions = model.policy.actor_output(obs)[:, agent, : layout.act_dims[agent]]
        # what the actor's layers see: the observation with its codes decoded where the actor decodes them
        hidden = hidden_outputs(model.policy.actor, decoded(obs, model.policy.one_hot_groups).transpose(0, 1))
    varying = [int((layer[agent].std(dim=0) > 0).sum()) for layer in hidden]
    words = [int(word) for word in actions.argmax(dim=-1)]
    return {
        "victim": job["victim"],
        "seed": job["seed"],
        "radius": job["radius"],
        "words": words,
        "distinct_words": len(set(words)),
        "varying_units": varying,
        "hidden_units": [int(layer.shape[-1]) for layer in hidden],
        "output_depends_on_goal": bool((actions.max(dim=0).values - actions.min(dim=0).values).abs().max() > 0),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("grid", nargs="?", default=str(DEFAULT_GRID), help="a robustness grid folder")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    grid = Path(args.grid)
    envs = sorted(path for path in (grid / "runs").iterdir() if path.is_dir())
    result: dict = {}
    for env_dir in envs:
        env_id = env_dir.name
        layout = get_agent_layout(make_marl_env(env_id, seed=0))
        agents = code_observers(env_id, layout)
        if not agents:
            raise ValueError(f"{env_id}: no agent observes only a code (the registration's one_hot_fields)")
        for agent in agents:
            values = code_values(env_id, agent, layout.obs_dims[agent])
            runs = {}
            for run in sorted(env_dir.iterdir()):
                if (run / "train.json").is_file() and (run / "model.zip").is_file():
                    runs[run.name] = speaker_words(run, agent, values)
            result[f"{env_id}/{layout.names[agent]}"] = {"observations": values.tolist(), "runs": runs}
    path = grid / "speaker_words.json"
    path.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {path} ({sum(len(entry['runs']) for entry in result.values())} runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
