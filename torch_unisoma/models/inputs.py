r"""Input checks shared by the models; they never synchronise with the device."""
from __future__ import annotations

from typing import Mapping, Optional

import torch

from torch_geometric.data import HeteroData

from ..data.schema import SceneSchema

__all__ = ["needed_node_types", "check_node_inputs"]


def needed_node_types(schema: SceneSchema, in_channels: Mapping[str, int], model: str,
                      rigid_needed: bool = True) -> list[str]:
    """The node types a model of ``schema`` reads; raises when ``in_channels`` lacks one."""
    needed = [t for t in schema.node_types if t != "rigid" or rigid_needed]
    for key in needed:
        if key not in in_channels:
            raise ValueError(f"{model}: in_channels needs a width for {key!r} (got {dict(in_channels)})")
    return needed


def check_node_inputs(data: HeteroData, in_channels: Mapping[str, int], model: str, need_pos: bool = True,
                      dtype: Optional[torch.dtype] = None) -> None:
    r"""Node types, widths and fields present, and ``x`` of the model's ``dtype`` (float64
    features from numpy meet float32 weights; autocast mixes them on purpose)."""
    if not isinstance(data, HeteroData):
        raise TypeError(f"{model}.forward: expected a HeteroData scene, got {type(data).__name__}")
    for node_type, width in in_channels.items():
        if node_type not in data.node_types or "x" not in data[node_type]:
            raise ValueError(f"{model}.forward: data[{node_type!r}].x is missing (expected shape [N, {width}])")
        x = data[node_type].x
        if x.dim() != 2 or x.size(1) != width:
            raise ValueError(f"{model}.forward: data[{node_type!r}].x must have shape [N, {width}], got {list(x.shape)}")
        if dtype is not None and x.dtype != dtype and not torch.is_autocast_enabled(x.device.type):
            raise ValueError(f"{model}.forward: data[{node_type!r}].x is {x.dtype}, the model's weights are {dtype}: "
                             f"convert one of them (data[{node_type!r}].x.to({dtype}), or model.to({x.dtype}))")
        if "object_id" not in data[node_type]:
            raise ValueError(f"{model}.forward: data[{node_type!r}].object_id is missing (expected shape [N])")
        if need_pos and node_type != "load" and "pos" not in data[node_type]:
            raise ValueError(f"{model}.forward: data[{node_type!r}].pos is missing (expected shape [N, 3])")
