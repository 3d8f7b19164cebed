r"""PyG-style checks that every public layer of :mod:`torch_unisoma.nn` passes: each
checks a property (shape, a re-initialised parameter, a gradient everywhere, a batch
that gives each instance what it gets alone, torch.compile agreeing with eager)."""
from __future__ import annotations

from typing import Callable, Sequence

import torch
from torch import nn


def outputs(result) -> list[torch.Tensor]:
    return list(result) if isinstance(result, (tuple, list)) else [result]


def check_reset_parameters(layer: nn.Module) -> None:
    """Every parameter is set again by ``reset_parameters`` (none keeps a stray value)."""
    with torch.no_grad():
        for p in layer.parameters():
            p.fill_(7.0)
    layer.reset_parameters()
    stale = [name for name, p in layer.named_parameters() if bool((p == 7.0).all())]
    assert not stale, f"{type(layer).__name__}.reset_parameters leaves {stale}"


def check_gradients(layer: nn.Module, args: Sequence, kwargs: dict | None = None) -> None:
    """A loss of the output reaches every parameter with a finite, non-zero gradient."""
    layer.zero_grad()
    loss = sum((o.float() ** 2).sum() for o in outputs(layer(*args, **(kwargs or {}))))
    loss.backward()
    missing = [name for name, p in layer.named_parameters()
               if p.grad is None or not torch.isfinite(p.grad).all() or not p.grad.abs().sum() > 0]
    assert not missing, f"{type(layer).__name__}: no gradient reaches {missing}"


def check_batch_matches_alone(run: Callable[[list[int]], list[torch.Tensor]], run_alone: Callable[[int], list[torch.Tensor]],
                              num_instances: int, split: Callable[[list[torch.Tensor], int], list[torch.Tensor]]) -> None:
    """``run`` on all instances together equals ``run_alone`` on each one."""
    together = run(list(range(num_instances)))
    for s in range(num_instances):
        for a, b in zip(split(together, s), run_alone(s)):
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)


def check_compile(layer: nn.Module, args: Sequence, kwargs: dict | None = None) -> None:
    """The layer runs under ``torch.compile`` (forward and backward) and agrees with eager.
    ``aot_eager`` traces forward and backward graphs without generating kernels, so the
    check is cheap on a CPU box."""
    kwargs = kwargs or {}
    eager = outputs(layer(*args, **kwargs))
    compiled = outputs(torch.compile(layer, backend="aot_eager")(*args, **kwargs))
    for a, b in zip(compiled, eager):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)
    sum(o.float().sum() for o in compiled).backward()
