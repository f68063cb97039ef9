"""Packaging: the design card's folders install under sb3_rmarl, nothing as a top-level name."""

import site
from pathlib import Path

import tomllib

import sb3_rmarl

ROOT = Path(__file__).resolve().parents[1]


def _editable_mappings() -> list[str]:
    """The name -> folder mappings of the project's editable-install finders (none for a wheel install)."""
    return [
        finder.read_text().split("MAPPING", 1)[1].split("\n", 1)[0]
        for site_packages in map(Path, site.getsitepackages())
        for finder in site_packages.glob("__editable___sb3_rmarl*finder.py")
    ]


def test_wrappers_and_zoo_are_subpackages_not_top_level_modules():
    """Editable (``pip install -e .``): the folders map under sb3_rmarl; wheel (``pip install .``): they are
    installed inside the sb3_rmarl package. Either way nothing named wrappers or zoo lands in site-packages."""
    import sb3_rmarl.wrappers
    import sb3_rmarl.zoo

    mappings = _editable_mappings()
    for name in ("wrappers", "zoo"):
        folder = Path(getattr(sb3_rmarl, name).__file__).parent
        if mappings:
            assert folder == ROOT / name
        else:
            assert folder == Path(sb3_rmarl.__file__).parent / name
    for site_packages in map(Path, site.getsitepackages()):
        for name in ("wrappers", "zoo"):
            assert not (site_packages / name).exists() and not (site_packages / f"{name}.py").exists()
    for mapping in mappings:  # the repo root itself may be on sys.path: the finder must map them under sb3_rmarl
        assert "'wrappers'" not in mapping and "'zoo'" not in mapping
        assert "'sb3_rmarl.wrappers'" in mapping


def test_every_package_folder_is_listed_in_pyproject():
    """Every folder of a mapped tree that holds Python modules or data files is a listed package (a folder of
    data alone is one too for setuptools, which warns at every install where it is not listed)."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(config["tool"]["setuptools"]["packages"])
    package_dirs = config["tool"]["setuptools"]["package-dir"]
    on_disk = set()
    for package, folder in package_dirs.items():
        for path in [ROOT / folder, *(ROOT / folder).rglob("*")]:
            if path.is_dir() and path.name != "__pycache__" and any(child.is_file() for child in path.iterdir()):
                on_disk.add(".".join((package, *path.relative_to(ROOT / folder).parts)))
    assert on_disk == listed


def test_the_zoo_hyperparameters_ship_as_package_data():
    """Run against a wheel (``make test-newest``), the zoo reads every YAML file of the source tree from the
    installed package."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert config["tool"]["setuptools"]["package-data"] == {"sb3_rmarl.zoo.hyperparams": ["*.yml"]}
    from sb3_rmarl.zoo.config import HYPERPARAMS_DIR

    assert sorted(path.name for path in HYPERPARAMS_DIR.glob("*.yml")) == sorted(
        path.name for path in (ROOT / "zoo" / "hyperparams").glob("*.yml")
    )


def test_public_api():
    for name in ("MADDPG", "M3DDPG", "RMARL", "TruncatedNormal", "LearnedAdversary", "load_adversary"):
        assert hasattr(sb3_rmarl, name), name
