r"""The package's own scene generator (MuJoCo FE solids and box tools)."""
from .families import FAMILIES, Family
from .mujoco_run import SceneSpec, Solid, Tool, run_scene  # mujoco itself is imported on the first run

__all__ = ["FAMILIES", "Family", "SceneSpec", "Solid", "Tool", "run_scene"]
