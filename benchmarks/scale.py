r"""Memory and time against scene size: training steps from 50 k to 1 M points in
both memory modes (and the authors' code), and prediction up to 10 M points.

The scene: one deformable object of N points (``torch_unisoma.random_scene``,
kNN edges with k=3), one 2,000-point tool and its load; the paper's widths (C=128,
M=32, 8 heads, 2 layers, r=4); fp32. Every configuration runs in a fresh process.

Training (per N and mode): one step = forward, relative L2, backward, Adam. Reported:
seconds per step (median of ``--reps`` after one warm-up step) and the process's peak
RSS during the steps (``VmHWM``, reset once the scene, model and optimizer exist),
whole and per point above the RSS before the first step. On CUDA: max allocated.

Prediction (per N): the stages a user runs, each with its own peak RSS (``VmHWM``
reset before it) and time: the scene (points, tool, targets), kNN edges
(``ObjectKNNGraph``), normalisation, the model (``memory="auto"``: blocks of points),
back to physical units, metrics (``scene_metrics``), VTU export (``export_scene``).

    python benchmarks/scale.py                                  # the full table (about 25 min on 2 cores)
    python benchmarks/scale.py --train 50000 200000 --predict 1000000
    python benchmarks/scale.py --reference PATH                 # also the authors' code (a local clone)
    python benchmarks/scale.py --json out.json --plot out.png

The authors' code (github.com/therontau0054/Unisoma) is never vendored here.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import torch

TOOL_POINTS = 2_000
PAPER = dict(emb_dim=128, slice_num=32, use_edge=True, load_dim=6, rigid_dim=3, input_deformable_dim=3,
             processor_num=2, attention_heads_num=8, mlp_ratio=4, dropout=0.0, bias=False, act="gelu",
             output_deformable_dim=4, load_num=1, rigid_num=1, deformable_num=1, contact_id=[[0, 1]])


# -- memory of this process -------------------------------------------------------------
def _status(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    raise RuntimeError(f"/proc/self/status has no {field}")


def rss() -> int:
    return _status("VmRSS")


def peak_rss() -> int:
    return _status("VmHWM")


def reset_peak() -> None:
    """Resets VmHWM to the current RSS (Linux: ``clear_refs`` 5)."""
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


class Stage:
    """Time and peak RSS of a block of work: ``with Stage(out, 'knn'): ...``."""

    def __init__(self, out: dict, name: str, device: str = "cpu") -> None:
        self.out, self.name, self.device = out, name, device

    def __enter__(self):
        reset_peak()
        if self.device == "cuda":
            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc):
        if self.device == "cuda":
            torch.cuda.synchronize()
        entry = dict(s=time.perf_counter() - self.start, peak_rss_mib=peak_rss() / 2**20)
        if self.device == "cuda":
            entry["cuda_peak_mib"] = torch.cuda.max_memory_allocated() / 2**20
        self.out[self.name] = entry
        print(f"  {self.name}: {entry['s']:.1f} s, peak RSS {entry['peak_rss_mib']:.0f} MiB", file=sys.stderr, flush=True)


# -- the scene ------------------------------------------------------------------------------
def schema():
    from torch_unisoma.compat import schema_from_reference_kwargs

    return schema_from_reference_kwargs(PAPER)


def make_scene(points: int, seed: int = 0):
    from torch_unisoma import random_scene

    return random_scene(schema(), points, TOOL_POINTS, out_channels=PAPER["output_deformable_dim"],
                        generator=torch.Generator().manual_seed(seed), shuffle=False)


def knn(data):
    from torch_unisoma.transforms import ObjectKNNGraph

    return ObjectKNNGraph(3)(data)


def relative_l2(pred, target):
    return (pred - target).norm() / target.norm()


def ours(data, mode: str, device: str):
    from torch_unisoma.compat import unisoma_from_reference_kwargs

    model = unisoma_from_reference_kwargs(PAPER, memory=mode).to(device)
    data = data.to(device)
    y = data["deformable"].y
    return model, lambda: relative_l2(model(data), y)


def reference(data, path: str, device: str):
    from torch_unisoma.data import MESH_EDGE

    sys.path.insert(0, path)
    from model.unisoma import Unisoma as ReferenceUnisoma  # the user's local copy of the authors' code

    model = ReferenceUnisoma(**PAPER).to(device)
    one = lambda t: t.unsqueeze(0).to(device)
    loads, rigid, deformable = [one(data["load"].x)], [one(data["rigid"].x)], [one(data["deformable"].x)]
    edges = [(one(data[MESH_EDGE].edge_attr), one(data[MESH_EDGE].edge_index.t()))]
    y = data["deformable"].y.to(device)
    return model, lambda: relative_l2(model(loads, rigid, deformable, edges)[0][0], y)


# -- one configuration, in this process -------------------------------------------------
def train_one(points: int, impl: str, device: str, reps: int, ref_path: str | None) -> dict:
    torch.manual_seed(0)
    result = dict(kind="train", points=points, impl=impl, device=device)
    data = knn(make_scene(points))
    result["edges"] = int(data["deformable", "mesh", "deformable"].edge_index.size(1))
    if impl == "reference":
        model, loss_fn = reference(data, ref_path, device)
    else:
        model, loss_fn = ours(data, impl.split(":")[1], device)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-4)
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)

    def step():
        loss = loss_fn()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    reset_peak()
    base = rss()
    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
        base_cuda = torch.cuda.memory_allocated()
    times = []
    for i in range(reps + 1):
        sync()
        start = time.perf_counter()
        step()
        sync()
        if i:               # the first step builds kernels and the optimizer state
            times.append(time.perf_counter() - start)
    peak = peak_rss()
    result.update(s_per_step=statistics.median(times), steps=times, rss_before_step_mib=base / 2**20,
                  peak_rss_mib=peak / 2**20, bytes_per_point=(peak - base) / points)
    if device == "cuda":
        result["cuda_peak_mib"] = torch.cuda.max_memory_allocated() / 2**20
        result["cuda_bytes_per_point"] = (torch.cuda.max_memory_allocated() - base_cuda) / points
    return result


def predict_one(points: int, device: str) -> dict:
    from torch_unisoma.io import export_scene
    from torch_unisoma.training import SceneNormalizer
    from torch_unisoma.training.losses import scene_metrics
    from torch_unisoma.compat import unisoma_from_reference_kwargs
    from torch_unisoma.io.write import default_quantities

    torch.manual_seed(0)
    stages: dict = {}
    result = dict(kind="predict", points=points, device=device, stages=stages)
    with Stage(stages, "scene"):
        data = make_scene(points)
    with Stage(stages, "knn"):
        data = knn(data)
    # statistics from a small scene of the same family: fitting is not what is measured
    normalizer = SceneNormalizer(schema(), {"deformable": 3, "rigid": 3, "load": 6}, 4)
    normalizer.fit([knn(make_scene(2_000, seed=1))])
    model = unisoma_from_reference_kwargs(PAPER).eval()          # memory="auto"
    model, normalizer, data = model.to(device), normalizer.to(device), data.to(device)
    with torch.no_grad():
        with Stage(stages, "normalise", device):
            inputs = normalizer.inputs(data)
        with Stage(stages, "model", device):
            out = model(inputs)
        del inputs
        with Stage(stages, "denormalise", device):
            pred = normalizer.outputs(out, data["deformable"].object_id)
        del out
        with Stage(stages, "metrics", device):
            d = data["deformable"]
            metrics = scene_metrics(pred, d.y, d.pos, d.object_id, None, ["solid"], default_quantities(4))
        result["metrics"] = metrics.flatten().tolist()
    with tempfile.TemporaryDirectory() as tmp:
        with Stage(stages, "export"):
            paths = export_scene(data.cpu(), schema(), tmp, pred.cpu(), multiblock=False)
        result["vtu_mib"] = sum(os.path.getsize(p) for p in paths) / 2**20
    result["peak_rss_mib"] = max(s["peak_rss_mib"] for s in stages.values())
    return result


# -- the driver ---------------------------------------------------------------------------
def run_fresh(args: list[str]) -> dict:
    done = subprocess.run([sys.executable, __file__, "--one", *args], capture_output=True, text=True)
    if done.returncode != 0:
        return dict(args=args, error=(done.stderr or done.stdout)[-2000:], returncode=done.returncode)
    return json.loads(done.stdout.strip().splitlines()[-1])


def machine(device: str) -> dict:
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    info = dict(cpu=cpu, cores=os.cpu_count(), threads=torch.get_num_threads(), torch=torch.__version__,
                python=platform.python_version(), date=time.strftime("%Y-%m-%d"))
    if device == "cuda":
        info["gpu"] = torch.cuda.get_device_name(0)
    try:
        info["load_average_start"] = os.getloadavg()
    except OSError:
        pass
    return info


def table(results: list[dict]) -> str:
    lines = ["| points | impl | s/step | peak RSS | bytes/point above the step's start |",
             "|---|---|---|---|---|"]
    for r in results:
        if r.get("kind") != "train":
            continue
        if "error" in r:
            lines.append(f"| {r['points']:,} | {r['impl']} | – | – | failed: {r['error'].splitlines()[-1][:60]} |")
            continue
        lines.append(f"| {r['points']:,} | {r['impl']} | {r['s_per_step']:.2f} | {r['peak_rss_mib'] / 1024:.2f} GiB "
                     f"| {r['bytes_per_point']:,.0f} |")
    for r in results:
        if r.get("kind") != "predict" or "error" in r:
            continue
        lines += ["", f"prediction, {r['points']:,} points: peak RSS per stage (GiB) and seconds", "",
                  "| stage | peak RSS | s |", "|---|---|---|"]
        lines += [f"| {name} | {s['peak_rss_mib'] / 1024:.2f} | {s['s']:.1f} |" for name, s in r["stages"].items()]
    return "\n".join(lines)


def plot(results: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    train = [r for r in results if r.get("kind") == "train" and "error" not in r]
    fig, (mem, sec) = plt.subplots(1, 2, figsize=(11, 4.2))
    for impl in sorted({r["impl"] for r in train}):
        rows = sorted((r for r in train if r["impl"] == impl), key=lambda r: r["points"])
        n = [r["points"] for r in rows]
        mem.plot(n, [r["peak_rss_mib"] / 1024 for r in rows], "o-", label=f"train, {impl}")
        sec.plot(n, [r["s_per_step"] for r in rows], "o-", label=impl)
    for r in results:
        if r.get("kind") == "predict" and "error" not in r:
            mem.plot([r["points"]], [r["peak_rss_mib"] / 1024], "k*", markersize=12,
                     label=f"prediction, {r['points']:,} points")
    for ax, ylabel in ((mem, "peak RSS of the process (GiB)"), (sec, "seconds per training step")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("deformable points")
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Unisoma at scale (C=128, M=32, 2 layers, fp32)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--train", type=int, nargs="*", default=[50_000, 200_000, 500_000, 1_000_000])
    parser.add_argument("--predict", type=int, nargs="*", default=[10_000_000])
    parser.add_argument("--modes", nargs="+", default=["default", "low"])
    parser.add_argument("--reference", help="path of a local clone of the authors' code")
    parser.add_argument("--reference-max", type=int, default=500_000, help="largest N for the authors' code")
    parser.add_argument("--reps", type=int, default=2)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--json")
    parser.add_argument("--plot")
    parser.add_argument("--one", nargs="+", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        kind, points = args.one[0], int(args.one[1])
        if kind == "train":
            result = train_one(points, args.one[2], args.device, args.reps, args.reference)
        else:
            result = predict_one(points, args.device)
        print(json.dumps(result))
        return
    info, results = machine(args.device), []
    for n in args.train:
        impls = [f"ours:{m}" for m in args.modes]
        if args.reference and n <= args.reference_max:
            impls.append("reference")
        for impl in impls:
            extra = ["--reference", args.reference] if impl == "reference" else []
            r = run_fresh(["train", str(n), impl, "--reps", str(args.reps), "--device", args.device, *extra])
            r.setdefault("points", n)
            r.setdefault("impl", impl)
            r.setdefault("kind", "train")
            print(json.dumps(r), flush=True)
            results.append(r)
    for n in args.predict:
        r = run_fresh(["predict", str(n), "--device", args.device])
        r.setdefault("points", n)
        r.setdefault("kind", "predict")
        print(json.dumps(r), flush=True)
        results.append(r)
    report = dict(machine=info, results=results)
    try:
        report["machine"]["load_average_end"] = os.getloadavg()
    except OSError:
        pass
    print(table(results))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)
    if args.plot:
        plot(results, args.plot)


if __name__ == "__main__":
    main()
