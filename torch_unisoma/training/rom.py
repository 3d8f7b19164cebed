r"""The engineer's reference: a reduced-order model (POD + Gaussian-process regression).

What a CAE engineer builds from a design study before any neural network: per solid and
quantity, a proper orthogonal decomposition (POD) of the training runs' fields, and a
Gaussian-process regression of the modal coefficients over each run's design numbers
(:func:`~torch_unisoma.data.design.design_vector`):

.. math::
    \mathbf{f}(\boldsymbol{\xi}) \approx \bar{\mathbf{f}} + \sum_{k=1}^{r} a_k(\boldsymbol{\xi})\,
    \boldsymbol{\phi}_k, \qquad a_k \sim \mathcal{GP}\big(0, \kappa(\boldsymbol{\xi}, \boldsymbol{\xi}')\big),

with :math:`\boldsymbol{\phi}_k` the leading right singular vectors of the centred
training fields and :math:`\kappa` an anisotropic Matérn or squared-exponential kernel
plus a white-noise term. The number of modes :math:`r` and the kernel are chosen on the
validation split, as an engineer would choose them.

A POD needs every run's field on the same nodes:

- **shared**: the runs share the solid's mesh and numbering (the same node count, each
  node at the same place relative to the solid's bounding box): the fields are used as
  they are;
- **mapped**: the meshes differ but the solid has one shape up to scale, so each run's
  field is interpolated onto a reference mesh (a training run's nodes) in the solid's
  bounding-box coordinates, and the prediction back onto the run's own nodes, as CAE ROM
  tools do. What that round trip loses on the validation runs is measured (``floor``);
  the mapped ROM is offered only where it loses at most :data:`MAX_MAPPING_LOSS` of
  every quantity.

Where neither holds, or on a rollout (a ROM predicts one frame per design),
:meth:`ReducedOrderModel.fit` raises :class:`NotApplicable` with the reason in one line.
Needs scikit-learn (``pip install 'torch_unisoma[rom]'``).
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import numpy as np
import torch
from torch import Tensor
from torch_geometric.data import HeteroData

from ..data.design import design_names, design_vector
from .evaluate import evaluate

__all__ = ["ReducedOrderModel", "NotApplicable", "MAX_MAPPING_LOSS", "fit_rom", "score_rom", "engineers_rom",
           "rom_row"]

MAX_MAPPING_LOSS = 0.05          # the round trip onto the reference mesh may lose 5 % of a field
_SHARED_TOLERANCE = 1e-3         # a shared mesh's node may move this much of the solid's box
_NEIGHBOURS = 8                  # points an interpolated value is fitted from
_MODES = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32)
_KERNELS = ("matern52", "matern32", "rbf")
_SEPARATE = 6                    # modes with a GP of their own


class NotApplicable(ValueError):
    r"""The ROM cannot be built on these scenes; the message says why in one line.
    ``floor`` (where set) is what mapping the meshes onto a reference mesh lost, solid →
    quantity → relative L2 on the validation runs."""
    floor: Optional[dict] = None


def _kernel(name: str, dims: int):
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, WhiteKernel
    scales = dict(length_scale=np.ones(dims), length_scale_bounds=(1e-2, 1e3))
    shape = RBF(**scales) if name == "rbf" else Matern(nu=2.5 if name == "matern52" else 1.5, **scales)
    return ConstantKernel(1.0, (1e-3, 1e3)) * shape + WhiteKernel(1e-3, (1e-9, 1e0))


def _nodes(data: HeteroData, o: int) -> Tensor:
    r"""The nodes of solid ``o`` in the order of its files (``node_id``) where the scene keeps it."""
    store = data["deformable"]
    index = (store.object_id == o).nonzero().flatten()
    node_id = getattr(store, "node_id", None)
    return index[torch.argsort(node_id[index])] if node_id is not None else index


def _unit_box(pos: np.ndarray) -> np.ndarray:
    r"""Coordinates in the solid's bounding box, each axis in [0, 1] (a flat axis at 0.5)."""
    low, span = pos.min(axis=0), np.ptp(pos, axis=0)
    return np.where(span > 0, (pos - low) / np.where(span > 0, span, 1.0), 0.5)


def _interpolation(query: np.ndarray, points: np.ndarray) -> tuple[Tensor, Tensor]:
    r"""Weights of the :data:`_NEIGHBOURS` nearest ``points`` of every ``query`` point:
    ``(index [Q, k], weight [Q, k])``, by a local linear fit (weighted least squares,
    :math:`f \approx a + \mathbf{b} \cdot (\mathbf{x} - \mathbf{x}_q)`, the value :math:`a`),
    so that a field linear in space comes through exactly."""
    q, p = torch.from_numpy(query), torch.from_numpy(points)
    k = min(_NEIGHBOURS, len(p))
    index, weight = [], []
    for rows in q.split(4096):
        d, i = torch.cdist(rows, p).topk(k, dim=1, largest=False)                # [Q, k]
        w = 1.0 / (d + 1e-6).square()                                               # [Q, k]
        a = torch.cat([torch.ones_like(d)[..., None], p[i] - rows[:, None]], -1)    # [Q, k, 4]
        normal = torch.einsum("qki,qk,qkj->qij", a, w, a) + 1e-9 * torch.eye(4, dtype=a.dtype)  # [Q, 4, 4]
        first = torch.linalg.solve(normal, torch.eye(4, dtype=a.dtype)[:1].T.expand(len(rows), 4, 1))[..., 0]
        index.append(i)
        weight.append(torch.einsum("qi,qki,qk->qk", first, a, w))                  # [Q, k]
    return torch.cat(index), torch.cat(weight)


def _apply(field: np.ndarray, how: tuple[Tensor, Tensor]) -> np.ndarray:
    index, weight = how
    return (torch.from_numpy(field)[index] * weight[..., None].to(torch.float64)).sum(dim=1).numpy()


@dataclass
class _Solid:
    r"""How one solid's runs meet on common nodes: its reference nodes (bounding-box
    coordinates) and whether the runs share them."""
    reference: np.ndarray        # [N_ref, 3]
    shared: bool

    def onto_reference(self, pos: np.ndarray, field: np.ndarray) -> np.ndarray:
        if self.shared and len(pos) == len(self.reference):
            return field
        return _apply(field, _interpolation(self.reference, _unit_box(pos)))

    def onto_run(self, pos: np.ndarray, field: np.ndarray) -> np.ndarray:
        if self.shared and len(pos) == len(self.reference):
            return field
        return _apply(field, _interpolation(_unit_box(pos), self.reference))


def _layout(runs: Sequence[np.ndarray]) -> _Solid:
    r"""Shared when every run has the reference's node count and each node sits at the same
    place in the solid's box; else mapped onto the run with the most nodes."""
    boxes = [_unit_box(p) for p in runs]
    if len({len(b) for b in boxes}) == 1 and all(np.abs(b - boxes[0]).max() <= _SHARED_TOLERANCE for b in boxes):
        return _Solid(boxes[0], True)
    return _Solid(boxes[int(np.argmax([len(b) for b in boxes]))], False)


class _Fields:
    r"""One solid's scenes as numpy: positions, target fields and design numbers."""

    def __init__(self, scenes: Sequence[HeteroData], o: int) -> None:
        self.pos, self.fields = [], []
        for data in scenes:
            nodes = _nodes(data, o)
            self.pos.append(data["deformable"].pos[nodes].double().numpy())
            if getattr(data["deformable"], "y", None) is not None:
                self.fields.append(data["deformable"].y[nodes].double().numpy())


def _relative(pred: np.ndarray, true: np.ndarray) -> float:
    r"""Relative L2 pooled over runs and nodes."""
    denominator = float(np.square(true).sum())
    return float(np.sqrt(np.square(pred - true).sum() / denominator)) if denominator > 0 else float("nan")


@dataclass
class _Mode:
    r"""The POD and the coefficient regression of one solid's quantity."""
    columns: list[int]
    mean: np.ndarray             # [M]
    basis: np.ndarray            # [r, M]
    gps: list                    # (GP, how many modes it predicts), in mode order; none: the mean field
    kernel: str
    validation: float            # the pooled relative L2 on the validation runs, on the reference nodes

    @property
    def modes(self) -> int:
        return len(self.basis)

    def predict(self, z: np.ndarray) -> np.ndarray:
        coefficients = np.concatenate([gp.predict(z).reshape(len(z), -1) for gp, _ in self.gps], axis=1) \
            if self.gps else np.zeros((len(z), 0))
        return self.mean + coefficients[:, :self.modes] @ self.basis


def _fit_quantity(train: np.ndarray, val: np.ndarray, z_train: np.ndarray, z_val: np.ndarray,
                  columns: list[int], modes: Sequence[int], kernels: Sequence[str]) -> _Mode:
    r"""POD of ``train`` [n, M] and a GP per mode over ``z_train`` [n, D]; the kernel and the
    number of modes that predict ``val`` best."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    mean = train.mean(axis=0)
    _, _, vt = np.linalg.svd(train - mean, full_matrices=False)
    most = min(max(modes), len(train) - 1, vt.shape[0])
    basis = vt[:most]
    coefficients = (train - mean) @ basis.T
    best = None
    for name in kernels if z_train.shape[1] and most else ():
        gps, predicted = [], []
        # the leading modes carry most of the field: a GP each; the rest share one kernel
        for block in [[k] for k in range(min(_SEPARATE, most))] + ([list(range(_SEPARATE, most))] if most > _SEPARATE
                                                                   else []):
            gp = GaussianProcessRegressor(_kernel(name, z_train.shape[1]), normalize_y=True,
                                          n_restarts_optimizer=1 if len(block) == 1 else 0, random_state=0)
            with warnings.catch_warnings():          # a length scale at its bound is a fit, not a failure
                warnings.simplefilter("ignore")
                gp.fit(z_train, coefficients[:, block] if len(block) > 1 else coefficients[:, block[0]])
            gps.append((gp, len(block)))
            predicted.append(gp.predict(z_val).reshape(len(z_val), -1))
        predicted = np.concatenate(predicted, axis=1)
        for r in sorted({min(m, most) for m in modes}):
            error = _relative(mean + predicted[:, :r] @ basis[:r], val)
            if best is None or error < best[0]:
                best = (error, name, gps, r)
    if best is None:                                  # every run the same design: the mean field
        return _Mode(columns, mean, basis[:0], [], "none", _relative(np.broadcast_to(mean, val.shape), val))
    error, name, gps, r = best
    return _Mode(columns, mean, basis[:r], gps, name, error)


class ReducedOrderModel:
    r"""POD + Gaussian-process regression per solid and quantity, fitted on a dataset's
    training split with its modes and kernel chosen on the validation split: the surrogate
    a CAE engineer already has, which a trained model must beat. :meth:`predict` takes a
    scene or a batch of scenes, as a :class:`~torch_unisoma.training.Predictor` does, so
    :func:`~torch_unisoma.training.evaluate` scores it like a model.

    Attributes (after :meth:`fit`): ``layout`` (solid → ``"shared"`` or ``"mapped"``),
    ``floor`` (solid → quantity → what the mapping's round trip loses on the validation
    runs; 0 on a shared mesh), ``modes`` and ``kernels`` (solid → quantity → the choice),
    ``inputs`` (what the design vector holds) and ``fit_seconds``.
    """

    def __init__(self, schema, quantities) -> None:
        self.schema, self.quantities = schema, list(quantities)
        self.solids: dict[str, _Solid] = {}
        self.fits: dict[str, dict[str, _Mode]] = {}
        self.floor: dict[str, dict[str, float]] = {}
        self.z_mean = self.z_scale = None
        self.keep: Optional[np.ndarray] = None
        self.inputs: list[str] = []
        self.fit_seconds = 0.0

    @property
    def layout(self) -> dict[str, str]:
        return {s: "shared" if m.shared else "mapped" for s, m in self.solids.items()}

    @property
    def modes(self) -> dict[str, dict[str, int]]:
        return {s: {q: m.modes for q, m in fits.items()} for s, fits in self.fits.items()}

    @property
    def kernels(self) -> dict[str, dict[str, str]]:
        return {s: {q: m.kernel for q, m in fits.items()} for s, fits in self.fits.items()}

    def _design(self, scenes: Sequence[HeteroData]) -> np.ndarray:
        z = np.stack([design_vector(d, self.schema).numpy() for d in scenes])
        return (z[:, self.keep] - self.z_mean) / self.z_scale

    @classmethod
    def fit(cls, train: Sequence[HeteroData], validation: Sequence[HeteroData], schema, quantities,
            modes: Sequence[int] = _MODES, kernels: Sequence[str] = _KERNELS,
            log: Optional[Callable[[str], None]] = None) -> "ReducedOrderModel":
        r"""Fits on ``train`` (scenes with targets ``y``), chooses on ``validation``. Raises
        :class:`NotApplicable` where the runs cannot be put on common nodes."""
        start = time.perf_counter()
        if len(train) < 2 or not len(validation):
            raise NotApplicable(f"a ROM needs at least 2 training runs and a validation split "
                                f"(here {len(train)} and {len(validation)})")
        try:
            import sklearn  # noqa: F401
        except ImportError:
            raise NotApplicable("needs scikit-learn: pip install 'torch_unisoma[rom]'") from None
        rom = cls(schema, quantities)
        z = np.stack([design_vector(d, schema).numpy() for d in train])
        spread = z.std(axis=0)
        rom.keep = spread > 1e-9 * (np.abs(z).max(axis=0) + 1e-300)
        rom.z_mean, rom.z_scale = z[:, rom.keep].mean(axis=0), spread[rom.keep]
        rom.inputs = design_names(train[0], schema)
        z_train, z_val = rom._design(train), rom._design(validation)
        for o, solid in enumerate(schema.deformable):
            fitted, checked = _Fields(train, o), _Fields(validation, o)
            layout = _layout(fitted.pos + checked.pos)
            rom.solids[solid] = layout
            on_ref = lambda f: np.stack([layout.onto_reference(p, y).reshape(-1)  # noqa: E731
                                         for p, y in zip(f.pos, f.fields)])
            train_ref, val_ref = on_ref(fitted), on_ref(checked)
            n_ref = len(layout.reference)
            rom.fits[solid], rom.floor[solid] = {}, {}
            width = train_ref.shape[1] // n_ref
            picks = {q.name: (np.arange(n_ref)[:, None] * width + np.asarray(list(q.columns))[None]).reshape(-1)
                     for q in rom.quantities}
            for q in rom.quantities:                # what the mapping alone loses, before any fit is paid for
                cols = list(q.columns)
                if layout.shared:
                    rom.floor[solid][q.name] = 0.0
                else:
                    back = [layout.onto_run(p, v.reshape(n_ref, -1)[:, cols]) for p, v in zip(checked.pos, val_ref)]
                    rom.floor[solid][q.name] = _relative(np.concatenate(back),
                                                         np.concatenate([y[:, cols] for y in checked.fields]))
            lost = {q: v for q, v in rom.floor[solid].items() if v == v and v > MAX_MAPPING_LOSS}
            if lost:
                worst = max(lost, key=lost.get)
                refused = NotApplicable(
                    f"{solid}'s meshes differ from run to run, and mapping them onto one reference mesh loses "
                    f"{lost[worst]:.0%} of its {worst} (more than {MAX_MAPPING_LOSS:.0%})")
                refused.floor = rom.floor                  # what the round trip lost, for a benchmark to report
                raise refused
            for q in rom.quantities:
                pick = picks[q.name]
                if not np.square(train_ref[:, pick]).sum() > 0:
                    continue                                   # none of this quantity (an elastic insert's PEEQ)
                rom.fits[solid][q.name] = _fit_quantity(train_ref[:, pick], val_ref[:, pick], z_train, z_val,
                                                        list(q.columns), modes, kernels)
                if log:
                    m = rom.fits[solid][q.name]
                    log(f"ROM {solid} {q.name}: {m.modes} modes, {m.kernel} kernel, validation {m.validation:.3g}")
        rom.fit_seconds = time.perf_counter() - start
        return rom

    def eval(self) -> "ReducedOrderModel":
        return self

    @torch.no_grad()
    def predict(self, data: HeteroData) -> Tensor:
        r"""The targets of every deformable node of ``data`` (a scene or a batch), [N, C]."""
        scenes = data.to_data_list() if hasattr(data, "to_data_list") else [data]
        store = data["deformable"]
        out = torch.zeros(store.num_nodes, store.y.size(1) if getattr(store, "y", None) is not None
                          else 1 + max(c for q in self.quantities for c in q.columns), dtype=torch.float32)
        offset = 0
        z = self._design(scenes)
        for i, scene in enumerate(scenes):
            for o, solid in enumerate(self.schema.deformable):
                nodes = _nodes(scene, o)
                pos = scene["deformable"].pos[nodes].double().cpu().numpy()
                layout = self.solids[solid]
                for name, mode in self.fits[solid].items():
                    field = mode.predict(z[i:i + 1])[0].reshape(len(layout.reference), -1)
                    values = torch.from_numpy(layout.onto_run(pos, field)).float()
                    out[(offset + nodes)[:, None], torch.tensor(mode.columns)[None]] = values
            offset += scene["deformable"].num_nodes
        return out.to(store.pos.device)

    def describe(self) -> str:
        r"""One line: how the runs met on common nodes, the modes and kernels, the fit time."""
        parts = []
        for solid, layout in self.layout.items():
            floor = max(self.floor[solid].values(), default=0.0)
            how = "shared mesh" if layout == "shared" else f"mapped onto a reference mesh (round trip loses {floor:.1%})"
            chosen = ", ".join(f"{q} {m.modes} modes ({m.kernel})" for q, m in self.fits[solid].items())
            parts.append(f"{solid}: {how}; {chosen}")
        return f"POD + GP over {', '.join(self.inputs)}; " + "; ".join(parts) + f"; fit in {self.fit_seconds:.3g} s"


def fit_rom(train, validation, log: Optional[Callable[[str], None]] = None) -> ReducedOrderModel:
    r"""A :class:`ReducedOrderModel` fitted on the dataset ``train`` and chosen on
    ``validation``; :class:`NotApplicable` says why there is none."""
    return ReducedOrderModel.fit([train[i] for i in range(len(train))],
                                 [validation[i] for i in range(len(validation))], train.schema, train.quantities,
                                 log=log)


def score_rom(rom: ReducedOrderModel, test) -> dict:
    r"""The ``rom`` row of a fitted ROM on ``test``: ``{"metrics", "error", "median_metrics",
    "fit_seconds", "layout", "floor", "modes", "kernels", "inputs", "note"}``, scored as
    :func:`~torch_unisoma.training.evaluate` scores a model."""
    result = evaluate(rom, test, "cpu")
    return {"metrics": result["metrics"], "error": result["error"], "median_metrics": result["median_metrics"],
            "fit_seconds": rom.fit_seconds, "layout": rom.layout, "floor": rom.floor, "modes": rom.modes,
            "kernels": rom.kernels, "inputs": rom.inputs, "note": rom.describe()}


def engineers_rom(train, validation, test, log: Optional[Callable[[str], None]] = None
                  ) -> tuple[Optional[ReducedOrderModel], dict]:
    r"""The ROM fitted on ``train`` and chosen on ``validation``, with its row on ``test``
    (:func:`score_rom`); ``(None, {"note": why not})`` where no ROM applies (a rollout, or
    runs that cannot be put on common nodes)."""
    if getattr(test, "task", "longtime") != "longtime":
        return None, {"note": "a ROM predicts one frame per design: it has nothing to say on a rollout"}
    try:
        rom = fit_rom(train, validation, log)
    except NotApplicable as why:
        return None, {"note": f"the ROM does not apply: {why}"}
    return rom, score_rom(rom, test)


def rom_row(train, validation, test, log: Optional[Callable[[str], None]] = None) -> dict:
    r"""The ``rom`` row of an evaluation (:func:`engineers_rom`'s row): the ROM's errors on
    ``test`` as :func:`~torch_unisoma.training.evaluate` gives a model's, or
    ``{"note": why not}`` where the ROM does not apply."""
    return engineers_rom(train, validation, test, log)[1]
