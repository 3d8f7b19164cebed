r"""Checkpoints written by an earlier version of the package (commit 8b58a01, before the
layers took ``index``; made by ``tests/fixtures/checkpoints-8b58a01/make.py``) load and
give the outputs they gave then."""
from pathlib import Path

import pytest
import torch

from helpers import STAMP, scene
from torch_unisoma.training import predictor_from_checkpoint

FIXTURES = Path(__file__).parents[1] / "fixtures" / "checkpoints-8b58a01"


@pytest.mark.parametrize("model", ["unisoma", "meshgraphnet", "graphsage"])
@pytest.mark.parametrize("fast", [True, False], ids=["fast", "readable"])
def test_a_checkpoint_of_the_earlier_version_loads_and_predicts_the_same(model, fast):
    predictor, payload = predictor_from_checkpoint(str(FIXTURES / f"{model}.pt"), schema=STAMP)
    assert "fast" not in payload["config"]                     # written before the option existed
    if not fast:
        for module in predictor.modules():
            if hasattr(module, "fast"):
                module.fast = None
    expected = torch.load(FIXTURES / "expected.pt")[model]
    torch.testing.assert_close(predictor.predict(scene(STAMP, seed=0)), expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("model", ["unisoma", "meshgraphnet", "graphsage"])
def test_a_run_of_the_earlier_version_can_be_resumed(model):
    # settings newer than the checkpoint (fast, memory, ...) are missing from it, not different
    from torch_unisoma.training.checkpoint import check_same_model

    predictor, payload = predictor_from_checkpoint(str(FIXTURES / f"{model}.pt"), schema=STAMP)
    assert set(predictor.model.config()) >= set(payload["config"])      # unisoma: strictly more
    check_same_model(payload, predictor.model, f"{model}.pt")
