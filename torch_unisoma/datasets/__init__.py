r"""Datasets of multi-solid scenes in the scene contract, each with its ``.schema``."""
from .base import SceneDataset
from .files import FileRuns
from .from_config import make_dataset
from .manifest import read_manifest
from .paper import (PAPER_DATASETS, BilateralStamping, CavityExtruding, CavityGrasping, DeformingPlate,
                    PaperDataset, RiceGrip, TissueManipulation, UnilateralStamping)
from ..data.quantity import Quantity
from .simulated import SimulatedScenes

__all__ = [
    "SceneDataset",
    "PaperDataset",
    "Quantity",
    "DeformingPlate",
    "CavityGrasping",
    "TissueManipulation",
    "RiceGrip",
    "BilateralStamping",
    "UnilateralStamping",
    "CavityExtruding",
    "SimulatedScenes",
    "FileRuns",
    "read_manifest",
    "make_dataset",
    "PAPER_DATASETS",
]
