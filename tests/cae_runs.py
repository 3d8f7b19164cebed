r"""Folders of FE runs written the way CAE tools write them, for the tests of
:mod:`torch_unisoma.datasets.files`: a hexahedral plate in millimetres far from the
origin, one VTU per frame with a point field ``U`` and a cell field ``S``, and an
STL indenter with its translation per frame in a CSV."""
from __future__ import annotations

import os

import meshio
import numpy as np
import trimesh

SITE = np.array([1.0e5, 2.0e4, 0.0])      # mm: the model sits 100 m from the origin

MANIFEST = """\
[schema]
deformable = ["plate"]
rigid = ["punch"]
loads = ["punch"]
contacts = [["plate", "punch"]]

[runs]
folders = "run_*"
eval = ["run_002"]
test = ["run_003"]
length_scale = 1e-3

[samples]
task = ["longtime", "rollout"]
target_frame = "max_load"

[solids.plate]
file = "{plate}"
displacement = "U"
targets = ["S"]

[tools.punch]
file = "punch.stl"
translation = "punch.csv"
"""


def plate_mesh(nx: int = 5, ny: int = 4, nz: int = 2, size: float = 10.0):
    r"""Points [P, 3] (mm, at SITE) and hexahedra of a structured plate."""
    grid = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1)
    points = grid.reshape(-1, 3) * size / (nx - 1) + SITE
    index = np.arange(nx * ny * nz).reshape(nx, ny, nz)
    hexes = []
    for i in range(nx - 1):
        for j in range(ny - 1):
            for k in range(nz - 1):
                c = [index[i, j, k], index[i + 1, j, k], index[i + 1, j + 1, k], index[i, j + 1, k]]
                c += [index[i, j, k + 1], index[i + 1, j, k + 1], index[i + 1, j + 1, k + 1], index[i, j + 1, k + 1]]
                hexes.append(c)
    return points, np.asarray(hexes)


def fields(points: np.ndarray, hexes: np.ndarray, depth: float):
    r"""A smooth dent under the punch: U [P, 3] and the element stress S [C] for punch depth ``depth``."""
    rel = points - points.mean(0)
    bump = np.exp(-(rel[:, 0] ** 2 + rel[:, 1] ** 2) / 20.0)
    u = np.stack([0.05 * depth * rel[:, 0] * bump, np.zeros(len(points)), -depth * bump], axis=1)
    s = 1e6 * depth * bump[hexes].mean(axis=1)
    return u, s


def write_exodus(path: str, points: np.ndarray, blocks: list[tuple[str, np.ndarray]], times: list[float],
                 nodal: dict, elemental: dict) -> None:
    r"""An Exodus II file as Exodus-based FE codes write it (netCDF4, the standard layout,
    not meshio's one-step writer): ``blocks`` of (``elem_type``, 0-based connectivity),
    ``nodal`` {name: [T, P]} scalar variables, ``elemental`` {name: [T, C]} over the
    blocks' cells in order."""
    import netCDF4

    def names(nc, key, dim, values):
        var = nc.createVariable(key, "S1", (dim, "len_name"))
        for k, name in enumerate(values):
            var[k, :len(name)] = np.array(list(name), dtype="S1")

    with netCDF4.Dataset(path, "w") as nc:
        nc.createDimension("len_name", 33)
        nc.createDimension("num_dim", 3)
        nc.createDimension("num_nodes", len(points))
        nc.createDimension("num_elem", sum(len(c) for _, c in blocks))
        nc.createDimension("num_el_blk", len(blocks))
        nc.createDimension("time_step", None)
        nc.createVariable("time_whole", "f8", ("time_step",))[:] = np.asarray(times)
        for axis, column in zip("xyz", points.T):
            nc.createVariable(f"coord{axis}", "f8", ("num_nodes",))[:] = column
        for b, (kind, cells) in enumerate(blocks, start=1):
            nc.createDimension(f"num_el_in_blk{b}", len(cells))
            nc.createDimension(f"num_nod_per_el{b}", cells.shape[1])
            var = nc.createVariable(f"connect{b}", "i4", (f"num_el_in_blk{b}", f"num_nod_per_el{b}"))
            var.elem_type = kind
            var[:] = cells + 1
        nc.createDimension("num_nod_var", len(nodal))
        names(nc, "name_nod_var", "num_nod_var", list(nodal))
        for k, values in enumerate(nodal.values(), start=1):
            nc.createVariable(f"vals_nod_var{k}", "f8", ("time_step", "num_nodes"))[:] = values
        if not elemental:
            return
        nc.createDimension("num_elem_var", len(elemental))
        names(nc, "name_elem_var", "num_elem_var", list(elemental))
        for k, values in enumerate(elemental.values(), start=1):
            start = 0
            for b, (_, cells) in enumerate(blocks, start=1):
                var = nc.createVariable(f"vals_elem_var{k}eb{b}", "f8", ("time_step", f"num_el_in_blk{b}"))
                var[:] = np.asarray(values)[:, start:start + len(cells)]
                start += len(cells)


def write_run(folder: str, i: int, frames: int = 4, form: str = "pattern") -> dict:
    r"""One run folder; ``form`` is how the plate's frames are stored: ``'pattern'``
    (plate_000.vtu ...), ``'pvd'``, ``'vtm'`` (a multiblock whose blocks are
    frames), ``'xdmf'`` (a TimeSeries) or ``'exodus'`` (one ``.e`` with every time
    step, ``U`` as ``U_x, U_y, U_z``, the hexahedra in two element blocks). Returns
    what was written, for checks."""
    os.makedirs(folder, exist_ok=True)
    points, hexes = plate_mesh()
    depths = [0.0] + [0.4 * t * (1 + 0.2 * i) for t in range(1, frames)]
    us, ss = [], []
    files = []
    for t, depth in enumerate(depths):
        u, s = fields(points, hexes, depth)
        us.append(u)
        ss.append(s)
        if form not in ("xdmf", "exodus"):
            name = f"plate_{t:03d}.vtu"
            meshio.write(os.path.join(folder, name), meshio.Mesh(points, [("hexahedron", hexes)],
                                                                  point_data={"U": u}, cell_data={"S": [s]}))
            files.append(name)
    if form == "pvd":
        entries = "".join(f'<DataSet timestep="{t * 0.1:g}" part="0" file="{f}"/>' for t, f in enumerate(files))
        with open(os.path.join(folder, "plate.pvd"), "w") as f:
            f.write(f'<?xml version="1.0"?><VTKFile type="Collection"><Collection>{entries}</Collection></VTKFile>')
    elif form == "vtm":
        blocks = "".join(f'<DataSet index="{t}" name="t{t}" file="{f}"/>' for t, f in enumerate(files))
        with open(os.path.join(folder, "plate.vtm"), "w") as f:
            f.write('<?xml version="1.0"?><VTKFile type="vtkMultiBlockDataSet"><vtkMultiBlockDataSet>'
                    f"{blocks}</vtkMultiBlockDataSet></VTKFile>")
    elif form == "xdmf":
        here = os.getcwd()
        os.chdir(folder)                       # meshio writes the .h5 beside the working directory
        try:
            with meshio.xdmf.TimeSeriesWriter("plate.xdmf") as writer:
                writer.write_points_cells(points, [("hexahedron", hexes)])
                for t, (u, s) in enumerate(zip(us, ss)):
                    writer.write_data(0.1 * t, point_data={"U": u}, cell_data={"S": [s]})
        finally:
            os.chdir(here)
    elif form == "exodus":
        half = len(hexes) // 2
        u = np.stack(us)
        write_exodus(os.path.join(folder, "plate.e"), points, [("HEX8", hexes[:half]), ("HEX8", hexes[half:])],
                     [0.1 * t for t in range(frames)], {f"U_{a}": u[:, :, k] for k, a in enumerate("xyz")},
                     {"S": np.stack(ss)})
    box = trimesh.creation.box(extents=(3.0, 3.0, 1.0))
    box.apply_translation(points.mean(0) + np.array([0.0, 0.0, 2.0]))
    box.export(os.path.join(folder, "punch.stl"))
    translation = np.array([[0.0, 0.0, -d] for d in depths])
    np.savetxt(os.path.join(folder, "punch.csv"), translation, delimiter=",", header="dx,dy,dz")
    return {"points": points, "hexes": hexes, "U": np.stack(us), "S": np.stack(ss), "translation": translation}


def write_runs(root: str, count: int = 4, frames: int = 4, form: str = "pattern") -> str:
    r"""``count`` runs under ``root`` and their manifest; returns the manifest's path."""
    plate = {"pattern": "plate_{frame:03d}.vtu", "pvd": "plate.pvd", "vtm": "plate.vtm", "xdmf": "plate.xdmf",
             "exodus": "plate.e"}[form]
    for i in range(count):
        write_run(os.path.join(root, f"run_{i:03d}"), i, frames, form)
    path = os.path.join(root, "runs.toml")
    with open(path, "w") as f:
        f.write(MANIFEST.format(plate=plate))
    return path
