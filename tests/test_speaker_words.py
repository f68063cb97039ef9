"""``scripts/speaker_words.py``: the word a trained speaker says per goal, and whether its actor is dead (a hidden
layer whose every unit gives the same output for every goal), read from a grid's run folders; its page."""

import importlib.util
import json
from pathlib import Path

import torch as th

from sb3_rmarl import MADDPG
from sb3_rmarl.wrappers import make_marl_env

ROOT = Path(__file__).resolve().parents[1]
SPEAKER = "simple_speaker_listener_v4"


def _script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(grid: Path, name: str, model: MADDPG, seed: int) -> None:
    run = grid / "runs" / SPEAKER / name
    run.mkdir(parents=True)
    model.save(run / "model.zip")
    job = {"kind": "train", "env_id": SPEAKER, "victim": "maddpg", "seed": seed, "radius": 1.0}
    (run / "train.json").write_text(json.dumps({"job": job}))


def test_a_speaker_with_a_dead_layer_says_one_word_for_every_goal_and_a_live_one_depends_on_it(tmp_path):
    words = _script("speaker_words")
    env = make_marl_env(SPEAKER, seed=0)
    live = MADDPG("MlpPolicy", env, seed=0)
    with th.no_grad():  # the speaker's first-layer weights on its three entries: one per goal
        live.policy.actor.net[0].weight[0, :3].copy_(10.0 * th.randn(3, 64, generator=th.Generator().manual_seed(0)))
    dead = MADDPG("MlpPolicy", env, seed=0)
    with th.no_grad():  # the speaker's second layer never fires, whatever the first gives it
        dead.policy.actor.net[2].weight[0].zero_()
        dead.policy.actor.net[2].bias[0].fill_(-1.0)
    _run(tmp_path, "maddpg_s0", live, 0)
    _run(tmp_path, "maddpg_s1", dead, 1)
    assert words.main([str(tmp_path)]) == 0
    result = json.loads((tmp_path / "speaker_words.json").read_text())
    entry = result[f"{SPEAKER}/speaker_0"]
    # the env's three goal colours, read from its resets
    assert sorted(map(tuple, entry["observations"])) == [(0.15, 0.15, 0.65), (0.15, 0.65, 0.15), (0.65, 0.15, 0.15)]
    alive, silent = entry["runs"]["maddpg_s0"], entry["runs"]["maddpg_s1"]
    assert alive["output_depends_on_goal"] and min(alive["varying_units"]) > 0 and alive["hidden_units"] == [64, 64]
    assert not silent["output_depends_on_goal"] and silent["varying_units"][1] == 0 and silent["distinct_words"] == 1
    # the words are the argmax of the speaker's deterministic action on each goal's observation
    obs = th.zeros(3, 2, 11)
    obs[:, 0, :3] = th.tensor(entry["observations"], dtype=th.float32)
    assert alive["words"] == live.policy.actor_output(obs)[:, 0, :3].argmax(dim=-1).tolist()

    pages = _script("results_pages")
    assert pages.speaker_words_page("words")(tmp_path) is None  # no results/robustness/words/speaker_words.json
    grid = tmp_path / "results" / "robustness" / "words"
    grid.mkdir(parents=True)
    (grid / "speaker_words.json").write_text((tmp_path / "speaker_words.json").read_text())
    page = pages.speaker_words_page("words")(tmp_path)
    assert alive["distinct_words"] > 1
    row = next(line for line in page.splitlines() if line.startswith("| maddpg |"))
    # two seeds, the live one not silent: one silent speaker, one dead actor
    assert row.startswith(f"| maddpg | 1 | 2 | {int(alive['distinct_words'] == 3)} | 1 | 1 | s0: ")
