r"""An exponential moving average of the weights, for evaluation and the checkpoints.

With a few hundred scenes and a high learning rate, the weights after any one step
carry that step's noise: the validation error, and the stress error most, swings
from one evaluation to the next by more than the gaps between settings. The average

.. math::
    \bar\theta_t = d_t\,\bar\theta_{t-1} + (1 - d_t)\,\theta_t, \qquad
    d_t = \min\Big(d, \frac{1 + t}{10 + t}\Big)

follows the weights :math:`\theta_t` with a memory of about :math:`1 / (1 - d)` steps
(shorter in the first steps, which would otherwise keep the initial weights for
long). It is what a run evaluates and what ``best.pt`` and ``last.pt`` hold; the
optimizer's own weights go into ``last.pt`` beside it, so that a resumed run
continues exactly.
"""
from __future__ import annotations

import contextlib
from typing import Iterator

import torch
from torch import nn

__all__ = ["WeightAverage"]


class WeightAverage:
    r"""The moving average of ``module``'s floating parameters (buffers are copied as
    they are: the normaliser's statistics are fitted once, not trained).

    Args:
        module (torch.nn.Module): the trained module.
        decay (float): :math:`d` above, in ``(0, 1)``.
    """

    def __init__(self, module: nn.Module, decay: float) -> None:
        if not 0 < decay < 1:
            raise ValueError(f"WeightAverage: decay must be in (0, 1), got {decay!r}")
        self.decay = float(decay)
        self.steps = 0
        self.names = [n for n, p in module.named_parameters() if p.is_floating_point()]
        self.shadow = {n: p.detach().clone() for n, p in module.named_parameters() if n in self.names}

    @torch.no_grad()
    def update(self, module: nn.Module) -> None:
        r"""One step of the average, after an optimizer step."""
        self.steps += 1
        d = min(self.decay, (1 + self.steps) / (10 + self.steps))
        params = dict(module.named_parameters())
        averages = [self.shadow[n] for n in self.names]
        torch._foreach_lerp_(averages, [params[n].detach() for n in self.names], 1.0 - d)

    @contextlib.contextmanager
    def applied(self, module: nn.Module) -> Iterator[nn.Module]:
        r"""``module`` with the averaged weights in place of its own, put back on exit."""
        params = dict(module.named_parameters())
        own = {n: params[n].detach().clone() for n in self.names}
        with torch.no_grad():
            for n in self.names:
                params[n].copy_(self.shadow[n])
        try:
            yield module
        finally:
            with torch.no_grad():
                for n in self.names:
                    params[n].copy_(own[n])

    def state_dict(self) -> dict:
        return {"decay": self.decay, "steps": self.steps, "shadow": {n: t.clone() for n, t in self.shadow.items()}}

    def load_state_dict(self, state: dict) -> None:
        missing = sorted(set(self.names) - set(state["shadow"]))
        if missing:
            raise ValueError(f"WeightAverage: the saved average lacks {missing}")
        self.steps = int(state["steps"])
        for n in self.names:
            self.shadow[n].copy_(state["shadow"][n])

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}(decay={self.decay}, steps={self.steps}, tensors={len(self.names)})"
