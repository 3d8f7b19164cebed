r"""Command line: ``python -m torch_unisoma <command>`` (also ``torch-unisoma``).

Thin on purpose: it parses arguments and calls the library.
"""
from __future__ import annotations

import argparse
import platform
import sys
from typing import Optional, Sequence

__all__ = ["main"]


def _info(_: argparse.Namespace) -> int:
    import torch
    import torch_geometric

    from . import __version__, ops

    print(f"torch_unisoma {__version__}")
    print(f"python {platform.python_version()}, torch {torch.__version__}, torch_geometric {torch_geometric.__version__}")
    print(f"torch_scatter: {'yes' if ops.HAS_TORCH_SCATTER else 'no (pure-torch fallback)'}")
    print(f"torch_cluster: {'yes' if ops.HAS_TORCH_CLUSTER else 'no (pure-torch fallback)'}")
    print(f"cuda: {torch.cuda.get_device_name(0) if torch.cuda.is_available() else 'not available'}")
    return 0


def _smoke(args: argparse.Namespace) -> int:
    from .smoke import loss_fell, smoke_run

    return 0 if loss_fell(smoke_run(steps=args.steps, seed=args.seed)) else 1


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="torch_unisoma", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("smoke", help="train Unisoma briefly on random scenes and print the loss falling")
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(run=_smoke)
    p = sub.add_parser("info", help="versions, and whether the compiled extensions are in use")
    p.set_defaults(run=_info)
    args = parser.parse_args(argv)
    return args.run(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
