from __future__ import annotations

from typing import Sequence

from torch import Tensor, nn

from ..utils.checks import check_tokens
from .allocation import AdaptiveAllocation
from .attention import TokenAttention
from .fast import FastOption
from .mlp import FFN

__all__ = ["DeformationModule"]


class DeformationModule(nn.Module):
    r"""Updates the tokens of one deformable solid from the loads and contact
    constraints acting on the scene (`Unisoma <https://arxiv.org/abs/2506.06021>`_,
    deformation module):

    .. math::
        \mathbf{z} &= \mathrm{LN}_f(\bar{\mathbf{f}}) + \mathrm{LN}_c(\bar{\mathbf{c}}) + \mathrm{LN}_d(\mathbf{d})

        \mathbf{t} &= \mathrm{A}(\mathbf{z}),\qquad
        \mathbf{d} \leftarrow \mathbf{t} + \mathrm{FFN}(\mathrm{LN}(\mathbf{t}))

    where :math:`\bar{\mathbf{f}}` and :math:`\bar{\mathbf{c}}` are the
    :class:`AdaptiveAllocation` of all loads and of all contact constraints.
    What a scene does not need is left out: no allocation for a single load or
    contact (it is used as is), and no load or contact term at all when there
    are none (the term is dropped, not zero-padded).

    Args:
        channels (int): token width.
        heads (int, optional): attention heads. (default: ``8``)
        mlp_ratio (int, optional): FFN hidden width over ``channels``. (default: ``4``)
        num_loads (int, optional): loads in the scene. (default: ``1``)
        num_contacts (int, optional): contact pairs in the scene. (default: ``1``)
        fast (bool or FastPath, optional): the FFNs' fast form
            (:mod:`torch_unisoma.nn.fast`). (default: ``True``)

    Shapes:
        - **input:** ``loads`` and ``contacts`` lists of :math:`(S, M, C)` (``contacts`` also
          one :math:`(K, S, M, C)` tensor), ``d`` :math:`(S, M, C)`
        - **output:** :math:`(S, M, C)`
    """

    def __init__(self, channels: int, heads: int = 8, mlp_ratio: int = 4, num_loads: int = 1, num_contacts: int = 1,
                 fast: FastOption = True) -> None:
        super().__init__()
        self.channels = channels
        self.num_loads = num_loads
        self.num_contacts = num_contacts
        if num_loads > 1:
            self.load_allocation = AdaptiveAllocation(channels, mlp_ratio, refine=False)
        if num_contacts > 1:
            self.contact_allocation = AdaptiveAllocation(channels, mlp_ratio, refine=True, fast=fast)
        if num_loads > 0:
            self.norm_load = nn.LayerNorm(channels)
        if num_contacts > 0:
            self.norm_contact = nn.LayerNorm(channels)
        self.norm_solid = nn.LayerNorm(channels)
        self.attn = TokenAttention(channels, heads)
        self.norm_ffn = nn.LayerNorm(channels)
        self.ffn = FFN(channels, channels * mlp_ratio, channels, fast=fast)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for module in self.children():
            module.reset_parameters()

    def forward(self, loads: Sequence[Tensor], contacts: Sequence[Tensor], d: Tensor) -> Tensor:
        check_tokens(self.__class__.__name__, self.norm_solid.weight.dtype, self.channels, d=d,
                     loads=loads[:self.num_loads], contacts=contacts[:self.num_contacts])
        z = self.norm_solid(d)
        if self.num_loads:
            load = self.load_allocation(loads) if self.num_loads > 1 else loads[0]
            z = z + self.norm_load(load)
        if self.num_contacts:
            contact = self.contact_allocation(contacts) if self.num_contacts > 1 else contacts[0]
            z = z + self.norm_contact(contact)
        t = self.attn(z)
        return t + self.ffn(self.norm_ffn(t))

    def __repr__(self) -> str:
        return (
            f"{self.__class__.__name__}({self.channels}, heads={self.attn.heads}, "
            f"num_loads={self.num_loads}, num_contacts={self.num_contacts})"
        )
