r"""The scene contract: :class:`SceneSchema`, :func:`validate_scene`, scene builders."""
from .design import design_names, design_vector
from .quantity import Quantity
from .scene import make_scene, num_scenes, random_scene
from .schema import SceneSchema
from .units import unit_name
from .validate import MESH_EDGE, validate_scene

__all__ = ["SceneSchema", "Quantity", "validate_scene", "make_scene", "random_scene", "MESH_EDGE", "num_scenes",
           "unit_name", "design_vector", "design_names"]
