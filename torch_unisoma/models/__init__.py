r"""Whole models with ``forward(data) -> Tensor [N_d, out_channels]``."""
from .graphsage import GraphSAGE
from .meshgraphnet import MeshGraphNet
from .transolver import Transolver
from .unisoma import Unisoma

MODELS = {"unisoma": Unisoma, "meshgraphnet": MeshGraphNet, "graphsage": GraphSAGE, "transolver": Transolver}

__all__ = ["Unisoma", "MeshGraphNet", "GraphSAGE", "Transolver", "MODELS"]
