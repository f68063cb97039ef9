"""Hyperparameter files (``zoo/hyperparams/<algo>.yml``) and command-line overrides, validated.

A file is keyed by env id with a ``default`` block, as in rl-baselines3-zoo. Keys are the algorithm's
constructor arguments plus the run keys below. Every key is checked against the constructor's
signature; an unknown one fails naming the closest valid key. Values are parsed with
``yaml.safe_load`` only: nothing is ever ``eval``-ed.

Exploration noise is given as rl-baselines3-zoo gives it, by ``noise_type`` (``normal`` or
``ornstein-uhlenbeck``) and ``noise_std`` (in SB3's ``[-1, 1]`` action scale, as TD3 and DDPG add it); the zoo
turns them into the off-policy algorithms' ``action_noise`` object, sized to the env's joint action shape
``[n_agents, max_act_dim]`` (:func:`model_kwargs`).
"""

from __future__ import annotations

import difflib
import inspect
import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from gymnasium import spaces
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, OrnsteinUhlenbeckActionNoise

import sb3_rmarl
from sb3_rmarl.common.validation import require
from sb3_rmarl.wrappers import get_registration, is_registered, make_marl_env, registered_env_ids, resolve_env_id
from sb3_rmarl.wrappers.sisl_registration import DROPPED_SISL_ENV_IDS, SISL_INSTALLED
from sb3_rmarl.wrappers.vmas_registration import VMAS_INSTALLED

HYPERPARAMS_DIR = Path(__file__).parent / "hyperparams"
# Keys that configure the run, not the algorithm's constructor.
# Table I: 10k training episodes of 25 steps, for every algorithm
PAPER_BUDGET_STEPS = 250_000
# rl-baselines3-zoo's exploration noise keys, which become the algorithm's ``action_noise``
NOISE_KEYS = {"noise_type", "noise_std"}
NOISE_TYPES = {"normal": NormalActionNoise, "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise}
# ``decode_one_hot: true``: the actors read the codes the env's registration declares decoded
# (``policy_kwargs.one_hot_inputs``, sb3_rmarl.common.one_hot); a no-op on an env that declares none
RUN_KEYS = {"n_timesteps", "n_envs", "env_kwargs", "continuous_actions", "batched_env", "decode_one_hot"} | NOISE_KEYS
# the id prefixes of envs that an optional extra registers: their blocks are kept where the extra is missing
OPTIONAL_ENV_PREFIXES = {"sisl/": SISL_INSTALLED, "vmas/": VMAS_INSTALLED}
# Constructor arguments the zoo sets itself (from the command line), never from a file.
RESERVED_KEYS = {"policy", "env", "seed", "device", "verbose", "tensorboard_log", "_init_setup_model"}


def algorithms() -> dict[str, type]:
    """Algorithm classes by zoo name (``maddpg``, ``m3ddpg``, ``rmarl``, ``mappo``)."""
    return {algo.__name__.lower(): algo for algo in sb3_rmarl.ALGORITHMS}


def algorithm_class(name: str) -> type:
    classes = algorithms()
    if name not in classes:
        raise ValueError(f"Unknown algo {name!r}; valid algos: {sorted(classes)}")
    return classes[name]


def check_env_id(env_id: str) -> str:
    """The registered id ``env_id`` names (an alias such as ``mpe/simple_spread_v3`` resolved; a
    ``my_pkg.envs:make_env`` path imported and registered); unknown ids list the registered ones."""
    return resolve_env_id(env_id)


def constructor_arguments(algo: type) -> set[str]:
    """Keyword arguments ``algo(...)`` accepts, through the whole class chain (RMARL -> MADDPG ...)."""
    names: set[str] = set()
    for cls in algo.__mro__:
        if "__init__" not in vars(cls) or cls.__module__.split(".")[0] != "sb3_rmarl":
            continue
        parameters = inspect.signature(vars(cls)["__init__"]).parameters.values()
        names |= {p.name for p in parameters if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}
    return names - {"self"}


def validate_keys(config: dict[str, Any], algo: type, where: str) -> None:
    """Raise ``ValueError`` for a key that is neither a run key nor an argument of ``algo``, and for a bad
    ``noise_type`` or ``noise_std`` value."""
    arguments = constructor_arguments(algo)
    valid = (arguments | RUN_KEYS) - RESERVED_KEYS
    for key in config:
        if key in RESERVED_KEYS:
            raise ValueError(f"{where}: {key!r} is set by the zoo command line, not by hyperparameters")
        if key == "action_noise":
            raise ValueError(f"{where}: give action_noise as noise_type and noise_std (e.g. normal and 0.1)")
        if key in NOISE_KEYS and "action_noise" not in arguments:
            raise ValueError(
                f"{where}: {key!r} is the action noise of the off-policy algorithms; {algo.__name__} explores "
                "with its own stochastic policy"
            )
        if key not in valid:
            close = difflib.get_close_matches(key, sorted(valid), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"{where}: unknown hyperparameter {key!r} for {algo.__name__}{hint}")
    check_noise_values(config, where)


def check_noise_values(config: dict[str, Any], where: str) -> None:
    """``noise_type`` one of :data:`NOISE_TYPES`, ``noise_std`` a finite number >= 0, where given."""
    if "noise_type" in config and config["noise_type"] not in NOISE_TYPES:
        raise ValueError(
            f"{where}: unknown noise_type {config['noise_type']!r}; valid: {', '.join(sorted(NOISE_TYPES))}"
        )
    if "noise_std" in config:
        std = config["noise_std"]
        if isinstance(std, bool) or not isinstance(std, (int, float)) or not np.isfinite(std) or std < 0:
            raise ValueError(f"{where}: noise_std must be a finite number >= 0, got {std!r}")


def action_noise(run: dict[str, Any], action_space: spaces.Space, env_id: str) -> ActionNoise | None:
    """The ``action_noise`` a run's ``noise_type`` and ``noise_std`` give, sized to the joint action shape of
    ``action_space`` (``None`` without them)."""
    given = sorted(NOISE_KEYS & set(run))
    if not given:
        return None
    if given != sorted(NOISE_KEYS):
        missing = (NOISE_KEYS - set(given)).pop()
        raise ValueError(f"{env_id!r}: {given[0]} is given without {missing}; set both (e.g. normal and 0.1)")
    check_noise_values(run, repr(env_id))
    if not isinstance(action_space, spaces.Box):
        raise ValueError(
            f"{env_id!r}: noise_type needs Box actions, the env's are {action_space}; drop noise_type and noise_std"
        )
    shape = action_space.shape
    return NOISE_TYPES[run["noise_type"]](np.zeros(shape), float(run["noise_std"]) * np.ones(shape))


def model_kwargs(run: dict[str, Any], kwargs: dict[str, Any], env: Any, env_id: str) -> dict[str, Any]:
    """The constructor arguments of a run: ``kwargs``, with the ``action_noise`` of its noise keys for ``env`` and the
    codes ``decode_one_hot`` asks the actors to decode."""
    noise = action_noise(run, env.action_space, env_id)
    kwargs = kwargs if noise is None else {**kwargs, "action_noise": noise}
    decode = run.get("decode_one_hot", False)
    require(isinstance(decode, bool), "decode_one_hot", "true or false", decode)
    codes = get_registration(env_id).one_hot_inputs() if decode else {}
    if codes:
        kwargs = {**kwargs, "policy_kwargs": {**(kwargs.get("policy_kwargs") or {}), "one_hot_inputs": codes}}
    return kwargs


def options_on(options: dict[str, Any], env_id: str) -> dict[str, Any]:
    """A variant's options as they act on ``env_id``: without ``decode_one_hot`` where the env declares no codes
    (:func:`model_kwargs` then passes nothing), so that two variants that train the same model compare equal."""
    if options.get("decode_one_hot") and not get_registration(env_id).one_hot_inputs():
        return {key: value for key, value in options.items() if key != "decode_one_hot"}
    return options


_FLOAT = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$")


def numbers_fixed(value: Any) -> Any:
    """PyYAML (YAML 1.1) reads ``1e-3`` as a string: turn such scientific-notation strings into floats."""
    if isinstance(value, str) and _FLOAT.match(value):
        return float(value)
    if isinstance(value, dict):
        return {key: numbers_fixed(item) for key, item in value.items()}
    if isinstance(value, list):
        return [numbers_fixed(item) for item in value]
    return value


def read_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ValueError(f"hyperparameter file {str(path)!r} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ValueError(f"{str(path)!r} is not valid YAML: {str(error).splitlines()[0]}") from None
    if not isinstance(data, dict) or not data:
        raise ValueError(f"{str(path)!r} is empty or not a mapping of env ids to hyperparameters")
    return numbers_fixed(data)


VARIANTS_SECTION = "variants"


def load_hyperparams(
    algo_name: str, env_id: str, path: str | Path | None = None, variant: str | None = None
) -> dict[str, Any]:
    """The ``default`` block merged with the env's block of ``<algo>.yml`` (or of ``path``), validated.

    :param variant: a named option set of the file's ``variants`` section (e.g. ``rmarl.yml``'s
        ``alternating``), applied on top: the same algorithm with some options changed, for every env.
    """
    algo = algorithm_class(algo_name)
    env_id = check_env_id(env_id)
    path = Path(path) if path is not None else HYPERPARAMS_DIR / f"{algo_name}.yml"
    data = read_yaml(path)
    variants = data.pop(VARIANTS_SECTION, None) or {}
    if not isinstance(variants, dict):
        raise ValueError(f"{str(path)!r}: section {VARIANTS_SECTION!r} must map variant names to option sets")
    for section, block in data.items():
        if block is not None and not isinstance(block, dict):
            raise ValueError(f"{str(path)!r}: section {section!r} must be a mapping, got {block!r}")
        if (
            section != "default"
            and not is_registered(section)
            and ":" not in section
            and not _of_missing_extra(section)
            and not _of_another_release(section)
            and section not in DROPPED_SISL_ENV_IDS
        ):
            raise ValueError(
                f"{str(path)!r}: unknown env section {section!r}; valid: default, {VARIANTS_SECTION}, a registered "
                f"env id ({', '.join(registered_env_ids())}) or a 'module:attr' factory path"
            )
        validate_keys(block or {}, algo, f"{path.name} [{section}]")
    for name, block in variants.items():
        if not isinstance(block, dict) or not block:
            raise ValueError(f"{str(path)!r}: variant {name!r} must be a non-empty mapping of options")
        validate_keys(block, algo, f"{path.name} [{VARIANTS_SECTION}.{name}]")
    merged = dict(data.get("default") or {})
    merged.update(data.get(env_id) or {})
    if variant is not None:
        if variant not in variants:
            raise ValueError(f"{algo_name} has no variant {variant!r} in {path.name}; variants: {sorted(variants)}")
        merged.update(variants[variant])
    return merged


def _of_missing_extra(section: str) -> bool:
    """A block of an env that an optional extra registers, where that extra is not installed."""
    return any(section.startswith(prefix) and not installed for prefix, installed in OPTIONAL_ENV_PREFIXES.items())


def _unversioned(env_id: str) -> str:
    return re.sub(r"_v\d+$", "", env_id)


def _of_another_release(section: str) -> bool:
    """A block of another version of a registered env (``sisl/multiwalker_v10`` where PettingZoo 1.27 registers
    ``sisl/multiwalker_v9``): a release this install does not have, not a typo. It applies to no env here."""
    name = _unversioned(section)
    return name != section and any(_unversioned(env_id) == name for env_id in registered_env_ids())


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """``["batch_size:256", "policy_kwargs:{net_arch: [32, 32]}"]`` -> dict, values via ``yaml.safe_load``."""
    overrides: dict[str, Any] = {}
    for item in items or []:
        key, separator, value = item.partition(":")
        if not separator or not key:
            raise ValueError(f"override {item!r} must look like key:value")
        try:
            overrides[key.strip()] = numbers_fixed(yaml.safe_load(value))
        except yaml.YAMLError as error:
            raise ValueError(f"override {item!r}: value is not valid YAML: {str(error).splitlines()[0]}") from None
    return overrides


def make_run_env(env_id: str, run: dict[str, Any], seed: int | None) -> Any:
    """The training VecEnv of a run's keys: ``n_envs`` envs of ``env_id``, as a ``DummyVecEnv`` or, with
    ``batched_env: true``, one ``BatchedMPEVecEnv`` (the same episodes, stepped as NumPy arrays)."""
    batched = run.get("batched_env", False)
    require(isinstance(batched, bool), "batched_env", "true or false", batched)
    return make_marl_env(
        env_id,
        n_envs=int(run.get("n_envs", 1)),
        seed=seed,
        continuous_actions=run.get("continuous_actions", True),
        env_kwargs=run.get("env_kwargs"),
        batched=batched,
    )


def split_run_keys(hyperparams: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(run settings, constructor kwargs)``."""
    run = {key: value for key, value in hyperparams.items() if key in RUN_KEYS}
    kwargs = {key: value for key, value in hyperparams.items() if key not in RUN_KEYS}
    return run, kwargs
