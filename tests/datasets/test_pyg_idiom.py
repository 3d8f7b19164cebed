r"""The datasets follow PyG's idiom: transform, pre_transform, pre_filter, edges from a transform."""
import pickle

import numpy as np
import torch

from paper_samples import synthetic_sample
from torch_unisoma.data import MESH_EDGE
from torch_unisoma.datasets import PAPER_DATASETS, DeformingPlate, RiceGrip


def write(tmp_path, cls, count=4):
    rng = np.random.default_rng(0)
    for split in ("train", "eval", "test"):
        with open(tmp_path / f"{cls.layout.name}_dataset_{split}.pkl", "wb") as f:
            pickle.dump([synthetic_sample(cls.layout, rng) for _ in range(count)], f)


class Counting:
    def __init__(self):
        self.calls = 0

    def __call__(self, data):
        self.calls += 1
        data.marked = torch.tensor(1)
        return data


def test_every_paper_dataset_is_an_explicit_class_of_its_module():
    for name, cls in PAPER_DATASETS.items():
        assert cls.__module__ == "torch_unisoma.datasets.paper" and cls.layout.name == name
        assert cls.__name__ in open(__import__(cls.__module__, fromlist=["x"]).__file__).read()


def test_long_time_items_are_pre_transformed_once_and_filtered(tmp_path):
    write(tmp_path, DeformingPlate)
    count = Counting()
    keep_even = lambda data: int(data.trajectory) % 2 == 0
    dataset = DeformingPlate(str(tmp_path), pre_transform=count, pre_filter=keep_even)
    assert count.calls == 4 and len(dataset) == 2
    for _ in range(3):
        items = [dataset[i] for i in range(len(dataset))]
    assert count.calls == 4                       # cached: not again on access
    assert [int(d.trajectory) for d in items] == [0, 2] and all(int(d.marked) == 1 for d in items)
    assert MESH_EDGE in items[0].edge_types        # the kNN transform ran before pre_transform


def test_editing_an_item_in_place_leaves_the_cache_intact(tmp_path):
    write(tmp_path, DeformingPlate)
    dataset = DeformingPlate(str(tmp_path))
    before = dataset[0]["load"].x.clone()
    dataset[0]["load"].x.fill_(float("inf"))
    torch.testing.assert_close(dataset[0]["load"].x, before)


def test_rollout_items_get_their_edges_per_step_and_transform_on_access(tmp_path):
    write(tmp_path, RiceGrip, count=2)
    count = Counting()
    dataset = RiceGrip(str(tmp_path), task="rollout", frames=4, transform=count)
    first, second = dataset[0], dataset[1]                     # frames 0 -> 1 and 1 -> 2 of trajectory 0
    assert count.calls == 2 and int(second.frame) == 1
    for data in (first, second):   # edges from each frame's own positions
        pos, edge_index = data["deformable"].pos, data[MESH_EDGE].edge_index
        torch.testing.assert_close(data[MESH_EDGE].edge_attr,
                                   (pos[edge_index[0]] - pos[edge_index[1]]).norm(dim=-1, keepdim=True))
    assert not torch.equal(first["deformable"].pos, second["deformable"].pos)
    dropped = RiceGrip(str(tmp_path), task="rollout", frames=4, pre_filter=lambda data: int(data.trajectory) == 1)
    assert dropped.num_trajectories == 1 and len(dropped) == len(dataset) // 2
    no_edges = RiceGrip(str(tmp_path), task="rollout", frames=4, k=None)
    assert MESH_EDGE not in no_edges[0].edge_types
