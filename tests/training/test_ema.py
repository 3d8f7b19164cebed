r"""train.ema: the moving average of the weights is what a run evaluates and keeps in its
checkpoints, and a resumed run continues it exactly."""
import pytest
import torch
from torch import nn

from torch_unisoma.training import TrainConfig, Trainer, build_predictor, predictor_from_checkpoint
from torch_unisoma.training.ema import WeightAverage

CONFIG = dict(batch_size=2, progress=False, seed=1, threads=torch.get_num_threads())   # bit-exact resumes


def small(train):
    return build_predictor("unisoma", train, dict(hidden_channels=16, num_slices=4, heads=2, mlp_ratio=2), seed=0)


def test_the_average_follows_the_weights_with_a_short_memory_first():
    layer = nn.Linear(2, 1)
    with torch.no_grad():
        layer.weight.fill_(0.0)
        layer.bias.fill_(0.0)
    average = WeightAverage(layer, decay=0.99)
    with torch.no_grad():
        layer.weight.fill_(1.0)
    average.update(layer)                    # d_1 = min(0.99, 2 / 11)
    d1 = 2 / 11
    torch.testing.assert_close(average.shadow["weight"], torch.full((1, 2), 1 - d1))
    with torch.no_grad():
        layer.weight.fill_(3.0)
    average.update(layer)                    # d_2 = 3 / 12
    d2 = 3 / 12
    torch.testing.assert_close(average.shadow["weight"], torch.full((1, 2), d2 * (1 - d1) + (1 - d2) * 3.0))
    assert average.shadow["bias"].item() == 0.0
    with average.applied(layer):
        torch.testing.assert_close(layer.weight, average.shadow["weight"])
    assert torch.equal(layer.weight, torch.full((1, 2), 3.0))        # its own weights back
    with pytest.raises(ValueError, match=r"decay must be in \(0, 1\), got 1"):
        WeightAverage(layer, 1)


def test_checkpoints_hold_the_average_and_evaluation_scores_it(press, tmp_path):
    train, evaluation = press
    predictor = small(train)
    trainer = Trainer(predictor, train, evaluation, TrainConfig(epochs=2, ema=0.9, **CONFIG), out_dir=str(tmp_path))
    trainer.train()
    payload = torch.load(tmp_path / "last.pt", weights_only=False)
    averaged = trainer.average.shadow
    key = next(iter(averaged))
    torch.testing.assert_close(payload["state_dict"][key], averaged[key], rtol=0, atol=0)
    torch.testing.assert_close(payload["progress"]["trained_state_dict"][key], predictor.state_dict()[key],
                               rtol=0, atol=0)
    assert not torch.equal(averaged[key], predictor.state_dict()[key])
    # the last evaluation scored the averaged weights: a predictor from last.pt scores the same
    loaded, _ = predictor_from_checkpoint(str(tmp_path / "last.pt"))
    with trainer.average.applied(predictor):
        expected = trainer.evaluate_error()[0]
    trainer.predictor = loaded
    assert trainer.evaluate_error()[0] == pytest.approx(expected, rel=1e-6)


def test_a_resumed_run_continues_the_average_exactly(press, tmp_path):
    train, evaluation = press
    settings = TrainConfig(epochs=4, ema=0.9, **CONFIG)
    straight = Trainer(small(train), train, evaluation, settings, out_dir=str(tmp_path / "a"))
    straight.train()

    def interrupt(message):
        if message.startswith("epoch 3:"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        Trainer(small(train), train, evaluation, settings, out_dir=str(tmp_path / "b"), log=interrupt).train()
    resumed = Trainer(small(train), train, evaluation, settings, out_dir=str(tmp_path / "b")).resume()
    resumed.train()
    for name, value in straight.average.shadow.items():
        torch.testing.assert_close(resumed.average.shadow[name], value, rtol=0, atol=0, msg=name)
    for name, value in straight.predictor.state_dict().items():
        torch.testing.assert_close(resumed.predictor.state_dict()[name], value, rtol=0, atol=0, msg=name)


def test_the_setting_is_checked():
    assert TrainConfig().ema == 0.0 and TrainConfig(ema=0.99).ema == 0.99
    with pytest.raises(ValueError, match=r"ema must be a decay in \[0, 1\) \(0: no average\), got 1.5"):
        TrainConfig(ema=1.5)
