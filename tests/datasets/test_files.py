r"""FileRuns: a folder of FE runs, described by a manifest, as a dataset."""
import os
import shutil
import signal

import meshio
import numpy as np
import pytest
import torch

from cae_runs import SITE, write_run, write_runs
from torch_unisoma import validate_scene
from torch_unisoma.datasets import FileRuns, files, read_manifest, run_reader


def count_reads(monkeypatch) -> list:
    r"""The names of the runs read from their files from now on (not from ``processed/``)."""
    read = []
    real = run_reader.read_run

    def counting(manifest, name, *args, **kwargs):
        read.append(name)
        return real(manifest, name, *args, **kwargs)

    monkeypatch.setattr(files, "read_run", counting)
    return read


def test_runs_become_scenes_in_metres_about_a_local_origin(tmp_path):
    manifest = write_runs(str(tmp_path), count=4, frames=4)
    train = FileRuns(manifest, "train", progress=False)
    assert train.run_names == ["run_000", "run_001"] and len(train) == 2
    assert [q.name for q in train.quantities] == ["displacement", "S"]
    assert train.in_channels == {"deformable": 3, "rigid": 3, "load": 6} and train.out_channels == 4
    written = write_run(str(tmp_path / "check"), 1, 4)
    data = train[1]
    validate_scene(data, train.schema, train.in_channels, train.out_channels, require_edges=True)
    # positions: (file points - origin) * 1e-3, the origin kept in float64 and in file units
    restored = data["deformable"].pos.double() / 1e-3 + data.origin
    np.testing.assert_allclose(restored.numpy(), written["points"], atol=1e-3)
    assert np.abs(data.origin.numpy() - SITE).max() < 20
    # target frame of largest load is the last; displacement in metres, stress averaged onto points
    np.testing.assert_allclose(data["deformable"].y[:, :3].numpy(), written["U"][-1] * 1e-3, atol=1e-7)
    s_cells = written["S"][-1]
    counts = np.bincount(written["hexes"].ravel(), minlength=len(written["points"]))
    s_points = np.bincount(written["hexes"].ravel(), np.repeat(s_cells, 8), len(written["points"])) / counts
    np.testing.assert_allclose(data["deformable"].y[:, 3].numpy(), s_points, rtol=1e-6)
    np.testing.assert_allclose(data["load"].x[:, 5].numpy(), written["translation"][-1, 2] * 1e-3, rtol=1e-6)
    rollout = FileRuns(manifest, "test", task="rollout", progress=False)
    assert len(rollout) == 3 and len(rollout.trajectory(0)) == 3


def test_export_goes_back_onto_the_original_cells_numbering_and_site(tmp_path):
    manifest = write_runs(str(tmp_path), count=4, frames=3)
    test = FileRuns(manifest, "test", progress=False)
    data = test[0]
    prediction = data["deformable"].y + 1e-4
    prediction[:, 3] += 1000.0                     # S is of order 1e5 here
    paths = test.export(data, prediction, str(tmp_path / "vtu"))
    plate = meshio.read(paths[0])
    original = meshio.read(str(tmp_path / "run_003" / "plate_000.vtu"))
    np.testing.assert_array_equal(plate.points, original.points)
    assert [c.type for c in plate.cells] == ["hexahedron"]
    np.testing.assert_array_equal(plate.cells[0].data, original.cells[0].data)
    # displacement back in mm, the error of a 1e-4 m offset per component
    target = meshio.read(str(tmp_path / "run_003" / "plate_002.vtu"))
    np.testing.assert_allclose(plate.point_data["target_displacement"], target.point_data["U"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(plate.point_data["error_displacement"], np.sqrt(3) * 0.1, rtol=1e-4)
    assert {"prediction_S", "target_S", "error_S"} <= set(plate.point_data)
    assert paths[-1].endswith(".vtm") and "run_003" in os.path.basename(paths[-1])
    # S is cell data in the files: it goes back onto the hexahedra too, each the mean of its nodes
    hexes = original.cells[0].data
    assert set(plate.cell_data) == {"prediction_S", "target_S", "error_S"}
    for kind in ("prediction", "target"):
        np.testing.assert_allclose(plate.cell_data[f"{kind}_S"][0].ravel(),
                                   plate.point_data[f"{kind}_S"][hexes].mean(axis=1).ravel(), rtol=1e-6)
    np.testing.assert_allclose(plate.point_data["error_S"], 1000.0, rtol=1e-3)
    np.testing.assert_allclose(plate.cell_data["error_S"][0], 1000.0, rtol=1e-3)
    # a cell's target is close to the file's own value (the nodal average smooths it)
    file_s = target.cell_data["S"][0].ravel()
    assert np.abs(plate.cell_data["target_S"][0].ravel() - file_s).max() < 0.5 * np.abs(file_s).max()


@pytest.mark.parametrize("form", ["pvd", "vtm", "xdmf", "exodus"])
def test_time_series_forms_give_the_same_scenes(tmp_path, form):
    pytest.importorskip({"xdmf": "h5py", "exodus": "netCDF4"}.get(form, "meshio"))
    reference = FileRuns(write_runs(str(tmp_path / "pattern"), 4, 3), "train", progress=False)
    other = FileRuns(write_runs(str(tmp_path / form), 4, 3, form=form), "train", progress=False)
    for a, b in zip(reference, other):
        torch.testing.assert_close(a["deformable"].x, b["deformable"].x)
        torch.testing.assert_close(a["deformable"].y, b["deformable"].y)
        torch.testing.assert_close(a["load"].x, b["load"].x)


def test_processed_per_run_and_only_the_changed_run_again(tmp_path, monkeypatch, capsys):
    manifest = write_runs(str(tmp_path), 4, 3)
    first = FileRuns(manifest, "train", progress=False)
    processed = first.processed_dir
    assert sorted(f for f in os.listdir(processed) if f.startswith("run_")) == [f"run_{i:03d}.pt" for i in range(4)]
    read = count_reads(monkeypatch)
    assert len(FileRuns(manifest, "eval", progress=False)) == 1 and read == []         # all from processed/
    capsys.readouterr()
    FileRuns(manifest, "test")                      # nothing to read: no "reading runs" bar in the log
    assert read == [] and "reading runs" not in capsys.readouterr().err
    # another split of the same runs reads nothing again either
    text = open(manifest).read()
    open(manifest, "w").write(text.replace('eval = ["run_002"]', 'eval = ["run_001"]'))
    assert FileRuns(manifest, "eval", progress=False).run_names == ["run_001"] and read == []
    open(manifest, "w").write(text)
    write_run(str(tmp_path / "run_000"), 7, 3)                           # one run changes on disk
    changed = FileRuns(manifest, "train", progress=False)
    assert read == ["run_000"] and changed.processed_dir == processed    # that run only, in place
    assert not torch.equal(changed[0]["deformable"].y, first[0]["deformable"].y)
    write_run(str(tmp_path / "run_004"), 4, 3)                           # a run is added
    FileRuns(manifest, "train", progress=False)
    assert read == ["run_000", "run_004"]
    shutil.rmtree(tmp_path / "run_001")                                  # a run is removed
    assert FileRuns(manifest, "train", progress=False).run_names == ["run_000", "run_004"]
    assert read == ["run_000", "run_004"]
    assert not os.path.exists(os.path.join(processed, "run_001.pt"))     # nothing stale left behind
    assert os.listdir(os.path.dirname(processed)) == [os.path.basename(processed)]
    # a change of how runs are read (not of the splits) reprocesses every run
    open(manifest, "w").write(text.replace("length_scale = 1e-3", "length_scale = 1e-2"))
    FileRuns(manifest, "train", progress=False)
    assert sorted(read[2:]) == ["run_000", "run_002", "run_003", "run_004"]


def test_ctrl_c_while_reading_runs_keeps_every_run_already_read(tmp_path, monkeypatch):
    manifest = write_runs(str(tmp_path), 4, 3)
    real = run_reader.read_run
    read = []

    def interrupted_at_the_second(manifest, name, *args, **kwargs):
        if read:
            raise KeyboardInterrupt                     # Ctrl-C while the second run is read
        read.append(name)
        return real(manifest, name, *args, **kwargs)

    monkeypatch.setattr(files, "read_run", interrupted_at_the_second)
    with pytest.raises(KeyboardInterrupt):
        FileRuns(manifest, "train", progress=False)
    assert read == ["run_000"]
    again = count_reads(monkeypatch)
    rerun = FileRuns(manifest, "train", progress=False)
    assert again == ["run_001", "run_002", "run_003"]           # run_000 is kept, not read again
    assert rerun.run_names == ["run_000", "run_001"] and len(rerun) == 2


def test_ctrl_c_just_as_a_run_is_saved_waits_until_the_index_lists_it(tmp_path, monkeypatch):
    manifest = write_runs(str(tmp_path), 4, 3)
    real_save = torch.save

    def save_then_ctrl_c(obj, path, *args, **kwargs):
        real_save(obj, path, *args, **kwargs)
        # PyG's own saves go through a buffer (torch_geometric.io.fs, 2.8.1 on): only a path names a run
        if isinstance(path, (str, os.PathLike)) and os.path.basename(path).startswith("run_000"):
            os.kill(os.getpid(), signal.SIGINT)          # between the run's file and the index

    monkeypatch.setattr(torch, "save", save_then_ctrl_c)
    # Ctrl-C as a terminal delivers it: a shell's background job inherits SIGINT ignored
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            FileRuns(manifest, "train", progress=False)
    finally:
        signal.signal(signal.SIGINT, previous)
    monkeypatch.setattr(torch, "save", real_save)
    read = count_reads(monkeypatch)
    FileRuns(manifest, "train", progress=False)
    assert read == ["run_001", "run_002", "run_003"]


def test_the_cache_can_go_elsewhere_and_an_unwritable_one_is_named(tmp_path):
    manifest = write_runs(str(tmp_path / "runs"), 4, 3)
    elsewhere = FileRuns(manifest, "train", progress=False, root=str(tmp_path / "cache"))
    assert elsewhere.processed_dir.startswith(str(tmp_path / "cache")) and not (tmp_path / "runs" / "processed").exists()
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(ValueError, match=r"the processed runs cannot be written to .*file.*: set data.cache"):
        FileRuns(manifest, "train", progress=False, root=str(tmp_path / "file"))


def test_tools_as_frame_files_and_as_rigid_transforms(tmp_path):
    manifest = write_runs(str(tmp_path), 4, 3)
    reference = FileRuns(manifest, "train", progress=False)
    import trimesh

    for i in range(4):
        run = tmp_path / f"run_{i:03d}"
        surface = trimesh.load(str(run / "punch.stl"))
        offsets = np.loadtxt(run / "punch.csv", delimiter=",")
        rows = []
        for t, offset in enumerate(offsets):
            moved = surface.copy()
            moved.apply_translation(offset)
            moved.export(str(run / f"punch_{t:02d}.stl"))
            rows.append(np.concatenate([np.eye(3), offset[:, None]], axis=1).ravel())
        np.save(run / "punch_rt.npy", np.stack(rows))
    text = open(manifest).read()
    (tmp_path / "frames.toml").write_text(text.replace('file = "punch.stl"\ntranslation = "punch.csv"',
                                                       'file = "punch_{frame:02d}.stl"'))
    (tmp_path / "rt.toml").write_text(text.replace('translation = "punch.csv"', 'transform = "punch_rt.npy"'))
    for name in ("frames.toml", "rt.toml"):
        other = FileRuns(str(tmp_path / name), "train", progress=False)
        for a, b in zip(reference, other):
            torch.testing.assert_close(a["rigid"].pos, b["rigid"].pos)
            torch.testing.assert_close(a["load"].x, b["load"].x)


def test_bad_runs_name_the_run_the_file_and_the_field(tmp_path):
    manifest = write_runs(str(tmp_path), 4, 3)
    text = open(manifest).read()
    (tmp_path / "field.toml").write_text(text.replace('targets = ["S"]', 'targets = ["PEEQ"]'))
    with pytest.raises(ValueError, match=r"run 'run_000'.*plate_000\.vtu.*'PEEQ'.*fields: \['S', 'U'\]"):
        FileRuns(str(tmp_path / "field.toml"), progress=False)
    os.remove(tmp_path / "run_002" / "plate_002.vtu")
    np.savetxt(tmp_path / "run_001" / "punch.csv", np.zeros((2, 3)), delimiter=",")
    (tmp_path / "ok.toml").write_text(text)
    with pytest.raises(ValueError, match=r"run 'run_001': tool 'punch': 2 frames .* solids have 3"):
        FileRuns(str(tmp_path / "ok.toml"), progress=False)
    (tmp_path / "key.toml").write_text(text.replace("displacement =", "displacment ="))
    with pytest.raises(ValueError, match=r"unknown key 'solids.plate.displacment' \(did you mean "
                                         r"'solids.plate.displacement'\?\)"):
        read_manifest(str(tmp_path / "key.toml"))
    (tmp_path / "split.toml").write_text(text.replace('test = ["run_003"]', 'test = ["run_009"]'))
    with pytest.raises(ValueError, match=r"runs.test names unknown run\(s\) \['run_009'\]"):
        FileRuns(str(tmp_path / "split.toml"), progress=False)


def test_fraction_splits_are_disjoint_and_seeded(tmp_path):
    manifest = write_runs(str(tmp_path), 8, 3)
    text = open(manifest).read().replace('eval = ["run_002"]', "eval = 0.25").replace('test = ["run_003"]',
                                                                                       "test = 0.25")
    (tmp_path / "frac.toml").write_text(text)
    splits = {s: FileRuns(str(tmp_path / "frac.toml"), s, progress=False).run_names for s in ("train", "eval", "test")}
    assert [len(splits[s]) for s in ("train", "eval", "test")] == [4, 2, 2]
    assert sorted(sum(splits.values(), [])) == [f"run_{i:03d}" for i in range(8)]


def test_a_design_is_read_at_its_input_frame_with_the_tools_motion(tmp_path):
    import shutil

    manifest = write_runs(str(tmp_path), 1, 4)
    design = tmp_path / "new"
    design.mkdir()
    plate = meshio.read(str(tmp_path / "run_000" / "plate_000.vtu"))
    meshio.write(str(design / "plate_000.vtu"), meshio.Mesh(plate.points, plate.cells))   # a mesh, no fields
    shutil.copy(tmp_path / "run_000" / "punch.stl", design / "punch.stl")
    motion = np.array([[0.0, 0.0, -0.3 * t] for t in range(6)])        # longer than the training runs
    np.savetxt(design / "punch.csv", motion, delimiter=",")
    item = run_reader.read_run(read_manifest(manifest), "new", str(design), design=True)
    sample = item["sample"]
    assert sample["extra"] is None and item["info"]["quantities"] == [("displacement", [0, 1, 2])]
    positions, punch = sample["deformable"][0], sample["rigid"][0]
    assert positions.shape[0] == punch.shape[0] == 6                    # the frames of the motion
    assert torch.equal(positions, positions[:1].expand_as(positions))   # later positions unknown: frame 0's
    torch.testing.assert_close(punch[-1] - punch[0], torch.tensor([0.0, 0.0, -1.5e-3]).expand_as(punch[0]))
    assert run_reader.target_frame(read_manifest(manifest), sample) == 5     # max_load: where the punch is deepest

    static = tmp_path / "static.toml"
    static.write_text(open(manifest).read().replace('translation = "punch.csv"\n', "").replace(
        'folders = "run_*"', 'folders = ["run_000"]'))
    with pytest.raises(ValueError, match=r"static.toml': tool 'punch' is a load \(schema.loads\) but \[tools.punch\] "
                                         "gives it no motion"):
        read_manifest(str(static))
    still = tmp_path / "still.toml"                 # a tool that is no load may stand still, but not in a design
    still.write_text(static.read_text().replace('loads = ["punch"]', "loads = []"))
    with pytest.raises(ValueError, match="run 'new': a design's frames come from its tools' motion, but no tool moves"):
        run_reader.read_run(read_manifest(str(still)), "new", str(design), design=True)
    with pytest.raises(ValueError, match=r"run 'new': solid 'plate': .* gives no frame after the input frame 0: a "
                                         r"sample needs a later frame \(a new design without results is predicted "
                                         r"by `predict`\)"):
        run_reader.read_run(read_manifest(manifest), "new", str(design))


CRUSH = """\
[schema]
deformable = ["block"]
rigid = ["crusher"]
loads = ["crusher"]
contacts = [["block", "crusher"]]

[runs]
folders = "run_*"
eval = ["run_1"]
test = ["run_2"]

[samples]
task = "longtime"
target_frame = "max_load"

[solids.block]
file = "crush.ex2"
block = "block_2"
displacement = "displ"
targets = ["vonmises"]

[tools.crusher]
file = "crush.ex2"
block = "block_1"
displacement = "displ"
"""


def test_a_real_exodus_analysis_is_a_run_its_parts_a_solid_and_a_tool(tmp_path):
    # SEACAS's crush test: one Exodus file holds the crushed block and the rigid crusher
    pytest.importorskip("netCDF4")
    from torch_unisoma.io import read_frames

    source = os.path.join(os.path.dirname(__file__), "..", "data", "meshes", "seacas", "block_crush_1.ex2")
    for i in range(3):
        os.makedirs(tmp_path / f"run_{i}")
        shutil.copy(source, tmp_path / f"run_{i}" / "crush.ex2")
    (tmp_path / "runs.toml").write_text(CRUSH)
    dataset = FileRuns(str(tmp_path / "runs.toml"), "train", progress=False)
    data = dataset[0]
    validate_scene(data, dataset.schema, require_edges=True)
    block = read_frames("crush.ex2", str(tmp_path / "run_0"), block="block_2")
    crusher = read_frames("crush.ex2", str(tmp_path / "run_0"), block="block_1")
    assert data["deformable"].num_nodes == 225 and data["rigid"].num_nodes == 16
    # the target is the last frame (the crusher's largest travel): von Mises averaged onto the points
    np.testing.assert_allclose(data["deformable"].y[:, -1].numpy(), block[-1].field("vonmises")[:, 0], rtol=1e-6)
    moved = crusher[-1].field("displ") - crusher[0].field("displ")
    np.testing.assert_allclose(data["load"].x[:, 3:].numpy(), moved, atol=1e-6)      # the load: its travel
