r"""Reading the paper authors' Unisoma checkpoints (their parameter names) into ours.

The authors' model (github.com/therontau0054/Unisoma, MIT) takes its scene as
constructor arguments (``deformable_num``, ``rigid_num``, ``load_num``,
``contact_id``, ...). :func:`schema_from_reference_kwargs` and
:func:`unisoma_from_reference_kwargs` turn those into a :class:`SceneSchema` and
a :class:`~torch_unisoma.Unisoma`; :func:`load_reference_state_dict` renames and
reshapes their weights into that model.
"""
from __future__ import annotations

import re
from typing import Any, Mapping, Optional

import torch
from torch import Tensor

from .data.schema import SceneSchema
from .models.unisoma import Unisoma

__all__ = ["schema_from_reference_kwargs", "unisoma_from_reference_kwargs", "load_reference_state_dict"]

# Parts of a name that translate one to one, applied in order after the prefix.
_ATTENTION = [
    (r"attn_layer\.W_q\.", "attn.lin_q."),
    (r"attn_layer\.W_k\.", "attn.lin_k."),
    (r"attn_layer\.W_v\.", "attn.lin_v."),
    (r"attn_layer\.W_o\.", "attn.lin_out."),
    (r"ln_x\.", "attn.norm_q."),
    (r"ln_y\.", "attn.norm_k."),
    (r"ln_z\.", "attn.norm_v."),
    (r"ffn\.ffn\.fc_pre\.0\.", "ffn.lin1."),
    (r"ffn\.ffn\.fc_post\.", "ffn.lin2."),
    (r"ln_t\.", "norm_ffn."),
]
_SLICE = {
    "temperature_x": "temperature",
    "place_holder_x": "placeholder",
    "temperature_edge": "temperature_edge",
    "place_holder_edge": "placeholder_edge",
    "in_project_x": "lin_x",
    "in_project_fx": "lin_fx",
    "in_project_slice": "lin_slice",
    "in_project_fedge": "lin_edge",
    "project_edge_slice": "lin_edge_slice",
}
_DEFORMATION = [
    (r"loads_allocation\.fc_weight\.", "load_allocation.lin_weight."),
    (r"contact_constraints_allocation\.fc_weight\.", "contact_allocation.lin_weight."),
    (r"contact_constraints_allocation\.fc\.0\.", "contact_allocation.norm."),
    (r"contact_constraints_allocation\.fc\.1\.ffn\.fc_pre\.0\.", "contact_allocation.ffn.lin1."),
    (r"contact_constraints_allocation\.fc\.1\.ffn\.fc_post\.", "contact_allocation.ffn.lin2."),
    (r"ln_load\.", "norm_load."),
    (r"ln_contact_constraint\.", "norm_contact."),
    (r"ln_deformable_solid\.", "norm_solid."),
]
_FFN = [(r"ffn\.fc_pre\.0\.", "lin1."), (r"ffn\.fc_post\.", "lin2.")]


def _sub_first(rest: str, rules: list[tuple[str, str]]) -> str | None:
    for pattern, replacement in rules:
        if re.match(pattern, rest):
            return re.sub("^" + pattern, replacement, rest)
    return None


def schema_from_reference_kwargs(kwargs: Mapping[str, Any]) -> SceneSchema:
    """A schema with generated names (``deformable_0``, ``rigid_0``, ...) for the
    authors' ``deformable_num``/``rigid_num``/``load_num``/``contact_id``.
    The authors do not say which solid moves each load; loads are attributed to
    the rigids in order (the paper's scenes), wrapping around if there are more."""
    deformable = [f"deformable_{i}" for i in range(kwargs["deformable_num"])]
    rigid = [f"rigid_{i}" for i in range(kwargs["rigid_num"])]
    solids = deformable + rigid
    movers = rigid or deformable
    loads = [movers[j % len(movers)] for j in range(kwargs["load_num"])]
    contacts = [(solids[a], solids[b]) for a, b in kwargs["contact_id"]]
    return SceneSchema(deformable=deformable, rigid=rigid, loads=loads, contacts=contacts)


def _structure(schema: SceneSchema) -> tuple:
    """The schema without its names: what the authors' constructor arguments fix."""
    solids = list(schema.deformable) + list(schema.rigid)
    return (len(schema.deformable), len(schema.rigid), len(schema.loads),
            [(solids.index(a), solids.index(b)) for a, b in schema.contacts])


def unisoma_from_reference_kwargs(kwargs: Mapping[str, Any], fast: Any = True,
                                  schema: Optional[SceneSchema] = None, **options: Any) -> Unisoma:
    """Our :class:`~torch_unisoma.Unisoma` computing the same function as the
    authors' ``Unisoma(**kwargs)``. Only ``act='gelu'``, ``bias=False`` and
    ``dropout=0`` (their defaults and the paper's settings) are supported.
    ``schema`` names the solids (a dataset's own schema, for instance
    :class:`~torch_unisoma.datasets.DeformingPlate`'s); it must have the
    kwargs' solids, loads and contact pairs in their order (default: generated
    names, :func:`schema_from_reference_kwargs`). ``fast`` and ``options``
    (``memory``, ``block_points``, ...) are :class:`~torch_unisoma.Unisoma`'s."""
    if kwargs.get("act", "gelu") != "gelu" or kwargs.get("bias", False) or kwargs.get("dropout", 0.0):
        raise ValueError("unisoma_from_reference_kwargs: only act='gelu', bias=False, dropout=0 are supported")
    generated = schema_from_reference_kwargs(kwargs)
    if schema is not None and _structure(schema) != _structure(generated):
        raise ValueError(f"unisoma_from_reference_kwargs: {schema!r} does not have the reference's structure "
                         f"(deformable, rigid, loads, contact pairs by position: {_structure(generated)}, "
                         f"got {_structure(schema)})")
    return Unisoma(
        schema if schema is not None else generated,
        in_channels={
            "deformable": kwargs["input_deformable_dim"],
            "rigid": kwargs["rigid_dim"],
            "load": kwargs["load_dim"],
        },
        out_channels=kwargs["output_deformable_dim"],
        hidden_channels=kwargs["emb_dim"],
        num_slices=kwargs["slice_num"],
        heads=kwargs["attention_heads_num"],
        num_layers=kwargs["processor_num"],
        mlp_ratio=kwargs.get("mlp_ratio", 2),
        use_edges=kwargs["use_edge"],
        fast=fast,
        **options,
    )


def _translate(name: str, rigid_position: Mapping[int, int]) -> str | None:
    """Our parameter name for one of the authors', or ``None`` for a weight our
    model leaves out (a rigid in no contact); raises ``KeyError`` if unknown."""
    m = re.match(r"(load|rigid)_ffn\.(\d+)\.(weight|bias)$", name)
    if m:
        kind, i, leaf = m.group(1), int(m.group(2)), m.group(3)
        if kind == "rigid":
            if i not in rigid_position:
                return None
            i = rigid_position[i]
        return f"{kind}_encoders.{i}.{leaf}"
    m = re.match(r"deformable_ffn\.(\d+)\.(.+)$", name)
    if m:
        rest = _sub_first(m.group(2), _FFN)
        if rest is not None:
            return f"deformable_encoders.{m.group(1)}.{rest}"
    m = re.match(r"(load|rigid|deformable)_slice_blocks\.(\d+)\.([a-z_]+)(\..+)?$", name)
    if m and m.group(3) in _SLICE:
        kind, i = m.group(1), int(m.group(2))
        if kind == "rigid":
            if i not in rigid_position:
                return None
            i = rigid_position[i]
        return f"{kind}_slices.{i}.{_SLICE[m.group(3)]}{m.group(4) or ''}"
    m = re.match(r"processors\.(\d+)\.contact_module\.contact_blocks\.(\d+)\.(.+)$", name)
    if m:
        prefix, rest = f"processors.{m.group(1)}.contacts.{m.group(2)}.", m.group(3)
        if rest.startswith("attention_layer."):
            out = _sub_first(rest[len("attention_layer."):], _ATTENTION)
        else:
            out = _sub_first(rest, [(r"ln_x\.", "norm_a."), (r"ln_y\.", "norm_b.")])
        if out is not None:
            return prefix + out
    m = re.match(r"processors\.(\d+)\.load_module\.load_blocks\.(\d+)\.(.+)$", name)
    if m:
        prefix, rest = f"processors.{m.group(1)}.deformations.{m.group(2)}.", m.group(3)
        if rest.startswith("attention_layer."):
            out = _sub_first(rest[len("attention_layer."):], _ATTENTION)
        else:
            out = _sub_first(rest, _DEFORMATION)
        if out is not None:
            return prefix + out
    m = re.match(r"deformable_deslice_blocks\.(\d+)\.(.+)$", name)
    if m:
        rest = m.group(2)
        if rest == "place_holder":
            return f"decoders.{m.group(1)}.placeholder"
        out = _sub_first(rest, [(r"fc_out\.ffn\.fc_pre\.0\.", "ffn.lin1."), (r"fc_out\.ffn\.fc_post\.", "ffn.lin2.")])
        if out is not None:
            return f"decoders.{m.group(1)}.{out}"
    m = re.match(r"deformable_ffn_out\.(\d+)\.(.+)$", name)
    if m:
        rest = _sub_first(m.group(2), _FFN)
        if rest is not None:
            return f"decoders.{m.group(1)}.head.{rest}"
    raise KeyError(name)


def load_reference_state_dict(model: Unisoma, state_dict: Mapping[str, Tensor]) -> Unisoma:
    r"""Loads a state_dict of the authors' Unisoma (their parameter names) into
    ``model``, which must have been built for the same scene and sizes (for
    instance by :func:`unisoma_from_reference_kwargs`). Every parameter of
    ``model`` must be filled and every reference weight used, except those of
    rigid solids in no contact pair, which our model leaves out. Returns ``model``.

    Raises:
        ValueError: naming the parameters that are unknown, missing or of another shape.
    """
    rigid_position = {r: j for j, r in enumerate(model.rigid_used)}
    ours = model.state_dict()
    converted: dict[str, Tensor] = {}
    unknown = []
    for name, value in state_dict.items():
        try:
            target = _translate(name, rigid_position)
        except KeyError:
            unknown.append(name)
            continue
        if target is None:
            continue
        if target not in ours:
            unknown.append(f"{name} (-> {target}, which this model does not have)")
            continue
        if value.numel() != ours[target].numel():
            raise ValueError(
                f"load_reference_state_dict: {name} has shape {list(value.shape)}, but {target} expects "
                f"{list(ours[target].shape)}; was the model built with the same sizes?"
            )
        converted[target] = value.reshape(ours[target].shape)  # the authors keep [1, 1, C] placeholders
    if unknown:
        raise ValueError(f"load_reference_state_dict: reference weights not understood: {unknown[:8]}")
    missing = sorted(set(ours) - set(converted))
    if missing:
        raise ValueError(f"load_reference_state_dict: no reference weight for {missing[:8]} (a different scene?)")
    with torch.no_grad():
        model.load_state_dict(converted, strict=True)
    return model
