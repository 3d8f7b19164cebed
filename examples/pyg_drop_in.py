r"""Unisoma's slice attention as a drop-in layer of your own PyG model.

A small PyG model on `Data` graphs (point clouds with kNN edges) learns a per-node
quantity that depends on the whole graph: each point's distance from its graph's
centroid. The same model is trained twice: with a `GCNConv` (local message passing), and
with `torch_unisoma.nn.SliceAttention` in its place, which slices every graph into
tokens that attend to each other, so each point sees its whole graph.

    python examples/pyg_drop_in.py             # 200 steps per model
    python examples/pyg_drop_in.py --steps 20  # a quick check
"""
import argparse

import torch
from torch import nn
from torch_geometric.data import Batch, Data
from torch_geometric.nn import GCNConv

from torch_unisoma.nn import SliceAttention
from torch_unisoma.ops import knn_graph   # torch_cluster.knn_graph, or a pure-torch fallback


def make_graph(generator: torch.Generator) -> Data:
    n = int(torch.randint(60, 120, (1,), generator=generator))
    pos = torch.randn(n, 3, generator=generator) * torch.rand(1, 3, generator=generator) * 2
    edge_index = knn_graph(pos, k=6)
    edge_attr = (pos[edge_index[0]] - pos[edge_index[1]]).norm(dim=-1, keepdim=True)
    y = (pos - pos.mean(0)).norm(dim=-1, keepdim=True)     # needs the whole graph
    return Data(x=pos, edge_index=edge_index, edge_attr=edge_attr, y=y)


class PointModel(nn.Module):
    """Your model: encoder, one graph layer, decoder. ``layer`` is the part you swap."""

    def __init__(self, layer: str, hidden: int = 64) -> None:
        super().__init__()
        self.layer_name = layer
        self.encoder = nn.Sequential(nn.Linear(3, hidden), nn.GELU())
        if layer == "gcn":
            self.layer = GCNConv(hidden, hidden)
        else:   # the drop-in: same widths, and the graph's batch vector as the index
            self.layer = SliceAttention(hidden, hidden, hidden_channels=hidden, num_slices=16, heads=4,
                                        use_edges=True)
        self.decoder = nn.Linear(hidden, 1)

    def forward(self, data: Data) -> torch.Tensor:
        h = self.encoder(data.x)
        if self.layer_name == "gcn":
            h = self.layer(h, data.edge_index).relu()
        else:
            h = self.layer(h, data.batch, data.edge_index, data.edge_attr)
        return self.decoder(h)


def train(layer: str, train_set: list, test_set: Batch, steps: int) -> float:
    torch.manual_seed(0)
    model = PointModel(layer)
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-3)
    for step in range(steps):
        batch = Batch.from_data_list([train_set[(step * 8 + i) % len(train_set)] for i in range(8)])
        loss = nn.functional.mse_loss(model(batch), batch.y)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        error = (model(test_set) - test_set.y).norm() / test_set.y.norm()
    return float(error)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    g = torch.Generator().manual_seed(0)
    train_set = [make_graph(g) for _ in range(64)]
    test_set = Batch.from_data_list([make_graph(g) for _ in range(16)])
    for layer in ("gcn", "slice_attention"):
        print(f"{layer:16s} test relative L2 error after {args.steps} steps: {train(layer, train_set, test_set, args.steps):.4f}")


if __name__ == "__main__":
    main()
