r"""Which spread ranks the test runs by their error: every candidate against one trained ensemble.

Issue 41 asks the spread to rank the test runs by their error (the rank correlation, across
runs, of :math:`\|\sigma\| / \|p\|` with :math:`\|p - t\| / \|t\|`, as
:class:`~torch_unisoma.training.Calibration` measures it; goal ≥ 0.5). On the CalculiX family
the seeds' spread heads do it with 160 runs to train on and not with 40. This takes the seeds'
checkpoints of one ``learning_curves.py`` run (``<run>/seed*/best.pt``, trained with
``train.spread_head``) and scores on its test runs, and on the test runs of a wider manifest
(``--wide``: the same training and validation runs, more runs left out), every spread a
scene can give before its result is known:

- ``mixture``: what :class:`~torch_unisoma.training.Ensemble` gives (the heads' variance plus
  the members' disagreement); ``disagreement`` and ``heads``, its two parts;
- ``heads refit on validation``: each head's last layer fitted again, by the same Gaussian
  likelihood, to the validation runs' residuals (runs the members did not train on, so the
  errors it learns from are honest; ``λ`` pulls it towards the trained weights);
- ``best + last``: each seed's ``last.pt`` as a further member (six);
- ``ROM's GP spread``: the engineer's reduced-order model's own predictive standard
  deviation, mapped from its modes to the nodes; ``Unisoma - ROM``: how far the two differ;
- ``symmetry disagreement``: how far each member's prediction changes when the whole scene
  is turned by quarter turns about the vertical axis and mirrored (:data:`SYMMETRIES`: rigid
  maps that change no physics, of the kind ``train.augment`` trains on), each prediction
  mapped back; the variance over the maps, averaged over the members. A member trained on
  turned scenes is not equivariant by construction, and where it has seen too little it is
  least so;
- ``design distance``: the mean distance to the three nearest training designs (the ROM's
  standardised design vector); ``latent distance``: the same in what each member's head
  reads, averaged over the scene's nodes (standardised over the training runs), summed over
  the members.

Each split's ``error`` is the ensemble's, pooled over its nodes as ``evaluate`` gives it. And
two measurements that bound what a spread can do:

- ``seeds agree``: the rank correlation of one seed's per-run error with another's (mean
  over pairs). Where it is high, the error is a property of the run the members share, which
  a spread could in principle learn;
- ``size alone ranks the error in units``: the rank correlation of the run's target norm
  with its absolute error. A spread in millimetres ranked against an error in millimetres
  mostly ranks how deep each run indents, which is why the ranking is on relative errors.

    python benchmarks/spread_ranking.py --run runs/curves/fe-head-n40/small-data \
        --wide data/fe_indent/runs_n40_wide.toml --json spread_ranking.json
"""
from __future__ import annotations

import argparse
import copy
import glob
import json
import os.path as osp

import numpy as np
import torch
from torch import Tensor

from torch_unisoma.datasets import make_dataset
from torch_unisoma.training import Ensemble, fit_rom, predictor_from_checkpoint
from torch_unisoma.training.augment import map_about_z
from torch_unisoma.training.ensemble import spearman
from torch_unisoma.training.losses import spread_from_raw

LAMBDAS = (0.1, 0.01, 0.0)       # the refit's pull towards the trained weights


def _symmetries() -> list[Tensor]:
    r"""The eight orthogonal 2 x 2 maps of a square: four quarter turns, each with and
    without a mirror in :math:`y`."""
    turn = torch.tensor([[0.0, -1.0], [1.0, 0.0]], dtype=torch.float64)
    mirror = torch.diag(torch.tensor([1.0, -1.0], dtype=torch.float64))
    keep = torch.eye(2, dtype=torch.float64)
    return [torch.linalg.matrix_power(turn, q) @ m for q in range(4) for m in (keep, mirror)]


SYMMETRIES = _symmetries()


def symmetry_spread(predict, scene, maps=SYMMETRIES) -> Tensor:
    r"""The variance [N, C] over ``maps`` of ``predict`` (a scene to its prediction [N, C],
    displacement first, in physical units) on ``scene`` mapped about the vertical axis
    (:func:`~torch_unisoma.training.augment.map_about_z`), each prediction's displacement
    mapped back: zero for a predictor equivariant under every map."""
    back = []
    for m in maps:
        p = predict(map_about_z(scene, m[None])).double().clone()       # [N, C], in the mapped frame
        p[:, :2] = p[:, :2] @ m                                           # row form of m^T v: the scene's frame
        back.append(p)
    return torch.stack(back).var(dim=0, correction=1)


def seed_agreement(errors: Tensor) -> float:
    r"""Mean rank correlation over pairs of columns of ``errors`` [runs, members]: how far the
    members agree on which runs are hard."""
    k = errors.size(1)
    pairs = [spearman(errors[:, a], errors[:, b]) for a in range(k) for b in range(a + 1, k)]
    return float(np.mean(pairs)) if pairs else float("nan")


def refit_spread(features: Tensor, residual: Tensor, weight: Tensor, bias: Tensor, lam: float,
                 steps: int = 400, lr: float = 1e-3) -> tuple[Tensor, Tensor]:
    r"""A spread head's last layer (``weight`` [C, H], ``bias`` [C]: raw spread
    :math:`r = W h + b`, :math:`\sigma = \operatorname{softplus}(r) + 10^{-4}`) fitted to
    ``residual`` [N, C] (normalised units) from ``features`` [N, H] by the Gaussian
    likelihood the trainer uses, plus ``lam`` times the squared distance to the given weights."""
    w0 = weight.detach()
    w, b = w0.clone().requires_grad_(True), bias.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([w, b], lr=lr)
    for _ in range(steps):
        sigma = spread_from_raw(features @ w.T + b)
        loss = (sigma.log() + 0.5 * (residual / sigma).square()).mean() + lam * (w - w0).square().sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return w.detach(), b.detach()


def rom_spread(rom, scene) -> Tensor:
    r"""The ROM's predictive standard deviation per node and column of ``scene`` [N, C]: each
    GP's standard deviation of its modal coefficients, through the modes (taken as
    independent) to the reference nodes, then onto the run's nodes as its fields are."""
    store = scene["deformable"]
    out = torch.zeros(store.num_nodes, store.y.size(1), dtype=torch.float64)
    z = rom._design([scene])
    for o, solid in enumerate(rom.schema.deformable):
        nodes = (store.object_id == o).nonzero().view(-1)
        layout = rom.solids[solid]
        for mode in rom.fits[solid].values():
            variance, first = np.zeros(mode.basis.shape[1]), 0
            for gp, count in mode.gps:
                _, std = gp.predict(z, return_std=True)
                used = max(0, min(count, mode.modes - first))
                std = np.asarray(std).reshape(-1)[:used]
                variance += (std[:, None] ** 2 * mode.basis[first:first + used] ** 2).sum(axis=0)
                first += count
            field = np.sqrt(variance).reshape(len(layout.reference), -1)
            pos = store.pos[nodes].double().numpy()
            out[nodes[:, None], torch.tensor(mode.columns)[None]] = torch.from_numpy(layout.onto_run(pos, field))
    return out


class _Heads:
    r"""Each member's prediction and its head's spread in physical units
    (:meth:`~torch_unisoma.training.Predictor.predict_gaussian`'s), and the features its head's
    last layer reads (a forward hook on the model's last linear layer, ``2C`` wide)."""

    def __init__(self, member) -> None:
        self.member = member
        width = 2 * member.normalizer.out_channels
        last = [m for m in member.model.modules() if isinstance(m, torch.nn.Linear) and m.out_features == width]
        if not last:
            raise SystemExit("spread_ranking: the checkpoints need a spread head (train.spread_head = true)")
        self.layer = last[-1]
        self.columns = member.normalizer.out_channels

    @torch.no_grad()
    def run(self, scene) -> dict:
        seen = {}
        hook = self.layer.register_forward_hook(lambda module, args, out: seen.__setitem__("h", args[0].detach()))
        try:
            out = self.member(scene).float()
        finally:
            hook.remove()
        object_id = scene["deformable"].object_id
        mean, raw = self.member.split(out)
        normalizer = self.member.normalizer
        return {"h": seen["h"], "scale": normalizer.target_std[object_id], "mean": normalizer.outputs(mean, object_id),
                "sigma": normalizer.output_spread(spread_from_raw(raw), object_id)}


def measure(run: str, wide: str | None) -> dict:
    seeds = sorted(glob.glob(osp.join(run, "seed*", "best.pt")))
    if len(seeds) < 2:
        raise SystemExit(f"spread_ranking: {run} holds {len(seeds)} seed*/best.pt; an ensemble needs 2 or more")
    with open(osp.join(osp.dirname(seeds[0]), "config.json")) as f:
        config = json.load(f)
    config["train"]["progress"] = False
    sets = {split: make_dataset(config, split, progress=False) for split in ("train", "eval", "test")}
    if wide:
        wider = copy.deepcopy(config)
        wider["data"]["manifest"] = wide
        sets["wide"] = make_dataset(wider, "test", progress=False)
    quantities = {q.name: list(q.columns) for q in sets["test"].quantities}
    ensemble, _ = predictor_from_checkpoint(seeds, dataset=sets["test"])
    lasts, _ = predictor_from_checkpoint([s.replace("best.pt", "last.pt") for s in seeds], dataset=sets["test"])
    snapshots = Ensemble([*ensemble.members, *lasts.members])
    heads = [_Heads(m) for m in ensemble.members]
    rom = fit_rom(sets["train"], sets["eval"])
    z_train = rom._design(list(sets["train"]))
    latent_train = torch.stack([torch.stack([h.run(scene)["h"].mean(dim=0) for h in heads]) for scene in sets["train"]])
    latent_mean, latent_std = latent_train.mean(dim=0), latent_train.std(dim=0) + 1e-6   # [K, H] each
    latent_train = (latent_train - latent_mean) / latent_std                             # [runs, K, H]

    # the heads refitted on the validation runs' residuals, for each pull
    validation = [[h.run(scene) for h in heads] for scene in sets["eval"]]
    refits = {}
    for lam in LAMBDAS:
        refits[lam] = []
        for k, h in enumerate(heads):
            features = torch.cat([v[k]["h"] for v in validation])
            residual = torch.cat([(s["deformable"].y - v[k]["mean"]) / v[k]["scale"]
                                  for s, v in zip(sets["eval"], validation)])
            rows = slice(h.columns, 2 * h.columns)
            refits[lam].append(refit_spread(features, residual, h.layer.weight[rows], h.layer.bias[rows], lam))

    out = {"run": run, "checkpoints": seeds, "rom": rom.describe(), "splits": {}}
    for split in [s for s in ("test", "wide") if s in sets]:
        ds = sets[split]
        spreads = {name: {c: [] for c in quantities} for name in
                   ["mixture", "disagreement", "heads", *[f"heads refit on validation, λ={lam:g}" for lam in LAMBDAS],
                    "best + last", "symmetry disagreement", "ROM's GP spread", "Unisoma - ROM", "design distance", "latent distance"]}
        member_errors = {c: [] for c in quantities}
        absolute = {c: {"error": [], "spread": [], "size": []} for c in quantities}
        for scene in ds:
            y = scene["deformable"].y.double()
            runs = [h.run(scene) for h in heads]
            means = torch.stack([r["mean"].double() for r in runs])                    # [K, N, C]
            mean = means.mean(dim=0)
            disagreement = means.var(dim=0, correction=1)
            head_var = torch.stack([r["sigma"].double().square() for r in runs]).mean(dim=0)
            refit_var = {lam: torch.stack([(spread_from_raw(r["h"] @ w.T + b) * r["scale"]).double().square()
                                           for r, (w, b) in zip(runs, refits[lam])]).mean(dim=0)
                         for lam in LAMBDAS}
            snap_mean, snap_sigma = snapshots.predict_with_spread(scene)
            symmetry = torch.stack([symmetry_spread(lambda sc: h.run(sc)["mean"], scene) for h in heads]).mean(dim=0)
            rom_mean, rom_sigma = rom.predict(scene).double(), rom_spread(rom, scene)
            z = rom._design([scene])[0]
            distance = float(np.sort(np.linalg.norm(z_train - z, axis=1))[:3].mean())
            latent = (torch.stack([r["h"].mean(dim=0) for r in runs]) - latent_mean) / latent_std        # [K, H]
            latent_distance = float((latent_train - latent).norm(dim=2).sort(dim=0).values[:3].mean(dim=0).sum())
            for name, cols in quantities.items():
                norm = mean[:, cols].square().sum().sqrt()
                relative = lambda var: float(var[:, cols].sum().sqrt() / norm)          # noqa: E731  ||σ|| / ||p||
                member_errors[name].append([float((m[:, cols] - y[:, cols]).norm() / y[:, cols].norm())
                                            for m in means])
                s = spreads              # one list per candidate, quantity
                s["mixture"][name].append(relative(head_var + disagreement))
                s["disagreement"][name].append(relative(disagreement))
                s["heads"][name].append(relative(head_var))
                for lam in LAMBDAS:
                    s[f"heads refit on validation, λ={lam:g}"][name].append(relative(refit_var[lam] + disagreement))
                s["best + last"][name].append(float(snap_sigma[:, cols].double().norm()
                                                    / snap_mean[:, cols].double().norm()))
                s["symmetry disagreement"][name].append(relative(symmetry))
                s["ROM's GP spread"][name].append(relative(rom_sigma.square()))
                s["Unisoma - ROM"][name].append(relative((mean - rom_mean).square()))
                s["design distance"][name].append(distance)
                s["latent distance"][name].append(latent_distance)
                absolute[name]["error"].append(float((mean[:, cols] - y[:, cols]).norm()))
                absolute[name]["spread"].append(float((head_var + disagreement)[:, cols].sum().sqrt()))
                absolute[name]["size"].append(float(y[:, cols].norm()))
        figures = {}
        for name in quantities:
            a = {k: torch.tensor(v) for k, v in absolute[name].items()}
            error = a["error"] / a["size"]                                                # each run's relative error
            figures[name] = {
                "runs": len(error), "error": float((a["error"].square().sum() / a["size"].square().sum()).sqrt()),
                "rank correlation with the error": {c: spearman(torch.tensor(v[name]), error) for c, v in spreads.items()},
                "seeds agree": seed_agreement(torch.tensor(member_errors[name])),
                "in units: spread ranks the error": spearman(a["spread"], a["error"]),
                "in units: size alone ranks the error": spearman(a["size"], a["error"])}
        out["splits"][split] = figures
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", required=True, help="a learning_curves.py recipe folder holding seed*/best.pt")
    parser.add_argument("--wide", help="a manifest with the same training and validation runs and more test runs")
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()
    figures = measure(args.run, args.wide)
    for split, quantities in figures["splits"].items():
        for name, f in quantities.items():
            print(f"{split} ({f['runs']} runs), {name}: error {f['error']:.3f}; seeds agree {f['seeds agree']:+.2f}; "
                  f"in units: spread {f['in units: spread ranks the error']:+.2f}, "
                  f"size alone {f['in units: size alone ranks the error']:+.2f}")
            for candidate, r in f["rank correlation with the error"].items():
                print(f"    {candidate:38s} {r:+.2f}")
    if args.json:
        with open(args.json, "w") as out:
            json.dump(figures, out, indent=1)


if __name__ == "__main__":
    main()
