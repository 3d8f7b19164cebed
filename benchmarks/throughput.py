r"""Training throughput (scenes per second) on many small grasp-sized scenes of different sizes.

Ours trains on batches of scenes of different sizes (no padding); the authors'
code needs equal point counts within a batch, so it takes one scene per step.
This box's speed drifts over minutes, so the configurations take turns: every
round times each of them once, and each figure is the median over the rounds.
Every round draws new scenes, so no batch (and no total point count) repeats:
as in training, where a kernel cached for one shape rarely serves the next.

    python benchmarks/throughput.py [--reference PATH] [--batch-sizes 8 16 32] [--steps 6]
                                    [--precisions fp32 bf16] [--rounds 5]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from typing import Callable

import torch

from speed import PAPER, relative_l2


def grasp_scene(g: torch.Generator):
    n = int(torch.randint(950, 1150, (1,), generator=g))
    rigid = [torch.rand(int(torch.randint(140, 180, (1,), generator=g)), 3, generator=g) + 1.0 for _ in range(2)]
    loads = [torch.cat([r, torch.randn(1, 3, generator=g).expand_as(r)], 1) for r in rigid]
    return torch.rand(n, 3, generator=g), rigid, loads, torch.randn(n, 3, generator=g)


def ours(rounds, batch_size: int, precision: str = "fp32") -> Callable[[int], float]:
    """A function that trains on round ``i``'s scenes and returns scenes per second (median step)."""
    from torch_geometric.loader import DataLoader

    from torch_unisoma import SceneSchema, Unisoma, make_scene
    from torch_unisoma.datasets import Quantity
    from torch_unisoma.training.losses import relative_l2_per_group
    from torch_unisoma.transforms import ObjectKNNGraph

    all_columns = Quantity("all", (0, 1, 2))

    schema = SceneSchema(deformable=["cavity"], rigid=["jaw1", "jaw2"], loads=["jaw1", "jaw2"],
                         contacts=[("cavity", "jaw1"), ("cavity", "jaw2")])
    knn = ObjectKNNGraph(3)
    prepare = lambda scenes: [knn(make_scene(schema, [d], r, l, targets=[y])) for d, r, l, y in scenes]
    torch.manual_seed(0)
    model = Unisoma(schema, {"deformable": 3, "rigid": 3, "load": 6}, out_channels=3)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-4, fused=True)
    batches = [list(DataLoader(prepare(scenes), batch_size=batch_size)) for scenes in rounds]
    autocast = torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16")

    def step(batch):
        with autocast:
            pred = model(batch)
        # relative L2 per scene, summed, as the per-scene loss of batch-1 training
        loss = relative_l2_per_group(pred, batch["deformable"].y, batch["deformable"].batch, batch.num_graphs,
                                     [all_columns]).sum()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    step(batches[0][0])
    return lambda i: batch_size / timed(step, batches[i])


def reference(rounds, path: str) -> Callable[[int], float]:
    sys.path.insert(0, path)
    from model.unisoma import Unisoma as ReferenceUnisoma

    from torch_unisoma.ops import knn_graph

    kwargs = dict(PAPER, output_deformable_dim=3, load_num=2, rigid_num=2, deformable_num=1,
                  contact_id=[[0, 1], [0, 2]])
    torch.manual_seed(0)
    model = ReferenceUnisoma(**kwargs)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-4)

    def edges(d):
        ei = knn_graph(d, 3)
        return [((d[ei[0]] - d[ei[1]]).norm(dim=1, keepdim=True)[None], ei.t()[None])]

    # kNN edges built before timing, as ours come from the dataset's transform
    items = [[(d, r, l, y, edges(d)) for d, r, l, y in scenes] for scenes in rounds]

    def step(scene):
        d, r, l, y, e = scene
        out = model([t[None] for t in l], [t[None] for t in r], [d[None]], e)
        loss = relative_l2(out[0][0], y)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    step(items[0][0])
    return lambda i: 1.0 / timed(step, items[i])


def timed(step, items) -> float:
    """Median seconds of ``step`` over ``items``."""
    times = []
    for item in items:
        start = time.perf_counter()
        step(item)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[8, 16, 32])
    parser.add_argument("--steps", type=int, default=6, help="timed steps per round")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--precisions", nargs="+", choices=["fp32", "bf16"], default=["fp32"],
                        help="ours: float32 and/or bf16 autocast (the authors' code runs float32)")
    parser.add_argument("--reference", help="path of a local clone of the authors' Unisoma repository")
    args = parser.parse_args()
    g = torch.Generator().manual_seed(0)
    most = max(args.batch_sizes) * args.steps
    rounds = [[grasp_scene(g) for _ in range(most)] for _ in range(args.rounds)]
    runs = {}
    for p in args.precisions:
        for b in args.batch_sizes:
            runs[f"ours ({p}), batches of {b} scenes of different sizes"] = ours(
                [scenes[: b * args.steps] for scenes in rounds], b, p)
    if args.reference:
        # 4 x steps scenes a round: the same share of the time as one of our configurations
        runs["authors' code (fp32), one scene per step"] = reference(
            [scenes[: 4 * args.steps] for scenes in rounds], args.reference)
    rates = {name: [] for name in runs}
    for i in range(args.rounds):
        for name, run in runs.items():
            rates[name].append(run(i))
    for name, found in rates.items():
        print(f"{name}: {statistics.median(found):.1f} scenes/s (rounds: {', '.join(f'{r:.1f}' for r in found)})")


if __name__ == "__main__":
    main()
