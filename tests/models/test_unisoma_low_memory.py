r"""The low-memory form (``memory="low"``) computes the default form's function and
gradients, keeps no per-point activation, and a scene too large for the memory at
hand fails with an error that names its size."""
import copy

import pytest
import torch
from torch_geometric.data import Batch

from helpers import DEVICES, IN_CHANNELS, PLATE, STAMP, scene, to
from torch_unisoma.models import Unisoma
from torch_unisoma.models import memory as memory_module


def pair(schema, block_points=13, **kwargs):
    """A default-form model and its low-memory twin with the same weights."""
    torch.manual_seed(0)
    default = Unisoma(schema, IN_CHANNELS, 3, hidden_channels=16, num_slices=4, heads=2, memory="default", **kwargs)
    low = copy.deepcopy(default)
    low.memory, low.block_points = "low", block_points
    return default, low


def batch(schema, sizes=(40, 47, 54)):
    # scenes of different sizes: blocks of 13 points start and end inside scenes
    return Batch.from_data_list([scene(schema, seed=s, num_points=n) for s, n in enumerate(sizes)])


def outputs_and_gradients(model, data):
    model.zero_grad()
    out = model(data)
    (out * torch.linspace(-1, 1, out.numel(), dtype=out.dtype, device=out.device).view_as(out)).sum().backward()
    return out.detach(), {name: p.grad.clone() for name, p in model.named_parameters()}


def assert_same_function(default, low, data, rtol):
    out_d, grad_d = outputs_and_gradients(default, data)
    out_l, grad_l = outputs_and_gradients(low, data)
    torch.testing.assert_close(out_l, out_d, rtol=rtol, atol=rtol * out_d.abs().max().item())
    # gradients compared against the largest one: some (a key's bias) are exactly zero
    # in theory and sit at rounding level in both forms
    scale = max(g.abs().max().item() for g in grad_d.values())
    for name in grad_d:
        assert grad_l[name] is not None, name
        torch.testing.assert_close(grad_l[name], grad_d[name], rtol=0, atol=rtol * scale, msg=name)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("use_edges", [True, False], ids=["edges", "no-edges"])
@pytest.mark.parametrize("fast", [True, False], ids=["fast", "readable"])
@pytest.mark.parametrize("schema", [PLATE, STAMP], ids=["plate", "stamp"])
def test_same_outputs_and_gradients_as_the_default_form(schema, fast, use_edges, device):
    default, low = pair(schema, fast=fast, use_edges=use_edges)
    default, low = default.double().to(device), low.double().to(device)
    assert_same_function(default, low, to(batch(schema), device, torch.float64), rtol=1e-10)


@pytest.mark.parametrize("block_points", [1, 40, 10_000])
def test_any_block_size_gives_the_same_function(block_points):
    # one point a block, a block that is one scene, one block for everything
    default, low = pair(STAMP, block_points=block_points)
    assert_same_function(default.double(), low.double(), to(batch(STAMP), "cpu", torch.float64), rtol=1e-10)


def test_under_bf16_autocast_the_same_outputs_and_gradients_as_near_float32():
    # The FFN products run in bf16 in both forms; the low form sums each weight's
    # gradient over blocks, each block's part rounded to bf16. So: the same outputs,
    # and gradients as close to the float32 ones as the default form's are.
    default, low = pair(STAMP)
    data = batch(STAMP)
    y = data["deformable"].y

    def gradients(model):
        model.zero_grad()
        out = model(data)
        ((out.float() - y).norm() / y.norm()).backward()
        return out.detach().float(), torch.cat([p.grad.flatten() for p in model.parameters()])

    _, exact = gradients(default)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out_default, grad_default = gradients(default)
        out_low, grad_low = gradients(low)
    torch.testing.assert_close(out_low, out_default, rtol=1e-2, atol=1e-2 * out_default.abs().max().item())
    error = lambda g: float((g - exact).norm() / exact.norm())
    assert error(grad_default) < 0.02
    assert error(grad_low) < 1.5 * error(grad_default) + 1e-3, (error(grad_low), error(grad_default))


def test_prediction_streams_without_autograd_and_matches():
    default, low = pair(STAMP)
    auto = copy.deepcopy(default)
    auto.memory, auto.block_points = "auto", 13
    data = batch(STAMP)
    with torch.no_grad():
        assert auto.streams(200) and not default.streams(200)
        expected = default(data)
        torch.testing.assert_close(low(data), expected, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(auto(data), expected, rtol=1e-5, atol=1e-6)


def test_auto_trains_in_the_default_form_below_its_threshold_and_low_above():
    model = Unisoma(PLATE, IN_CHANNELS, 3, hidden_channels=16, num_slices=4, heads=2, low_memory_from=100)
    assert model.memory == "auto"
    assert not model.streams(100) and model.streams(101)
    with torch.no_grad():
        assert model.streams(model.block_points + 1) and not model.streams(model.block_points)


def saved_bytes(model, data) -> int:
    """Bytes of the distinct storages that autograd keeps for the backward pass."""
    storages = {}

    def pack(t):
        storage = t.untyped_storage()
        storages[storage.data_ptr()] = storage.nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        out = model(data)
    del out
    return sum(storages.values())


def test_low_memory_form_keeps_no_per_point_activations():
    # one large scene: what scales with N is the inputs, the edges and w [N, M]
    torch.manual_seed(0)
    data = scene(PLATE, num_points=20_000, num_rigid_points=50)
    default = Unisoma(PLATE, IN_CHANNELS, 3, hidden_channels=32, num_slices=8, heads=2, memory="default")
    low = copy.deepcopy(default)
    low.memory, low.block_points = "low", 1024
    N, E = data["deformable"].num_nodes, data["deformable", "mesh", "deformable"].edge_index.size(1)
    inputs = data["deformable"].x.nbytes + E * (2 * 8 + 4)           # points, edge_index, edge_attr
    weights = N * low.num_slices * 4
    kept_low, kept_default = saved_bytes(low, data), saved_bytes(default, data)
    assert kept_low < inputs + 2 * weights + (1 << 20), (kept_low, inputs, weights)
    assert kept_default > 5 * kept_low, (kept_default, kept_low)


def test_a_scene_too_large_for_the_free_memory_is_refused_by_name(monkeypatch):
    monkeypatch.setattr(memory_module, "CHECK_FROM", 10)
    monkeypatch.setattr(memory_module, "available_bytes", lambda device: 1 << 15)   # 32 KiB free
    default, low = pair(PLATE)
    data = scene(PLATE, num_points=2_000)
    with pytest.raises(memory_module.SceneTooLarge, match=r"2,000 deformable points.*memory='low'"):
        default(data)
    with pytest.raises(memory_module.SceneTooLarge, match=r"split the scene"):
        low(data)
    monkeypatch.setattr(memory_module, "available_bytes", lambda device: 1 << 40)
    default(data)                                                       # enough memory: it runs


def test_the_estimate_grows_with_the_points_and_is_smaller_in_the_low_form():
    default, low = pair(PLATE, block_points=1000)
    for training in (True, False):
        small = memory_module.estimate_bytes(default, [10_000], [False], training)
        large = memory_module.estimate_bytes(default, [1_000_000], [False], training)
        low_large = memory_module.estimate_bytes(low, [1_000_000], [True], training)
        assert large > 50 * small
        assert low_large < large / 5


def test_memory_options_are_saved_and_checked():
    model = Unisoma(PLATE, IN_CHANNELS, 3, hidden_channels=16, num_slices=4, heads=2, memory="low",
                    block_points=4096)
    config = model.config()
    assert (config["memory"], config["block_points"]) == ("low", 4096)
    rebuilt = Unisoma(**config)
    assert (rebuilt.memory, rebuilt.block_points) == ("low", 4096)
    assert "memory=low" in repr(model)
    with pytest.raises(ValueError, match="memory must be one of"):
        Unisoma(PLATE, IN_CHANNELS, 3, memory="tiny")
    with pytest.raises(ValueError, match="block_points"):
        Unisoma(PLATE, IN_CHANNELS, 3, block_points=0)


def test_frozen_parameters_get_no_gradient_and_the_rest_match():
    default, low = pair(STAMP)
    for model in (default, low):
        for p in model.deformable_encoders.parameters():
            p.requires_grad_(False)
        model.decoders[0].head.lin2.weight.requires_grad_(False)
    data = batch(STAMP)
    grads = []
    for model in (default, low):
        model(data).square().sum().backward()
        grads.append({n: p.grad for n, p in model.named_parameters()})
    for name, g in grads[0].items():
        if g is None:
            assert grads[1][name] is None, name
        else:
            torch.testing.assert_close(grads[1][name], g, rtol=1e-4, atol=1e-6, msg=name)
    assert grads[1]["decoders.0.head.lin2.weight"] is None
