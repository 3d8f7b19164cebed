r"""What every example shares: flags, a smoke mode, and one call into the library.

Each example script only states its dataset and the paper's settings; copy one
and edit those lines for your own data.
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(__file__))

PAPER_MODEL = ["model.hidden_channels=128", "model.num_slices=32", "model.heads=8", "model.num_layers=2",
               "model.mlp_ratio=4"]
SMOKE = ["train.epochs=1", "train.batch_size=1", "train.eval_items=2", "train.progress=false",
         "data.num_train=3", "data.num_eval=2", "data.num_test=2", "data.frames=4"]


def main(description: str, settings: list[str], needs_root: bool) -> int:
    from torch_unisoma.config import load_config
    from torch_unisoma.experiment import run_training

    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--root", required=needs_root, default="data",
                        help="folder of the published pickles" if needs_root else "cache of simulated scenes")
    parser.add_argument("--out", default=None, help="run folder (default runs/<script name>)")
    parser.add_argument("--model", default="unisoma", help="unisoma, meshgraphnet or graphsage")
    parser.add_argument("--smoke", action="store_true", help="one epoch on a few items, to check the setup")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    name = os.path.splitext(os.path.basename(sys.argv[0]))[0]
    overrides = list(settings) + [f"data.root={args.root!r}", f"out={(args.out or f'runs/{name}')!r}",
                                  f"model.name={args.model!r}"]
    if args.model == "unisoma":
        overrides += PAPER_MODEL
    if args.smoke:
        overrides += SMOKE
        if args.model == "unisoma":
            overrides += ["model.hidden_channels=16", "model.num_slices=4", "model.heads=2"]
        else:
            overrides += ["model.hidden_channels=16", "model.num_layers=2"]
    result = run_training(load_config(None, overrides + args.set))
    for solid, metrics in result["metrics"].items():
        print(solid, ", ".join(f"{q} {v:.4g}" for q, v in metrics.items()))
    return 0
