r"""Bad own runs, class by class, through the command line: each is one ``error:`` line
naming the run, the file and the key or field, or works where the input is legal."""
import os
import shutil

import meshio
import numpy as np
import pytest

from bad_runs import assert_one_error_line, config, good_runs, outcome, read_toml, write_toml
from torch_unisoma.datasets import FileRuns


def with_manifest(tmp_path, change) -> list[str]:
    r"""``train`` on the good runs with the manifest's tables edited by ``change(tables)``."""
    manifest = good_runs(tmp_path / "runs")
    tables = read_toml(manifest)
    change(tables)
    write_toml(manifest, tables)
    return ["train", "--config", config(tmp_path, manifest)]


@pytest.mark.parametrize("section, key, value, expected", [
    ("runs", "folders", ["run_000", 3], "'runs.folders' must be a glob"),
    ("runs", "folders", 5, "'runs.folders' must be a glob"),
    ("runs", "length_scale", 0, "'runs.length_scale' must be a number > 0"),
    ("runs", "length_scale", "mm", "'runs.length_scale' must be a number > 0"),
    ("runs", "eval", 1.5, "'runs.eval' must be a fraction in [0, 1)"),
    ("runs", "seed", "one", "'runs.seed' must be an integer"),
    ("samples", "target_frame", "7", "'samples.target_frame' must be 'last', 'max_load' or a frame number"),
    ("samples", "input_frame", "0", "'samples.input_frame' must be a frame number"),
    ("samples", "input_frame", -1, "'samples.input_frame' must be a frame number"),
    ("samples", "task", "both", "'samples.task' must be 'longtime' or 'rollout'"),
    ("solids.plate", "displacement", 3, "'solids.plate.displacement' must be a field name"),
    ("solids.plate", "targets", "S", "'solids.plate.targets' must be a list of distinct field names"),
    ("solids.plate", "targets", ["S", 2], "'solids.plate.targets' must be a list of distinct field names"),
    ("solids.plate", "file", ["plate_000.vtu"], "'solids.plate.file' must be a file name"),
    ("tools.punch", "points", 0, "'tools.punch.points' must be a positive number of surface points"),
    ("tools.punch", "translation", 7, "'tools.punch.translation' must be a CSV / NPY file name"),
    ("tools.punch", "seed", 1.5, "'tools.punch.seed' must be an integer"),
])
def test_a_manifest_value_of_the_wrong_type_or_range_is_named(tmp_path, capsys, section, key, value, expected):
    def change(tables):
        node = tables
        for part in section.split("."):
            node = node[part]
        node[key] = value

    line = assert_one_error_line(capsys, with_manifest(tmp_path, change), "runs.toml", expected)
    assert repr(value) in line


def test_sections_that_are_not_tables_and_a_load_without_motion_are_refused(tmp_path, capsys):
    assert_one_error_line(capsys, with_manifest(tmp_path / "a", lambda t: t.update(solids=3)),
                          "'solids' must be a table")
    assert_one_error_line(capsys, with_manifest(tmp_path / "b", lambda t: t["tools"]["punch"].pop("translation")),
                          "tool 'punch' is a load", "gives it no motion")


def test_a_load_that_never_moves_or_a_target_equal_to_its_input_is_refused_naming_the_run(tmp_path, capsys):
    manifest = good_runs(tmp_path / "runs")
    np.savetxt(tmp_path / "runs" / "run_001" / "punch.csv", np.zeros((3, 3)), delimiter=",")
    cfg = config(tmp_path, manifest)
    assert_one_error_line(capsys, ["train", "--config", cfg], "run 'run_001'", "tool 'punch' is a load but does not "
                          "move over frames 0..2", "punch.csv")
    manifest = good_runs(tmp_path / "still")
    for t in range(3):                      # the plate stays where it is: U is zero in every frame
        path = tmp_path / "still" / "run_002" / f"plate_{t:03d}.vtu"
        mesh = meshio.read(str(path))
        mesh.point_data["U"] = np.zeros_like(mesh.point_data["U"])
        meshio.write(str(path), mesh)
    assert_one_error_line(capsys, ["train", "--config", config(tmp_path, manifest)], "run 'run_002'",
                          "target frame 2 equals its input frame 0: no solid moves", "plate_000.vtu")


def test_a_field_of_another_width_names_the_odd_run_and_its_file(tmp_path, capsys):
    manifest = good_runs(tmp_path / "runs")
    for t in range(3):                      # run_000, the first, is the odd one: S has 6 components
        path = tmp_path / "runs" / "run_000" / f"plate_{t:03d}.vtu"
        mesh = meshio.read(str(path))
        mesh.cell_data["S"] = [np.repeat(mesh.cell_data["S"][0].reshape(-1, 1), 6, axis=1)]
        meshio.write(str(path), mesh)
    line = assert_one_error_line(capsys, ["train", "--config", config(tmp_path, manifest)], "run 'run_000'",
                                 "field 'S' of solid 'plate' has 6 component(s)", "run_000/plate_000.vtu",
                                 "but 1 in the other 3 run(s)")
    assert "run 'run_001'" not in line
    # within one run, a frame whose field changes width names that frame's file
    path = tmp_path / "runs" / "run_000" / "plate_002.vtu"
    mesh = meshio.read(str(path))
    mesh.cell_data["S"] = [mesh.cell_data["S"][0][:, :2]]
    meshio.write(str(path), mesh)
    assert_one_error_line(capsys, ["train", "--config", config(tmp_path, manifest)], "run 'run_000'",
                          "plate_002.vtu", "field 'S' has 2 component(s), but 6 in")


@pytest.mark.parametrize("task", ["longtime", "rollout"])
def test_nan_coordinates_in_any_frame_name_the_run_and_the_file(tmp_path, capsys, task):
    manifest = good_runs(tmp_path / "runs")
    path = tmp_path / "runs" / "run_001" / "plate_001.vtu"      # a middle frame: only a rollout uses it
    mesh = meshio.read(str(path))
    mesh.points[5] = np.nan
    meshio.write(str(path), mesh)
    cfg = config(tmp_path, manifest, task=task)
    assert_one_error_line(capsys, ["train", "--config", cfg], "run 'run_001'", "run_001/plate_001.vtu",
                          "NaN or infinite coordinates")


def test_a_run_folder_that_cannot_be_read_is_an_error_never_skipped(tmp_path, capsys, monkeypatch):
    manifest = good_runs(tmp_path / "runs", count=5)
    shutil.rmtree(tmp_path / "runs" / "run_004")
    os.symlink(tmp_path / "gone", tmp_path / "runs" / "run_004")
    cfg = config(tmp_path, manifest)
    assert_one_error_line(capsys, ["train", "--config", cfg], "run_004", "is a broken link")
    os.remove(tmp_path / "runs" / "run_004")
    os.makedirs(tmp_path / "runs" / "run_004")
    real = os.scandir

    def denied(path="."):
        if str(path).endswith("run_004"):
            raise PermissionError(13, "Permission denied", str(path))
        return real(path)

    monkeypatch.setattr(os, "scandir", denied)     # chmod does not stop root, who runs CI
    assert_one_error_line(capsys, ["train", "--config", cfg], "run_004", "cannot be read (Permission denied)")


def test_a_processed_folder_that_cannot_be_written_is_one_line_and_data_cache_moves_it(tmp_path, capsys):
    manifest = good_runs(tmp_path / "runs")
    (tmp_path / "blocked").write_text("a file where the cache would go")
    cfg = config(tmp_path, manifest, cache=str(tmp_path / "blocked"))
    assert_one_error_line(capsys, ["train", "--config", cfg], "blocked", "cannot be written", "set data.cache")
    cfg = config(tmp_path, manifest, cache="elsewhere")             # relative: from the config's folder
    status, _ = outcome(capsys, ["train", "--config", cfg])
    assert status == 0 and (tmp_path / "elsewhere" / "processed" / "runs").is_dir()
    assert not (tmp_path / "runs" / "processed").exists()


def test_paths_in_a_config_are_relative_to_its_folder(tmp_path, capsys, monkeypatch):
    good_runs(tmp_path / "project" / "runs")
    (tmp_path / "project" / "run.toml").write_text(
        'out = "out"\n[data]\nsource = "files"\nmanifest = "runs/runs.toml"\n[model]\nhidden_channels = 8\n'
        "num_slices = 2\nheads = 2\n[train]\nepochs = 1\nprogress = false\n")
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    status, err = outcome(capsys, ["train", "--config", "../project/run.toml"])
    assert status == 0, err
    assert (tmp_path / "project" / "out" / "best.pt").exists() and not os.listdir(tmp_path / "elsewhere")
    # a flag's path is the current directory's
    status, _ = outcome(capsys, ["train", "--config", "../project/run.toml", "--out", "here"])
    assert status == 0 and (tmp_path / "elsewhere" / "here" / "best.pt").exists()


def renumber(folder, offset: int) -> None:
    r"""The frames of every run numbered from ``offset`` (plate_001.vtu ...), as FE codes number increments."""
    for run in sorted(folder.glob("run_*")):
        for path in sorted(run.glob("plate_*.vtu"), reverse=True):
            t = int(path.stem.split("_")[1])
            path.rename(run / f"plate_{t + offset:03d}.vtu")


def test_frames_are_named_as_the_files_number_them(tmp_path, capsys):
    manifest = good_runs(tmp_path / "runs")
    renumber(tmp_path / "runs", 1)                       # plate_001.vtu .. plate_003.vtu
    reference = FileRuns(good_runs(tmp_path / "zero"), "train", progress=False)
    text = open(manifest).read().replace('target_frame = "max_load"', "input_frame = 1\ntarget_frame = 3")
    open(manifest, "w").write(text)
    numbered = FileRuns(manifest, "train", progress=False)
    for a, b in zip(reference, numbered):
        np.testing.assert_array_equal(a["deformable"].y.numpy(), b["deformable"].y.numpy())
    # a frame the files do not have is named once, with the frames they have
    open(manifest, "w").write(text.replace("target_frame = 3", "target_frame = 9"))
    line = assert_one_error_line(capsys, ["train", "--config", config(tmp_path, manifest)],
                                 "samples.target_frame = 9 is not one of its frames after the input frame 1 (2..3)")
    assert line.count("run 'run_000'") == 1
    open(manifest, "w").write(text.replace("input_frame = 1", "input_frame = 0"))
    assert_one_error_line(capsys, ["train", "--config", config(tmp_path, manifest)], "run 'run_000'",
                          "samples.input_frame = 0 is not one of its frames", "frame(s) 1..3")


def test_a_truncated_file_is_said_to_be_cut_short(tmp_path, capsys):
    manifest = good_runs(tmp_path / "runs")
    path = tmp_path / "runs" / "run_002" / "plate_001.vtu"
    path.write_bytes(path.read_bytes()[: os.path.getsize(path) * 2 // 3])
    assert_one_error_line(capsys, ["train", "--config", config(tmp_path, manifest)], "run 'run_002'",
                          "plate_001.vtu", "is cut short", "</VTKFile>")
    manifest = good_runs(tmp_path / "stl")
    path = tmp_path / "stl" / "run_001" / "punch.stl"
    path.write_bytes(path.read_bytes()[:200])
    assert_one_error_line(capsys, ["train", "--config", config(tmp_path, manifest)], "run 'run_001'",
                          "tool 'punch'", "punch.stl", "is cut short", "triangles")


def test_a_failure_no_check_foresaw_still_names_the_run_and_the_file(tmp_path, capsys, monkeypatch):
    from torch_unisoma.io.solids import SolidMesh

    manifest = good_runs(tmp_path / "runs")

    def broken(self, name, what="read_solid"):
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(SolidMesh, "field", broken)
    assert_one_error_line(capsys, ["train", "--config", config(tmp_path, manifest)], "run 'run_000'",
                          "plate_000.vtu", "ZeroDivisionError: division by zero")


def test_no_reading_bar_with_progress_off(tmp_path, capsys):
    manifest = good_runs(tmp_path / "runs")
    status, err = outcome(capsys, ["train", "--config", config(tmp_path, manifest)])
    assert status == 0 and not [line for line in err if "reading runs" in line]
