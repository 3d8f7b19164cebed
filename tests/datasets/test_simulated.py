r"""The built-in MuJoCo scenes: physics sanity (properties, not fixed numbers),
determinism, resumable generation, the OOD split."""
import os

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco")

from torch_unisoma import validate_scene  # noqa: E402
from torch_unisoma.datasets import SimulatedScenes  # noqa: E402
from torch_unisoma.datasets.simulation import SceneSpec, Solid, Tool, run_scene  # noqa: E402
from torch_unisoma.datasets.simulation.families import FAMILIES, profile  # noqa: E402
from torch_unisoma.datasets.simulation.mesh import tube_mesh  # noqa: E402
from torch_unisoma.datasets.simulation.mujoco_run import SKIN  # noqa: E402

FAST = dict(steps=40, frames=5, progress=False, workers=1)


def plate(young, poisson=0.3, **kwargs):
    points, tets = tube_mesh((0.012, 0.012), 0.008, 0.004)
    bottom = np.nonzero(points[:, 2] < 1e-9)[0]
    return Solid("plate", points, tets, young, poisson, pinned=bottom, **kwargs)


def test_stiffer_material_deflects_less_under_the_same_force():
    deflection = []
    for young in (1e5, 2e5, 1e6):
        solid = plate(young)
        top = solid.points[:, 2] > 0.008 - 1e-9
        forces = np.zeros_like(solid.points)
        forces[top, 2] = -0.02
        solid.forces = forces
        out = run_scene(SceneSpec([solid], [], steps=120, frames=3))
        z = out["solids"]["plate"]["pos"][-1][top, 2]
        deflection.append(0.008 - z.mean())
    assert deflection[0] > deflection[1] > deflection[2] > 0
    # linear elasticity: deflection ~ 1/E
    assert deflection[0] / deflection[2] == pytest.approx(10, rel=0.3)


@pytest.mark.parametrize("scene", ["press", "grasp", "stamp", "layers"])
def test_no_solid_point_inside_a_tool_beyond_the_contact_skin(scene):
    family = FAMILIES[scene]
    spec, _ = family.build(np.random.default_rng(1), 0.004, family.profile, 60, 7, None)
    out = run_scene(spec)
    moved = False
    for solid in spec.solids:
        pos = out["solids"][solid.name]["pos"]
        assert np.isfinite(pos).all()
        moved |= bool(np.abs(pos[-1] - pos[0]).max() > 1e-4 or np.abs(pos[3] - pos[0]).max() > 1e-4)
        for tool in spec.tools:
            centres = out["tools"][tool.name]
            inner = np.asarray(tool.half) - SKIN
            inside = np.all(np.abs(pos - centres[:, None, :]) < inner, axis=-1)
            assert not inside.any(), f"{solid.name} points inside {tool.name} beyond the skin"
    assert moved, "the tools never touched the solids"


def test_plastic_keeps_a_dent_after_release_and_elastic_springs_back():
    dents = {}
    for name, yield_strain in (("elastic", None), ("plastic", 0.003)):
        solid = plate(1e8, yield_strain=yield_strain)
        top = solid.points[:, 2] > 0.008 - 1e-9
        half = (0.005, 0.005, 0.002)
        start = [0.0, 0.0, 0.008 + half[2] + 2 * SKIN + 5e-4]
        path = np.asarray(start)[None] + np.array([0, 0, -1.0])[None] * 0.0035 * profile("press_release", 150)[:, None]
        out = run_scene(SceneSpec([solid], [Tool("tool", half, path)], steps=150, frames=4))
        solid_out = out["solids"]["plate"]
        dents[name] = 0.008 - solid_out["pos"][-1][top, 2].min()
        dents[name + "_peeq"] = solid_out["peeq"][-1].max()
    assert dents["plastic"] > 5 * dents["elastic"]
    assert dents["plastic"] > 5e-4
    assert dents["elastic_peeq"] == 0 and dents["plastic_peeq"] > 0


def test_the_same_seed_gives_the_same_data_and_items_follow_the_contract(tmp_path):
    a = SimulatedScenes(str(tmp_path / "a"), "stamp", num_samples=2, seed=3, **FAST)
    b = SimulatedScenes(str(tmp_path / "b"), "stamp", num_samples=2, seed=3, **FAST)
    c = SimulatedScenes(str(tmp_path / "c"), "stamp", num_samples=2, seed=4, **FAST)
    assert torch.equal(a[1]["deformable"].y, b[1]["deformable"].y)
    assert not torch.equal(a[1]["deformable"].y, c[1]["deformable"].y)
    d = a[0]
    validate_scene(d, a.schema, a.in_channels, a.out_channels, require_edges=True)
    assert a.out_channels == 5 and [q.name for q in a.quantities] == ["displacement", "stress", "peeq"]
    # long-time target: the frame where the dies are furthest from their start
    assert a.target_frame(a.samples[0]) == 3


def test_rollout_items_and_trajectories(tmp_path):
    ds = SimulatedScenes(str(tmp_path), "layers", task="rollout", num_samples=2, **FAST)
    assert len(ds) == 2 * 4 and ds.schema.num_contacts == 6
    item = ds[5]
    assert int(item.trajectory) == 1 and int(item.frame) == 1
    torch.testing.assert_close(item["deformable"].pos + item["deformable"].y, ds[6]["deformable"].pos)
    assert len(ds.trajectory(0)) == 4


def test_generation_resumes_without_redoing_finished_samples(tmp_path):
    ds = SimulatedScenes(str(tmp_path), "grasp", num_samples=3, **FAST)
    paths = ds.sample_paths
    kept = os.stat(paths[0]).st_mtime_ns
    os.remove(paths[2])                                   # as if interrupted before the last sample
    with open(paths[2] + ".tmp123", "wb") as f:           # a half-written file left behind
        f.write(b"partial")
    again = SimulatedScenes(str(tmp_path), "grasp", num_samples=3, **FAST)
    assert os.stat(paths[0]).st_mtime_ns == kept
    assert torch.equal(again[2]["deformable"].y, ds[2]["deformable"].y)


def test_ood_split_separates_materials(tmp_path):
    train = SimulatedScenes(str(tmp_path), "press", split="train", num_samples=4, ood=True, **FAST)
    test = SimulatedScenes(str(tmp_path), "press", split="test", num_samples=4, ood=True, **FAST)
    e_train = [s["materials"]["plate"]["young"] for s in train.samples]
    e_test = [s["materials"]["plate"]["young"] for s in test.samples]
    threshold = np.exp(np.log(1e5) + 0.7 * (np.log(1e6) - np.log(1e5)))
    assert max(e_train) <= threshold <= min(e_test)


def test_every_point_is_given_its_solids_material(tmp_path):
    ds = SimulatedScenes(str(tmp_path), "stamp", split="train", num_samples=2, **FAST)
    assert ds.material_keys == ("young", "poisson", "yield")
    assert ds.in_channels["deformable"] == 6
    for i, sample in enumerate(ds.samples):
        data = ds[i]["deformable"]
        validate_scene(ds[i], ds.schema, ds.in_channels, ds.out_channels, require_edges=True)
        assert torch.equal(data.x[:, :3], data.pos)                 # the coordinates come first
        for o, name in enumerate(ds.schema.deformable):
            m = sample["materials"][name]
            rows = data.x[data.object_id == o, 3:]
            expected = torch.tensor([np.log(m["young"]), m["poisson"], m.get("yield", 0.0)], dtype=rows.dtype)
            assert torch.allclose(rows, expected.expand_as(rows))
    # the elastic rubber has no yield strain: its column is 0, the metal's is not
    rows = ds[0]["deformable"].x
    assert (rows[ds[0]["deformable"].object_id == 1, 5] == 0).all() and (rows[:, 5] > 0).any()
    # two samples of other materials differ in those columns alone
    assert not torch.equal(ds[0]["deformable"].x[:1, 3:], ds[1]["deformable"].x[:1, 3:])
    # rollout items carry them at every step
    press = SimulatedScenes(str(tmp_path), "press", task="rollout", num_samples=1, **FAST)
    assert press.material_keys == ("young", "poisson") and press[2]["deformable"].x.size(1) == 5
    plain = SimulatedScenes(str(tmp_path), "press", task="rollout", num_samples=1, materials=False, **FAST)
    assert plain.in_channels["deformable"] == 3
    assert torch.equal(plain[2]["deformable"].x, press[2]["deformable"].x[:, :3])


def test_unknown_scene_is_named(tmp_path):
    with pytest.raises(ValueError, match="scene must be one of"):
        SimulatedScenes(str(tmp_path), "squash")


def test_a_diverged_simulation_is_refused_naming_the_sample(tmp_path, monkeypatch):
    import torch_unisoma.datasets.simulated as simulated
    real = simulated.run_scene

    def diverging(spec):
        out = real(spec)
        out["solids"]["metal"]["stress"][3:] = np.nan         # stress blows up from frame 3
        return out

    monkeypatch.setattr(simulated, "run_scene", diverging)
    with pytest.raises(RuntimeError, match=r"stamp sample test #2 \(seed 5\).*'metal' stress.*frame 3"):
        simulated.simulate_sample("stamp", seed=5, split="test", index=2, cell=0.004, steps=40, frames=5,
                                  ood=False)
    with pytest.raises(RuntimeError, match="sample train #0"):
        SimulatedScenes(str(tmp_path), scene="stamp", split="train", num_samples=1, seed=0, **FAST)
    assert not [f for _, _, files in os.walk(tmp_path) for f in files if f.endswith(".pt")]


@pytest.mark.parametrize("workers", [1, 2])
def test_mujoco_warnings_come_once_per_split_with_their_counts(tmp_path, monkeypatch, workers):
    import warnings

    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # press train #2 at 40 steps is one of the samples stiff enough for MuJoCo to warn
        data = SimulatedScenes(str(tmp_path / "data"), scene="press", split="train", num_samples=3, seed=0,
                               **{**FAST, "workers": workers})
    mujoco_warnings = [str(w.message) for w in caught if "MuJoCo" in str(w.message)]
    assert len(mujoco_warnings) == 1, mujoco_warnings
    assert mujoco_warnings[0].startswith("MuJoCo warned while simulating press (train): 'Flex stiffness is "
                                         "too ill-conditioned for the effective-metric block preconditioner' "
                                         "in 1 of 3 samples; 'Inertia matrix is too close to singular' in 1 of 3")
    assert [bool(s["solver_warnings"]) for s in data.samples] == [False, False, True]
    assert not os.path.exists(tmp_path / "MUJOCO_LOG.TXT")
    with warnings.catch_warnings(record=True) as caught:      # read from the cache: nothing simulated, no warning
        warnings.simplefilter("always")
        SimulatedScenes(str(tmp_path / "data"), scene="press", split="train", num_samples=3, seed=0, **FAST)
    assert not [w for w in caught if "MuJoCo" in str(w.message)]
