from __future__ import annotations

import functools
from typing import Mapping, Sequence

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from ..data.scene import num_scenes
from ..data.schema import SceneSchema
from ..data.validate import MESH_EDGE
from ..nn import EdgeAugmentedSlice, FFN, SliceDecoder, UnisomaProcessor
from ..nn import fast as fast_path
from ..nn import low_memory
from ..nn.init import reset_linear
from ..nn.segment import Segments
from ..utils.checks import check_positive_ints
from .base import SchemaModel
from .inputs import check_node_inputs
from .memory import check_fits
from .partition import ObjectPartition

__all__ = ["Unisoma"]


MEMORY_MODES = ("auto", "default", "low")


class Unisoma(SchemaModel):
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
        fast (bool or FastPath, optional): the shorthand passed down to every layer,
            which then picks its own form (:mod:`torch_unisoma.nn.fast`: folded slice maps,
            stacked rigid and load slices and contacts, blocked FFNs with a recomputed
            GELU); ``False`` runs every layer's equations as written. The thresholds are
            :class:`~torch_unisoma.nn.FastPath`'s fields. (default: ``True``)
        memory (str, optional): ``"default"`` keeps each deformable point's activations
            for the backward pass (fastest on small scenes); ``"low"`` keeps none: the
            points go in blocks of ``block_points`` and the backward pass recomputes them
            (:mod:`torch_unisoma.nn.low_memory`: the same function, about 17 times less
            memory a point, 0.8-1.2 times the time a step; ``benchmarks/RESULTS.md``);
            ``"auto"`` takes the low-memory form for a deformable object of more than
            ``low_memory_from`` points in a batch, and, without autograd (prediction),
            for one of more than ``block_points``. (default: ``"auto"``)
        block_points (int, optional): points per block in the low-memory form.
            (default: ``8192``)
        low_memory_from (int, optional): see ``memory``. (default: ``524288``)

    Shapes:
        - **input:** ``data`` a ``HeteroData`` scene or batch of scenes (see the README)
        - **output:** [N_d, out_channels], in the order of ``data['deformable']``
    """

    config_keys = ("out_channels", "hidden_channels", "num_slices", "heads", "num_layers", "mlp_ratio",
                   "use_edges", "fast", "memory", "block_points", "low_memory_from")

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
        fast: fast_path.FastOption = True,
        memory: str = "auto",
        block_points: int = 8192,
        low_memory_from: int = 1 << 19,
    ) -> None:
        super().__init__()
        schema = self._set_schema(schema, in_channels)
        self.rigid_used = schema.rigid_in_contact
        self.out_channels = out_channels
        self.hidden_channels = hidden_channels
        self.num_slices = num_slices
        self.heads = heads
        self.num_layers = num_layers
        self.mlp_ratio = mlp_ratio
        self.use_edges = use_edges
        self.fast = fast_path.resolve(fast)
        if memory not in MEMORY_MODES:
            raise ValueError(f"Unisoma: memory must be one of {MEMORY_MODES}, got {memory!r}")
        check_positive_ints("Unisoma", out_channels=out_channels, hidden_channels=hidden_channels,
                            num_slices=num_slices, heads=heads, num_layers=num_layers, mlp_ratio=mlp_ratio,
                            block_points=block_points)
        self.memory = memory
        self.block_points = int(block_points)
        self.low_memory_from = int(low_memory_from)

        C, M = hidden_channels, num_slices
        self.deformable_encoders = nn.ModuleList(
            [FFN(self.in_channels["deformable"], 2 * C, C, fast=fast) for _ in schema.deformable]
        )
        self.rigid_encoders = nn.ModuleList([nn.Linear(self.in_channels["rigid"], C) for _ in self.rigid_used])
        self.load_encoders = nn.ModuleList([nn.Linear(self.in_channels["load"], C) for _ in schema.loads])
        self.deformable_slices = nn.ModuleList([EdgeAugmentedSlice(C, M, use_edges, fast=fast)
                                                for _ in schema.deformable])
        self.rigid_slices = nn.ModuleList([EdgeAugmentedSlice(C, M, fast=fast) for _ in self.rigid_used])
        self.load_slices = nn.ModuleList([EdgeAugmentedSlice(C, M, fast=fast) for _ in schema.loads])
        # contact pairs as indices into the deformables followed by the rigids in contact
        solid_slot = {s: s for s in range(schema.num_deformable)}
        solid_slot.update({schema.num_deformable + r: schema.num_deformable + slot
                           for slot, r in enumerate(self.rigid_used)})
        pairs = [(solid_slot[a], solid_slot[b]) for a, b in schema.contact_indices]
        self.processors = nn.ModuleList(
            [UnisomaProcessor(C, schema.num_deformable, pairs, schema.num_loads, heads, mlp_ratio, fast=fast)
             for _ in range(num_layers)]
        )
        self.decoders = nn.ModuleList([SliceDecoder(C, out_channels, mlp_ratio, fast=fast)
                                       for _ in schema.deformable])
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for module in self.children():
            for child in module:
                if isinstance(child, nn.Linear):
                    reset_linear(child)
                else:
                    child.reset_parameters()

    def _reads_rigid(self, schema: SceneSchema) -> bool:
        return bool(schema.rigid_in_contact)   # a rigid in no contact has no encoder

    def _config_fast(self):
        return fast_path.describe(self.fast)

    def _repr_objects(self) -> str:
        return (f"deformable={list(self.schema.deformable)}, "
                f"rigid={[self.schema.rigid[r] for r in self.rigid_used]}, loads={self.schema.num_loads}, "
                f"contacts={self.schema.num_contacts}")

    def _check_input(self, data: HeteroData) -> None:
        """Checks that cost nothing (no device synchronisation)."""
        check_node_inputs(data, self.in_channels, "Unisoma", need_pos=False, dtype=next(self.parameters()).dtype)
        if self.use_edges and (MESH_EDGE not in data.edge_types or "edge_attr" not in data[MESH_EDGE]):
            raise ValueError(
                f"Unisoma.forward: built with use_edges=True but data[{MESH_EDGE!r}] has no edge_index/edge_attr; "
                "apply torch_unisoma.transforms.ObjectKNNGraph"
            )

    def _partition(self, data: HeteroData, node_type: str, num_scenes: int) -> ObjectPartition:
        store = data[node_type]
        return ObjectPartition(store.object_id, getattr(store, "batch", None),
                               self.schema.num_objects(node_type), num_scenes,
                               name=f"Unisoma.forward: data[{node_type!r}].object_id")

    # -- the three stages ---------------------------------------------------------
    def encode_deformable(self, data: HeteroData, part: ObjectPartition, streamed: Sequence[bool]):
        """Per deformable: its tokens [S, M, C], and the function that decodes its final
        tokens into its outputs [N_o, C_out] (from the encoder features and slice weights
        it keeps, or, in the low-memory form, recomputing them from its inputs)."""
        inputs, index = part.split(data["deformable"].x), part.scene_index()
        edges = [(None, None)] * self.schema.num_deformable
        if self.use_edges:
            edges = part.split_edges(data[MESH_EDGE].edge_index, data[MESH_EDGE].edge_attr)
        tokens, decode = [], []
        for o, (encoder, slicer, decoder) in enumerate(zip(self.deformable_encoders, self.deformable_slices,
                                                           self.decoders)):
            ptr = part.scene_ptr(o)
            if streamed[o]:
                points = Segments.of(index[o], ptr)
                edge_segments = Segments(part.edge_sizes[o]) if self.use_edges else None
                tokens.append(low_memory.slice_tokens(encoder, slicer, inputs[o], points, *edges[o],
                                                      edge_segments, self.block_points))
                decode.append(functools.partial(low_memory.decode, encoder, slicer, decoder, u=inputs[o],
                                                points=points, block_points=self.block_points))
                continue
            x = encoder(inputs[o])                                                      # [N_o, C]
            z, w = slicer(x, index[o], *edges[o], ptr=ptr)                              # [S, M, C], [N_o, M]
            tokens.append(z)
            decode.append(functools.partial(decoder, weights=w, x=x, index=index[o], ptr=ptr))
        return tokens, decode

    def encode_linear(self, data: HeteroData, node_type: str, encoders: Sequence[nn.Linear],
                      slices: Sequence[EdgeAugmentedSlice], objects: Sequence[int], num_scenes: int) -> list[Tensor]:
        """Tokens [S, M, C] of each rigid or load object in ``objects`` (its points never
        change), in the form the slices choose (:meth:`EdgeAugmentedSlice.slice_objects`)."""
        part = self._partition(data, node_type, num_scenes)
        inputs, index = part.split(data[node_type].x), part.scene_index()
        return EdgeAugmentedSlice.slice_objects(slices, encoders, [inputs[o] for o in objects],
                                                [index[o] for o in objects], [part.scene_ptr(o) for o in objects])

    def streams(self, num_points: int) -> bool:
        """Whether a deformable object of ``num_points`` points (over the batch) takes
        the low-memory form in this call (see ``memory``)."""
        if self.memory == "default" or num_points == 0:
            return False
        if self.memory == "low":
            return True
        return num_points > (self.low_memory_from if torch.is_grad_enabled() else self.block_points)

    def forward(self, data: HeteroData) -> Tensor:
        self._check_input(data)
        S = num_scenes(data)
        part = self._partition(data, "deformable", S)
        streamed = [self.streams(n) for n in part.object_sizes]
        check_fits(self, part.object_sizes, streamed, data["deformable"].x.device)
        deformable, decode = self.encode_deformable(data, part, streamed)
        rigid = self.encode_linear(data, "rigid", self.rigid_encoders, self.rigid_slices, self.rigid_used, S) \
            if self.rigid_used else []
        loads = self.encode_linear(data, "load", self.load_encoders, self.load_slices,
                                   range(self.schema.num_loads), S) if self.schema.num_loads else []
        for processor in self.processors:
            deformable = processor(deformable, rigid, loads)
        return part.merge([decode_object(z) for decode_object, z in zip(decode, deformable)])

