r"""The training loop for any of the three models: Adam(W) with the paper's
schedule, optional clipping and bf16 autocast, evaluation every ``eval_every``
epochs, best and last checkpoints, resume, and a wall-clock budget."""
from __future__ import annotations

import contextlib
import math
import os
import signal
import time
from dataclasses import asdict
from typing import Callable, Optional, Sequence

import torch
from torch_geometric.loader import DataLoader
from tqdm.auto import tqdm

from . import distributed
from ..data.validate import MESH_EDGE
from ..utils.signals import StopAfterStep
from .augment import AUGMENTS, check_turnable, jitter_positions
from .checkpoint import check_same_model, dataset_record, load_checkpoint, save_checkpoint
from .clock import RunClock
from .ema import WeightAverage
from .evaluate import evaluate, evaluate_rollout
from .losses import mse_loss, relative_l2_loss, spread_loss
from .predictor import Predictor
from .selection import SELECTION_RULE, check_select_on, displacement_words, selected_error, smoothed
from .state import TrainState
from .threads import ThreadGovernor
from .train_config import OPTIMIZERS, TrainConfig

__all__ = ["TrainConfig", "Trainer", "NonFiniteLossError", "TrainingInterrupted", "SELECTION_RULE"]


class NonFiniteLossError(FloatingPointError):
    """The loss became NaN or Inf; the message names epoch, batch and scenes."""


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM stopped training after a whole step, which ``last.pt`` holds;
    ``signum`` is the signal's number."""

    def __init__(self, message: str, signum: int = signal.SIGINT) -> None:
        super().__init__(message)
        self.signum = int(signum)


def _seconds(value: float) -> str:
    """Whole seconds, with a decimal under 10 s (a small run's epoch would read "0 s")."""
    return f"{value:.1f} s" if value < 10 else f"{value:.0f} s"


class Trainer:
    r"""Trains ``predictor`` (a model and its fitted normaliser) on ``train_set``.

    ``task='longtime'`` minimises the relative L2 per quantity per solid summed
    with equal weights; ``task='rollout'`` the MSE of the normalised next-step
    displacement, with Gaussian noise on the input positions (the target is
    corrected so that it still reaches the true next positions).

    Checkpoints ``last.pt`` (every epoch) and ``best.pt`` (best evaluation
    error) go to ``out_dir``. :meth:`resume` continues from ``last.pt`` to the
    same result as an uninterrupted run (epoch-based runs; a wall-clock budget
    depends on the machine's speed).
    """

    def __init__(self, predictor: Predictor, train_set, eval_set=None, config: TrainConfig = TrainConfig(),
                 out_dir: Optional[str] = None, log: Optional[Callable[[str], None]] = None) -> None:
        for name, dataset in (("train", train_set), ("eval", eval_set)):
            if dataset is not None and dataset.schema != predictor.model.schema:
                raise ValueError(f"Trainer: the {name} set has {dataset.schema!r}, but the model was built for "
                                 f"{predictor.model.schema!r}")
        self.predictor = predictor.to(config.device)
        if config.augment != "none":
            sample = train_set[0]
            edges = sample[MESH_EDGE].edge_attr.size(1) if MESH_EDGE in sample.edge_types else None
            check_turnable(train_set.quantities, edges)
        if config.every_increment and hasattr(train_set, "every_increment"):
            train_set = train_set.every_increment()  # the training items only; evaluation keeps its target frame
        self.train_set, self.eval_set = train_set, eval_set
        self.config = config
        self.task = train_set.task
        self.quantities = train_set.quantities
        self.schema = train_set.schema
        self.out_dir = out_dir
        self.log = log or (lambda message: None)
        self.state = TrainState()
        self._stop = StopAfterStep(lambda name: self.log(f"{name}: saving after this step (again to stop at once)"))
        # wall-clock of the last step and the last evaluation, and their sum as the ranks agreed it
        self._step_wall = self._eval_wall = self._ahead = 0.0
        self.rank, self.world_size = distributed.world()
        self.main = self.rank == 0
        self.sampler = distributed.GlobalBatchSampler(
            len(train_set), config.batch_size, self.world_size, self.rank, config.seed,
            sizes=distributed.item_sizes(train_set) if config.balance_points and self.world_size > 1 else None)
        self.network = self.predictor
        if self.world_size > 1:
            from torch.nn.parallel import DistributedDataParallel

            device_ids = [torch.device(config.device).index] if config.device.startswith("cuda") else None
            self.network = DistributedDataParallel(self.predictor, device_ids=device_ids)
        params = [p for p in predictor.parameters() if p.requires_grad]
        fused = config.device.startswith("cuda") or config.device == "cpu"
        self.optimizer = OPTIMIZERS[config.optimizer](params, lr=config.lr, weight_decay=config.weight_decay,
                                                      fused=fused)
        self.average = WeightAverage(self.predictor, config.ema) if config.ema else None
        self.steps_per_epoch = len(self.sampler)
        if config.select_on:
            check_select_on(self.task, self.quantities, config.select_on)

    # -- schedule -------------------------------------------------------------------
    def progress(self) -> float:
        """Fraction of the run done, by steps or, with a budget, by wall-clock."""
        total = self.config.epoch_limit * self.steps_per_epoch
        fraction = self.state.step / max(total, 1)
        if self.config.budget:
            fraction = max(fraction, self.state.wall_seconds / self.config.budget)
        return min(1.0, fraction)

    def lr(self) -> float:
        c = self.config
        low, progress = c.lr * c.min_lr_ratio, self.progress()
        if progress < c.warmup:
            return c.lr * max(progress / c.warmup, 1e-3)
        rest = (progress - c.warmup) / (1 - c.warmup)
        return low + (c.lr - low) * 0.5 * (1 + math.cos(math.pi * rest))

    # -- one step --------------------------------------------------------------------
    def _loss(self, data, generator: Optional[torch.Generator]):
        norm = self.predictor.normalizer
        if self.config.augment != "none":
            data = AUGMENTS[self.config.augment](data, generator)
        physical = data["deformable"].y        # as recorded, before the jitter: which quantities each solid has
        if self.task == "rollout" and self.config.noise_std > 0:
            scale = norm.deformable_std[data["deformable"].object_id, :3]
            data = jitter_positions(data, self.config.noise_std, scale, generator)
        store = data["deformable"]
        target = norm.targets(store.y, store.object_id)
        with torch.autocast(device_type=self.config.device.split(":")[0], dtype=torch.bfloat16,
                            enabled=self.config.bf16):
            out, spread = self.predictor.split(self.network(data))     # spread: None without a head
        batch = getattr(store, "batch", None)
        if self.task == "rollout":
            loss = mse_loss(out, target)
        else:
            loss = relative_l2_loss(out, target, store.object_id, batch, self.schema.num_deformable,
                                    self.quantities, physical=physical)
        if spread is not None:
            loss = loss + spread_loss(out, spread, target, store.object_id, batch, self.schema.num_deformable,
                                      self.quantities, physical=physical)
        return loss

    def step(self, data, generator: Optional[torch.Generator] = None, batch: Optional[int] = None) -> float:
        r"""One optimisation step on the batch ``data`` (already on the device) at the
        schedule's learning rate; returns the loss. ``generator`` draws the rollout
        noise (default: torch's global generator). A NaN or Inf loss raises
        :class:`NonFiniteLossError`, naming epoch, batch and scenes, before the
        weights change."""
        for group in self.optimizer.param_groups:
            group["lr"] = self.lr()
        loss = self._loss(data, generator)
        if not torch.isfinite(loss):
            where = f" on rank {self.rank}" if self.world_size > 1 else ""
            at = f", batch {batch}" if batch is not None else ""
            raise NonFiniteLossError(
                f"loss became {float(loss)} at epoch {self.state.epoch + 1}{at}{where} ({self._scenes(data)}); "
                f"the last good checkpoint is {self._path('last.pt') or 'not written (no out_dir)'}")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.config.clip:
            torch.nn.utils.clip_grad_norm_(self.predictor.parameters(), self.config.clip)
        self.optimizer.step()
        if self.average is not None:
            self.average.update(self.predictor)
        return float(loss.detach())

    def _scenes(self, data) -> str:
        if "trajectory" in data:
            pairs = zip(data.trajectory.view(-1).tolist(), data.frame.view(-1).tolist())
            return ", ".join(f"trajectory {t} frame {f}" for t, f in pairs)
        return "unknown scenes"

    # -- the loop --------------------------------------------------------------------
    def train(self) -> TrainState:
        r"""Runs the loop to ``config.epoch_limit`` (or the budget). Ctrl-C or SIGTERM stops it
        after the step under way, saves that step in ``last.pt`` and raises
        :class:`TrainingInterrupted`; :meth:`resume` then continues from that very step
        (a second Ctrl-C stops at once)."""
        # set_flush_denormal is process-wide and returns only whether the CPU supports it:
        # it is switched on for the loop and back off (torch's default) after it
        flush = self.config.flush_denormal and self.config.device == "cpu" and torch.set_flush_denormal(True)
        threads = torch.get_num_threads()          # the thread count is process-wide too: put back after
        if self.config.threads != "auto":
            torch.set_num_threads(int(self.config.threads))
        self._stop_agreed = False           # under DDP: whether a signal reached any rank
        try:
            with self._stop:
                return self._train()
        finally:
            torch.set_num_threads(threads)
            if flush:
                torch.set_flush_denormal(False)

    def _stopping(self) -> bool:
        # under DDP every rank must stop at the same step: only the agreed flag counts
        return self._stop_agreed if self.world_size > 1 else self._stop.requested

    def _noise(self, epoch: int, batch: int) -> torch.Generator:
        """The rollout noise of one step, seeded by (seed, epoch, batch, rank), so that a
        run resumed at any step draws what the uninterrupted run drew."""
        seed = ((self.config.seed * 1_000_003 + epoch) * 1_000_033 + batch) * 257 + self.rank
        return torch.Generator().manual_seed(seed % (1 << 63))

    def _train(self) -> TrainState:
        self.clock = RunClock(self.state, self.config.device)
        governor = ThreadGovernor(log=self.log) if self.config.threads == "auto" and self.config.device == "cpu" \
            else None
        bar = self._progress_bar()
        self._saved_at = self._evaluated_at = self.clock.wall()
        while self.state.epoch < self.config.epoch_limit and not self._out_of_budget():
            batches = self._epoch_batches()
            losses = self.state.epoch_losses
            for b, data in enumerate(DataLoader(self.train_set, batch_sampler=batches[self.state.batch:]),
                                     start=self.state.batch):      # batch > 0 when resumed within the epoch
                if self._out_of_budget() or self._stopping():
                    break
                losses.append(self._timed_step(data, b, governor))
                self._show(bar, losses[-1])
                self._evaluate_within_epoch(b, len(batches), losses)
                self._checkpoint_within_epoch()
            if self._stopping():
                bar.close()
                self._save_interrupted(len(batches))
            self._end_epoch(losses)
        bar.close()
        self.clock.update()
        return self.state

    def _progress_bar(self):
        r"""One bar for the run: steps when epoch-bound, wall-clock seconds under a budget."""
        c = self.config
        self._bar_total = c.budget if c.budget else c.epoch_limit * self.steps_per_epoch
        return tqdm(total=self._bar_total,
                    initial=min(self._bar_total, self.state.wall_seconds if c.budget else self.state.step),
                    desc="training", unit="s" if c.budget else "step",
                    disable=None if c.progress and self.main else True,
                    bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} {unit} [{elapsed}<{remaining}{postfix}]")

    def _epoch_batches(self) -> list:
        r"""The batches of the epoch under way, in this rank's order for it."""
        self.predictor.train()
        self.sampler.set_epoch(self.state.epoch)
        return list(self.sampler)

    def _timed_step(self, data, b: int, governor: Optional[ThreadGovernor]) -> float:
        r"""One optimiser step on batch ``b``, timed (the compute alone: what ``ms/step``
        reports), counted, and shown to the thread governor; returns its loss."""
        start = time.perf_counter()
        loss = self.step(data.to(self.config.device), self._noise(self.state.epoch, b), batch=b)
        if self.config.device.startswith("cuda"):
            torch.cuda.synchronize()
        self._step_wall = time.perf_counter() - start
        self.state.seconds += self._step_wall
        self._agree()
        self.state.step += 1
        change = governor.step(self.clock.wall(), self.state.step) if governor is not None else None
        if change:
            self.state.thread_changes.append(change)
        self.state.batch = b + 1
        return loss

    def _show(self, bar, loss: float) -> None:
        c = self.config
        bar.update(max(0.0, min(self.state.wall_seconds, self._bar_total) - bar.n) if c.budget else 1)
        speed = self.state.step / max(self.state.seconds, 1e-9)
        bar.set_postfix_str(f"epoch {self.state.epoch + 1}, loss {loss:#.4g}, lr {self.lr():.2e}, "
                            f"{speed:.1f} steps/s", refresh=False)

    def _evaluate_within_epoch(self, b: int, num_batches: int, losses: Sequence[float]) -> None:
        r"""An evaluation every ``eval_interval`` seconds of wall-clock, for epochs that
        outlast it (the epoch's end evaluates anyway)."""
        c = self.config
        if (c.eval_interval and self.main and self.eval_set is not None
                and self.clock.wall() - self._evaluated_at >= c.eval_interval
                and b + 1 < num_batches and not self._out_of_budget()):
            self._evaluate(f"epoch {self.state.epoch + 1}, step {self.state.step}", losses)
            self._saved_at = self.clock.wall()

    def _checkpoint_within_epoch(self) -> None:
        r"""``last.pt`` every ``checkpoint_every`` seconds, so that a killed run loses little."""
        if self.config.checkpoint_every and self.clock.wall() - self._saved_at >= self.config.checkpoint_every:
            self.clock.update()
            self._save("last.pt")
            self._saved_at = self.clock.wall()

    def _end_epoch(self, losses: Sequence[float]) -> None:
        r"""The epoch's mean loss, its evaluation (every ``eval_every`` epochs, and the last),
        and ``last.pt``."""
        self.state.epoch += 1
        self.state.batch, self.state.epoch_losses = 0, []
        self.state.history.append(sum(losses) / max(len(losses), 1))
        last_epoch = self.state.epoch >= self.config.epoch_limit or self._out_of_budget()
        if self.main and self.eval_set is not None and (self.state.epoch % self.config.eval_every == 0 or last_epoch):
            self._evaluate(f"epoch {self.state.epoch}", [self.state.history[-1]])
        self.clock.update()
        self._save("last.pt")
        self._saved_at = self.clock.wall()
        distributed.barrier()          # the other ranks wait for rank 0's evaluation and checkpoint

    def _evaluate(self, when: str, losses: Sequence[float]) -> None:
        """One evaluation: a point of the curve, the log line, and best.pt if it is the best."""
        began = self.clock.wall()
        with self._averaged():
            error, metrics = self.evaluate_error()
        self._eval_wall = self.clock.wall() - began
        s = self.state
        s.smoothed = smoothed(s.smoothed, error)
        s.curve.append({"step": s.step, "seconds": s.seconds, "wall_seconds": self.clock.wall(),
                        "error": error, "smoothed": s.smoothed, "metrics": metrics})
        loss = sum(losses) / max(len(losses), 1)
        self.log(f"{when}: train loss {loss:#.4g}, eval error {error:#.4g} "
                 f"(smoothed {s.smoothed:#.4g}){displacement_words(metrics, self.eval_set)}, "
                 f"{_seconds(self.clock.wall())} wall, {_seconds(s.seconds)} in steps")
        self._evaluated_at = self.clock.wall()
        if s.smoothed < s.best:
            s.best, s.best_epoch, s.best_step = s.smoothed, s.epoch + (1 if s.batch else 0), s.step
            self.clock.update()
            self._save("best.pt")

    def _agree(self) -> None:
        """Every rank must stop at the same step: under a budget they all take rank 0's
        wall-clock, and a signal that reached any rank stops them all."""
        seconds = self.clock.wall()
        ahead = self._step_wall + self._eval_wall        # what the next step and an evaluation would take
        if self.world_size == 1:
            self.state.wall_seconds, self._ahead = seconds, ahead
            return
        value = torch.tensor([seconds if self.main else 0.0, float(self._stop.requested),
                              ahead if self.main else 0.0], dtype=torch.float64)
        value = distributed.all_reduce_sum(value)
        self.state.wall_seconds = float(value[0]) if self.config.budget else seconds
        self._ahead = float(value[2])                   # rank 0's, which evaluates: every rank stops together
        self._stop_agreed = bool(value[1] > 0)

    def _save_interrupted(self, batches: int) -> None:
        self.clock.update()
        self._save("last.pt")
        distributed.barrier()
        s = self.state
        raise TrainingInterrupted(
            f"training stopped by {self._stop.name or 'a signal to another rank'} at epoch {s.epoch + 1}, "
            f"batch {s.batch} of {batches} (step {s.step}); "
            + (f"{self._path('last.pt')} holds that step: continue from it with train --resume (the demo: "
               f"the same command again; the API: Trainer.resume())"
               if self.out_dir else "no out_dir, so nothing was saved"), self._stop.signum)

    def _out_of_budget(self) -> bool:
        r"""Whether the budget is spent, or would be by the next step and the evaluation
        that closes the run (as long as the last ones took): a run stops before the step
        that would pass its budget, rather than after it."""
        return bool(self.config.budget) and self.state.wall_seconds + self._ahead >= self.config.budget

    def evaluate_error(self) -> tuple[float, dict]:
        r"""The validation error (over ``select_on``'s quantities where it is set) and,
        for long-time runs, the metrics per solid and quantity."""
        if self.task == "rollout":
            result = evaluate_rollout(self.predictor, self.eval_set, self.config.device,
                                      max_trajectories=self.config.eval_items)
            return result["rmse_all"], {}
        result = evaluate(self.predictor, self.eval_set, self.config.device, max_items=self.config.eval_items)
        return selected_error(result, self.config.select_on), result["metrics"]

    # -- checkpoints ---------------------------------------------------------------------
    def _path(self, name: str) -> Optional[str]:
        return os.path.join(self.out_dir, name) if self.out_dir else None

    def _save(self, name: str) -> None:
        path = self._path(name)
        if path is None or not self.main:
            return
        # with train.ema the checkpoint's weights are the average (what evaluation scored), and
        # the optimizer's own weights go beside it, for resuming
        trained = {} if self.average is None else {
            "trained_state_dict": {k: v.clone() for k, v in self.predictor.state_dict().items()},
            "average": self.average.state_dict()}
        with self._averaged():
            save_checkpoint(path, self.predictor, self.optimizer, state=asdict(self.state),
                            config=asdict(self.config), task=self.task, **dataset_record(self.train_set),
                            **trained)

    def _averaged(self):
        """The predictor with the averaged weights in place (train.ema), or as it is."""
        return contextlib.nullcontext() if self.average is None else self.average.applied(self.predictor)

    def resume(self, path: Optional[str] = None) -> "Trainer":
        """Loads weights, normaliser, optimizer and progress from ``path`` (default ``out_dir/last.pt``)."""
        path = path or self._path("last.pt")
        payload = load_checkpoint(path, map_location=self.config.device)
        check_same_model(payload, self.predictor.model, path)
        progress = payload["progress"]
        self.predictor.load_state_dict(progress.get("trained_state_dict", payload["state_dict"]))
        if self.average is not None:
            if "average" in progress:
                self.average.load_state_dict(progress["average"])
            else:                                     # a run without the average: it starts from here
                self.average = WeightAverage(self.predictor, self.config.ema)
        self.optimizer.load_state_dict(payload["optimizer"])
        self.state = TrainState(**progress["state"])
        within = f" (epoch {self.state.epoch + 1}, batch {self.state.batch})" if self.state.batch else ""
        self.log(f"resumed from {path} at epoch {self.state.epoch}{within}")
        before = progress.get("config", {}).get("select_on")
        if before != self.config.select_on:
            # the smoothed curve and its minimum were of other quantities: choose afresh from here
            self.state.best, self.state.smoothed, self.state.best_epoch = math.inf, None, 0
            self.state.best_step = None
            self.log(f"select_on is {self.config.select_on} where the run had {before}: best.pt is chosen "
                     "afresh from the next evaluation on")
        return self
