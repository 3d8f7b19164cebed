r"""Small helpers the package's modules share."""
from .atomic import atomic_path

__all__ = ["atomic_path"]
