r"""Training settings: :class:`TrainConfig`, the recipes its unset settings default to,
and the check of every setting (which the configuration file's checks word their errors
with too)."""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields
from typing import Optional, Union

import torch

from ..utils.checks import is_positive_int
from .augment import AUGMENTS

__all__ = ["TrainConfig", "RECIPES", "OPTIMIZERS", "train_setting_problem"]


# What a recipe sets where a setting is left unset (None). "paper" is the authors' GPU
# recipe (1,000 scenes, 200 epochs); "small-data" is for what a user has: tens to hundreds
# of runs and minutes to hours of CPU (benchmarks/RESULTS.md compares the two).
RECIPES = {
    "paper": {"batch_size": 1, "lr": 3e-4, "warmup": 0.0, "clip": None, "every_increment": False,
              "augment": "none", "ema": 0.0},
    # the target frame alone: with every increment as a sample, stamp's tube error at 10
    # minutes was 4.4x the paper recipe's, without it 0.61x; on the CalculiX family every
    # increment is worth a few percent at most (RESULTS)
    "small-data": {"batch_size": 4, "lr": 3e-3, "warmup": 0.05, "clip": 1.0, "every_increment": False,
                   "augment": "none", "ema": 0.0},
}


@dataclass
class TrainConfig:
    r"""Training settings.

    Args:
        recipe (str): what the unset settings below default to: ``'small-data'``
            (tens to hundreds of runs, minutes to hours of CPU: batch 4, lr 3e-3 with a
            5 % warmup, gradients clipped at norm 1, the target frame only; at 10
            minutes, 3 seeds, 0.42x the paper recipe's displacement error on the
            ``stamp`` tube and 0.80x on its insert, level on the CalculiX family and
            1.04-1.09x on ``press``, ``benchmarks/RESULTS.md``) or ``'paper'`` (the
            authors' recipe: batch 1, lr 3e-4, no warmup, no clipping, the target frame
            only), for parity and the paper's tables. A setting given explicitly wins.
            (default: ``'small-data'``)
        epochs (int, optional): passes over the training split. Unset: ``100``, or, under a
            ``budget``, as many as it allows (the budget alone ends the run); given with a
            budget, the run ends at whichever comes first. (default: ``None``)
        batch_size (int, optional): scenes per step. (default: the recipe's)
        lr (float, optional): peak learning rate; cosine-annealed to
            ``lr * min_lr_ratio``. (default: the recipe's)
        min_lr_ratio (float): (default: ``0.1``)
        warmup (float, optional): the fraction of the schedule (steps, or the budget's
            wall-clock) over which the learning rate rises linearly from zero to ``lr``
            before the cosine; a higher peak ``lr`` needs it. (default: the recipe's)
        every_increment (bool, optional): long-time training items from every
            recorded frame of a run, not only its target frame (frame 0 → frame
            :math:`k` for every :math:`k`;
            :meth:`~torch_unisoma.datasets.SceneDataset.every_increment`): a run of
            :math:`T` frames teaches :math:`T - 1` loads. Evaluation keeps the target
            frame. (default: the recipe's)
        augment (str, optional): against overfitting a few runs, each training scene
            as a whole mapped by an exact symmetry of the physics: ``'rotate_z'`` turns it
            by a random angle about the vertical axis
            (:func:`~torch_unisoma.training.augment.turn_about_z`: a rigid motion, so an
            equally true sample), ``'mirror_xy'`` mirrors it in :math:`x` and/or
            :math:`y` (:func:`~torch_unisoma.training.augment.mirror_xy`; isotropic
            materials), ``'rotate_mirror_z'`` both; ``'none'``. (default: the recipe's)
        ema (float, optional): evaluate, and keep in ``best.pt`` and ``last.pt``, an
            exponential moving average of the weights with this decay per step (about
            ``1 / (1 - ema)`` steps of memory; :class:`~torch_unisoma.training.ema.WeightAverage`);
            ``0`` for the weights themselves. (default: the recipe's)
        weight_decay (float): weight decay: decoupled under ``'adamw'``, an L2 term
            added to the gradient under ``'adam'``. (default: ``0``)
        optimizer (str): ``'adamw'`` (decoupled decay) or ``'adam'`` (PyTorch's
            Adam, decay coupled into the gradient: the authors' optimizer). The two
            differ once ``weight_decay > 0``; with the authors' ``1e-5`` coupled
            decay their trained attention query/key weights shrink towards zero
            (to 1e-13 and below), which AdamW's decoupled decay does not do.
            (default: ``'adamw'``)
        flush_denormal (bool): on CPU, flush denormal floats to zero while training,
            where weights decayed towards zero would otherwise slow every kernel
            that touches them; results change only at float rounding.
            (default: ``True``)
        clip (float, optional): gradient-norm clip; ``0`` for none. (default: the recipe's)
        bf16 (bool): bf16 autocast for forward and loss. (default: ``False``)
        noise_std (float): rollout training noise on the input positions, in
            normalised units. (default: ``1e-3``)
        seed (int): data order, noise and initialisation. (default: ``0``)
        eval_every (int): epochs between evaluations. (default: ``1``)
        eval_interval (float, optional): also evaluate within an epoch, at the first step
            after this many seconds of wall-clock since the last evaluation, so that a
            model whose epochs outlast the budget still draws its curve (give
            ``eval_items`` too, so that each evaluation stays short: the budget counts it).
            ``None``: at epoch ends only. (default: ``None``)
        eval_items (int, optional): evaluate on at most this many items. (default: ``None``)
        checkpoint_every (float, optional): wall-clock seconds between saves of
            ``last.pt`` within an epoch, so that a run killed without warning (out of
            memory, a lost machine) loses at most this much; ``None``: at epoch ends
            only. Ctrl-C and SIGTERM always save the step reached. (default: ``600``)
        budget (float, optional): wall-clock seconds of the whole training loop
            (data loading, evaluation and checkpoints included: the time you
            wait); the schedule then follows the elapsed fraction of the budget.
            (default: ``None``)
        device (str): (default: ``'cpu'``)
        threads (int or str): CPU threads: ``'auto'`` starts with PyTorch's count and,
            on CPU, drops to the cores other processes leave free (and back) as it goes
            (:class:`~torch_unisoma.training.threads.ThreadGovernor`; the run's
            ``clocks`` and the report say what it did); a number fixes the count. A
            change of count changes the order of float sums, so a run that must
            repeat bit for bit (a resumed run against an uninterrupted one) fixes it.
            (default: ``'auto'``)
        progress (bool): show a progress bar (rank 0 only). (default: ``True``)
        balance_points (bool): under ``torchrun``, split each global batch across
            ranks by points instead of by count. (default: ``False``)
        select_on (list[str], optional): the quantities ``best.pt`` is chosen on, as
            the evaluation names them (``'displacement'``, ``'displacement_max'``,
            ``'geometry'``, a target field such as ``'stress'`` or ``'stress_at_peak'``;
            see :mod:`~torch_unisoma.training.engineering`): the validation error is then
            the mean over solids of these quantities' errors. ``None``: the paper's
            metrics (the evaluation's error). Long-time runs only; a rollout is chosen
            on its RMSE.
            (default: ``None``)
        ensemble (int): train this many members, seeds ``seed`` to ``seed + ensemble - 1``,
            each for ``budget / ensemble`` seconds (the budget is the whole run's), into
            ``out/member0``, ``out/member1``, …; the run is then scored as one
            :class:`~torch_unisoma.training.ensemble.Ensemble` (the members' mean, their
            spread as its uncertainty), and ``evaluate`` / ``predict`` take the run
            folder as its checkpoint. ``1``: one model. (default: ``1``)
        spread_head (bool): the model also predicts, per node and quantity, the size of its
            own error (a standard deviation fitted by a Gaussian likelihood beside the loss:
            :func:`~torch_unisoma.training.spread_loss`), so that one checkpoint says
            how sure it is, and an ensemble adds it to its members' disagreement
            (:class:`~torch_unisoma.training.ensemble.Ensemble`). The head is part of the
            model, built by ``build_predictor(..., spread_head=True)``, which a run
            configuration's training calls with this setting; a
            :class:`~torch_unisoma.training.Trainer` trains the head its predictor has.
            (default: ``False``)
    """

    recipe: str = "small-data"
    epochs: Optional[int] = None
    batch_size: Optional[int] = None
    lr: Optional[float] = None
    min_lr_ratio: float = 0.1
    warmup: Optional[float] = None
    every_increment: Optional[bool] = None
    augment: Optional[str] = None
    ema: Optional[float] = None
    weight_decay: float = 0.0
    optimizer: str = "adamw"
    flush_denormal: bool = True
    clip: Optional[float] = None
    bf16: bool = False
    noise_std: float = 1e-3
    seed: int = 0
    eval_every: int = 1
    eval_interval: Optional[float] = None
    eval_items: Optional[int] = None
    checkpoint_every: Optional[float] = 600.0
    budget: Optional[float] = None
    device: str = "cpu"
    threads: Union[int, str] = "auto"
    progress: bool = True
    balance_points: bool = False
    select_on: Optional[list] = None
    ensemble: int = 1
    spread_head: bool = False

    def __post_init__(self) -> None:
        if self.recipe not in RECIPES:
            raise ValueError(f"TrainConfig: recipe must be one of {sorted(RECIPES)}, got {self.recipe!r}")
        explicit_clip = self.clip is not None
        for name, value in RECIPES[self.recipe].items():
            if getattr(self, name) is None:
                setattr(self, name, value)
        if explicit_clip and self.clip == 0:
            self.clip = None                      # clip = 0: no clipping, whatever the recipe says
        for f in fields(self):
            problem = train_setting_problem(f.name, getattr(self, f.name))
            if problem:
                raise ValueError(f"TrainConfig: {f.name} {problem}")

    @property
    def epoch_limit(self) -> float:
        r"""The epochs the run may take: ``epochs``, or when unset 100 without a budget and
        no limit under one (a user who gives minutes means the minutes)."""
        if self.epochs is not None:
            return self.epochs
        return math.inf if self.budget else 100


OPTIMIZERS = {"adamw": torch.optim.AdamW, "adam": torch.optim.Adam}


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def train_setting_problem(name: str, value) -> Optional[str]:
    """What is wrong with ``value`` for the :class:`TrainConfig` field ``name``, or ``None``;
    the configuration's checks word their errors with it too."""
    if name == "recipe" and value not in RECIPES:
        return f"must be one of {sorted(RECIPES)}, got {value!r}"
    if name in ("epochs", "batch_size", "lr", "warmup", "every_increment", "augment", "ema") and value is None:
        return None                               # unset: the recipe's
    if name == "clip" and value == 0 and not isinstance(value, bool):
        return None                               # no clipping
    if name in ("epochs", "batch_size", "eval_every", "ensemble") and not is_positive_int(value):
        return f"must be a positive integer, got {value!r}"
    if name == "eval_items" and value is not None and not is_positive_int(value):
        return f"must be a positive integer or None (unset), got {value!r}"
    if name == "seed" and (isinstance(value, bool) or not isinstance(value, numbers.Integral)):
        return f"must be an integer, got {value!r}"
    if name == "lr" and not (_is_number(value) and value > 0):
        return f"must be a number > 0, got {value!r}"
    if name == "augment" and value != "none" and value not in AUGMENTS:
        return f"must be one of {['none'] + sorted(AUGMENTS)}, got {value!r}"
    if name == "warmup" and not (_is_number(value) and 0 <= value < 1):
        return f"must be a fraction of the schedule in [0, 1), got {value!r}"
    if name == "every_increment" and not isinstance(value, bool):
        return f"must be true or false, got {value!r}"
    if name == "ema" and not (_is_number(value) and 0 <= value < 1):
        return f"must be a decay in [0, 1) (0: no average), got {value!r}"
    if name == "min_lr_ratio" and not (_is_number(value) and 0 <= value <= 1):
        return f"must be a number in [0, 1], got {value!r}"
    if name in ("weight_decay", "noise_std") and not (_is_number(value) and value >= 0):
        return f"must be a number >= 0, got {value!r}"
    if name == "clip" and value is not None and not (_is_number(value) and value > 0):
        return f"must be a gradient norm > 0 or None (unset), got {value!r}"
    if name == "checkpoint_every" and value is not None and not (_is_number(value) and value > 0):
        return f"must be a number of seconds > 0 or None (unset), got {value!r}"
    if name == "eval_interval" and value is not None and not (_is_number(value) and value > 0):
        return f"must be a number of seconds > 0 or None (unset), got {value!r}"
    if name == "budget" and value is not None and not (_is_number(value) and value > 0):
        return f"must be a number of seconds > 0 or None (unset), got {value!r}"
    if name == "optimizer" and value not in OPTIMIZERS:
        return f"must be one of {sorted(OPTIMIZERS)}, got {value!r}"
    if name in ("flush_denormal", "bf16", "progress", "balance_points", "spread_head") and not isinstance(value, bool):
        return f"must be true or false, got {value!r}"
    if name == "device":
        return _device_problem(value)
    if name == "threads" and value != "auto" and not is_positive_int(value):
        return f"must be 'auto' or a positive number of threads, got {value!r}"
    if name == "select_on" and value is not None and not (
            isinstance(value, (list, tuple)) and value and all(isinstance(v, str) for v in value)):
        return f"must be a list of quantity names (e.g. [\"geometry\"]) or None (unset), got {value!r}"
    return None


def _device_problem(value) -> Optional[str]:
    try:
        device = torch.device(value)
    except (RuntimeError, TypeError):
        return f"must be a device name such as 'cpu', 'cuda' or 'cuda:1', got {value!r}"
    if device.type == "cuda":
        if not torch.cuda.is_available():
            return (f"is {value!r}, but CUDA is not available here (torch {torch.__version__}"
                    f"{', built without CUDA' if torch.version.cuda is None else ', no GPU visible'}); use 'cpu'")
        if device.index is not None and device.index >= torch.cuda.device_count():
            return f"is {value!r}, but this machine has {torch.cuda.device_count()} CUDA device(s)"
    elif device.type == "mps" and not torch.backends.mps.is_available():
        return f"is {value!r}, but MPS is not available here; use 'cpu'"
    return None
