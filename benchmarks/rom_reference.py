r"""Where the engineer's reduced-order model applies, and how good it is there.

Fits the package's ``rom`` row (:func:`torch_unisoma.training.fit_rom`: POD + GP per
solid and quantity, modes and kernel chosen on the validation runs) on a problem's
training split and scores it on its test split, as every evaluation does. Where the runs
do not share a mesh it also reports what mapping them onto a reference mesh in the
solid's bounding-box coordinates loses (the round trip on the validation runs), which
decides whether the ROM is used (at most 5 %) or refused.

The problems: ``press`` and ``stamp`` are the built-in simulated scenes at the sizes
``make demo`` and ``learning_curves.py`` use (256 to train, 64 to validate, 32 to test, the
materials as inputs); ``fe`` is a manifest of FE runs (``benchmarks/fe_family.py``).

    python benchmarks/rom_reference.py --problem press stamp
    python benchmarks/rom_reference.py --problem fe --manifest data/fe_indent/runs.toml

Timings are only honest on a quiet machine.
"""
from __future__ import annotations

import argparse
import json
import os.path as osp
import sys
import time

from torch_unisoma.config import load_config
from torch_unisoma.datasets import make_dataset
from torch_unisoma.training import NotApplicable, fit_rom, score_rom

sys.path.insert(0, osp.dirname(osp.abspath(__file__)))     # the problems as learning_curves.py sets them up
from learning_curves import problem_overrides  # noqa: E402


def measure(problem: str, manifest: str | None) -> dict:
    config = load_config(overrides=problem_overrides(problem, manifest) + ["train.progress=false"])
    train, validation, test = (make_dataset(config, split, progress=False) for split in ("train", "eval", "test"))
    counts = {"train": len(train), "eval": len(validation), "test": len(test)}
    start = time.perf_counter()
    try:
        rom = fit_rom(train, validation, log=print)
    except NotApplicable as why:
        return {"problem": problem, "runs": counts, "applies": False, "note": str(why), "floor": why.floor,
                "seconds": time.perf_counter() - start}
    return {"problem": problem, "runs": counts, "applies": True, **score_rom(rom, test)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", nargs="+", choices=["press", "stamp", "fe"], required=True)
    parser.add_argument("--manifest", help="the FE runs' manifest (--problem fe)")
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()
    figures = [measure(problem, args.manifest) for problem in args.problem]
    for f in figures:
        print(json.dumps({k: f.get(k) for k in ("problem", "applies", "note", "floor", "metrics")}, indent=1))
    if args.json:
        with open(args.json, "w") as out:
            json.dump(figures, out, indent=1)


if __name__ == "__main__":
    main()
