r"""Run under torchrun by test_distributed.py: trains on a cached tiny dataset and
saves this rank's weights and normaliser, so the test can compare ranks.

``STOP_RANK`` / ``STOP_STEP`` in the environment send SIGTERM to that rank after that
step (the run then ends interrupted, checkpoint in ``out/run``); ``RESUME=1`` resumes
from it."""
import json
import os
import signal
import sys

import torch

from torch_unisoma.datasets import SimulatedScenes
from torch_unisoma.training import TrainConfig, Trainer, build_predictor, distributed

root, out, batch_size = sys.argv[1], sys.argv[2], int(sys.argv[3])
fail_rank = int(sys.argv[4]) if len(sys.argv) > 4 else -1
model_options = json.loads(sys.argv[5]) if len(sys.argv) > 5 else {}       # extra Unisoma kwargs
rank, world_size, device = distributed.setup("cpu")
with distributed.named_failures():
    if rank == fail_rank:
        raise RuntimeError("injected failure")
    distributed.barrier()          # the healthy rank waits here for the failed one
train = SimulatedScenes(root, "press", "train", num_samples=8, steps=40, frames=5, progress=False, workers=1)
predictor = build_predictor("unisoma", train, dict(hidden_channels=16, num_slices=4, heads=2, mlp_ratio=2, **model_options),
                            seed=0)
trainer = Trainer(predictor, train, None, TrainConfig(epochs=2, batch_size=batch_size, progress=False, seed=3, threads=1),
                  out_dir=f"{out}/run" if "STOP_STEP" in os.environ or "RESUME" in os.environ else None)
if rank == int(os.environ.get("STOP_RANK", -1)):
    real_step = trainer.step

    def step(*args, **kwargs):
        loss = real_step(*args, **kwargs)
        if trainer.state.step + 1 == int(os.environ["STOP_STEP"]):
            os.kill(os.getpid(), signal.SIGTERM)
        return loss

    trainer.step = step
if os.environ.get("RESUME"):
    trainer.resume()
try:
    trainer.train()
except KeyboardInterrupt as stop:
    with open(f"{out}/stopped_rank{rank}.txt", "w") as f:
        f.write(f"{type(stop).__name__}: {stop}")
    distributed.teardown()
    sys.exit(0)
tag = "_".join([f"{k}-{v}" for k, v in model_options.items()] + (["resumed"] if os.environ.get("RESUME") else []))
torch.save(predictor.state_dict(), f"{out}/rank{rank}_of{world_size}{'_' + tag if tag else ''}.pt")
distributed.teardown()
