from __future__ import annotations

from typing import Optional, Sequence

from torch import Tensor, nn

from ..utils.checks import check_tokens
from . import fast as fast_path
from .attention import TokenAttention, stacked_layer_norm

__all__ = ["ContactModule"]


class ContactModule(nn.Module):
    r"""The contact constraint between two solids, from their slice tokens
    (`Unisoma <https://arxiv.org/abs/2506.06021>`_, contact module):

    .. math::
        \mathbf{c} = \mathrm{A}\big(\mathrm{LN}_a(\mathbf{g}_a) + \mathrm{LN}_b(\mathbf{g}_b)\big)

    with :math:`\mathrm{A}` a :class:`TokenAttention` of its own.

    Args:
        channels (int): token width.
        heads (int, optional): attention heads. (default: ``8``)
        stack_contacts_from (int, optional): in :meth:`constraints`, from this many
            contact pairs their modules run as one stacked pass (:meth:`stacked`: the
            same function, fewer operators); ``False``: never. (default: ``3``, or as
            ``fast`` says)
        fast (bool or FastPath, optional): the shorthand that sets
            ``stack_contacts_from`` (:mod:`torch_unisoma.nn.fast`): ``True`` the default
            threshold, a :class:`~torch_unisoma.nn.FastPath` its ``stack_min_contacts``,
            ``False`` never. (default: ``True``)

    Shapes:
        - **input:** ``g_a``, ``g_b`` :math:`(B, M, C)`
        - **output:** :math:`(B, M, C)`
    """

    def __init__(self, channels: int, heads: int = 8, fast: fast_path.FastOption = True,
                 stack_contacts_from: Optional[int] = None) -> None:
        super().__init__()
        self.fast = fast
        if stack_contacts_from is not None:
            self.stack_contacts_from = stack_contacts_from
        self.norm_a = nn.LayerNorm(channels)
        self.norm_b = nn.LayerNorm(channels)
        self.attn = TokenAttention(channels, heads)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.norm_a.reset_parameters()
        self.norm_b.reset_parameters()
        self.attn.reset_parameters()

    @property
    def fast(self) -> Optional[fast_path.FastPath]:
        r"""The threshold of the stacked form, or ``None`` where it never stacks. Setting it sets
        ``stack_contacts_from`` from the shorthand again."""
        return self._fast if self.stack_contacts_from else None

    @fast.setter
    def fast(self, value: fast_path.FastOption) -> None:
        self._fast = fast_path.resolve(value)
        self.stack_contacts_from = self._fast.stack_min_contacts if self._fast is not None else False

    def forward(self, g_a: Tensor, g_b: Tensor) -> Tensor:
        check_tokens(self.__class__.__name__, self.norm_a.weight.dtype, self.attn.channels, g_a=g_a, g_b=g_b)
        return self.attn(self.norm_a(g_a) + self.norm_b(g_b))

    @classmethod
    def constraints(cls, contacts: Sequence["ContactModule"], solids: Sequence[Tensor],
                    pairs: Sequence[tuple[int, int]]):
        r"""The constraint of every contact pair ``(a, b)`` of ``solids`` (tokens
        :math:`(S, M, C)` each), ``contacts[k](solids[a_k], solids[b_k])``: one module
        after another, or from the modules' ``stack_contacts_from`` pairs as one stacked
        pass (a [K, S, M, C] tensor, which the allocation stacks anyway)."""
        if not contacts:
            return []
        threshold = contacts[0].stack_contacts_from
        if threshold and len(contacts) >= threshold:
            return cls.stacked(contacts, fast_path.stack(solids[a] for a, _ in pairs),
                               fast_path.stack(solids[b] for _, b in pairs))
        return [contact(solids[a], solids[b]) for contact, (a, b) in zip(contacts, pairs)]

    @staticmethod
    def stacked(contacts: Sequence["ContactModule"], g_a: Tensor, g_b: Tensor) -> Tensor:
        """``contacts[k](g_a[k], g_b[k])`` for every k in one pass (the fast form of a
        processor's contacts): [K, S, M, C] each -> [K, S, M, C]."""
        z = (stacked_layer_norm([c.norm_a for c in contacts], g_a)
             + stacked_layer_norm([c.norm_b for c in contacts], g_b))
        return TokenAttention.stacked([c.attn for c in contacts], z)

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({self.attn.channels}, heads={self.attn.heads})"
