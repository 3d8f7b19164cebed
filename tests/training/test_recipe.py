r"""Recipes (what unset training settings default to), every increment as a sample,
scenes turned as a whole, and the rollout's jittered positions."""
import pytest
import torch
from torch_geometric.loader import DataLoader

from cae_runs import write_runs
from torch_unisoma.datasets import FileRuns, Quantity
from torch_unisoma.training import TrainConfig
from torch_unisoma.training.augment import (AUGMENTS, check_turnable, jitter_positions, map_about_z, turn_about_z,
                                            turn_and_mirror)
from torch_unisoma.training.train_config import RECIPES


def test_a_recipe_fills_what_is_unset_and_an_explicit_setting_wins():
    paper = TrainConfig(recipe="paper")
    assert (paper.batch_size, paper.lr, paper.warmup, paper.clip, paper.every_increment) == (1, 3e-4, 0.0, None,
                                                                                          False)
    ours = TrainConfig(recipe="small-data")
    assert TrainConfig().recipe == "small-data" and TrainConfig() == ours and TrainConfig() != paper
    assert all(getattr(ours, k) == v for k, v in RECIPES["small-data"].items())
    assert TrainConfig(recipe="paper", lr=1e-3).lr == 1e-3 and TrainConfig(recipe="small-data", lr=5e-4).batch_size == 4
    assert TrainConfig(recipe="small-data", clip=0).clip is None      # 0: no clipping, whatever the recipe says
    with pytest.raises(ValueError, match=r"recipe must be one of \['paper', 'small-data'\], got 'fast'"):
        TrainConfig(recipe="fast")


def test_every_increment_gives_an_item_per_recorded_frame_and_keeps_evaluation_on_the_target(tmp_path):
    manifest = write_runs(str(tmp_path), 4, 4)
    train = FileRuns(manifest, "train", progress=False)
    targets = [item["deformable"].y.clone() for item in train]
    assert len(train) == 2
    every = train.every_increment()
    assert len(every) == 2 * 3 and len(train) == 2              # frames 1, 2, 3 of each run; the original kept
    assert any(torch.equal(every[k]["deformable"].y, targets[0]) for k in range(3))   # the target frame among them
    assert every.every_increment() is every
    assert FileRuns(manifest, "train", task="rollout", progress=False).every_increment().task == "rollout"


def test_a_turned_scene_is_the_same_scene_moved_rigidly(tmp_path):
    train = FileRuns(write_runs(str(tmp_path), 4, 3), "train", progress=False)
    batch = next(iter(DataLoader(train, batch_size=2)))
    turned = turn_about_z(batch, torch.Generator().manual_seed(1))
    for kind in ("deformable", "rigid", "load"):
        a, b = batch[kind].pos.double(), turned[kind].pos.double()
        assert not torch.allclose(a, b)
        torch.testing.assert_close(a[:, 2], b[:, 2])                           # about the vertical axis
        one = batch[kind].batch == 0                                           # distances within a scene kept
        torch.testing.assert_close(torch.cdist(a[one], a[one]), torch.cdist(b[one], b[one]), atol=1e-6, rtol=0)
    y, z = batch["deformable"].y, turned["deformable"].y
    torch.testing.assert_close(y[:, :3].norm(dim=1), z[:, :3].norm(dim=1), atol=1e-7, rtol=1e-5)
    torch.testing.assert_close(y[:, 3:], z[:, 3:])                             # the scalar stress stays
    torch.testing.assert_close(batch["load"].x[:, 3:].norm(dim=1), turned["load"].x[:, 3:].norm(dim=1))
    assert torch.equal(batch["deformable"].y, y)                              # the batch itself untouched
    # the two scenes of the batch turn by their own angles, each about its own centroid
    first = batch["deformable"].batch == 0
    for part in (first, ~first):
        c = batch["deformable"].pos[part].double().mean(0)
        torch.testing.assert_close(turned["deformable"].pos[part].double().mean(0), c, atol=1e-6, rtol=0)


def test_a_tensor_target_cannot_be_turned():
    quantities = (Quantity("displacement", (0, 1, 2)), Quantity("S", (3, 4, 5, 6, 7, 8)))
    with pytest.raises(ValueError, match=r"target\(s\) \['S'\] have several components"):
        check_turnable(quantities, 1)
    check_turnable((Quantity("displacement", (0, 1, 2)), Quantity("mises", (3,))), 1)


def test_every_increment_leaves_out_the_frames_before_a_solid_has_moved(tmp_path):
    train = FileRuns(write_runs(str(tmp_path), 4, 4), "train", progress=False)
    target = train.target_frame(train.samples[0])
    assert len(train.every_increment()) == 2 * 3
    for sample in train.samples:          # the tools not yet touching at frame 1: nothing moved
        for frames in sample["deformable"]:
            frames[1] = frames[0]
    every = train.every_increment()
    assert len(every) == 2 * 2                                   # frames 2 and 3 of each run
    for item in every:
        assert item["deformable"].y[:, :3].abs().amax() > 0     # no item of a frame that has not moved
    assert train._loaded_frames(train.samples[0])[-1] == target


def test_a_mirrored_scene_keeps_every_distance_and_flips_the_horizontal_displacement(tmp_path):
    train = FileRuns(write_runs(str(tmp_path), 4, 3), "train", progress=False)
    batch = next(iter(DataLoader(train, batch_size=2)))
    flips = torch.diag_embed(torch.tensor([[-1.0, 1.0], [1.0, -1.0]]))        # scene 0 in x, scene 1 in y
    mirrored = map_about_z(batch, flips)
    for kind in ("deformable", "rigid", "load"):
        a, b = batch[kind].pos.double(), mirrored[kind].pos.double()
        one = batch[kind].batch == 0
        torch.testing.assert_close(torch.cdist(a[one], a[one]), torch.cdist(b[one], b[one]), atol=1e-6, rtol=0)
        torch.testing.assert_close(a[one, 1:], b[one, 1:])                     # scene 0: y and z kept
        torch.testing.assert_close(a[~one][:, [0, 2]], b[~one][:, [0, 2]])     # scene 1: x and z kept
    y, z = batch["deformable"].y, mirrored["deformable"].y
    first = batch["deformable"].batch == 0
    torch.testing.assert_close(z[first, 0], -y[first, 0])
    torch.testing.assert_close(z[~first, 1], -y[~first, 1])
    torch.testing.assert_close(z[:, 2:], y[:, 2:])                             # heights and the scalars kept
    # the drawn maps: orthogonal, and with the generator fixed, the same twice
    drawn = turn_and_mirror(batch, torch.Generator().manual_seed(3))
    again = turn_and_mirror(batch, torch.Generator().manual_seed(3))
    torch.testing.assert_close(drawn["deformable"].pos, again["deformable"].pos)
    a, b = batch["deformable"].pos.double(), drawn["deformable"].pos.double()
    torch.testing.assert_close(torch.cdist(a[first], a[first]), torch.cdist(b[first], b[first]), atol=1e-6, rtol=0)
    assert set(AUGMENTS) == {"rotate_z", "mirror_xy", "rotate_mirror_z"}


def test_jittered_positions_still_reach_the_true_next_positions(tmp_path):
    train = FileRuns(write_runs(str(tmp_path), 4, 3), "train", progress=False)
    data = train[0]
    store = data["deformable"]
    scale = torch.tensor([1.0, 2.0, 0.0]).expand(store.num_nodes, 3)     # no noise in z
    out = jitter_positions(data, 0.1, scale, torch.Generator().manual_seed(0))
    moved = out["deformable"].pos - store.pos
    assert moved[:, :2].abs().min() > 0 and torch.equal(moved[:, 2], torch.zeros_like(moved[:, 2]))
    assert 1.5 < float(moved[:, 1].std() / moved[:, 0].std()) < 2.5       # the noise follows each axis' scale
    torch.testing.assert_close(out["deformable"].x[:, :3], store.x[:, :3] + moved)
    torch.testing.assert_close(out["deformable"].x[:, 3:], store.x[:, 3:])
    # the displacement target corrected by as much: jittered position + target = true position + target
    torch.testing.assert_close(out["deformable"].pos + out["deformable"].y[:, :3], store.pos + store.y[:, :3])
    torch.testing.assert_close(out["deformable"].y[:, 3:], store.y[:, 3:])
    assert train[0]["deformable"].pos.equal(store.pos)                    # the original untouched
    # one seed, one draw: a resumed run jitters as the uninterrupted one did
    again = jitter_positions(data, 0.1, scale, torch.Generator().manual_seed(0))
    assert torch.equal(again["deformable"].pos, out["deformable"].pos)
