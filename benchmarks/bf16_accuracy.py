r"""Does bf16 autocast train to the same accuracy as float32? Trains Unisoma twice on
the same simulated scenes under the same wall-clock budget, float32 and bf16, and
plots both validation curves with their test errors.

    python benchmarks/bf16_accuracy.py --budget 120 --out benchmarks/results/bf16
"""
from __future__ import annotations

import argparse
import copy
import json
import os

from torch_unisoma.config import load_config
from torch_unisoma.demo import demo_overrides
from torch_unisoma.experiment import run_training


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=float, default=120.0)
    parser.add_argument("--out", default="benchmarks/results/bf16", help="where the plot and summary go")
    parser.add_argument("--runs", default="runs/bf16", help="where the two training runs (checkpoints) go")
    parser.add_argument("--set", action="append", default=[])
    args = parser.parse_args()
    base = load_config(None, list(demo_overrides("press")) + ["train.progress=false"] + args.set)
    results = {}
    for name, bf16 in (("fp32", False), ("bf16", True)):
        config = copy.deepcopy(base)
        config["out"] = os.path.join(args.runs, name)
        config["train"].update(bf16=bf16, budget=args.budget)
        results[name] = run_training(config, resume=True, log=lambda m: None)
        r = results[name]
        print(f"{name}: {r['steps']} steps, {r['step_ms']:.1f} ms/step, test {r['metrics']}", flush=True)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for name, r in results.items():
        seconds, error = zip(*[(c["wall_seconds"], c["error"]) for c in r["curve"]])
        ax.plot(seconds, error, marker="o", ms=3, label=f"{name} ({r['step_ms']:.0f} ms/step)")
    ax.set_xlabel("wall-clock of training (s)")
    ax.set_ylabel("validation error (mean relative L2)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    os.makedirs(args.out, exist_ok=True)
    fig.savefig(os.path.join(args.out, "bf16_vs_fp32.png"), dpi=120)
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump({k: {key: v[key] for key in ("steps", "step_ms", "metrics", "curve")} for k, v in results.items()},
                  f, indent=2)


if __name__ == "__main__":
    main()
