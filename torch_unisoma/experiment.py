r"""A run from a configuration: datasets, predictor, training, evaluation — what
the command line calls (the demo's several runs are :mod:`torch_unisoma.demo`). Each function takes the validated config dict of
:mod:`torch_unisoma.config`."""
from __future__ import annotations

import contextlib
import copy
import json
import os
import platform
import shutil
import time
from typing import Callable, Optional

import torch

from .config import dumps, train_config
from .datasets import make_dataset
from .training import (Ensemble, TrivialPredictor, Trainer, build_predictor, distributed, evaluate, evaluate_rollout,
                       predictor_from_checkpoint, engineers_rom)
from .training.checkpoint import ENSEMBLE_FILE, run_checkpoints
from .training.clock import starvation
from .training.threads import mean_threads
from .training.selection import selection_rule
from .utils.fingerprint import code_fingerprint
from .utils.lock import run_lock

__all__ = ["run_training", "run_evaluation", "engineers_reference", "engineers_model", "calibrated_spread",
           "machine_info", "finished_run"]


def machine_info(device: str) -> dict:
    return {"platform": platform.platform(), "cpus": os.cpu_count(), "python": platform.python_version(),
            "torch": torch.__version__, "device": device,
            "gpu": torch.cuda.get_device_name(0) if device.startswith("cuda") else None}


def _model_kwargs(config: dict) -> dict:
    return {k: v for k, v in config["model"].items() if k != "name"}


def run_training(config: dict, resume: bool = False, log: Callable[[str], None] = print) -> dict:
    r"""Trains the configured model; writes ``out/{config.json,last.pt,best.pt,result.json}``
    and returns the result (see :func:`run_evaluation`). A folder that another training
    is writing to is refused (:class:`~torch_unisoma.utils.lock.RunFolderInUse`)."""
    if train_config(config).ensemble > 1:
        return _train_ensemble(config, resume, log)
    with contextlib.ExitStack() as hold:
        return _run_training(config, resume, log, hold)


def _member_config(config: dict, k: int) -> dict:
    r"""Member ``k`` of an ensemble run: one model, seed ``seed + k``, its share of the
    budget, in ``out/member{k}``."""
    member = copy.deepcopy(config)
    train = member["train"]
    count = train["ensemble"]
    train.update(ensemble=1, seed=train["seed"] + k,
                 budget=None if train["budget"] is None else train["budget"] / count)
    member["out"] = os.path.join(config["out"], f"member{k}")
    return member


def _train_ensemble(config: dict, resume: bool, log: Callable[[str], None]) -> dict:
    r"""``train.ensemble = K``: K members trained one after another (a finished member is
    kept on a rerun, an interrupted one resumes), then scored together as one ensemble;
    ``out/ensemble.json`` names their checkpoints, so the folder is the artifact."""
    out, count = config["out"], config["train"]["ensemble"]
    if int(os.environ.get("WORLD_SIZE", 1)) > 1:
        raise ValueError(f"train.ensemble = {count} under torchrun: train the members as runs of their own "
                         "(train.seed = 0, 1, ...) and give evaluate / predict each one's --checkpoint")
    if os.path.exists(out) and not os.path.isdir(out):
        raise ValueError(f"out {out!r} is a file, not a run folder: give the run another out")
    members, folders = [], []
    for k in range(count):
        member = _member_config(config, k)
        folders.append(member["out"])
        done = finished_run(member, log)
        if done is not None:
            log(f"ensemble member {k + 1} of {count} (seed {member['train']['seed']}): finished before, kept")
            members.append(done)
            continue
        budget = member["train"]["budget"]
        log(f"ensemble member {k + 1} of {count} (seed {member['train']['seed']})"
            + (f", {budget:.0f} s of the budget" if budget is not None else ""))
        members.append(run_training(member, resume=resume, log=log))
    paths = [run_checkpoints(folder) for folder in folders]
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "config.json"), "w") as f:
        f.write(dumps(config))
    with open(os.path.join(out, ENSEMBLE_FILE), "w") as f:
        json.dump({"members": [os.path.relpath(p, out) for p in paths]}, f, indent=1)
    result = {
        "model": config["model"]["name"],
        "params": sum(m["params"] for m in members),
        "train_seconds": sum(m["train_seconds"] for m in members),
        "wall_seconds": sum(m["wall_seconds"] for m in members),
        "steps": sum(m["steps"] for m in members),
        "epochs": sum(m["epochs"] for m in members),
        "step_ms": sum(m["step_ms"] * m["steps"] for m in members) / max(sum(m["steps"] for m in members), 1),
        "clocks": _ensemble_clocks([m["clocks"] for m in members], config["train"]["device"]),
        "selection": members[0]["selection"],
        "best_epoch": None,
        "curve": members[0]["curve"],            # the first member's, as a run of its budget draws it
        "world_size": members[0]["world_size"],
        "seed": config["train"]["seed"],
        "config": config,
        "code": code_fingerprint(),
        "members": [{"seed": m["seed"], "steps": m["steps"], "metrics": m["metrics"],
                     "median_metrics": m["median_metrics"]} for m in members],
    }
    result.update(run_evaluation(config, paths))
    # last.pt of every member, scored as an ensemble too: what the run ended with
    last = run_evaluation(config, [os.path.join(folder, "last.pt") for folder in folders], rom=False)
    result["last"] = {k: last[k] for k in ("metrics", "error", "median_metrics")}
    with open(os.path.join(out, "result.json"), "w") as f:
        json.dump(result, f, indent=2)
    return result


def _ensemble_clocks(clocks: list[dict], device: str) -> dict:
    r"""The members' clocks as one run's: seconds summed, the governor's thread changes
    placed on the run's wall-clock, the CPU share over the whole."""
    out = dict(clocks[0])
    for key in ("wall_seconds", "train_seconds", "cpu_seconds", "others_seconds"):
        out[key] = sum(c[key] for c in clocks)
    changes, since = [], 0.0
    for c in clocks:
        changes += [dict(change, wall_seconds=change["wall_seconds"] + since) for change in c["thread_changes"]]
        since += c["wall_seconds"]
    out["thread_changes"] = changes
    out["load_end"] = clocks[-1]["load_end"]
    asked = mean_threads(out["threads"], changes, out["wall_seconds"])
    out.update(starvation(out["wall_seconds"], out["cpu_seconds"], out["others_seconds"], asked,
                          out["cpus"], device.split(":")[0]))
    return out


def _run_training(config: dict, resume: bool, log: Callable[[str], None], hold: contextlib.ExitStack) -> dict:
    out = config["out"]
    if os.path.exists(out) and not os.path.isdir(out):      # before any data is generated or read
        raise ValueError(f"out {out!r} is a file, not a run folder: give the run another out")
    rank, world_size, device = distributed.setup(config["train"]["device"])
    config = copy.deepcopy(config)
    config["train"]["device"] = device
    main = rank == 0
    # rank 0 generates simulated data once; the other ranks read it after the barrier
    if main:
        train_set, eval_set = make_dataset(config, "train"), make_dataset(config, "eval")
    distributed.barrier()
    if not main:
        train_set = make_dataset(config, "train", progress=False)
        eval_set = make_dataset(config, "eval", progress=False)
    settings = train_config(config)
    if settings.every_increment:                 # before the normaliser's statistics are taken on it
        train_set = train_set.every_increment()
    predictor = build_predictor(config["model"]["name"], train_set, _model_kwargs(config), seed=settings.seed,
                                spread_head=settings.spread_head)
    trainer = Trainer(predictor, train_set, eval_set, settings, out_dir=out, log=log if main else (lambda m: None))
    if main:  # only once data, model and settings are known to be good, so that a bad input leaves no run folder
        os.makedirs(out, exist_ok=True)
        hold.enter_context(run_lock(out))
        with open(os.path.join(out, "config.json"), "w") as f:
            f.write(dumps(config))
    earlier = os.path.exists(os.path.join(out, "last.pt"))
    if resume and earlier:
        trainer.resume()
    elif main and earlier:
        log(f"{out} holds an earlier run: training again from the start over it (--resume continues it instead)")
    elif main and resume:
        log(f"nothing to resume in {out} (no last.pt): training from the start")
    state = trainer.train()
    if not main:
        return {"rank": rank}
    clocks = {"wall_seconds": state.wall_seconds, "train_seconds": state.seconds, "cpu_seconds": state.cpu_seconds,
              "others_seconds": state.others_seconds, "threads": state.threads, "cpus": state.cpus,
              "load_start": state.load_start, "load_end": state.load_end,
              "gpu_utilisation": (sum(state.gpu_utilisation) / len(state.gpu_utilisation)
                                  if state.gpu_utilisation else None),
              "thread_changes": list(state.thread_changes)}
    asked = mean_threads(state.threads, state.thread_changes, state.wall_seconds)   # the governor's fewer threads
    clocks.update(starvation(state.wall_seconds, state.cpu_seconds, state.others_seconds, asked,
                             state.cpus, device.split(":")[0]))
    result = {
        "model": config["model"]["name"],
        "params": sum(p.numel() for p in predictor.model.parameters()),
        "train_seconds": state.seconds,
        "wall_seconds": state.wall_seconds,
        "steps": state.step,
        "epochs": state.epoch,
        "step_ms": 1e3 * state.seconds / max(state.step, 1),
        "clocks": clocks,
        "selection": selection_rule(trainer.config.select_on),
        "best_epoch": state.best_epoch,
        "curve": state.curve,
        "world_size": world_size,
        "seed": settings.seed,
        "config": config,        # what the report groups seeds of one experiment by
        "code": code_fingerprint(),   # which version of the package trained it (finished_run)
    }
    best = os.path.join(out, "best.pt")
    result.update(run_evaluation(config, best if os.path.exists(best) else os.path.join(out, "last.pt")))
    # best.pt from the final evaluation holds the final weights: no second test pass
    final = state.best_step == state.step if state.best_step is not None else state.best_epoch == state.epoch
    last = result if final else run_evaluation(config, os.path.join(out, "last.pt"), rom=False)
    kept = ("metrics", "error", "median_metrics") + (("rollout",) if "rollout" in last else ())
    result["last"] = {k: last[k] for k in kept}
    with open(os.path.join(out, "result.json"), "w") as f:
        json.dump(result, f, indent=2)
    return result


def _settings(config: dict) -> dict:
    r"""What decides how a run trains: its configuration less where it is written and
    the device it resolved to (``"auto"`` becomes ``"cpu"`` in the stored copy)."""
    # a JSON round trip copies it, and tuples compare as lists, as the stored copy has them
    settings = json.loads(json.dumps({k: v for k, v in config.items() if k != "out"}))
    settings.get("train", {}).pop("device", None)
    return settings


def finished_run(config: dict, log: Callable[[str], None] = print) -> Optional[dict]:
    r"""The result of a finished run in ``config["out"]`` that the same settings and
    this version of the package produced, or ``None`` when it must be trained.

    A finished run of other settings (another ``--budget``) or of other code (its
    ``result.json`` names another :func:`~torch_unisoma.utils.code_fingerprint`, or
    none) is not reused: its folder is moved aside to ``out + ".stale"`` (replacing an
    older one there), so that the new run starts afresh instead of resuming its
    checkpoints, and the log says why."""
    out = config["out"]
    done = os.path.join(out, "result.json")
    if not os.path.exists(done):
        return None
    with open(done) as f:
        result = json.load(f)
    if result.get("code") != code_fingerprint():
        why = f"another version of torch_unisoma trained it (code {result.get('code') or 'unrecorded'}, " \
              f"now {code_fingerprint()})"
    elif _settings(result.get("config", {})) != _settings(config):
        why = "it was trained with other settings"
    else:
        return result
    stale = out.rstrip("/\\") + ".stale"
    if os.path.isdir(stale):
        shutil.rmtree(stale)
    os.replace(out, stale)
    log(f"{out}: not reusing the finished run there, {why}; moved it to {stale} and training afresh")
    return None


_ROMS: dict[str, tuple] = {}     # (the fitted ROM or None, its row) per dataset and split, fitted once in a process


def _reference(config: dict, split: str, test_set=None) -> tuple:
    key = json.dumps([config["data"], split], sort_keys=True, default=str)
    if key not in _ROMS:
        test_set = test_set if test_set is not None else make_dataset(config, split)
        _ROMS[key] = engineers_rom(make_dataset(config, "train", progress=False),
                                   make_dataset(config, "eval", progress=False), test_set)
    return _ROMS[key]


def engineers_reference(config: dict, split: str, test_set=None) -> dict:
    r"""The ``rom`` row (:func:`~torch_unisoma.training.rom.rom_row`) of the configured data
    on ``split``: POD + GP fitted on the training split, chosen on the validation split."""
    return _reference(config, split, test_set)[1]


def engineers_model(config: dict, split: str = "test"):
    r"""The fitted :class:`~torch_unisoma.training.ReducedOrderModel` behind
    :func:`engineers_reference` (``None`` where it does not apply; the row says why), to
    predict with as with a model."""
    return _reference(config, split)[0]


def calibrated_spread(predictor, config: dict) -> None:
    r"""An :class:`~torch_unisoma.training.Ensemble`'s spread scaled on the validation runs
    (:meth:`~torch_unisoma.training.Ensemble.calibrate`), which the test runs then judge;
    left raw where the data has no validation split. Anything else is left as it is."""
    if not isinstance(predictor, Ensemble) or predictor.calibrated:
        return
    validation = make_dataset(config, "eval", progress=False)
    if len(validation):
        predictor.calibrate(validation, device=config["train"]["device"])


def run_evaluation(config: dict, checkpoint, split: str = "test", rom: bool = True) -> dict:
    r"""Test metrics of a checkpoint: ``{"metrics": {solid: {name: value}}, "median_metrics",
    "units", "infer_ms", "error", "trivial": {...}, "rom": {...}}`` plus ``"rollout"`` for
    rollout runs (see :func:`~torch_unisoma.training.evaluate` for the names; ``rom`` is the
    engineer's reference, :func:`engineers_reference`, left out with ``rom=False``). Several
    checkpoints (a list) are scored as an ensemble, with ``"uncertainty"``."""
    device = config["train"]["device"]
    test_set = make_dataset(config, split)
    predictor, _ = predictor_from_checkpoint(checkpoint, map_location=device, dataset=test_set)
    calibrated_spread(predictor, config)
    if test_set.task == "rollout":
        # one-step metrics on the transitions, and the autoregressive rollout
        result = evaluate(predictor, test_set, device, progress=True)
        rollout = evaluate_rollout(predictor, test_set, device, progress=True)
        trivial_rollout = evaluate_rollout(TrivialPredictor(predictor.normalizer), test_set, device)
    else:
        result = evaluate(predictor, test_set, device, progress=True)
        rollout = trivial_rollout = None
    trivial = evaluate(TrivialPredictor(predictor.normalizer), test_set, device)
    out = {"metrics": result["metrics"], "error": result["error"], "median_metrics": result["median_metrics"],
           "units": result["units"], "infer_ms": result["infer_ms"],
           "trivial": {"metrics": trivial["metrics"], "error": trivial["error"],
                       "median_metrics": trivial["median_metrics"]}, "split": split,
           "evaluated_at": time.strftime("%Y-%m-%d %H:%M:%S")}
    if rollout is not None:
        out["rollout"] = rollout
        out["trivial"]["rollout"] = trivial_rollout
    if "peak_set_by_motion" in result:
        out["peak_set_by_motion"] = result["peak_set_by_motion"]
    if "uncertainty" in result:                 # an ensemble: how far its spread can be trusted
        out["uncertainty"] = result["uncertainty"]
        out["spread_scale"] = {k: dict(v) for k, v in predictor.scales.items()} if predictor.calibrated else None
    if rom:
        out["rom"] = engineers_reference(config, split, test_set)
    return out
