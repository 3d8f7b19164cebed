r"""Built-in grasp scenes (MuJoCo): a hollow cavity squeezed by two jaws, rollout.

    python examples/simulated_grasp.py
    python examples/simulated_grasp.py --smoke     # check the setup in seconds
"""
import sys

from _run import main

SETTINGS = [
    "data.source=simulated",
    "data.scene=grasp",
    "data.task=rollout",
    "data.num_train=128",
    "train.epochs=20",
    "train.batch_size=8",
]

if __name__ == "__main__":
    sys.exit(main(__doc__.splitlines()[0], SETTINGS, needs_root=False))
