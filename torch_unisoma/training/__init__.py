r"""Normalisation, losses, metrics, the trainer, rollout and checkpoints."""
from .checkpoint import load_checkpoint, predictor_from_checkpoint, save_checkpoint
from .ensemble import Calibration, Ensemble
from .evaluate import evaluate, evaluate_rollout
from .losses import mse_loss, relative_l2_loss, scene_metrics, spread_from_raw, spread_loss
from .normalize import SceneNormalizer
from .predictor import Predictor, TrivialPredictor
from .rom import NotApplicable, ReducedOrderModel, engineers_rom, fit_rom, rom_row, score_rom
from .rollout import rollout, rollout_rmse, rollout_steps
from .setup import build_predictor, predictor_for
from .train_config import TrainConfig
from .trainer import NonFiniteLossError, Trainer, TrainingInterrupted

__all__ = [
    "SceneNormalizer",
    "Predictor",
    "TrivialPredictor",
    "ReducedOrderModel",
    "Ensemble",
    "Calibration",
    "NotApplicable",
    "rom_row",
    "fit_rom",
    "score_rom",
    "engineers_rom",
    "build_predictor",
    "predictor_for",
    "relative_l2_loss",
    "spread_loss",
    "spread_from_raw",
    "mse_loss",
    "scene_metrics",
    "evaluate",
    "evaluate_rollout",
    "rollout",
    "rollout_rmse",
    "rollout_steps",
    "TrainConfig",
    "Trainer",
    "NonFiniteLossError",
    "TrainingInterrupted",
    "save_checkpoint",
    "load_checkpoint",
    "predictor_from_checkpoint",
]
