r"""`SliceAttention` dropped into two of PyG's own example pipelines, beside the conv it
replaces: does it train at the pipeline's depth and learning rate?

- **GIN** (PyG's `examples/gin.py`): five `GINConv(MLP([in, 32, 32]))`, `relu`, add
  pooling, `MLP([32, 32, 2], dropout=0.5)`, Adam at the example's lr 1e-2 (and 3e-3),
  batch 32. Graphs of 20-60 points with 8 random features and kNN edges; the label is
  the sign of the graph's mean of x0 * x1 (a per-point product, then the whole graph).
- **DGCNN** (PyG's `examples/dgcnn_classification.py`): two `EdgeConv` layers on a kNN
  graph of the current features (k = 20; rebuilt every layer, as `DynamicEdgeConv`
  does), a 1024-wide linear, max pooling, `MLP([1024, 512, 256, 3], dropout=0.5)`,
  Adam at lr 1e-3, batch 16. Point clouds of 256 points on a sphere, a cube or a
  cylinder, scaled and turned at random; the label is the shape.

In each, the convs are replaced by `SliceAttention` of the same widths (its defaults,
and the authors' form: `init="authors", norm=None, residual=False`), and by
`SliceAttention` with the replaced conv as its local branch (`conv=`, on the pipeline's
own graphs, `norm=None`: "local"; beside the layer's default BatchNorm: "local_norm").
Reported: the mean training loss over the last 10 steps, per seed (model initialisation),
and the ratio to the conv's.

    python benchmarks/pyg_pipelines.py                  # both pipelines, 3 seeds, 100 steps
    python benchmarks/pyg_pipelines.py --pipelines gin --steps 200
    python benchmarks/pyg_pipelines.py --pipelines dgcnn --variants local
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import time

import torch
import torch.nn.functional as F
from torch import nn
from torch_geometric.data import Batch, Data
from torch_geometric.nn import MLP, EdgeConv, GINConv, global_add_pool, global_max_pool

from torch_unisoma.nn import SliceAttention
from torch_unisoma.ops import knn_graph

AUTHORS = dict(init="authors", norm=None, residual=False)


# --- GIN ----------------------------------------------------------------------------------
def gin_graphs(num_graphs: int, g: torch.Generator) -> list[Data]:
    graphs = []
    for _ in range(num_graphs):
        n = int(torch.randint(20, 61, (1,), generator=g))
        x = torch.randn(n, 8, generator=g)
        y = int((x[:, 0] * x[:, 1]).mean() > 0)
        graphs.append(Data(x=x, edge_index=knn_graph(torch.randn(n, 3, generator=g), 4), y=torch.tensor([y])))
    return graphs


class GIN(nn.Module):
    def __init__(self, conv: str, hidden: int = 32, layers: int = 5, **options) -> None:
        super().__init__()
        self.conv = conv
        widths = [(8 if i == 0 else hidden, hidden) for i in range(layers)]
        gin = lambda a, b: GINConv(MLP([a, b, b]))
        self.convs = nn.ModuleList(
            gin(a, b) if conv == "conv" else
            SliceAttention(a, b, hidden_channels=hidden, num_slices=8, heads=4,
                           conv=gin(a, b) if conv == "local" else None, **options)
            for a, b in widths)
        self.head = MLP([hidden, hidden, 2], norm=None, dropout=0.5)

    def forward(self, data: Batch) -> torch.Tensor:
        x = data.x
        for conv in self.convs:
            if self.conv == "conv":
                x = conv(x, data.edge_index)
            else:
                edges = (data.edge_index,) if self.conv == "local" else ()
                x = conv(x, data.batch, *edges, dim_size=data.num_graphs)
            x = x.relu()
        return self.head(global_add_pool(x, data.batch))


# --- DGCNN --------------------------------------------------------------------------------
def shape_cloud(label: int, g: torch.Generator, n: int = 256) -> torch.Tensor:
    u = torch.rand(n, 3, generator=g) * 2 - 1
    if label == 0:                                       # sphere
        p = u / u.norm(dim=1, keepdim=True)
    elif label == 1:                                     # cube surface
        axis = torch.randint(0, 3, (n,), generator=g)
        p = u.clone()
        p[torch.arange(n), axis] = torch.sign(u[torch.arange(n), axis])
    else:                                                # cylinder surface
        angle = u[:, 0] * math.pi
        p = torch.stack([angle.cos(), angle.sin(), u[:, 2]], dim=1)
    q, _ = torch.linalg.qr(torch.randn(3, 3, generator=g))
    return (p * (0.5 + torch.rand(3, generator=g))) @ q.t()


def dgcnn_clouds(num: int, g: torch.Generator) -> list[Data]:
    labels = torch.randint(0, 3, (num,), generator=g).tolist()
    return [Data(pos=shape_cloud(y, g), y=torch.tensor([y])) for y in labels]


class DGCNN(nn.Module):
    def __init__(self, conv: str, k: int = 20, **options) -> None:
        super().__init__()
        self.conv, self.k = conv, k
        edge_conv1 = EdgeConv(MLP([2 * 3, 64, 64, 64]), aggr="max") if conv != "slice_attention" else None
        edge_conv2 = EdgeConv(MLP([2 * 64, 128]), aggr="max") if conv != "slice_attention" else None
        if conv == "conv":
            self.conv1, self.conv2 = edge_conv1, edge_conv2
        else:
            self.conv1 = SliceAttention(3, 64, hidden_channels=64, num_slices=16, heads=4, conv=edge_conv1, **options)
            self.conv2 = SliceAttention(64, 128, hidden_channels=64, num_slices=16, heads=4, conv=edge_conv2, **options)
        self.lin1 = nn.Linear(128 + 64, 1024)
        self.mlp = MLP([1024, 512, 256, 3], dropout=0.5, norm=None)

    def forward(self, data: Batch) -> torch.Tensor:
        pos, batch = data.pos, data.batch
        if self.conv == "conv":
            x1 = self.conv1(pos, knn_graph(pos, self.k, batch=batch))
            x2 = self.conv2(x1, knn_graph(x1, self.k, batch=batch))
        elif self.conv == "local":     # the graph of the current features, as DynamicEdgeConv builds it
            x1 = self.conv1(pos, batch, knn_graph(pos, self.k, batch=batch), dim_size=data.num_graphs)
            x2 = self.conv2(x1, batch, knn_graph(x1, self.k, batch=batch), dim_size=data.num_graphs)
        else:
            x1 = self.conv1(pos, batch, dim_size=data.num_graphs)
            x2 = self.conv2(x1, batch, dim_size=data.num_graphs)
        out = self.lin1(torch.cat([x1, x2], dim=1))
        return self.mlp(global_max_pool(out, batch))


PIPELINES = {
    "gin": dict(model=GIN, data=gin_graphs, items=128, batch=32, lrs=(1e-2, 3e-3)),
    "dgcnn": dict(model=DGCNN, data=dgcnn_clouds, items=96, batch=16, lrs=(1e-3,)),
}


def train(pipeline: str, conv: str, lr: float, seed: int, steps: int, **options) -> dict:
    spec = PIPELINES[pipeline]
    g = torch.Generator().manual_seed(1234)              # the same data and batches for every model
    items = spec["data"](spec["items"], g)
    torch.manual_seed(seed)
    model = spec["model"](conv, **options)
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    losses, start = [], time.perf_counter()
    for _ in range(steps):
        batch = Batch.from_data_list([items[i] for i in torch.randint(0, len(items), (spec["batch"],), generator=g)])
        loss = F.cross_entropy(model(batch), batch.y)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    return {"final": statistics.fmean(losses[-10:]), "first": losses[0], "seconds": time.perf_counter() - start}


VARIANTS = {                    # name: (model, options)
    "slice_attention": ("slice_attention", {}),
    "authors": ("slice_attention", AUTHORS),
    # beside its conv the slices' branch starts at zero; without the output norm the layer
    # starts as exactly the conv (with it, DGCNN's second kNN graph is of normed features)
    "local": ("local", {"norm": None}),
    # the same beside the layer's default BatchNorm (which GIN's own MLPs have)
    "local_norm": ("local", {}),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pipelines", nargs="+", default=list(PIPELINES), choices=list(PIPELINES))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS),
                        help="what stands in the conv's place, beside the conv itself")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--json", help="also write the rows here")
    args = parser.parse_args()
    rows = []
    print("| pipeline | lr | seed | conv | " + " | ".join(f"{v} (ratio)" for v in args.variants) + " |")
    print("|---|---|---|---|" + "---|" * len(args.variants))
    for pipeline in args.pipelines:
        for lr in PIPELINES[pipeline]["lrs"]:
            for seed in args.seeds:
                row = dict(pipeline=pipeline, lr=lr, seed=seed, conv=train(pipeline, "conv", lr, seed, args.steps))
                for variant in args.variants:
                    model, options = VARIANTS[variant]
                    row[variant] = train(pipeline, model, lr, seed, args.steps, **options)
                rows.append(row)
                cells = [f"{row[v]['final']:.3f} ({row[v]['final'] / row['conv']['final']:.2f})" for v in args.variants]
                print(f"| {pipeline} | {lr:g} | {seed} | {row['conv']['final']:.3f} | " + " | ".join(cells) + " |",
                      flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
