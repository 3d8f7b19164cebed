import torch
from torch_geometric.data import Batch

from helpers import IN_CHANNELS, STAMP, scene
from torch_unisoma.datasets import Quantity
from torch_unisoma.training import SceneNormalizer, relative_l2_loss
from torch_unisoma.training.losses import LOSS_FLOOR

QUANTITIES = (Quantity("displacement", (0, 1, 2)),)


def test_statistics_are_per_object_and_channel_and_live_in_the_state_dict():
    scenes = [scene(STAMP, seed=s) for s in range(4)]
    norm = SceneNormalizer(STAMP, IN_CHANNELS, 3).fit(scenes)
    for o in range(2):
        x = torch.cat([s["deformable"].x[s["deformable"].object_id == o] for s in scenes]).double()
        torch.testing.assert_close(norm.deformable_mean[o], x.mean(0).float())
        torch.testing.assert_close(norm.deformable_std[o], x.std(0, unbiased=False).float())
        y = torch.cat([s["deformable"].y[s["deformable"].object_id == o] for s in scenes]).double()
        torch.testing.assert_close(norm.target_mean[o], y.mean(0).float())
    assert {"deformable_mean", "load_std", "edge_mean", "target_std", "fitted"} <= set(norm.state_dict())
    # the same numbers whether the scenes come one by one or as one batch
    batched = SceneNormalizer(STAMP, IN_CHANNELS, 3).fit([Batch.from_data_list(scenes)])
    torch.testing.assert_close(batched.target_std, norm.target_std)


def test_normalised_inputs_have_zero_mean_unit_std_and_targets_round_trip():
    scenes = [scene(STAMP, seed=s) for s in range(3)]
    norm = SceneNormalizer(STAMP, IN_CHANNELS, 3).fit(scenes)
    batch = Batch.from_data_list(scenes)
    out = norm.inputs(batch)
    assert out.num_graphs == 3 and out["deformable"].x is not batch["deformable"].x
    for o in range(2):
        x = out["deformable"].x[batch["deformable"].object_id == o]
        torch.testing.assert_close(x.mean(0), torch.zeros(3), atol=1e-5, rtol=0)
    y, oid = batch["deformable"].y, batch["deformable"].object_id
    torch.testing.assert_close(norm.outputs(norm.targets(y, oid), oid), y, atol=1e-6, rtol=1e-5)


def test_a_channel_that_never_varies_maps_to_zero_not_nan():
    scenes = [scene(STAMP, seed=s) for s in range(2)]
    for s in scenes:
        s["load"].x[:, 3:] = 0.0                 # static tools: zero motion everywhere
    norm = SceneNormalizer(STAMP, IN_CHANNELS, 3).fit(scenes)
    assert torch.all(norm.load_std[:, 3:] == 1)
    x = norm.inputs(scenes[0])["load"].x
    assert torch.isfinite(x).all() and torch.all(x[:, 3:] == 0)


def test_relative_l2_of_a_batch_is_the_mean_over_its_scenes():
    scenes = [scene(STAMP, seed=s, num_points=[20 + s, 9]) for s in range(3)]
    preds = [torch.randn_like(s["deformable"].y) for s in scenes]
    alone = [relative_l2_loss(p, s["deformable"].y, s["deformable"].object_id, None, 2, QUANTITIES)
             for p, s in zip(preds, scenes)]
    batch = Batch.from_data_list(scenes)
    together = relative_l2_loss(torch.cat(preds), batch["deformable"].y, batch["deformable"].object_id,
                                batch["deformable"].batch, 2, QUANTITIES)
    torch.testing.assert_close(together, torch.stack(alone).mean())
    # by hand for one scene: sum over solids of ||p - t|| / ||t||
    s, p = scenes[0], preds[0]
    by_hand = sum((p[m] - s["deformable"].y[m]).norm() / s["deformable"].y[m].norm()
                  for m in (s["deformable"].object_id == o for o in range(2)))
    torch.testing.assert_close(alone[0], by_hand)


def test_a_quantity_a_solid_has_none_of_gets_no_loss_term_nor_gradient():
    both = (Quantity("displacement", (0, 1, 2)), Quantity("peeq", (3,)))
    object_id = torch.tensor([0, 0, 0, 1, 1, 1])
    generator = torch.Generator().manual_seed(0)
    physical = torch.rand(6, 4, generator=generator) + 0.1
    physical[3:, 3] = 0.0                                       # solid 1 is elastic: no PEEQ
    target = physical - 0.5                                     # what normalisation makes of it
    target[3:, 3] = 0.0
    pred = torch.randn(6, 4, generator=generator)
    pred[3:, 3] = 1.0                                           # so its term is |1| / floor, known
    pred.requires_grad_()
    with_zero = relative_l2_loss(pred, target, object_id, None, 2, both)
    without = relative_l2_loss(pred, target, object_id, None, 2, both, physical=physical)
    # counted, the quantity it has none of adds the output over the floor: 1 / LOSS_FLOOR here
    torch.testing.assert_close(with_zero - without, torch.tensor(1 / LOSS_FLOOR), rtol=1e-4, atol=0)
    alone = sum(relative_l2_loss(pred, target, object_id, None, 2, [q]) for q in both[:1])
    present = relative_l2_loss(pred[:3], target[:3], object_id[:3], None, 1, both[1:])
    torch.testing.assert_close(without, alone + present)
    without.backward()
    assert pred.grad[3:, 3].abs().max() == 0 and pred.grad[:3, 3].abs().max() > 0


def test_the_spread_loss_is_least_where_the_spread_is_the_size_of_the_error():
    from torch_unisoma.training.losses import spread_from_raw, spread_loss
    g = torch.Generator().manual_seed(0)
    target = torch.randn(400, 2, generator=g)
    error = torch.tensor([0.05, 0.5])                  # each column its own error size
    pred = (target + error * torch.randn(400, 2, generator=g).sign()).requires_grad_()
    raw = torch.zeros(1, 2, requires_grad=True)       # one spread per column, fitted by the loss alone
    optimizer = torch.optim.Adam([raw], lr=0.05)
    object_id = torch.zeros(400, dtype=torch.long)
    quantities = [Quantity("a", (0,)), Quantity("b", (1,))]
    for _ in range(600):
        optimizer.zero_grad()
        spread_loss(pred, raw.expand(400, 2), target, object_id, None, 1, quantities).backward()
        optimizer.step()
    torch.testing.assert_close(spread_from_raw(raw.detach())[0], error, rtol=0.02, atol=0)
    assert pred.grad is None or not pred.grad.any()   # the spread never moves the prediction


def test_the_spread_loss_leaves_out_a_quantity_the_solid_does_not_have():
    from torch_unisoma.training.losses import spread_loss
    target = torch.zeros(10, 2)
    target[:, 0] = 1.0                                 # column 1: a PEEQ that is zero on this solid
    physical = target.clone()
    pred, object_id = target + 0.1, torch.zeros(10, dtype=torch.long)
    quantities = [Quantity("stress", (0,)), Quantity("peeq", (1,))]
    raw = torch.zeros(10, 2)
    raw_wild = raw.clone()
    raw_wild[:, 1] = -30.0                             # a spread on the missing quantity that would cost a lot
    kept = spread_loss(pred, raw, target, object_id, None, 1, quantities, physical=physical)
    assert spread_loss(pred, raw_wild, target, object_id, None, 1, quantities, physical=physical) == kept
    assert spread_loss(pred, raw_wild, target, object_id, None, 1, quantities) > kept
