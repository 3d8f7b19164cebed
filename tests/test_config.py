import json

import pytest

from torch_unisoma.config import ConfigError, load_config
from torch_unisoma.training import TrainConfig


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_toml_and_yaml_give_the_same_config_and_flags_override(tmp_path):
    toml = write(tmp_path, "a.toml", 'out = "runs/x"\n[model]\nname = "graphsage"\nnum_layers = 4\n'
                                     '[train]\nepochs = 7\n[data]\nscene = "grasp"\n')
    yaml = write(tmp_path, "a.yaml", "out: runs/x\nmodel: {name: graphsage, num_layers: 4}\n"
                                     "train: {epochs: 7}\ndata: {scene: grasp}\n")
    assert load_config(toml) == load_config(yaml)
    config = load_config(toml, ["train.epochs=3", "train.lr=1e-3", "data.root=/tmp/d"])
    assert config["train"]["epochs"] == 3 and config["train"]["lr"] == 1e-3 and config["data"]["root"] == "/tmp/d"
    assert config["model"] == {"name": "graphsage", "num_layers": 4}


@pytest.mark.parametrize("text, message", [
    ("[train]\nepoch = 3\n", r"unknown key 'train.epoch' \(did you mean 'train.epochs'\?\)"),
    ("[trian]\nepochs = 3\n", r"unknown key 'trian' \(did you mean 'train'\?\)"),
    ("[model]\nname = 'unisoma'\nhidden_channel = 8\n", r"'model.hidden_channel' is not a setting of unisoma"),
    ("[model]\nname = 'transformer'\n", r"'model.name' must be one of"),
    ("[train]\nbatch_size = 0\n", r"'train.batch_size' must be a positive integer"),
    ("[data]\nk = -1\n", r"'data.k' \(kNN mesh edges per point\) must be a positive integer, or false"),
    ("[data]\nk = '3'\n", r"'data.k' .* got '3'"),
    ("train = 3\n", r"'train' must be a section"),
    ("[train\n", r"not valid TOML"),
])
def test_errors_name_the_key(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message):
        load_config(write(tmp_path, "bad.toml", text))


def test_missing_file_and_bad_override(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(str(tmp_path / "nope.toml"))
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        load_config(None, ["train.epochs"])


BAD_TRAIN_VALUES = [("lr", -1), ("lr", 0), ("min_lr_ratio", 2), ("weight_decay", -1e-5), ("noise_std", -1.0),
                    ("budget", -5), ("budget", 0), ("clip", -1), ("eval_items", 0), ("epochs", 2.5),
                    ("bf16", 1), ("progress", "yes"), ("seed", 1.5), ("optimizer", "sgd"),
                    ("device", "gpu")]


@pytest.mark.parametrize("key, value", BAD_TRAIN_VALUES)
def test_a_bad_training_value_is_refused_naming_its_key_in_the_config_and_the_api(key, value):
    with pytest.raises(ConfigError, match=rf"config: 'train.{key}' must be"):
        load_config(None, [f"train.{key}={json.dumps(value)}"])         # as the CLI's --set passes it
    with pytest.raises(ValueError, match=rf"TrainConfig: {key} must be"):
        TrainConfig(**{key: value})


def test_every_default_training_value_passes_its_own_check():
    defaults = TrainConfig()
    assert load_config(None)["train"] == {f: getattr(defaults, f) for f in load_config(None)["train"]}


def test_a_recipe_fills_the_unset_training_values_of_a_config():
    ours = load_config(None, ["train.recipe='small-data'", "train.lr=1e-3"])["train"]
    assert (ours["batch_size"], ours["lr"], ours["warmup"], ours["clip"], ours["every_increment"]) == (
        4, 1e-3, 0.05, 1.0, False)
    assert load_config(None, ["train.recipe='small-data'", "train.clip=0"])["train"]["clip"] is None
    with pytest.raises(ConfigError, match=r"'train.recipe' must be one of \['paper', 'small-data'\], got 'gpu'"):
        load_config(None, ["train.recipe='gpu'"])


def test_a_cuda_device_without_cuda_is_refused_before_anything_runs(monkeypatch):
    import torch
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match=r"'train.device' is 'cuda:0', but CUDA is not available here.*use 'cpu'"):
        load_config(None, ["train.device='cuda:0'"])
    with pytest.raises(ValueError, match="TrainConfig: device is 'cuda', but CUDA is not available"):
        TrainConfig(device="cuda")
    assert TrainConfig(device="cpu").device == "cpu"


def test_a_runs_config_json_reads_back_as_the_configuration_it_was(tmp_path):
    from torch_unisoma.config import dumps

    original = load_config(overrides=["model.hidden_channels=64", "data.scene='grasp'", "train.budget=30.0"])
    (tmp_path / "config.json").write_text(dumps(original))
    assert load_config(str(tmp_path / "config.json")) == original
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ConfigError, match="bad.json: not valid JSON"):
        load_config(str(tmp_path / "bad.json"))
