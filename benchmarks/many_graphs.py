r"""A batch of many small graphs through `SliceAttention`, against one graph of the same
total size: does the cost grow with the number of graphs?

One forward and backward of `SliceAttention` (with and without the edge branch) on
256 graphs of 20-60 points (PyG's `batch` as the index), given `dim_size` (no host
read) and without it (one host read that checks the ids), and on one graph of the
same number of points, one step of each in turn (the box's speed drifts). Reported: the
median time of `--reps` steps and the number of ATen operators a step dispatches.

    python benchmarks/many_graphs.py
    python benchmarks/many_graphs.py --graphs 1024 --width 128 --slices 32 --heads 8
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from torch_unisoma.nn import SliceAttention
from torch_unisoma.ops import knn_graph


class OperatorCount(TorchDispatchMode):
    def __init__(self) -> None:
        super().__init__()
        self.count = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.count += 1
        return func(*args, **(kwargs or {}))


def batch(num_graphs: int, width: int, one_graph: bool, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    sizes = torch.randint(20, 61, (num_graphs,), generator=g)
    index = torch.repeat_interleave(torch.arange(num_graphs), sizes)
    pos = torch.randn(index.numel(), 3, generator=g)
    edge_index = knn_graph(pos, 3, batch=index)
    edge_attr = (pos[edge_index[0]] - pos[edge_index[1]]).norm(dim=-1, keepdim=True)
    if one_graph:
        index = torch.zeros_like(index)
    return torch.randn(index.numel(), width, generator=g, requires_grad=True), index, edge_index, edge_attr


def make_step(layer, x, index, edges, dim_size):
    def step():
        layer.zero_grad(set_to_none=True)
        x.grad = None
        layer(x, index, *edges, dim_size=dim_size).square().mean().backward()
    return step


def measure(steps: dict, reps: int) -> dict:
    """Median ms and operators of each step, the steps timed one each in turn, so that
    every ratio compares the same moments of a machine whose speed drifts."""
    counts = {}
    for name, step in steps.items():
        for _ in range(3):
            step()
        counter = OperatorCount()
        with counter:
            step()
        counts[name] = counter.count
    times = {name: [] for name in steps}
    for _ in range(reps):
        for name, step in steps.items():
            start = time.perf_counter()
            step()
            times[name].append(time.perf_counter() - start)
    return {name: {"ms": 1e3 * statistics.median(times[name]), "operators": counts[name]} for name in steps}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--graphs", type=int, default=256)
    parser.add_argument("--width", type=int, default=64)
    parser.add_argument("--slices", type=int, default=16)
    parser.add_argument("--heads", type=int, default=4)
    parser.add_argument("--reps", type=int, default=20)
    parser.add_argument("--json", help="also write the rows here")
    args = parser.parse_args()
    torch.manual_seed(0)
    rows = []
    print(f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads, torch {torch.__version__}")
    print("| edges | input | points | ms / step | operators | × one graph |")
    print("|---|---|---|---|---|---|")
    for use_edges in (False, True):
        layer = SliceAttention(args.width, args.width, hidden_channels=args.width, num_slices=args.slices,
                               heads=args.heads, use_edges=use_edges)
        cases = [("one graph", True, 1), (f"{args.graphs} graphs, dim_size", False, args.graphs),
                 (f"{args.graphs} graphs, no dim_size", False, None)]
        steps, points = {}, {}
        for name, one_graph, dim_size in cases:
            x, index, edge_index, edge_attr = batch(args.graphs, args.width, one_graph)
            if one_graph:                    # one graph's edges: the same kNN, all in one instance
                edge_index = knn_graph(torch.randn(x.size(0), 3, generator=torch.Generator().manual_seed(1)), 3)
                edge_attr = torch.rand(edge_index.size(1), 1)
            edges = (edge_index, edge_attr) if use_edges else ()
            steps[name], points[name] = make_step(layer, x, index, edges, dim_size), x.size(0)
        measured = measure(steps, args.reps)
        base = measured["one graph"]["ms"]
        for name, _, _ in cases:
            row = dict(edges=use_edges, input=name, points=points[name], **measured[name])
            row["ratio"] = row["ms"] / base
            rows.append(row)
            print(f"| {'yes' if use_edges else 'no'} | {name} | {row['points']} | {row['ms']:.1f} | "
                  f"{row['operators']} | {row['ratio']:.2f} |", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
