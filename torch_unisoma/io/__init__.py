r"""Mesh files in (meshio, trimesh; Abaqus assemblies; time series) and VTU out (ParaView)."""
from .read import SolidMesh, check_motion, read_mesh, read_solid, read_tool, scene_from_files, solid_mesh
from .series import read_frames
from .write import default_quantities, export_item, export_scene, safe_name, write_pvd, write_vtu

__all__ = ["SolidMesh", "read_mesh", "solid_mesh", "read_solid", "read_tool", "read_frames", "check_motion",
           "scene_from_files", "write_vtu", "write_pvd", "export_scene", "export_item", "default_quantities",
           "safe_name"]
