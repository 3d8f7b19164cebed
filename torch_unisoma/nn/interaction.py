r"""Layers of the graph baselines: an MLP with LayerNorm and one interaction step."""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch_geometric.nn import MessagePassing

__all__ = ["NormedMLP", "EdgeInteraction"]


class NormedMLP(nn.Sequential):
    r"""The MLP of MeshGraphNets (`Pfaff et al., 2021
    <https://arxiv.org/abs/2010.03409>`_): ``num_hidden_layers`` ReLU layers of
    width ``hidden_channels``, a linear output, then LayerNorm (unless ``norm=False``,
    as in the decoder).

    Args:
        in_channels (int): input width.
        hidden_channels (int): width of the hidden layers.
        out_channels (int): output width.
        num_hidden_layers (int, optional): hidden layers. (default: ``2``)
        norm (bool, optional): LayerNorm on the output. (default: ``True``)

    Shapes:
        - **input:** ``[*, in_channels]``
        - **output:** ``[*, out_channels]``
    """

    def __init__(self, in_channels: int, hidden_channels: int, out_channels: int,
                 num_hidden_layers: int = 2, norm: bool = True) -> None:
        if num_hidden_layers < 1:
            raise ValueError(f"NormedMLP: num_hidden_layers must be >= 1, got {num_hidden_layers}")
        layers: list[nn.Module] = []
        width = in_channels
        for _ in range(num_hidden_layers):
            layers += [nn.Linear(width, hidden_channels), nn.ReLU()]
            width = hidden_channels
        layers.append(nn.Linear(width, out_channels))
        if norm:
            layers.append(nn.LayerNorm(out_channels))
        super().__init__(*layers)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for layer in self:
            if hasattr(layer, "reset_parameters"):
                layer.reset_parameters()


class EdgeInteraction(MessagePassing):
    r"""One edge set's half of a MeshGraphNets processor block: every edge is
    updated from itself and its two end nodes, and the updates are summed at the
    receiving nodes:

    .. math::
        \mathbf{e}'_{ij} = f([\mathbf{e}_{ij}, \mathbf{x}_j, \mathbf{x}_i]),\qquad
        \mathbf{m}_i = \sum_{j \in \mathcal{N}(i)} \mathbf{e}'_{ij}

    The residual :math:`\mathbf{e} + \mathbf{e}'` is the caller's (as in the
    original, the sum uses :math:`\mathbf{e}'`).

    Args:
        hidden_channels (int): width of node and edge latents.
        num_hidden_layers (int, optional): hidden layers of :math:`f`. (default: ``2``)

    Shapes:
        - **input:** ``x`` [N, H], ``edge_index`` [2, E], ``edge_attr`` [E, H]
        - **output:** ``m`` [N, H], ``e'`` [E, H]
    """

    def __init__(self, hidden_channels: int, num_hidden_layers: int = 2) -> None:
        super().__init__(aggr="sum")
        self.hidden_channels = hidden_channels
        self.mlp = NormedMLP(3 * hidden_channels, hidden_channels, hidden_channels, num_hidden_layers)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        super().reset_parameters()
        self.mlp.reset_parameters()

    def forward(self, x: Tensor, edge_index: Tensor, edge_attr: Tensor) -> tuple[Tensor, Tensor]:
        update = self.edge_updater(edge_index, x=x, edge_attr=edge_attr)
        return self.propagate(edge_index, edge_attr=update, size=(x.size(0), x.size(0))), update

    def edge_update(self, x_i: Tensor, x_j: Tensor, edge_attr: Tensor) -> Tensor:
        return self.mlp(torch.cat([edge_attr, x_j, x_i], dim=-1))

    def message(self, edge_attr: Tensor) -> Tensor:
        return edge_attr

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({self.hidden_channels})"
