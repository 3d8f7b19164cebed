r"""Error at equal wall-clock: this package and, with ``--reference``, the authors'
code, trained on the same scenes for the same wall-clock, at two or more budgets.

The scenes are the demo's press scenes (MuJoCo, seed 0), written as the authors'
deforming-plate pickles by the package's own writer
(:meth:`torch_unisoma.datasets.paper.Layout.write`), so that both codes read
the same files: ours through :class:`~torch_unisoma.datasets.DeformingPlate`, theirs
through their ``DataLoader_Deforming_Plate_LongTime``. Both train the paper's
deforming-plate recipe (batch 1, Adam with coupled L2 ``1e-5``, lr 3e-4 cosine to
3e-5, Unisoma 128 / 32 slices / 8 heads / 2 layers, k = 3) and report the test
geometry (relative L2 of absolute positions) and stress (relative L2) of their best
and their last weights.

Their code is not vendored: give a local clone with ``--reference PATH``; it needs
``pip install toml einops``. Run in this process, their script is patched, not
edited: ``torch_geometric.nn.knn_graph`` (which needs pyg-lib) becomes this
package's ``ops.knn_graph``; their device becomes the CPU; their seed is set
before their network is built (their script builds it first); their evaluation
runs every epoch (with ``eval_per_epoch = 10`` a run shorter than 10 epochs saves
no checkpoint and their ``test()`` fails). Their loop counts epochs, not seconds:
each budget becomes the number of epochs that fits it, from a one-epoch
calibration, and the wall-clock they actually took is reported beside it.

    python benchmarks/parity.py --budgets 120 300 --out benchmarks/results/parity
    python benchmarks/parity.py --budgets 120 300 --reference ../Unisoma --out benchmarks/results/parity
    python benchmarks/parity.py --lockstep 2000 --reference ../Unisoma --out benchmarks/results/parity

``--lockstep STEPS`` asks whether the two codes train the same function: both
start from the same weights, statistics and order of scenes (see :func:`lockstep`).
``--rescore`` scores a finished run's saved weights again (see :func:`rescore`).

Besides the paper's figure (the mean over test scenes of each scene's relative L2)
both codes get the median over scenes, through our evaluator: a scene that the tool
barely presses has little stress, and its relative stress error can weigh on the
mean far more than the others.
"""
from __future__ import annotations

import argparse
import contextlib
import copy
import io
import json
import os
import re
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))


def write_scenes(root: str, counts: dict, seed: int) -> str:
    from torch_unisoma.datasets import SimulatedScenes
    from torch_unisoma.datasets.paper import LAYOUTS

    folder = os.path.join(root, "pickles")
    os.makedirs(folder, exist_ok=True)
    for split, count in counts.items():
        path = os.path.join(folder, f"deforming_plate_dataset_{split}.pkl")
        if not os.path.exists(path):
            scenes = SimulatedScenes(os.path.join(root, "simulated"), "press", split=split, task="rollout",
                                     num_samples=count, seed=seed)
            LAYOUTS["deforming_plate"].write(scenes.samples, path)
    return folder


def ours(pickles: str, budget: float, out: str, seed: int) -> dict:
    from torch_unisoma.config import load_config
    from torch_unisoma.experiment import run_training

    config = load_config(None, [
        "data.source=paper", "data.scene=deforming_plate", f"data.root={pickles!r}", "data.task=longtime",
        "train.recipe=paper", "train.batch_size=1", "train.lr=3e-4", "train.min_lr_ratio=0.1",
        "train.optimizer=adam",
        "train.weight_decay=1e-5", f"train.budget={budget}", f"train.seed={seed}",
        "train.progress=false", f"out={out!r}"])
    result = run_training(config, log=lambda message: None)
    return {"code": "torch_unisoma", "budget": budget, "wall_seconds": result["wall_seconds"],
            "steps": result["steps"], "cpu_share": result["clocks"]["cpu_share"],
            "starved": result["clocks"]["starved"],
            "best": scores(result), "last": scores(result["last"])}


class Theirs:
    r"""The authors' deforming-plate script, imported and configured in this process."""

    def __init__(self, reference: str) -> None:
        import toml
        import torch_geometric.nn

        from torch_unisoma import ops

        sys.path.insert(0, os.path.abspath(reference))
        torch_geometric.nn.knn_graph = ops.knn_graph          # their edge builder's call, without pyg-lib
        import exp_deforming_plate_longtime as script

        self.script = script
        with open(os.path.join(reference, "configs", "deforming_plate.toml")) as f:
            self.config = toml.load(f)

    def _setup(self, folder: str, epochs: int, seed: int):
        import torch

        s = self.script
        config = copy.deepcopy(self.config)
        config["longtime"]["hyperparameter"].update(epochs=int(epochs), eval_per_epoch=1, seed=seed, device="cpu")
        for sub in ("assets/normalizers", "assets/checkpoints", "data/ret"):
            os.makedirs(os.path.join(folder, sub), exist_ok=True)
        s.config, s.device = config, "cpu"
        s.assets_root, s.data_root = os.path.join(folder, "assets"), os.path.join(folder, "data")
        s.model_name, s.version = "Unisoma", "parity"
        p = config["longtime"]["unisoma"]
        torch.manual_seed(seed)                                # their script builds the network unseeded
        net = s.Unisoma(emb_dim=p["emb_dim"], slice_num=p["slice_num"], use_edge=p["use_edge"],
                        load_dim=p["load_dim"], rigid_dim=p["rigid_dim"],
                        input_deformable_dim=p["input_deformable_dim"],
                        output_deformable_dim=p["output_deformable_dim"], load_num=p["load_num"],
                        rigid_num=p["rigid_num"], deformable_num=p["deformable_num"], contact_id=p["contact_id"],
                        processor_num=p["processor_num"], attention_heads_num=p["attention_heads_num"],
                        mlp_ratio=p["mlp_ratio"], dropout=p["dropout"], bias=p["bias"], act=p["act"])
        normalizers = {"points": {}, "edges": {}}
        sizes = {"load": p["load_dim"], "rigid": p["rigid_dim"], "init_deformable": p["input_deformable_dim"],
                 "target_deformable": p["output_deformable_dim"]}
        counts = {"load": p["load_num"], "rigid": p["rigid_num"], "init_deformable": p["deformable_num"],
                  "target_deformable": p["deformable_num"]}
        for obj, size in sizes.items():
            for i in range(counts[obj]):
                normalizers["points"][f"{obj}_{i}"] = s.Normalizer(size=size, name=f"{obj}_{i}_points_normalizer",
                                                                   device="cpu")
        for i in range(p["deformable_num"]):
            normalizers["edges"][f"init_deformable_{i}"] = s.Normalizer(size=1, name=f"init_deformable_{i}_edges",
                                                                        device="cpu")
        return net, normalizers, s.relative_l2_loss

    def fit_normalizers(self, pickles: str, normalizers) -> None:
        r"""Their statistics over the training split, accumulated as their ``train()`` does."""
        from torch.utils.data import default_collate

        s, k = self.script, self.script.config["longtime"]["unisoma"]["k"]
        items = s.DataLoader_Deforming_Plate_LongTime(data_path=pickles, mode="train")
        for i in range(len(items)):
            init, rigid, load, _, target = default_collate([items[i]])
            normalizers["edges"]["init_deformable_0"](s.knn_edge_builder(init[0], k=k)[0], accumulate=True)
            for name, value in (("init_deformable_0", init[0]), ("rigid_0", rigid[0]), ("load_0", load[0]),
                                ("target_deformable_0", target[0])):
                normalizers["points"][name](value, accumulate=True)

    def step(self, item, net, optimizer, normalizers, criterion) -> float:
        r"""One step of their training loop's body on one deforming-plate ``item``."""
        from torch.utils.data import default_collate

        s, k = self.script, self.script.config["longtime"]["unisoma"]["k"]
        init, rigid, load, _, target = default_collate([item])
        edges = s.knn_edge_builder(init[0], k=k)
        edges[0] = normalizers["edges"]["init_deformable_0"](edges[0])
        points = normalizers["points"]
        out = net([points["load_0"](load[0])], [points["rigid_0"](rigid[0])], [points["init_deformable_0"](init[0])],
                  [edges])[0]
        target = points["target_deformable_0"](target[0])
        loss = criterion(out[:, :, :3], target[:, :, :3]) + criterion(out[:, :, 3:], target[:, :, 3:])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        return float(loss.detach())

    def _test(self, pickles: str, net, normalizers, criterion, log) -> dict:
        with contextlib.redirect_stdout(log):
            self.script.test(pickles, net, self.script.config, normalizers, criterion)
        line = [row for row in log.getvalue().splitlines() if row.startswith("mean_test_loss")][-1]
        value = lambda key: float(re.search(key + r": (?:tensor\()?([-0-9.e+]+)", line).group(1))  # noqa: E731
        return {"geometry": value("mean_test_pos_loss"), "stress": value("mean_test_stress_loss")}

    def run(self, pickles: str, epochs: int, folder: str, seed: int) -> dict:
        import torch

        net, normalizers, criterion = self._setup(folder, epochs, seed)
        log = io.StringIO()
        start = time.perf_counter()
        with contextlib.redirect_stdout(log):
            self.script.train(pickles, net, self.script.config, normalizers, criterion)
        seconds = time.perf_counter() - start
        steps = sum(1 for row in log.getvalue().splitlines() if ", batch: " in row and "train_loss" in row)
        last_weights = copy.deepcopy(net.state_dict())
        best = self._test(pickles, net, normalizers, criterion, io.StringIO())
        best_weights = copy.deepcopy(net.state_dict())         # their test() loaded their best checkpoint
        path = os.path.join(self.script.assets_root, "checkpoints", "Unisoma_longtime_best_model_parity.pth")
        torch.save(last_weights, path)                         # their test() reads this file: now the last weights
        last = self._test(pickles, net, normalizers, criterion, io.StringIO())
        # the same weights through our evaluator: their means again (a check) and the medians
        from torch_unisoma.datasets import DeformingPlate
        from torch_unisoma.training import evaluate

        kwargs = self.script.config["longtime"]["unisoma"]
        train = DeformingPlate(pickles, split="train", task="longtime", k=kwargs["k"])
        test = DeformingPlate(pickles, split="test", task="longtime", k=kwargs["k"])
        for row, weights in ((best, best_weights), (last, last_weights)):
            ours = scores(evaluate(as_ours(kwargs, train, weights, normalizers), test))
            row.update(median_geometry=ours["median_geometry"], median_stress=ours["median_stress"],
                       our_evaluator={"geometry": ours["geometry"], "stress": ours["stress"]})
        return {"code": "authors", "epochs": epochs, "wall_seconds": seconds, "steps": steps, "best": best,
                "last": last}


# their normaliser name for each of our statistics (one plate, one actuator)
THEIR_STATISTICS = {"deformable": ("points", "init_deformable_0"), "rigid": ("points", "rigid_0"),
                    "load": ("points", "load_0"), "target": ("points", "target_deformable_0"),
                    "edge": ("edges", "init_deformable_0")}


def as_ours(kwargs: dict, train, state_dict, normalizers):
    r"""Their weights and their normalisation statistics in our :class:`Predictor`, so that
    one evaluator tests both codes (``train`` gives the schema and widths)."""
    from torch_unisoma import compat
    from torch_unisoma.training import Predictor
    from torch_unisoma.training.normalize import SceneNormalizer

    model = compat.load_reference_state_dict(compat.unisoma_from_reference_kwargs(kwargs, schema=train.schema),
                                             state_dict)
    normalizer = SceneNormalizer(train.schema, train.in_channels, train.out_channels)
    for name, (kind, key) in THEIR_STATISTICS.items():
        getattr(normalizer, f"{name}_mean")[0].copy_(normalizers[kind][key]._mean())
        getattr(normalizer, f"{name}_std")[0].copy_(normalizers[kind][key]._std_with_epsilon())
    normalizer.fitted.fill_(True)
    return Predictor(model, normalizer)


def statistics_differences(ours, theirs) -> dict:
    r"""Per statistic, how far our normaliser ``ours`` (float64 sums) is from ``theirs``
    (their statistics in our layout, accumulated in float32)."""
    differences = {}
    for name in THEIR_STATISTICS:
        mean, std = getattr(ours, f"{name}_mean")[0], getattr(ours, f"{name}_std")[0]
        their_mean, their_std = getattr(theirs, f"{name}_mean")[0], getattr(theirs, f"{name}_std")[0]
        # a constant channel: their std is their epsilon (1e-8), ours 1; both map it to 0
        varying = their_std > 1e-7
        differences[name] = {"mean_abs_diff": float((mean - their_mean).abs().max()),
                             "std_rel_diff": float(((std - their_std) / their_std)[varying].abs().max())}
    return differences


def scores(result: dict) -> dict:
    r"""Mean (the paper's figure) and median over test scenes of one evaluation."""
    mean, median = result["metrics"]["plate"], result["median_metrics"]["plate"]
    return {"geometry": mean["geometry"], "stress": mean["stress"],
            "median_geometry": median["geometry"], "median_stress": median["stress"]}


def rescore(out: str, reference: str, seed: int) -> dict:
    r"""Scores (mean and median) of a finished run's saved weights on its test split,
    through our evaluator: ours ``best`` and ``last``, theirs ``last`` (their best
    checkpoint's file holds their last weights once :meth:`Theirs.run` is done).
    For runs written before the medians were reported."""
    import torch

    from torch_unisoma.datasets import DeformingPlate
    from torch_unisoma.training import evaluate, predictor_from_checkpoint

    theirs = Theirs(reference)
    pickles = os.path.join(out, "pickles")
    net, normalizers, _ = theirs._setup(os.path.join(out, "rescore_authors"), 1, seed)
    kwargs = theirs.script.config["longtime"]["unisoma"]
    train = DeformingPlate(pickles, split="train", task="longtime", k=kwargs["k"])
    test = DeformingPlate(pickles, split="test", task="longtime", k=kwargs["k"])
    rows = {}
    for run in sorted(os.listdir(out)):
        if run.startswith("ours_"):
            for name in ("best", "last"):
                predictor, _ = predictor_from_checkpoint(os.path.join(out, run, f"{name}.pt"))
                rows[f"{run}/{name}"] = scores(evaluate(predictor, test))
        elif run.startswith("authors_") and run != "authors_calibration":
            assets = os.path.join(out, run, "assets")
            for kind in ("points", "edges"):
                for key, norm in normalizers[kind].items():
                    norm.load_variable(os.path.join(
                        assets, "normalizers", f"Unisoma_longtime_{kind}_{key}_normalizer_parity.pth"))
            weights = torch.load(os.path.join(assets, "checkpoints", "Unisoma_longtime_best_model_parity.pth"),
                                 weights_only=True)
            rows[f"{run}/last"] = scores(evaluate(as_ours(kwargs, train, weights, normalizers), test))
    return rows


def lockstep(pickles: str, reference: str, steps: int, seed: int, out: str) -> dict:
    r"""Both codes from the same initial weights (theirs, loaded into ours), the same
    normalisation statistics and the same order of scenes, at a constant learning
    rate, step by step: each code's loss, their relative difference, and the
    relative distance between the two weight vectors. At the end both final weights
    are tested by one evaluator (ours) on the test split. Where the two codes
    computed different functions or gradients, the losses would part from the first
    steps; float rounding alone lets them drift apart only slowly.

    Their statistics are accumulated in float32 and ours in float64 (their edge
    length's std differs from ours by about 1e-4 relative): ours are replaced by
    theirs, and the differences are reported."""
    import torch
    from torch_geometric.loader import DataLoader

    from torch_unisoma import compat
    from torch_unisoma.datasets import DeformingPlate
    from torch_unisoma.training import TrainConfig, Trainer, evaluate
    from torch_unisoma.training.normalize import SceneNormalizer

    theirs = Theirs(reference)
    net, normalizers, criterion = theirs._setup(os.path.join(out, "lockstep_authors"), 1, seed)
    kwargs = theirs.script.config["longtime"]["unisoma"]
    theirs.fit_normalizers(pickles, normalizers)
    train = DeformingPlate(pickles, split="train", task="longtime", k=kwargs["k"])
    test = DeformingPlate(pickles, split="test", task="longtime", k=kwargs["k"])
    predictor = as_ours(kwargs, train, net.state_dict(), normalizers)
    model = predictor.model
    statistics = statistics_differences(
        SceneNormalizer(train.schema, train.in_channels, train.out_channels).fit(train[i] for i in range(len(train))),
        predictor.normalizer)
    trainer = Trainer(predictor, train, None, TrainConfig(recipe="paper", lr=3e-4, min_lr_ratio=1.0,
                                                          optimizer="adam", weight_decay=1e-5, epochs=1,
                                                          progress=False))
    optimizer = torch.optim.Adam(net.parameters(), lr=3e-4, weight_decay=1e-5)
    their_items = theirs.script.DataLoader_Deforming_Plate_LongTime(data_path=pickles, mode="train")
    order = []
    generator = torch.Generator().manual_seed(seed)
    while len(order) < steps:
        order += torch.randperm(len(train), generator=generator).tolist()

    def distance() -> float:
        twin = compat.load_reference_state_dict(compat.unisoma_from_reference_kwargs(kwargs, schema=train.schema),
                                                net.state_dict()).state_dict()
        mine = model.state_dict()
        num = sum(float((twin[n] - mine[n]).double().square().sum()) for n in mine)
        return (num / sum(float(twin[n].double().square().sum()) for n in mine)) ** 0.5

    rows = []
    flush = torch.set_flush_denormal(True)        # both codes alike (ours would flush on its own)
    try:
        for step, i in enumerate(order[:steps]):
            their_loss = theirs.step(their_items[i], net, optimizer, normalizers, criterion)
            our_loss = trainer.step(next(iter(DataLoader(train, batch_sampler=[[i]]))))
            row = {"step": step + 1, "theirs": their_loss, "ours": our_loss,
                   "loss_rel_diff": abs(our_loss - their_loss) / abs(their_loss)}
            if (step + 1) % max(1, steps // 10) == 0 or step in (0, steps - 1):
                row["weights_rel_distance"] = distance()
                print(json.dumps(row), flush=True)
            rows.append(row)
    finally:
        if flush:
            torch.set_flush_denormal(False)
    tested = {"ours": scores(evaluate(predictor, test)),
              "theirs": scores(evaluate(as_ours(kwargs, train, net.state_dict(), normalizers), test))}
    return {"steps": steps, "seed": seed, "statistics": statistics, "rows": rows, "test": tested}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budgets", type=float, nargs="+", default=[120.0, 300.0], help="wall-clock seconds")
    parser.add_argument("--reference", help="a local clone of the authors' repository")
    parser.add_argument("--out", default="benchmarks/results/parity")
    parser.add_argument("--num-train", dest="num_train", type=int, default=256)
    parser.add_argument("--num-eval", dest="num_eval", type=int, default=64)
    parser.add_argument("--num-test", dest="num_test", type=int, default=32)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--lockstep", type=int, metavar="STEPS",
                        help="instead of the budgets: STEPS steps of both codes from the same weights, statistics "
                             "and scene order (needs --reference)")
    parser.add_argument("--rescore", action="store_true",
                        help="score the saved weights of a finished run in --out again, with medians")
    args = parser.parse_args()
    out = os.path.abspath(args.out)
    if args.rescore:
        if not args.reference:
            parser.error("--rescore needs --reference")
        rows = rescore(out, args.reference, args.seed)
        with open(os.path.join(out, "rescore.json"), "w") as f:
            json.dump(rows, f, indent=2)
        print(json.dumps(rows, indent=2))
        return 0
    pickles = write_scenes(out, {"train": args.num_train, "eval": args.num_eval, "test": args.num_test}, args.seed)
    if args.lockstep:
        if not args.reference:
            parser.error("--lockstep needs --reference")
        result = lockstep(pickles, args.reference, args.lockstep, args.seed, out)
        with open(os.path.join(out, "lockstep.json"), "w") as f:
            json.dump(result, f, indent=2)
        print(json.dumps({"statistics": result["statistics"], "test": result["test"]}, indent=2))
        return 0
    theirs = Theirs(args.reference) if args.reference else None
    epoch_seconds = None
    if theirs is not None:
        calibration = theirs.run(pickles, 1, os.path.join(out, "authors_calibration"), args.seed)
        epoch_seconds = calibration["wall_seconds"]
        print(f"authors: one epoch (with normalisation, evaluation and checkpoint) takes {epoch_seconds:.1f} s",
              flush=True)
    rows = []
    for budget in args.budgets:
        row = ours(pickles, budget, os.path.join(out, f"ours_{budget:g}"), args.seed)
        rows.append(row)
        print(json.dumps(row), flush=True)
        if theirs is not None:
            epochs = max(1, int(budget // epoch_seconds))
            row = theirs.run(pickles, epochs, os.path.join(out, f"authors_{budget:g}"), args.seed)
            row["budget"] = budget
            rows.append(row)
            print(json.dumps(row), flush=True)
    with open(os.path.join(out, "parity.json"), "w") as f:
        json.dump({"rows": rows, "epoch_seconds_authors": epoch_seconds}, f, indent=2)
    print("\n| code | budget s | wall s | steps | best geometry | best stress | last geometry | last stress "
          "| median stress, best / last |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['code']} | {r['budget']:g} | {r['wall_seconds']:.0f} | {r['steps']} | "
              f"{r['best']['geometry']:.4f} | {r['best']['stress']:.3f} | {r['last']['geometry']:.4f} | "
              f"{r['last']['stress']:.3f} | {r['best']['median_stress']:.3f} / {r['last']['median_stress']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
