r"""Whole models with ``forward(data) -> Tensor [N_d, out_channels]``."""
from .graphsage import GraphSAGE
from .meshgraphnet import MeshGraphNet
from .unisoma import Unisoma

MODELS = {"unisoma": Unisoma, "meshgraphnet": MeshGraphNet, "graphsage": GraphSAGE}

__all__ = ["Unisoma", "MeshGraphNet", "GraphSAGE", "MODELS"]
