from __future__ import annotations

from typing import Sequence

from torch import Tensor, nn

from ..utils.checks import check_tokens
from . import fast as fast_path
from .contact import ContactModule
from .deformation import DeformationModule
from .precision import autocast_off, float32

__all__ = ["UnisomaProcessor"]


class UnisomaProcessor(nn.Module):
    r"""One Unisoma processor: every contact pair's :class:`ContactModule` on the
    current solid tokens, then every deformable's :class:`DeformationModule`
    on all loads and all contact constraints. All deformables are updated from
    the same (pre-update) tokens, as in the authors' model.
    Under autocast it runs in float32 with autocast off.

    Args:
        channels (int): token width.
        num_deformable (int): deformable solids.
        contact_pairs (list[tuple[int, int]]): for each contact, the indices of its two
            solids in ``deformable + rigid`` as passed to :meth:`forward`.
        num_loads (int): loads in the scene.
        heads (int, optional): attention heads. (default: ``8``)
        mlp_ratio (int, optional): FFN hidden width over ``channels``. (default: ``4``)
        fast (bool or FastPath, optional): the shorthand passed to its contact modules
            (whether they run as one stacked pass: :meth:`ContactModule.constraints`) and
            to its FFNs (:mod:`torch_unisoma.nn.fast`). (default: ``True``)

    Shapes:
        - **input:** ``deformable``, ``rigid`` (the rigid solids in contact) and ``loads``
          lists of :math:`(S, M, C)`
        - **output:** list of :math:`(S, M, C)`, one per deformable
    """

    def __init__(
        self,
        channels: int,
        num_deformable: int,
        contact_pairs: Sequence[tuple[int, int]],
        num_loads: int,
        heads: int = 8,
        mlp_ratio: int = 4,
        fast: fast_path.FastOption = True,
    ) -> None:
        super().__init__()
        self.fast = fast_path.resolve(fast)
        self.contact_pairs = [tuple(p) for p in contact_pairs]
        self.contacts = nn.ModuleList([ContactModule(channels, heads, fast=fast) for _ in self.contact_pairs])
        self.deformations = nn.ModuleList(
            [
                DeformationModule(channels, heads, mlp_ratio, num_loads=num_loads,
                                  num_contacts=len(self.contact_pairs), fast=fast)
                for _ in range(num_deformable)
            ]
        )

    def reset_parameters(self) -> None:
        for module in list(self.contacts) + list(self.deformations):
            module.reset_parameters()

    def forward(self, deformable: Sequence[Tensor], rigid: Sequence[Tensor], loads: Sequence[Tensor]) -> list[Tensor]:
        # a few tokens: under autocast this runs in float32 (see torch_unisoma.nn.precision)
        deformable, rigid, loads = ([float32(t) for t in ts] for ts in (deformable, rigid, loads))
        if deformable:
            dtype = self.deformations[0].norm_solid.weight.dtype
            check_tokens(self.__class__.__name__, dtype, deformable[0].size(-1), deformable=deformable,
                         rigid=rigid, loads=loads)
        with autocast_off(deformable[0].device.type):
            constraints = ContactModule.constraints(self.contacts, deformable + rigid, self.contact_pairs)
            return [deform(loads, constraints, d) for deform, d in zip(self.deformations, deformable)]

    def __repr__(self) -> str:
        return (
            f"{self.__class__.__name__}(contacts={self.contact_pairs}, "
            f"num_deformable={len(self.deformations)}, fast={self.fast is not None})"
        )
