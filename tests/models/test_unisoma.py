import pytest
import torch

from helpers import (DEVICES, IN_CHANNELS, PLATE, STAMP, assert_batch_matches_alone,
                     assert_every_parameter_gets_gradient, assert_permutation_equivariant, scene, to)
from torch_unisoma import SceneSchema, Unisoma
from torch_unisoma.data import MESH_EDGE

SMALL = dict(hidden_channels=16, num_slices=4, heads=2, num_layers=2, mlp_ratio=2)


def model_for(schema, **kwargs):
    torch.manual_seed(0)
    return Unisoma(schema, IN_CHANNELS, out_channels=3, **{**SMALL, **kwargs}).eval()


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("schema", [PLATE, STAMP], ids=["plate", "stamp"])
def test_output_shape_and_finite(schema, device):
    model = model_for(schema).to(device)
    data = scene(schema).to(device)
    out = model(data)
    assert out.shape == (data["deformable"].num_nodes, 3)
    assert out.device.type == device and torch.isfinite(out).all()


@pytest.mark.parametrize("device", DEVICES)
def test_batch_of_different_sizes_matches_each_alone(device):
    model = model_for(STAMP).to(device)
    scenes = [
        scene(STAMP, seed=1, num_points=[30, 21], num_rigid_points=[9, 14]).to(device),
        scene(STAMP, seed=2, num_points=[45, 12], num_rigid_points=[11, 7]).to(device),
        scene(STAMP, seed=3, num_points=[30, 21], num_rigid_points=[9, 14]).to(device),
    ]
    with torch.no_grad():
        assert_batch_matches_alone(model, scenes)


def test_batch_of_equal_sizes_matches_each_alone():
    # equal run sizes take the bmm path, unequal ones the per-scene loop
    model = model_for(PLATE)
    with torch.no_grad():
        assert_batch_matches_alone(model, [scene(PLATE, seed=s) for s in range(4)])


@pytest.mark.parametrize("schema", [PLATE, STAMP], ids=["plate", "stamp"])
def test_permuting_points_permutes_output(schema):
    with torch.no_grad():
        assert_permutation_equivariant(model_for(schema), scene(schema, seed=4))


@pytest.mark.parametrize("device", DEVICES)
def test_every_parameter_receives_a_gradient(device):
    model = model_for(STAMP).to(device).train()
    assert_every_parameter_gets_gradient(model, scene(STAMP, seed=5).to(device))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_both_dtypes_agree(dtype, device):
    model = model_for(STAMP).to(device)
    data = scene(STAMP, seed=6)
    ref = model.double().cpu()(to(data, "cpu", torch.float64))
    out = model.to(device, dtype)(to(data, device, dtype))
    assert out.dtype == dtype
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(out.double().cpu(), ref, atol=tol, rtol=tol)


def test_one_load_and_one_contact_have_no_allocation_weights():
    names = [n for n, _ in model_for(PLATE).named_parameters()]
    assert not any("allocation" in n for n in names)
    names = [n for n, _ in model_for(STAMP).named_parameters()]
    assert any("load_allocation" in n for n in names) and any("contact_allocation" in n for n in names)


def test_without_edges_there_is_no_edge_branch_and_no_edges_are_read():
    model = model_for(PLATE, use_edges=False)
    assert not any("edge" in n for n, _ in model.named_parameters())
    data = scene(PLATE)
    del data[MESH_EDGE]
    assert model(data).shape == (data["deformable"].num_nodes, 3)


def test_model_with_edges_asks_for_them():
    data = scene(PLATE)
    del data[MESH_EDGE]
    with pytest.raises(ValueError, match="ObjectKNNGraph"):
        model_for(PLATE)(data)


def test_schema_without_loads_or_contacts_builds_and_runs():
    schema = SceneSchema(deformable=["a", "b"], rigid=[], loads=[], contacts=[])
    model = Unisoma(schema, {"deformable": 3}, out_channels=2, **SMALL)
    assert not any("norm_load" in n or "norm_contact" in n or "contacts" in n for n, _ in model.named_parameters())
    data = scene(schema)
    assert model(data).shape == (data["deformable"].num_nodes, 2)
    assert_every_parameter_gets_gradient(model, data)


def test_rigid_in_no_contact_is_not_encoded_and_does_not_matter():
    schema = SceneSchema(deformable=["plate"], rigid=["tool", "bystander"], loads=["tool"],
                         contacts=[("plate", "tool")])
    model = model_for(schema)
    assert len(model.rigid_encoders) == 1 and len(model.rigid_slices) == 1
    data = scene(schema)
    out = model(data)
    moved = data.clone()
    bystander = moved["rigid"].object_id == 1
    moved["rigid"].x[bystander] += 100.0
    torch.testing.assert_close(model(moved), out)


def test_loads_change_the_output():
    model = model_for(PLATE)
    data = scene(PLATE)
    pushed = data.clone()
    pushed["load"].x = pushed["load"].x + 1.0
    assert not torch.allclose(model(data), model(pushed))


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d["rigid"].__setattr__("x", d["rigid"].x[:, :2]), r"data\['rigid'\].x must have shape \[N, 3\]"),
        (lambda d: d["load"].__delattr__("x"), r"data\['load'\].x is missing"),
        (lambda d: d["deformable"].__delattr__("object_id"), r"object_id is missing"),
        (lambda d: d["rigid"].__setattr__("x", d["rigid"].x.double()),
         r"data\['rigid'\].x is torch.float64, the model's weights are torch.float32"),
        (lambda d: d["deformable"].__setattr__("object_id", d["deformable"].object_id + 1),
         r"data\['deformable'\].object_id holds object ids outside \[0, 1\)"),
        (lambda d: d["rigid"].__setattr__("object_id", d["rigid"].object_id - 1), r"negative object id"),
    ],
)
def test_forward_names_a_bad_input(mutate, message):
    data = scene(PLATE)
    mutate(data)
    with pytest.raises(ValueError, match=message):
        model_for(PLATE)(data)


def test_forward_rejects_a_non_heterodata():
    with pytest.raises(TypeError, match="HeteroData"):
        model_for(PLATE)(torch.zeros(3, 3))


@pytest.mark.parametrize("argument", ["num_slices", "heads", "num_layers", "hidden_channels", "mlp_ratio"])
def test_a_zero_size_is_named_at_construction(argument):
    with pytest.raises(ValueError, match=rf"Unisoma: {argument} must be a positive integer, got 0"):
        model_for(PLATE, **{argument: 0})


def test_in_channels_must_cover_the_schema():
    with pytest.raises(ValueError, match="'load'"):
        Unisoma(PLATE, {"deformable": 3, "rigid": 3}, out_channels=3)


def test_config_rebuilds_the_same_architecture():
    model = model_for(STAMP)
    again = Unisoma(**model.config())
    assert [(n, p.shape) for n, p in again.named_parameters()] == [(n, p.shape) for n, p in model.named_parameters()]
    again.load_state_dict(model.state_dict())
    data = scene(STAMP)
    torch.testing.assert_close(again.eval()(data), model(data))


def test_repr_names_the_scene():
    text = repr(model_for(STAMP))
    assert "metal" in text and "die1" in text and "num_slices=4" in text


def test_initialisation_follows_the_authors():
    model = Unisoma(STAMP, IN_CHANNELS, out_channels=3)
    slicer = model.deformable_slices[0]
    assert torch.all(slicer.temperature == 0.5)
    placeholder = slicer.placeholder.detach()
    assert 0 <= float(placeholder.min()) and float(placeholder.max()) < 1 / 128
    # trunc_normal_(std=0.02) with its default bounds [-2, 2]: in effect a normal of std 0.02
    assert abs(float(slicer.lin_x.weight.detach().std()) - 0.02) < 0.003
    assert torch.all(slicer.lin_x.bias == 0)


def test_under_autocast_the_token_processors_run_in_float32():
    model = model_for(STAMP).train()
    data = scene(STAMP, seed=7)
    seen = []
    for processor in model.processors:
        processor.register_forward_hook(lambda m, args, out: seen.extend(t.dtype for t in out))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(data)
    assert seen and set(seen) == {torch.float32}
    assert out.dtype == torch.bfloat16          # the point-wise decoder still computes in bf16
    reference = model(data)
    assert float((out.float() - reference).norm() / reference.norm()) < 0.05
    out.float().square().mean().backward()
    assert all(p.grad is None or p.grad.dtype == torch.float32 for p in model.parameters())
