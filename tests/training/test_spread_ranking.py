r"""``benchmarks/spread_ranking.py``: the parts it scores each candidate spread with, each
checked on a case whose answer is known, and the whole run on the tiny FE family."""
import math
import pathlib

import pytest
import torch

from helpers import benchmark_module
from test_rom import QUANTITIES, SCHEMA, scenes

from torch_unisoma.training import ReducedOrderModel
from torch_unisoma.training.ensemble import spearman

FAMILY = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "fe_indent_tiny"
ranking = benchmark_module("spread_ranking")


def test_members_that_order_the_runs_alike_agree_and_opposite_ones_disagree():
    error = torch.rand(12, generator=torch.Generator().manual_seed(0))
    assert ranking.seed_agreement(torch.stack([error, 2 * error, error + 1], 1)) == pytest.approx(1.0)
    assert ranking.seed_agreement(torch.stack([error, -error], 1)) == pytest.approx(-1.0)
    assert math.isnan(ranking.seed_agreement(error[:, None]))        # one member: nothing to agree with


def test_the_refit_learns_where_the_residuals_are_large_and_its_pull_keeps_the_weights():
    g = torch.Generator().manual_seed(0)
    features = torch.rand(4000, 3, generator=g)
    true_sigma = 0.05 + features[:, :1]                              # the residual's spread rises with feature 0
    residual = true_sigma * torch.randn(4000, 1, generator=g)
    weight, bias = torch.zeros(1, 3), torch.zeros(1)
    w, b = ranking.refit_spread(features, residual, weight, bias, lam=0.0, steps=800, lr=1e-2)
    sigma = torch.nn.functional.softplus(features @ w.T + b)
    assert spearman(sigma[:, 0], true_sigma[:, 0]) > 0.9
    assert w[0, 0] > 5 * w[0, 1:].abs().max()                       # on the feature that carries it
    held, _ = ranking.refit_spread(features, residual, weight, bias, lam=1e3, steps=800, lr=1e-2)
    assert held.abs().max() < 0.1 * w.abs().max()


def test_the_rom_is_surer_at_its_training_designs_than_far_from_them():
    pytest.importorskip("sklearn")
    train, val = scenes(12, 0), scenes(4, 1)
    rom = ReducedOrderModel.fit(train, val, SCHEMA, QUANTITIES, modes=(1, 2), kernels=("rbf",))
    near = ranking.rom_spread(rom, train[0])
    far = train[0].clone()
    far["load"].x[:, 5] = -2.0                                        # more than ten times the deepest training punch
    spread = ranking.rom_spread(rom, far)
    assert near.shape == spread.shape == train[0]["deformable"].y.shape
    assert torch.isfinite(spread).all() and (spread >= 0).all()
    assert spread.norm() > 3 * near.norm()


def test_the_symmetry_spread_is_zero_for_an_equivariant_predictor_and_not_for_one_fixed_in_its_frame():
    scene = scenes(1, 0)[0]
    assert len(ranking.SYMMETRIES) == 8 and len({tuple(m.flatten().tolist()) for m in ranking.SYMMETRIES}) == 8
    for m in ranking.SYMMETRIES:                                      # each an orthogonal map
        assert torch.allclose(m @ m.T, torch.eye(2, dtype=m.dtype))
    # the targets are what an exact predictor gives: they turn with the scene, so they map back unchanged
    exact = ranking.symmetry_spread(lambda s: s["deformable"].y, scene)
    assert exact.shape == scene["deformable"].y.shape and exact.abs().max() < 1e-10
    # one that answers in its own frame: the horizontal displacement averages out over the maps
    fixed = scene["deformable"].y.clone()
    fixed[:, :2] = torch.tensor([1.0, 0.0])
    spread = ranking.symmetry_spread(lambda s: fixed, scene)
    assert torch.allclose(spread[:, :2], torch.full_like(spread[:, :2], 4 / 7, dtype=torch.float64))
    assert spread[:, 2:].abs().max() < 1e-10                          # heights and scalars do not turn


def test_the_benchmark_scores_every_candidate_on_a_trained_ensemble(tmp_path, monkeypatch):
    pytest.importorskip("sklearn")
    curves = benchmark_module("learning_curves")
    out = tmp_path / "curves"
    monkeypatch.setattr("sys.argv", [
        "learning_curves.py", "--problem", "fe", "--manifest", str(FAMILY / "runs.toml"), "--budget", "2",
        "--recipes", "small-data", "--seeds", "0", "1", "--out", str(out), "--set",
        f"data.cache={tmp_path / 'processed'}", "train.spread_head=true", "model.hidden_channels=16",
        "model.num_slices=4", "model.heads=2"])
    curves.main()
    figures = ranking.measure(str(out / "small-data"), wide=str(FAMILY / "runs.toml"))
    assert len(figures["checkpoints"]) == 2 and "POD + GP" in figures["rom"]
    for split in ("test", "wide"):
        for quantity in ("displacement", "MISES"):
            f = figures["splits"][split][quantity]
            assert f["runs"] == 1 and math.isfinite(f["error"])
            assert set(f["rank correlation with the error"]) >= {"mixture", "heads", "ROM's GP spread", "best + last",
                                                                 "symmetry disagreement", "latent distance"}
            # one test run: no ranking to judge, and the benchmark says so rather than inventing one
            assert all(math.isnan(r) for r in f["rank correlation with the error"].values())
