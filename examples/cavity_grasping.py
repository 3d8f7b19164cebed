r"""Cavity Grasping (paper): long-time prediction (pass --set data.task=rollout for rollout), the paper's settings.

    python examples/cavity_grasping.py --root PATH_TO_PICKLES
    python examples/cavity_grasping.py --root PATH --smoke     # check the setup in seconds
"""
import sys

from _run import main

SETTINGS = [
    "data.source=paper",
    "data.scene=cavity_grasping",
    "data.task=longtime",
    "train.epochs=200",
    "train.batch_size=20",
    "train.optimizer=adam",          # the authors' Adam: weight decay coupled into the gradient
    "train.weight_decay=1e-5",
    "train.min_lr_ratio=0.1",
]

if __name__ == "__main__":
    sys.exit(main(__doc__.splitlines()[0], SETTINGS, needs_root=True))
