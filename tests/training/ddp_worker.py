r"""Run under torchrun by test_distributed.py: trains on a cached tiny dataset and
saves this rank's weights and normaliser, so the test can compare ranks."""
import json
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
Trainer(predictor, train, None, TrainConfig(epochs=2, batch_size=batch_size, progress=False, seed=3)).train()
tag = "_".join(f"{k}-{v}" for k, v in model_options.items())
torch.save(predictor.state_dict(), f"{out}/rank{rank}_of{world_size}{'_' + tag if tag else ''}.pt")
distributed.teardown()
