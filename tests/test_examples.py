r"""Every example script runs end to end in its smoke mode on tiny data."""
import os
import pickle
import subprocess
import sys

import numpy as np
import pytest

from torch_unisoma.datasets import PAPER_DATASETS

EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "examples")
SCRIPT = {"deforming_plate": "deforming_plate", "cavity_grasping": "cavity_grasping",
          "tissue_manipulation": "tissue_manipulation", "rice_grip": "rice_grip",
          "bilateral_stamping": "bilateral_stamping", "unilateral_stamping": "unilateral_stamping",
          "cavity_extruding": "cavity_extruding"}


def tiny_sample(layout, rng):
    """A sample of ``layout`` with a few points per solid, written from the layout's own description."""
    sample, frames = {}, layout.frames or 6
    for solid, key in layout.keys.items():
        deformable = solid in layout.schema.deformable
        n = 12 if deformable else 4
        if layout.kind == "stamping":
            if deformable:
                for stage in ("init", "final"):
                    sample[f"{stage}_{key}_pos"] = rng.normal(size=(n, 3))
                for q in ("stress", "peeq"):
                    sample[f"final_{key}_{q}"] = rng.uniform(0, 1, size=n)
            else:
                sample[key] = rng.normal(size=(n, 3 if solid in layout.static else 6))
        elif solid in layout.static:
            sample[key] = rng.normal(size=(1, 3))
        else:
            sample[key] = rng.normal(size=(frames, n, 3))
    if layout.stress is not None:
        sample[layout.stress[0]] = rng.uniform(0, 1e4, size=(frames, 12))
    return sample


def run(script, *args):
    done = subprocess.run([sys.executable, os.path.join(EXAMPLES, f"{script}.py"), "--smoke", *args],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


@pytest.mark.parametrize("name", sorted(SCRIPT))
def test_paper_example_smoke(name, tmp_path):
    layout = PAPER_DATASETS[name].layout
    rng = np.random.default_rng(0)
    for split in ("train", "eval", "test"):
        with open(tmp_path / f"{name}_dataset_{split}.pkl", "wb") as f:
            pickle.dump([tiny_sample(layout, rng) for _ in range(2)], f)
    out = run(SCRIPT[name], "--root", str(tmp_path), "--out", str(tmp_path / "run"))
    assert layout.schema.deformable[0] in out
    assert (tmp_path / "run" / "result.json").exists()


@pytest.mark.parametrize("script", ["simulated_press", "simulated_grasp", "simulated_stamp", "simulated_layers"])
def test_simulated_example_smoke(script, tmp_path):
    pytest.importorskip("mujoco")
    run(script, "--root", str(tmp_path / "data"), "--out", str(tmp_path / "run"))
    assert (tmp_path / "run" / "best.pt").exists()
