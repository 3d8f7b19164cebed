r"""Training-step speed and memory of Unisoma (and the graph baselines) on the paper-sized scenes.

One training step = forward + relative-L2 loss + backward + Adam step, batch 1,
the paper's hyper-parameters (C=128, M=32, H=8, L=2, r=4, k=3). Reported per scene
and precision: ms per step (median) and scenes per second, GFLOP per step (torch's FlopCounterMode),
the ratio to this machine's matmul floor (FLOPs / measured matmul peak), and the
peak memory of a step (CPU: peak RSS above the RSS once model, data and optimizer
exist, in a fresh process; CUDA: max allocated above what is allocated between steps).

    python benchmarks/speed.py                       # ours, fp32 and bf16, all scenes
    python benchmarks/speed.py --reference PATH      # also the authors' code, from a local clone
                                                     # (and both in one process, step by step in turn)
    python benchmarks/speed.py --impls ours meshgraphnet graphsage transolver --precisions fp32
    python benchmarks/speed.py --scenes plate grasp --device cuda --json out.json
    python benchmarks/speed.py --scenes unilateral --compile-modes default reduce-overhead
                                                     # also ours under torch.compile (reduce-overhead:
                                                     # with CUDA graphs, on CUDA)

The authors' code (github.com/therontau0054/Unisoma) is never vendored here; give
the path of your own copy (it needs `einops`).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

# points per object, as in the paper's datasets
SCENES = {
    "plate": dict(deformable=[1100], rigid=[171], loads=1, out=4, contacts=[[0, 1]]),
    "grasp": dict(deformable=[1066], rigid=[160, 160], loads=2, out=3, contacts=[[0, 1], [0, 2]]),
    "bilateral": dict(deformable=[6000, 4000], rigid=[1857, 1857], loads=2, out=5,
                      contacts=[[0, 1], [0, 2], [0, 3], [1, 2], [1, 3]]),
    "extruding": dict(deformable=[1600, 1200, 1000], rigid=[250] * 4, loads=4, out=3,
                      contacts=[[0, 1], [1, 2], [0, 3], [0, 4], [0, 5], [0, 6]]),
    "unilateral": dict(deformable=[24000, 16000], rigid=[553] * 17, loads=16, out=5,
                       contacts=[[0, i] for i in range(1, 19)]),
}
PAPER = dict(emb_dim=128, slice_num=32, use_edge=True, load_dim=6, rigid_dim=3, input_deformable_dim=3,
             processor_num=2, attention_heads_num=8, mlp_ratio=4, dropout=0.0, bias=False, act="gelu")


def reference_kwargs(scene: str) -> dict:
    s = SCENES[scene]
    return dict(PAPER, output_deformable_dim=s["out"], load_num=s["loads"], rigid_num=len(s["rigid"]),
                deformable_num=len(s["deformable"]), contact_id=s["contacts"])


def make_inputs(scene: str, device: str, seed: int = 0):
    """Per-object tensors: deformable points, rigid points, loads (on the first rigids), targets, kNN edges."""
    from torch_unisoma.ops import knn_graph

    s = SCENES[scene]
    g = torch.Generator().manual_seed(seed)
    # deformables stacked in unit layers, rigid plates resting on top: solids touch
    # along interfaces, as in the datasets (what the baselines' world edges see)
    deformable = [torch.rand(n, 3, generator=g) + torch.tensor([0.0, 0.0, i]) for i, n in enumerate(s["deformable"])]
    top = float(len(s["deformable"]))
    rigid = [torch.rand(n, 3, generator=g) * torch.tensor([1.0, 1.0, 0.1]) + torch.tensor([0.0, 0.0, top])
             for n in s["rigid"]]
    loads = [torch.cat([rigid[j], torch.randn(1, 3, generator=g).expand_as(rigid[j])], 1) for j in range(s["loads"])]
    targets = [torch.randn(n, s["out"], generator=g) for n in s["deformable"]]
    edges = []
    for pts in deformable:
        ei = knn_graph(pts, 3)                                   # [2, E]: neighbour, centre
        edges.append((ei, (pts[ei[0]] - pts[ei[1]]).norm(dim=1, keepdim=True)))
    move = lambda ts: [t.to(device) for t in ts]
    return move(deformable), move(rigid), move(loads), move(targets), [(e.to(device), a.to(device)) for e, a in edges]


def relative_l2(pred, target):
    return (pred - target).norm() / target.norm()


def scene_data(scene: str, device: str):
    from torch_geometric.data import HeteroData

    from torch_unisoma.data import MESH_EDGE

    deformable, rigid, loads, targets, edges = make_inputs(scene, device)
    data = HeteroData()
    oid = lambda ts: torch.cat([torch.full((t.size(0),), i, dtype=torch.long, device=device) for i, t in enumerate(ts)])
    data["deformable"].x = data["deformable"].pos = torch.cat(deformable)
    data["deformable"].object_id = oid(deformable)
    data["rigid"].x = data["rigid"].pos = torch.cat(rigid)
    data["rigid"].object_id = oid(rigid)
    data["load"].x, data["load"].object_id = torch.cat(loads), oid(loads)
    offsets = torch.tensor([0] + [t.size(0) for t in deformable[:-1]]).cumsum(0).tolist()
    data[MESH_EDGE].edge_index = torch.cat([e + o for (e, _), o in zip(edges, offsets)], 1)
    data[MESH_EDGE].edge_attr = torch.cat([a for _, a in edges])
    return data, targets


def build_ours(scene: str, device: str, impl: str = "ours"):
    from torch_unisoma.compat import schema_from_reference_kwargs, unisoma_from_reference_kwargs
    from torch_unisoma.models import MODELS

    kwargs = reference_kwargs(scene)
    if impl == "ours":
        model = unisoma_from_reference_kwargs(kwargs)
    else:  # a baseline with its paper settings on the same scene
        in_channels = {"deformable": 3, "rigid": 3, "load": 6}
        model = MODELS[impl](schema_from_reference_kwargs(kwargs), in_channels, kwargs["output_deformable_dim"])
    model = model.to(device)
    data, targets = scene_data(scene, device)
    sizes = [t.size(0) for t in targets]

    def loss_fn():
        out = model(data).split(sizes)
        return sum(relative_l2(o, t) for o, t in zip(out, targets))

    return model, loss_fn


def build_reference(scene: str, device: str, path: str):
    sys.path.insert(0, path)
    from model.unisoma import Unisoma as ReferenceUnisoma  # the user's local copy of the authors' code

    model = ReferenceUnisoma(**reference_kwargs(scene)).to(device)
    deformable, rigid, loads, targets, edges = make_inputs(scene, device)
    b = lambda ts: [t.unsqueeze(0) for t in ts]
    ref_edges = [(a.unsqueeze(0), e.t().unsqueeze(0)) for e, a in edges]   # ([1, E, 1], [1, E, 2])

    def loss_fn():
        out = model(b(loads), b(rigid), b(deformable), ref_edges)
        return sum(relative_l2(o[0], t) for o, t in zip(out, targets))

    return model, loss_fn


def _addmm_inplace_flops(self_shape, a_shape, b_shape, *args, out_shape=None, **kwargs) -> int:
    return 2 * a_shape[0] * a_shape[1] * b_shape[1]


# FlopCounterMode knows aten.addmm but not its in-place form, which the FFN's
# backward uses to sum weight gradients over blocks of rows.
FLOP_FORMULAS = {torch.ops.aten.addmm_: _addmm_inplace_flops}


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


COMPILED = "ours+compile"


def compile_mode(impl: str) -> str | None:
    """``torch.compile`` mode of an implementation name: ``ours+compile`` is the default
    mode, ``ours+compile-reduce-overhead`` that mode; None for an eager one."""
    if not impl.startswith(COMPILED):
        return None
    return impl[len(COMPILED):].lstrip("-") or "default"


def training_step(impl: str, scene: str, precision: str, device: str, reference: str | None,
                  plain_adam: bool = False):
    """``(model, loss_fn, autocast, step)`` of one implementation on one scene (eager:
    :func:`measure` compiles, after counting the FLOPs); ``plain_adam``: ours with the
    authors' optimizer too, as a user's own loop would have it."""
    torch.manual_seed(0)
    if impl == "reference":
        model, loss_fn = build_reference(scene, device, reference)
    else:
        model, loss_fn = build_ours(scene, device, "ours" if compile_mode(impl) else impl)
    # ours: the fused Adam kernel our trainer uses (or, plain_adam, theirs); theirs: the plain Adam of their scripts
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-4, fused=impl != "reference" and not plain_adam)
    autocast = torch.autocast(device_type=device, dtype=torch.bfloat16, enabled=precision == "bf16")

    def step():
        with autocast:
            loss = loss_fn()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    return model, loss_fn, autocast, step


def measure(impl: str, scene: str, precision: str, device: str, reps: int, reference: str | None) -> dict:
    """Runs in a fresh process, so that peak RSS belongs to this configuration alone."""
    from torch.utils.flop_counter import FlopCounterMode

    model, loss_fn, autocast, step = training_step(impl, scene, precision, device, reference)
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    base_rss = rss_bytes()  # model, data and optimizer built; nothing of a step yet
    with FlopCounterMode(display=False, custom_mapping=FLOP_FORMULAS) as counter:
        with autocast:
            loss = loss_fn()
        loss.backward()
    flops = counter.get_total_flops()
    mode = compile_mode(impl)
    if mode:
        model.compile(mode=None if mode == "default" else mode)
    start = time.perf_counter()
    step()  # with torch.compile, this step compiles
    sync()
    first_step_s = time.perf_counter() - start
    for _ in range(2):  # warm-up: the first steps after the FLOP count are several times slower
        step()
    sync()
    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
        base_cuda = torch.cuda.memory_allocated()
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        step()
        sync()
        times.append(time.perf_counter() - start)
    peak_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    result = dict(impl=impl, scene=scene, precision=precision, device=device,
                  points=sum(SCENES[scene]["deformable"]) + sum(SCENES[scene]["rigid"]),
                  ms=1e3 * statistics.median(times), gflop=flops / 1e9,
                  params=sum(p.numel() for p in model.parameters()), compile=mode, first_step_s=first_step_s)
    result["peak_mem_mib"] = (
        (torch.cuda.max_memory_allocated() - base_cuda) / 2**20 if device == "cuda" else (peak_rss - base_rss) / 2**20
    )
    return result


def paired(scene: str, precision: str, device: str, reps: int, reference: str) -> dict:
    """Ours (with our fused Adam, and with the authors' plain Adam) and the authors' code
    in one process, one step each in turn: all see the same moments of a machine whose
    speed drifts, so their ratios are the steady figures. Ours goes through
    ``model(data)`` on a ``HeteroData``, as a user's own loop calls it."""
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    steps = {}
    for name, impl, plain in (("ours", "ours", False), ("ours_plain", "ours", True), ("reference", "reference", False)):
        step = training_step(impl, scene, precision, device, reference, plain_adam=plain)[-1]
        for _ in range(3):
            step()
        steps[name] = step
    times = {impl: [] for impl in steps}
    for _ in range(reps):
        for impl, step in steps.items():
            sync()
            start = time.perf_counter()
            step()
            sync()
            times[impl].append(time.perf_counter() - start)
    ms = {impl: 1e3 * statistics.median(t) for impl, t in times.items()}
    return dict(scene=scene, precision=precision, ours_ms=ms["ours"], ours_plain_ms=ms["ours_plain"],
                reference_ms=ms["reference"])


def matmul_peak(device: str, dtype: torch.dtype, n: int = 2048) -> float:
    a = torch.randn(n, n, device=device, dtype=dtype)
    b = torch.randn(n, n, device=device, dtype=dtype)
    for _ in range(2):
        a @ b
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    sync()
    reps, start = 10, time.perf_counter()
    for _ in range(reps):
        a @ b
    sync()
    return 2 * n**3 * reps / (time.perf_counter() - start) / 1e9   # GFLOP/s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16"])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--reps", type=int, default=5, help="timed steps per run (median)")
    parser.add_argument("--rounds", type=int, default=3, help="runs of every configuration, interleaved (median)")
    parser.add_argument("--impls", nargs="+", default=["ours"],
                        choices=["ours", "meshgraphnet", "graphsage", "transolver"],
                        help="ours = Unisoma; the baselines run on the same scenes")
    parser.add_argument("--compile-modes", nargs="+", default=[], choices=["default", "reduce-overhead", "max-autotune"],
                        help="also time ours under torch.compile in these modes (its first step compiles)")
    parser.add_argument("--reference", help="path of a local clone of the authors' Unisoma repository")
    parser.add_argument("--json", help="write the results here")
    parser.add_argument("--single", nargs=3, metavar=("IMPL", "SCENE", "PRECISION"), help=argparse.SUPPRESS)
    parser.add_argument("--paired", nargs=2, metavar=("SCENE", "PRECISION"), help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.single:
        impl, scene, precision = args.single
        print(json.dumps(measure(impl, scene, precision, args.device, args.reps, args.reference)))
        return
    if args.paired:
        scene, precision = args.paired
        print(json.dumps(paired(scene, precision, args.device, 2 * args.reps, args.reference)))
        return

    compiled = [COMPILED + ("" if m == "default" else f"-{m}") for m in args.compile_modes]
    impls = list(args.impls) + compiled + (["reference"] if args.reference else [])
    configs = [(scene, precision, impl) for scene in args.scenes for precision in args.precisions for impl in impls]
    # This box's speed drifts by tens of percent over minutes: every round runs every
    # configuration once (ours beside theirs), the peak is measured in every round,
    # and each figure is the median over the rounds.
    runs: dict[tuple, list[dict]] = {c: [] for c in configs}
    pairs: dict[tuple, list[dict]] = {}
    peaks: dict[str, list[float]] = {p: [] for p in args.precisions}
    for round_ in range(args.rounds):
        for p in args.precisions:
            peaks[p].append(matmul_peak(args.device, torch.float32 if p == "fp32" else torch.bfloat16))
        for scene, precision, impl in configs:
            cmd = [sys.executable, __file__, "--single", impl, scene, precision, "--device", args.device,
                   "--reps", str(args.reps)] + (["--reference", args.reference] if args.reference else [])
            done = subprocess.run(cmd, capture_output=True, text=True)
            if done.returncode:
                print(f"{impl} {scene} {precision} failed:\n{done.stderr[-2000:]}", file=sys.stderr)
                continue
            runs[(scene, precision, impl)].append(json.loads(done.stdout.strip().splitlines()[-1]))
            print(f"round {round_ + 1}/{args.rounds} {scene} {precision} {impl} done", file=sys.stderr, flush=True)
        if args.reference:
            for scene in args.scenes:
                for precision in args.precisions:
                    cmd = [sys.executable, __file__, "--paired", scene, precision, "--device", args.device,
                           "--reps", str(args.reps), "--reference", args.reference]
                    done = subprocess.run(cmd, capture_output=True, text=True)
                    if done.returncode:
                        print(f"paired {scene} {precision} failed:\n{done.stderr[-2000:]}", file=sys.stderr)
                        continue
                    pairs.setdefault((scene, precision), []).append(json.loads(done.stdout.strip().splitlines()[-1]))
    peak = {p: statistics.median(v) for p, v in peaks.items()}
    rows = []
    for (scene, precision, impl), found in runs.items():
        if not found:
            continue
        row = dict(found[0], ms=statistics.median(r["ms"] for r in found),
                   ms_rounds=[r["ms"] for r in found],
                   peak_mem_mib=statistics.median(r["peak_mem_mib"] for r in found))
        row["floor_ms"] = 1e3 * row["gflop"] / peak[precision]
        row["x_floor"] = row["ms"] / row["floor_ms"]
        row["peak_fraction"] = 1.0 / row["x_floor"]      # share of the matmul peak the step runs at
        row["samples_per_s"] = 1e3 / row["ms"]           # batch 1: one scene per step
        rows.append(row)
        print(f"{scene:10s} {precision:4s} {impl:12s} {row['ms']:9.1f} ms  {row['samples_per_s']:6.1f} scenes/s  "
              f"{row['gflop']:6.2f} GFLOP  {row['x_floor']:5.2f}x floor ({100 * row['peak_fraction']:4.1f} % of peak)  "
              f"peak {row['peak_mem_mib']:7.0f} MiB"
              + (f"  (first step, compiling: {row['first_step_s']:.1f} s)" if row.get("compile") else ""), flush=True)
    paired_rows = []
    for (scene, precision), found in pairs.items():
        ratios = [p["reference_ms"] / p["ours_ms"] for p in found]
        plain = [p["reference_ms"] / p["ours_plain_ms"] for p in found]
        paired_rows.append(dict(scene=scene, precision=precision, speedup=statistics.median(ratios),
                                speedup_rounds=ratios, speedup_plain_adam=statistics.median(plain),
                                speedup_plain_adam_rounds=plain,
                                ours_ms=statistics.median(p["ours_ms"] for p in found),
                                ours_plain_ms=statistics.median(p["ours_plain_ms"] for p in found),
                                reference_ms=statistics.median(p["reference_ms"] for p in found)))
        row = paired_rows[-1]
        print(f"{scene:10s} {precision:4s} paired: ours {row['ours_ms']:8.1f} ms "
              f"(plain Adam {row['ours_plain_ms']:8.1f}), authors {row['reference_ms']:8.1f} ms, "
              f"speed-up {row['speedup']:.2f}x (plain Adam {row['speedup_plain_adam']:.2f}x)", flush=True)
    machine = dict(platform=platform.platform(), processor=platform.processor(), cpus=os.cpu_count(),
                   torch=torch.__version__, device=args.device,
                   gpu=torch.cuda.get_device_name(0) if args.device == "cuda" else None,
                   matmul_peak_gflops=peak, matmul_peak_rounds=peaks)
    if args.json:
        Path(args.json).write_text(json.dumps(dict(machine=machine, rows=rows, paired=paired_rows), indent=2))
    print(json.dumps(machine))


if __name__ == "__main__":
    main()
