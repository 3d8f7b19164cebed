r"""Errors an engineer reads: the displacement's own error in the data's units, the
peaks, and the convergence verdict."""
import math

import numpy as np
import pytest
import torch

from cae_runs import write_runs
from helpers import benchmark_module
from torch_unisoma.datasets import FileRuns, Quantity
from torch_unisoma.training import evaluate
from torch_unisoma.training.convergence import verdict
from torch_unisoma.data.units import unit_name
from torch_unisoma.training.engineering import EngineeringErrors, is_paper_metric

QUANTITIES = (Quantity("displacement", (0, 1, 2)), Quantity("S", (3,)))


def scenes():
    r"""Two scenes of one solid with 4 points each: targets [8, 4], object ids, batch."""
    g = torch.Generator().manual_seed(0)
    target = torch.randn(8, 4, generator=g, dtype=torch.float64)
    return target, torch.zeros(8, dtype=torch.long), torch.arange(2).repeat_interleave(4)


def errors(pred, target, object_id, batch, scale=None):
    e = EngineeringErrors(["plate"], QUANTITIES)
    e.update(pred, target, object_id, batch, scale)
    return e.result()


def test_a_perfect_prediction_scores_zero_and_doing_nothing_scores_one():
    target, object_id, batch = scenes()
    mean, median = errors(target.clone(), target, object_id, batch)
    assert all(v == 0 for v in mean["plate"].values()) and all(v == 0 for v in median["plate"].values())
    still = target.clone()
    still[:, :3] = 0
    mean, _ = errors(still, target, object_id, batch)
    assert mean["plate"]["displacement"] == pytest.approx(1.0) and mean["plate"]["displacement_peak"] == pytest.approx(1.0)
    assert mean["plate"]["displacement_max"] == pytest.approx(float(target[:, :3].norm(dim=1).max()))


def test_the_largest_nodal_error_is_in_the_data_units_and_the_pooled_error_is_over_every_node():
    target, object_id, batch = scenes()
    pred = target.clone()
    pred[5, :3] += torch.tensor([3e-4, 0.0, -4e-4], dtype=torch.float64)      # 0.5 mm at one node, in metres
    mean, median = errors(pred, target, object_id, batch, scale=torch.tensor([1e-3, 1e-3]))
    assert mean["plate"]["displacement_max"] == pytest.approx(0.5)            # mm
    assert median["plate"]["displacement_max"] == pytest.approx(0.25)         # scenes 0.0 and 0.5: their median
    expected = math.sqrt(25e-8 / float(target[:, :3].square().sum()))
    assert mean["plate"]["displacement"] == pytest.approx(expected)


def test_the_error_at_the_peak_is_where_the_target_peaks():
    target, object_id, batch = scenes()
    peak = int(target[:4, 3].abs().argmax())
    elsewhere = (peak + 1) % 4
    pred = target.clone()
    pred[elsewhere, 3] += 10.0                                       # a miss away from the peak: not counted
    assert errors(pred, target, object_id, batch)[0]["plate"]["S_at_peak"] == 0
    pred = target.clone()
    pred[peak, 3] += 0.1 * target[peak, 3].abs()                     # 10 % off at the peak of scene 0
    mean, _ = errors(pred, target, object_id, batch)
    assert mean["plate"]["S_at_peak"] == pytest.approx(0.05)         # the mean over the two scenes


class Offset:
    r"""Predicts every target plus a fixed offset (metres for the displacement)."""

    def __init__(self, offset):
        self.offset = torch.as_tensor(offset, dtype=torch.float32)

    def predict(self, data):
        return data["deformable"].y + self.offset


def test_evaluate_reports_them_beside_the_paper_metrics_in_the_files_units(tmp_path):
    test = FileRuns(write_runs(str(tmp_path), 4, 3), "test", progress=False)
    result = evaluate(Offset([1e-4, 1e-4, 1e-4, 0.0]), test)
    assert result["units"] == "mm"
    plate = result["metrics"]["plate"]
    assert list(plate) == ["displacement", "displacement_max", "displacement_peak", "geometry", "S", "S_at_peak"]
    assert plate["displacement_max"] == pytest.approx(0.1 * math.sqrt(3), rel=1e-4)    # 0.1 mm per component
    assert plate["S"] == 0 and plate["S_at_peak"] == 0
    # the mean error (what best.pt is chosen on by default) is the paper's metrics only
    assert result["error"] == pytest.approx((plate["geometry"] + plate["S"]) / 2)
    assert [k for k in plate if is_paper_metric(k)] == ["geometry", "S"]


def test_unit_names():
    assert unit_name(1e-3) == "mm" and unit_name(1.0) == "m" and unit_name(0.0254) == "in"
    assert unit_name(0.5) == "× 0.5 m"


def test_the_verdict_tells_a_falling_curve_from_a_flat_and_a_rising_one():
    rng = np.random.default_rng(0)
    t = np.linspace(10, 600, 30)
    noise = lambda: np.exp(0.02 * rng.standard_normal(len(t)))  # noqa: E731
    falling = verdict(list(zip(t, 0.5 * np.exp(-t / 300) * noise())))
    assert falling["verdict"] == "still improving" and "a larger --budget" in falling["text"]
    assert falling["change_per_100s"] < 0
    flat = verdict(list(zip(t, 0.1 * noise())))
    assert flat["verdict"] == "flat"
    rising = verdict(list(zip(t, 0.1 * np.exp(np.maximum(t - 400, 0) / 200) * noise())))
    assert rising["verdict"] == "rising"
    assert verdict([(1, 0.5), (2, 0.4), (3, 0.3)])["verdict"] == "too few evaluations"
    assert verdict(list(zip(t, np.full(len(t), np.nan))))["verdict"] == "too few evaluations"


def test_the_verdict_sees_a_short_curve_that_bends_and_still_falls():
    # seven evaluations in 50 s, as in make demo: a power law falls fast and then less fast.
    # The spread of the step-to-step changes counted that bend as noise and called it flat.
    t = np.arange(1, 8) * 7.0
    jitter = np.array([1.0, 1.01, 0.99, 1.005, 0.995, 1.01, 0.99])
    bending = verdict(list(zip(t, 0.9 * (t / 7) ** -0.6 * jitter)))
    assert bending["verdict"] == "still improving", bending["text"]
    assert -0.2 < bending["change_last_fifth"] < -0.05 and "over its last 14 s" in bending["text"]


@pytest.mark.parametrize("n", [5, 6, 8, 12])
def test_the_verdict_rarely_calls_noise_a_trend(n):
    # with five evaluations the noise rests on two residuals: the threshold is Student's, not 2
    rng = np.random.default_rng(n)
    t = np.linspace(8, 50, n)
    alarms = sum(verdict(list(zip(t, 0.3 * np.exp(0.03 * rng.standard_normal(n)))))["verdict"] != "flat"
                 for _ in range(200))
    assert alarms <= 20


def test_a_peak_that_is_the_tools_prescribed_motion_is_left_out_and_named():
    target, object_id, batch = scenes()
    peaks = target[:, :3].norm(dim=1).view(2, 4).amax(dim=1)                   # each scene's true peak
    still = target.clone()
    still[:, :3] = 0
    for motion, set_by in ((peaks * (1 + 5e-4), True), (peaks * torch.tensor([1.0, 1.1], dtype=torch.float64), False),
                           (None, False)):
        e = EngineeringErrors(["plate"], QUANTITIES)
        e.update(still, target, object_id, batch, motion=motion)
        mean, median = e.result()
        assert ("displacement_peak" not in mean["plate"]) == set_by == ("displacement_peak" not in median["plate"])
        assert e.set_by_motion == (["plate"] if set_by else [])
        assert mean["plate"]["displacement"] == pytest.approx(1.0)             # the field's error is kept
    # in the data's units: a motion in metres against peaks in mm compares once scaled
    e = EngineeringErrors(["plate"], QUANTITIES)
    e.update(still, target, object_id, batch, scale=torch.tensor([1e-3, 1e-3], dtype=torch.float64), motion=peaks)
    e.result()
    assert e.set_by_motion == ["plate"]


def test_the_reference_regressors_errors_are_pooled_over_nodes_with_the_median_over_runs():
    reference = benchmark_module("fe_reference")
    y_small, y_large = torch.ones(4, 3) / 2, torch.ones(4, 3) * 5                 # |y|^2: 3 and 300
    runs = [(2 * y_small, y_small), (y_large, y_large)]                           # ratios 1 and 0
    pooled, median = reference.errors(torch.nn.Identity(), runs, torch.zeros(3), torch.ones(3), torch.ones(3))
    assert pooled == pytest.approx(math.sqrt(3 / 303)) and median == pytest.approx(0.5)
