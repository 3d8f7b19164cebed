r"""Predictions a person can look at, from a configuration and a checkpoint: VTU files
ParaView opens, for a split's scenes (:func:`export_predictions`), its rollouts as time
series (:func:`export_rollouts`), and new designs of your own runs without results
(:func:`predict_designs`); your own runs' go onto their original meshes."""
from __future__ import annotations

import json
import os
import warnings
from typing import Callable, Optional, Sequence

import torch

from .data.quantity import Quantity
from .data.units import unit_name
from .datasets import make_dataset
from .datasets.manifest import read_manifest
from .datasets.run_files import original_meshes, with_file_frame
from .datasets.run_reader import read_run, target_frame
from .datasets.scenes import scene_from_frames, trajectory_length
from .experiment import calibrated_spread
from .io import default_quantities, export_scene, write_pvd
from .training import evaluate_rollout, predictor_from_checkpoint
from .training.checkpoint import check_mesh_edges
from .training.engineering import EngineeringErrors
from .training.rollout import rollout_steps
from .transforms import ObjectKNNGraph
from .utils.atomic import atomic_path
from .utils.progress import progress_bar

__all__ = ["export_predictions", "RolloutWriter", "export_rollouts", "predict_designs"]


def export_predictions(config: dict, checkpoint, directory: str, split: str = "test",
                       limit: Optional[int] = None, progress: bool = False) -> list[str]:
    r"""Writes the checkpoint's predictions on ``split`` as VTU files ParaView opens
    (see :func:`torch_unisoma.io.export_scene`): for a dataset of your own runs
    onto each solid's original mesh, cells and numbering; otherwise onto the scene
    points (and the simulated scenes' tetrahedra). ``checkpoint`` is a path (or several:
    an ensemble), or a fitted model with ``predict`` such as the engineer's
    :class:`~torch_unisoma.training.ReducedOrderModel`. ``progress`` shows a bar of
    scenes (on a terminal). Returns the paths written."""

    device = config["train"]["device"]
    dataset = make_dataset(config, split, progress=False)
    if hasattr(checkpoint, "predict"):
        predictor, device = checkpoint, "cpu"          # the ROM predicts with numpy, on the CPU
    else:
        predictor, _ = predictor_from_checkpoint(checkpoint, map_location=device, dataset=dataset)
        calibrated_spread(predictor, config)         # an ensemble's std_* as the validation runs scaled it
    written = []
    count = len(dataset) if limit is None else min(limit, len(dataset))
    for i in progress_bar(range(count), progress, "writing", "scene"):
        data = dataset[i]
        prediction, spread = _predict(predictor, data.to(device))
        written += dataset.export(data.cpu(), prediction, directory, spread=spread)
    return written


def _predict(predictor, data) -> tuple:
    r"""``(prediction, spread)`` on the CPU; the spread is ``None`` but for an ensemble."""
    if hasattr(predictor, "predict_with_spread"):
        mean, spread = predictor.predict_with_spread(data)
        return mean.cpu(), spread.cpu()
    return predictor.predict(data).cpu(), None


def _confidence_line(name: str, prediction, spread, data, solids, quantities, units: str) -> str:
    r"""How sure the predictor is of one design: each quantity's largest and mean 2σ per
    solid, in the file's units (displacements) or the field's, and as a share of the
    quantity's largest predicted value (which needs no unit)."""
    store = data["deformable"]
    scale = float(data.length_scale) if getattr(data, "length_scale", None) is not None else 1.0
    parts = []
    for o, solid in enumerate(solids):
        mine = store.object_id.cpu() == o
        for q in quantities:
            cols = list(q.columns)
            sigma = spread[mine][:, cols].double().norm(dim=1)
            largest, peak = 2 * float(sigma.max()), float(prediction[mine][:, cols].double().norm(dim=1).max())
            unit = f" {units}" if q.name == "displacement" else ""
            factor = 1.0 / scale if q.name == "displacement" else 1.0
            share = f"{100 * largest / peak:.0f} % of its largest predicted value; " if peak > 0 else ""
            parts.append(f"{solid} {q.name} ±{largest * factor:.3g}{unit} at most "
                         f"({share}mean ±{2 * float(sigma.mean()) * factor:.3g}{unit}; 2σ)")
    return f"design {name!r}, how sure: " + "; ".join(parts)


def _write_rollout(directory: str, name: str, schema, frame: Callable[[int], object], steps, quantities,
                   **cells) -> list[str]:
    r"""One rollout as ``{name}.pvd`` over a ``.vtm`` per frame, on the frame-0 mesh:
    ``frame(t)`` is the scene at frame t (its tools; its true positions and other
    quantities there where it has targets), ``steps`` what
    :func:`~torch_unisoma.training.rollout.rollout_steps` yields. Displacements are
    written from frame 0; the other quantities as they are at each frame (at frame 0,
    the start, the truth where there is one)."""
    steps = list(steps)
    rest = frame(0)["deformable"].pos
    width = steps[0][1].size(1)
    written, frames = [], []
    for t in range(len(steps) + 1):
        data = frame(t)
        store = data["deformable"]
        truth = torch.cat([store.pos - rest, store.y[:, 3:]], dim=1) if "y" in store else None
        if t:
            positions, output, _ = steps[t - 1]
            prediction = torch.cat([positions.cpu() - rest, output[:, 3:].cpu()], dim=1)
        else:
            start = truth[:, 3:] if truth is not None else torch.full((len(rest), width - 3), float("nan"))
            prediction = torch.cat([torch.zeros_like(rest), start], dim=1)
        store.pos = rest
        if truth is not None:
            store.y = truth
        paths = export_scene(data, schema, directory, prediction, quantities, stem=f"{name}_frame{t:03d}", **cells)
        frames.append((t, os.path.basename(paths[-1])))
        written += paths
    return written + [write_pvd(os.path.join(directory, f"{name}.pvd"), frames)]


class RolloutWriter:
    r"""Writes rollouts of ``dataset`` as they are computed: hand it to
    :func:`~torch_unisoma.training.evaluate_rollout` as ``each``, so that the
    trajectories are rolled out once for their error and their files. The first
    ``limit`` trajectories are written (all by default); :attr:`written` lists the paths."""

    def __init__(self, dataset, directory: str, split: str = "test", limit: Optional[int] = None) -> None:
        self.dataset, self.directory, self.split, self.limit = dataset, directory, split, limit
        self.written: list[str] = []

    def __call__(self, i: int, steps: list) -> None:
        if self.limit is not None and i >= self.limit:
            return
        dataset, sample = self.dataset, self.dataset.samples[i]
        cells = {"meshes": dataset.meshes(i)} if hasattr(dataset, "meshes") else {"tets": sample.get("tets")}
        self.written += _write_rollout(self.directory, sample.get("name", f"{self.split}{i:03d}"), dataset.schema,
                                       lambda t: dataset.frame(i, t), steps, dataset.quantities, **cells)


def export_rollouts(config: dict, checkpoint: str, directory: str, split: str = "test",
                    limit: Optional[int] = None) -> list[str]:
    r"""Rolls the checkpoint out over each trajectory of ``split`` (the first ``limit``)
    and writes it as a time series ParaView plays: ``{trajectory}.pvd`` over one
    ``.vtm`` per frame (0 to the last), with ``prediction_displacement`` and
    ``target_displacement`` from frame 0 and ``error_displacement`` (their difference's
    norm) on the frame-0 mesh (*Warp By Vector* moves it), every other quantity
    (``prediction_stress``, ``target_stress``, ...) as it is at that frame, and the
    tools where they are then. A dataset of your own runs writes onto each solid's original mesh,
    the simulated scenes onto their tetrahedra. Returns the paths written."""
    device = config["train"]["device"]
    dataset = make_dataset(config, split, task="rollout", progress=False)
    predictor, _ = predictor_from_checkpoint(checkpoint, map_location=device, dataset=dataset)
    writer = RolloutWriter(dataset, directory, split, limit)
    evaluate_rollout(predictor, dataset, device, max_trajectories=limit, each=writer)
    return writer.written


def predict_designs(config: dict, checkpoint: str, folders: Sequence[str], directory: str,
                    task: Optional[str] = None, progress: bool = False,
                    log: Optional[Callable[[str], None]] = None) -> list[str]:
    r"""Predicts new designs: run folders laid out as the manifest of ``config``
    (``data.source = "files"``) says, without results. Each solid is read at its
    input frame, the tools along their motion (:func:`~torch_unisoma.datasets.run_reader.read_run`
    with ``design=True``), and the predictions go onto each solid's original mesh,
    numbering and units: ``{run}.vtm`` of the target frame for ``task='longtime'``,
    ``{run}.pvd`` over every frame for ``'rollout'`` (default: the configuration's
    task, else the manifest's first). A design whose inputs lie more than 6 standard
    deviations of the training runs from their mean (a tool pressed far deeper, a
    solid far larger) is warned about, naming the object and channel. ``progress``
    shows a bar of designs (on a terminal).

    A design folder that has its results after all (a run kept back from training, or
    one solved since) is also scored, long-time task: the engineer's errors of its
    prediction (:mod:`~torch_unisoma.training.engineering`: displacement relative L2, the
    largest nodal error in the files' units, peak errors) go to ``errors.json`` in
    ``directory`` and, one line a design, to ``log``. Returns the paths written."""
    if config["data"]["source"] != "files":
        raise ValueError(f"predict: new designs are read by the manifest of data.source = \"files\", "
                         f"but this configuration's data.source is {config['data']['source']!r}")
    missing = [folder for folder in folders if not os.path.isdir(folder)]
    if missing:
        raise FileNotFoundError(f"predict: run folder(s) {missing} do not exist")
    manifest = read_manifest(config["data"]["manifest"])
    task = task or config["data"]["task"] or manifest["samples"]["task"][0]
    if task not in manifest["samples"]["task"]:
        raise ValueError(f"predict: task {task!r} is not one of the manifest's {list(manifest['samples']['task'])}")
    schema = manifest["schema"]
    device = config["train"]["device"]
    predictor, payload = predictor_from_checkpoint(checkpoint, map_location=device, schema=schema)
    check_mesh_edges(payload, config["data"]["k"] or None, checkpoint)
    calibrated_spread(predictor, config)
    predictor.eval()
    saved = payload["progress"].get("quantities")
    width = predictor.normalizer.out_channels
    quantities = tuple(Quantity(n, tuple(c)) for n, c in saved) if saved else default_quantities(width)
    knn = ObjectKNNGraph(config["data"]["k"]) if config["data"]["k"] else None
    written, errors = [], {}
    for folder in progress_bar(folders, progress, "predicting", "design"):
        name = os.path.basename(os.path.normpath(folder))
        item = read_run(manifest, name, folder, design=True)
        sample = item["sample"]
        given, taken = item["info"]["in_channels"]["deformable"], predictor.normalizer.in_channels["deformable"]
        if given != taken:
            raise ValueError(f"predict: run {name!r}: the checkpoint takes {taken} input channels per point, "
                             f"the design gives {given} (its coordinates and the manifest's inputs)")
        meshes = original_meshes(item["meshes"], sample, schema, payload["progress"].get("cell_fields"))

        def scene(t: int, target: int, edges: Optional[ObjectKNNGraph] = None):
            data = with_file_frame(scene_from_frames(schema, sample, t, target, edges), sample, manifest)
            del data["deformable"].y                      # a design has no results
            return data

        def warn_if_far(scenes) -> None:
            far = sorted({where for data in scenes for where in predictor.normalizer.far_from_training(data)})
            if far:
                warnings.warn(f"predict: design {name!r} lies outside the training runs ({', '.join(far)} from "
                              "their mean): the prediction extrapolates and may be far off", RuntimeWarning)

        if task == "longtime":
            data = scene(0, target_frame(manifest, sample), knn)
            warn_if_far([data])
            prediction, spread = _predict(predictor, data.to(device))
            written += export_scene(data.cpu(), schema, directory, prediction, quantities, stem=name, meshes=meshes,
                                    spread=spread)
            if spread is not None and log is not None:
                log(_confidence_line(name, prediction, spread, data.cpu(), schema.deformable, quantities,
                                     unit_name(float(manifest["runs"]["length_scale"]))))
            known = _known_errors(manifest, name, folder, data, prediction, quantities)
            if known is not None:
                errors[name] = known
                if log is not None:
                    log(_error_line(name, known, unit_name(float(manifest["runs"]["length_scale"]))))
            continue
        # no edges here: the rollout builds them from its own positions at every step
        steps = [scene(t, t + 1) for t in range(trajectory_length(sample) - 1)]
        warn_if_far(steps)          # the tools' path; the solids' later positions are the model's own
        written += _write_rollout(directory, name, schema, lambda t: scene(t, t),
                                  rollout_steps(predictor, steps, knn, device), quantities, meshes=meshes)
    if errors:
        path = os.path.join(directory, "errors.json")
        with atomic_path(path) as tmp, open(tmp, "w") as f:
            json.dump({"units": unit_name(float(manifest["runs"]["length_scale"])), "designs": errors}, f, indent=2)
        written.append(path)
    return written


def _known_errors(manifest: dict, name: str, folder: str, design, prediction, quantities) -> Optional[dict]:
    r"""The engineer's errors of ``prediction`` against the folder's own results, per solid, or
    ``None`` where the folder has no results to compare with (a true new design)."""
    try:
        sample = read_run(manifest, name, folder)["sample"]
    except (ValueError, FileNotFoundError, ImportError):       # no results: nothing to score against
        return None
    schema = manifest["schema"]
    truth = with_file_frame(scene_from_frames(schema, sample, 0, target_frame(manifest, sample)), sample, manifest)
    store = truth["deformable"]
    if store.num_nodes != design["deformable"].num_nodes or store.y.size(1) != prediction.size(1):
        return None                                             # another mesh than the design's
    errors = EngineeringErrors(schema.deformable, quantities)
    errors.update(prediction, store.y, store.object_id, None, truth.length_scale)
    return errors.result()[0]


def _error_line(name: str, errors: dict, units: str) -> str:
    parts = [f"{solid} displacement {e['displacement']:.3g} (relative L2), max {e['displacement_max']:.3g} {units}, "
             f"peak {100 * e['displacement_peak']:.1f} % off" for solid, e in errors.items() if "displacement" in e]
    return f"design {name!r} has results: " + ("; ".join(parts) or "no solid moves")
