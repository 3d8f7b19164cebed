r"""Learning curves of the two training recipes at equal wall-clock (issue 29).

Trains Unisoma with ``train.recipe = "paper"`` (the authors' GPU recipe) and with
``"small-data"`` on one benchmark problem, for every seed, under the same wall-clock
budget, one run at a time. Both recipes choose ``best.pt`` on the displacement's own
error and evaluate on a wall-clock schedule (a point every twelfth of the budget), so
each run draws its validation curve. Then it writes, under ``--out``:

- ``report.md`` / ``report.json`` and ``error_vs_time.png`` (mean and band over seeds,
  per recipe), ``validation_curves.png``: the package's own report of the runs;
- ``curves.json``: every run's curve and test errors, and per solid the ratio of the
  two recipes' mean test displacement error (issue 29's goal: at most 0.5).

The problems: ``press`` and ``stamp`` are the built-in simulated scenes (256 to train,
64 to validate, 32 to test, as ``make demo`` makes them); ``fe`` is a manifest of real
FE runs (``benchmarks/fe_family.py``); ``--train-runs N`` trains on the first N of its
training runs, against the same validation and test runs (a manifest ``runs_nN.toml``
written beside it). Every run's evaluation carries the engineer's reference (the ``rom``
row, fitted once per process on the same training runs), and ``curves.json`` gives, per
solid and quantity, the mean test error over seeds beside the ROM's and their ratio. A
run that has finished is kept and one that was interrupted picks up where it stopped, so
the script can be run again after a stop.

    python benchmarks/learning_curves.py --problem stamp --budget 600 --out runs/curves/stamp
    python benchmarks/learning_curves.py --problem fe --manifest data/fe_indent/runs_n160.toml \
        --out runs/curves/fe

Timings are only honest on a quiet machine: run nothing else meanwhile (each run's CPU
share is in ``report.md``).
"""
from __future__ import annotations

import argparse
import json
import os
import os.path as osp
import statistics

from torch_unisoma.config import load_config
from torch_unisoma.datasets import make_dataset
from torch_unisoma.datasets.manifest import read_manifest, run_folders, split_runs
from torch_unisoma.experiment import finished_run, machine_info, run_training
from torch_unisoma.report import write_report

RECIPES = ("paper", "small-data")
POINTS = 12                  # evaluations within a run's budget
EVAL_ITEMS = 16              # validation scenes each of them scores (simulated problems)


def problem_overrides(problem: str, manifest: str | None) -> list[str]:
    if problem == "fe":
        if not manifest:
            raise SystemExit("--problem fe needs --manifest (a manifest of FE runs, e.g. data/fe_indent/runs.toml)")
        return ["data.source=files", f"data.manifest={manifest}"]
    return ["data.source=simulated", f"data.scene={problem}", "data.task=longtime", "data.num_train=256",
            "data.num_eval=64", "data.num_test=32", f"train.eval_items={EVAL_ITEMS}"]


def subset_manifest(manifest: str, train_runs: int) -> str:
    r"""A manifest beside ``manifest`` (``runs_nN.toml``) that names the first ``train_runs``
    of its training runs and the same validation and test runs: the same split, less data."""
    read = read_manifest(manifest)
    names = [osp.basename(p) for p in run_folders(read)]
    split = split_runs(read, names)
    if train_runs > len(split["train"]):
        raise SystemExit(f"--train-runs {train_runs}: {manifest} has only {len(split['train'])} training runs")
    kept = split["train"][:train_runs]
    with open(manifest) as f:
        text = f.read()
    listed = lambda runs: "[" + ", ".join(json.dumps(r) for r in runs) + "]"  # noqa: E731
    lines = []
    for line in text.splitlines():
        key = line.split("=")[0].strip()
        if key == "folders":
            line = f"folders = {listed(sorted(kept + split['eval'] + split['test']))}"
        elif key in ("eval", "test") and "[" not in line.split("=")[0]:
            line = f"{key} = {listed(split[key])}"
        lines.append(line)
    path = osp.join(osp.dirname(osp.abspath(manifest)), f"runs_n{train_runs}.toml")
    with open(path, "w") as f:
        f.write(f"# {osp.basename(manifest)} with its first {train_runs} training runs (benchmarks/learning_curves.py)\n")
        f.write("\n".join(lines) + "\n")
    return path


def run_config(base: list[str], recipe: str, seed: int, budget: float, out: str, extra: list[str] = (),
               select_on: tuple[str, ...] = ("displacement",)) -> dict:
    return load_config(overrides=base + [
        "model.name=unisoma", f"train.recipe={recipe}", f"train.seed={seed}", f"train.budget={budget}",
        f"train.eval_interval={budget / POINTS}", f"train.select_on={json.dumps(list(select_on))}",
        "train.progress=false", f"out={os.path.join(out, recipe, f'seed{seed}')}"]
        + list(extra))


def summary(results: list[dict]) -> dict:
    """Per recipe and solid: the mean and spread over seeds of the test displacement error
    (best.pt and last.pt), and the small-data recipe's mean over the paper's."""
    out: dict = {"recipes": {}, "ratio": {}}
    for recipe in RECIPES:
        runs = [r for r in results if r["config"]["train"]["recipe"] == recipe]
        if not runs:
            continue
        solids = {}
        for solid in runs[0]["metrics"]:
            if "displacement" not in runs[0]["metrics"][solid]:
                continue
            best = [r["metrics"][solid]["displacement"] for r in runs]
            last = [r["last"]["metrics"][solid]["displacement"] for r in runs]
            solids[solid] = {"best": best, "last": last, "best_mean": statistics.fmean(best),
                             "last_mean": statistics.fmean(last),
                             "trivial": runs[0]["trivial"]["metrics"][solid]["displacement"],
                             "steps": [r["steps"] for r in runs],
                             "cpu_share": [r["clocks"].get("cpu_share") for r in runs]}
        out["recipes"][recipe] = solids
        out.setdefault("quantities", {})[recipe] = _against_rom(runs)
    if len(out["recipes"]) == 2:
        paper, small = out["recipes"]["paper"], out["recipes"]["small-data"]
        out["ratio"] = {s: {k: small[s][f"{k}_mean"] / paper[s][f"{k}_mean"] for k in ("best", "last")}
                        for s in paper if s in small}
    return out


def _against_rom(runs: list[dict]) -> dict:
    r"""Per solid and quantity: the seeds' test errors (best.pt), their mean, the ROM's
    error on the same test runs and the mean's ratio to it (``None`` where no ROM applies)."""
    rom = runs[0].get("rom", {}).get("metrics", {})
    out: dict = {}
    for solid, metrics in runs[0]["metrics"].items():
        for name in metrics:
            values = [r["metrics"][solid][name] for r in runs]
            mean = statistics.fmean(values)
            ref = rom.get(solid, {}).get(name)
            out.setdefault(solid, {})[name] = {"seeds": values, "mean": mean, "rom": ref,
                                               "ratio": mean / ref if ref else None}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", choices=["press", "stamp", "fe"], required=True)
    parser.add_argument("--manifest", help="the FE runs' manifest (--problem fe)")
    parser.add_argument("--budget", type=float, default=600.0, help="seconds of training per run (default 600)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--recipes", nargs="+", choices=RECIPES, default=list(RECIPES))
    parser.add_argument("--train-runs", type=int, default=None,
                        help="--problem fe: train on the first N training runs (same validation and test runs)")
    parser.add_argument("--select-on", nargs="+", default=["displacement"],
                        help="the quantities best.pt is chosen on (default: displacement)")
    parser.add_argument("--out", default=None, help="(default: runs/curves/PROBLEM)")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="further settings for every run, as `train --set` takes them (model width, data.cache)")
    args = parser.parse_args()
    out = args.out or os.path.join("runs", "curves", args.problem)
    manifest = args.manifest
    if args.train_runs is not None:
        if args.problem != "fe" or not manifest:
            raise SystemExit("--train-runs needs --problem fe and its --manifest")
        manifest = subset_manifest(manifest, args.train_runs)
    base = problem_overrides(args.problem, manifest)
    configure = lambda recipe, seed: run_config(base, recipe, seed, args.budget, out, args.set,  # noqa: E731
                                                tuple(args.select_on))
    first = configure(args.recipes[0], args.seeds[0])
    for split in ("train", "eval", "test"):
        make_dataset(first, split)                  # simulation or reading happens before any timing
    results = []
    for recipe in args.recipes:
        for seed in args.seeds:
            cfg = configure(recipe, seed)
            done = finished_run(cfg)
            if done is not None:
                results.append(done)
                continue
            print(f"== {recipe}, seed {seed}: {args.budget:.0f} s", flush=True)
            results.append(run_training(cfg, resume=True))
            r = results[-1]
            shown = {s: round(m["displacement"], 4) for s, m in r["metrics"].items() if "displacement" in m}
            print(f"   {r['steps']} steps, CPU share {r['clocks'].get('cpu_share')}: test displacement "
                  f"(best.pt) {shown}", flush=True)
    write_report(results, out, f"{args.problem}: recipes at {args.budget:.0f} s", machine_info("cpu"))
    figures = dict(summary(results), problem=args.problem, budget=args.budget, seeds=args.seeds,
                   runs=[{"recipe": r["config"]["train"]["recipe"], "seed": r["seed"], "steps": r["steps"],
                          "clocks": r["clocks"], "curve": r["curve"], "metrics": r["metrics"],
                          "last": r["last"]["metrics"]} for r in results])
    with open(os.path.join(out, "curves.json"), "w") as f:
        json.dump(figures, f, indent=1)
    print(json.dumps({"recipes": {k: {s: {"best": round(v["best_mean"], 4), "last": round(v["last_mean"], 4)}
                                      for s, v in solids.items()} for k, solids in figures["recipes"].items()},
                      "ratio": figures["ratio"],
                      "against_rom": {k: {s: {n: v["ratio"] and round(v["ratio"], 3) for n, v in q.items()}
                                          for s, q in solids.items()} for k, solids in figures["quantities"].items()}},
                     indent=1))


if __name__ == "__main__":
    main()
