r"""Each published layout, written tiny by the test itself, read back field by field.

Expected values are computed here straight from the arrays, following the
datasets note (../shared/docs/datasets.md), never from the loader under test.
"""
import os
import pickle

import numpy as np
import pytest
import torch

from torch_unisoma import validate_scene
from torch_unisoma.datasets import (PAPER_DATASETS, BilateralStamping, CavityExtruding, CavityGrasping,
                                    DeformingPlate, RiceGrip, TissueManipulation, UnilateralStamping)

RNG = np.random.default_rng(0)


def frames(t, n):
    return [RNG.normal(size=(n, 3)) for _ in range(t)]


def write(root, name, split, samples):
    os.makedirs(root, exist_ok=True)
    with open(os.path.join(root, f"{name}_dataset_{split}.pkl"), "wb") as f:
        pickle.dump(samples, f)


def objects(store, i):
    return store.x[store.object_id == i]


def assert_array(actual, expected):
    torch.testing.assert_close(actual, torch.as_tensor(np.asarray(expected, dtype=np.float32)))


def test_deforming_plate_longtime(tmp_path):
    samples = []
    for _ in range(3):
        rigid = frames(6, 5)
        samples.append({"deformable_solid_pos": frames(6, 12), "rigid_solid_pos": rigid,
                        "deformable_solid_stress": [RNG.uniform(0, 5e4, size=(12, 1)) for _ in range(6)]})
    write(tmp_path, "deforming_plate", "train", samples)
    ds = DeformingPlate(str(tmp_path))
    assert len(ds) == 3 and ds.schema.solids == ("plate", "actuator")
    for i, sample in enumerate(samples):
        r = np.stack(sample["rigid_solid_pos"])
        target = int(np.argmax(np.sqrt(((r - r[0]) ** 2).sum(-1)).mean(-1)))
        d = ds[i]
        validate_scene(d, ds.schema, ds.in_channels, ds.out_channels, require_edges=True)
        pos = sample["deformable_solid_pos"]
        assert_array(d["deformable"].x, pos[0])
        assert_array(d["rigid"].x, r[0])
        assert_array(d["load"].x, np.concatenate([r[0], r[target] - r[0]], 1))
        y = np.concatenate([pos[target] - pos[0], sample["deformable_solid_stress"][target] / 1e3], 1)
        assert_array(d["deformable"].y, y)


@pytest.mark.parametrize("task", ["longtime", "rollout"])
def test_cavity_grasping(tmp_path, task):
    samples = [{"tissue_mesh_positions": frames(105, 9), "gripper_position_1": frames(105, 4),
                "gripper_position_2": frames(105, 4)} for _ in range(2)]
    write(tmp_path / "raw", "cavity_grasping", "eval", samples)   # root/raw/ is accepted too
    ds = CavityGrasping(str(tmp_path), split="eval", task=task)
    if task == "longtime":
        assert len(ds) == 2
        d, s = ds[1], samples[1]
        p, g1 = s["tissue_mesh_positions"], s["gripper_position_1"]
        assert_array(d["deformable"].y, p[-1] - p[0])
        assert_array(objects(d["load"], 0), np.concatenate([g1[0], g1[-1] - g1[0]], 1))
    else:
        assert len(ds) == 2 * 104
        d, s = ds[104 + 7], samples[1]          # trajectory 1, frame 7 -> 8
        assert int(d.trajectory) == 1 and int(d.frame) == 7
        p, g2 = s["tissue_mesh_positions"], s["gripper_position_2"]
        assert_array(d["deformable"].x, p[7])
        assert_array(d["deformable"].y, p[8] - p[7])
        assert_array(objects(d["rigid"], 1), g2[7])
        assert_array(objects(d["load"], 1), np.concatenate([g2[7], g2[8] - g2[7]], 1))
        trajectory = ds.trajectory(1)
        assert len(trajectory) == 104
        assert_array(trajectory[7]["deformable"].y, p[8] - p[7])


def test_tissue_manipulation_static_grasp_point(tmp_path):
    s = {"tissue_mesh_positions": frames(105, 8), "gripper_position": frames(105, 3),
         "grasping_position": RNG.normal(size=(1, 3))}
    write(tmp_path, "tissue_manipulation", "test", [s])
    d = TissueManipulation(str(tmp_path), split="test", task="rollout")[3]
    assert_array(objects(d["rigid"], 1), s["grasping_position"])
    assert_array(objects(d["load"], 1), np.concatenate([s["grasping_position"], np.zeros((1, 3))], 1))
    g = s["gripper_position"]
    assert_array(objects(d["load"], 0), np.concatenate([g[3], g[4] - g[3]], 1))


def test_rice_grip_rollout_only_and_frames(tmp_path):
    s = {"rice_positions": frames(41, 10), "gripper_1_positions": frames(41, 3), "gripper_2_positions": frames(41, 3)}
    write(tmp_path, "rice_grip", "train", [s])
    assert len(RiceGrip(str(tmp_path))) == 40
    assert len(RiceGrip(str(tmp_path), frames=11)) == 10
    with pytest.raises(ValueError, match="task must be one of"):
        RiceGrip(str(tmp_path), task="longtime")
    with pytest.raises(ValueError, match=r"sample 0: trajectory has 41 frames, fewer than the 50 asked"):
        RiceGrip(str(tmp_path), frames=50)


def stamping_sample(dies):
    s = {}
    for solid, n in (("metal", 11), ("rubber", 7)):
        s[f"init_{solid}_pos"] = RNG.normal(size=(n, 3))
        s[f"final_{solid}_pos"] = RNG.normal(size=(n, 3))
        s[f"final_{solid}_stress"] = RNG.uniform(0, 3e8, size=(n,))
        s[f"final_{solid}_peeq"] = RNG.uniform(0, 0.1, size=(n, 1))
    s.update(dies)
    return s


def test_bilateral_stamping(tmp_path):
    s = stamping_sample({"die_1_pos": RNG.normal(size=(5, 6)), "die_2_pos": RNG.normal(size=(6, 6))})
    write(tmp_path, "bilateral_stamping", "train", [s])
    ds = BilateralStamping(str(tmp_path))
    d = ds[0]
    assert ds.out_channels == 5 and [q.name for q in ds.quantities] == ["displacement", "stress", "peeq"]
    for o, solid in enumerate(("metal", "rubber")):
        mask = d["deformable"].object_id == o
        assert_array(d["deformable"].x[mask], s[f"init_{solid}_pos"])
        y = np.concatenate([s[f"final_{solid}_pos"] - s[f"init_{solid}_pos"],
                            s[f"final_{solid}_stress"].reshape(-1, 1), s[f"final_{solid}_peeq"].reshape(-1, 1)], 1)
        assert_array(d["deformable"].y[mask], y)
    for j, key in enumerate(("die_1_pos", "die_2_pos")):
        die = s[key]
        assert_array(objects(d["rigid"], j), die[:, :3])
        assert_array(objects(d["load"], j), np.concatenate([die[:, :3], die[:, :3] + die[:, 3:]], 1))


def test_unilateral_stamping_static_die_has_no_load(tmp_path):
    dies = {"die_1_pos": RNG.normal(size=(4, 3))}
    dies.update({f"die_2-{i}_pos": RNG.normal(size=(3, 6)) for i in range(1, 17)})
    s = stamping_sample(dies)
    write(tmp_path, "unilateral_stamping", "train", [s])
    ds = UnilateralStamping(str(tmp_path))
    d = ds[0]
    assert ds.schema.num_rigid == 17 and ds.schema.num_loads == 16 and ds.schema.num_contacts == 18
    assert_array(objects(d["rigid"], 0), dies["die_1_pos"])
    die = dies["die_2-16_pos"]
    assert_array(objects(d["rigid"], 16), die[:, :3])
    assert_array(objects(d["load"], 15), np.concatenate([die[:, :3], die[:, :3] + die[:, 3:]], 1))


def test_cavity_extruding_object_order(tmp_path):
    s = {f"cavity_{i}_pos": frames(121, 6 + i) for i in (1, 2, 3)}
    s.update({f"gripper_{i}_pos": frames(121, 3) for i in (1, 2, 3, 4)})
    write(tmp_path, "cavity_extruding", "train", [s])
    ds = CavityExtruding(str(tmp_path))
    assert ds.schema.deformable == ("outer", "middle", "inner") and len(ds) == 120
    d = ds[0]
    assert_array(d["deformable"].x[d["deformable"].object_id == 2], s["cavity_3_pos"][0])


def test_missing_file_says_where_to_put_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="deforming_plate_dataset_test.pkl not found.*Nothing is downloaded"):
        DeformingPlate(str(tmp_path), split="test")


def test_missing_key_and_wrong_shape_name_file_sample_and_key(tmp_path):
    good = {"rice_positions": frames(41, 10), "gripper_1_positions": frames(41, 3), "gripper_2_positions": frames(41, 3)}
    bad = dict(good)
    del bad["gripper_2_positions"]
    write(tmp_path, "rice_grip", "train", [good, bad])
    with pytest.raises(ValueError, match=r"rice_grip_dataset_train.pkl: sample 1, key 'gripper_2_positions' is missing"):
        RiceGrip(str(tmp_path))
    bad = dict(good, rice_positions=[RNG.normal(size=(10, 2))] * 41)
    write(tmp_path, "rice_grip", "eval", [good, good, bad])
    with pytest.raises(ValueError, match=r"sample 2, key 'rice_positions\[0\]': expected shape \(N, 3\)"):
        RiceGrip(str(tmp_path), split="eval")


def test_processed_cache_is_rebuilt_when_the_raw_file_changes(tmp_path):
    s = {"rice_positions": frames(41, 10), "gripper_1_positions": frames(41, 3), "gripper_2_positions": frames(41, 3)}
    write(tmp_path, "rice_grip", "train", [s])
    first = RiceGrip(str(tmp_path))[0]["deformable"].x
    s2 = dict(s, rice_positions=frames(41, 10))
    write(tmp_path, "rice_grip", "train", [s2, s2])
    path = tmp_path / "rice_grip_dataset_train.pkl"
    os.utime(path, ns=(path.stat().st_atime_ns, path.stat().st_mtime_ns + 10**9))
    ds = RiceGrip(str(tmp_path))
    assert len(ds) == 80
    assert not torch.equal(ds[0]["deformable"].x, first)


def test_every_paper_dataset_has_a_consistent_schema():
    for name, cls in PAPER_DATASETS.items():
        layout = cls.layout
        assert layout.name == name
        assert set(layout.keys) == set(layout.schema.solids)


def test_samples_written_as_a_deforming_plate_pickle_read_back_the_same(tmp_path):
    from torch_unisoma.datasets.paper import LAYOUTS
    from torch_unisoma.datasets.scenes import scene_from_frames

    g = torch.Generator().manual_seed(0)
    samples = []
    for i in range(3):
        frames = 5
        tool = torch.rand(1, 7, 3, generator=g) + torch.linspace(0, -0.1 * (i + 1), frames)[:, None, None] * \
            torch.tensor([0.0, 0.0, 1.0])
        tool[3] += 0.5                                                   # frame 3 is the largest load
        samples.append({"deformable": [torch.rand(frames, 20, 3, generator=g)], "rigid": [tool], "loads": [tool],
                        "extra": [torch.rand(frames, 20, 1, generator=g) * 1e5]})
    LAYOUTS["deforming_plate"].write(samples, str(tmp_path / "deforming_plate_dataset_train.pkl"))
    dataset = DeformingPlate(str(tmp_path))
    for sample, item in zip(samples, dataset):
        expected = scene_from_frames(dataset.schema, sample, 0, 3)
        for node_type, key in (("deformable", "x"), ("deformable", "y"), ("load", "x"), ("rigid", "x")):
            torch.testing.assert_close(item[node_type][key], expected[node_type][key], rtol=1e-5, atol=1e-5)
