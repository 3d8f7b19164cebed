r"""Small helpers the package's modules share."""
from .atomic import atomic_path
from .memory import release_freed_memory

__all__ = ["atomic_path", "release_freed_memory"]
