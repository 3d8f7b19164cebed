r"""Built-in stamp scenes (MuJoCo): an elasto-plastic tube with a soft insert between two dies; displacement, stress, PEEQ.

    python examples/simulated_stamp.py
    python examples/simulated_stamp.py --smoke     # a few small scenes and a tiny model: checks the setup

The same run without Python: python -m torch_unisoma train --config examples/configs/simulated_stamp.toml
"""
import argparse
import os

from torch_unisoma.datasets import SimulatedScenes
from torch_unisoma.training import TrainConfig, Trainer, build_predictor, evaluate, predictor_from_checkpoint

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--root", default="data", help="cache of the simulated scenes")
parser.add_argument("--out", default="runs/simulated_stamp", help="checkpoints (best.pt, last.pt) go here")
parser.add_argument("--smoke", action="store_true", help="one epoch on a few items with a tiny model")
args = parser.parse_args()

# the data (mesh edges: kNN with k=3 within each deformable solid)
sizes = {"train": 3, "eval": 2, "test": 2} if args.smoke else {"train": 128, "eval": 32, "test": 32}
frames = 4 if args.smoke else 11
splits = {split: SimulatedScenes(args.root, scene="stamp", split=split, task="longtime", num_samples=n,
                                 frames=frames) for split, n in sizes.items()}

# the model: the paper's settings, or a tiny one to check the setup
model = dict(hidden_channels=128, num_slices=32, heads=8, num_layers=2, mlp_ratio=4)
if args.smoke:
    model = dict(hidden_channels=16, num_slices=4, heads=2, num_layers=2, mlp_ratio=2)
predictor = build_predictor("unisoma", splits["train"], model)

# training: settings for the built-in scenes
config = TrainConfig(epochs=1 if args.smoke else 50, batch_size=2 if args.smoke else 4,
                     progress=not args.smoke)
Trainer(predictor, splits["train"], splits["eval"], config, out_dir=args.out, log=print).train()

# test error (relative L2 per solid and quantity) of both checkpoints: best.pt has the lowest
# smoothed validation error, last.pt the final weights (on a small validation split, read both)
for name in ("best.pt", "last.pt"):
    predictor, _ = predictor_from_checkpoint(os.path.join(args.out, name))
    result = evaluate(predictor, splits["test"])
    for solid, metrics in result["metrics"].items():
        print(name, solid, ", ".join(f"{q} {v:.4g}" for q, v in metrics.items()))
