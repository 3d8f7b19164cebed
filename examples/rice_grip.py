r"""Rice Grip (paper): rollout, the paper's settings.

    python examples/rice_grip.py --root PATH_TO_PICKLES
    python examples/rice_grip.py --root PATH --smoke     # check the setup in seconds
"""
import sys

from _run import main

SETTINGS = [
    "data.source=paper",
    "data.scene=rice_grip",
    "data.task=rollout",
    "train.epochs=100",
    "train.batch_size=40",
    "train.min_lr_ratio=0.2",
    "train.noise_std=1e-3",
]

if __name__ == "__main__":
    sys.exit(main(__doc__.splitlines()[0], SETTINGS, needs_root=True))
