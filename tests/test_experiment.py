r"""``experiment.finished_run``: a finished run is reused only by the settings and the code
that trained it; any other is moved aside, so that the new run starts afresh."""
import json

from torch_unisoma.experiment import finished_run
from torch_unisoma.utils import code_fingerprint


def finished(folder, config, code):
    folder.mkdir(parents=True)
    (folder / "last.pt").write_bytes(b"weights")
    result = {"model": "unisoma", "steps": 7, "config": dict(config, train=dict(config["train"], device="cpu"))}
    if code is not None:
        result["code"] = code
    (folder / "result.json").write_text(json.dumps(result))


def config_in(folder, budget=50.0):
    return {"out": str(folder), "model": {"name": "unisoma"}, "train": {"budget": budget, "device": "auto",
                                                                       "select_on": ("displacement",)}}


def test_a_run_of_these_settings_and_this_code_is_reused(tmp_path):
    folder = tmp_path / "seed0"
    finished(folder, config_in(folder), code_fingerprint())
    said = []
    assert finished_run(config_in(folder), said.append)["steps"] == 7   # device "auto" resolved to "cpu" there
    assert said == [] and (folder / "last.pt").exists()


def test_a_run_of_other_code_or_settings_is_moved_aside(tmp_path):
    for name, code, budget, why in [("old", "0123456789abcdef", 50.0, "another version of torch_unisoma"),
                                    ("unrecorded", None, 50.0, "code unrecorded"),
                                    ("budget", code_fingerprint(), 20.0, "other settings")]:
        folder = tmp_path / name
        finished(folder, config_in(folder, budget), code)
        said = []
        assert finished_run(config_in(folder), said.append) is None
        assert not folder.exists() and (tmp_path / f"{name}.stale" / "last.pt").read_bytes() == b"weights"
        assert len(said) == 1 and why in said[0] and f"{name}.stale" in said[0]


def test_nothing_finished_is_nothing_to_reuse(tmp_path):
    assert finished_run(config_in(tmp_path / "none")) is None
    assert not (tmp_path / "none.stale").exists()
