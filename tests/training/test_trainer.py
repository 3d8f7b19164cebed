import os
import signal

import pytest
import torch
from torch_geometric.loader import DataLoader

from torch_unisoma.training import (NonFiniteLossError, TrainConfig, Trainer, TrainingInterrupted, TrivialPredictor,
                                    build_predictor, evaluate, evaluate_rollout, predictor_from_checkpoint)

SMALL = dict(hidden_channels=16, num_slices=4, heads=2, mlp_ratio=2)
# a fixed thread count: with 'auto' a busy box changes it mid-run, and the rounding with it,
# and the resume tests compare weights bit for bit
CONFIG = dict(batch_size=2, progress=False, seed=1, threads=torch.get_num_threads())


def small(train, model="unisoma"):
    kwargs = SMALL if model == "unisoma" else dict(hidden_channels=16, num_layers=2)
    return build_predictor(model, train, kwargs, seed=0)


def weights(predictor):
    return {k: v.clone() for k, v in predictor.state_dict().items()}


def test_resume_reaches_the_same_weights_as_an_uninterrupted_run(press, tmp_path):
    train, evaluation = press
    straight = small(train)
    Trainer(straight, train, evaluation, TrainConfig(epochs=4, **CONFIG), out_dir=str(tmp_path / "a")).train()

    def interrupt(message):
        if message.startswith("epoch 3:"):
            raise KeyboardInterrupt   # Ctrl-C during the third epoch's evaluation

    first = small(train)
    with pytest.raises(KeyboardInterrupt):
        Trainer(first, train, evaluation, TrainConfig(epochs=4, **CONFIG), out_dir=str(tmp_path / "b"),
                log=interrupt).train()
    assert torch.load(tmp_path / "b" / "last.pt", weights_only=False)["progress"]["state"]["epoch"] == 2
    resumed = small(train)        # a fresh process starts from fresh weights
    trainer = Trainer(resumed, train, evaluation, TrainConfig(epochs=4, **CONFIG), out_dir=str(tmp_path / "b"))
    state = trainer.resume().train()
    assert state.epoch == 4 and len(state.curve) == 4
    for key, value in weights(straight).items():
        torch.testing.assert_close(resumed.state_dict()[key], value, rtol=0, atol=0, msg=key)


def test_checkpoint_rebuilds_itself_and_refuses_another_schema(press, tmp_path):
    train, evaluation = press
    predictor = small(train, "meshgraphnet")
    Trainer(predictor, train, evaluation, TrainConfig(epochs=1, **CONFIG), out_dir=str(tmp_path)).train()
    rebuilt, payload = predictor_from_checkpoint(str(tmp_path / "best.pt"))
    assert payload["model"] == "meshgraphnet" and payload["progress"]["state"]["epoch"] == 1
    data = evaluation[0]
    torch.testing.assert_close(rebuilt.predict(data), predictor.predict(data))
    assert torch.equal(rebuilt.model.length_scale, predictor.model.length_scale)
    from helpers import STAMP
    with pytest.raises(ValueError, match="checkpoint .* is for SceneSchema\\(deformable=\\['plate'\\]"):
        predictor_from_checkpoint(str(tmp_path / "best.pt"), schema=STAMP)


def test_a_spread_head_trains_beside_the_prediction_and_its_checkpoint_says_how_sure_it_is(press, tmp_path):
    from torch_unisoma.training import Ensemble
    train, evaluation = press
    predictor = build_predictor("unisoma", train, SMALL, seed=0, spread_head=True)
    assert predictor.model.out_channels == 2 * train.out_channels
    state = Trainer(predictor, train, evaluation, TrainConfig(epochs=3, spread_head=True, **CONFIG),
                    out_dir=str(tmp_path)).train()
    assert all(torch.isfinite(torch.tensor(state.history)))
    rebuilt, payload = predictor_from_checkpoint(str(tmp_path / "last.pt"))
    assert payload["spread_head"] and isinstance(rebuilt, Ensemble) and len(rebuilt.members) == 1
    data = evaluation[0]
    mean, spread = rebuilt.predict_with_spread(data)
    torch.testing.assert_close(mean, predictor.predict(data))       # the prediction's columns only
    assert mean.shape == spread.shape == data["deformable"].y.shape and bool((spread > 0).all())
    scales = rebuilt.calibrate(evaluation)
    assert set(scales["plate"]) == {q.name for q in train.quantities}
    # a checkpoint without a head has no spread to give
    plain = small(train)
    with pytest.raises(ValueError, match="no spread head"):
        plain.predict_gaussian(data)
    with pytest.raises(ValueError, match="the model gives 8 output columns, but 4 target columns need 4"):
        from torch_unisoma.training import Predictor
        Predictor(predictor.model, predictor.normalizer)


def test_a_checkpoint_refuses_data_with_other_mesh_edges_than_it_was_trained_on(press, tmp_path):
    from types import SimpleNamespace

    from torch_unisoma.transforms import ObjectKNNGraph

    train, evaluation = press
    Trainer(small(train), train, evaluation, TrainConfig(epochs=1, **CONFIG), out_dir=str(tmp_path)).train()
    path = str(tmp_path / "last.pt")
    assert predictor_from_checkpoint(path, dataset=evaluation)[1]["progress"]["k"] == train.mesh_edges.k == 3
    for edges, said in ((ObjectKNNGraph(5), "kNN mesh edges with k=5"), (None, "no mesh edges")):
        other = SimpleNamespace(schema=evaluation.schema, mesh_edges=edges)
        with pytest.raises(ValueError, match=f"trained on kNN mesh edges with k=3, but the data here has {said}: "
                                             "set data.k = 3"):
            predictor_from_checkpoint(path, dataset=other)
    with pytest.warns(RuntimeWarning, match="trained for task 'longtime', and the data here is 'rollout' items"):
        predictor_from_checkpoint(path, dataset=SimpleNamespace(schema=evaluation.schema, task="rollout",
                                                                mesh_edges=train.mesh_edges))


def test_a_nan_loss_stops_the_run_naming_epoch_batch_and_scene_and_keeps_the_last_checkpoint(press, tmp_path):
    train, evaluation = press
    predictor = small(train)
    Trainer(predictor, train, evaluation, TrainConfig(epochs=1, **CONFIG), out_dir=str(tmp_path)).train()
    good = torch.load(tmp_path / "last.pt", weights_only=False)["state_dict"]
    with torch.no_grad():
        predictor.model.decoders[0].head.lin2.weight.fill_(float("nan"))
    trainer = Trainer(predictor, train, evaluation, TrainConfig(epochs=3, **CONFIG), out_dir=str(tmp_path))
    trainer.state.epoch = 1
    with pytest.raises(NonFiniteLossError, match=r"loss became nan at epoch 2, batch 0 \(trajectory \d+ frame 0"):
        trainer.train()
    kept = torch.load(tmp_path / "last.pt", weights_only=False)["state_dict"]
    for key, value in good.items():
        assert torch.equal(kept[key], value)


@pytest.mark.parametrize("model", ["unisoma", "meshgraphnet", "graphsage"])
def test_training_lowers_the_training_loss(press, model):
    train, evaluation = press
    predictor = small(train, model)
    state = Trainer(predictor, train, evaluation, TrainConfig(epochs=8, lr=3e-3, **CONFIG)).train()
    assert state.history[-1] < state.history[0]
    result = evaluate(predictor, evaluation)
    assert set(result["metrics"]["plate"]) == {"displacement", "displacement_max", "displacement_peak", "geometry", "stress", "stress_at_peak"} and result["infer_ms"] > 0


def test_one_step_at_a_time_is_what_the_loop_does(press):
    # Trainer.step on the loop's batches, in the loop's order, reaches the loop's weights exactly
    train, _ = press
    looped, stepped = small(train), small(train)
    settings = TrainConfig(epochs=1, flush_denormal=False, **CONFIG)
    Trainer(looped, train, None, settings).train()
    trainer = Trainer(stepped, train, None, settings)
    trainer.sampler.set_epoch(0)
    for data in DataLoader(train, batch_sampler=trainer.sampler):
        loss = trainer.step(data)
        trainer.state.step += 1
        assert isinstance(loss, float) and loss > 0
    for key, value in weights(looped).items():
        torch.testing.assert_close(stepped.state_dict()[key], value, rtol=0, atol=0, msg=key)


def test_a_non_finite_step_leaves_the_weights_as_they_were(press):
    train, _ = press
    predictor = small(train)
    with torch.no_grad():
        predictor.model.decoders[0].head.lin2.weight[0, 0] = float("inf")
    before = weights(predictor)
    batch = next(iter(DataLoader(train, batch_size=2)))
    with pytest.raises(NonFiniteLossError, match=r"loss became (nan|inf) at epoch 1 \(trajectory \d+ frame 0"):
        Trainer(predictor, train, None, TrainConfig(**CONFIG)).step(batch)
    for key, value in before.items():
        assert torch.equal(predictor.state_dict()[key], value), key


def test_the_median_beside_the_mean_is_the_typical_scenes_error(press):
    train, evaluation = press
    result = evaluate(small(train), train)
    per_scene = result["per_scene"]                               # [scenes, solids, quantities]
    for i, q in enumerate(("geometry", "stress")):
        assert result["median_metrics"]["plate"][q] == pytest.approx(float(per_scene[:, 0, i].quantile(0.5)))
        assert result["metrics"]["plate"][q] == pytest.approx(float(per_scene[:, 0, i].mean()))


def test_trivial_predictor_is_no_motion_and_mean_stress(press):
    train, _ = press
    predictor = small(train)
    out = TrivialPredictor(predictor.normalizer).predict(train[0])
    assert torch.all(out[:, :3] == 0)
    torch.testing.assert_close(out[:, 3], predictor.normalizer.target_mean[0, 3].expand(out.size(0)))


def test_a_wall_clock_budget_stops_training(press):
    train, evaluation = press
    state = Trainer(small(train), train, evaluation, TrainConfig(epochs=10**6, budget=0.5, **CONFIG)).train()
    # the budget is wall-clock (evaluation and checkpoints included); steps take only part of it
    assert 0.2 <= state.wall_seconds < 5 and state.seconds < state.wall_seconds and state.step > 1
    assert state.cpu_seconds > 0 and state.threads >= 1 and state.cpus >= 1
    assert [set(c) >= {"step", "seconds", "wall_seconds", "error", "smoothed", "metrics"} for c in state.curve]
    assert "plate" in state.curve[-1]["metrics"]


def test_a_run_stops_before_the_step_that_would_pass_its_budget(press):
    import time

    train, evaluation = press
    trainer = Trainer(small(train), train, evaluation, TrainConfig(epochs=10**6, budget=1.0, **CONFIG))
    step = trainer.step
    trainer.step = lambda *a, **k: (time.sleep(0.3), step(*a, **k))[1]       # a step of 0.3 s
    state = trainer.train()
    # steps end at about 0.3, 0.6 and 0.9 s: a fourth would end past 1 s, so it is not begun
    assert 2 <= state.step <= 3 and state.curve


def test_best_is_chosen_on_the_smoothed_validation_curve(press, monkeypatch):
    train, evaluation = press
    errors = iter([1.0, 0.2, 1.0, 1.0, 0.5, 0.5, 0.5, 0.5])        # one lucky evaluation at epoch 2
    monkeypatch.setattr(Trainer, "evaluate_error", lambda self: (next(errors), {}))
    trainer = Trainer(small(train), train, evaluation, TrainConfig(epochs=8, **CONFIG))
    state = trainer.train()
    smoothed = [c["smoothed"] for c in state.curve]
    assert state.best_epoch == 1 + smoothed.index(min(smoothed)) and state.best_epoch != 2
    assert state.best == min(smoothed)


def test_best_can_be_chosen_on_the_quantities_named(press, grasp_rollout):
    train, evaluation = press
    predictor = small(train)
    result = evaluate(predictor, evaluation)
    metrics = result["metrics"]["plate"]
    assert set(metrics) == {"displacement", "displacement_max", "displacement_peak", "geometry", "stress",
                            "stress_at_peak"} and metrics["geometry"] != metrics["stress"]
    for select_on, expected in ((None, result["error"]), (["geometry"], metrics["geometry"]),
                                (["stress"], metrics["stress"]), (["geometry", "stress"], result["error"]),
                                (["displacement"], metrics["displacement"]),
                                (["displacement_max"], metrics["displacement_max"])):
        trainer = Trainer(predictor, train, evaluation, TrainConfig(epochs=1, select_on=select_on, **CONFIG))
        assert trainer.evaluate_error()[0] == pytest.approx(expected, rel=1e-12)
    with pytest.raises(ValueError, match=r"select_on names \['peeq'\], but the evaluation's quantities are "
                                         r"\['displacement', 'displacement_max', 'displacement_peak', 'geometry', "
                                         r"'stress', 'stress_at_peak'\]"):
        Trainer(predictor, train, evaluation, TrainConfig(select_on=["geometry", "peeq"], **CONFIG))
    with pytest.raises(ValueError, match="select_on must be a list of quantity names"):
        TrainConfig(select_on="geometry")
    rollout_train, rollout_eval = grasp_rollout
    with pytest.raises(ValueError, match="applies to long-time runs; a rollout's best.pt is chosen on its RMSE"):
        Trainer(small(rollout_train), rollout_train, rollout_eval, TrainConfig(select_on=["geometry"], **CONFIG))


def test_a_run_starved_by_other_work_is_said_to_be():
    from torch_unisoma.training.clock import machine_busy_seconds, starvation

    quiet = starvation(wall_seconds=100, cpu_seconds=150, others_seconds=5, threads=2, cpus=2)
    assert not quiet["starved"] and quiet["cpu_share"] == 0.75
    busy = starvation(wall_seconds=100, cpu_seconds=60, others_seconds=120, threads=2, cpus=2)
    assert busy["starved"] and "other processes used 60%" in busy["starved_reason"]
    assert "got 30% of the CPU time" in busy["starved_reason"]
    gpu = starvation(wall_seconds=100, cpu_seconds=10, others_seconds=0, threads=16, cpus=16, device="cuda")
    assert not gpu["starved"]                         # on a GPU the CPU threads mostly wait
    busy_seconds = machine_busy_seconds()
    assert busy_seconds is None or busy_seconds > 0
    from torch_unisoma.training.clock import gpu_utilisation

    assert gpu_utilisation("cpu") is None


def test_rollout_training_and_evaluation(grasp_rollout):
    train, evaluation = grasp_rollout
    predictor = small(train)
    state = Trainer(predictor, train, evaluation, TrainConfig(epochs=2, **CONFIG)).train()
    assert len(state.curve) == 2
    result = evaluate_rollout(predictor, evaluation)
    assert result["finite"] and len(result["rmse_per_step"]) == 4
    trivial = evaluate_rollout(TrivialPredictor(predictor.normalizer), evaluation)
    # doing nothing: the error of each step is the true displacement so far
    trajectory = evaluation.trajectory(0)
    final = trajectory[-1]["deformable"].pos + trajectory[-1]["deformable"].y[:, :3]
    assert trivial["rmse_per_step"][-1] > 0
    assert torch.isfinite(final).all()


def test_bad_input_is_named_and_leaves_nothing_behind(press, tmp_path):
    from helpers import STAMP
    from torch_unisoma import Unisoma

    train, evaluation = press
    predictor = small(train)
    other = Unisoma(STAMP, train.in_channels, train.out_channels, **SMALL)
    from torch_unisoma.training import Predictor
    with pytest.raises(ValueError, match=r"the train set has SceneSchema\(deformable=\['plate'\].*built for "
                                         r"SceneSchema\(deformable=\['metal', 'rubber'\]"):
        Trainer(Predictor(other, predictor.normalizer), train, evaluation, TrainConfig(**CONFIG),
                out_dir=str(tmp_path / "run"))
    assert not (tmp_path / "run").exists()

    class Poisoned(type(train)):
        def get(self, idx):
            data = super().get(idx)
            if idx == 2:
                data["load"].x[1, 4] = float("inf")
            return data

    poisoned = Poisoned.__new__(Poisoned)
    poisoned.__dict__.update(train.__dict__)
    with pytest.raises(ValueError, match=r"item 2: data\['load'\].x: NaN or Inf at row 1 in load 0 \(from 'indenter'\)"):
        build_predictor("unisoma", poisoned, SMALL)


def test_the_authors_adam_couples_weight_decay_into_the_gradient(press):
    train, evaluation = press
    runs = {}
    for name in ("adam", "adamw"):
        predictor = small(train)
        trainer = Trainer(predictor, train, None, TrainConfig(epochs=1, optimizer=name, weight_decay=0.1, **CONFIG))
        assert type(trainer.optimizer) is {"adam": torch.optim.Adam, "adamw": torch.optim.AdamW}[name]
        trainer.train()
        runs[name] = weights(predictor)
    # the same data and seed: only the place of the decay differs
    assert any(not torch.allclose(runs["adam"][k], runs["adamw"][k]) for k in runs["adam"])
    with pytest.raises(ValueError, match="TrainConfig: optimizer must be one of"):
        TrainConfig(epochs=1, optimizer="sgd", **CONFIG)


def test_flushing_denormals_changes_weights_only_at_float_rounding(press):
    train, _ = press
    runs = {}
    for flush in (True, False):
        predictor = small(train)
        Trainer(predictor, train, None, TrainConfig(epochs=2, flush_denormal=flush, **CONFIG)).train()
        runs[flush] = weights(predictor)
    for key, value in runs[True].items():
        torch.testing.assert_close(value, runs[False][key], rtol=1e-4, atol=1e-6, msg=key)
    # switched off again after training: a denormal survives a multiplication
    assert float(torch.tensor([1e-40]) * 1.0) != 0.0


def interrupting(trainer, at_step, interrupt):
    """Makes ``trainer`` call ``interrupt()`` after its step number ``at_step`` (1-based)."""
    real_step = trainer.step

    def step(*args, **kwargs):
        loss = real_step(*args, **kwargs)
        if trainer.state.step + 1 == at_step:      # the loop counts the step after it returns
            interrupt()
        return loss

    trainer.step = step
    return trainer


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_signal_within_an_epoch_saves_that_step_and_resume_continues_from_it(grasp_rollout, tmp_path, signum):
    train, evaluation = grasp_rollout                 # rollout: the step's noise must be drawn again alike
    settings = TrainConfig(epochs=2, **CONFIG)
    straight = small(train)
    Trainer(straight, train, evaluation, settings, out_dir=str(tmp_path / "a")).train()
    batches = len(Trainer(small(train), train, None, settings).sampler)
    assert batches > 4
    trainer = interrupting(Trainer(small(train), train, evaluation, settings, out_dir=str(tmp_path / "b")),
                           batches + 3, lambda: os.kill(os.getpid(), signum))
    name, before = signal.Signals(signum).name, signal.getsignal(signum)
    with pytest.raises(TrainingInterrupted, match=rf"stopped by {name} at epoch 2, batch 3 of {batches} "
                                                  rf"\(step {batches + 3}\).*--resume"):
        trainer.train()
    assert signal.getsignal(signum) is before                              # the handler is given back
    state = torch.load(tmp_path / "b" / "last.pt", weights_only=False)["progress"]["state"]
    assert (state["epoch"], state["batch"], state["step"], len(state["epoch_losses"])) == (1, 3, batches + 3, 3)
    resumed = small(train)
    final = Trainer(resumed, train, evaluation, settings, out_dir=str(tmp_path / "b")).resume().train()
    assert final.step == 2 * batches and final.batch == 0 and len(final.history) == 2
    for key, value in weights(straight).items():
        torch.testing.assert_close(resumed.state_dict()[key], value, rtol=0, atol=0, msg=key)


def test_a_run_killed_without_warning_loses_at_most_checkpoint_every(press, tmp_path):
    train, evaluation = press
    settings = TrainConfig(epochs=2, checkpoint_every=1e-9, **CONFIG)      # a save after every step

    def killed():
        raise MemoryError("killed")                  # nothing of the loop runs after it

    trainer = interrupting(Trainer(small(train), train, evaluation, settings, out_dir=str(tmp_path)), 2,
                           killed)
    with pytest.raises(MemoryError):
        trainer.train()
    state = torch.load(tmp_path / "last.pt", weights_only=False)["progress"]["state"]
    assert (state["epoch"], state["batch"], state["step"]) == (0, 1, 1)       # the step before the kill


def test_resuming_with_other_model_settings_names_them(press, tmp_path):
    train, evaluation = press
    settings = TrainConfig(epochs=1, **CONFIG)
    Trainer(small(train), train, evaluation, settings, out_dir=str(tmp_path)).train()
    wider = build_predictor("unisoma", train, dict(SMALL, hidden_channels=32), seed=0)
    with pytest.raises(ValueError, match=r"holds a unisoma with hidden_channels=16, but this run builds a unisoma "
                                         r"with hidden_channels=32; resume with the settings"):
        Trainer(wider, train, evaluation, settings, out_dir=str(tmp_path)).resume()
    other = small(train, "graphsage")
    with pytest.raises(ValueError, match=r"holds a unisoma with .* but this run builds a graphsage"):
        Trainer(other, train, evaluation, settings, out_dir=str(tmp_path)).resume()


def test_resuming_with_another_selection_rule_chooses_best_afresh(press, tmp_path):
    train, evaluation = press
    Trainer(small(train), train, evaluation, TrainConfig(epochs=2, **CONFIG), out_dir=str(tmp_path)).train()
    same = Trainer(small(train), train, evaluation, TrainConfig(epochs=3, **CONFIG), out_dir=str(tmp_path)).resume()
    assert same.state.best < float("inf") and same.state.best_epoch > 0
    said = []
    other = Trainer(small(train), train, evaluation, TrainConfig(epochs=3, select_on=["geometry"], **CONFIG),
                    out_dir=str(tmp_path), log=said.append).resume()
    assert other.state.best == float("inf") and other.state.smoothed is None and other.state.best_epoch == 0
    assert "select_on is ['geometry'] where the run had None: best.pt is chosen afresh" in said[-1]
    state = other.train()
    geometry = state.curve[-1]["metrics"]["plate"]["geometry"]
    assert state.best_epoch == 3 and state.curve[-1]["error"] == pytest.approx(geometry, rel=1e-12)


def test_eval_interval_draws_the_curve_within_an_epoch_and_best_pt_knows_its_step(press, tmp_path):
    train, evaluation = press
    config = TrainConfig(epochs=1, eval_interval=1e-6, eval_items=2, **CONFIG)   # after every step
    trainer = Trainer(small(train), train, evaluation, config, out_dir=str(tmp_path))
    state = trainer.train()
    steps = [point["step"] for point in state.curve]
    assert state.step == trainer.steps_per_epoch > 1
    assert steps == list(range(1, state.step + 1))    # after each step; the last one is the epoch's end
    assert state.best_step in steps and state.best_epoch == 1
    saved = torch.load(tmp_path / "best.pt", weights_only=False)["progress"]["state"]
    assert saved["step"] == state.best_step
    plain = Trainer(small(train), train, evaluation, TrainConfig(epochs=2, **CONFIG)).train()
    assert [point["step"] for point in plain.curve] == [plain.step // 2, plain.step]


def test_eval_interval_must_be_a_positive_number_of_seconds():
    with pytest.raises(ValueError, match="eval_interval must be a number of seconds > 0"):
        TrainConfig(eval_interval=0)


def test_under_a_budget_unset_epochs_do_not_end_the_run_and_given_ones_do(press):
    assert TrainConfig().epoch_limit == 100 and TrainConfig(budget=60).epoch_limit == float("inf")
    train, _ = press
    one = train[:1]                                              # one step an epoch

    def run(**settings):
        trainer = Trainer(small(train), one, config=TrainConfig(**dict(CONFIG, batch_size=1), **settings))
        trainer.step = lambda *a, **k: 0.0                       # an instant step: only the limits count
        return trainer.train()

    assert run().epoch == 100                                    # no budget: 100 epochs
    assert run(epochs=3, budget=30).epoch == 3                   # both given: whichever comes first
    state = run(budget=2.0)                                      # minutes given mean the minutes
    assert state.epoch > 100 and state.wall_seconds >= 1.9
