r"""Your own FE runs in: a folder of runs written the way a CAE tool writes them,
trained and evaluated from the command line, predictions back on the original cells.

    python examples/own_simulations.py              # 48 runs, 3 minutes of training
    python examples/own_simulations.py --smoke      # 6 runs, a few seconds

Stand-in for your solver: MuJoCo press scenes (a plate pressed by an indenter),
written as a CAE post-processor would, in millimetres at a site 25 km from the
origin: per run a folder with one VTU per frame (the undeformed mesh, a point
field ``U`` of displacement and a cell field ``S`` of von Mises stress), the
indenter as an STL surface and its translation per frame as a CSV, plus one
``runs.toml`` manifest for the whole folder. Then, exactly what you would type:

    python -m torch_unisoma train    --config run.toml
    python -m torch_unisoma evaluate --config run.toml --checkpoint OUT/best.pt --vtu OUT/vtu
    python -m torch_unisoma report   OUT --out OUT/report
    python -m torch_unisoma predict  --config run.toml --checkpoint OUT/best.pt designs/run_* --vtu OUT/designs
"""
import argparse
import os
import subprocess
import sys

import meshio
import numpy as np
import trimesh

SITE_MM = np.array([25_000_000.0, 0.0, 0.0])   # 25 km east of the origin, in mm

MANIFEST = """\
[schema]
deformable = ["plate"]
rigid = ["indenter"]
loads = ["indenter"]
contacts = [["plate", "indenter"]]

[runs]
folders = "run_*"
eval = {eval}
test = {test}
length_scale = 1e-3          # the files are in millimetres; train in metres

[samples]
task = "longtime"
target_frame = "max_load"

[solids.plate]
file = "plate_{{frame:03d}}.vtu"
displacement = "U"
targets = ["S"]              # cell data: averaged onto the points

[tools.indenter]
file = "indenter.stl"
points = 150
translation = "indenter.csv"
"""


def write_runs(folder: str, count: int, seed: int, design: bool = False) -> None:
    """Simulates ``count`` press scenes and writes them as CAE output; a ``design`` as its
    pre-processor would, before any solve: the mesh, the indenter and its motion."""
    from torch_unisoma.datasets import SimulatedScenes

    scenes = SimulatedScenes(os.path.join(folder, ".simulated"), "press", task="rollout", num_samples=count,
                             seed=seed, progress=False)
    for i, sample in enumerate(scenes.samples):
        run = os.path.join(folder, f"run_{i:03d}")
        os.makedirs(run, exist_ok=True)
        frames_m = sample["deformable"][0].double().numpy()            # [T, N, 3] in metres
        mises = sample["extra"][0][..., 0].double().numpy()            # [T, N] in Pa
        tets = sample["tets"][0].numpy()
        mesh_mm = frames_m[0] * 1e3 + SITE_MM
        for t in range(1 if design else len(frames_m)):
            u_mm = (frames_m[t] - frames_m[0]) * 1e3
            s_cells = mises[t][tets].mean(axis=1)                      # the element's value, as solvers store it
            results = {} if design else dict(point_data={"U": u_mm}, cell_data={"S": [s_cells]})
            meshio.write(os.path.join(run, f"plate_{t:03d}.vtu"), meshio.Mesh(mesh_mm, [("tetra", tets)], **results))
        tool_m = sample["rigid"][0].double().numpy()                   # [T, M, 3]
        low, high = tool_m[0].min(0), tool_m[0].max(0)
        box = trimesh.creation.box(extents=(high - low) * 1e3)
        box.apply_translation((low + high) / 2 * 1e3 + SITE_MM)
        box.export(os.path.join(run, "indenter.stl"))
        np.savetxt(os.path.join(run, "indenter.csv"), (tool_m.mean(1) - tool_m[0].mean(0)) * 1e3,
                   delimiter=",", header="dx,dy,dz (mm) per frame")


def cli(*args: str) -> None:
    print("$ python -m torch_unisoma " + " ".join(args), flush=True)
    subprocess.run([sys.executable, "-m", "torch_unisoma", *args], check=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--folder", default="data/own_runs", help="where the runs and the manifest go")
    parser.add_argument("--out", default="runs/own_simulations", help="run folder of the training")
    parser.add_argument("--runs", type=int, default=48)
    parser.add_argument("--budget", type=float, default=180.0, help="wall-clock seconds of the training loop")
    parser.add_argument("--smoke", action="store_true", help="6 runs and a tiny model, to check the setup")
    args = parser.parse_args()
    runs = 6 if args.smoke else args.runs
    folder = os.path.abspath(args.folder)
    os.makedirs(folder, exist_ok=True)
    write_runs(folder, runs, seed=0)
    names = [f"run_{i:03d}" for i in range(runs)]
    with open(os.path.join(folder, "runs.toml"), "w") as f:
        f.write(MANIFEST.format(eval=[names[-2]] if args.smoke else 0.125, test=[names[-1]] if args.smoke else 0.125))
    config = os.path.join(folder, "run.toml")
    model = 'hidden_channels = 16\nnum_slices = 4\nheads = 2\n' if args.smoke else ""
    with open(config, "w") as f:           # without epochs (a smoke run's 2) the budget alone ends the run
        f.write(f'out = "{os.path.abspath(args.out)}"\n[data]\nsource = "files"\n'
                f'manifest = "{os.path.join(folder, "runs.toml")}"\n'
                f'[model]\nname = "unisoma"\n{model}'
                f'[train]\n{"epochs = 2" if args.smoke else ""}\nbudget = {2.0 if args.smoke else args.budget}\n'
                f'batch_size = 2\nprogress = false\n')
    out = os.path.abspath(args.out)
    cli("train", "--config", config)
    cli("evaluate", "--config", config, "--checkpoint", os.path.join(out, "best.pt"), "--vtu", os.path.join(out, "vtu"))
    cli("report", out, "--out", os.path.join(out, "report"), "--dataset", "own runs (press, VTU + STL)")
    designs = os.path.join(folder, "designs")                          # new plates and strokes, not solved
    write_runs(designs, 2, seed=1, design=True)
    cli("predict", "--config", config, "--checkpoint", os.path.join(out, "best.pt"),
        *sorted(os.path.join(designs, d) for d in os.listdir(designs) if d.startswith("run_")),
        "--vtu", os.path.join(out, "designs"))
    print(f"ParaView: open {out}/vtu/*.vtm (prediction_*, target_*, error_* on the original tetrahedra, in mm at the "
          f"site; S on the cells too, as stored) and {out}/designs/*.vtm (the new designs' prediction_*)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
