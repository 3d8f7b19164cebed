import os

import pytest

from torch_unisoma import ops
from torch_unisoma.cli import main
from torch_unisoma.smoke import smoke_run


def test_smoke_run_loss_falls():
    losses = smoke_run(steps=40, num_scenes=8, log=None)    # 20 epochs of 2 steps, through the Trainer
    assert len(losses) == 20
    assert sum(losses[-3:]) / 3 < 0.8 * sum(losses[:3]) / 3


def test_info_command_reports_the_ops_path(capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "torch_scatter" in out and "torch_cluster" in out
    with ops.use_pure_torch():
        assert main(["info"]) == 0
    assert "ops path: pure torch (forced" in capsys.readouterr().out


def test_ops_path_names_the_missing_extension_and_the_extra(monkeypatch):
    monkeypatch.setattr(ops, "HAS_TORCH_CLUSTER", False)
    with ops.use_pure_torch(False):
        path = ops.active_path()
    assert "pure torch for torch-cluster" in path and "[fast]" in path


@pytest.mark.skipif(os.environ.get("TORCH_UNISOMA_REQUIRE_EXTENSIONS") != "1",
                    reason="only where the extensions are meant to be installed (CI)")
def test_compiled_extensions_are_in_use():
    assert ops.HAS_TORCH_SCATTER and ops.HAS_TORCH_CLUSTER


def test_random_scenes_example_runs(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).parents[1] / "examples" / "random_scenes.py"
    done = subprocess.run([sys.executable, str(script), "--steps", "3"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "step   1" in done.stdout


def test_overrides_listed_after_one_set_are_named_with_the_way_to_give_them(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["train", "--set", "train.epochs=2", "train.seed=1", "out='x'"])
    said = capsys.readouterr().err
    assert exit_.value.code == 2 and "unrecognized arguments: train.seed=1 out='x'" in said
    assert "each override takes its own --set: --set train.seed=1 --set out='x'" in said


@pytest.mark.parametrize("command", ["evaluate", "rollout", "predict"])
def test_commands_on_a_checkpoint_refuse_training_flags_they_would_ignore(command, capsys):
    # the checkpoint rebuilds its own model: --epochs or --model there would silently do nothing
    extra = ["RUN", "--vtu", "out"] if command == "predict" else []
    with pytest.raises(SystemExit) as exit_:
        main([command, "--checkpoint", "best.pt", "--epochs", "3"] + extra)
    assert exit_.value.code == 2 and "unrecognized arguments: --epochs" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([command, "--help"])
    shown = capsys.readouterr().out
    assert "--device" in shown and "--set" in shown and "--model" not in shown and "--lr" not in shown
