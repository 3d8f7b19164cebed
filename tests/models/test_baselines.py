import pytest
import torch

from helpers import (DEVICES, IN_CHANNELS, PLATE, STAMP, assert_batch_matches_alone,
                     assert_every_parameter_gets_gradient, assert_permutation_equivariant, scene, to)
from torch_unisoma import GraphSAGE, MeshGraphNet, make_scene, ops
from torch_unisoma.models.implicit import build_implicit_graph
from torch_unisoma.transforms import ObjectKNNGraph

BASELINES = {
    "meshgraphnet": lambda schema, **kw: MeshGraphNet(schema, IN_CHANNELS, 3, hidden_channels=16, num_layers=3, **kw),
    "graphsage": lambda schema, **kw: GraphSAGE(schema, IN_CHANNELS, 3, hidden_channels=16, num_layers=3, **kw),
}


def model_for(name, schema, **kwargs):
    torch.manual_seed(0)
    return BASELINES[name](schema, **kwargs).eval()


@pytest.mark.parametrize("name", BASELINES)
@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("schema", [PLATE, STAMP], ids=["plate", "stamp"])
def test_output_shape_and_finite(name, schema, device):
    model = model_for(name, schema).to(device)
    data = scene(schema).to(device)
    out = model(data)
    assert out.shape == (data["deformable"].num_nodes, 3)
    assert out.device.type == device and torch.isfinite(out).all()


@pytest.mark.parametrize("name", BASELINES)
@pytest.mark.parametrize("device", DEVICES)
def test_batch_matches_each_alone(name, device):
    model = model_for(name, STAMP).to(device)
    scenes = [
        scene(STAMP, seed=1, num_points=[30, 21], num_rigid_points=[9, 14]).to(device),
        scene(STAMP, seed=2, num_points=[45, 12], num_rigid_points=[11, 7]).to(device),
    ]
    with torch.no_grad():
        assert_batch_matches_alone(model, scenes)


@pytest.mark.parametrize("name", BASELINES)
def test_permuting_points_permutes_output(name):
    with torch.no_grad():
        assert_permutation_equivariant(model_for(name, STAMP), scene(STAMP, seed=4))


@pytest.mark.parametrize("name", BASELINES)
@pytest.mark.parametrize("device", DEVICES)
def test_every_parameter_receives_a_gradient(name, device):
    model = model_for(name, STAMP).to(device).train()
    assert_every_parameter_gets_gradient(model, scene(STAMP, seed=5).to(device))


@pytest.mark.parametrize("device", DEVICES)
def test_float64_agrees_with_float32(device):
    for name in BASELINES:
        model = model_for(name, PLATE).to(device)
        data = scene(PLATE, seed=6)
        with torch.no_grad():
            out32 = model(to(data, device))
            out64 = model.double()(to(data, device, torch.float64))
        torch.testing.assert_close(out64.float(), out32, atol=1e-4, rtol=1e-3)


def test_parameter_counts_match_the_docstrings():
    count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    assert count(MeshGraphNet(PLATE, IN_CHANNELS, 4)) == 3_851_140
    assert count(MeshGraphNet(PLATE, IN_CHANNELS, 4, world_edges=False)) == 2_333_060
    assert count(GraphSAGE(PLATE, IN_CHANNELS, 4)) == 1_185_796


def solid_of_nodes(data, schema):
    """Solid index of every node of the implicit graph (loads count as their solid)."""
    solids = {name: i for i, name in enumerate(schema.solids)}
    parts = [data["deformable"].object_id, data["rigid"].object_id + schema.num_deformable]
    load_solid = torch.tensor([solids[name] for name in schema.loads])
    parts.append(load_solid[data["load"].object_id])
    return torch.cat(parts)


def object_of_nodes(data, schema):
    return torch.cat([data["deformable"].object_id,
                      data["rigid"].object_id + schema.num_deformable,
                      data["load"].object_id + schema.num_deformable + schema.num_rigid])


def test_world_edges_join_only_different_solids_and_mesh_edges_only_one_object():
    data = scene(STAMP, seed=7, num_points=60)
    graph = build_implicit_graph(data, STAMP, IN_CHANNELS)
    solid, obj = solid_of_nodes(data, STAMP), object_of_nodes(data, STAMP)
    assert graph.world_index.size(1) > 0
    assert torch.all(solid[graph.world_index[0]] != solid[graph.world_index[1]])
    assert torch.all(obj[graph.mesh_index[0]] == obj[graph.mesh_index[1]])
    # every world edge is shorter than the automatic radius
    d = (graph.pos[graph.world_index[0]] - graph.pos[graph.world_index[1]]).norm(dim=-1)
    mesh = (graph.pos[graph.mesh_index[0]] - graph.pos[graph.mesh_index[1]]).norm(dim=-1)
    edges_of_deformables = graph.mesh_index[1] < data["deformable"].num_nodes
    assert torch.all(d < 2.0 * mesh[edges_of_deformables].mean())


def test_solids_far_apart_have_no_world_edges():
    g = torch.Generator().manual_seed(8)
    plate = torch.rand(30, 3, generator=g)
    tool = torch.rand(10, 3, generator=g) + 1e3
    load = torch.cat([tool, torch.zeros(10, 3)], dim=1)
    data = ObjectKNNGraph(k=3)(make_scene(PLATE, [plate], [tool], [load]))
    assert build_implicit_graph(data, PLATE, IN_CHANNELS).world_index.size(1) == 0
    # a fixed radius large enough brings them back
    assert build_implicit_graph(data, PLATE, IN_CHANNELS, world_radius=1e4).world_index.size(1) > 0


def test_implicit_graph_is_unchanged_by_rescaling():
    data = scene(STAMP, seed=9, num_points=50)
    scaled = data.clone()
    for node_type in ("deformable", "rigid"):
        scaled[node_type].pos = data[node_type].pos * 1e-3
    scaled["load"].x = data["load"].x * 1e-3
    scaled["load"].pos = data["load"].pos * 1e-3
    scaled = ObjectKNNGraph(k=3)(scaled)
    a = build_implicit_graph(data, STAMP, IN_CHANNELS)
    b = build_implicit_graph(scaled, STAMP, IN_CHANNELS)
    assert torch.equal(a.world_index, b.world_index)


def test_missing_width_and_wrong_width_are_named():
    with pytest.raises(ValueError, match="'load'"):
        MeshGraphNet(PLATE, {"deformable": 3, "rigid": 3}, 3)
    model = model_for("graphsage", PLATE)
    data = scene(PLATE)
    data["rigid"].x = data["rigid"].x[:, :2]
    with pytest.raises(ValueError, match=r"data\['rigid'\].x must have shape \[N, 3\]"):
        model(data)


def test_baselines_agree_on_extension_and_fallback_paths():
    data = scene(STAMP, seed=10, num_points=50)
    for name in BASELINES:
        model = model_for(name, STAMP)
        with torch.no_grad(), ops.use_pure_torch():
            pure = model(data)
        with torch.no_grad():
            default = model(data)
        torch.testing.assert_close(default, pure)
