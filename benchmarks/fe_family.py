r"""The third benchmark problem: a family of real FE runs, solved by CalculiX.

A steel or aluminium block (C3D8 hexahedra, elasto-plastic, geometrically
non-linear) is indented by a rigid punch, square or round, at a random place on
its top face, to a random depth in 6 equal increments. The punch is bonded to
the block where it touches: the top-face nodes under its footprint follow it
(prescribed displacement), the bottom face is fixed. CalculiX steps
automatically and writes the results at the 6 fixed times. Each run is what a CAE
user has after solving it and converting the results with ccx2paraview:

- ``job.inp`` (the deck), ``job.frd`` / ``job.dat`` (CalculiX's results);
- ``job.1.vtu`` … ``job.7.vtu`` (ccx2paraview, one per increment; frame 1 is the
  unloaded state): displacement ``U`` on the points, in millimetres, the block
  10 km from the origin (the site's coordinates: CalculiX's ``.frd`` keeps 6
  significant digits of a coordinate, a 100 mm resolution there, so the model is
  solved about its own corner and the points of each VTU are written at the site,
  exactly, in float64, as a user's export with a survey offset would), plus
  ccx2paraview's nodal
  stress tensor ``S`` and ``S_Mises``; and, added here from the integration-point
  stresses of ``job.dat`` (``*EL PRINT``), the element stress ``MISES`` (von Mises,
  MPa, the mean over the element's 8 integration points, as Abaqus names it) as
  cell data;
- ``punch.stl`` (the punch at frame 1, ASCII: a binary STL's float32 would round
  the site's coordinates to a millimetre) and ``punch.csv`` (its translation per
  frame, mm).

``runs.toml`` beside the runs is the manifest that trains on them:
``python -m torch_unisoma train --config run.toml`` with ``data.manifest`` set to it.

Needs CalculiX (Debian's ``calculix-ccx``, 2.20: ``apt-get install calculix-ccx``;
GPL-2.0, called as a program, not distributed) and ccx2paraview with VTK
(``pip install 'torch_unisoma[fe]'``; ccx2paraview GPL-3.0, VTK BSD-3-clause).
The runs this script writes are the project's own (the package's licence).

    python benchmarks/fe_family.py --out data/fe_indent --runs 200 --workers 2
"""
from __future__ import annotations

import argparse
import concurrent.futures as futures
import json
import os
import re
import shutil
import subprocess
import sys
import time

import numpy as np

SITE = np.array([1.0e7, 2.0e6, 3.5e5])          # mm: 10 km east, 2 km north, 350 m up
MESH = (10, 10, 5)                               # elements along x, y, z
INCREMENTS = 6
MATERIALS = {                                    # E (MPa), nu, yield (MPa), hardening slope (MPa)
    "steel": (210000.0, 0.30, (250.0, 450.0), 1500.0),
    "aluminium": (70000.0, 0.33, (120.0, 280.0), 700.0),
}

MANIFEST = """\
# A family of CalculiX runs: a block indented by a rigid punch (benchmarks/fe_family.py).
[schema]
deformable = ["block"]
rigid = ["punch"]
loads = ["punch"]
contacts = [["block", "punch"]]

[runs]
folders = "run_*"
eval = 0.1
test = 0.1
seed = 0
length_scale = 1e-3          # the files are in mm

[samples]
task = "longtime"
input_frame = 1              # job.1.vtu: the unloaded state
target_frame = "max_load"

[solids.block]
file = "job.{frame}.vtu"
displacement = "U"
targets = ["MISES"]          # von Mises per element (cell data), MPa
deck = "job.inp"             # the run's own deck: its *MATERIAL gives every point its material
constants = ["young", "yield"]

[tools.punch]
file = "punch.stl"
translation = "punch.csv"
points = 200                 # 200 surface points rather than the STL's vertices (8 for a square punch)
"""


def design(rng: np.random.Generator, mesh=MESH) -> dict:
    r"""One run's parameters: block size, punch shape, size, place and depth, material, and
    the elements along x, y, z."""
    size = [float(rng.uniform(30, 50)), float(rng.uniform(30, 50)), float(rng.uniform(15, 25))]
    half = float(rng.uniform(4, 9))
    margin = half + 3
    centre = [float(rng.uniform(margin, size[0] - margin)), float(rng.uniform(margin, size[1] - margin))]
    material = str(rng.choice(list(MATERIALS)))
    low, high = MATERIALS[material][2]
    return {"size": size, "shape": str(rng.choice(["square", "round"])), "half": half, "centre": centre,
            "depth": float(rng.uniform(0.3, 1.2)), "material": material,
            "yield": float(rng.uniform(low, high)), "mesh": [int(n) for n in mesh]}


def block_mesh(size, mesh=MESH) -> tuple[np.ndarray, np.ndarray]:
    r"""Local node coordinates [P, 3] (mm) and C3D8 connectivity [C, 8] (0-based)."""
    nx, ny, nz = mesh
    axes = [np.linspace(0, s, n + 1) for s, n in zip(size, mesh)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    index = np.arange(len(grid)).reshape(nx + 1, ny + 1, nz + 1)
    cells = []
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                c = [index[i, j, k], index[i + 1, j, k], index[i + 1, j + 1, k], index[i, j + 1, k]]
                cells.append(c + [index[i, j, k + 1], index[i + 1, j, k + 1], index[i + 1, j + 1, k + 1],
                                  index[i, j + 1, k + 1]])
    return grid, np.asarray(cells)


def under_punch(local: np.ndarray, p: dict) -> np.ndarray:
    top = np.isclose(local[:, 2], p["size"][2])
    dx, dy = local[:, 0] - p["centre"][0], local[:, 1] - p["centre"][1]
    inside = (np.maximum(abs(dx), abs(dy)) <= p["half"]) if p["shape"] == "square" else (np.hypot(dx, dy) <= p["half"])
    return np.flatnonzero(top & inside)


def _set(name: str, nodes) -> list[str]:
    ids = [str(n + 1) for n in nodes]
    return [f"*NSET, NSET={name}"] + [", ".join(ids[i:i + 12]) for i in range(0, len(ids), 12)]


def deck(p: dict) -> str:
    r"""The CalculiX input: the block at the site, the punch's nodes, two steps (an unloaded
    increment, then the indentation in ``INCREMENTS`` equal increments)."""
    local, cells = block_mesh(p["size"], p.get("mesh", MESH))
    points = local                 # about the block's corner: see the module docstring
    e, nu, _, hardening = MATERIALS[p["material"]]
    lines = ["*HEADING", f"block indented by a {p['shape']} punch", "*NODE"]
    lines += [f"{n + 1}, {x:.6f}, {y:.6f}, {z:.6f}" for n, (x, y, z) in enumerate(points)]
    lines += ["*ELEMENT, TYPE=C3D8, ELSET=EALL"] + [f"{k + 1}, " + ", ".join(str(v + 1) for v in c)
                                                  for k, c in enumerate(cells)]
    lines += _set("FIX", np.flatnonzero(np.isclose(local[:, 2], 0.0))) + _set("PUNCH", under_punch(local, p))
    lines += [f"*MATERIAL, NAME={p['material'].upper()}", "*ELASTIC", f"{e:.1f}, {nu}", "*PLASTIC",
              f"{p['yield']:.3f}, 0.", f"{p['yield'] + hardening * 0.2:.3f}, 0.2",
              f"*SOLID SECTION, ELSET=EALL, MATERIAL={p['material'].upper()}",
              "*BOUNDARY", "FIX, 1, 3, 0.", "PUNCH, 1, 2, 0."]
    # results at fixed times, whatever increments CalculiX's automatic stepping takes to get there
    times = ", ".join(f"{k / INCREMENTS:.8f}" for k in range(1, INCREMENTS + 1))
    lines += ["*TIME POINTS, NAME=OUT", times]
    output = ["*NODE FILE, TIME POINTS=OUT", "U", "*EL FILE, TIME POINTS=OUT", "S",
              "*EL PRINT, ELSET=EALL, TIME POINTS=OUT", "S", "*END STEP"]
    lines += ["*STEP, NLGEOM, INC=100", "*STATIC, DIRECT", "1., 1.", "*BOUNDARY", "PUNCH, 3, 3, 0.",
              "*NODE FILE", "U", "*EL FILE", "S", "*EL PRINT, ELSET=EALL", "S", "*END STEP"]
    lines += ["*STEP, NLGEOM, INC=1000", "*STATIC", f"{1.0 / INCREMENTS:.8f}, 1., 1e-6, {1.0 / INCREMENTS:.8f}",
              "*BOUNDARY", f"PUNCH, 3, 3, {-p['depth']:.6f}"] + output
    return "\n".join(lines) + "\n"


def element_mises(dat: str, num_cells: int) -> list[np.ndarray]:
    r"""Per output increment of ``job.dat``, the von Mises stress of each element: the mean
    over its integration points of :math:`\sqrt{\tfrac32 s:s}`."""
    blocks = re.split(r"\n\s*stresses \(elem, integ\.pnt\.,sxx,syy,szz,sxy,sxz,syz\)[^\n]*\n", "\n" + dat)[1:]
    out = []
    for block in blocks:
        rows = []
        for line in block.strip().splitlines():
            parts = line.split()
            if len(parts) != 8:
                break
            rows.append([float(v) for v in parts])
        values = np.asarray(rows)
        s = values[:, 2:]
        mean = s[:, :3].mean(axis=1, keepdims=True)
        dev = s[:, :3] - mean
        mises = np.sqrt(1.5 * ((dev ** 2).sum(1) + 2 * (s[:, 3:] ** 2).sum(1)))
        element = values[:, 0].astype(int) - 1
        out.append(np.bincount(element, mises, num_cells) / np.maximum(np.bincount(element, None, num_cells), 1))
    return out


def _punch(p: dict, folder: str) -> None:
    import trimesh

    height = 5.0
    if p["shape"] == "square":
        tool = trimesh.creation.box(extents=(2 * p["half"], 2 * p["half"], height))
    else:
        tool = trimesh.creation.cylinder(radius=p["half"], height=height, sections=32)
    tool.apply_translation(SITE + [p["centre"][0], p["centre"][1], p["size"][2] + height / 2])
    tool.export(os.path.join(folder, "punch.stl"), file_type="stl_ascii")
    depth = np.concatenate([[0.0], p["depth"] * np.arange(1, INCREMENTS + 1) / INCREMENTS])
    np.savetxt(os.path.join(folder, "punch.csv"), np.stack([0 * depth, 0 * depth, -depth], 1), delimiter=",",
               header="dx,dy,dz (mm), one row per frame from job.1.vtu", fmt="%.8f")


def solve(folder: str, p: dict) -> float:
    r"""Writes, solves and converts one run in ``folder``; returns CalculiX's seconds."""
    import meshio

    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, "job.inp"), "w") as f:
        f.write(deck(p))
    start = time.perf_counter()
    done = subprocess.run(["ccx", "job"], cwd=folder, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if done.returncode or "Job finished" not in done.stdout:
        raise RuntimeError(f"{folder}: CalculiX failed:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    converter = shutil.which("ccx2paraview") or os.path.join(os.path.dirname(sys.executable), "ccx2paraview")
    subprocess.run([converter, "job.frd", "vtu"], cwd=folder, check=True, capture_output=True)
    frames = sorted((int(m.group(1)), name) for name in os.listdir(folder)
                    if (m := re.fullmatch(r"job\.(\d+)\.vtu", name)))
    num_cells = int(np.prod(p.get("mesh", MESH)))
    with open(os.path.join(folder, "job.dat")) as f:
        stresses = element_mises(f.read(), num_cells)
    if len(stresses) != len(frames) or len(frames) != INCREMENTS + 1:
        raise RuntimeError(f"{folder}: {len(frames)} frames from ccx2paraview, {len(stresses)} in job.dat, "
                           f"expected {INCREMENTS + 1}")
    local, _ = block_mesh(p["size"], p.get("mesh", MESH))
    for (_, name), s in zip(frames, stresses):
        path = os.path.join(folder, name)
        mesh = meshio.read(path)
        if mesh.points.shape != local.shape or np.abs(mesh.points - local).max() > 1e-3:
            raise RuntimeError(f"{path}: ccx2paraview's points are not the deck's nodes in order")
        mesh.points = local + SITE               # exact, float64, at the site
        mesh.cell_data["MISES"] = [s]
        meshio.write(path, mesh)
    _punch(p, folder)
    with open(os.path.join(folder, "design.json"), "w") as f:
        json.dump(p, f, indent=1)
    for name in ("job.12d", "job.cvg", "job.sta", "spooles.out"):
        if os.path.exists(os.path.join(folder, name)):
            os.remove(os.path.join(folder, name))
    return seconds


def _one(args) -> tuple[str, float]:
    folder, p = args
    if os.path.exists(os.path.join(folder, "design.json")):      # done already: resumable
        return folder, 0.0
    if os.path.isdir(folder):
        shutil.rmtree(folder)
    return folder, solve(folder, p)


def write_family(out: str, runs: int, seed: int = 0, workers: int = 2, mesh=MESH, slim: bool = False) -> str:
    r"""``runs`` runs under ``out`` and their manifest; returns the manifest's path. ``slim``
    keeps only what the manifest reads (the VTU files, the punch and its motion): the
    tests' tiny copy (``tests/fixtures/fe_indent_tiny``)."""
    if shutil.which("ccx") is None:
        raise SystemExit("CalculiX is not installed: apt-get install calculix-ccx")
    rng = np.random.default_rng(seed)
    jobs = [(os.path.join(out, f"run_{i:03d}"), design(rng, mesh)) for i in range(runs)]
    os.makedirs(out, exist_ok=True)
    start, solver = time.perf_counter(), 0.0
    with futures.ProcessPoolExecutor(workers) as pool:
        for k, (folder, seconds) in enumerate(pool.map(_one, jobs), 1):
            solver += seconds
            if k % 10 == 0 or k == runs:
                print(f"{k}/{runs} runs ({time.perf_counter() - start:.0f} s)", flush=True)
    if slim:
        for folder, _ in jobs:
            for name in os.listdir(folder):
                if not (name.endswith(".vtu") or name in ("punch.stl", "punch.csv", "design.json", "job.inp")):
                    os.remove(os.path.join(folder, name))
    path = os.path.join(out, "runs.toml")
    with open(path, "w") as f:
        f.write(MANIFEST)
    version = subprocess.run(["ccx", "-v"], capture_output=True, text=True).stdout.strip()
    with open(os.path.join(out, "README.txt"), "w") as f:
        f.write(f"{runs} CalculiX runs (seed {seed}) written by benchmarks/fe_family.py.\n{version}\n"
                f"CalculiX time in all: {solver:.0f} s.\n")
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="data/fe_indent")
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--mesh", type=int, nargs=3, default=list(MESH), metavar=("NX", "NY", "NZ"),
                        help="elements along x, y, z")
    parser.add_argument("--slim", action="store_true", help="keep only the files the manifest reads")
    args = parser.parse_args()
    print(write_family(args.out, args.runs, args.seed, args.workers, tuple(args.mesh), args.slim))


if __name__ == "__main__":
    main()
