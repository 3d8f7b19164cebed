r"""Run configurations: a TOML or YAML file, overridden by flags.

Sections and keys (unknown keys are errors that name the key)::

    out = "runs/press"           # where checkpoints, results and reports go
    [data]
    source = "simulated"         # or "paper", or "files" (your own runs, described by a manifest)
    scene = "press"              # a simulated family, or a paper dataset name
    manifest = "runs.toml"       # files: the manifest of your runs (see torch_unisoma.datasets.files)
    root = "data"                # cache (simulated) or the folder of the pickles (paper)
    task = "longtime"            # or "rollout"
    num_train = 256              # simulated samples per split
    num_eval = 32
    num_test = 32
    seed = 0
    k = 3                        # kNN mesh edges per point; false for none
    frames = 11                  # simulated: recorded frames; paper rollouts: frames per trajectory
    ood = false                  # simulated: split by material range
    [model]
    name = "unisoma"             # or "meshgraphnet", "graphsage"; other keys are its constructor kwargs
    [train]                      # the fields of torch_unisoma.training.TrainConfig
    epochs = 100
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
from .training.trainer import TrainConfig, train_setting_problem
from .utils.checks import is_positive_int

__all__ = ["DEFAULTS", "load_config", "apply_overrides", "validate_config", "ConfigError"]

DEFAULTS: dict[str, Any] = {
    "out": "runs/default",
    "data": {"source": "simulated", "scene": "press", "root": "data", "task": None, "num_train": 256,
             "num_eval": 32, "num_test": 32, "seed": 0, "k": 3, "frames": None, "ood": False,
             "manifest": None},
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
    if data["source"] == "files" and not isinstance(data["manifest"], str):
        raise ConfigError("config: 'data.manifest' must name the manifest (TOML) of your runs for source 'files'")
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
    for key in ("num_train", "num_eval", "num_test"):
        if not is_positive_int(data[key]):
            raise ConfigError(f"config: 'data.{key}' must be a positive integer, got {data[key]!r}")
    if not (is_positive_int(data["k"]) or data["k"] in (None, False, 0)):
        raise ConfigError(f"config: 'data.k' (kNN mesh edges per point) must be a positive integer, or false "
                          f"for no mesh edges, got {data['k']!r}")
    return config


def load_config(path: Optional[str] = None, overrides: Sequence[str] = ()) -> dict:
    """Defaults, then the file, then the overrides; validated."""
    config = copy.deepcopy(DEFAULTS)
    if path:
        config = _merge(config, _read(path))
    return validate_config(apply_overrides(config, overrides))


def train_config(config: dict) -> TrainConfig:
    return TrainConfig(**config["train"])


def dumps(config: dict) -> str:
    return json.dumps(config, indent=2, default=str)
