r"""An ensemble's spread: its mean and standard deviation where they are known, and the
calibration measures on errors whose distribution is known."""
import pytest
import torch
from torch import nn

from torch_unisoma.data import Quantity
from torch_unisoma.training import Calibration, Ensemble
from torch_unisoma.training.ensemble import spearman


class Offset(nn.Module):
    r"""A member that predicts the scene's targets shifted by ``shift``."""

    def __init__(self, shift: float) -> None:
        super().__init__()
        self.shift = shift

    def predict(self, data):
        return data["deformable"].y + self.shift


class Scene(dict):
    def __init__(self, y):
        super().__init__(deformable=type("Store", (), {"y": y})())


def test_the_mean_and_spread_of_members_whose_offsets_are_known():
    y = torch.randn(50, 4)
    ensemble = Ensemble([Offset(-0.3), Offset(0.0), Offset(0.3), Offset(0.6)])
    mean, spread = ensemble.predict_with_spread(Scene(y))
    assert torch.allclose(mean, y + 0.15, atol=1e-6)
    expected = torch.tensor([-0.3, 0.0, 0.3, 0.6]).std()          # the sample standard deviation, K - 1
    assert torch.allclose(spread, expected.expand_as(y), atol=1e-6)
    assert torch.equal(ensemble.predict(Scene(y)), mean)
    with pytest.raises(ValueError, match="at least 2 members"):
        Ensemble([Offset(0.0)])


@pytest.mark.parametrize("claimed, inside", [(1.0, 0.9545), (0.5, 0.6827), (2.0, 0.99994)])
def test_the_share_within_two_sigma_is_the_gaussian_one_for_the_spread_claimed(claimed, inside):
    g = torch.Generator().manual_seed(0)
    n = 40000
    sigma = 0.1 + torch.rand(n, 1, generator=g)                     # each node its own, known, error scale
    y = torch.randn(n, 1, generator=g)
    pred = y + sigma * torch.randn(n, 1, generator=g)
    calibration = Calibration(["plate"], [Quantity("stress", (0,))])
    calibration.update(pred, claimed * sigma, y, torch.zeros(n, dtype=torch.long))
    assert calibration.result()["plate"]["stress"]["within_2sigma"] == pytest.approx(inside, abs=0.006)


def test_the_rank_correlation_follows_whether_a_larger_spread_marks_a_larger_error():
    g = torch.Generator().manual_seed(1)
    a = torch.rand(30, generator=g)
    assert spearman(a, 3 * a + 1) == pytest.approx(1.0)
    assert spearman(a, -a) == pytest.approx(-1.0)
    assert abs(spearman(a, torch.rand(30, generator=g))) < 0.4
    # across scenes of one batch: the scene with the larger spread has the larger error
    scales = torch.tensor([0.1, 0.2, 0.4, 0.8])
    batch = torch.arange(4).repeat_interleave(100)
    y = 1 + torch.rand(400, 1, generator=g)
    pred = y + scales[batch, None] * torch.randn(400, 1, generator=g).sign()
    calibration = Calibration(["plate"], [Quantity("stress", (0,))])
    calibration.update(pred, scales[batch, None].expand(400, 1), y, torch.zeros(400, dtype=torch.long), batch)
    result = calibration.result()["plate"]["stress"]
    assert result["rank_correlation"] == pytest.approx(1.0) and result["within_2sigma"] == 1.0


class Known(nn.Module):
    r"""A member that predicts the targets, a noise common to every member (``err``: the
    ensemble's true error) and its own offset (the members' spread)."""

    def __init__(self, offset: float) -> None:
        super().__init__()
        self.offset = offset

    def predict(self, data):
        return data["deformable"].y + data["deformable"].err + self.offset


class Scenes(list):
    quantities = (Quantity("stress", (0,)),)
    schema = type("Schema", (), {"deformable": ["plate"]})()


def scenes(count: int, error_scale: float, seed: int) -> Scenes:
    from torch_geometric.data import HeteroData
    g = torch.Generator().manual_seed(seed)
    out = Scenes()
    for _ in range(count):
        data = HeteroData()
        data["deformable"].y = torch.randn(200, 1, generator=g)
        data["deformable"].err = error_scale * torch.randn(200, 1, generator=g)
        data["deformable"].object_id = torch.zeros(200, dtype=torch.long)
        out.append(data)
    return out


def test_calibration_on_validation_scenes_scales_an_overconfident_spread_to_the_coverage_asked():
    # the members' spread is 0.1, their common error three times it: raw, 2 sigma holds P(|Z| < 2/3)
    members = [Known(-0.1 / 2 ** 0.5), Known(0.1 / 2 ** 0.5)]
    ensemble = Ensemble(members)

    def within(ensemble, test):
        calibration = Calibration(["plate"], Scenes.quantities)
        for data in test:
            mean, spread = ensemble.predict_with_spread(data)
            calibration.update(mean, spread, data["deformable"].y, data["deformable"].object_id)
        return calibration.result()["plate"]["stress"]["within_2sigma"]

    test = scenes(40, 0.3, seed=2)
    assert within(ensemble, test) == pytest.approx(0.495, abs=0.02) and not ensemble.calibrated
    scales = ensemble.calibrate(scenes(40, 0.3, seed=1))               # other scenes than the test's
    assert scales["plate"]["stress"] == pytest.approx(3 * 1.96 / 2, rel=0.04) and ensemble.calibrated
    assert within(ensemble, test) == pytest.approx(0.95, abs=0.01)
    assert "plate stress x2.9" in repr(ensemble)
    with pytest.raises(ValueError, match="coverage"):
        ensemble.calibrate(test, coverage=1.0)


def test_each_solid_gets_its_own_scale_where_their_errors_differ():
    from torch_geometric.data import HeteroData

    class TwoSolids(list):
        quantities = (Quantity("stress", (0,)),)
        schema = type("Schema", (), {"deformable": ["tube", "insert"]})()

    def scenes(seed):
        g = torch.Generator().manual_seed(seed)
        out = TwoSolids()
        for _ in range(20):
            data = HeteroData()
            object_id = torch.arange(2).repeat_interleave(100)
            data["deformable"].y = torch.randn(200, 1, generator=g)
            data["deformable"].err = torch.tensor([0.1, 0.4])[object_id, None] * torch.randn(200, 1, generator=g)
            data["deformable"].object_id = object_id
            out.append(data)
        return out

    ensemble = Ensemble([Known(-0.1 / 2 ** 0.5), Known(0.1 / 2 ** 0.5)])        # a spread of 0.1 on both
    scales = ensemble.calibrate(scenes(0))
    assert scales["tube"]["stress"] == pytest.approx(0.98, rel=0.08)             # 1.96 sigma / 2 of an error of 0.1
    assert scales["insert"]["stress"] == pytest.approx(3.92, rel=0.08)
    data = scenes(1)[0]
    _, spread = ensemble.predict_with_spread(data)
    torch.testing.assert_close(spread[:100], torch.full((100, 1), 0.1 * scales["tube"]["stress"]), rtol=1e-5, atol=0)


class Gaussian(nn.Module):
    r"""A member with a spread head: it predicts the targets shifted by ``offset`` and
    says it expects an error of ``sigma``."""
    spread_head = True

    def __init__(self, offset: float, sigma: float) -> None:
        super().__init__()
        self.offset, self.sigma = offset, sigma

    def predict(self, data):
        return data["deformable"].y + self.offset

    def predict_gaussian(self, data):
        y = data["deformable"].y
        return y + self.offset, torch.full_like(y, self.sigma)


def test_members_with_heads_add_what_each_expects_to_miss_to_how_much_they_disagree():
    y = torch.randn(30, 2)
    ensemble = Ensemble([Gaussian(-0.2, 0.3), Gaussian(0.2, 0.4)])
    mean, spread = ensemble.predict_with_spread(Scene(y))
    torch.testing.assert_close(mean, y)
    expected = ((0.3 ** 2 + 0.4 ** 2) / 2 + torch.tensor([-0.2, 0.2]).var()) ** 0.5   # the law of total variance
    torch.testing.assert_close(spread, torch.full_like(y, float(expected)))
    # one member with a head is an ensemble of one: its own spread, no disagreement term
    mean, spread = Ensemble([Gaussian(0.1, 0.25)]).predict_with_spread(Scene(y))
    torch.testing.assert_close(spread, torch.full_like(y, 0.25))
    torch.testing.assert_close(mean, y + 0.1)
    # beside members without one, the head's variance counts as its share of the mean
    mean, spread = Ensemble([Gaussian(0.0, 0.4), Offset(0.0)]).predict_with_spread(Scene(y))
    torch.testing.assert_close(spread, torch.full_like(y, (0.4 ** 2 / 2) ** 0.5))


def test_a_quantity_a_solid_does_not_have_has_no_spread_to_judge():
    y = torch.rand(20, 2) + 0.5
    y[10:, 1] = 0                                   # the insert (object 1) has no PEEQ
    object_id = torch.arange(2).repeat_interleave(10)
    calibration = Calibration(["tube", "insert"], [Quantity("stress", (0,)), Quantity("peeq", (1,))])
    calibration.update(y + 0.1, torch.full_like(y, 0.1), y, object_id)
    result = calibration.result()
    assert set(result["tube"]) == {"stress", "peeq"} and set(result["insert"]) == {"stress"}
