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
FE runs (``benchmarks/fe_family.py``). A run that has finished is kept and one that was
interrupted picks up where it stopped, so the script can be run again after a stop.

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
import statistics

from torch_unisoma.config import load_config
from torch_unisoma.datasets import make_dataset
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


def run_config(base: list[str], recipe: str, seed: int, budget: float, out: str, extra: list[str] = ()) -> dict:
    return load_config(overrides=base + list(extra) + [
        "model.name=unisoma", f"train.recipe={recipe}", f"train.seed={seed}", f"train.budget={budget}",
        f"train.eval_interval={budget / POINTS}", 'train.select_on=["displacement"]', "train.epochs=1000000",
        "train.progress=false", f"out={os.path.join(out, recipe, f'seed{seed}')}"])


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
    if len(out["recipes"]) == 2:
        paper, small = out["recipes"]["paper"], out["recipes"]["small-data"]
        out["ratio"] = {s: {k: small[s][f"{k}_mean"] / paper[s][f"{k}_mean"] for k in ("best", "last")}
                        for s in paper if s in small}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", choices=["press", "stamp", "fe"], required=True)
    parser.add_argument("--manifest", help="the FE runs' manifest (--problem fe)")
    parser.add_argument("--budget", type=float, default=600.0, help="seconds of training per run (default 600)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--recipes", nargs="+", choices=RECIPES, default=list(RECIPES))
    parser.add_argument("--out", default=None, help="(default: runs/curves/PROBLEM)")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="further settings for every run, as `train --set` takes them (model width, data.cache)")
    args = parser.parse_args()
    out = args.out or os.path.join("runs", "curves", args.problem)
    base = problem_overrides(args.problem, args.manifest)
    first = run_config(base, args.recipes[0], args.seeds[0], args.budget, out, args.set)
    for split in ("train", "eval", "test"):
        make_dataset(first, split)                  # simulation or reading happens before any timing
    results = []
    for recipe in args.recipes:
        for seed in args.seeds:
            cfg = run_config(base, recipe, seed, args.budget, out, args.set)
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
                      "ratio": figures["ratio"]}, indent=1))


if __name__ == "__main__":
    main()
