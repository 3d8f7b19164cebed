r"""Normalisation as in the paper: mean and standard deviation per object and per
channel of the inputs, the mesh edge lengths and the targets, accumulated over
the training split. Statistics are buffers, so they move with ``.to()`` and are
saved in the ``state_dict``."""
from __future__ import annotations

import copy
from typing import Callable, Iterable, Mapping, Optional

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from ..data.schema import SceneSchema
from ..data.validate import MESH_EDGE

__all__ = ["SceneNormalizer"]


class SceneNormalizer(nn.Module):
    r"""Per-object, per-channel standardisation of a scene:

    .. math::
        \hat{x}_{o,c} = (x_{o,c} - \mu_{o,c}) / \sigma_{o,c}

    A channel that never varies in the training split (a static tool's zero
    motion) has :math:`\sigma` set to 1, so it maps to 0 instead of dividing by
    zero. Statistics are accumulated in float64.

    Args:
        schema (SceneSchema): the scenes' objects.
        in_channels (dict[str, int]): input widths per node type.
        out_channels (int): target width.
        eps (float, optional): relative floor of :math:`\sigma` against the
            channel's scale; below it :math:`\sigma = 1`. (default: ``1e-7``)
    """

    def __init__(self, schema: SceneSchema, in_channels: Mapping[str, int], out_channels: int,
                 eps: float = 1e-7) -> None:
        super().__init__()
        self.schema = schema
        self.eps = eps
        self.node_types = [t for t in schema.node_types if t in in_channels]
        self.in_channels = {t: int(in_channels[t]) for t in self.node_types}
        self.out_channels = out_channels
        for t in self.node_types:
            self._stat(t, self.schema.num_objects(t), self.in_channels[t])
        self._stat("edge", schema.num_deformable, 1)
        self._stat("target", schema.num_deformable, out_channels)
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    def _stat(self, name: str, objects: int, channels: int) -> None:
        self.register_buffer(f"{name}_mean", torch.zeros(objects, channels))
        self.register_buffer(f"{name}_std", torch.ones(objects, channels))

    # -- fitting --------------------------------------------------------------------
    @torch.no_grad()
    def fit(self, scenes: Iterable[HeteroData],
            reduce: Optional[Callable[[Tensor], Tensor]] = None) -> "SceneNormalizer":
        r"""Accumulates the statistics over ``scenes``. ``reduce`` sums a tensor
        across processes (distributed training), so that every rank ends with
        the statistics of the whole split."""
        widths = {**self.in_channels, "edge": 1, "target": self.out_channels}
        objects = {**{t: self.schema.num_objects(t) for t in self.node_types}, "edge": self.schema.num_deformable,
                   "target": self.schema.num_deformable}
        device = self.target_mean.device
        # every statistic is accumulated (zeros if absent), so that all ranks reduce the same tensors
        sums = {name: [torch.zeros(objects[name], widths[name], dtype=torch.float64, device=device),
                       torch.zeros(objects[name], widths[name], dtype=torch.float64, device=device),
                       torch.zeros(objects[name], 1, dtype=torch.float64, device=device)] for name in widths}
        seen = 0

        def add(name: str, values: Tensor, object_id: Tensor) -> None:
            values = values.double().to(device)
            object_id = object_id.to(device)
            s, q, n = sums[name]
            s.index_add_(0, object_id, values)
            q.index_add_(0, object_id, values * values)
            n.index_add_(0, object_id, torch.ones_like(values[:, :1]))

        for data in scenes:
            seen += 1
            for t in self.node_types:
                add(t, data[t].x, data[t].object_id)
            d = data["deformable"]
            if MESH_EDGE in data.edge_types and "edge_attr" in data[MESH_EDGE]:
                edges = data[MESH_EDGE]
                add("edge", edges.edge_attr, d.object_id[edges.edge_index[1]])
            if "y" in d:
                add("target", d.y, d.object_id)
        if not seen and reduce is None:
            raise ValueError("SceneNormalizer.fit: no scenes to fit")
        for name, (s, q, n) in sums.items():
            if reduce is not None:
                s, q, n = reduce(s), reduce(q), reduce(n)
            if not bool((n > 0).any()):
                continue                   # nothing of this kind in the split: keep mean 0, std 1
            mean = s / n.clamp(min=1)
            var = (q / n.clamp(min=1) - mean * mean).clamp(min=0)
            std = var.sqrt()
            scale = mean.abs().amax(dim=0, keepdim=True).clamp(min=1e-30)
            std = torch.where((std > self.eps * scale) & (n > 0), std, torch.ones_like(std))
            getattr(self, f"{name}_mean").copy_(mean)
            getattr(self, f"{name}_std").copy_(std)
        self.fitted.fill_(True)
        return self

    # -- applying --------------------------------------------------------------------
    def _standardise(self, name: str, values: Tensor, object_id: Tensor, inverse: bool = False) -> Tensor:
        mean = getattr(self, f"{name}_mean").to(values.dtype)[object_id]
        std = getattr(self, f"{name}_std").to(values.dtype)[object_id]
        return values * std + mean if inverse else (values - mean) / std

    def inputs(self, data: HeteroData) -> HeteroData:
        """A shallow copy of ``data`` with normalised ``x`` and mesh ``edge_attr`` (``pos`` is kept)."""
        out = copy.copy(data)      # new stores, same tensors; a Batch stays a Batch
        for t in self.node_types:
            out[t].x = self._standardise(t, data[t].x, data[t].object_id)
        if MESH_EDGE in data.edge_types and "edge_attr" in data[MESH_EDGE]:
            edges = data[MESH_EDGE]
            out[MESH_EDGE].edge_attr = self._standardise("edge", edges.edge_attr, data["deformable"].object_id[edges.edge_index[1]])
        return out

    @torch.no_grad()
    def far_from_training(self, data: HeteroData, sigmas: float = 6.0) -> list[str]:
        r"""Where the inputs of ``data`` lie more than ``sigmas`` standard deviations
        of the training split from its mean, per object and channel, as
        ``"load 'punch' motion z: 9.3 sigma"``; empty when nowhere. A prediction
        there is an extrapolation."""
        names = {"deformable": self.schema.deformable, "rigid": self.schema.rigid, "load": self.schema.loads}
        far = []
        for t in self.node_types:
            store = data[t]
            z = self._standardise(t, store.x.double(), store.object_id).abs()
            worst = torch.zeros(self.schema.num_objects(t), z.size(1), dtype=z.dtype, device=z.device)
            worst = worst.scatter_reduce(0, store.object_id[:, None].expand_as(z), z, "amax")
            for o, c in (worst > sigmas).nonzero().tolist():
                far.append(f"{t} {names[t][o]!r} {_channel_name(t, c)}: {float(worst[o, c]):.1f} sigma")
        return far

    def targets(self, y: Tensor, object_id: Tensor) -> Tensor:
        return self._standardise("target", y, object_id)

    def outputs(self, out: Tensor, object_id: Tensor) -> Tensor:
        """Model outputs (normalised) back to physical units."""
        return self._standardise("target", out, object_id, inverse=True)

    def output_spread(self, sigma: Tensor, object_id: Tensor) -> Tensor:
        """A standard deviation of normalised outputs in physical units."""
        return sigma * self.target_std.to(sigma.dtype)[object_id]

    @property
    def mean_edge_length(self) -> Tensor:
        return self.edge_mean.mean()

    def extra_repr(self) -> str:
        return f"node_types={self.node_types}, out_channels={self.out_channels}, fitted={bool(self.fitted)}"


def _channel_name(node_type: str, c: int) -> str:
    axis = "xyz"
    if node_type == "load":
        return f"{'position' if c < 3 else 'motion'} {axis[c % 3]}" if c < 6 else f"channel {c}"
    return f"coordinate {axis[c]}" if c < 3 else f"input {c - 3}"
