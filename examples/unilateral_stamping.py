r"""Unilateral Stamping (paper): long-time prediction with 17 dies and 16 loads, the paper's settings.

    python examples/unilateral_stamping.py --root PATH_TO_PICKLES
    python examples/unilateral_stamping.py --root PATH --smoke     # check the setup in seconds
"""
import sys

from _run import main

SETTINGS = [
    "data.source=paper",
    "data.scene=unilateral_stamping",
    "data.task=longtime",
    "train.epochs=100",
    "train.batch_size=1",
    "train.optimizer=adam",          # the authors' Adam: weight decay coupled into the gradient
    "train.weight_decay=1e-5",
    "train.min_lr_ratio=0.1",
]

if __name__ == "__main__":
    sys.exit(main(__doc__.splitlines()[0], SETTINGS, needs_root=True))
