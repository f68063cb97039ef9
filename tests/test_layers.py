"""The layer contract of scripts/check_layers.py holds, and the checker finds each kind of breach."""

import importlib.util
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("check_layers", ROOT / "scripts" / "check_layers.py")
check_layers = sys.modules["check_layers"] = importlib.util.module_from_spec(spec)  # dataclasses look it up
spec.loader.exec_module(check_layers)


def test_the_package_keeps_its_layers_without_cycles():
    assert check_layers.violations() == []
    modules = check_layers.module_files()
    # every package of pyproject.toml is scanned, wrappers and zoo from their own folders
    assert {"sb3_rmarl.wrappers.factory", "sb3_rmarl.zoo.reproduce", "sb3_rmarl.common.layout"} <= set(modules)


@pytest.fixture
def copy_of_the_package(tmp_path):
    for folder in ("sb3_rmarl", "wrappers", "zoo"):
        shutil.copytree(ROOT / folder, tmp_path / folder, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    return tmp_path


@pytest.mark.parametrize(
    ("file", "line", "message"),
    [
        (
            "sb3_rmarl/common/layout.py",
            "from sb3_rmarl.wrappers import make_marl_env\n",
            "sb3_rmarl.common.layout (layer 1) imports sb3_rmarl.wrappers (layer 3)",
        ),
        (
            "sb3_rmarl/perturbations/base.py",
            "from sb3_rmarl.tabular import game\n",
            "sb3_rmarl.perturbations.base (layer 2) imports sb3_rmarl.tabular.game (layer 2)",
        ),
        (
            "sb3_rmarl/maddpg/policies.py",
            "def f():\n    from sb3_rmarl.mappo import MAPPO\n",
            "sb3_rmarl.maddpg.policies imports sb3_rmarl.mappo inside a function",
        ),
        ("sb3_rmarl/mappo/buffer.py", "from sb3_rmarl.mappo.mappo import MAPPO\n", "import cycle: sb3_rmarl.mappo"),
    ],
    ids=["upward", "sibling", "inside a function", "cycle"],
)
def test_each_breach_is_reported_in_one_line(copy_of_the_package, file, line, message):
    path = copy_of_the_package / file
    path.write_text(path.read_text() + "\n" + line)
    problems = check_layers.violations(copy_of_the_package)
    assert any(message in problem for problem in problems), problems
    assert all("\n" not in problem for problem in problems)
