r"""Built-in press scenes (MuJoCo): a plate pressed by an indenter, long-time displacement and stress.

    python examples/simulated_press.py
    python examples/simulated_press.py --smoke     # check the setup in seconds
"""
import sys

from _run import main

SETTINGS = [
    "data.source=simulated",
    "data.scene=press",
    "data.task=longtime",
    "data.num_train=256",
    "train.epochs=50",
    "train.batch_size=4",
]

if __name__ == "__main__":
    sys.exit(main(__doc__.splitlines()[0], SETTINGS, needs_root=False))
