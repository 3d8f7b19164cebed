import pytest
import torch

from helpers import (DEVICES, IN_CHANNELS, PLATE, STAMP, assert_batch_matches_alone,
                     assert_every_parameter_gets_gradient, assert_permutation_equivariant, scene, to)
from torch_unisoma import GraphSAGE, MeshGraphNet, make_scene, ops, random_scene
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


def scaled(data, factor):
    r"""The same scene in other units: every length times ``factor``."""
    out = data.clone()
    for node_type in ("deformable", "rigid", "load"):
        store = out[node_type]
        store.x = store.x * factor
        store.pos = store.pos * factor
    out["deformable"].y = out["deformable"].y * factor
    return ObjectKNNGraph(3)(out)


@pytest.mark.parametrize("name", BASELINES)
def test_dense_scenes_of_different_scales_batch_exactly(name):
    # 2-deformable, 3-rigid schema; a small neighbour cap that dense scenes reach
    from torch_unisoma import SceneSchema, random_scene

    schema = SceneSchema(deformable=["a", "b"], rigid=["r1", "r2", "r3"], loads=["r1", "r2"],
                         contacts=[("a", "b"), ("a", "r1"), ("b", "r2"), ("b", "r3")])
    torch.manual_seed(0)
    model = BASELINES[name](schema, max_world_neighbors=4, world_radius_factor=6.0).eval()
    scenes = []
    for seed, factor in ((0, 1.0), (1, 1e-3), (2, 30.0)):
        g = torch.Generator().manual_seed(seed)
        scenes.append(scaled(random_scene(schema, [120, 90], [30, 25, 20], generator=g), factor))
    with pytest.warns(UserWarning, match="the search was widened so that no edge is dropped"):
        with torch.no_grad():
            assert_batch_matches_alone(model, scenes)
    graph = model.graph(scenes[1])
    # a cap of 4 would have allowed at most 4 senders per deformable receiver: the widened search has more
    deformable_receivers = graph.world_index[1][graph.world_index[1] < graph.num_deformable]
    assert int(torch.bincount(deformable_receivers).max()) > 4


@pytest.mark.parametrize("model", [MeshGraphNet, GraphSAGE])
@pytest.mark.parametrize("argument", ["num_layers", "hidden_channels", "max_world_neighbors"])
def test_a_zero_size_is_named_at_construction(model, argument):
    with pytest.raises(ValueError, match=rf"{model.__name__}: {argument} must be a positive integer, got 0"):
        model(PLATE, IN_CHANNELS, 3, **{argument: 0})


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
    assert count(MeshGraphNet(PLATE, IN_CHANNELS, 4)) == 2_333_188                 # the paper's 2.32 M
    assert count(MeshGraphNet(PLATE, IN_CHANNELS, 4, world_edges="separate")) == 3_851_140
    assert count(MeshGraphNet(PLATE, IN_CHANNELS, 4, world_edges="none")) == 2_333_060
    # checkpoints written before the modes say True / False
    assert MeshGraphNet(PLATE, IN_CHANNELS, 4, world_edges=True).world_edges == "separate"
    assert MeshGraphNet(PLATE, IN_CHANNELS, 4, world_edges=False).world_edges == "none"
    assert count(GraphSAGE(PLATE, IN_CHANNELS, 4)) == 1_185_796


@pytest.mark.parametrize("mode", ["shared", "separate"])
def test_meshgraphnet_sees_the_tool_through_world_edges(mode):
    # moving the tool changes the prediction (through contact edges) unless world edges are off
    torch.manual_seed(0)
    model = MeshGraphNet(PLATE, IN_CHANNELS, 3, hidden_channels=16, num_layers=2, world_edges=mode,
                         world_radius=10.0).eval()
    data = scene(PLATE)
    moved = data.clone()
    moved["rigid"].pos = moved["rigid"].pos + 0.05
    moved["rigid"].x = moved["rigid"].x + 0.05
    with torch.no_grad():
        assert not torch.allclose(model(data), model(moved))
    blind = MeshGraphNet(PLATE, IN_CHANNELS, 3, hidden_channels=16, num_layers=2, world_edges="none").eval()
    with torch.no_grad():
        # without world edges the tool's own features still enter only its own (disconnected) nodes
        torch.testing.assert_close(blind(data), blind(moved))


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
    data = scene(STAMP)
    data["deformable"].x = data["deformable"].x.double()
    with pytest.raises(ValueError, match=r"GraphSAGE.forward: data\['deformable'\].x is torch.float64, the model's "
                                         r"weights are torch.float32"):
        model_for("graphsage", STAMP)(data)
    # an id past its own type's objects would one-hot as another type's object
    data = scene(STAMP)
    data["deformable"].object_id = data["deformable"].object_id + 1
    with pytest.raises(ValueError, match=r"MeshGraphNet.forward: data\['deformable'\].object_id holds object ids "
                                         r"outside \[0, 2\) .*: 2"):
        model_for("meshgraphnet", STAMP)(data)


def test_baselines_agree_on_extension_and_fallback_paths():
    data = scene(STAMP, seed=10, num_points=50)
    for name in BASELINES:
        model = model_for(name, STAMP)
        with torch.no_grad(), ops.use_pure_torch():
            pure = model(data)
        with torch.no_grad():
            default = model(data)
        torch.testing.assert_close(default, pure)


def saved_bytes(model, data):
    """What autograd keeps for the backward pass of ``model(data)``, each storage once."""
    storages = {}

    def pack(t):
        storages[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        model(data)
    return sum(storages.values())


@pytest.mark.parametrize("model", [MeshGraphNet, GraphSAGE])
def test_the_memory_estimate_is_what_autograd_keeps(model):
    from torch_unisoma.models import memory

    torch.manual_seed(0)
    net = model(PLATE, IN_CHANNELS, 3)                      # the default (paper) widths the figures are for
    data = ObjectKNNGraph(k=3)(random_scene(PLATE, num_points=1500, num_rigid_points=200, out_channels=3,
                                            generator=torch.Generator().manual_seed(0)))
    graph = net.graph(data)
    edges = graph.mesh_index.size(1) + graph.world_index.size(1)
    estimate = memory.estimate_graph_bytes(net, graph.x.size(0), edges, training=True) / memory.GRAPH_TRAIN_PEAK
    assert 0.85 < estimate / saved_bytes(net, data) < 1.15


@pytest.mark.parametrize("model", [MeshGraphNet, GraphSAGE])
def test_a_graph_too_large_for_the_free_memory_is_refused_before_it_allocates(model, monkeypatch):
    from torch_unisoma.models import memory

    net = model(PLATE, IN_CHANNELS, 3, hidden_channels=16, num_layers=2)
    data = ObjectKNNGraph(k=3)(random_scene(PLATE, num_points=400, num_rigid_points=50, out_channels=3,
                                            generator=torch.Generator().manual_seed(0)))
    asked = []
    monkeypatch.setattr(memory, "available_bytes", lambda device: asked.append(device) or 0)
    net(data)                                             # a small graph: not even checked
    assert asked == []
    monkeypatch.setattr(memory, "GRAPH_CHECK_FROM", 0)
    with pytest.raises(memory.SceneTooLarge, match=rf"{model.__name__}: a training step on a graph of [\d,]+ "
                                                   r"points and [\d,]+ edges .* but 0\.0 GiB is free.*Unisoma"):
        net(data)
    with torch.no_grad(), pytest.raises(memory.SceneTooLarge, match="a prediction on a graph"):
        net(data)
