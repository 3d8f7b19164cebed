r"""Mesh files in (meshio, trimesh) and VTU out (ParaView)."""
from .read import read_solid, read_tool, scene_from_files
from .write import export_scene, write_vtu

__all__ = ["read_solid", "read_tool", "scene_from_files", "write_vtu", "export_scene"]
