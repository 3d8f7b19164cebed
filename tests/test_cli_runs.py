r"""The command line end to end on tiny simulated data: train, evaluate, rollout, report, demo."""
import json
import os
import re

import pytest

pytest.importorskip("mujoco")

from torch_unisoma.cli import main  # noqa: E402

TINY = ["--set", "data.num_train=4", "--set", "data.num_eval=2", "--set", "data.num_test=2",
        "--set", "data.frames=5", "--set", "train.progress=false"]


def config_file(tmp_path, scene="press", task="longtime"):
    path = tmp_path / "run.toml"
    path.write_text(f'out = "{tmp_path / "run"}"\n[data]\nscene = "{scene}"\ntask = "{task}"\n'
                    f'root = "{tmp_path / "data"}"\n[model]\nname = "unisoma"\nhidden_channels = 16\n'
                    'num_slices = 4\nheads = 2\n[train]\nepochs = 2\nbatch_size = 2\n')
    return str(path)


def assert_every_linked_image_exists(folder):
    linked = re.findall(r"!\[[^]]*\]\(([^)]+)\)", (folder / "report.md").read_text())
    assert linked and [name for name in linked if not (folder / name).is_file()] == []


def test_train_evaluate_and_report(tmp_path, capsys):
    config = config_file(tmp_path)
    assert main(["train", "--config", config] + TINY) == 0
    run = tmp_path / "run"
    result = json.loads((run / "result.json").read_text())
    assert result["model"] == "unisoma" and result["epochs"] == 2 and "plate" in result["metrics"]
    printed = capsys.readouterr().out.splitlines()          # a table: both checkpoints and the trivial row
    header = next(i for i, line in enumerate(printed) if line.startswith("test error per solid (median over "
                                                                          "scenes in brackets)"))
    assert "its largest nodal error in m" in printed[header]
    columns = ["plate", "displacement", "displacement_max", "[m]", "displacement_peak", "geometry", "stress",
               "stress_at_peak"]
    assert printed[header + 1].split() == columns
    rows = {line.split("  ")[1].strip(): line for line in printed[header + 2:header + 5]}
    assert set(rows) == {f"best.pt (epoch {result['best_epoch']}"
                         + (", the last)" if result["best_epoch"] == 2 else " of 2)"), "last.pt", "trivial"}
    last = f"{result['last']['metrics']['plate']['geometry']:.4g} ({result['last']['median_metrics']['plate']['geometry']:.4g})"
    assert last in rows["last.pt"] and printed[header + 5] == result["selection"]
    assert main(["evaluate", "--config", config, "--checkpoint", str(run / "best.pt"), "--json",
                 str(tmp_path / "m.json")] + TINY) == 0
    printed = capsys.readouterr().out
    assert printed.splitlines()[1].split() == columns
    assert printed.splitlines()[2].split()[0] == "best.pt" and printed.splitlines()[3].split()[0] == "trivial"
    assert main(["report", str(run), "--out", str(tmp_path / "report")]) == 0
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert [(m["model"], m["checkpoint"]) for m in report["models"]] == [
        ("unisoma", "best"), ("unisoma", "last"), ("trivial", None)]
    assert set(report["models"][0]) >= {"model", "params", "wall_seconds", "train_seconds", "step_ms", "infer_ms",
                                        "metrics", "curve", "clocks"}
    assert set(report["models"][0]["clocks"]) >= {"cpu_share", "others_share", "starved", "load_start"}
    assert "smoothed" in report["selection"] and isinstance(report["comparable"], bool)
    for plot in ("error_vs_time.png", "error_vs_steps.png", "validation_curves.png"):
        assert os.path.getsize(tmp_path / "report" / plot) > 1000
    text = (tmp_path / "report" / "report.md").read_text()
    both = ("| unisoma (best = last) |",) if result["best_epoch"] == 2 else (
        f"| unisoma (best, epoch {result['best_epoch']} of 2) |", "| unisoma (last) |")
    assert all(label in text for label in both) and "Checkpoints: best.pt" in text
    for row in report["models"]:
        assert set(row["median_metrics"]["plate"]) == set(row["metrics"]["plate"]) == {
            "displacement", "displacement_max", "displacement_peak", "geometry", "stress", "stress_at_peak"}
    assert "The typical scene: the median over test scenes" in text
    assert "| plate displacement max error [m] |" in text and "plate geometry (paper)" in text
    assert [c["of"] for c in report["models"][0]["convergence"]] == ["validation displacement error"]
    assert "Convergence: is each run's validation curve still falling at the end?" in text
    assert_every_linked_image_exists(tmp_path / "report")


def test_rollout_command_and_its_time_series_for_paraview(tmp_path, capsys):
    import numpy as np

    from torch_unisoma.datasets import SimulatedScenes
    from torch_unisoma.io import read_frames

    config = config_file(tmp_path, "grasp", "rollout")
    assert main(["train", "--config", config] + TINY) == 0
    vtu = tmp_path / "vtu"
    assert main(["rollout", "--config", config, "--checkpoint", str(tmp_path / "run" / "best.pt"),
                 "--vtu", str(vtu), "--vtu-limit", "1", "--json", str(tmp_path / "rollout.json")] + TINY) == 0
    printed = capsys.readouterr().out
    saved = json.loads((tmp_path / "rollout.json").read_text())
    assert f"RMSE-all {saved['rmse_all']:.4g} over 2 trajectories of the test split (trivial, no motion: " \
           f"{saved['trivial']['rmse_all']:.4g})" in printed and f"1 rollouts written to {vtu}" in printed
    assert len(saved["rmse_per_step"]) == len(saved["trivial"]["rmse_per_step"]) == 4 and saved["trajectories"] == 2
    assert sorted(p.name for p in vtu.glob("*.pvd")) == ["test000.pvd"]
    cavity = read_frames("test000.pvd", str(vtu), block="cavity")       # every frame, 0 to the last
    jaw = read_frames("test000.pvd", str(vtu), block="jaw1")
    sample = SimulatedScenes(str(tmp_path / "data"), "grasp", split="test", task="rollout", num_samples=2,
                             frames=5, progress=False).samples[0]
    positions = sample["deformable"][0].double().numpy()               # [F, N, 3]: the simulation
    assert len(cavity) == len(positions) == 5
    for t, frame in enumerate(cavity):
        assert frame.cells[0][0] == "tetra"                            # the scene's own tetrahedra
        np.testing.assert_allclose(frame.points, positions[0], atol=1e-6)     # the frame-0 mesh
        np.testing.assert_allclose(frame.point_data["target_displacement"], positions[t] - positions[0], atol=1e-6)
        error = frame.point_data["prediction_displacement"] - frame.point_data["target_displacement"]
        np.testing.assert_allclose(frame.point_data["error_displacement"][:, 0], np.linalg.norm(error, axis=1),
                                   atol=1e-6)
    assert not cavity[0].point_data["prediction_displacement"].any()   # frame 0 is the start, not a prediction
    assert cavity[-1].point_data["prediction_displacement"].any()
    np.testing.assert_allclose(jaw[-1].points, sample["rigid"][0][-1].numpy(), atol=1e-6)  # the jaws move
    assert np.abs(jaw[-1].points - jaw[0].points).max() > 1e-4
    # the Python API writes the same files
    from torch_unisoma.config import load_config
    from torch_unisoma.export import export_rollouts

    written = export_rollouts(load_config(config, TINY[1::2]), str(tmp_path / "run" / "best.pt"), str(tmp_path / "api"),
                              limit=1)
    assert sorted(os.path.basename(p) for p in written) == sorted(p.name for p in vtu.iterdir())


def test_sigterm_stops_train_with_one_line_and_resume_finishes_it(tmp_path, capsys, monkeypatch):
    import signal

    from torch_unisoma.training import Trainer

    real_step = Trainer.step

    def step(self, *args, **kwargs):
        loss = real_step(self, *args, **kwargs)
        if self.state.step == 0:                      # after the first step
            os.kill(os.getpid(), signal.SIGTERM)
        return loss

    config = config_file(tmp_path)
    monkeypatch.setattr(Trainer, "step", step)
    assert main(["train", "--config", config] + TINY) == 128 + signal.SIGTERM
    err = capsys.readouterr().err
    assert "interrupted: training stopped by SIGTERM at epoch 1, batch 1 of 2" in err and "--resume" in err
    assert not (tmp_path / "run" / "result.json").exists()
    monkeypatch.setattr(Trainer, "step", real_step)
    assert main(["train", "--config", config, "--resume"] + TINY) == 0
    assert json.loads((tmp_path / "run" / "result.json").read_text())["steps"] == 4
    # --resume where nothing was saved says so, and trains from the start
    assert main(["train", "--config", config, "--resume", "--set", f"out={str(tmp_path / 'new')!r}"] + TINY) == 0
    assert f"nothing to resume in {tmp_path / 'new'} (no last.pt): training from the start" in capsys.readouterr().out


def test_a_second_training_into_a_busy_run_folder_is_refused(tmp_path, capsys):
    from torch_unisoma.utils.lock import run_lock

    os.makedirs(tmp_path / "run")
    with run_lock(str(tmp_path / "run")):            # as a training still running would hold it
        assert main(["train", "--config", config_file(tmp_path)] + TINY) == 2
    assert "run is in use: process" in capsys.readouterr().err
    assert not (tmp_path / "run" / "last.pt").exists() and not (tmp_path / "run" / "config.json").exists()


def test_a_selection_on_a_quantity_the_data_lacks_is_refused_before_a_run_folder_is_made(tmp_path, capsys):
    assert main(["train", "--config", config_file(tmp_path), "--set", 'train.select_on=["peeq"]'] + TINY) == 2
    assert "select_on names ['peeq'], but the evaluation's quantities are ['displacement', 'displacement_max', " \
        "'displacement_peak', 'geometry', 'stress', 'stress_at_peak']" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_an_out_that_is_a_file_is_refused_before_any_data_is_made(tmp_path, capsys):
    (tmp_path / "run").write_text("notes")
    assert main(["train", "--config", config_file(tmp_path)] + TINY) == 2
    assert f"error: out {str(tmp_path / 'run')!r} is a file, not a run folder" in capsys.readouterr().err
    assert not (tmp_path / "data").exists() and (tmp_path / "run").read_text() == "notes"


def test_a_config_error_is_reported_with_its_key(tmp_path, capsys):
    assert main(["train", "--config", config_file(tmp_path), "--set", "train.epoch=2"]) == 2
    assert "unknown key 'train.epoch'" in capsys.readouterr().err


def test_demo_writes_the_whole_report(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--budget", "1", "--seeds", "2", "--scene", "press", "--out", str(out),
                 "--set", f"data.root={tmp_path / 'data'}",
                 "--set", "data.num_train=4", "--set", "data.num_eval=2", "--set", "data.num_test=3",
                 "--set", "data.frames=5", "--set", "train.progress=false"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert [m["model"] for m in report["models"] if m["checkpoint"] != "last"] == [
        "unisoma", "meshgraphnet", "graphsage", "transolver", "trivial"]
    unisoma = report["models"][0]
    assert unisoma["seeds"] == [0, 1] and len(unisoma["curves"]) == 2 and unisoma["metrics_std"] is not None
    assert (out / "unisoma" / "seed1" / "best.pt").exists()
    text = (out / "report.md").read_text()
    assert " ± " in text and "Budget: " in text         # kept to, or the overruns named
    # the demo evaluates on a wall-clock schedule: a point each sixth of the budget
    assert report["models"][0]["curves"][0] and unisoma["budget"] == 1
    for name in ("report.md", "error_vs_time.png", "validation_curves.png", "error_map.png",
                 "vtu/unisoma/test000_plate.vtu",
                 "vtu/graphsage/test002.vtm"):
        assert (out / name).exists(), name
    assert_every_linked_image_exists(out)


def test_bad_data_is_one_line_not_a_traceback(tmp_path, capsys):
    config = config_file(tmp_path, "stamp", "rollout")          # stamp scenes have no rollout task
    assert main(["train", "--config", config] + TINY) == 2
    err = capsys.readouterr().err
    assert "task must be one of ('longtime',)" in err and "Traceback" not in err
