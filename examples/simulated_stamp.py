r"""Built-in stamp scenes (MuJoCo): an elasto-plastic tube with a soft insert between two dies; displacement, stress, PEEQ.

    python examples/simulated_stamp.py
    python examples/simulated_stamp.py --smoke     # check the setup in seconds
"""
import sys

from _run import main

SETTINGS = [
    "data.source=simulated",
    "data.scene=stamp",
    "data.task=longtime",
    "data.num_train=128",
    "train.epochs=50",
    "train.batch_size=4",
]

if __name__ == "__main__":
    sys.exit(main(__doc__.splitlines()[0], SETTINGS, needs_root=False))
