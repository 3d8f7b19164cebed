r"""torch_unisoma: Unisoma (ICML 2025) and baselines for multi-solid mechanics on PyG ``HeteroData``."""
from . import compat, data, datasets, io, models, nn, ops, training, transforms
from .data import SceneSchema, make_scene, random_scene, validate_scene
from .models import GraphSAGE, MeshGraphNet, Transolver, Unisoma

__version__ = "0.1.0"      # the one place the version is kept (pyproject reads it)

__all__ = [
    "SceneSchema",
    "validate_scene",
    "make_scene",
    "random_scene",
    "Unisoma",
    "MeshGraphNet",
    "GraphSAGE",
    "Transolver",
    "compat",
    "data",
    "datasets",
    "io",
    "models",
    "nn",
    "ops",
    "training",
    "transforms",
    "__version__",
]
