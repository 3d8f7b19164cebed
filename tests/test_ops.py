import pytest
import torch

from helpers import IN_CHANNELS, STAMP, scene
from torch_unisoma import Unisoma, ops
from torch_unisoma.transforms import ObjectKNNGraph

needs_scatter = pytest.mark.skipif(not ops.HAS_TORCH_SCATTER, reason="torch_scatter not installed")
needs_cluster = pytest.mark.skipif(not ops.HAS_TORCH_CLUSTER, reason="torch_cluster not installed")


def edge_set(edge_index):
    return sorted(map(tuple, edge_index.t().tolist()))


def test_use_pure_torch_is_scoped():
    before = ops.pure_torch_enabled()
    with ops.use_pure_torch():
        assert ops.pure_torch_enabled()
    assert ops.pure_torch_enabled() == before


@needs_scatter
def test_scatter_sum_extension_equals_fallback():
    g = torch.Generator().manual_seed(0)
    src = torch.randn(500, 7, generator=g)
    index = torch.randint(0, 13, (500,), generator=g)
    with ops.use_pure_torch(False):
        ext = ops.scatter_sum(src, index, 15)
    with ops.use_pure_torch():
        pure = ops.scatter_sum(src, index, 15)
    torch.testing.assert_close(ext, pure)
    assert torch.all(pure[13:] == 0)


def test_knn_fallback_finds_the_nearest_neighbours():
    g = torch.Generator().manual_seed(1)
    x = torch.randn(60, 3, generator=g)
    batch = torch.tensor([0] * 25 + [1] * 35)
    with ops.use_pure_torch():
        edge_index = ops.knn_graph(x, 4, batch=batch)
    assert edge_index.size(1) == 60 * 4
    src, dst = edge_index
    assert torch.all(batch[src] == batch[dst]) and torch.all(src != dst)
    for centre in (0, 30, 59):
        members = (batch == batch[centre]).nonzero().view(-1)
        dist = (x[members] - x[centre]).norm(dim=1)
        dist[members == centre] = float("inf")
        expected = set(members[dist.topk(4, largest=False).indices].tolist())
        assert set(src[dst == centre].tolist()) == expected


def test_knn_fallback_blocks_give_the_same_graph(monkeypatch):
    x = torch.randn(300, 3, generator=torch.Generator().manual_seed(2))
    with ops.use_pure_torch():
        whole = ops.knn_graph(x, 3)
        monkeypatch.setattr(ops, "_KNN_BLOCK_ELEMENTS", 300 * 7)  # blocks of 7 rows
        blocked = ops.knn_graph(x, 3)
    assert edge_set(whole) == edge_set(blocked)


@needs_cluster
def test_knn_extension_equals_fallback():
    g = torch.Generator().manual_seed(3)
    x = torch.randn(400, 3, generator=g)
    batch = torch.sort(torch.randint(0, 5, (400,), generator=g)).values
    with ops.use_pure_torch(False):
        ext = ops.knn_graph(x, 3, batch=batch)
    with ops.use_pure_torch():
        pure = ops.knn_graph(x, 3, batch=batch)
    assert edge_set(ext) == edge_set(pure)


@needs_scatter
@needs_cluster
def test_model_output_extension_equals_fallback():
    torch.manual_seed(0)
    model = Unisoma(STAMP, IN_CHANNELS, out_channels=3, hidden_channels=16, num_slices=4, heads=2).eval()
    raw = scene(STAMP, seed=7)
    with ops.use_pure_torch(False):
        ext_data = ObjectKNNGraph(3)(raw.clone())
        ext = model(ext_data)
    with ops.use_pure_torch():
        pure_data = ObjectKNNGraph(3)(raw.clone())
        pure = model(pure_data)
    key = ("deformable", "mesh", "deformable")
    assert edge_set(ext_data[key].edge_index) == edge_set(pure_data[key].edge_index)
    torch.testing.assert_close(ext, pure, atol=1e-6, rtol=1e-5)


def radius_pairs(x, y, r, bx, by, cap):
    return sorted(map(tuple, ops.radius(x, y, r, bx, by, cap).t().tolist()))


def test_radius_fallback_finds_exactly_the_close_pairs():
    g = torch.Generator().manual_seed(3)
    x, y = torch.rand(80, 3, generator=g), torch.rand(30, 3, generator=g)
    bx = torch.tensor([0] * 50 + [1] * 30)
    by = torch.tensor([0] * 10 + [1] * 20)
    with ops.use_pure_torch():
        pairs = radius_pairs(x, y, 0.3, bx, by, 1000)
    expected = [(i, j) for i in range(30) for j in range(80)
                if bx[j] == by[i] and float((x[j] - y[i]).norm()) < 0.3]
    assert pairs == expected
    with ops.use_pure_torch():  # the cap keeps the first neighbours in index order
        capped = ops.radius(x, y, 0.3, bx, by, 2)
    assert torch.bincount(capped[0], minlength=30).max() <= 2


@needs_cluster
def test_radius_extension_equals_fallback():
    g = torch.Generator().manual_seed(4)
    x, y = torch.rand(200, 3, generator=g), torch.rand(70, 3, generator=g)
    bx = torch.sort(torch.randint(0, 3, (200,), generator=g)).values
    by = torch.sort(torch.randint(0, 3, (70,), generator=g)).values
    with ops.use_pure_torch(False):
        ext = radius_pairs(x, y, 0.25, bx, by, 500)
        capped = ops.radius(x, y, 0.25, bx, by, 3)
    with ops.use_pure_torch():
        pure = radius_pairs(x, y, 0.25, bx, by, 500)
    assert ext == pure
    # which neighbours a binding cap keeps differs by path (kd-tree order); the cap holds on both
    assert torch.bincount(capped[0], minlength=70).max() <= 3
