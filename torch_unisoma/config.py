r"""Run configurations: a TOML or YAML file, overridden by flags.

Sections and keys (unknown keys are errors that name the key)::

    out = "runs/press"           # where checkpoints, results and reports go
    [data]
    source = "simulated"         # or "paper", or "files" (your own runs, described by a manifest)
    scene = "press"              # a simulated family, or a paper dataset name
    manifest = "runs.toml"       # files: the manifest of your runs (see torch_unisoma.datasets.files)
    cache = "cache"              # files: where the processed runs go (default: beside the manifest)
    root = "data"                # cache (simulated) or the folder of the pickles (paper)
    task = "longtime"            # or "rollout"
    num_train = 256              # simulated samples per split
    num_eval = 32
    num_test = 32
    seed = 0
    k = 3                        # kNN mesh edges per point; false for none
    frames = 11                  # simulated: recorded frames; paper rollouts: frames per trajectory
    ood = false                  # simulated: split by material range
    materials = true             # simulated: each solid's material constants as point inputs
    [model]
    name = "unisoma"             # or "meshgraphnet", "graphsage", "transolver"; other keys are its constructor kwargs
    [train]                      # the fields of torch_unisoma.training.TrainConfig
    budget = 600                 # wall-clock seconds; unset, 100 epochs (``epochs``)

Relative paths in a file (``out``, ``data.root``, ``data.manifest``, ``data.cache``)
are relative to that file's folder; given as flags or ``--set``, to the current
directory. A run's own ``config.json`` holds them absolute.
"""
from __future__ import annotations

import copy
import dataclasses
import difflib
import inspect
import json
import os
import sys
from typing import Any, Mapping, Optional, Sequence

from .models import MODELS
from .training.train_config import TrainConfig, train_setting_problem
from .utils.checks import is_positive_int

__all__ = ["DEFAULTS", "load_config", "apply_overrides", "validate_config", "ConfigError"]

DEFAULTS: dict[str, Any] = {
    "out": "runs/default",
    "data": {"source": "simulated", "scene": "press", "root": "data", "task": None, "num_train": 256,
             "num_eval": 32, "num_test": 32, "seed": 0, "k": 3, "frames": None, "ood": False, "materials": True,
             "manifest": None, "cache": None},
    "model": {"name": "unisoma"},
    "train": {f.name: f.default for f in dataclasses.fields(TrainConfig)},
}


class ConfigError(ValueError):
    """A configuration key or value is wrong; the message names the key."""


def _tomllib():
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    return tomllib


def _read(path: str) -> dict:
    if not os.path.isfile(path):
        raise ConfigError(f"config file {path!r} does not exist")
    with open(path, "rb") as f:
        raw = f.read()
    if path.endswith(".json"):                # a run's own config.json, as train writes it
        try:
            loaded = json.loads(raw)
        except ValueError as error:
            raise ConfigError(f"{path}: not valid JSON: {error}") from None
    elif path.endswith((".yaml", ".yml")):
        import yaml

        try:
            loaded = yaml.safe_load(raw) or {}
        except yaml.YAMLError as error:
            raise ConfigError(f"{path}: not valid YAML: {error}") from None
    else:
        tomllib = _tomllib()
        try:
            loaded = tomllib.loads(raw.decode())
        except tomllib.TOMLDecodeError as error:
            raise ConfigError(f"{path}: not valid TOML: {error}") from None
    if not isinstance(loaded, dict):
        raise ConfigError(f"{path}: expected a table of sections, got {type(loaded).__name__}")
    return loaded


def _merge(base: dict, update: Mapping, where: str = "") -> dict:
    out = copy.deepcopy(base)
    for key, value in update.items():
        name = f"{where}{key}"
        if key not in base and not (where == "model." and key != "name"):
            close = difflib.get_close_matches(str(key), list(base), n=1)
            hint = f" (did you mean '{where}{close[0]}'?)" if close else ""
            raise ConfigError(f"config: unknown key '{name}'{hint}")
        if isinstance(base.get(key), dict):
            if not isinstance(value, Mapping):
                raise ConfigError(f"config: '{name}' must be a section (table), got {value!r}")
            out[key] = _merge(base[key], value, f"{name}.")
        else:
            out[key] = value
    return out


def _parse_value(text: str) -> Any:
    tomllib = _tomllib()
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text                         # a bare word is a string


def apply_overrides(config: dict, overrides: Sequence[str]) -> dict:
    """``section.key=value`` strings (values in TOML syntax; bare words are strings)."""
    update: dict = {}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r}: expected KEY=VALUE, e.g. train.epochs=5")
        key, value = item.split("=", 1)
        node = update
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = _parse_value(value.strip())
    return _merge(config, update)


def validate_config(config: dict) -> dict:
    data, model, train = config["data"], config["model"], config["train"]
    if data["source"] not in ("simulated", "paper", "files"):
        raise ConfigError(f"config: 'data.source' must be 'simulated', 'paper' or 'files', got {data['source']!r}")
    if data["source"] == "files" and not (isinstance(data["manifest"], str) and data["manifest"]):
        raise ConfigError("config: 'data.manifest' must name the manifest (TOML) of your runs for source 'files', "
                          f"got {data['manifest']!r}")
    if not (isinstance(config["out"], str) and config["out"]):
        raise ConfigError(f"config: 'out' must be the path of the run folder, got {config['out']!r}")
    for key in ("root", "scene"):
        if not (isinstance(data[key], str) and data[key]):
            raise ConfigError(f"config: 'data.{key}' must be a string, got {data[key]!r}")
    for key in ("manifest", "cache"):
        if data[key] is not None and not (isinstance(data[key], str) and data[key]):
            raise ConfigError(f"config: 'data.{key}' must be a path (a string), got {data[key]!r}")
    if data["task"] is not None and data["task"] not in ("longtime", "rollout"):
        raise ConfigError(f"config: 'data.task' must be 'longtime' or 'rollout', got {data['task']!r}")
    if isinstance(data["seed"], bool) or not isinstance(data["seed"], int):
        raise ConfigError(f"config: 'data.seed' must be an integer, got {data['seed']!r}")
    if data["frames"] is not None and not (is_positive_int(data["frames"]) and data["frames"] >= 2):
        raise ConfigError(f"config: 'data.frames' must be an integer >= 2, got {data['frames']!r}")
    for key in ("ood", "materials"):
        if not isinstance(data[key], bool):
            raise ConfigError(f"config: 'data.{key}' must be true or false, got {data[key]!r}")
    if model["name"] not in MODELS:
        raise ConfigError(f"config: 'model.name' must be one of {sorted(MODELS)}, got {model['name']!r}")
    accepted = inspect.signature(MODELS[model["name"]]).parameters
    for key in model:
        if key != "name" and (key not in accepted or key in ("schema", "in_channels", "out_channels")):
            raise ConfigError(f"config: 'model.{key}' is not a setting of {model['name']} "
                              f"(settings: {sorted(k for k in accepted if k not in ('schema', 'in_channels', 'out_channels'))})")
    for f in dataclasses.fields(TrainConfig):
        problem = train_setting_problem(f.name, train[f.name])
        if problem:
            raise ConfigError(f"config: 'train.{f.name}' {problem}")
    # the recipe's values for what is unset, so that config.json records what the run used
    settings = TrainConfig(**train)
    config["train"] = {f.name: getattr(settings, f.name) for f in dataclasses.fields(TrainConfig)}
    for key in ("num_train", "num_eval", "num_test"):
        if not is_positive_int(data[key]):
            raise ConfigError(f"config: 'data.{key}' must be a positive integer, got {data[key]!r}")
    if not (is_positive_int(data["k"]) or data["k"] in (None, False, 0)):
        raise ConfigError(f"config: 'data.k' (kNN mesh edges per point) must be a positive integer, or false "
                          f"for no mesh edges, got {data['k']!r}")
    return config


PATHS = (("out",), ("data", "root"), ("data", "manifest"), ("data", "cache"))


def _resolve_paths(config: dict, given: Mapping, base: str) -> dict:
    r"""The path keys that ``given`` sets, relative to ``base``, made absolute (an absolute
    one stays as it is)."""
    for keys in PATHS:
        node, raw = config, given
        for key in keys[:-1]:
            node, raw = node[key], raw.get(key, {}) if isinstance(raw, Mapping) else {}
        value = raw.get(keys[-1]) if isinstance(raw, Mapping) else None
        if isinstance(value, str) and value:
            node[keys[-1]] = os.path.abspath(os.path.join(base, os.path.expanduser(value)))
    return config


def load_config(path: Optional[str] = None, overrides: Sequence[str] = ()) -> dict:
    """Defaults, then the file, then the overrides; validated. Relative paths in the file
    are taken from the file's folder, those of overrides from the current directory."""
    config = copy.deepcopy(DEFAULTS)
    if path:
        given = _read(path)
        config = _resolve_paths(_merge(config, given), given, os.path.dirname(os.path.abspath(path)))
    config = validate_config(apply_overrides(config, overrides))
    return _resolve_paths(config, config, os.getcwd())       # the defaults' and the flags' from here


def train_config(config: dict) -> TrainConfig:
    return TrainConfig(**config["train"])


def dumps(config: dict) -> str:
    return json.dumps(config, indent=2, default=str)
