import pytest
import torch
from torch_geometric.data import Batch

from helpers import STAMP
from torch_unisoma import random_scene, ops
from torch_unisoma.data import MESH_EDGE
from torch_unisoma.transforms import ObjectKNNGraph


def raw(seed=0, **kwargs):
    return random_scene(STAMP, generator=torch.Generator().manual_seed(seed), **kwargs)


@pytest.mark.parametrize("pure", [False, True], ids=["extension", "fallback"])
def test_k_neighbours_within_each_object_without_self_loops(pure):
    with ops.use_pure_torch(pure):
        data = ObjectKNNGraph(k=3)(raw())  # points of the two objects are interleaved
    edge_index = data[MESH_EDGE].edge_index
    oid, pos = data["deformable"].object_id, data["deformable"].pos
    src, dst = edge_index
    assert torch.all(oid[src] == oid[dst]) and torch.all(src != dst)
    assert torch.all(torch.bincount(dst, minlength=oid.numel()) == 3)
    # each centre's neighbours are its 3 nearest points of the same object
    for centre in (0, 7, 33):
        same = (oid == oid[centre]).nonzero().view(-1)
        dist = (pos[same] - pos[centre]).norm(dim=1)
        dist[same == centre] = float("inf")
        assert set(src[dst == centre].tolist()) == set(same[dist.topk(3, largest=False).indices].tolist())
    length = (pos[src] - pos[dst]).norm(dim=1, keepdim=True)
    torch.testing.assert_close(data[MESH_EDGE].edge_attr, length)


def test_object_with_too_few_points_gets_all_pairs_and_a_warning():
    data = raw(num_points=[20, 3])
    with pytest.warns(UserWarning, match="object 1 has 3 point"):
        data = ObjectKNNGraph(k=3)(data)
    src, dst = data[MESH_EDGE].edge_index
    small = data["deformable"].object_id == 1
    assert int(small[dst].sum()) == 6  # 3 points, all ordered pairs
    in_degree = torch.bincount(dst, minlength=small.numel())
    assert torch.all(in_degree[small] == 2) and torch.all(in_degree[~small] == 3)


def test_single_point_object_has_no_edges_and_does_not_crash():
    with pytest.warns(UserWarning):
        data = ObjectKNNGraph(k=3)(raw(num_points=[10, 1]))
    small = data["deformable"].object_id == 1
    assert int(small[data[MESH_EDGE].edge_index].sum()) == 0


def test_batched_scenes_never_connect_across_scenes():
    batch = Batch.from_data_list([raw(seed=1), raw(seed=2)])
    data = ObjectKNNGraph(k=3)(batch)
    src, dst = data[MESH_EDGE].edge_index
    assert torch.all(batch["deformable"].batch[src] == batch["deformable"].batch[dst])
    alone = Batch.from_data_list([ObjectKNNGraph(3)(raw(seed=1)), ObjectKNNGraph(3)(raw(seed=2))])
    assert sorted(map(tuple, data[MESH_EDGE].edge_index.t().tolist())) == sorted(
        map(tuple, alone[MESH_EDGE].edge_index.t().tolist()))


def test_missing_pos_is_named():
    data = raw()
    del data["deformable"].pos
    with pytest.raises(ValueError, match=r"data\['deformable'\].pos is missing"):
        ObjectKNNGraph()(data)


def test_non_finite_positions_are_refused_with_their_count():
    data = raw()
    data["deformable"].pos[[3, 7], 1] = float("nan")
    data["deformable"].pos[9, 0] = float("inf")
    with pytest.raises(ValueError, match=r"data\['deformable'\].pos has 3 point\(s\) with NaN or Inf"):
        ObjectKNNGraph()(data)


def test_what_is_not_a_scene_and_a_k_that_is_not_a_count_are_named():
    from torch_geometric.data import Data

    with pytest.raises(ValueError, match=r"expects a scene \(HeteroData\) with data\['deformable'\] .* got Data"):
        ObjectKNNGraph()(Data(pos=torch.rand(5, 3)))
    for k in (0, 1.5, True):
        with pytest.raises(ValueError, match=f"k must be a positive integer, got {k!r}"):
            ObjectKNNGraph(k)


def test_repr():
    assert repr(ObjectKNNGraph(5)) == "ObjectKNNGraph(k=5)"


@pytest.mark.parametrize("pure", [False, True], ids=["extension", "fallback"])
def test_one_object_takes_the_direct_path_and_gets_the_same_edges(pure):
    from helpers import PLATE

    data = random_scene(PLATE, 60, generator=torch.Generator().manual_seed(3))
    with ops.use_pure_torch(pure):
        direct = ObjectKNNGraph(k=3)(data.clone())
        as_batch = Batch.from_data_list([data.clone()])         # the same scene through the grouped path
        grouped = ObjectKNNGraph(k=3)(as_batch)
    pairs = lambda d: sorted(map(tuple, d[MESH_EDGE].edge_index.t().tolist()))
    assert pairs(direct) == pairs(grouped)
    assert torch.all(torch.bincount(direct[MESH_EDGE].edge_index[1], minlength=60) == 3)


def test_edge_lengths_in_blocks_equal_the_direct_formula():
    from torch_unisoma.transforms.knn import edge_lengths

    pos = torch.randn(50, 3, generator=torch.Generator().manual_seed(0))
    edge_index = torch.randint(0, 50, (2, 123), generator=torch.Generator().manual_seed(1))
    expected = (pos[edge_index[0]] - pos[edge_index[1]]).norm(dim=1, keepdim=True)
    torch.testing.assert_close(edge_lengths(pos, edge_index, block=7), expected)
