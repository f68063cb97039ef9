"""Save and load: bit-identical actions, nothing unpickled, atomic writes, clear refusals."""

import io
import json
import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import torch as th

from sb3_rmarl import MADDPG
from sb3_rmarl.common import save_util
from sb3_rmarl.wrappers import make_marl_env


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    env = make_marl_env("simple_spread_v3", seed=0)
    model = MADDPG("MlpPolicy", env, seed=0, learning_starts=300, batch_size=64, train_freq=10)
    model.learn(600)
    path = tmp_path_factory.mktemp("ckpt") / "maddpg_spread.zip"
    model.save(path)
    return model, path


def _observations(n=16, seed=7):
    return np.random.default_rng(seed).normal(size=(n, 3, 18)).astype(np.float32)


def _rewrite(path, out_path, **replacements):
    """Copy a checkpoint zip, replacing some entries (bytes or str)."""
    with zipfile.ZipFile(path) as source, zipfile.ZipFile(out_path, "w") as target:
        for name in source.namelist():
            target.writestr(name, replacements.pop(name, source.read(name)))
        for name, payload in replacements.items():
            target.writestr(name, payload)


@pytest.mark.parametrize("continuous_actions", [True, False])
def test_round_trip_gives_bit_identical_actions(tmp_path, continuous_actions):
    env = make_marl_env("simple_speaker_listener_v4", seed=0, continuous_actions=continuous_actions)
    model = MADDPG("MlpPolicy", env, seed=0, learning_starts=200, batch_size=32, train_freq=10)
    model.learn(400)
    model.save(tmp_path / "model")  # SB3 convention: ".zip" is added
    restored = MADDPG.load(tmp_path / "model", env=env)
    obs = np.random.default_rng(0).normal(size=(32, 2, 11)).astype(np.float32)
    assert np.array_equal(model.predict(obs, deterministic=True)[0], restored.predict(obs, deterministic=True)[0])
    for (name, a), (_, b) in zip(model.policy.state_dict().items(), restored.policy.state_dict().items()):
        assert th.equal(a, b), name
    assert restored.actor.optimizer.state_dict()["state"].keys() == model.actor.optimizer.state_dict()["state"].keys()
    assert restored.num_timesteps == model.num_timesteps and restored._n_updates == model._n_updates


def test_fresh_process_loads_identical_actions(trained, tmp_path):
    model, path = trained
    obs = _observations()
    np.save(tmp_path / "obs.npy", obs)
    script = (
        "import numpy as np, sys; from sb3_rmarl import MADDPG;"
        f"m = MADDPG.load({str(path)!r}); obs = np.load({str(tmp_path / 'obs.npy')!r});"
        f"np.save({str(tmp_path / 'actions.npy')!r}, m.predict(obs, deterministic=True)[0])"
    )
    subprocess.run([sys.executable, "-c", script], check=True)
    assert np.array_equal(np.load(tmp_path / "actions.npy"), model.predict(obs, deterministic=True)[0])


def test_data_entry_is_plain_json(trained):
    _, path = trained
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    assert save_util.find_pickled_entries(data) == []
    assert data["algo"] == "MADDPG" and data["layout"]["names"] == ["agent_0", "agent_1", "agent_2"]


def test_pickle_payload_in_tensor_entry_is_refused_without_running_code(trained, tmp_path):
    _, path = trained
    marker = tmp_path / "pwned"

    class Exploit:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    payload = io.BytesIO()
    th.save({"weight": Exploit()}, payload)
    crafted = tmp_path / "crafted.zip"
    _rewrite(path, crafted, **{"policy.pth": payload.getvalue()})
    with pytest.raises(ValueError, match="policy.pth.*cannot be loaded safely"):
        MADDPG.load(crafted)
    assert not marker.exists()


def test_serialized_data_entry_is_refused_unless_trusted(trained, tmp_path):
    _, path = trained
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    data["lr_schedule"] = {":type:": "<class 'function'>", ":serialized:": "gASVAAAA"}
    crafted = tmp_path / "serialized.zip"
    _rewrite(path, crafted, data=json.dumps(data))
    with pytest.raises(ValueError, match=r"pickled entries \['data.lr_schedule'\]"):
        MADDPG.load(crafted)
    assert MADDPG.load(crafted, trust_pickle=True).num_timesteps == 600  # skipped, never unpickled


def test_truncated_oversized_and_misshapen_checkpoints_are_refused(trained, tmp_path):
    _, path = trained
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(path.read_bytes()[:-200])
    with pytest.raises(ValueError, match="not a zip file"):
        MADDPG.load(truncated)

    oversized = tmp_path / "oversized.zip"
    _rewrite(path, oversized, data=" " * (save_util.MAX_DATA_BYTES + 1))
    with pytest.raises(ValueError, match="oversized"):
        MADDPG.load(oversized)

    with zipfile.ZipFile(path) as archive:
        state = th.load(io.BytesIO(archive.read("policy.pth")), weights_only=True)
    state["actor.net.0.weight"] = th.zeros(3, 5, 64)
    buffer = io.BytesIO()
    th.save(state, buffer)
    misshapen = tmp_path / "misshapen.zip"
    _rewrite(path, misshapen, **{"policy.pth": buffer.getvalue()})
    with pytest.raises(ValueError, match="does not fit MADDPG"):
        MADDPG.load(misshapen)

    with pytest.raises(ValueError, match="does not exist"):
        MADDPG.load(tmp_path / "missing.zip")


def test_checkpoint_of_another_algorithm_or_scenario_is_refused(trained):
    _, path = trained

    class OtherAlgorithm(MADDPG):
        pass

    with pytest.raises(ValueError, match="saved by MADDPG, not OtherAlgorithm"):
        OtherAlgorithm.load(path)
    with pytest.raises(ValueError, match="env team .* differs from the checkpoint"):
        MADDPG.load(path, env=make_marl_env("simple_push_v3"))


def test_save_is_atomic(trained, tmp_path, monkeypatch):
    model, _ = trained
    path = tmp_path / "model.zip"
    model.save(path)
    good = path.read_bytes()

    def crash(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(save_util.os, "replace", crash)
    with pytest.raises(OSError, match="disk full"):
        model.save(path)
    assert path.read_bytes() == good  # the previous checkpoint is untouched ...
    assert list(tmp_path.iterdir()) == [path]  # ... and no temporary file is left behind
    monkeypatch.undo()
    assert MADDPG.load(path).num_timesteps == model.num_timesteps


def test_replay_buffer_round_trip_as_npz(trained, tmp_path):
    model, _ = trained
    model.save_replay_buffer(tmp_path / "buffer")
    assert (tmp_path / "buffer.npz").exists()
    with np.load(tmp_path / "buffer.npz", allow_pickle=False) as archive:
        assert archive["rewards"].shape == (600, 1, 3)
    restored = MADDPG("MlpPolicy", make_marl_env("simple_spread_v3"), buffer_size=model.buffer_size)
    restored.load_replay_buffer(tmp_path / "buffer.npz")
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        assert np.array_equal(getattr(restored.replay_buffer, name), getattr(model.replay_buffer, name)), name
    assert (restored.replay_buffer.pos, restored.replay_buffer.full) == (600, False)


def _exploit_bytes(marker):
    class Exploit:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    payload = io.BytesIO()
    th.save({"weight": Exploit()}, payload)
    return payload.getvalue()


def _saved_file(kind, tmp_path):
    """(a saved file of this kind, its tensor entry, its loader): every algorithm's model and chi*."""
    from sb3_rmarl import ALGORITHMS, RMARL, load_adversary

    if kind == "chi*":
        path = tmp_path / "chi.zip"
        RMARL("MlpPolicy", make_marl_env("simple_spread_v3"), learning_starts=10).save_adversary(path)
        return path, "adversary.pth", load_adversary
    algo = {cls.__name__: cls for cls in ALGORITHMS}[kind]
    path = tmp_path / f"{kind}.zip"
    model = algo("MlpPolicy", make_marl_env("simple_spread_v3", continuous_actions=kind != "MAPPO"))
    model.save(path)
    return path, "policy.pth", algo.load


@pytest.mark.parametrize("kind", ["MADDPG", "M3DDPG", "RMARL", "MAPPO", "chi*"])
def test_every_checkpoint_kind_refuses_a_pickle_payload_and_a_truncated_file(kind, tmp_path):
    path, entry, load = _saved_file(kind, tmp_path)
    with zipfile.ZipFile(path) as archive:
        assert entry in archive.namelist()
    marker = tmp_path / "pwned"
    crafted = tmp_path / "crafted.zip"
    _rewrite(path, crafted, **{entry: _exploit_bytes(marker)})
    with pytest.raises(ValueError, match=f"{entry}.*cannot be loaded safely"):
        load(crafted)
    assert not marker.exists()
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(ValueError, match="not a zip file"):
        load(truncated)


@pytest.mark.usefixtures("no_leaked_files")  # the refusals close what they opened
def test_a_replay_buffer_with_pickled_objects_is_refused_without_running_them(trained, tmp_path):
    model, _ = trained
    model.save_replay_buffer(tmp_path / "buffer.npz")
    with np.load(tmp_path / "buffer.npz") as archive:
        arrays = {name: archive[name] for name in archive.files}
    marker = tmp_path / "pwned"

    class Exploit:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    arrays["observations"] = np.array([Exploit()], dtype=object)
    np.savez(tmp_path / "crafted.npz", **arrays)
    restored = MADDPG("MlpPolicy", make_marl_env("simple_spread_v3"), buffer_size=model.buffer_size)
    with pytest.raises(ValueError, match="crafted.npz' holds pickled objects: refused"):
        restored.load_replay_buffer(tmp_path / "crafted.npz")
    (tmp_path / "truncated.npz").write_bytes((tmp_path / "buffer.npz").read_bytes()[:1000])
    with pytest.raises(ValueError, match="truncated.npz' is not a readable replay buffer"):
        restored.load_replay_buffer(tmp_path / "truncated.npz")
    assert not marker.exists()
