r"""Datasets of multi-solid scenes in the scene contract, each with its ``.schema``."""
from .base import SceneDataset
from .files import FileRuns
from .from_config import make_dataset
from .manifest import read_manifest
from .paper import (BilateralStamping, CavityExtruding, CavityGrasping, DeformingPlate, PaperDataset, RiceGrip,
                    TissueManipulation, UnilateralStamping)
from ..data.quantity import Quantity
from .simulated import SimulatedScenes

PAPER_DATASETS = {
    "deforming_plate": DeformingPlate,
    "cavity_grasping": CavityGrasping,
    "tissue_manipulation": TissueManipulation,
    "rice_grip": RiceGrip,
    "bilateral_stamping": BilateralStamping,
    "unilateral_stamping": UnilateralStamping,
    "cavity_extruding": CavityExtruding,
}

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
