import pytest

pytest.importorskip("mujoco")

from torch_unisoma.datasets import SimulatedScenes  # noqa: E402

FAST = dict(steps=40, frames=5, progress=False, workers=1)


@pytest.fixture(scope="session")
def press(tmp_path_factory):
    """Tiny simulated press scenes, train/eval splits, generated once per session."""
    root = str(tmp_path_factory.mktemp("press"))
    return (SimulatedScenes(root, "press", "train", num_samples=6, **FAST),
            SimulatedScenes(root, "press", "eval", num_samples=3, **FAST))


@pytest.fixture(scope="session")
def grasp_rollout(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("grasp"))
    return (SimulatedScenes(root, "grasp", "train", task="rollout", num_samples=3, **FAST),
            SimulatedScenes(root, "grasp", "eval", task="rollout", num_samples=2, **FAST))
