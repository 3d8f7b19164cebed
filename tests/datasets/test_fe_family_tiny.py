r"""A tiny copy of the CalculiX family (``benchmarks/fe_family.py --runs 4 --mesh 6 6 3
--slim``): files as CalculiX and ccx2paraview write them, trained on, evaluated and
written back through the manifest with no Python of the user's."""
import json
import pathlib
import re

import meshio
import numpy as np
import pytest
import torch

from helpers import benchmark_module
from torch_unisoma.cli import main
from torch_unisoma.datasets import FileRuns

FAMILY = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "fe_indent_tiny"


def config(tmp_path) -> str:
    path = tmp_path / "run.toml"
    path.write_text(f'out = "{tmp_path / "run"}"\n[data]\nsource = "files"\nmanifest = "{FAMILY / "runs.toml"}"\n'
                    f'cache = "{tmp_path / "processed"}"\n'
                    '[model]\nname = "unisoma"\nhidden_channels = 16\nnum_slices = 4\nheads = 2\n'
                    '[train]\nrecipe = "small-data"\nepochs = 3\nprogress = false\n')
    return str(path)


def test_the_calculix_runs_read_in_millimetres_at_the_site_with_the_element_stress(tmp_path):
    runs = FileRuns(str(FAMILY / "runs.toml"), split="train", progress=False, root=str(tmp_path))
    assert len(runs) == 2 and runs.units == "mm"
    item = runs[0]
    assert item["deformable"].y.shape == (196, 4)                 # U (3) and MISES, on the 7 x 7 x 4 nodes
    # displacement in metres inside, the deepest indentation about a millimetre
    assert 1e-4 < float(item["deformable"].y[:, :3].norm(dim=1).max()) < 5e-3
    assert float(item["deformable"].y[:, 3].abs().max()) > 0          # the von Mises stress, from cell data
    # the block's modulus and yield stress from each run's deck, at every point, beside its coordinates
    x = item["deformable"].x
    assert x.shape[1] == 5 and float(x[0, 3]) in (70000.0, 210000.0) and 100 < float(x[0, 4]) < 500
    assert torch.equal(x[:, 3:], x[:1, 3:].expand(len(x), 2))


def test_train_evaluate_and_predict_a_calculix_family_from_its_manifest(tmp_path, capsys):
    cfg = config(tmp_path)
    assert main(["train", "--config", cfg]) == 0
    best = str(tmp_path / "run" / "best.pt")
    assert main(["evaluate", "--config", cfg, "--checkpoint", best, "--json", str(tmp_path / "m.json"),
                 "--vtu", str(tmp_path / "vtu")]) == 0
    result = json.loads((tmp_path / "m.json").read_text())
    block = result["metrics"]["block"]
    assert result["units"] == "mm" and 0 < block["displacement_max"] < 10      # in mm, for a ~1 mm indentation
    # the engineer's reference beside it: the runs share one mesh, so a POD + GP of their fields
    rom = result["rom"]
    assert rom["layout"] == {"block": "shared"} and set(rom["metrics"]["block"]) == set(block)
    assert rom["fit_seconds"] > 0 and "shared mesh" in rom["note"]
    # the test run's prediction onto its own hexahedra: run_<n>_frame<target>_block.vtu
    vtu = next(p for p in sorted((tmp_path / "vtu").iterdir()) if p.name.endswith("_block.vtu"))
    mesh = meshio.read(str(vtu))
    original = meshio.read(str(FAMILY / vtu.name.split("_frame")[0] / "job.7.vtu"))
    assert mesh.cells[0].type == "hexahedron" and len(mesh.cells[0].data) == 6 * 6 * 3
    np.testing.assert_array_equal(mesh.points, original.points)           # the site's coordinates, exactly
    assert "prediction_MISES" in mesh.cell_data and "prediction_displacement" in mesh.point_data
    # the ROM's fields of the same scene, on the same cells: its displacement error is the row's
    rom_mesh = meshio.read(str(tmp_path / "vtu" / "rom" / vtu.name))
    np.testing.assert_array_equal(rom_mesh.points, original.points)
    u, true = rom_mesh.point_data["prediction_displacement"], rom_mesh.point_data["target_displacement"]
    assert not np.allclose(u, mesh.point_data["prediction_displacement"])     # not the model's
    assert np.linalg.norm(u - true) / np.linalg.norm(true) == pytest.approx(rom["metrics"]["block"]["displacement"],
                                                                            rel=1e-3)
    # two seeds as an ensemble: their mean, their spread per node, and how far it can be trusted
    assert main(["train", "--config", cfg, "--seed", "1", "--out", str(tmp_path / "seed1")]) == 0
    other = str(tmp_path / "seed1" / "best.pt")
    assert main(["evaluate", "--config", cfg, "--checkpoint", best, "--checkpoint", other, "--json", str(tmp_path / "e.json"),
                 "--vtu", str(tmp_path / "ensemble")]) == 0
    result = json.loads((tmp_path / "e.json").read_text())
    assert 0 <= result["uncertainty"]["block"]["displacement"]["within_2sigma"] <= 1
    assert result["spread_scale"]["block"]["displacement"] > 0        # scaled on the validation run, judged on the test run
    vtu = next(p for p in sorted((tmp_path / "ensemble").iterdir()) if p.name.endswith("_block.vtu"))
    spread = meshio.read(str(vtu)).point_data["std_displacement"]
    assert spread.shape == (196, 1) and (spread >= 0).all() and spread.max() > 0
    assert "ensemble of 2" in capsys.readouterr().out


def test_one_checkpoint_with_a_spread_head_says_how_sure_it_is(tmp_path, capsys):
    cfg = config(tmp_path)
    pathlib.Path(cfg).write_text(pathlib.Path(cfg).read_text() + "spread_head = true\n")
    assert main(["train", "--config", cfg]) == 0
    printed = capsys.readouterr().out
    assert "of the nodal errors within the predicted 2σ" in printed and "the spread scaled on the validation" in printed
    best = str(tmp_path / "run" / "best.pt")
    assert main(["evaluate", "--config", cfg, "--checkpoint", best, "--json", str(tmp_path / "m.json"),
                 "--vtu", str(tmp_path / "vtu")]) == 0
    result = json.loads((tmp_path / "m.json").read_text())
    assert set(result["uncertainty"]["block"]) == {"displacement", "MISES"}
    vtu = next(p for p in sorted((tmp_path / "vtu").iterdir()) if p.name.endswith("_block.vtu"))
    mesh = meshio.read(str(vtu))
    spread = mesh.point_data["std_displacement"]
    assert spread.shape == (196, 1) and (spread > 0).all()             # a spread on every node, from one model
    assert "std_MISES" in mesh.cell_data
    # predict says, per design, how sure it is: the line's largest 2σ is the written field's
    capsys.readouterr()
    assert main(["predict", "--config", cfg, "--checkpoint", best, str(FAMILY / "run_003"),
                 "--vtu", str(tmp_path / "new")]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("design 'run_003', how sure:"))
    written = meshio.read(str(tmp_path / "new" / "run_003_block.vtu")).point_data
    largest = float(re.search(r"block displacement ±([0-9.e+-]+) mm at most \((\d+) % of its largest", line)[1])
    two_sigma = 2 * np.abs(written["std_displacement"]).max()
    assert largest == pytest.approx(two_sigma, rel=5e-3)                   # printed to 3 digits
    share = 100 * two_sigma / np.linalg.norm(written["prediction_displacement"], axis=1).max()
    assert f"({share:.0f} % of its largest predicted value" in line and "block MISES ±" in line


def test_the_reference_regressor_marks_the_nodes_the_deck_moves_with_the_punch(tmp_path):
    family, reference = benchmark_module("fe_family"), benchmark_module("fe_reference")
    runs = FileRuns(str(FAMILY / "runs.toml"), split="train", progress=False, root=str(tmp_path))
    for i in range(len(runs)):
        item = runs[i]
        design = json.loads((FAMILY / runs.run_names[int(item.trajectory)] / "design.json").read_text())
        features = reference.node_features(item["deformable"].pos.double() * 1e3, design, gap=True)
        local, _ = family.block_mesh(design["size"], design["mesh"])
        node = item["deformable"].node_id.numpy()                     # each point's node in the deck
        top = np.isclose(local[node, 2], design["size"][2])
        prescribed = np.isin(node, family.under_punch(local, design))
        assert prescribed.any()
        np.testing.assert_array_equal((features[:, -1].numpy() == 1) & top, prescribed)
        # the distance to the punch is zero exactly there, and grows away from it
        distance = features[:, -2].numpy()
        assert np.allclose(distance[prescribed], 0, atol=1e-6) and (distance[~prescribed] > 0).all()


def test_the_reference_regressor_trains_and_reports_the_test_runs(tmp_path, monkeypatch, capsys):
    reference = benchmark_module("fe_reference")
    out = tmp_path / "figures.json"
    monkeypatch.setattr("sys.argv", ["fe_reference.py", "--manifest", str(FAMILY / "runs.toml"), "--steps", "20",
                                     "--features", "gap", "--cache", str(tmp_path / "processed"),
                                     "--json", str(out)])
    monkeypatch.chdir(tmp_path)
    reference.main()
    figures = json.loads(out.read_text())
    assert figures["train_runs"] == 2 and figures["test_runs"] == 1
    assert 0 < figures["test_displacement"] < 10 and 0 < figures["train_displacement"] < 10


def test_a_manifest_gives_each_run_its_constants_from_its_design_file(tmp_path):
    text = (FAMILY / "runs.toml").read_text().replace('folders = "run_*"', f'folders = "{FAMILY}/run_*"')
    text = "\n".join(line for line in text.splitlines() if not line.startswith(("deck =", "constants =")))
    with_yield = text.replace('targets = ["MISES"]', 'targets = ["MISES"]\nconstants = ["yield", "size"]')
    manifest = tmp_path / "runs.toml"
    manifest.write_text(with_yield)
    with pytest.raises(ValueError, match=r"'solids.block.constants' names \['yield', 'size'\], which no file gives"):
        FileRuns(str(manifest), split="train", progress=False, root=str(tmp_path / "p0"))
    manifest.write_text(with_yield.replace("seed = 0", 'seed = 0\ndesign = "design.json"'))
    with pytest.raises(ValueError, match=r"constant 'size' in .*design.json' must be a finite number"):
        FileRuns(str(manifest), split="train", progress=False, root=str(tmp_path / "p1"))
    manifest.write_text(with_yield.replace("seed = 0", 'seed = 0\ndesign = "design.json"')
                        .replace('"yield", "size"', '"yield", "depth"'))
    runs = FileRuns(str(manifest), split="train", progress=False, root=str(tmp_path / "p2"))
    for i in range(len(runs)):
        item = runs[i]
        design = json.loads((FAMILY / runs.run_names[int(item.trajectory)] / "design.json").read_text())
        x = item["deformable"].x
        assert x.shape[1] == 5                      # the coordinates, then the two constants at every point
        assert torch.allclose(x[:, 3:], torch.tensor([design["yield"], design["depth"]]).expand(len(x), 2))


def test_an_ensemble_run_trains_its_members_in_one_budget_and_is_its_own_checkpoint(tmp_path, capsys):
    cfg = config(tmp_path)
    assert main(["train", "--config", cfg, "--set", "train.ensemble=2"]) == 0
    run = tmp_path / "run"
    members = json.loads((run / "ensemble.json").read_text())["members"]
    assert members == ["member0/best.pt", "member1/best.pt"]
    result = json.loads((run / "result.json").read_text())
    assert [m["seed"] for m in result["members"]] == [0, 1]
    assert [json.loads((run / f"member{k}" / "config.json").read_text())["train"]["seed"] for k in (0, 1)] == [0, 1]
    assert result["steps"] == sum(m["steps"] for m in result["members"])
    scores = result["uncertainty"]["block"]["MISES"]
    assert 0 <= scores["within_2sigma"] <= 1
    # the run folder is the checkpoint: evaluate scores the same ensemble
    assert main(["evaluate", "--checkpoint", str(run), "--json", str(tmp_path / "e.json")]) == 0
    again = json.loads((tmp_path / "e.json").read_text())
    assert again["metrics"]["block"] == pytest.approx(result["metrics"]["block"]) and "uncertainty" in again
    # the members differ (their seeds), and the ensemble is not one of them
    first, second = (m["metrics"]["block"]["displacement"] for m in result["members"])
    assert first != second
    # a rerun keeps the finished members rather than training them again
    capsys.readouterr()
    assert main(["train", "--config", cfg, "--set", "train.ensemble=2", "--resume"]) == 0
    assert capsys.readouterr().out.count("finished before, kept") == 2
    # the report of the run says how far the spread holds
    assert main(["report", str(run), "--out", str(tmp_path / "report")]) == 0
    assert "within 2σ / rank" in (tmp_path / "report" / "report.md").read_text()


def test_the_rom_benchmark_says_where_the_rom_applies_and_how_good_it_is(tmp_path, monkeypatch):
    reference = benchmark_module("rom_reference")
    monkeypatch.setattr(reference, "problem_overrides", lambda problem, manifest: [
        "data.source=files", f"data.manifest={FAMILY / 'runs.toml'}", f"data.cache={tmp_path / 'processed'}"])
    figures = reference.measure("fe", str(FAMILY / "runs.toml"))
    assert figures["applies"] and figures["layout"] == {"block": "shared"}
    assert figures["runs"] == {"train": 2, "eval": 1, "test": 1}
    assert 0 < figures["metrics"]["block"]["displacement"] < 2
