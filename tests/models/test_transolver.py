r"""Transolver, built from SliceAttention blocks, as the paper's implicit baseline."""
import pytest
import torch

from helpers import (DEVICES, IN_CHANNELS, PLATE, STAMP, assert_batch_matches_alone,
                     assert_every_parameter_gets_gradient, assert_permutation_equivariant, scene, to)
from torch_unisoma import Transolver
from torch_unisoma.models import MODELS


def small(schema, **kwargs):
    torch.manual_seed(0)
    return Transolver(schema, IN_CHANNELS, 3, hidden_channels=16, num_layers=3, num_slices=4, heads=2,
                      **kwargs).eval()


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("schema", [PLATE, STAMP], ids=["plate", "stamp"])
def test_output_shape_finite_and_every_parameter_learns(schema, device):
    model = small(schema).to(device)
    data = scene(schema).to(device)
    out = model(data)
    assert out.shape == (data["deformable"].num_nodes, 3) and torch.isfinite(out).all()
    # the attention's output map starts at zero (SliceAttention's init), so its query, key and
    # value maps get their first gradient after the first step: take one
    optimizer = torch.optim.SGD(model.parameters(), lr=0.1)
    model.train()(data).square().mean().backward()
    optimizer.step()
    assert_every_parameter_gets_gradient(model, data)


def test_a_batch_gives_each_scene_what_it_gets_alone_and_a_permutation_permutes():
    model = small(STAMP)
    scenes = [scene(STAMP, seed=1, num_points=[30, 21], num_rigid_points=[9, 14]),
              scene(STAMP, seed=2, num_points=[45, 12], num_rigid_points=[11, 7])]
    with torch.no_grad():
        assert_batch_matches_alone(model, scenes)
        assert_permutation_equivariant(model, scene(STAMP, seed=4))


def test_eight_stacked_blocks_fit_a_scene():
    torch.manual_seed(0)
    model = Transolver(PLATE, IN_CHANNELS, 3, hidden_channels=32, num_layers=8, num_slices=8, heads=4)
    data = scene(PLATE, seed=3, num_points=60)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(150):
        loss = (model(data) - data["deformable"].y).square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.1 * losses[0], (losses[0], losses[-1])


def test_float64_agrees_and_the_config_rebuilds_the_model():
    model = small(PLATE)
    data = scene(PLATE, seed=6)
    with torch.no_grad():
        out32 = model(data)
        out64 = small(PLATE).double()(to(data.clone(), "cpu", torch.float64))
    torch.testing.assert_close(out64.float(), out32, atol=1e-4, rtol=1e-3)
    assert MODELS["transolver"] is Transolver
    config = model.config()
    rebuilt = MODELS["transolver"](config.pop("schema"), config.pop("in_channels"), **config).eval()
    rebuilt.load_state_dict(model.state_dict())
    with torch.no_grad():
        torch.testing.assert_close(rebuilt(data), out32)
    assert "num_layers=3" in repr(model)


def test_parameter_count_with_the_default_settings():
    count = sum(p.numel() for p in Transolver(PLATE, IN_CHANNELS, 4).parameters())
    assert count == 1_795_972, count
