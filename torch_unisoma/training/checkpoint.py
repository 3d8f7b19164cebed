r"""Checkpoints that rebuild themselves: model class, constructor kwargs (with the
schema), normaliser, optimizer and progress in one file, written atomically."""
from __future__ import annotations

import json
import os
import warnings
from typing import Any, Optional

import torch

from ..data.schema import SceneSchema
from ..models import MODELS
from .ensemble import Ensemble
from .normalize import SceneNormalizer
from .predictor import Predictor
from ..utils.atomic import atomic_path

__all__ = ["save_checkpoint", "load_checkpoint", "predictor_from_checkpoint", "check_same_model",
           "check_mesh_edges", "mesh_edges_k", "dataset_record", "run_checkpoints", "ENSEMBLE_FILE", "CHECKPOINT_FORMAT"]

CHECKPOINT_FORMAT = 1


def save_checkpoint(path: str, predictor: Predictor, optimizer: Optional[torch.optim.Optimizer] = None,
                    **progress: Any) -> str:
    """Writes ``path`` through a temporary file and a rename, so that a crash never leaves half a file."""
    model = predictor.model
    name = _model_name(model)
    norm = predictor.normalizer
    payload = {
        "format": CHECKPOINT_FORMAT,
        "model": name,
        "config": model.config(),
        "normalizer": {"in_channels": norm.in_channels, "out_channels": norm.out_channels, "eps": norm.eps},
        "spread_head": predictor.spread_head,
        "state_dict": predictor.state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "progress": progress,
    }
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def _model_name(model) -> str:
    return next(key for key, cls in MODELS.items() if type(model) is cls)


def check_same_model(payload: dict, model, path: str) -> None:
    """Raises ``ValueError`` naming the settings that differ unless the checkpoint
    ``payload`` (read from ``path``) holds a model built as ``model`` is."""
    name, saved, current = _model_name(model), dict(payload["config"]), model.config()
    # a setting newer than the checkpoint is missing from it: it was built with its default
    changed = sorted(k for k in saved if k not in current or saved[k] != current[k])
    if payload["model"] == name and not changed:
        return

    def settings(config: dict) -> str:
        return ", ".join(f"{k}={config.get(k)!r}" if k != "schema" else "another schema" for k in changed)

    raise ValueError(f"{path!r} holds a {payload['model']} with {settings(saved)}, but this run builds a "
                     f"{name} with {settings(current)}; resume with the settings it was trained with, "
                     f"or give this run another out")


def load_checkpoint(path: str, map_location: str = "cpu") -> dict:
    if not os.path.isfile(path):
        raise FileNotFoundError(f"checkpoint {path!r} does not exist")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as error:  # a truncated or foreign file fails deep inside torch's unpickler
        raise ValueError(f"checkpoint {path!r} cannot be read ({type(error).__name__}: {error}); "
                         "it may be truncated: use last.pt or train again") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path!r} is not a torch_unisoma checkpoint (format {CHECKPOINT_FORMAT})")
    return payload


def mesh_edges_k(dataset) -> Optional[int]:
    r"""The ``k`` of a dataset's :class:`~torch_unisoma.transforms.ObjectKNNGraph` mesh
    edges (``dataset.mesh_edges``), ``None`` where it builds none."""
    edges = getattr(dataset, "mesh_edges", None)
    return edges.k if edges is not None else None


def dataset_record(dataset) -> dict:
    r"""What a checkpoint keeps of the set it was trained on, so that it predicts without
    it: the output columns' names (to write a prediction out), the mesh edges' ``k``
    (evaluation and prediction must build them alike) and which targets a user's files
    store on cells (predictions of new designs go there too)."""
    record = {"quantities": [(q.name, list(q.columns)) for q in getattr(dataset, "quantities", ())]}
    if hasattr(dataset, "mesh_edges"):
        record["k"] = mesh_edges_k(dataset)
    if hasattr(dataset, "cell_fields"):
        record["cell_fields"] = dataset.cell_fields
    return record


def _edges(k: Optional[int]) -> str:
    return f"kNN mesh edges with k={k}" if k else "no mesh edges"


def check_mesh_edges(payload: dict, k: Optional[int], path: str) -> None:
    r"""Raises a ``ValueError`` when the data builds other mesh edges (``k`` of
    :class:`~torch_unisoma.transforms.ObjectKNNGraph`, ``None`` for none) than the
    checkpoint in ``path`` was trained on: the model would run, on a graph it never
    saw, and predict something else without a word. Checkpoints that do not record
    their ``k`` (written before it was kept) pass."""
    progress = payload.get("progress") or {}
    if "k" in progress and progress["k"] != k:
        raise ValueError(f"checkpoint {path!r} was trained on {_edges(progress['k'])}, but the data here has "
                         f"{_edges(k)}: set data.k = {progress['k'] or 'false'} (ObjectKNNGraph(k={progress['k']}))")


ENSEMBLE_FILE = "ensemble.json"     # in a run folder of train.ensemble > 1: its members' checkpoints


def run_checkpoints(folder: str):
    r"""What a run folder holds as its trained artifact: the members' checkpoints (a list,
    from ``ensemble.json``, relative to the folder) of an ensemble run, else its ``best.pt``
    (or ``last.pt`` where no evaluation chose one). ``FileNotFoundError`` naming the folder
    where it holds neither."""
    listed = os.path.join(folder, ENSEMBLE_FILE)
    if os.path.exists(listed):
        with open(listed) as f:
            return [os.path.join(folder, p) for p in json.load(f)["members"]]
    for name in ("best.pt", "last.pt"):
        if os.path.exists(os.path.join(folder, name)):
            return os.path.join(folder, name)
    raise FileNotFoundError(f"run folder {folder!r} holds no {ENSEMBLE_FILE}, best.pt or last.pt: "
                            "give a checkpoint that train wrote")


def predictor_from_checkpoint(path, map_location: str = "cpu", schema: Optional[SceneSchema] = None,
                              dataset: Optional[Any] = None) -> tuple[Predictor, dict]:
    r"""Rebuilds the predictor saved in ``path``; several paths (a list, the seeds of one
    experiment) give an :class:`~torch_unisoma.training.ensemble.Ensemble` of them, with the
    first one's payload, and so does one checkpoint with a spread head (an ensemble of one,
    which says how sure it is); a run folder gives what it holds (:func:`run_checkpoints`). With ``schema``, a checkpoint of
    another schema raises a ``ValueError`` naming both; ``dataset`` (one of
    :mod:`torch_unisoma.datasets`) checks its schema and that it builds the mesh
    edges the checkpoint was trained on (:func:`check_mesh_edges`), and warns when
    its items are of another task than the one the checkpoint learnt."""
    if not isinstance(path, (str, os.PathLike)):
        paths = list(path)
        if len(paths) == 1:
            return predictor_from_checkpoint(paths[0], map_location, schema, dataset)
        built = [_rebuild(p, map_location, schema, dataset) for p in paths]
        return Ensemble([predictor for predictor, _ in built]), built[0][1]
    if os.path.isdir(path):
        return predictor_from_checkpoint(run_checkpoints(path), map_location, schema, dataset)
    predictor, payload = _rebuild(path, map_location, schema, dataset)
    return (Ensemble([predictor]) if predictor.spread_head else predictor), payload


def _rebuild(path, map_location: str, schema: Optional[SceneSchema], dataset: Optional[Any]) -> tuple[Predictor, dict]:
    """The one predictor saved in the checkpoint file ``path``, checked as :func:`predictor_from_checkpoint` says."""
    payload = load_checkpoint(path, map_location)
    config = dict(payload["config"])
    saved = SceneSchema.from_dict(config.pop("schema"))
    if dataset is not None:
        schema = dataset.schema
        check_mesh_edges(payload, mesh_edges_k(dataset), path)
        trained = (payload.get("progress") or {}).get("task")
        task = getattr(dataset, "task", None)
        if trained and task and trained != task:   # it runs (same widths), but answers another question
            warnings.warn(f"checkpoint {path!r} was trained for task {trained!r}, and the data here is {task!r} "
                          f"items: its predictions answer the task it learnt", RuntimeWarning, stacklevel=2)
    if schema is not None and saved != schema:
        raise ValueError(f"checkpoint {path!r} is for {saved!r}, but the data has {schema!r}")
    model = MODELS[payload["model"]](saved, **config)
    normalizer = SceneNormalizer(saved, **payload["normalizer"])
    predictor = Predictor(model, normalizer, spread_head=payload.get("spread_head", False))
    predictor.load_state_dict(payload["state_dict"])
    return predictor.to(map_location), payload
