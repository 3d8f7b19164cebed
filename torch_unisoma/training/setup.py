r"""Building a predictor for a dataset: the model from its name, the normaliser
fitted on the training split."""
from __future__ import annotations

from typing import Any, Iterable, Mapping, Optional

import torch

from ..models import MODELS
from ..data.validate import validate_scene
from .distributed import all_reduce_sum, world
from .normalize import SceneNormalizer
from .predictor import Predictor

__all__ = ["build_predictor", "predictor_for"]


def predictor_for(model: str, schema, in_channels: Mapping[str, int], out_channels: int, scenes: Iterable,
                  model_kwargs: Optional[Mapping[str, Any]] = None, seed: int = 0, reduce=None,
                  spread_head: bool = False) -> Predictor:
    r"""``model`` (``'unisoma'``, ``'meshgraphnet'``, ``'graphsage'``, ``'transolver'``) for ``schema``,
    initialised from ``seed``, with a :class:`SceneNormalizer` fitted on ``scenes``
    (``reduce`` sums the statistics across processes); with ``spread_head``, twice as wide,
    the second half of its outputs the prediction's spread (:class:`Predictor`)."""
    if model not in MODELS:
        raise ValueError(f"unknown model {model!r}; choose one of {sorted(MODELS)}")
    torch.manual_seed(seed)
    net = MODELS[model](schema, in_channels, out_channels * (2 if spread_head else 1), **dict(model_kwargs or {}))
    normalizer = SceneNormalizer(schema, in_channels, out_channels).fit(scenes, reduce=reduce)
    predictor = Predictor(net, normalizer, spread_head=spread_head)
    predictor.sync_scales()
    return predictor


def build_predictor(model: str, train_set, model_kwargs: Optional[Mapping[str, Any]] = None,
                    seed: int = 0, spread_head: bool = False) -> Predictor:
    r""":func:`predictor_for` the schema and widths of ``train_set``, the normaliser
    fitted on every item of ``train_set`` (each validated once). Under
    ``torchrun`` each rank reads a share of the items and the sums are reduced
    across ranks, so every rank ends with the single-process statistics."""
    rank, size = world()
    items = (_checked(train_set, i) for i in range(rank, len(train_set), size))
    return predictor_for(model, train_set.schema, train_set.in_channels, train_set.out_channels, items,
                         model_kwargs, seed, reduce=all_reduce_sum if size > 1 else None, spread_head=spread_head)


def _checked(dataset, i: int):
    """Item ``i``, validated against the dataset's schema and widths (every training item is checked once)."""
    data = dataset[i]
    try:
        validate_scene(data, dataset.schema, dataset.in_channels, dataset.out_channels,
                       require_edges=getattr(dataset, "mesh_edges", None) is not None)
    except ValueError as error:
        raise ValueError(f"{type(dataset).__name__} item {i}: {error}") from None
    return data
