r"""torch_unisoma.io on files other projects publish (tests/data/meshes, with their licences)."""
import os

import meshio
import numpy as np
import pytest
import torch
import trimesh

from torch_unisoma import SceneSchema, validate_scene
from torch_unisoma.datasets import Quantity
from torch_unisoma.io import export_scene, read_mesh, read_solid, read_tool, scene_from_files

MESHES = os.path.join(os.path.dirname(__file__), "..", "data", "meshes")
SCHEMA = SceneSchema(deformable=["part/1"], rigid=["punch"], loads=["punch"], contacts=[("part/1", "punch")])


def mesh(*parts):
    return os.path.join(MESHES, *parts)


def test_a_file_no_reader_accepts_is_an_error_naming_it_not_an_exit(tmp_path):
    bad = tmp_path / "notes.vtu"
    bad.write_text("these are my notes, not a mesh\n")
    with pytest.raises(ValueError, match="meshio cannot read .*notes.vtu"):
        read_solid(str(bad))
    text = tmp_path / "tool.stl"
    text.write_text("solid broken\n facet normal 0 0 1\n  outer loop\n")
    with pytest.raises(ValueError, match="tool.stl"):
        read_tool(str(text), num_points=10)


def test_legacy_polydata_meshio_gives_up_on_is_an_error_not_an_exit():
    # meshio prints "Couldn't read file" and calls sys.exit(1) on VTK's own polyEx.vtk
    with pytest.raises(ValueError, match=r"read_solid: meshio cannot read .*polyEx\.vtk"):
        read_solid(mesh("vtk", "polyEx.vtk"))
    with pytest.raises(ValueError, match=r"read_tool: meshio cannot read .*polyEx\.vtk"):
        read_tool(mesh("vtk", "polyEx.vtk"))
    # and a bare KeyError (cell type 6, triangle strips) on uGridEx.vtk
    with pytest.raises(ValueError, match=r"meshio cannot read .*uGridEx\.vtk"):
        read_solid(mesh("vtk", "uGridEx.vtk"))


def test_orphan_nodes_are_dropped_and_counted_and_escaped_names_found():
    with pytest.warns(UserWarning, match="1 point\\(s\\) used by no cell"):
        points, fields = read_solid(mesh("handmade", "orphan_node.vtk"), ["Nodal Stress"])
    assert len(points) == 5 and not np.any(np.all(points == 9.0, axis=1))
    # cell values 1 and 3: nodes of the first cell only get 1, shared nodes 2, the last node 3
    np.testing.assert_allclose(fields["Nodal Stress"].ravel(), [1, 2, 2, 2, 3])


def test_abaqus_assembly_is_read_whole_with_instance_placements():
    with pytest.warns(UserWarning, match="1 point\\(s\\) used by no cell"):
        points, _ = read_solid(mesh("handmade", "two_parts_assembly.inp"))
    assert len(points) == 8 + 8 + 5                      # meshio alone keeps the last *Node block: 1 point
    assert len(meshio.read(mesh("handmade", "two_parts_assembly.inp")).points) == 1
    full = read_mesh(mesh("handmade", "two_parts_assembly.inp"))
    assert sorted(t for t, _ in full.cells) == ["hexahedron", "tetra"]
    np.testing.assert_allclose(full.points[8 + 1], [11, 0, 0])        # Block-2 node 2, translated by 10 in x
    np.testing.assert_allclose(full.points[16 + 1], [0, 21, 0], atol=1e-12)  # Pair-1 node 2: +20 y, 90° about z
    block2 = read_mesh(mesh("handmade", "two_parts_assembly.inp"), instance="block-2")
    assert len(block2.points) == 8 and block2.points[:, 0].min() == 10


def test_abaqus_keywords_that_cannot_be_honoured_are_refused(tmp_path):
    deck = open(mesh("handmade", "two_parts_assembly.inp")).read()
    inline = deck.replace("*Instance, name=Block-1, part=Block\n", "*Instance, name=Block-1, part=Block\n*Node\n1, 0, 0, 0\n")
    (tmp_path / "inline.inp").write_text(inline)
    with pytest.raises(ValueError, match=r"inline.inp: line \d+: \*Node inside \*Instance"):
        read_solid(str(tmp_path / "inline.inp"))
    (tmp_path / "other.inp").write_text(deck.replace("part=Block\n*End", "part=Block, instance=X\n*End", 1))
    with pytest.raises(ValueError, match="another model"):
        read_solid(str(tmp_path / "other.inp"))
    # flat decks are meshio's, unchanged
    points, _ = read_solid(mesh("sfepy", "abaqus_tet.inp"))
    assert len(points) == 13


@pytest.mark.parametrize("name,types", [
    (("sfepy", "beam_h7.mesh"), ["hexahedron"]),
    (("sfepy", "beam_h5t12.mesh"), ["hexahedron", "tetra"]),
    (("sfepy", "beam_w14.vtk"), ["wedge"]),
    (("vtk", "quadraticTetra01.vtu"), ["tetra10", "triangle6"]),
    (("sfepy", "abaqus_hex.inp"), ["hexahedron"]),
])
def test_export_onto_the_original_cells_of_any_type(tmp_path, name, types):
    original = read_mesh(mesh(*name))
    assert sorted({t for t, _ in original.cells}) == types
    data = scene_from_files(SCHEMA, {"part/1": mesh(*name)}, {"punch": mesh("trimesh", "unit_cube.STL")},
                            motions={"punch": [0, 0, -1.0]})
    n = data["deformable"].num_nodes
    prediction = torch.arange(4 * n, dtype=torch.float32).view(n, 4)
    paths = export_scene(data, SCHEMA, str(tmp_path), prediction, stem="s/0", meshes={"part/1": original})
    assert [os.path.basename(p) for p in paths] == ["s_0_part_1.vtu", "s_0_punch.vtu", "s_0.vtm"]
    back = meshio.read(paths[0])
    np.testing.assert_allclose(back.points, original.points)
    assert [c.type for c in back.cells] == [t for t, _ in original.cells]
    for written, (_, cells) in zip(back.cells, original.cells):
        np.testing.assert_array_equal(written.data, cells)
    node_id = data["deformable"].node_id.numpy()
    np.testing.assert_allclose(back.point_data["prediction_displacement"][node_id], prediction[:, :3].numpy())
    np.testing.assert_allclose(back.point_data["prediction_channel_3"][node_id].ravel(), prediction[:, 3].numpy())


def test_coordinates_far_from_the_origin_keep_their_precision(tmp_path):
    base = read_mesh(mesh("sfepy", "beam_h7.mesh"))
    far = base.points * 0.01 + np.array([1e5, 0, 0])             # 1 mm spacing, 100 km east
    assert len(np.unique(far.astype(np.float32), axis=0)) < len(far)   # float32 on reading would merge nodes
    path = str(tmp_path / "far.vtu")
    meshio.write(path, meshio.Mesh(far, base.cells))
    data = scene_from_files(SCHEMA, {"part/1": path}, {"punch": mesh("trimesh", "unit_cube.STL")},
                            motions={"punch": [0, 0, -1.0]})
    pos = data["deformable"].pos
    assert len(torch.unique(pos, dim=0)) == len(far)
    restored = pos.double() + data.origin
    np.testing.assert_allclose(restored.numpy(), far, rtol=0, atol=1e-9 * 1e5 + 1e-6)
    on_mesh = export_scene(data, SCHEMA, str(tmp_path / "a"), data["deformable"].pos, meshes={"part/1": read_mesh(path)})
    np.testing.assert_array_equal(meshio.read(on_mesh[0]).points, far)
    on_points = export_scene(data, SCHEMA, str(tmp_path / "b"), data["deformable"].pos)
    np.testing.assert_allclose(meshio.read(on_points[0]).points, far, rtol=0, atol=1e-6)


def test_tools_binary_ascii_open_surfaces_and_point_clouds():
    cube = read_tool(mesh("trimesh", "unit_cube.STL"))
    assert cube.shape == (8, 3) and cube.dtype == np.float64
    for name in ("unit_cube.STL", "soup.stl", "7_8ths_cube.stl", "two_objects_mixed_case_names.stl"):
        sampled = read_tool(mesh("trimesh", name), num_points=37)
        assert sampled.shape == (37, 3)
    assert not trimesh.load(mesh("trimesh", "soup.stl")).is_watertight
    two = read_tool(mesh("trimesh", "two_objects_mixed_case_names.stl"))
    assert len(two) == 16                                        # both solids of the ASCII file
    cloud = read_tool(mesh("trimesh", "points_ascii.ply"))
    assert cloud.shape == (5, 3)
    subset = read_tool(mesh("trimesh", "points_ascii.ply"), num_points=3)
    assert len(subset) == 3 and all(any(np.allclose(p, q) for q in cloud) for p in subset)
    with pytest.raises(ValueError, match="point cloud of 5 points; cannot take 9"):
        read_tool(mesh("trimesh", "points_ascii.ply"), num_points=9)


def test_motion_widths_are_checked_naming_the_tool():
    kwargs = dict(solids={"part/1": mesh("sfepy", "beam_h7.mesh")}, tools={"punch": mesh("trimesh", "unit_cube.STL")})
    with pytest.raises(ValueError, match=r"motion of tool 'punch': expected a vector \[3\].*got shape \[2\]"):
        scene_from_files(SCHEMA, motions={"punch": [0, -1.0]}, **kwargs)
    with pytest.raises(ValueError, match=r"motion of tool 'punch'.*\[8, 3\].*got shape \[5, 3\]"):
        scene_from_files(SCHEMA, motions={"punch": np.zeros((5, 3))}, tool_points=None, **kwargs)
    data = scene_from_files(SCHEMA, motions={"punch": np.ones((40, 3))}, tool_points=40, **kwargs)
    validate_scene(data, SCHEMA, {"deformable": 3, "rigid": 3, "load": 6})
    assert data["rigid"].num_nodes == 40


def test_export_checks_cells_and_quantities(tmp_path):
    data = scene_from_files(SCHEMA, {"part/1": mesh("sfepy", "beam_h7.mesh")},
                            {"punch": mesh("trimesh", "unit_cube.STL")}, motions={"punch": [0, 0, -1.0]})
    n = data["deformable"].num_nodes
    with pytest.raises(ValueError, match="quantity 'stress' needs columns \\[3\\], but the prediction/targets have 3"):
        export_scene(data, SCHEMA, str(tmp_path), torch.zeros(n, 3), [Quantity("stress", (3,))])
    with pytest.raises(ValueError, match="solid 'part/1': tets refer to point 99"):
        export_scene(data, SCHEMA, str(tmp_path), torch.zeros(n, 3), tets=[torch.tensor([[0, 1, 2, 99]])])
    assert not os.path.exists(tmp_path / "scene_part_1.vtu")


@pytest.mark.parametrize("extension,module", [(".xdmf", "h5py"), (".e", "netCDF4")])
def test_xdmf_and_exodus_read_with_the_io_extra(tmp_path, extension, module):
    pytest.importorskip(module)
    base = read_mesh(mesh("sfepy", "beam_h7.mesh"))
    path = str(tmp_path / f"beam{extension}")
    here = os.getcwd()
    os.chdir(tmp_path)                      # meshio's XDMF writer puts its .h5 in the working directory
    try:
        meshio.write(path, meshio.Mesh(base.points, base.cells, point_data={"T": base.points[:, 0]}))
    finally:
        os.chdir(here)
    points, fields = read_solid(path, ["T"])
    np.testing.assert_allclose(points, base.points)
    np.testing.assert_allclose(fields["T"].ravel(), base.points[:, 0])


def test_export_takes_the_original_mesh_as_read_as_a_path_or_as_a_meshio_mesh(tmp_path):
    # a shell part (quads in 3-D, as sheet-metal models are meshed) exported onto its own cells
    n = 6
    xs, ys = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    points = np.stack([xs.ravel(), ys.ravel(), 0.1 * xs.ravel() ** 2], axis=1)
    quads = np.array([[i * n + j, i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j]
                      for i in range(n - 1) for j in range(n - 1)])
    path = str(tmp_path / "sheet.vtu")
    meshio.write(path, meshio.Mesh(points, [("quad", quads)], cell_data={"S": [np.arange(len(quads), dtype=float)]}))
    data = scene_from_files(SCHEMA, {"part/1": path}, {"punch": mesh("trimesh", "unit_cube.STL")},
                            motions={"punch": [0, 0, -1.0]}, targets=["S"])
    prediction = torch.rand(data["deformable"].num_nodes, 1)
    written = []
    for i, original in enumerate((read_mesh(path), path, meshio.read(path))):
        paths = export_scene(data, SCHEMA, str(tmp_path / str(i)), prediction, meshes={"part/1": original})
        back = meshio.read(paths[0])
        assert [c.type for c in back.cells] == ["quad"] and np.array_equal(back.cells[0].data, quads)
        written.append(back.point_data["prediction_output"])
    np.testing.assert_array_equal(written[0], written[1])
    np.testing.assert_array_equal(written[0], written[2])
    with pytest.raises(TypeError, match=r"meshes\['part/1'\] must be a SolidMesh .* got int"):
        export_scene(data, SCHEMA, str(tmp_path / "x"), prediction, meshes={"part/1": 3})


def test_a_field_the_file_stores_on_cells_goes_back_onto_the_cells(tmp_path):
    # a 2 x 1 strip of quads with S on its cells, as shell and solid element output is stored
    points = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0]], dtype=float)
    quads = np.array([[0, 1, 4, 3], [1, 2, 5, 4]])
    on_cells, on_points = str(tmp_path / "cells.vtu"), str(tmp_path / "points.vtu")
    meshio.write(on_cells, meshio.Mesh(points, [("quad", quads)], cell_data={"S": [np.array([1.0, 3.0])]}))
    meshio.write(on_points, meshio.Mesh(points, [("quad", quads)], point_data={"S": np.arange(6.0)}))
    data = scene_from_files(SCHEMA, {"part/1": on_cells}, {"punch": mesh("trimesh", "unit_cube.STL")},
                            motions={"punch": [0, 0, -1.0]}, targets=["S"], length_scale=1.0)
    prediction = torch.arange(6, dtype=torch.float32)[:, None]
    stress = [Quantity("S", (0,))]
    back = meshio.read(export_scene(data, SCHEMA, str(tmp_path / "a"), prediction, stress,
                                    meshes={"part/1": on_cells})[0])
    # each cell the mean of its nodes: (0 + 1 + 4 + 3) / 4 and (1 + 2 + 5 + 4) / 4
    np.testing.assert_allclose(back.cell_data["prediction_S"][0].ravel(), [2.0, 3.0])
    # the targets were averaged onto the points (node 1: (1 + 3) / 2) and back onto the cells
    np.testing.assert_allclose(back.point_data["target_S"].ravel(), [1, 2, 3, 1, 2, 3])
    np.testing.assert_allclose(back.cell_data["target_S"][0].ravel(), [1.5, 2.5])
    np.testing.assert_allclose(back.cell_data["error_S"][0].ravel(), [0.5, 0.5])
    assert "prediction_S" in back.point_data
    # a point field stays on the points only
    back = meshio.read(export_scene(data, SCHEMA, str(tmp_path / "b"), prediction, stress,
                                    meshes={"part/1": on_points})[0])
    assert "prediction_S" in back.point_data and not back.cell_data


def test_an_exodus_file_gives_every_time_step_and_joins_vector_components(tmp_path):
    pytest.importorskip("netCDF4")
    import warnings

    from cae_runs import write_exodus
    from torch_unisoma.io import read_frames

    base = read_mesh(mesh("sfepy", "beam_h5t12.mesh"))            # hexahedra and tetrahedra: two blocks
    (hex_kind, hexes), (tet_kind, tets) = [(t, c) for t, c in base.cells]
    steps, n = 5, len(base.points)
    disp = np.random.default_rng(0).normal(size=(steps, n, 2))
    stress = np.arange(steps * len(hexes), dtype=float).reshape(steps, len(hexes))
    path = str(tmp_path / "beam.e")
    # a 2-D displacement (no disp_z), and an element variable only the hexahedra define
    write_exodus(path, base.points, [("HEX8", hexes), ("TETRA4", tets)], [0.0, 0.5, 1.0, 1.5, 2.0],
                 {"disp_x": disp[..., 0], "disp_y": disp[..., 1]}, {})
    import netCDF4
    with netCDF4.Dataset(path, "a") as nc:
        nc.createDimension("num_elem_var", 1)
        nc.createVariable("name_elem_var", "S1", ("num_elem_var", "len_name"))[0, :1] = np.array(["s"], dtype="S1")
        nc.createVariable("vals_elem_var1eb1", "f8", ("time_step", "num_el_in_blk1"))[:] = stress
    with warnings.catch_warnings():
        warnings.simplefilter("error")                   # meshio's "Skipping some time data" is not raised
        frames = read_frames("beam.e", str(tmp_path))
        first = read_mesh(path)
    assert len(frames) == steps and [t for t, _ in first.cells] == [hex_kind, tet_kind]
    for t, frame in enumerate(frames):
        np.testing.assert_array_equal(frame.points, base.points)
        vector = frame.field("disp")                     # disp_x, disp_y joined; z is zero
        np.testing.assert_array_equal(vector[:, :2], disp[t][frame.used])
        assert not vector[:, 2].any()
        assert set(frame.cell_data) == {"s"} and np.isnan(frame.cell_data["s"][1]).all()
    np.testing.assert_array_equal(first.field("DISP"), frames[0].field("disp"))   # step 0, any case


def test_a_real_exodus_analysis_every_step_and_its_parts_as_blocks():
    # SEACAS's crush test: a hexahedral block (block_2) pressed by a rigid one (block_1)
    pytest.importorskip("netCDF4")
    import netCDF4

    from torch_unisoma.io import read_frames

    folder = os.path.dirname(mesh("seacas", "block_crush_1.ex2"))
    with netCDF4.Dataset(mesh("seacas", "block_crush_1.ex2")) as nc:
        names = ["".join(c.decode() for c in row if c) for row in nc.variables["name_nod_var"][:].data]
        raw = np.stack([nc.variables[f"vals_nod_var{names.index(f'displ_{a}') + 1}"][:] for a in "xyz"], axis=-1)
        times = nc.variables["time_whole"][:]
    whole = read_frames("block_crush_1.ex2", folder)
    assert len(whole) == len(raw) == 11 and [t for t, _ in whole[0].cells] == ["hexahedron", "hexahedron", "vertex"]
    for frame, displ in zip(whole, raw):
        np.testing.assert_array_equal(frame.field("displ"), displ[frame.used])   # displ_x/y/z as one vector
    assert np.abs(raw[-1]).max() > 0.1 and np.all(np.diff(times) > 0)
    # the sphere block defines none of the stresses: NaN there, not a zero that looks like data
    assert np.isnan(whole[-1].field("vonmises")).sum() == 1
    block = read_frames("block_crush_1.ex2", folder, block="block_2")
    assert [(t, len(c)) for t, c in block[0].cells] == [("hexahedron", 128)]
    assert len(block[0].used) == 225 and block[0].num_orphans == 0 and block[0].excluded == 17
    stress = block[-1].field("vonmises")
    assert np.isfinite(stress).all() and stress.max() > 1e6
    stresses = {f"stress_{c}" for c in ("xx", "yy", "zz", "xy", "yz", "zx")}
    assert set(block[0].cell_data) == stresses | {"vonmises", "processor_id"}
    tool = read_frames("block_crush_1.ex2", folder, block=1)                # by id
    np.testing.assert_allclose(tool[-1].field("displ")[:, 0], 0.1, rtol=1e-6)   # the rigid block moves 0.1 in x
    with pytest.raises(ValueError, match=r"no element block 'lid' \(blocks: block_1 \(id 1\), block_2 \(id 2\), "
                                         r"RigidBodyOutputPart \(id 3\)\)"):
        read_frames("block_crush_1.ex2", folder, block="lid")


def test_an_exodus_read_for_some_fields_reads_only_those_and_still_names_the_rest():
    pytest.importorskip("netCDF4")
    from torch_unisoma.io import read_frames

    folder = os.path.dirname(mesh("seacas", "block_crush_1.ex2"))
    frames = read_frames("block_crush_1.ex2", folder, block="block_2", fields=["displ", "vonmises"])
    assert set(frames[0].point_data) == {"displ_x", "displ_y", "displ_z"} and set(frames[0].cell_data) == {"vonmises"}
    every = read_frames("block_crush_1.ex2", folder, block="block_2")
    np.testing.assert_array_equal(frames[-1].field("vonmises"), every[-1].field("vonmises"))
    with pytest.raises(ValueError, match=r"no point or cell field 'peeq' \(fields: \[.*'carea'.*'stress_xx'"):
        frames[0].field("peeq")


def test_a_single_scene_reads_an_exodus_file_at_the_step_asked_for(tmp_path):
    pytest.importorskip("netCDF4")
    from torch_unisoma.io import read_frames

    path = mesh("seacas", "block_crush_1.ex2")
    every = read_frames(os.path.basename(path), os.path.dirname(path))
    tools = {"punch": mesh("trimesh", "unit_cube.STL")}
    last = scene_from_files(SCHEMA, {"part/1": path}, tools, {"punch": [0, 0, -1.0]}, targets=["displ"], step=-1)
    np.testing.assert_allclose(last["deformable"].y.numpy(), every[-1].field("displ"), rtol=1e-6, atol=1e-7)
    third = scene_from_files(SCHEMA, {"part/1": path}, tools, {"punch": [0, 0, -1.0]}, targets=["displ"], step=3)
    np.testing.assert_allclose(third["deformable"].y.numpy(), every[3].field("displ"), rtol=1e-6, atol=1e-7)
    assert not torch.equal(last["deformable"].y, third["deformable"].y)
    torch.testing.assert_close(last["deformable"].pos, third["deformable"].pos)     # the mesh's points either way
    with pytest.raises(ValueError, match=rf"block_crush_1.ex2' has {len(every)} time step\(s\) \(0..{len(every) - 1}\)"):
        scene_from_files(SCHEMA, {"part/1": path}, tools, {"punch": [0, 0, -1.0]}, targets=["displ"], step=99)
    with pytest.raises(ValueError, match=r"step=2 applies to Exodus files"):
        scene_from_files(SCHEMA, {"part/1": mesh("vtk", "uGridEx.vtk")}, tools, {"punch": [0, 0, -1.0]}, step=2)
