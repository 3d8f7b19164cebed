r"""Training throughput per added process under torchrun (DDP), on CPU processes
with gloo here, on GPUs with NCCL where present.

    python benchmarks/distributed.py --procs 1 2 --device cpu

Each configuration trains Unisoma (paper settings) on simulated grasp scenes for a
fixed number of steps with ``train.batch_size`` scenes per rank, one thread per
process on CPU, and reports scenes per second (all ranks together).
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time


def inner(root: str, steps: int, batch_size: int, device: str) -> None:
    import torch

    from torch_unisoma.datasets import SimulatedScenes
    from torch_unisoma.training import TrainConfig, Trainer, build_predictor, distributed

    rank, world, device = distributed.setup(device)
    train = SimulatedScenes(root, "grasp", "train", num_samples=64, progress=False, workers=1)
    predictor = build_predictor("unisoma", train, seed=0)
    epochs = max(1, -(-steps * batch_size * world // len(train)))
    trainer = Trainer(predictor, train, None, TrainConfig(epochs=1, batch_size=batch_size, progress=False,
                                                          device=device))
    trainer.train()                                   # warm-up epoch
    distributed.barrier()
    start = time.perf_counter()
    trainer.config.epochs = 1 + epochs
    trainer.train()
    distributed.barrier()
    seconds = time.perf_counter() - start
    if rank == 0:
        scenes = (trainer.state.step - len(trainer.sampler)) * batch_size * world
        print(json.dumps({"procs": world, "scenes_per_s": scenes / seconds, "steps": trainer.state.step,
                          "device": device, "torch": torch.__version__}))
    distributed.teardown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--procs", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--root", default="data")
    parser.add_argument("--json")
    parser.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.inner:
        inner(args.root, args.steps, args.batch_size, args.device)
        return
    from torch_unisoma.datasets import SimulatedScenes

    SimulatedScenes(args.root, "grasp", "train", num_samples=64)          # generate once, outside the timing
    rows = []
    for n in args.procs:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        cmd = [sys.executable, "-m", "torch.distributed.run", f"--nproc_per_node={n}", "--master_addr=127.0.0.1",
               f"--master_port={port}", __file__, "--inner", "--root", args.root, "--steps", str(args.steps),
               "--batch-size", str(args.batch_size), "--device", args.device]
        env = dict(os.environ, OMP_NUM_THREADS="1") if args.device == "cpu" else dict(os.environ)
        done = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if done.returncode:
            print(done.stderr[-3000:], file=sys.stderr)
            continue
        row = json.loads([line for line in done.stdout.splitlines() if line.startswith("{")][-1])
        rows.append(row)
        print(f"{n} process(es): {row['scenes_per_s']:.1f} scenes/s", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
