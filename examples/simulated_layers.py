r"""Built-in layers scenes (MuJoCo): three layers squeezed by four grippers and released, rollout.

    python examples/simulated_layers.py
    python examples/simulated_layers.py --smoke     # check the setup in seconds
"""
import sys

from _run import main

SETTINGS = [
    "data.source=simulated",
    "data.scene=layers",
    "data.task=rollout",
    "data.num_train=64",
    "train.epochs=20",
    "train.batch_size=8",
]

if __name__ == "__main__":
    sys.exit(main(__doc__.splitlines()[0], SETTINGS, needs_root=False))
