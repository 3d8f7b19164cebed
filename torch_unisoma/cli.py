r"""Command line: ``python -m torch_unisoma <command>`` (also ``torch-unisoma``).

Thin on purpose: it parses arguments and calls the library.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import sys
from typing import Optional, Sequence

import torch
import torch_geometric

from . import __version__, ops
from .config import load_config
from .datasets import make_dataset
from .demo import demo_overrides, run_demo
from .experiment import engineers_model, machine_info, run_evaluation, run_training
from .export import RolloutWriter, export_predictions, predict_designs
from .report import write_report
from .smoke import loss_fell, smoke_run
from .stability import format_table, run_suite
from .training import TrivialPredictor, distributed, evaluate_rollout, predictor_from_checkpoint

__all__ = ["main", "build_parser"]


def _info(_: argparse.Namespace) -> int:
    print(f"torch_unisoma {__version__}")
    print(f"python {platform.python_version()}, torch {torch.__version__}, torch_geometric {torch_geometric.__version__}")
    print(f"torch_scatter: {'yes' if ops.HAS_TORCH_SCATTER else 'no'}")
    print(f"torch_cluster: {'yes' if ops.HAS_TORCH_CLUSTER else 'no'}")
    print(f"ops path: {ops.active_path()}")
    print(f"cuda: {torch.cuda.get_device_name(0) if torch.cuda.is_available() else 'not available'}")
    return 0


def _smoke(args: argparse.Namespace) -> int:
    return 0 if loss_fell(smoke_run(steps=args.steps, seed=args.seed)) else 1


def _config(args: argparse.Namespace) -> dict:
    path = args.config
    checkpoint = getattr(args, "checkpoint", None)
    if isinstance(checkpoint, list):     # an ensemble's members: the first one's run
        checkpoint = checkpoint[0]
    if path is None and checkpoint:      # the run's own configuration, which train wrote beside it (or in it)
        folder = checkpoint if os.path.isdir(checkpoint) else os.path.dirname(os.path.abspath(checkpoint))
        saved = os.path.join(folder, "config.json")
        if os.path.isfile(saved):
            path = saved
            print(f"config: {saved} (the run's own; --config gives another)", file=sys.stderr)
    overrides = list(args.set or [])
    for flag, key in (("model", "model.name"), ("epochs", "train.epochs"), ("budget", "train.budget"),
                      ("batch_size", "train.batch_size"), ("lr", "train.lr"), ("device", "train.device"),
                      ("out", "out"), ("seed", "train.seed")):
        value = getattr(args, flag, None)
        if value is not None:
            overrides.append(f"{key}={value!r}" if isinstance(value, str) else f"{key}={value}")
    return load_config(path, overrides)


def _train(args: argparse.Namespace) -> int:
    try:
        with distributed.named_failures():
            result = run_training(_config(args), resume=args.resume)
    finally:
        distributed.teardown()
    if "members" in result:            # train.ensemble: the members' mean, and how far their spread holds
        count = len(result["members"])
        _print_metrics([(f"ensemble of {count} (best.pt)", result), (f"ensemble of {count} (last.pt)", result["last"])]
                       + _references(result), result["split"])
        print(result["selection"])
        _print_uncertainty(result)
        _print_rom(result)
    elif "metrics" in result:
        best, epochs = result["best_epoch"], result["epochs"]
        rows = [("last.pt", result["last"])] + _references(result)
        if best:    # without a validation split there is no best.pt, and result is last.pt's
            rows.insert(0, (f"best.pt (epoch {best}{f' of {epochs}' if best != epochs else ', the last'})", result))
        _print_metrics(rows, result["split"])
        if best:
            print(result["selection"])
        _print_uncertainty(result)        # train.spread_head: one checkpoint says how sure it is
        _print_rom(result)
    return 0


def _references(result: dict) -> list[tuple[str, dict]]:
    r"""The rows a model is read against: doing nothing, and the engineer's ROM where it applies."""
    rows = [("trivial", result["trivial"])]
    if "metrics" in (result.get("rom") or {}):
        rows.append(("rom (POD + GP)", result["rom"]))
    return rows


def _print_uncertainty(result: dict) -> None:
    r"""How far the predicted spread (an ensemble's, or a spread head's) can be trusted, per solid and quantity."""
    scales = result.get("spread_scale")
    if result.get("uncertainty"):
        print("the spread scaled on the validation runs so that 95 % of each solid's nodal errors lie within "
              "2σ there: "
              + ", ".join(f"{solid} {q} ×{v:.3g}" for solid, qs in scales.items() for q, v in qs.items())
              if scales else
              "the raw spread (no validation runs to scale it on)")
    for solid, quantities in (result.get("uncertainty") or {}).items():
        for name, c in quantities.items():
            print(f"{solid} {name}: {100 * c['within_2sigma']:.1f} % of the nodal errors within the predicted 2σ "
                  f"(0.95 if calibrated); rank correlation of spread and error across scenes "
                  f"{c['rank_correlation']:.2f}")


def _print_rom(result: dict) -> None:
    if result.get("rom"):
        print(f"engineer's reference: {result['rom']['note']}")


def _print_metrics(rows: list[tuple[str, dict]], split: str = "test") -> None:
    r"""A table per solid: one row per checkpoint (``(label, result)``, each with
    ``metrics`` and ``median_metrics``), a column per quantity."""
    units = rows[0][1].get("units", "scene units")
    print(f"{split} error per solid (median over scenes in brackets): the displacement's own relative L2, its "
          f"largest nodal error in {units} and the peak displacement's relative error; each target's relative "
          "L2 and its error at its peak; geometry is the paper's metric, the relative L2 of absolute positions")
    width = max(len(label) for label, _ in rows) + 2
    for solid, first in rows[0][1]["metrics"].items():
        quantities = list(first)
        headers = [f"{q} [{units}]" if q == "displacement_max" else q for q in quantities]
        cells = [[f"{entry['metrics'][solid][q]:.4g}"
                  + (f" ({entry['median_metrics'][solid][q]:.4g})" if "median_metrics" in entry else "")
                  for q in quantities] for _, entry in rows]
        widths = [max(len(q), *(len(row[i]) for row in cells)) + 2 for i, q in enumerate(headers)]
        print(f"{solid:{width + 2}s}" + "".join(f"{q:{w}s}" for q, w in zip(headers, widths)).rstrip())
        for (label, _), row in zip(rows, cells):
            print(f"  {label:{width}s}" + "".join(f"{c:{w}s}" for c, w in zip(row, widths)).rstrip())
    for solid in rows[0][1].get("peak_set_by_motion", []):
        print(f"{solid}: no displacement_peak: in every {split} scene its peak displacement is its tool's prescribed "
              "motion (a boundary condition), so its error would say nothing; read the targets' errors at their peak")
    if "rollout" in rows[0][1]:
        print("rollout RMSE-all: " + ", ".join(f"{label} {entry['rollout']['rmse_all']:.4g}"
                                              for label, entry in rows if "rollout" in entry))


def _evaluate(args: argparse.Namespace) -> int:
    config = _config(args)
    label = os.path.basename(os.path.normpath(args.checkpoint[0])) if len(args.checkpoint) == 1 else \
        f"ensemble of {len(args.checkpoint)}"
    checkpoint = args.checkpoint[0] if len(args.checkpoint) == 1 else args.checkpoint
    result = run_evaluation(config, checkpoint, split=args.split)
    _print_metrics([(label, result)] + _references(result), args.split)
    _print_uncertainty(result)
    _print_rom(result)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    if args.vtu:
        written = export_predictions(config, checkpoint, args.vtu, split=args.split, limit=args.vtu_limit,
                                     progress=True)
        print(f"{sum(p.endswith('.vtm') for p in written)} scenes written to {args.vtu} (open the .vtm files in ParaView)")
        rom = engineers_model(config, args.split)
        if rom is not None:            # the engineer's reference on the same scenes, to look at side by side
            where = os.path.join(args.vtu, "rom")
            written = export_predictions(config, rom, where, split=args.split, limit=args.vtu_limit)
            print(f"the ROM's predictions of the same {sum(p.endswith('.vtm') for p in written)} scenes: {where}")
    return 0


def _per_step(values: list, most: int = 12) -> str:
    r"""The RMSE along the rollout, every step when there are few, else ``most`` of them
    evenly spaced (a long rollout's hundreds of numbers are noise on a terminal)."""
    if len(values) <= most:
        return "RMSE per step: " + " ".join(f"{v:.3g}" for v in values)
    picked = sorted({round(i * (len(values) - 1) / (most - 1)) for i in range(most)})
    return "RMSE at step " + ", ".join(f"{i + 1}: {values[i]:.3g}" for i in picked)


def _rollout(args: argparse.Namespace) -> int:
    config = _config(args)
    config["data"]["task"] = "rollout"
    dataset = make_dataset(config, args.split, task="rollout")
    device = config["train"]["device"]
    predictor, _ = predictor_from_checkpoint(args.checkpoint, map_location=device, dataset=dataset)
    writer = None
    if args.vtu:         # written as they are rolled out, not rolled out again
        writer = RolloutWriter(dataset, args.vtu, args.split, args.vtu_limit)
    result = evaluate_rollout(predictor, dataset, device, max_trajectories=args.trajectories, progress=True,
                              each=writer)
    trivial = evaluate_rollout(TrivialPredictor(predictor.normalizer), dataset, device,
                               max_trajectories=args.trajectories)
    count = min(args.trajectories or dataset.num_trajectories, dataset.num_trajectories)
    print(f"RMSE-all {result['rmse_all']:.4g} over {count} trajectories of the {args.split} split "
          f"(trivial, no motion: {trivial['rmse_all']:.4g})"
          + ("" if result["finite"] else "  (the rollout did not stay finite: it exploded)"))
    print(_per_step(result["rmse_per_step"]))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(result, trivial=trivial, split=args.split, trajectories=count,
                           checkpoint=args.checkpoint), f, indent=2)
    if writer is not None:
        print(f"{sum(p.endswith('.pvd') for p in writer.written)} rollouts written to {args.vtu} "
              "(open the .pvd files in ParaView and play them)")
    return 0 if result["finite"] else 1


def _predict(args: argparse.Namespace) -> int:
    checkpoint = args.checkpoint[0] if len(args.checkpoint) == 1 else args.checkpoint
    written = predict_designs(_config(args), checkpoint, args.runs, args.vtu, task=args.task, progress=True,
                              log=print)
    kind = ".pvd" if any(p.endswith(".pvd") for p in written) else ".vtm"      # a rollout, or one frame
    print(f"{len(args.runs)} design(s) predicted into {args.vtu} (open the {kind} files in ParaView)")
    return 0


def _report(args: argparse.Namespace) -> int:
    results = []
    for run in args.runs:
        path = os.path.join(run, "result.json")
        if not os.path.isfile(path):
            raise FileNotFoundError(f"report: {path} does not exist (train the run first)")
        try:
            with open(path) as f:
                results.append(json.load(f))
        except (OSError, ValueError) as error:
            raise ValueError(f"report: {path} is not a readable result ({error})") from None
    write_report(results, args.out, args.dataset or ", ".join(args.runs), machine_info(args.device))
    print(f"report written to {os.path.join(args.out, 'report.md')}")
    return 0


def _demo(args: argparse.Namespace) -> int:
    overrides = list(demo_overrides(args.scene)) + [f"out={args.out!r}"] + list(args.set or [])
    if args.device:
        overrides.append(f"train.device={args.device!r}")
    if args.seeds < 1:
        raise ValueError(f"demo: --seeds must be at least 1, got {args.seeds}")
    config = load_config(args.config, overrides)
    run_demo(config["out"], args.budget, config, seeds=tuple(range(args.seeds)))
    return 0


def _check(args: argparse.Namespace) -> int:
    def show(row):
        print(f"{row['case']:34s} {row['model']:13s} {row['outcome']}", flush=True)

    rows = run_suite(paper=args.paper, skip_large=args.skip_large, progress=show)
    print()
    print(format_table(rows))
    return 0 if all(r["outcome"] == "ok" for r in rows) else 1


def _add_config_flags(p: argparse.ArgumentParser, training: bool) -> None:
    r"""``--config``, ``--set`` and ``--device`` for every command that runs on a
    configuration, and the shortcuts to training keys for ``train`` only: a
    checkpoint rebuilds its own model, so they would change nothing elsewhere."""
    p.add_argument("--config", help="a TOML, YAML or JSON run configuration (see torch_unisoma.config)"
                   + ("" if training else "; by default the run's config.json beside --checkpoint"))
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a key, e.g. "
                   + ("train.epochs=5" if training else "data.root='\"other/data\"'") + " (repeatable)")
    p.add_argument("--device", help="cpu, cuda or cuda:N (train.device; default cpu)")
    if training:
        p.add_argument("--model", help="unisoma, meshgraphnet, graphsage or transolver (model.name)")
        p.add_argument("--epochs", type=int, help="train.epochs")
        p.add_argument("--budget", type=float, help="wall-clock seconds of the training loop (train.budget)")
        p.add_argument("--batch-size", dest="batch_size", type=int, help="scenes per step (train.batch_size)")
        p.add_argument("--lr", type=float, help="peak learning rate (train.lr)")
        p.add_argument("--seed", type=int, help="train.seed")
        p.add_argument("--out", help="run folder (out)")


def build_parser() -> argparse.ArgumentParser:
    r"""The command line's parser (the manual's command-line page is generated from it)."""
    parser = argparse.ArgumentParser(prog="torch_unisoma", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("smoke", help="train Unisoma briefly on random scenes and print the loss falling")
    p.add_argument("--steps", type=int, default=60, help="training steps (default 60)")
    p.add_argument("--seed", type=int, default=0, help="default 0")
    p.set_defaults(run=_smoke)
    p = sub.add_parser("info", help="versions, and whether the compiled extensions are in use")
    p.set_defaults(run=_info)
    p = sub.add_parser("train", help="train a model; --resume continues an interrupted run")
    _add_config_flags(p, training=True)
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt when it exists")
    p.set_defaults(run=_train)
    p = sub.add_parser("evaluate", help="test metrics of a checkpoint")
    _add_config_flags(p, training=False)
    p.add_argument("--checkpoint", required=True, action="append", help="a best.pt or last.pt that train wrote, "
                   "or a run folder (a train.ensemble run's: its members); given again (--checkpoint s0/best.pt "
                   "--checkpoint s1/best.pt: the seeds of one experiment) an ensemble: their mean, and their "
                   "spread as std_* in --vtu (as one checkpoint trained with train.spread_head does)")
    p.add_argument("--split", default="test", choices=["train", "eval", "test"], help="default: test")
    p.add_argument("--json", help="also write the metrics here")
    p.add_argument("--vtu", metavar="DIR", help="also write predictions, targets and errors as VTU files here "
                   "(your own runs: on their original meshes), and where the engineer's ROM applies its own in DIR/rom")
    p.add_argument("--vtu-limit", dest="vtu_limit", type=int, help="at most this many scenes in --vtu")
    p.set_defaults(run=_evaluate)
    p = sub.add_parser("rollout", help="autoregressive rollout of a checkpoint from frame 0")
    _add_config_flags(p, training=False)
    p.add_argument("--checkpoint", required=True, help="a best.pt or last.pt that train wrote")
    p.add_argument("--split", default="test", choices=["train", "eval", "test"], help="default: test")
    p.add_argument("--trajectories", type=int, help="roll out only the first this many (default: all)")
    p.add_argument("--json", help="also write the RMSE-all and the RMSE per step (and the trivial predictor's) here")
    p.add_argument("--vtu", metavar="DIR", help="also write each rollout as a time series (.pvd) of the "
                   "predicted and true fields, for ParaView (your own runs: on their original meshes)")
    p.add_argument("--vtu-limit", dest="vtu_limit", type=int,
                   help="at most this many trajectories in --vtu (default: those rolled out)")
    p.set_defaults(run=_rollout)
    p = sub.add_parser("predict", help="predict new designs (run folders without results) of your own runs' "
                       "manifest onto their meshes")
    _add_config_flags(p, training=False)
    p.add_argument("runs", nargs="+", metavar="RUN", help="run folders laid out as the manifest says; each "
                   "solid's input frame and each tool's motion are read, no results needed")
    p.add_argument("--checkpoint", required=True, action="append", help="a best.pt or last.pt that train wrote, "
                   "or a run folder (a train.ensemble run's: its members); given again, an ensemble, which writes "
                   "its spread (std_*) and prints how sure it is of each design (as one checkpoint trained with "
                   "train.spread_head does)")
    p.add_argument("--vtu", metavar="DIR", required=True, help="where the predictions go (VTU, ParaView)")
    p.add_argument("--task", choices=["longtime", "rollout"], help="default: the configuration's data.task")
    p.set_defaults(run=_predict)
    p = sub.add_parser("report", help="a report (md, json, plots) from trained run folders")
    p.add_argument("runs", nargs="+", help="run folders holding result.json")
    p.add_argument("--out", default="report", help="folder for report.md, report.json and the plots "
                   "(default: report)")
    p.add_argument("--dataset", help="what the runs were trained on, for the report's title (default: the "
                   "run folders)")
    p.add_argument("--device", default="cpu", help="the device the runs trained on, for the machine line "
                   "(default: cpu)")
    p.set_defaults(run=_report)
    p = sub.add_parser("demo", help="the main job: simulate scenes, train the three models, write the report")
    p.add_argument("--budget", type=float, default=50.0,
                   help="wall-clock seconds of training per model and seed (default 50)")
    p.add_argument("--scene", default="stamp", choices=["stamp", "press"],
                   help="stamp: 2 deformable solids, 2 dies, 5 contacts (default); press: one plate, one indenter")
    p.add_argument("--seeds", type=int, default=3, help="training seeds per model (default 3)")
    p.add_argument("--out", default="runs/demo", help="default: runs/demo")
    p.add_argument("--config", help="a configuration to start from (the demo's data settings still apply)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a key (repeatable)")
    p.add_argument("--device", help="cpu, cuda or cuda:N (default cpu)")
    p.set_defaults(run=_demo)
    p = sub.add_parser("check", help="the numerical-stability suite: stiff and extreme cases, as a table")
    p.add_argument("--paper", action="store_true", help="each model at its paper size (slower)")
    p.add_argument("--skip-large", dest="skip_large", action="store_true", help="leave out the slow tier (the 200k-point forward and the 1M-point training step)")
    p.set_defaults(run=_check)
    return parser


def _parse(argv: Optional[Sequence[str]]) -> argparse.Namespace:
    r"""The arguments; overrides listed after one ``--set`` (as ``--set a=1 b=2``) are named
    with the way to give them, not as bare unrecognised arguments."""
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    if rest:
        overrides = [r for r in rest if "=" in r and not r.startswith("-")]
        hint = f" (each override takes its own --set: {' '.join('--set ' + r for r in overrides)})" if overrides else ""
        parser.error(f"unrecognized arguments: {' '.join(rest)}{hint}")
    return args


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = _parse(argv)
    try:
        return args.run(args)
    except KeyboardInterrupt as error:
        # Trainer.train saved the step it reached and says so; elsewhere (data generation,
        # evaluation) finished files are kept and the same command picks up from them
        print(f"interrupted: {error or 'stopped; finished files are kept, run the command again to go on'}",
              file=sys.stderr)
        return 128 + getattr(error, "signum", signal.SIGINT)   # the shell's convention: 130 for Ctrl-C
    except (ValueError, OSError, ImportError) as error:
        # bad input (a config key, a data file, a field, a missing extra, a folder that cannot be
        # written) is said in one line; TORCH_UNISOMA_DEBUG=1 shows the traceback instead
        if os.environ.get("TORCH_UNISOMA_DEBUG", "") not in ("", "0"):
            raise
        print(f"error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
