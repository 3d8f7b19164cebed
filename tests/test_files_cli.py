r"""The command line on a folder of your own runs, and the one-line errors for every file it reads."""
import json
import os
import pickle

import meshio
import numpy as np
import pytest

from cae_runs import write_run, write_runs
from torch_unisoma.cli import main
from torch_unisoma.datasets import FileRuns
from torch_unisoma.io import read_frames


def config(tmp_path, manifest):
    path = tmp_path / "run.toml"
    path.write_text(f'out = "{tmp_path / "run"}"\n[data]\nsource = "files"\nmanifest = "{manifest}"\n'
                    '[model]\nname = "unisoma"\nhidden_channels = 16\nnum_slices = 4\nheads = 2\n'
                    '[train]\nepochs = 2\nbatch_size = 2\nprogress = false\n')
    return str(path)


def test_train_evaluate_export_and_report_from_a_manifest(tmp_path, capsys):
    manifest = write_runs(str(tmp_path / "runs"), 4, 3)
    cfg = config(tmp_path, manifest)
    assert main(["train", "--config", cfg]) == 0
    run = tmp_path / "run"
    result = json.loads((run / "result.json").read_text())
    assert set(result["metrics"]["plate"]) >= {"geometry", "S"}
    vtu = tmp_path / "vtu"
    assert main(["evaluate", "--config", cfg, "--checkpoint", str(run / "best.pt"), "--vtu", str(vtu)]) == 0
    assert "1 scenes written" in capsys.readouterr().out
    plate = meshio.read(str(vtu / "run_003_frame000_plate.vtu"))
    assert plate.cells[0].type == "hexahedron" and "prediction_S" in plate.point_data
    assert main(["rollout", "--config", cfg, "--checkpoint", str(run / "best.pt"),
                 "--vtu", str(tmp_path / "roll")]) in (0, 1)
    assert "RMSE per step" in capsys.readouterr().out
    # the rollout of run_003 as a time series on its original hexahedra, in millimetres at the site
    frames = read_frames("run_003.pvd", str(tmp_path / "roll"), block="plate")
    truth = write_run(str(tmp_path / "again"), 3, frames=3)
    assert len(frames) == 3 and all(f.cells[0][0] == "hexahedron" for f in frames)
    test = FileRuns(manifest, "test", task="rollout", progress=False)
    for t, frame in enumerate(frames):
        np.testing.assert_allclose(frame.points, truth["points"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(frame.point_data["target_displacement"], truth["U"][t], atol=1e-4)
        # the stress as it is at each frame: the cell field S averaged onto the points, and its prediction
        np.testing.assert_allclose(frame.point_data["target_S"][:, 0], test.frame(0, t)["deformable"].y[:, 3],
                                   rtol=1e-5)
        assert np.isfinite(frame.point_data["prediction_S"]).all()
    np.testing.assert_array_equal(frames[0].point_data["prediction_S"], frames[0].point_data["target_S"])  # the start
    assert not np.array_equal(frames[-1].point_data["prediction_S"], frames[-1].point_data["target_S"])
    assert main(["report", str(run), "--out", str(tmp_path / "report")]) == 0
    assert (tmp_path / "report" / "report.md").exists()


def test_a_bad_run_is_one_error_line_and_leaves_no_run_folder(tmp_path, capsys):
    manifest = write_runs(str(tmp_path / "runs"), 4, 3)
    text = open(manifest).read().replace('targets = ["S"]', 'targets = ["PEEQ"]')
    open(manifest, "w").write(text)
    assert main(["train", "--config", config(tmp_path, manifest)]) == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if "reading runs" not in line]
    assert len(err) == 1 and err[0].startswith("error: run 'run_000': solid 'plate':")   # beside the progress bar
    assert "plate_000.vtu" in err[0] and "'PEEQ'" in err[0]
    assert not (tmp_path / "run").exists()


def test_a_truncated_checkpoint_is_one_error_line(tmp_path, capsys):
    manifest = write_runs(str(tmp_path / "runs"), 4, 3)
    cfg = config(tmp_path, manifest)
    assert main(["train", "--config", cfg]) == 0
    best = tmp_path / "run" / "best.pt"
    cut = tmp_path / "cut.pt"
    cut.write_bytes(best.read_bytes()[: os.path.getsize(best) // 2])
    capsys.readouterr()
    assert main(["evaluate", "--config", cfg, "--checkpoint", str(cut), "--json", str(tmp_path / "m.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: checkpoint") and "cut.pt" in err and "truncated" in err
    assert not (tmp_path / "m.json").exists()


def test_a_corrupt_paper_pickle_names_the_file(tmp_path, capsys):
    from torch_unisoma.datasets import DeformingPlate

    good = pickle.dumps([{"a": 1}] * 3)
    (tmp_path / "deforming_plate_dataset_train.pkl").write_bytes(good[:-7] + b"I12x\n." + good[-1:])
    with pytest.raises(ValueError, match=r"deforming_plate_dataset_train.pkl: not a readable pickle"):
        DeformingPlate(str(tmp_path))


def test_a_corrupt_processed_run_or_result_is_one_error_line_naming_it(tmp_path, capsys):
    manifest = write_runs(str(tmp_path / "runs"), 4, 3)
    cfg = config(tmp_path, manifest)
    from torch_unisoma.datasets import FileRuns

    processed = FileRuns(manifest, progress=False).processed_dir
    victim = os.path.join(processed, "run_000.pt")
    with open(victim, "r+b") as f:
        f.truncate(100)
    assert main(["train", "--config", cfg]) == 2
    err = capsys.readouterr().err
    assert "error: processed file" in err and "run_000.pt" in err and "delete it" in err
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "result.json").write_text("{not json")
    assert main(["report", str(tmp_path / "bad"), "--out", str(tmp_path / "rep")]) == 2
    assert "result.json is not a readable result" in capsys.readouterr().err
    assert not (tmp_path / "rep").exists()


def design_of(run, folder):
    r"""``run``'s folder as a new design would come: its plate at frame 0 with no fields, the
    punch and its motion, and no results."""
    import shutil

    os.makedirs(folder)
    plate = meshio.read(str(run / "plate_000.vtu"))
    meshio.write(str(folder / "plate_000.vtu"), meshio.Mesh(plate.points, plate.cells))
    for name in ("punch.stl", "punch.csv"):
        shutil.copy(run / name, folder / name)
    return folder


@pytest.mark.parametrize("task", ["longtime", "rollout"])
def test_predict_a_new_design_as_the_same_run_with_results_is_predicted(tmp_path, capsys, task):
    manifest = write_runs(str(tmp_path / "runs"), 4, 3)
    cfg = config(tmp_path, manifest)
    assert main(["train", "--config", cfg, "--set", f"data.task={task!r}"]) == 0
    best = str(tmp_path / "run" / "best.pt")
    design = design_of(tmp_path / "runs" / "run_003", tmp_path / "designs" / "run_003")
    assert main(["predict", "--config", cfg, "--checkpoint", best, str(design), "--vtu", str(tmp_path / "new"),
                 "--task", task]) == 0
    assert "1 design(s) predicted" in capsys.readouterr().out
    # run_003 with its results, predicted by evaluate / rollout: the design must get the same
    if task == "longtime":
        assert main(["evaluate", "--config", cfg, "--checkpoint", best, "--vtu", str(tmp_path / "known")]) == 0
        known = read_frames("run_003_frame000.vtm", str(tmp_path / "known"), block="plate")
        new = read_frames("run_003.vtm", str(tmp_path / "new"), block="plate")
        fields = ("prediction_displacement", "prediction_S")
    else:
        assert main(["rollout", "--config", cfg, "--checkpoint", best, "--set", "data.task='rollout'",
                     "--vtu", str(tmp_path / "known")]) in (0, 1)
        known = read_frames("run_003.pvd", str(tmp_path / "known"), block="plate")
        new = read_frames("run_003.pvd", str(tmp_path / "new"), block="plate")
        fields = ("prediction_displacement", "prediction_S")
        assert np.isnan(new[0].point_data["prediction_S"]).all()   # frame 0 is the start: a design's stress
        assert not new[0].point_data["prediction_displacement"].any()   # there is unknown, its displacement 0
        known, new = known[1:], new[1:]
    assert len(new) == len(known) == (1 if task == "longtime" else 2)
    for a, b in zip(known, new):
        assert b.cells[0][0] == "hexahedron"
        np.testing.assert_allclose(b.points, a.points)                  # the file's own points, in mm
        assert not [k for k in b.point_data if k.startswith(("target_", "error_"))]   # no results to compare
        for key in fields:
            np.testing.assert_allclose(b.point_data[key], a.point_data[key], rtol=1e-5, atol=1e-6)
        # S is cell data in the runs: the design's goes onto its cells as the run's did
        assert set(b.cell_data) == {"prediction_S"}
        np.testing.assert_allclose(b.cell_data["prediction_S"][0], a.cell_data["prediction_S"][0], rtol=1e-5)
    assert np.abs(new[-1].point_data["prediction_displacement"]).max() > 0


def test_a_design_folder_with_its_results_is_scored_as_evaluate_scores_that_run(tmp_path, capsys):
    manifest = write_runs(str(tmp_path / "runs"), 4, 3)
    cfg = config(tmp_path, manifest)
    assert main(["train", "--config", cfg]) == 0
    best = str(tmp_path / "run" / "best.pt")
    # the test split is run_003 alone: evaluate scores it, predict scores its folder
    assert main(["evaluate", "--config", cfg, "--checkpoint", best, "--json", str(tmp_path / "m.json")]) == 0
    evaluated = json.loads((tmp_path / "m.json").read_text())["metrics"]["plate"]
    capsys.readouterr()
    assert main(["predict", "--config", cfg, "--checkpoint", best, str(tmp_path / "runs" / "run_003"),
                 str(design_of(tmp_path / "runs" / "run_002", tmp_path / "designs" / "run_002")),
                 "--vtu", str(tmp_path / "new")]) == 0
    out = capsys.readouterr().out
    scored = json.loads((tmp_path / "new" / "errors.json").read_text())
    assert scored["units"] == "mm" and list(scored["designs"]) == ["run_003"]    # the true design has no results
    plate = scored["designs"]["run_003"]["plate"]
    for key in ("displacement", "displacement_max", "displacement_peak"):
        assert plate[key] == pytest.approx(evaluated[key], rel=1e-5), key
    assert "design 'run_003' has results: plate displacement" in out and " mm, peak " in out
    assert "run_002" not in out.split("predicted")[0]


def test_a_design_without_its_tool_motion_or_its_folder_is_one_error_line(tmp_path, capsys):
    manifest = write_runs(str(tmp_path / "runs"), 4, 3)
    cfg = config(tmp_path, manifest)
    assert main(["train", "--config", cfg]) == 0
    design = design_of(tmp_path / "runs" / "run_003", tmp_path / "designs" / "still")
    os.remove(design / "punch.csv")
    capsys.readouterr()
    assert main(["predict", "--config", cfg, "--checkpoint", str(tmp_path / "run" / "best.pt"), str(design),
                 "--vtu", str(tmp_path / "new")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: run 'still': tool 'punch':") and "punch.csv" in err and "does not exist" in err
    assert main(["predict", "--config", cfg, "--checkpoint", str(tmp_path / "run" / "best.pt"), str(tmp_path / "nope"),
                 "--vtu", str(tmp_path / "new")]) == 2
    assert capsys.readouterr().err.startswith(f"error: predict: run folder(s) ['{tmp_path / 'nope'}'] do not exist")


def test_a_design_outside_the_training_runs_is_warned_about(tmp_path, recwarn):
    manifest = write_runs(str(tmp_path / "runs"), 4, 3)
    cfg = config(tmp_path, manifest)
    assert main(["train", "--config", cfg]) == 0
    best = str(tmp_path / "run" / "best.pt")
    usual = design_of(tmp_path / "runs" / "run_000", tmp_path / "designs" / "usual")     # a training run's
    deep = design_of(tmp_path / "runs" / "run_000", tmp_path / "designs" / "deep")
    motion = np.loadtxt(deep / "punch.csv", delimiter=",")
    np.savetxt(deep / "punch.csv", 10 * motion, delimiter=",")                # pressed ten times as deep
    recwarn.clear()
    assert main(["predict", "--config", cfg, "--checkpoint", best, str(usual), "--vtu", str(tmp_path / "new")]) == 0
    assert not [w for w in recwarn if "outside the training runs" in str(w.message)]
    with pytest.warns(RuntimeWarning, match=r"design 'deep' lies outside the training runs \(.*load 'punch' "
                                            r"motion z: [0-9.]+ sigma.*\): the prediction extrapolates"):
        assert main(["predict", "--config", cfg, "--checkpoint", best, str(deep), "--vtu", str(tmp_path / "new")]) == 0


def test_a_checkpoint_brings_its_run_configuration_when_none_is_given(tmp_path, capsys):
    manifest = write_runs(str(tmp_path / "runs"), 4, 3)
    assert main(["train", "--config", config(tmp_path, manifest)]) == 0
    best = str(tmp_path / "run" / "best.pt")
    capsys.readouterr()
    # without --config the defaults would be simulated press scenes: these are the run's own runs
    assert main(["evaluate", "--checkpoint", best, "--json", str(tmp_path / "m.json")]) == 0
    assert f"config: {tmp_path / 'run' / 'config.json'} (the run's own" in capsys.readouterr().err
    assert set(json.loads((tmp_path / "m.json").read_text())["metrics"]["plate"]) == {
        "displacement", "displacement_max", "displacement_peak", "geometry", "S", "S_at_peak"}
    design = design_of(tmp_path / "runs" / "run_003", tmp_path / "designs" / "new")
    assert main(["predict", "--checkpoint", best, str(design), "--vtu", str(tmp_path / "new")]) == 0
    assert (tmp_path / "new" / "new.vtm").exists()
    # an explicit --config still wins, and a flag still overrides
    assert main(["evaluate", "--checkpoint", best, "--config", config(tmp_path, manifest), "--set",
                 "data.task='rollout'", "--json", str(tmp_path / "r.json")]) == 0
    assert "rollout" in json.loads((tmp_path / "r.json").read_text())
    # other mesh edges than those it was trained on: refused in one line, predict too
    capsys.readouterr()
    for command in (["evaluate", "--checkpoint", best], ["predict", "--checkpoint", best, str(design), "--vtu",
                                                          str(tmp_path / "other")]):
        assert main(command + ["--set", "data.k=5"]) == 2
        assert "trained on kNN mesh edges with k=3, but the data here has kNN mesh edges with k=5: set data.k = 3" \
            in capsys.readouterr().err
    assert not (tmp_path / "other").exists()
