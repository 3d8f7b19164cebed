r"""PyG transforms for multi-solid scenes."""
from .knn import ObjectKNNGraph

__all__ = ["ObjectKNNGraph"]
