from __future__ import annotations

from typing import Optional, Sequence

from torch import Tensor, nn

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
        contact_pairs (list[tuple[int, int]]): solid indices (deformables first,
            then rigids) of each contact.
        num_loads (int): loads in the scene.
        heads (int, optional): attention heads. (default: ``8``)
        mlp_ratio (int, optional): FFN hidden width over ``channels``. (default: ``4``)

    Shapes:
        - **input:** ``deformable`` list of :math:`(B, M, C)`; ``rigid`` list of
          :math:`(B, M, C)` or ``None`` for a rigid in no contact; ``loads`` list of :math:`(B, M, C)`
        - **output:** list of :math:`(B, M, C)`, one per deformable
    """

    def __init__(
        self,
        channels: int,
        num_deformable: int,
        contact_pairs: Sequence[tuple[int, int]],
        num_loads: int,
        heads: int = 8,
        mlp_ratio: int = 4,
    ) -> None:
        super().__init__()
        self.contact_pairs = [tuple(p) for p in contact_pairs]
        self.contacts = nn.ModuleList([ContactModule(channels, heads) for _ in self.contact_pairs])
        self.deformations = nn.ModuleList(
            [
                DeformationModule(channels, heads, mlp_ratio, num_loads=num_loads, num_contacts=len(self.contact_pairs))
                for _ in range(num_deformable)
            ]
        )

    def reset_parameters(self) -> None:
        for module in list(self.contacts) + list(self.deformations):
            module.reset_parameters()

    def forward(self, deformable: list[Tensor], rigid: Sequence[Optional[Tensor]], loads: Sequence[Tensor]) -> list[Tensor]:
        # a few tokens: under autocast this runs in float32 (see torch_unisoma.nn.precision)
        deformable, rigid, loads = ([float32(t) for t in ts] for ts in (deformable, rigid, loads))
        with autocast_off(deformable[0].device.type):
            solids = deformable + rigid
            constraints = [contact(solids[a], solids[b]) for contact, (a, b) in zip(self.contacts, self.contact_pairs)]
            return [deform(loads, constraints, d) for deform, d in zip(self.deformations, deformable)]

    def __repr__(self) -> str:
        return (
            f"{self.__class__.__name__}(contacts={self.contact_pairs}, "
            f"num_deformable={len(self.deformations)})"
        )
