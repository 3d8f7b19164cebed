r"""The main job (``make demo``): simulated scenes, each model trained for every seed
under one wall-clock budget, evaluated, and reported with error maps and VTU files."""
from __future__ import annotations

import copy
import os
from typing import Callable, Optional, Sequence

from .config import load_config
from .datasets import make_dataset
from .experiment import finished_run, machine_info, run_training
from .report import plot_error_maps, write_report
from .training import predictor_from_checkpoint

__all__ = ["run_demo", "demo_overrides", "DEMO_MODELS", "DEMO_SCENES"]


DEMO_MODELS = ("unisoma", "meshgraphnet", "graphsage", "transolver")
DEMO_SEEDS = (0, 1, 2)
DEMO_POINTS = 6           # evaluations within a run's budget
DEMO_EVAL_ITEMS = 8       # validation scenes each of them scores (the test split scores all)
# A model's own training settings in the demo, over the common ones. MeshGraphNet's step
# and its evaluation cost about 50x Unisoma's (its merged graph of a stamp scene has
# about 21,000 edges through 15 blocks): at the demo's batch 4 on 8 scenes, 50 s hold two
# of its steps and two or three points of its curve. At the paper's batch 1, scored on 2
# scenes, they hold about 20 steps and a point every sixth of the budget.
DEMO_MODEL_SETTINGS = {"meshgraphnet": {"batch_size": 1, "eval_items": 2}}


def run_demo(out: str = "runs/demo", budget: float = 50.0, config: Optional[dict] = None,
             models: Sequence[str] = DEMO_MODELS, seeds: Sequence[int] = DEMO_SEEDS, num_maps: int = 3,
             log: Callable[[str], None] = print) -> dict:
    r"""The main job: generate (or reuse) the simulated scenes, train each model
    (with its own :data:`DEMO_MODEL_SETTINGS`) for every seed under the same
    wall-clock ``budget`` (seconds of the whole training loop, evaluation included),
    evaluate best and last checkpoints on the test split, and write the report (mean ± standard deviation over seeds,
    every seed's curve), error maps and VTU files of a few test predictions
    (seed ``seeds[0]``) into ``out``. An interrupted demo picks up where it
    stopped (finished samples and runs are kept: :func:`finished_run`)."""
    base = copy.deepcopy(config) if config is not None else load_config(overrides=demo_overrides())
    for split in ("train", "eval", "test"):
        make_dataset(base, split)                      # generation happens once, before any timing
    results = []
    for name in models:
        for seed in seeds:
            cfg = copy.deepcopy(base)
            cfg["model"] = {"name": name}
            cfg["train"].update(DEMO_MODEL_SETTINGS.get(name, {}))
            cfg["out"] = os.path.join(out, name, f"seed{seed}")
            cfg["train"]["seed"] = int(seed)
            cfg["train"]["budget"] = float(budget)
            # a point on the curves every sixth of the budget, on a fixed subset of the
            # validation split, for models whose epochs outlast the budget as well
            if cfg["train"]["eval_interval"] is None:
                cfg["train"]["eval_interval"] = float(budget) / DEMO_POINTS
            if cfg["train"]["eval_items"] is None:
                cfg["train"]["eval_items"] = DEMO_EVAL_ITEMS
            cfg["train"]["epochs"] = None              # the budget alone ends each run
            done = finished_run(cfg, log)              # a finished run of an interrupted demo
            if done is not None:
                results.append(dict(done, seed=int(seed)))
                continue
            log(f"== {name}, seed {seed}: training for {budget:.0f} s of wall-clock")
            results.append(dict(run_training(cfg, resume=True, log=log), seed=int(seed)))
    test_set = make_dataset(base, "test", progress=False)
    device = base["train"]["device"]
    dataset_name = f"{base['data']['source']} {base['data']['scene']} ({test_set.task}), {len(seeds)} seed(s)"
    report = write_report(results, out, dataset_name, machine_info(device), error_map=True)
    scenes = [test_set[i] for i in range(min(num_maps, len(test_set)))]
    predictions = {}
    for name in models:
        predictor, _ = predictor_from_checkpoint(os.path.join(out, name, f"seed{seeds[0]}", "best.pt"),
                                                 map_location=device)
        predictions[name] = [predictor.predict(s.to(device)).cpu() for s in scenes]
        for i, s in enumerate(scenes):
            test_set.export(s.cpu(), predictions[name][i], os.path.join(out, "vtu", name))
    plot_error_maps(scenes, predictions, test_set.schema, os.path.join(out, "error_map.png"), units=test_set.units)
    log(f"report written to {os.path.join(out, 'report.md')}")
    return report


# The demo's scenes: 'stamp' (an elasto-plastic tube and a soft insert between two dies: 2 deformable,
# 2 rigid, 5 contacts, displacement, von Mises stress and PEEQ), where the paper says explicit modelling
# matters; 'press' (one plate, one indenter) is the quick option. 64 validation scenes rank checkpoints.
DEMO_SCENES = ("stamp", "press")


def demo_overrides(scene: str = "stamp") -> tuple[str, ...]:
    if scene not in DEMO_SCENES:
        raise ValueError(f"demo: scene must be one of {DEMO_SCENES}, got {scene!r}")
    return ("data.source=simulated", f"data.scene={scene}", "data.task=longtime", "data.num_train=256",
            "data.num_eval=64", "data.num_test=32", "train.batch_size=4", "train.eval_every=2",
            # best.pt on the displacement's own error, as the report leads with it: chosen on
            # the paper's metrics over 8 scenes it was an earlier, worse checkpoint (RESULTS)
            'train.select_on=["displacement"]', "out=runs/demo")
