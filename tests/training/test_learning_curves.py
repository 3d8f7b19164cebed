r"""``benchmarks/learning_curves.py``: both recipes trained on a tiny FE family under a
wall-clock budget, each with its own settings, drawn and compared in the figures it writes."""
import json
import pathlib

import pytest

from helpers import benchmark_module

FAMILY = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "fe_indent_tiny"
curves = benchmark_module("learning_curves")


def test_both_recipes_train_on_their_own_settings_and_are_compared(tmp_path, monkeypatch):
    out = tmp_path / "curves"
    monkeypatch.setattr("sys.argv", [
        "learning_curves.py", "--problem", "fe", "--manifest", str(FAMILY / "runs.toml"), "--budget", "3",
        "--seeds", "0", "--out", str(out), "--set", f"data.cache={tmp_path / 'processed'}",
        "model.hidden_channels=16", "model.num_slices=4", "model.heads=2"])
    curves.main()
    figures = json.loads((out / "curves.json").read_text())
    assert [r["recipe"] for r in figures["runs"]] == ["paper", "small-data"]
    settings = {r: json.loads((out / r / "seed0" / "config.json").read_text())["train"] for r in curves.RECIPES}
    assert settings["paper"]["recipe"] == "paper" and settings["small-data"]["recipe"] == "small-data"
    assert all(s["select_on"] == ["displacement"] and s["budget"] == 3 for s in settings.values())
    for run in figures["runs"]:
        assert run["curve"] and all("displacement" in p["metrics"]["block"] for p in run["curve"])
    paper, small = (figures["recipes"][r]["block"] for r in curves.RECIPES)
    assert figures["ratio"]["block"]["best"] == pytest.approx(small["best_mean"] / paper["best_mean"])
    assert (out / "report.md").exists() and (out / "error_vs_time.png").stat().st_size > 0
    # run again: the finished runs are kept, not trained anew
    stamp = (out / "paper" / "seed0" / "result.json").stat().st_mtime_ns
    curves.main()
    assert (out / "paper" / "seed0" / "result.json").stat().st_mtime_ns == stamp


def test_the_fe_problem_needs_its_manifest():
    with pytest.raises(SystemExit, match="--manifest"):
        curves.problem_overrides("fe", None)
