r"""Unilateral Stamping (paper): long-time prediction with 17 dies and 16 loads, the paper's settings.

    python examples/unilateral_stamping.py --root PATH_TO_PICKLES
    python examples/unilateral_stamping.py --root PATH --smoke     # a few items and a tiny model: checks the setup

The same run without Python: python -m torch_unisoma train --config examples/configs/unilateral_stamping.toml
"""
import argparse
import os

from torch_unisoma.datasets import UnilateralStamping
from torch_unisoma.training import TrainConfig, Trainer, build_predictor, evaluate, predictor_from_checkpoint

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--root", required=True, help="folder of the published pickles")
parser.add_argument("--out", default="runs/unilateral_stamping", help="checkpoints (best.pt, last.pt) go here")
parser.add_argument("--smoke", action="store_true", help="one epoch on a few items with a tiny model")
args = parser.parse_args()

# the data (mesh edges: kNN with k=3 within each deformable solid)
splits = {split: UnilateralStamping(args.root, split=split, task="longtime") for split in ("train", "eval", "test")}
if args.smoke:
    splits = {split: dataset[:3] for split, dataset in splits.items()}

# the model: the paper's settings, or a tiny one to check the setup
model = dict(hidden_channels=128, num_slices=32, heads=8, num_layers=2, mlp_ratio=4)
if args.smoke:
    model = dict(hidden_channels=16, num_slices=4, heads=2, num_layers=2, mlp_ratio=2)
predictor = build_predictor("unisoma", splits["train"], model)

# training: the paper's recipe
# optimizer='adam': the authors' Adam, with the weight decay coupled into the gradient
# (AdamW's decoupled decay is this package's default)
config = TrainConfig(recipe="paper", epochs=1 if args.smoke else 100, batch_size=1, optimizer='adam',
                     weight_decay=1e-5, min_lr_ratio=0.1, progress=not args.smoke)
Trainer(predictor, splits["train"], splits["eval"], config, out_dir=args.out, log=print).train()

# test error (relative L2 per solid and quantity) of both checkpoints: best.pt has the lowest
# smoothed validation error, last.pt the final weights (on a small validation split, read both)
for name in ("best.pt", "last.pt"):
    predictor, _ = predictor_from_checkpoint(os.path.join(args.out, name))
    result = evaluate(predictor, splits["test"])
    for solid, metrics in result["metrics"].items():
        print(name, solid, ", ".join(f"{q} {v:.4g}" for q, v in metrics.items()))
