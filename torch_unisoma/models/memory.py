r"""How much memory a Unisoma call on a scene will take, estimated before it
allocates, so that a scene too large for the machine fails with an error that
names its size instead of the process being killed.

The estimate counts what the call adds to the scene's own tensors: per
deformable point, the activations kept for the backward pass (the default form)
or the point weights and their gradient (the low-memory form), plus one block of
points. The per-point figures are measured (``benchmarks/scale.py``, in
``benchmarks/RESULTS.md``) and scale with the widths of the model.
"""
from __future__ import annotations

import os
from typing import Optional, Sequence

import torch

__all__ = ["SceneTooLarge", "estimate_bytes", "available_bytes", "check_fits", "estimate_graph_bytes",
           "check_graph_fits"]

# below this many deformable points a call is never checked (the check reads /proc)
CHECK_FROM = 100_000
# measured bytes a deformable point at the paper's widths (C=128, M=32, r=4, k=3),
# fp32, in benchmarks/scale.py: a training step in the default form, a prediction
# in the default form
TRAIN_DEFAULT_BYTES = 8_300
PREDICT_DEFAULT_BYTES = 5_800


class SceneTooLarge(MemoryError):
    """A scene needs more memory than the device has free; the message names its
    size, the estimate and what to do."""


def _width_scale(model) -> float:
    """Per-point activations grow with C (1 + r) (the FFNs); 1 at the paper's widths."""
    return model.hidden_channels * (1 + model.mlp_ratio) / (128 * 5)


def estimate_bytes(model, object_sizes: Sequence[int], streamed: Sequence[bool], training: bool) -> int:
    """Bytes a forward (and, ``training``, backward) pass adds for deformable objects
    of ``object_sizes`` points, each in the low-memory form where ``streamed``."""
    M, block = model.num_slices, model.block_points
    per_default = (TRAIN_DEFAULT_BYTES if training else PREDICT_DEFAULT_BYTES) * _width_scale(model)
    total, largest_block = 0.0, 0
    for n, low in zip(object_sizes, streamed):
        if low:
            # the weights w [N, M]; in training about three such tensors at the peak (w, the
            # edges' gradient to it, the gradient autograd hands on), as measured
            total += n * 4 * M * ((3 if training else 1) if model.use_edges else 0)
            largest_block = max(largest_block, min(n, block))
        else:
            total += n * per_default
    return int(total + largest_block * TRAIN_DEFAULT_BYTES * _width_scale(model))


def available_bytes(device: torch.device) -> Optional[int]:
    """Free memory of ``device``: a GPU's free memory, or the host's ``MemAvailable``
    (``None`` where it cannot be read)."""
    if device.type == "cuda":
        free, _ = torch.cuda.mem_get_info(device)
        return free
    if device.type != "cpu":
        return None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _gib(n: float) -> str:
    return f"{n / 2**30:.1f} GiB"


def check_fits(model, object_sizes: Sequence[int], streamed: Sequence[bool], device: torch.device) -> None:
    """Raises :class:`SceneTooLarge` when the call's estimate exceeds the free memory."""
    points = sum(object_sizes)
    if points < CHECK_FROM:
        return
    training = torch.is_grad_enabled()
    need = estimate_bytes(model, object_sizes, streamed, training)
    free = available_bytes(device)
    if free is None or need <= free:
        return
    what = "a training step" if training else "a prediction"
    advice = ""
    if not all(streamed):
        low = estimate_bytes(model, object_sizes, [True] * len(object_sizes), training)
        advice = (f"; the low-memory form (Unisoma(memory='low'), or memory = \"low\" in the [model] "
                  f"section of a configuration) would need about {_gib(low)}")
        if low > free:
            advice += ", still too much: split the scene or use a machine with more memory"
    else:
        advice = "; split the scene, or use a machine with more memory"
    raise SceneTooLarge(f"Unisoma: {what} on {points:,} deformable points needs about {_gib(need)} on "
                        f"{device}, but {_gib(free)} is free{advice}")


# The baselines keep, per layer, activations of every node and edge of their merged graph.
# Floats kept for the backward pass per hidden channel and layer, counted exactly with
# autograd's saved-tensor hooks (benchmarks/RESULTS.md, "The baselines' memory"):
# MeshGraphNet's edge and node MLPs with their layer norms, GraphSAGE's node features
# (its mean aggregation keeps nothing per edge).
GRAPH_SAVED_FLOATS = {"MeshGraphNet": (5.4, 6.2), "GraphSAGE": (2.4, 0.0)}     # (per node, per edge)
# a training step's peak RSS over the saved tensors (gradients, optimizer), as measured
GRAPH_TRAIN_PEAK = 1.4
# estimates below this are not checked (the check reads /proc)
GRAPH_CHECK_FROM = 512 * 2**20


def estimate_graph_bytes(model, num_nodes: int, num_edges: int, training: bool) -> int:
    """Bytes a baseline's forward (and, ``training``, backward) pass adds for a merged
    graph of ``num_nodes`` points and ``num_edges`` edges (mesh and world)."""
    node, edge = GRAPH_SAVED_FLOATS[type(model).__name__]
    per_layer = 4 * model.hidden_channels * (node * num_nodes + edge * num_edges)
    # without autograd only about two layers' activations are alive at once
    return int(GRAPH_TRAIN_PEAK * per_layer * (model.num_layers if training else 2))


def check_graph_fits(model, num_nodes: int, num_edges: int, device: torch.device) -> None:
    """Raises :class:`SceneTooLarge` when a baseline's estimate exceeds the free memory."""
    training = torch.is_grad_enabled()
    need = estimate_graph_bytes(model, num_nodes, num_edges, training)
    if need < GRAPH_CHECK_FROM:
        return
    free = available_bytes(device)
    if free is None or need <= free:
        return
    name = type(model).__name__
    raise SceneTooLarge(
        f"{name}: {'a training step' if training else 'a prediction'} on a graph of {num_nodes:,} points and "
        f"{num_edges:,} edges ({model.num_layers} layers of {model.hidden_channels} channels) needs about "
        f"{_gib(need)} on {device}, but {_gib(free)} is free; fewer layers or channels, a smaller scene, or "
        f"Unisoma, whose memory does not grow with its layers (memory='low': about 0.5 KB a point)")
