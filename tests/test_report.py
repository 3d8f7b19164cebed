r"""report: runs grouped into experiments (seeds of one setting together, other settings
apart and labelled), and runs on different data refused."""
import json
import warnings

import pytest
import torch

from torch_unisoma.config import load_config
from torch_unisoma.report import write_report


def result(model="unisoma", seed=0, geometry=0.02, last=0.025, best_epoch=3, epochs=4, **changes):
    config = load_config(None)           # as a run records it: the recipe's values filled in
    config["model"]["name"] = model
    config["train"]["seed"] = seed
    config["out"] = f"runs/{model}_{seed}_{'_'.join(map(str, changes.values()))}"
    for key, value in changes.items():
        section, name = key.split("__")
        config[section][name] = value
    metrics = {"plate": {"geometry": geometry, "stress": 0.5}}
    return {"model": model, "seed": seed, "config": config, "params": 1000, "train_seconds": 1.0,
            "wall_seconds": 1.5, "step_ms": 10.0, "infer_ms": 1.0, "metrics": metrics,
            "median_metrics": metrics, "best_epoch": best_epoch, "epochs": epochs,
            "last": {"metrics": {"plate": {"geometry": last, "stress": 0.5}},
                     "median_metrics": {"plate": {"geometry": last, "stress": 0.5}}},
            "trivial": {"metrics": {"plate": {"geometry": 0.04, "stress": 0.7}}},
            "curve": [{"step": 10, "seconds": 1.0, "wall_seconds": 1.5, "error": 0.3, "metrics": {}}]}


def rows(tmp_path, results):
    write_report(results, str(tmp_path), "test data", {"platform": "test"})
    return [r for r in json.loads((tmp_path / "report.json").read_text())["models"] if r["checkpoint"] != "last"]


def test_seeds_of_one_setting_are_one_row_with_their_spread(tmp_path):
    best = rows(tmp_path, [result(seed=0, geometry=0.01), result(seed=1, geometry=0.03),
                           result("graphsage", seed=0)])
    assert [(r["label"], r["seeds"]) for r in best] == [("unisoma", [0, 1]), ("graphsage", None), ("trivial", None)]
    assert best[0]["metrics"]["plate"]["geometry"] == pytest.approx(0.02)
    assert best[0]["metrics_std"]["plate"]["geometry"] == pytest.approx(0.0141, rel=1e-2)
    assert "| unisoma (best, epochs 3/4, 3/4) |" in (tmp_path / "report.md").read_text()


def test_runs_of_one_model_with_other_settings_are_rows_of_their_own(tmp_path):
    best = rows(tmp_path, [result(seed=0, model__hidden_channels=64), result(seed=1, model__hidden_channels=64),
                           result(seed=0, model__hidden_channels=128, train__lr=1e-3)])
    assert [(r["label"], r["seeds"]) for r in best[:2]] == [
        ("unisoma (hidden_channels=64, lr=0.003)", [0, 1]), ("unisoma (hidden_channels=128, lr=0.001)", None)]
    text = (tmp_path / "report.md").read_text()
    assert "| unisoma (hidden_channels=64, lr=0.003) (best, epochs 3/4, 3/4) |" in text
    # how a run shows its progress does not make it another experiment
    best = rows(tmp_path, [result(seed=0), result(seed=1, train__progress=False)])
    assert [(r["label"], r["seeds"]) for r in best[:1]] == [("unisoma", [0, 1])]


def test_runs_of_two_recipes_are_labelled_by_the_recipe_not_every_setting_it_implies(tmp_path):
    def of_recipe(recipe, seed, *overrides):
        r = result(seed=seed)
        r["config"] = load_config(overrides=[f"train.recipe={recipe}", f"train.seed={seed}", *overrides])
        return r

    best = rows(tmp_path, [of_recipe("paper", 0), of_recipe("paper", 1), of_recipe("small-data", 0)])
    assert [(r["label"], r["seeds"]) for r in best[:2]] == [("unisoma (recipe=paper)", [0, 1]),
                                                            ("unisoma (recipe=small-data)", None)]
    # a setting that is not its recipe's own is still named
    best = rows(tmp_path, [of_recipe("paper", 0), of_recipe("small-data", 0, "train.lr=0.001")])
    assert [r["label"] for r in best[:2]] == ["unisoma (lr=0.0003, recipe=paper)",
                                              "unisoma (lr=0.001, recipe=small-data)"]


def test_runs_on_different_data_are_refused_naming_the_key_and_the_runs(tmp_path):
    press, grasp = result(), result(seed=1, data__scene="grasp")
    with pytest.raises(ValueError, match=r"report: the runs were trained on different data \(data.scene: 'press' "
                                         r"in runs/unisoma_0_, 'grasp' in runs/unisoma_1_grasp\)"):
        write_report([press, grasp], str(tmp_path), "test data", {"platform": "test"})
    assert not (tmp_path / "report.md").exists()
    # simulated scenes cached in another folder are the same scenes
    best = rows(tmp_path, [result(seed=0), result(seed=1, data__root="elsewhere")])
    assert [(r["label"], r["seeds"]) for r in best] == [("unisoma", [0, 1]), ("trivial", None)]


def test_result_files_written_before_runs_kept_their_configuration_group_by_model(tmp_path):
    old = [result(seed=s) for s in (0, 1)] + [result("graphsage")]
    for r in old:
        del r["config"], r["seed"]
    best = rows(tmp_path, old)
    assert [(r["label"], r["seeds"]) for r in best] == [("unisoma", [None, None]), ("graphsage", None),
                                                        ("trivial", None)]
    best = rows(tmp_path, old[:1] + [result(seed=2)])                   # a demo resumed across the upgrade
    assert [(r["label"], r["seeds"]) for r in best] == [("unisoma", [None, 2]), ("trivial", None)]


def test_a_best_checkpoint_that_is_the_last_is_one_row(tmp_path):
    rows(tmp_path, [result(geometry=0.02, last=0.02, best_epoch=4), result("graphsage", best_epoch=2, epochs=5)])
    lines = [line.split(" | ")[0] for line in (tmp_path / "report.md").read_text().splitlines()
             if line.startswith("| ") and not line.startswith("| model")]
    table = ["| unisoma (best = last)", "| graphsage (best, epoch 2 of 5)", "| graphsage (last)"]
    assert lines == table + ["| trivial"] + table    # the mean table, then the median one (no trivial median)


def test_the_report_states_how_each_run_chose_its_best_checkpoint(tmp_path):
    from torch_unisoma.training.selection import selection_rule

    def chosen(select_on=None, **changes):
        r = result(**changes, **({"train__select_on": select_on} if select_on else {}))
        r["selection"] = selection_rule(select_on)
        return r

    write_report([chosen(seed=0), chosen(seed=1)], str(tmp_path), "test data", {"platform": "test"})
    assert json.loads((tmp_path / "report.json").read_text())["selection"] == selection_rule()
    assert f"Checkpoints: {selection_rule()}." in (tmp_path / "report.md").read_text()
    write_report([chosen(), chosen(["geometry"])], str(tmp_path), "test data", {"platform": "test"})
    by_run = json.loads((tmp_path / "report.json").read_text())["selection"]
    assert by_run == {"unisoma (select_on=None)": selection_rule(),
                      "unisoma (select_on=['geometry'])": selection_rule(["geometry"])}
    text = (tmp_path / "report.md").read_text()
    assert "Checkpoints, by run:\n- unisoma (select_on=None): best.pt: the lowest validation error (the paper" in text
    assert "- unisoma (select_on=['geometry']): best.pt: the lowest validation error of geometry (mean" in text


def scene_with_displacement(u, length_scale=None):
    from torch_geometric.data import HeteroData

    from torch_unisoma.data.validate import MESH_EDGE

    data = HeteroData()
    n = u.size(0)
    data["deformable"].pos = torch.stack([torch.arange(n, dtype=torch.float32), torch.zeros(n), torch.zeros(n)], 1)
    data["deformable"].y = torch.cat([u, torch.rand(n, 1)], dim=1)          # displacement, then a stress
    data[MESH_EDGE].edge_index = torch.tensor([[0, 1], [1, 2]])
    if length_scale is not None:
        data.length_scale = length_scale
    return data


def test_error_map_panels_are_deformed_shapes_coloured_in_the_data_units():
    from torch_unisoma.report import error_map_panels

    u = torch.tensor([[0.0, 0.0, -2e-3], [0.0, 0.0, -1e-3], [0.0, 0.0, 0.0]])     # metres: the scene's units
    data = scene_with_displacement(u, length_scale=1e-3)                        # files in mm
    guess = torch.cat([u + torch.tensor([[0.0, 0.0, 5e-4], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]), torch.zeros(3, 1)], 1)
    target, model = error_map_panels(data, {"unisoma": guess})
    assert target["name"].startswith("solver") and model["name"] == "unisoma"
    assert target["colour"].tolist() == pytest.approx([2.0, 1.0, 0.0])           # |u| in mm
    assert model["colour"].tolist() == pytest.approx([0.5, 0.0, 0.0])            # |error| in mm
    # 2 mm on a 2 m long solid is invisible: both panels exaggerate it by one round factor
    factor = target["factor"]
    assert factor == model["factor"] == 100
    assert torch.allclose(target["points"], data["deformable"].pos + factor * u)
    assert torch.allclose(model["points"], data["deformable"].pos + factor * guess[:, :3])


def test_error_map_draws_a_visible_displacement_as_it_is_and_without_length_scale_in_scene_units(tmp_path):
    from torch_unisoma.report import error_map_panels, plot_error_maps

    u = torch.tensor([[0.0, 0.0, -0.5], [0.0, 0.0, -0.2], [0.0, 0.0, 0.0]])
    data = scene_with_displacement(u)
    target, model = error_map_panels(data, {"m": torch.zeros(3, 4)})
    assert target["factor"] == 1 and torch.allclose(model["points"], data["deformable"].pos)
    assert model["colour"].tolist() == pytest.approx([0.5, 0.2, 0.0])
    # the points lie on one line: the axes of zero width are drawn without a singular limit
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        path = plot_error_maps([data, data], {"m": [torch.zeros(3, 4)] * 2}, None, str(tmp_path / "map.png"),
                               units="m")
    assert (tmp_path / "map.png").stat().st_size > 1000 and path.endswith("map.png")


def test_the_report_says_when_a_run_trained_on_fewer_threads(tmp_path):
    quiet = {"cpu_share": 0.97, "others_share": 0.01, "starved": False, "starved_reason": "", "cpus": 2,
             "thread_changes": []}
    busy = dict(quiet, thread_changes=[{"wall_seconds": 12.0, "step": 150, "threads": 1, "before": 2,
                                        "others_cores": 1.93}])
    runs = [dict(result(seed=0), clocks=quiet), dict(result(seed=1), clocks=busy)]
    write_report(runs, str(tmp_path), "test data", {"platform": "test"})
    text = (tmp_path / "report.md").read_text()
    assert ("Threads: other work took cores while these ran, so they trained on fewer threads (and back): "
            "unisoma, run 2: threads 2 → 1 at 12 s (step 150): other processes used 1.9 of 2 cores.") in text
    write_report([dict(result(seed=0), clocks=quiet)], str(tmp_path), "test data", {"platform": "test"})
    assert "Threads:" not in (tmp_path / "report.md").read_text()


def test_the_curves_draw_the_engineers_rom_beside_doing_nothing_where_it_applies(tmp_path, monkeypatch):
    from torch_unisoma.report import curves
    drawn = []
    real = curves._finish

    def finish(plt, fig, ax, *args):
        drawn.append({line.get_label(): line.get_ydata()[0] for line in ax.get_lines()})
        real(plt, fig, ax, *args)

    monkeypatch.setattr(curves, "_finish", finish)
    run = result()
    run["curve"] = [{"step": 10, "seconds": 1.0, "wall_seconds": 1.5, "error": 0.3,
                     "metrics": {"plate": {"geometry": 0.03, "stress": 0.6}}}]
    rom = {"metrics": {"plate": {"geometry": 0.01, "stress": 0.2}}, "fit_seconds": 2.0, "note": "POD + GP"}
    write_report([dict(run, rom=rom)], str(tmp_path / "with"), "test data", {"platform": "test"})
    assert all(levels["rom (POD + GP) (test)"] == pytest.approx(0.105) for levels in drawn)    # mean of its errors
    assert all("trivial (test)" in levels for levels in drawn)
    drawn.clear()
    write_report([dict(run, rom={"note": "the ROM does not apply: the meshes differ"})], str(tmp_path / "without"),
                 "test data", {"platform": "test"})
    assert drawn and not any("rom (POD + GP) (test)" in levels for levels in drawn)
