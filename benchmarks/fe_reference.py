r"""What the CalculiX family's runs can teach at all: a per-node regressor told the design.

A reference beside the learned surrogates, not a surrogate a user has: an MLP maps each
node of the block to its displacement at the deepest increment from features computed
out of the run's ``design.json`` (which ``fe_family.py`` writes and a user's own runs do
not have): the node's place in the block, its offset from the punch's axis over the
punch's half-width, the block's size, the punch's shape, half-width and depth, the
material and its yield stress. ``--features gap`` adds the node's distance to the punch
(whose bottom sits on the top face at frame 1) and whether it lies under the punch's
footprint, which is where the deck prescribes the punch's motion.

It trains on the manifest's own training split (or its first ``--train-runs`` runs) and
reports the displacement's relative L2 on the test runs as ``train`` and ``evaluate``
report it (pooled over every test node, and the median over test runs of each run's own), so its figures stand beside Unisoma's in ``RESULTS.md``: how far the error
can fall with this many runs, and how it falls with more.

    python benchmarks/fe_reference.py --manifest data/fe_indent/runs.toml --features gap --train-runs 80
"""
from __future__ import annotations

import argparse
import json
import os.path as osp
import statistics
import time

import torch
from torch import Tensor, nn

from torch_unisoma.datasets.files import FileRuns


def node_features(pos: Tensor, design: dict, gap: bool, material: bool = True) -> Tensor:
    r"""[N, F] features of the block's nodes (``pos`` in mm) from the run's design;
    ``material=False`` leaves out the material and its yield stress, which a surrogate
    that sees only the files' points and the punch's motion is not told."""
    lo, hi = pos.min(0).values, pos.max(0).values
    size = hi - lo
    centre = lo[:2] + torch.tensor(design["centre"], dtype=pos.dtype)      # the punch's axis, about the corner
    half, depth = design["half"], design["depth"]
    offset = pos[:, :2] - centre                                               # [N, 2] mm
    ones = torch.ones_like(pos[:, :1])
    columns = [(pos - lo) / size, offset / half, offset.norm(dim=1, keepdim=True) / half,
               (pos[:, :2] - lo[:2]) / 10, (hi[:2] - pos[:, :2]) / 10, (hi[2] - pos[:, 2:3]) / 10,
               ones * half / 10, ones * depth, ones * float(design["shape"] == "round"), size.expand_as(pos) / 40]
    if material:
        columns += [ones * float(design["material"] == "steel"), ones * design["yield"] / 300]
    if gap:
        if design["shape"] == "square":
            outside = (offset.abs() - half).clamp(min=0).norm(dim=1, keepdim=True)   # [N, 1] mm beyond the footprint
        else:
            outside = (offset.norm(dim=1, keepdim=True) - half).clamp(min=0)
        distance = torch.cat([outside, hi[2] - pos[:, 2:3]], dim=1).norm(dim=1, keepdim=True)
        columns += [outside / 5, distance / 5, (outside == 0).to(pos.dtype)]
    return torch.cat(columns, dim=1).float()


def load(manifest: str, split: str, gap: bool, limit: int | None = None,
         cache: str | None = None, material: bool = True) -> list[tuple[Tensor, Tensor]]:
    runs = FileRuns(manifest, split=split, task="longtime", progress=False, root=cache)
    folder = osp.dirname(osp.abspath(manifest))
    out = []
    for i in range(len(runs) if limit is None else min(limit, len(runs))):
        data = runs[i]
        with open(osp.join(folder, runs.run_names[int(data.trajectory)], "design.json")) as f:
            design = json.load(f)
        scale = 1e3                                                            # scenes are in metres
        pos = data["deformable"].pos.double() * scale
        out.append((node_features(pos, design, gap, material), data["deformable"].y[:, :3].float() * scale))
    return out


def relative_l2(model: nn.Module, runs, mean: Tensor, std: Tensor, scale: Tensor) -> float:
    r"""The package's definition: relative L2 pooled over every node of the runs."""
    return errors(model, runs, mean, std, scale)[0]


def errors(model: nn.Module, runs, mean: Tensor, std: Tensor, scale: Tensor) -> tuple[float, float]:
    r"""(pooled over every node of the runs, median over runs of each run's own ratio), as
    ``evaluate`` gives ``metrics`` and ``median_metrics``."""
    with torch.no_grad():
        pairs = [(float((model((x - mean) / std) * scale - y).square().sum()), float(y.square().sum()))
                 for x, y in runs]
    pooled = (sum(e for e, _ in pairs) / sum(t for _, t in pairs)) ** 0.5
    return pooled, statistics.median((e / t) ** 0.5 for e, t in pairs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--manifest", default="data/fe_indent/runs.toml")
    parser.add_argument("--features", choices=["design", "gap"], default="design")
    parser.add_argument("--train-runs", type=int, help="the first N runs of the training split (default: all)")
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-material", action="store_true", help="leave out the material and its yield stress")
    parser.add_argument("--cache", help="where the runs' processed scenes go (default: beside the manifest)")
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()
    torch.manual_seed(args.seed)
    gap = args.features == "gap"
    train = load(args.manifest, "train", gap, args.train_runs, args.cache, not args.no_material)
    test = load(args.manifest, "test", gap, cache=args.cache, material=not args.no_material)
    x, y = torch.cat([a for a, _ in train]), torch.cat([b for _, b in train])
    mean, std, scale = x.mean(0), x.std(0), y.std(0)
    std = torch.where(std > 1e-6, std, torch.ones_like(std))   # a feature the training runs share (one material)
    model = nn.Sequential(nn.Linear(x.size(1), 256), nn.GELU(), nn.Linear(256, 256), nn.GELU(),
                          nn.Linear(256, 256), nn.GELU(), nn.Linear(256, 3))
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimizer, 2e-3, total_steps=args.steps)
    x_hat, y_hat = (x - mean) / std, y / scale
    start = time.perf_counter()
    for step in range(1, args.steps + 1):
        batch = torch.randint(0, len(x_hat), (4096,))                     # nodes drawn from every run
        loss = (model(x_hat[batch]) - y_hat[batch]).square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        schedule.step()
        if step % 1000 == 0 or step == args.steps:
            error = relative_l2(model, test, mean, std, scale)
            print(f"step {step}: loss {loss.item():.4f}, test displacement {error:.3f} "
                  f"({time.perf_counter() - start:.0f} s)", flush=True)
    figures = {"features": args.features, "material": not args.no_material, "train_runs": len(train),
               "test_runs": len(test), "seed": args.seed,
               "steps": args.steps, "test_displacement": relative_l2(model, test, mean, std, scale),
               "test_displacement_median": errors(model, test, mean, std, scale)[1],
               "train_displacement": relative_l2(model, train, mean, std, scale)}
    print(json.dumps(figures))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=1)


if __name__ == "__main__":
    main()
