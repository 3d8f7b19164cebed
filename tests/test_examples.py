r"""Every example script runs end to end in its smoke mode on tiny data."""
import os
import pickle
import re
import subprocess
import sys

import numpy as np
import pytest

from paper_samples import synthetic_sample
from torch_unisoma.datasets import PAPER_DATASETS

EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "examples")
SCRIPT = {"deforming_plate": "deforming_plate", "cavity_grasping": "cavity_grasping",
          "tissue_manipulation": "tissue_manipulation", "rice_grip": "rice_grip",
          "bilateral_stamping": "bilateral_stamping", "unilateral_stamping": "unilateral_stamping",
          "cavity_extruding": "cavity_extruding"}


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
            pickle.dump([synthetic_sample(layout, rng) for _ in range(2)], f)
    out = run(SCRIPT[name], "--root", str(tmp_path), "--out", str(tmp_path / "run"))
    assert (tmp_path / "run" / "best.pt").exists()
    from torch_unisoma.config import load_config

    longtime = load_config(os.path.join(EXAMPLES, "configs", f"{SCRIPT[name]}.toml"))["data"]["task"] == "longtime"
    for checkpoint in ("best.pt", "last.pt"):                # both are reported
        if longtime:                                         # the test error of each solid
            assert all(f"{checkpoint} {solid} " in out for solid in layout.schema.deformable), out
        else:
            assert f"{checkpoint}: rollout RMSE" in out, out


@pytest.mark.parametrize("config", sorted(os.listdir(os.path.join(EXAMPLES, "configs"))))
def test_every_example_config_is_a_valid_run_configuration(config):
    from torch_unisoma.config import load_config

    loaded = load_config(os.path.join(EXAMPLES, "configs", config))
    script = config.removesuffix(".toml")
    assert os.path.exists(os.path.join(EXAMPLES, f"{script}.py")), "every config has its script"
    assert loaded["data"]["scene"] == SCRIPT.get(script, script.removeprefix("simulated_"))
    assert loaded["model"]["hidden_channels"] == 128 and loaded["train"]["epochs"] >= 20


def test_examples_are_standalone():
    for script in os.listdir(EXAMPLES):
        if script.endswith(".py"):
            source = open(os.path.join(EXAMPLES, script)).read()
            assert "sys.path" not in source and "from _" not in source, script
            per_dataset = os.path.exists(os.path.join(EXAMPLES, "configs", script.replace(".py", ".toml")))
            assert len(source.splitlines()) <= (80 if per_dataset else 130), script


def test_pyg_drop_in_example_trains_both_layers():
    done = subprocess.run([sys.executable, os.path.join(EXAMPLES, "pyg_drop_in.py"), "--steps", "3"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "gcn" in done.stdout and "slice_attention" in done.stdout


@pytest.mark.parametrize("script", ["simulated_press", "simulated_grasp", "simulated_stamp", "simulated_layers"])
def test_simulated_example_smoke(script, tmp_path):
    pytest.importorskip("mujoco")
    out = run(script, "--root", str(tmp_path / "data"), "--out", str(tmp_path / "run"))
    assert (tmp_path / "run" / "best.pt").exists()
    assert all(re.search(rf"^{name}[ :]", out, re.M) for name in ("best.pt", "last.pt")), out


def test_own_simulations_example_smoke(tmp_path):
    pytest.importorskip("mujoco")
    done = subprocess.run([sys.executable, os.path.join(EXAMPLES, "own_simulations.py"), "--smoke",
                           "--folder", str(tmp_path / "runs"), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    import meshio

    vtm = [f for f in os.listdir(tmp_path / "out" / "vtu") if f.endswith(".vtm")]
    assert vtm, done.stdout
    plate = meshio.read(str(tmp_path / "out" / "vtu" / vtm[0].replace(".vtm", "_plate.vtu")))
    assert plate.cells[0].type == "tetra" and "prediction_S" in plate.point_data
    assert plate.points[:, 0].min() > 2.4e7                      # back at the site, in millimetres
    assert (tmp_path / "out" / "report" / "report.md").exists()
    design = meshio.read(str(tmp_path / "out" / "designs" / "run_000_plate.vtu"))    # a new design, no results
    assert design.cells[0].type == "tetra" and design.points[:, 0].min() > 2.4e7
    assert {"prediction_displacement", "prediction_S"} <= set(design.point_data)
    assert not [k for k in design.point_data if k.startswith(("target_", "error_"))]
