"""Extreme but legal scenes: the model must stay finite and keep its batching contract."""
import warnings

import torch

from helpers import IN_CHANNELS, PLATE, STAMP, assert_batch_matches_alone
from torch_unisoma import Unisoma, random_scene
from torch_unisoma.transforms import ObjectKNNGraph

SMALL = dict(hidden_channels=16, num_slices=4, heads=2, num_layers=2, mlp_ratio=2)


def build(data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # small objects warn in ObjectKNNGraph, by design
        return ObjectKNNGraph(3)(data)


def raw(schema, seed=0, **kwargs):
    return random_scene(schema, generator=torch.Generator().manual_seed(seed), **kwargs)


def finite_forward_backward(schema, data):
    torch.manual_seed(0)
    model = Unisoma(schema, IN_CHANNELS, out_channels=3, **SMALL)
    out = model(data)
    assert torch.isfinite(out).all()
    out.square().mean().backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
    return model


def test_one_point_object_and_an_object_without_edges():
    data = build(raw(STAMP, num_points=[30, 1]))
    finite_forward_backward(STAMP, data)


def test_all_points_of_an_object_identical():
    data = raw(STAMP)
    rubber = data["deformable"].object_id == 1
    data["deformable"].x[rubber] = 0.5
    data["deformable"].pos[rubber] = 0.5
    finite_forward_backward(STAMP, build(data))


def test_points_on_a_line_and_objects_far_apart():
    data = raw(STAMP)
    metal = data["deformable"].object_id == 0
    t = torch.linspace(0, 1, int(metal.sum()))[:, None]
    data["deformable"].pos[metal] = t * torch.tensor([1.0, 0.0, 0.0])
    data["deformable"].x[metal] = data["deformable"].pos[metal]
    data["rigid"].pos = data["rigid"].pos + 1e6
    data["rigid"].x = data["rigid"].pos.clone()
    finite_forward_backward(STAMP, build(data))


def test_all_loads_zero_and_a_still_rigid():
    data = raw(PLATE)
    data["load"].x = torch.zeros_like(data["load"].x)
    finite_forward_backward(PLATE, build(data))


def test_batch_with_tiny_and_large_scenes_matches_each_alone():
    scenes = [build(raw(STAMP, seed=1, num_points=[200, 2])), build(raw(STAMP, seed=2, num_points=[3, 50]))]
    torch.manual_seed(0)
    model = Unisoma(STAMP, IN_CHANNELS, out_channels=3, **SMALL).eval()
    with torch.no_grad():
        assert_batch_matches_alone(model, scenes)


def test_batch_whose_object_has_no_edges_in_any_scene():
    # equal run sizes take the bmm path: a run of zero edges in every scene must not break it
    scenes = [build(raw(STAMP, seed=s, num_points=[30, 1])) for s in (3, 4)]
    torch.manual_seed(0)
    model = Unisoma(STAMP, IN_CHANNELS, out_channels=3, **SMALL).eval()
    with torch.no_grad():
        assert_batch_matches_alone(model, scenes)
