from __future__ import annotations

from typing import Optional, Sequence

from torch import Tensor, nn

from .contact import ContactModule
from .deformation import DeformationModule
from .precision import autocast_off, float32
from .stacked import stack

__all__ = ["UnisomaProcessor"]

# From this many contact pairs, a processor's contact modules run as one stacked pass.
# Forward + backward of the contact modules alone on the CPU box, one by one against
# stacked: 2 contacts 1.64 / 1.43 ms, 5 contacts 4.03 / 3.05 ms, 18 contacts 15.75 / 10.78
# ms; of the whole token stage: unilateral (18) 49.6 / 42.9 ms, bilateral (5) and
# extruding (6) within the noise. With 2 contacts, stacking dispatched more operators
# than it saved.
STACK_MIN_CONTACTS = 3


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
            if len(self.contacts) >= STACK_MIN_CONTACTS:   # [K, B, M, C]: the allocation stacks them anyway
                constraints = ContactModule.stacked(self.contacts, stack(solids[a] for a, _ in self.contact_pairs),
                                                    stack(solids[b] for _, b in self.contact_pairs))
            else:
                constraints = [contact(solids[a], solids[b]) for contact, (a, b) in zip(self.contacts, self.contact_pairs)]
            return [deform(loads, constraints, d) for deform, d in zip(self.deformations, deformable)]

    def __repr__(self) -> str:
        return (
            f"{self.__class__.__name__}(contacts={self.contact_pairs}, "
            f"num_deformable={len(self.deformations)})"
        )
