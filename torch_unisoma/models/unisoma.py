from __future__ import annotations

from typing import Any, Mapping, Optional

from torch import Tensor, nn
from torch_geometric.data import HeteroData

from ..data.schema import SceneSchema
from ..data.validate import MESH_EDGE
from ..nn import EdgeAugmentedSlice, FFN, ObjectPartition, SliceDecoder, UnisomaProcessor
from ..nn.init import reset_linear
from .inputs import check_node_inputs, needed_node_types

__all__ = ["Unisoma"]


class Unisoma(nn.Module):
    r"""The unified transformer-based solver for multi-solid systems, from
    `"Unisoma: A Unified Transformer-based Solver for Multi-Solid Systems"
    <https://arxiv.org/abs/2506.06021>`_ (ICML 2025).

    Every solid, load and contact is modelled explicitly. Per object: an encoder
    and an :class:`~torch_unisoma.nn.EdgeAugmentedSlice` (deformables with their
    mesh edges) turn points into :math:`M` tokens; ``num_layers`` processors each
    compute a :class:`~torch_unisoma.nn.ContactModule` per contact pair and a
    :class:`~torch_unisoma.nn.DeformationModule` per deformable solid; a
    :class:`~torch_unisoma.nn.SliceDecoder` per deformable maps the tokens back:

    .. math::
        \mathbf{d}^{(0)}_i, w_i = \mathrm{Slice}_i(\mathrm{FFN}_i(\mathbf{u}_i)),\quad
        \mathbf{d}^{(l+1)}_i = \mathrm{Deform}^{(l)}_i\big(\{\mathbf{f}_j\},
            \{\mathrm{Contact}^{(l)}_k(\mathbf{g}_{a_k}, \mathbf{g}_{b_k})\}, \mathbf{d}^{(l)}_i\big)

    By default this computes exactly the authors' function
    (:func:`torch_unisoma.compat.load_reference_state_dict` loads their
    weights). What a scene does not need is left out: no allocation weights
    with one load or one contact; no edge branch with ``use_edges=False``; no
    load or contact term when the schema has none; a rigid solid in no contact
    pair has no encoder (its points are ignored).

    Parameter counts with the paper's settings (``hidden_channels=128,
    num_slices=32, heads=8, num_layers=2, mlp_ratio=4``): deforming plate
    880,900; cavity grasping 1,420,291; bilateral stamping 2,824,458;
    unilateral stamping 5,667,274; cavity extruding 4,108,809.

    Args:
        schema (SceneSchema): the solids, loads and contacts of the scenes.
        in_channels (dict[str, int]): input widths ``{'deformable': C_d,
            'rigid': C_r, 'load': C_f}`` (a key may be left out when the schema
            has no such objects).
        out_channels (int): output width per deformable point.
        hidden_channels (int, optional): token width :math:`C`. (default: ``128``)
        num_slices (int, optional): tokens per object :math:`M`. (default: ``32``)
        heads (int, optional): attention heads. (default: ``8``)
        num_layers (int, optional): processors. (default: ``2``)
        mlp_ratio (int, optional): FFN hidden width over :math:`C`. (default: ``4``)
        use_edges (bool, optional): slice deformables with their mesh edges
            (paper Eq. 1). (default: ``True``)

    Shapes:
        - **input:** ``data`` a ``HeteroData`` scene or batch of scenes (see the README)
        - **output:** [N_d, out_channels], in the order of ``data['deformable']``
    """

    def __init__(
        self,
        schema: SceneSchema,
        in_channels: Mapping[str, int],
        out_channels: int,
        hidden_channels: int = 128,
        num_slices: int = 32,
        heads: int = 8,
        num_layers: int = 2,
        mlp_ratio: int = 4,
        use_edges: bool = True,
    ) -> None:
        super().__init__()
        if isinstance(schema, Mapping):
            schema = SceneSchema.from_dict(schema)
        self.schema = schema
        self.rigid_used = schema.rigid_in_contact
        needed = needed_node_types(schema, in_channels, "Unisoma", rigid_needed=bool(self.rigid_used))
        self.in_channels = {key: int(in_channels[key]) for key in needed}
        self.out_channels = out_channels
        self.hidden_channels = hidden_channels
        self.num_slices = num_slices
        self.heads = heads
        self.num_layers = num_layers
        self.mlp_ratio = mlp_ratio
        self.use_edges = use_edges

        C, M = hidden_channels, num_slices
        self.deformable_encoders = nn.ModuleList(
            [FFN(self.in_channels["deformable"], 2 * C, C) for _ in schema.deformable]
        )
        self.rigid_encoders = nn.ModuleList([nn.Linear(self.in_channels["rigid"], C) for _ in self.rigid_used])
        self.load_encoders = nn.ModuleList([nn.Linear(self.in_channels["load"], C) for _ in schema.loads])
        self.deformable_slices = nn.ModuleList([EdgeAugmentedSlice(C, M, use_edges) for _ in schema.deformable])
        self.rigid_slices = nn.ModuleList([EdgeAugmentedSlice(C, M) for _ in self.rigid_used])
        self.load_slices = nn.ModuleList([EdgeAugmentedSlice(C, M) for _ in schema.loads])
        self.processors = nn.ModuleList(
            [
                UnisomaProcessor(C, schema.num_deformable, schema.contact_indices, schema.num_loads, heads, mlp_ratio)
                for _ in range(num_layers)
            ]
        )
        self.decoders = nn.ModuleList([SliceDecoder(C, out_channels, mlp_ratio) for _ in schema.deformable])
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for module in self.children():
            for child in module:
                if isinstance(child, nn.Linear):
                    reset_linear(child)
                else:
                    child.reset_parameters()

    def config(self) -> dict[str, Any]:
        """The constructor arguments, as plain data (saved with checkpoints)."""
        return {
            "schema": self.schema.to_dict(),
            "in_channels": dict(self.in_channels),
            "out_channels": self.out_channels,
            "hidden_channels": self.hidden_channels,
            "num_slices": self.num_slices,
            "heads": self.heads,
            "num_layers": self.num_layers,
            "mlp_ratio": self.mlp_ratio,
            "use_edges": self.use_edges,
        }

    # -- checks that cost nothing (no device synchronisation) --------------------
    def _check_input(self, data: HeteroData) -> None:
        check_node_inputs(data, self.in_channels, "Unisoma", need_pos=False)
        if self.use_edges and (MESH_EDGE not in data.edge_types or "edge_attr" not in data[MESH_EDGE]):
            raise ValueError(
                f"Unisoma.forward: built with use_edges=True but data[{MESH_EDGE!r}] has no edge_index/edge_attr; "
                "apply torch_unisoma.transforms.ObjectKNNGraph"
            )

    @staticmethod
    def _num_scenes(data: HeteroData) -> int:
        return int(getattr(data, "num_graphs", None) or 1)

    def _partition(self, data: HeteroData, node_type: str, num_objects: int, num_scenes: int) -> ObjectPartition:
        store = data[node_type]
        return ObjectPartition(store.object_id, getattr(store, "batch", None), num_objects, num_scenes)

    # -- the three stages ---------------------------------------------------------
    def encode_points(self, data: HeteroData, node_type: str, encoders, slices, objects, num_objects, num_scenes):
        """Tokens [B, M, C] of each object in ``objects`` (indices into the node type's objects)."""
        part = self._partition(data, node_type, num_objects, num_scenes)
        inputs = part.split(data[node_type].x)
        # rigid and load encoders are linear: folded into the slice (no [N, C] features),
        # all objects of the kind in one pass
        tokens = EdgeAugmentedSlice.stacked_linear(slices, encoders, [inputs[o] for o in objects],
                                                   [part.sizes[o] for o in objects])      # [K, B, M, C]
        return list(tokens.unbind(0))                                                  # K x [B, M, C]

    def encode_deformable(self, data: HeteroData, num_scenes: int):
        part = self._partition(data, "deformable", self.schema.num_deformable, num_scenes)
        inputs = part.split(data["deformable"].x)
        edges = None
        if self.use_edges:
            store = data[MESH_EDGE]
            edges = part.split_edges(store.edge_index, store.edge_attr)
        features, tokens, weights = [], [], []
        for o, (encoder, slicer) in enumerate(zip(self.deformable_encoders, self.deformable_slices)):
            x = encoder(inputs[o])                                                      # [N_o, C]
            if edges is None:
                z, w = slicer(x, part.sizes[o])
            else:
                edge_index, edge_attr, edge_sizes = edges[o]
                z, w = slicer(x, part.sizes[o], edge_index, edge_attr, edge_sizes)
            features.append(x)
            tokens.append(z)                                                            # [B, M, C]
            weights.append(w)                                                           # [N_o, M]
        return part, features, tokens, weights

    def forward(self, data: HeteroData) -> Tensor:
        self._check_input(data)
        num_scenes = self._num_scenes(data)
        part, features, deformable, weights = self.encode_deformable(data, num_scenes)
        rigid: list[Optional[Tensor]] = [None] * self.schema.num_rigid
        if self.rigid_used:
            used = self.encode_points(data, "rigid", self.rigid_encoders, self.rigid_slices,
                                      self.rigid_used, self.schema.num_rigid, num_scenes)
            for r, z in zip(self.rigid_used, used):
                rigid[r] = z
        loads = []
        if self.schema.num_loads:
            loads = self.encode_points(data, "load", self.load_encoders, self.load_slices,
                                       range(self.schema.num_loads), self.schema.num_loads, num_scenes)
        for processor in self.processors:
            deformable = processor(deformable, rigid, loads)
        outputs = [
            decoder(z, w, x, part.sizes[o])
            for o, (decoder, z, w, x) in enumerate(zip(self.decoders, deformable, weights, features))
        ]
        return part.merge(outputs)

    def __repr__(self) -> str:
        return (
            f"{self.__class__.__name__}(deformable={list(self.schema.deformable)}, "
            f"rigid={[self.schema.rigid[r] for r in self.rigid_used]}, loads={self.schema.num_loads}, "
            f"contacts={self.schema.num_contacts}, in_channels={self.in_channels}, "
            f"out_channels={self.out_channels}, hidden_channels={self.hidden_channels}, "
            f"num_slices={self.num_slices}, heads={self.heads}, num_layers={self.num_layers}, "
            f"use_edges={self.use_edges})"
        )
