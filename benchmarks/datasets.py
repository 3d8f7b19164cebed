r"""Data costs: seconds to simulate one sample of each built-in family, and to load
one paper-sized sample of each published layout (the pickle is synthesised here
with the paper's point counts; no dataset is downloaded).

    python benchmarks/datasets.py --json benchmarks/results/datasets.json
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import platform
import tempfile
import time
import warnings

import sys

import numpy as np
import torch

from torch_unisoma.datasets import PAPER_DATASETS

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests"))
from paper_samples import synthetic_sample  # noqa: E402  (the tests' random samples in a paper layout)
from torch_unisoma.datasets.simulated import simulate_sample

# points per object of a paper-sized sample (deformables first), and frames per trajectory
PAPER_SIZES = {
    "deforming_plate": ([1100], [171], 400),
    "cavity_grasping": ([1066], [160, 160], 105),
    "tissue_manipulation": ([300], [62, 1], 105),
    "rice_grip": ([746], [180, 180], 41),
    "bilateral_stamping": ([6000, 4000], [1857, 1857], 2),
    "unilateral_stamping": ([24000, 16000], [553] * 17, 2),
    "cavity_extruding": ([1600, 1200, 1000], [250] * 4, 121),
}


def paper_sample(name: str, rng: np.random.Generator) -> dict:
    layout = PAPER_DATASETS[name].layout
    deformable, rigid, frames = PAPER_SIZES[name]
    return synthetic_sample(layout, rng, dict(zip(layout.schema.solids, deformable + rigid)), frames)


def time_paper(name: str, samples: int = 3) -> dict:
    rng = np.random.default_rng(0)
    cls = PAPER_DATASETS[name]
    with tempfile.TemporaryDirectory() as root:
        with open(os.path.join(root, f"{name}_dataset_train.pkl"), "wb") as f:
            pickle.dump([paper_sample(name, rng) for _ in range(samples)], f)
        start = time.perf_counter()
        dataset = cls(root, task=cls.layout.tasks[0])
        load = (time.perf_counter() - start) / samples
        start = time.perf_counter()
        for i in range(min(5, len(dataset))):
            dataset[i]
        item = (time.perf_counter() - start) / min(5, len(dataset))
        first = dataset[0]          # keep the scene alive: its stores hold only a weak reference to it
        points = int(first["deformable"].num_nodes + first["rigid"].num_nodes)
    return {"dataset": name, "task": cls.layout.tasks[0], "points": points, "load_s_per_sample": load,
            "item_ms": 1e3 * item}


def time_simulation(scene: str, repeats: int = 3) -> dict:
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        sample = simulate_sample(scene, seed=0, split="train", index=i, cell=0.004, steps=100, frames=11, ood=False)
        times.append(time.perf_counter() - start)
    vertices = sum(int(d.shape[1]) for d in sample["deformable"])
    return {"scene": scene, "vertices": vertices, "seconds_per_sample": float(np.median(times))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    sims = [time_simulation(s) for s in ("press", "grasp", "stamp", "layers")]
    for r in sims:
        print(f"simulate {r['scene']:8s} {r['vertices']:5d} vertices  {r['seconds_per_sample']:.2f} s/sample (1 core)")
    loads = [time_paper(n) for n in PAPER_SIZES]
    for r in loads:
        print(f"load {r['dataset']:20s} {r['points']:6d} points  {r['load_s_per_sample']:.3f} s/sample to process, "
              f"{r['item_ms']:.1f} ms per item (with kNN edges)")
    if args.json:
        machine = {"platform": platform.platform(), "cpus": os.cpu_count(), "torch": torch.__version__}
        with open(args.json, "w") as f:
            json.dump({"machine": machine, "simulation": sims, "paper": loads}, f, indent=2)


if __name__ == "__main__":
    main()
