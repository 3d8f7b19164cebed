import pytest

from torch_unisoma.config import ConfigError, load_config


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
