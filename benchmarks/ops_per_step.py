r"""Operators dispatched per training step, ours beside the authors' code.

On a GPU, a step of these scene sizes is bound by kernel launches rather than by
arithmetic (an H100 does a bilateral step's 15 GFLOP in well under a millisecond,
while a launch costs microseconds), so the count of non-view ATen operators of the
forward and backward passes predicts how far eager mode can get ahead of the authors'
code there. Views and allocations are not counted: they launch no kernel.

    python benchmarks/ops_per_step.py --reference PATH           # all scenes
    python benchmarks/ops_per_step.py --scenes unilateral --reference PATH
"""
from __future__ import annotations

import argparse
import dataclasses
import json

import torch
from torch.utils._python_dispatch import TorchDispatchMode

import speed
from torch_unisoma.nn import FFN

# operators that only re-view or allocate memory: no kernel on a GPU
NO_KERNEL = {"view", "_unsafe_view", "t", "transpose", "permute", "unsqueeze", "squeeze", "expand", "as_strided",
             "slice", "select", "split", "split_with_sizes", "unbind", "alias", "detach", "reshape", "narrow",
             "chunk", "empty", "empty_like", "empty_strided", "new_empty", "new_empty_strided", "lift_fresh"}


class OperatorCount(TorchDispatchMode):
    def __init__(self) -> None:
        super().__init__()
        self.count = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func.__name__.split(".")[0] not in NO_KERNEL:
            self.count += 1
        return func(*args, **(kwargs or {}))


def accelerator_blocks(model) -> None:
    """Every FFN's CPU row blocks at their GPU size (a FastPath field)."""
    for module in model.modules():
        if isinstance(module, FFN) and module.fast is not None:
            module.fast = dataclasses.replace(module.fast, ffn_block_elements=module.fast.ffn_block_elements_accelerator)


def count(impl: str, scene: str, reference: str | None, gpu_blocks: bool = False) -> dict:
    """Operators of the forward (with the loss) and of the backward pass, after one warm-up step
    (the optimizer step is left out: ours uses fused Adam, the authors' scripts plain Adam)."""
    model, loss_fn, _, step = speed.training_step(impl, scene, "fp32", "cpu", reference)
    if gpu_blocks and impl == "ours":
        accelerator_blocks(model)
    step()
    model.zero_grad(set_to_none=True)  # as in a step: gradients are assigned, not added to
    with OperatorCount() as forward:
        loss = loss_fn()
    with OperatorCount() as backward:
        loss.backward()
    return dict(impl=impl, scene=scene, forward=forward.count, backward=backward.count,
                total=forward.count + backward.count)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=list(speed.SCENES), choices=list(speed.SCENES))
    parser.add_argument("--reference", help="path of a local clone of the authors' Unisoma repository")
    parser.add_argument("--accelerator-blocks", action="store_true",
                        help="our FFN blocks at their GPU size (the count a GPU would see)")
    parser.add_argument("--json", help="write the counts here")
    args = parser.parse_args()
    rows = []
    for scene in args.scenes:
        for impl in ["ours"] + (["reference"] if args.reference else []):
            rows.append(count(impl, scene, args.reference, args.accelerator_blocks))
            r = rows[-1]
            print(f"{scene:10s} {impl:9s} forward {r['forward']:5d}  backward {r['backward']:5d}  total {r['total']:5d}",
                  flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(torch=torch.__version__, accelerator_blocks=args.accelerator_blocks, rows=rows), f, indent=2)


if __name__ == "__main__":
    main()
