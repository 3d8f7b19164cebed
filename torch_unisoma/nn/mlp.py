from __future__ import annotations

from torch import Tensor, nn
import torch.nn.functional as F

from . import fast as fast_path
from .init import reset_linear

__all__ = ["FFN"]


class FFN(nn.Module):
    r"""Two linear maps with an exact GELU between them:

    .. math::
        \mathrm{FFN}(\mathbf{x}) = \mathbf{W}_2\,\mathrm{GELU}(\mathbf{W}_1 \mathbf{x} + \mathbf{b}_1) + \mathbf{b}_2

    Args:
        in_channels (int): input width.
        hidden_channels (int): hidden width.
        out_channels (int): output width.
        fast (bool or FastPath, optional): in training, recompute the GELU in the
            backward pass over blocks of rows instead of storing it (lower peak memory),
            and pad rows under CPU autocast (:mod:`torch_unisoma.nn.fast`); the function
            and its gradients are the same. (default: ``True``)

    Shapes:
        - **input:** :math:`(*, C_{in})`
        - **output:** :math:`(*, C_{out})`
    """

    def __init__(self, in_channels: int, hidden_channels: int, out_channels: int,
                 fast: fast_path.FastOption = True) -> None:
        super().__init__()
        self.fast = fast_path.resolve(fast)
        self.lin1 = nn.Linear(in_channels, hidden_channels)
        self.lin2 = nn.Linear(hidden_channels, out_channels)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        reset_linear(self.lin1)
        reset_linear(self.lin2)

    def forward(self, x: Tensor) -> Tensor:
        if self.fast is not None:
            return fast_path.ffn(self, x, self.fast)
        return self.lin2(F.gelu(self.lin1(x)))

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}({self.lin1.in_features}, {self.lin1.out_features}, "
                f"{self.lin2.out_features}, fast={self.fast is not None})")
