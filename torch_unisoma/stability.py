r"""The numerical-stability suite: stiff and extreme cases, for Unisoma and both
baselines, forward and backward through the normalised predictor the trainer
uses. ``python -m torch_unisoma check`` prints the table; the tests run the same
cases and require every outcome to be ``ok``.

Each case returns scenes of a schema; :func:`run_case` fits a normaliser on them,
builds the model, runs forward and backward (or what the case asks), and reports
the outcome and the case's worst error (a disagreement that should be ~0, or the
largest magnitude seen).
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Callable, Optional

import torch
from torch_geometric.data import Batch, HeteroData

from . import ops
from .data.scene import random_scene
from .data.schema import SceneSchema
from .data.quantity import Quantity
from .models import MODELS
from .training.losses import relative_l2_loss
from .training.predictor import Predictor
from .training.rollout import rollout
from .training.setup import predictor_for
from .transforms.knn import ObjectKNNGraph

__all__ = ["CASES", "run_case", "run_suite", "format_table", "SMALL_MODELS"]

IN = {"deformable": 3, "rigid": 3, "load": 6}
PLATE = SceneSchema(["plate"], ["tool"], ["tool"], [("plate", "tool")])
PAIR = SceneSchema(["metal", "rubber"], ["die"], ["die"], [("metal", "rubber"), ("metal", "die"), ("rubber", "die")])
QUANTITIES = (Quantity("displacement", (0, 1, 2)), Quantity("stress", (3,)))

# Small models keep the suite fast; `paper=True` uses each model's defaults.
SMALL_MODELS = {
    "unisoma": dict(hidden_channels=16, num_slices=4, heads=2, mlp_ratio=2),
    "meshgraphnet": dict(hidden_channels=16, num_layers=3),
    "graphsage": dict(hidden_channels=16, num_layers=3),
    "transolver": dict(hidden_channels=16, num_layers=3, num_slices=4, heads=2),
}
BF16_TOLERANCE = 0.05       # relative L2 between bf16-autocast and float32 outputs
GRAD_LIMIT = 1e4            # a finite gradient larger than this is a blow-up, reported as a failure


def _knn(data: HeteroData) -> HeteroData:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")              # tiny objects warn by design
        return ObjectKNNGraph(3)(data)


def _random(schema, seed=0, out=4, **kwargs) -> HeteroData:
    return random_scene(schema, generator=torch.Generator().manual_seed(seed), out_channels=out, **kwargs)


def _stress_like(data: HeteroData, scales) -> HeteroData:
    """Column 3 becomes a stress-like field of the given scale per solid (Pa beside m)."""
    y = data["deformable"].y.clone()
    for o, scale in enumerate(scales):
        mask = data["deformable"].object_id == o
        y[mask, :3] *= 1e-3
        y[mask, 3] = scale * (1 + y[mask, 3])
    data["deformable"].y = y
    return data


def _rescale(data: HeteroData, factor: float) -> HeteroData:
    data = data.clone()
    for t in ("deformable", "rigid"):
        data[t].x = data[t].x * factor
        data[t].pos = data[t].pos * factor
    data["load"].x = data["load"].x * factor
    data["load"].pos = data["load"].pos * factor
    data["deformable"].y = torch.cat([data["deformable"].y[:, :3] * factor, data["deformable"].y[:, 3:]], 1)
    return _knn(data)


def _with_geometry(schema, fn, seed=0, **kwargs):
    data = _random(schema, seed, **kwargs)
    fn(data)
    return _knn(data)


@dataclass
class Case:
    name: str
    description: str
    build: Callable[[], tuple[SceneSchema, list[HeteroData]]]
    check: str = "finite"        # finite | scale | bf16 | train | rollout | forward | low_memory_step
    models: tuple[str, ...] = tuple(MODELS)


def _duplicates(d):
    d["deformable"].x[:10] = d["deformable"].x[0]
    d["deformable"].pos[:10] = d["deformable"].pos[0]


def _line(d):
    t = torch.linspace(0, 1, d["deformable"].num_nodes)[:, None]
    d["deformable"].x = d["deformable"].pos = t * torch.tensor([1.0, 0.5, 0.0])


def _plane(d):
    d["deformable"].x[:, 2] = 0.0
    d["deformable"].pos = d["deformable"].x.clone()


def _far(d):
    d["rigid"].x = d["rigid"].x + 1e6
    d["rigid"].pos = d["rigid"].pos + 1e6
    d["load"].x[:, :3] = d["load"].x[:, :3] + 1e6
    d["load"].pos = d["load"].x[:, :3].clone()


def _static(d):
    d["load"].x[:, 3:] = 0.0


def _zero_loads(d):
    d["load"].x.zero_()


def _many_rigids():
    rigid = [f"tool{i}" for i in range(40)]
    schema = SceneSchema(["block"], rigid, rigid, [("block", r) for r in rigid])
    return schema, [_knn(_random(schema, s, num_points=200, num_rigid_points=4)) for s in range(2)]


def _big():
    data = _random(PLATE, 0, num_points=200_000, num_rigid_points=64)
    return PLATE, [_knn(data)]


def _million():
    if not ops._cluster_ext():
        raise ValueError("needs torch-cluster: the pure-torch kNN of 1M points is quadratic "
                         "(install the [fast] extra, or pass --skip-large)")
    data = _random(PLATE, 0, num_points=1_000_000, num_rigid_points=64)
    return PLATE, [_knn(data)]


LARGE_CHECKS = ("forward", "low_memory_step")    # the slow tier: left out with skip_large


CASES = [
    Case("stiff contrast", "metal stress 1e8 Pa beside rubber 1e2 Pa, displacement in m, one scene",
         lambda: (PAIR, [_stress_like(_knn(_random(PAIR, s)), (1e8, 1e2)) for s in range(3)])),
    Case("scale m / um / 1e4", "the same scene at coordinates x1, x1e-6, x1e4: normalised outputs agree",
         lambda: (PLATE, [_knn(_random(PLATE, 1))]), check="scale"),
    Case("duplicate points", "ten identical points", lambda: (PLATE, [_with_geometry(PLATE, _duplicates)])),
    Case("points on a line", "all points of the plate collinear", lambda: (PLATE, [_with_geometry(PLATE, _line)])),
    Case("points on a plane", "all points of the plate coplanar", lambda: (PLATE, [_with_geometry(PLATE, _plane)])),
    Case("one-point object", "a solid of one point", lambda: (PAIR, [_knn(_random(PAIR, 2, num_points=[30, 1]))])),
    Case("k larger than object", "a solid of 3 points with k = 3", lambda: (PAIR, [_knn(_random(PAIR, 3, num_points=[30, 3]))])),
    Case("objects 1e6 apart", "the tool a million units away", lambda: (PLATE, [_with_geometry(PLATE, _far)])),
    Case("rigid with zero motion", "a static tool (zero load motion)", lambda: (PLATE, [_with_geometry(PLATE, _static)])),
    Case("all loads zero", "every load feature zero", lambda: (PLATE, [_with_geometry(PLATE, _zero_loads)])),
    Case("40 rigids, 40 contacts", "one block touched by 40 tools", _many_rigids),
    Case("200k-point object", "a plate of 200,000 points (forward, no grad)", _big, check="forward"),
    Case("1M-point training step", "a plate of 1,000,000 points, one training step with memory='low'",
         _million, check="low_memory_step", models=("unisoma",)),
    Case("float64", "the stiff case in float64", lambda: (PAIR, [_stress_like(_knn(_random(PAIR, 4)), (1e8, 1e2))]),
         check="float64"),
    Case("bf16 autocast", f"bf16 within {BF16_TOLERANCE} relative L2 of float32",
         lambda: (PAIR, [_knn(_random(PAIR, 5))]), check="bf16"),
    Case("200 training steps, stiff", "Adam on the stiff case: no NaN, loss falls",
         lambda: (PAIR, [_stress_like(_knn(_random(PAIR, s)), (1e8, 1e2)) for s in range(2)]), check="train"),
    Case("200-step rollout", "own predictions fed back 200 times: finite, or reported",
         lambda: (PLATE, [_knn(_random(PLATE, 6))]), check="rollout"),
    Case("slice temperature at its clamps", "temperatures at 0.01 and 5 (and beyond)",
         lambda: (PLATE, [_knn(_random(PLATE, 7))]), check="temperature", models=("unisoma",)),
    Case("token with ~0 weight", "a slice token no point is assigned to",
         lambda: (PLATE, [_knn(_random(PLATE, 8))]), check="empty_token", models=("unisoma",)),
]


def _predictor(name: str, schema: SceneSchema, scenes, paper: bool, dtype=torch.float32, **options) -> Predictor:
    out = scenes[0]["deformable"].y.size(1)
    kwargs = dict({} if paper else SMALL_MODELS[name], **options)
    return predictor_for(name, schema, IN, out, scenes, kwargs, seed=0).to(dtype)


def _loss(predictor: Predictor, data: HeteroData, schema: SceneSchema) -> torch.Tensor:
    store = data["deformable"]
    target = predictor.normalizer.targets(store.y, store.object_id)
    quantities = QUANTITIES if target.size(1) == 4 else QUANTITIES[:1]
    return relative_l2_loss(predictor(data), target, store.object_id, getattr(store, "batch", None),
                            schema.num_deformable, quantities)


def _finite_forward_backward(predictor, data, schema) -> float:
    predictor.zero_grad()
    loss = _loss(predictor, data, schema)
    if not torch.isfinite(loss):
        raise FloatingPointError(f"loss {float(loss)}")
    loss.backward()
    bad = [n for n, p in predictor.named_parameters() if p.grad is not None and not torch.isfinite(p.grad).all()]
    if bad:
        raise FloatingPointError(f"non-finite gradient in {bad[0]}")
    worst = max(float(p.grad.abs().max()) for p in predictor.parameters() if p.grad is not None)
    if worst > GRAD_LIMIT:
        raise FloatingPointError(f"gradient blow-up: max abs(grad) {worst:.3g} > {GRAD_LIMIT:g}")
    return worst


def run_case(case: Case, model: str, paper: bool = False) -> dict:
    """One row: ``{"case", "model", "outcome", "worst", "seconds"}``; ``outcome`` is ``ok`` or the failure."""
    start = time.perf_counter()
    row = {"case": case.name, "model": model, "outcome": "ok", "worst": None}
    try:
        schema, scenes = case.build()
        data = Batch.from_data_list(scenes) if len(scenes) > 1 else scenes[0]
        if case.check in ("finite", "float64"):
            dtype = torch.float64 if case.check == "float64" else torch.float32
            if dtype == torch.float64:
                data = _cast(data, dtype)
            predictor = _predictor(model, schema, scenes, paper, dtype)
            row["worst"] = _finite_forward_backward(predictor, data, schema)
            row["what"] = "max abs(grad)"
        elif case.check == "forward":
            import resource

            predictor = _predictor(model, schema, scenes, paper)
            before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
            with torch.no_grad():
                out = predictor(data)
            grown = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
            if not torch.isfinite(out).all():
                raise FloatingPointError("non-finite output")
            row["worst"] = float(out.abs().max())
            row["what"] = f"max abs(output); peak RSS grew {grown:.0f} MiB"
        elif case.check == "low_memory_step":
            import resource

            predictor = _predictor(model, schema, scenes, paper, memory="low")
            before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
            row["worst"] = _finite_forward_backward(predictor, data, schema)
            grown = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
            row["what"] = f"max abs(grad); peak RSS grew {grown:.0f} MiB"
        elif case.check == "scale":
            outputs = []
            for factor in (1.0, 1e-6, 1e4):
                scaled = _rescale(scenes[0], factor)
                predictor = _predictor(model, schema, [scaled], paper)
                with torch.no_grad():
                    outputs.append(predictor(scaled))
            row["worst"] = max(float((o - outputs[0]).abs().max()) for o in outputs[1:])
            row["what"] = "max abs(Δ normalised output)"
            if row["worst"] > 1e-3:
                row["outcome"] = f"outputs differ by {row['worst']:.2e}"
        elif case.check == "bf16":
            predictor = _predictor(model, schema, scenes, paper)
            with torch.no_grad():
                full = predictor(data)
                with torch.autocast("cpu", dtype=torch.bfloat16):
                    half = predictor(data).float()
            if not torch.isfinite(half).all():
                raise FloatingPointError("non-finite bf16 output")
            row["worst"] = float((half - full).norm() / full.norm().clamp(min=1e-12))
            row["what"] = "rel. L2 bf16 vs fp32"
            if row["worst"] > BF16_TOLERANCE:
                row["outcome"] = f"bf16 off by {row['worst']:.3f}"
        elif case.check == "train":
            predictor = _predictor(model, schema, scenes, paper)
            optimizer = torch.optim.Adam(predictor.parameters(), lr=1e-3)
            losses = []
            for step in range(200):
                optimizer.zero_grad()
                loss = _loss(predictor, data, schema)
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"loss {float(loss)} at step {step}")
                loss.backward()
                optimizer.step()
                losses.append(float(loss))
            row["worst"], row["what"] = losses[-1] / losses[0], "final / first loss"
            if losses[-1] >= losses[0]:
                row["outcome"] = "loss did not fall"
        elif case.check == "rollout":
            predictor = _predictor(model, schema, scenes, paper)
            predicted, _ = rollout(predictor, [scenes[0]] * 200, ObjectKNNGraph(3))
            row["worst"], row["what"] = float(predicted.abs().max()), "max abs(position) after 200 steps"
            if not torch.isfinite(predicted).all():
                first = int((~torch.isfinite(predicted)).flatten(1).any(1).nonzero()[0])
                row["outcome"] = f"exploded at step {first + 1}"
        elif case.check == "temperature":
            predictor = _predictor(model, schema, scenes, paper)
            worst = 0.0
            for value in (-1.0, 1e-4, 0.01, 5.0, 1e3):
                with torch.no_grad():
                    for module in predictor.modules():
                        for name in ("temperature", "temperature_edge"):
                            if isinstance(getattr(module, name, None), torch.nn.Parameter):
                                getattr(module, name).fill_(value)
                worst = max(worst, _finite_forward_backward(predictor, data, schema))
            row["worst"], row["what"] = worst, "max abs(grad)"
        elif case.check == "empty_token":
            predictor = _predictor(model, schema, scenes, paper)
            with torch.no_grad():
                for module in predictor.modules():
                    lin = getattr(module, "lin_slice", None)
                    if isinstance(lin, torch.nn.Linear) and lin.bias is not None:
                        lin.bias[0] = -1e4          # token 0 gets ~0 weight from every point
            row["worst"], row["what"] = _finite_forward_backward(predictor, data, schema), "max abs(grad)"
    except (FloatingPointError, RuntimeError, ValueError) as error:
        row["outcome"] = f"{type(error).__name__}: {error}"[:120]
    row["seconds"] = time.perf_counter() - start
    return row


def _cast(data: HeteroData, dtype: torch.dtype) -> HeteroData:
    data = data.clone()
    for store in data.stores:
        for key, value in store.items():
            if torch.is_tensor(value) and value.is_floating_point():
                store[key] = value.to(dtype)
    return data


def run_suite(models=tuple(MODELS), paper: bool = False, cases=None, skip_large: bool = False,
              progress: Optional[Callable[[dict], None]] = None) -> list[dict]:
    rows = []
    for case in cases or CASES:
        if skip_large and case.check in LARGE_CHECKS:
            continue
        for model in models:
            if model in case.models:
                rows.append(run_case(case, model, paper))
                if progress:
                    progress(rows[-1])
    return rows


def format_table(rows: list[dict]) -> str:
    lines = ["| case | model | outcome | worst | measure | s |", "|---|---|---|---|---|---|"]
    for r in rows:
        worst = "–" if r["worst"] is None else f"{r['worst']:.3g}"
        lines.append(f"| {r['case']} | {r['model']} | {r['outcome']} | {worst} | {r.get('what', '')} | "
                     f"{r['seconds']:.1f} |")
    return "\n".join(lines)
