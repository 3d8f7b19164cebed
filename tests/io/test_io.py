import meshio
import numpy as np
import pytest
import torch
import trimesh

from torch_unisoma import SceneSchema, validate_scene
from torch_unisoma.datasets import Quantity
from torch_unisoma.io import export_scene, read_solid, read_tool, scene_from_files
from torch_unisoma.transforms import ObjectKNNGraph

SCHEMA = SceneSchema(deformable=["plate"], rigid=["punch"], loads=["punch"], contacts=[("plate", "punch")])
QUANTITIES = (Quantity("displacement", (0, 1, 2)), Quantity("stress", (3,)))


def plate_file(path, n=27):
    g = np.stack(np.meshgrid(*[np.linspace(0, 1, 3)] * 3, indexing="ij"), -1).reshape(-1, 3)
    tets = np.array([[0, 1, 3, 9], [1, 4, 3, 10]])
    data = {"temperature": np.linspace(0, 1, n), "u": np.arange(3 * n, dtype=float).reshape(n, 3),
            "mises": np.linspace(0, 5, n)}
    # a point cloud with two tetrahedra among its points: vertex cells keep every point in the solid
    cells = [("vertex", np.arange(n)[:, None]), ("tetra", tets)]
    meshio.write(str(path), meshio.Mesh(g, cells, point_data=data))
    return g, data


def test_scene_from_a_vtu_solid_and_an_stl_tool(tmp_path):
    points, fields = plate_file(tmp_path / "plate.vtu")
    trimesh.creation.box(extents=(0.5, 0.5, 0.2)).export(tmp_path / "punch.stl")
    data = scene_from_files(SCHEMA, {"plate": str(tmp_path / "plate.vtu")}, {"punch": str(tmp_path / "punch.stl")},
                            motions={"punch": [0, 0, -0.1]}, features=["temperature"], targets=["u", "mises"])
    validate_scene(data, SCHEMA, {"deformable": 4, "rigid": 3, "load": 6}, out_channels=4)
    torch.testing.assert_close(data["deformable"].pos.double() + data.origin, torch.from_numpy(points))
    torch.testing.assert_close(data["deformable"].x[:, 3], torch.from_numpy(fields["temperature"]).float())
    torch.testing.assert_close(data["deformable"].y[:, :3], torch.from_numpy(fields["u"]).float())
    assert data["rigid"].num_nodes == 8 and torch.all(data["load"].x[:, 5] == -0.1)
    sampled = read_tool(str(tmp_path / "punch.stl"), num_points=50)
    assert len(sampled) == 50 and np.all(np.abs(sampled) <= np.array([0.25, 0.25, 0.1]) + 1e-6)


def test_missing_empty_and_fieldless_files_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere.vtu"):
        read_solid(str(tmp_path / "nothere.vtu"))
    (tmp_path / "empty.vtu").write_bytes(b"")
    with pytest.raises(ValueError, match="empty.vtu.*is empty"):
        read_solid(str(tmp_path / "empty.vtu"))
    plate_file(tmp_path / "plate.vtu")
    with pytest.raises(ValueError, match="has no point or cell field 'stress'.*mises"):
        read_solid(str(tmp_path / "plate.vtu"), ["stress"])
    with pytest.raises(ValueError, match="no motion given for the load of 'punch'"):
        scene_from_files(SCHEMA, {"plate": str(tmp_path / "plate.vtu")}, {"punch": str(tmp_path / "plate.vtu")})


def test_export_round_trips_through_meshio(tmp_path):
    plate_file(tmp_path / "plate.vtu")
    data = scene_from_files(SCHEMA, {"plate": str(tmp_path / "plate.vtu")}, {"punch": str(tmp_path / "plate.vtu")},
                            motions={"punch": [0, 0, 1.0]}, targets=["u", "mises"])
    data = ObjectKNNGraph(3)(data)
    prediction = data["deformable"].y + 0.5
    paths = export_scene(data, SCHEMA, str(tmp_path / "out"), prediction, QUANTITIES, stem="s0",
                         tets=[torch.tensor([[0, 1, 3, 9]])])
    assert [p.rsplit("/", 1)[1] for p in paths] == ["s0_plate.vtu", "s0_punch.vtu", "s0.vtm"]
    mesh = meshio.read(paths[0])
    np.testing.assert_allclose(mesh.points, (data["deformable"].pos.double() + data.origin).numpy(), rtol=1e-6)
    np.testing.assert_allclose(mesh.point_data["target_displacement"], data["deformable"].y[:, :3].numpy())
    np.testing.assert_allclose(mesh.point_data["prediction_stress"].ravel(), prediction[:, 3].numpy())
    np.testing.assert_allclose(mesh.point_data["error_displacement"].ravel(), np.full(27, np.sqrt(3 * 0.25)),
                               rtol=1e-6)
    np.testing.assert_allclose(mesh.point_data["error_stress"], 0.5, rtol=1e-6)
    # without named quantities, every column is written
    default = meshio.read(export_scene(data, SCHEMA, str(tmp_path / "default"), prediction)[0])
    assert {"prediction_displacement", "prediction_channel_3", "target_displacement", "error_channel_3"} <= set(
        default.point_data)
    assert mesh.cells[0].type == "tetra"
    assert 's0_plate.vtu' in (tmp_path / "out" / "s0.vtm").read_text()


def write_frames(folder, numbers):
    points = np.random.default_rng(0).random((8, 3))
    for n in numbers:
        meshio.write(folder / f"plate_{n:03d}.vtu", meshio.Mesh(points, [("tetra", np.array([[0, 1, 2, 3],
                                                                                           [4, 5, 6, 7]]))]))


def test_frame_files_in_order_with_a_hole_or_a_double_named(tmp_path, recwarn):
    from torch_unisoma.io.series import read_frames

    write_frames(tmp_path, [0, 10, 20, 30])                   # output every 10 increments: even, no warning
    assert len(read_frames("plate_{frame:03d}.vtu", str(tmp_path))) == 4
    assert not [w for w in recwarn.list if "evenly numbered" in str(w.message)]
    (tmp_path / "plate_020.vtu").unlink()
    with pytest.warns(UserWarning, match=r"frames 0\.\.30 are not evenly numbered; 20 missing\?"):
        assert len(read_frames("plate_{frame:03d}.vtu", str(tmp_path))) == 3
    write_frames(tmp_path, [20])
    (tmp_path / "plate_10.vtu").write_bytes((tmp_path / "plate_010.vtu").read_bytes())
    with pytest.raises(ValueError, match=r"'plate_010\.vtu' and 'plate_10\.vtu' .* are both frame 10"):
        read_frames("plate_{frame}.vtu", str(tmp_path))


def test_float32_points_far_from_the_origin_are_warned_about(tmp_path):
    import meshio
    import numpy as np
    import pytest

    from torch_unisoma.io import read_mesh

    grid = np.stack(np.meshgrid(*[np.arange(3.0)] * 3, indexing="ij"), -1).reshape(-1, 3) * 10.0
    cells = [("vertex", np.arange(len(grid)).reshape(-1, 1))]
    far = (grid + 1.0e7).astype(np.float32)               # 10 km in mm: float32 rounds to a millimetre
    meshio.write(str(tmp_path / "far.vtu"), meshio.Mesh(far, cells))
    with pytest.warns(UserWarning, match=r"far.vtu' stores its points as float32 at 1e\+07 from the origin, "
                                         r"where they are rounded to 1"):
        read_mesh(str(tmp_path / "far.vtu"))
    meshio.write(str(tmp_path / "near.vtu"), meshio.Mesh(grid.astype(np.float32), cells))
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_mesh(str(tmp_path / "near.vtu"))             # float32 near the origin is fine
