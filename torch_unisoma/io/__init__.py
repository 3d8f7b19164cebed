r"""Mesh files in (meshio, trimesh; Abaqus assemblies; time series; a deck's materials) and VTU out (ParaView)."""
from .decks import read_materials, solid_material
from .pickles import write_frames_pickle
from .scenes import scene_from_files
from .solids import SolidMesh, read_mesh, read_solid, solid_mesh
from .tools import check_motion, read_tool
from .series import read_frames
from .write import default_quantities, export_scene, safe_name, write_pvd, write_vtu

__all__ = ["SolidMesh", "read_mesh", "solid_mesh", "read_solid", "read_tool", "read_frames", "check_motion",
           "scene_from_files", "write_vtu", "write_pvd", "export_scene", "default_quantities",
           "safe_name",
           "write_frames_pickle", "read_materials", "solid_material"]
