r"""PyG transforms for multi-solid scenes."""
from .knn import ObjectKNNGraph, object_knn_graph

__all__ = ["ObjectKNNGraph", "object_knn_graph"]
