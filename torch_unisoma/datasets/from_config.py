r"""The dataset a run configuration names: what the command line and the experiment
functions build their splits with."""
from __future__ import annotations

from typing import Optional

from .files import FileRuns
from .paper import PAPER_DATASETS
from .simulated import SimulatedScenes

__all__ = ["make_dataset"]


def make_dataset(config: dict, split: str, task: Optional[str] = None, progress: bool = True):
    r"""The dataset a validated run configuration (:mod:`torch_unisoma.config`) names for
    ``split``: simulated scenes, your own runs (:class:`FileRuns`) or a paper dataset;
    ``task`` overrides ``data.task``."""
    data = config["data"]
    task = task or data["task"]
    progress = progress and config["train"]["progress"]       # train.progress = false quiets every bar
    if data["source"] == "simulated":
        count = {"train": data["num_train"], "eval": data["num_eval"], "test": data["num_test"]}[split]
        kwargs = {"frames": data["frames"]} if data["frames"] else {}
        return SimulatedScenes(data["root"], data["scene"], split=split, task=task, num_samples=count,
                               seed=data["seed"], ood=data["ood"], k=data["k"], materials=data["materials"],
                               progress=progress, **kwargs)
    if data["source"] == "files":
        return FileRuns(data["manifest"], split=split, task=task, k=data["k"], progress=progress,
                        root=data["cache"])
    if data["scene"] not in PAPER_DATASETS:
        raise ValueError(f"config: 'data.scene' must be one of {sorted(PAPER_DATASETS)} for source 'paper', "
                         f"got {data['scene']!r}")
    return PAPER_DATASETS[data["scene"]](data["root"], split=split, task=task, k=data["k"], frames=data["frames"])
