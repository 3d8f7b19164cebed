r"""Training beyond one device with PyTorch's own engine: ``torchrun`` starts the
processes, :func:`setup` joins them (NCCL on CUDA, gloo on CPU), the
:class:`GlobalBatchSampler` splits every global batch across ranks and
``DistributedDataParallel`` averages the gradients.

The equivalent single-process run is the same configuration with
``batch_size × world_size`` scenes per step: every step's global batch is the same
set of scenes in both (see :class:`GlobalBatchSampler`), and since the long-time
loss is a mean over scenes, the averaged gradient is the same.
"""
from __future__ import annotations

import contextlib
import datetime
import os
import sys
from typing import Iterator, Optional, Sequence

import torch
import torch.distributed as dist
from torch.utils.data import Sampler

__all__ = ["setup", "teardown", "world", "is_main", "all_reduce_sum", "GlobalBatchSampler", "item_sizes", "barrier",
           "named_failures"]


def world() -> tuple[int, int]:
    """(rank, world size); (0, 1) outside a distributed run."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def is_main() -> bool:
    return world()[0] == 0


def setup(device: str = "cpu", timeout_s: float = 300.0) -> tuple[int, int, str]:
    r"""Joins the process group that ``torchrun`` described in the environment
    (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR``, ``MASTER_PORT``);
    returns (rank, world size, device). Without those variables it does nothing.
    On CUDA each process takes the GPU of its local rank. ``timeout_s`` bounds how
    long a collective waits for a rank that died, so the job stops instead of hanging."""
    if "WORLD_SIZE" not in os.environ or int(os.environ["WORLD_SIZE"]) <= 1:
        return 0, 1, device
    if not dist.is_initialized():
        cuda = device.startswith("cuda")
        if cuda:
            local = int(os.environ.get("LOCAL_RANK", 0))
            torch.cuda.set_device(local)
            device = f"cuda:{local}"
        dist.init_process_group("nccl" if cuda else "gloo", timeout=datetime.timedelta(seconds=timeout_s))
    rank, size = world()
    return rank, size, device


@contextlib.contextmanager
def named_failures():
    """Under torchrun, an exception leaves as ``error: rank R failed: ...`` on stderr
    before the process exits; torchrun then stops the other ranks at once."""
    try:
        yield
    except BaseException as error:
        if int(os.environ.get("WORLD_SIZE", "1")) > 1:
            print(f"error: rank {os.environ.get('RANK')} failed: {type(error).__name__}: {error}",
                  file=sys.stderr, flush=True)
        raise


def teardown() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def barrier() -> None:
    if world()[1] > 1:
        dist.barrier()


def all_reduce_sum(tensor: torch.Tensor) -> torch.Tensor:
    """The sum over ranks (a copy); the tensor itself outside a distributed run."""
    if world()[1] == 1:
        return tensor
    out = tensor.clone()
    if dist.get_backend() == "nccl" and not out.is_cuda:
        out = out.cuda()
    dist.all_reduce(out)
    return out.to(tensor.device)


def item_sizes(dataset) -> list[int]:
    """Points per item (deformable + rigid + load), for balancing ranks."""
    sizes = []
    for i in range(len(dataset)):
        data = dataset[i]
        sizes.append(sum(int(data[t].num_nodes) for t in data.node_types))
    return sizes


class GlobalBatchSampler(Sampler[list[int]]):
    r"""Batches of one rank: each epoch a permutation of the dataset (seeded by
    ``seed`` and the epoch) is cut into global batches of ``batch_size ×
    num_replicas`` scenes, and each global batch is split across the ranks,
    ``batch_size`` scenes each. With one replica these are the single-process
    batches.

    With ``sizes`` (points per item) the split of each global batch balances the
    number of points per rank (largest scene to the rank with the fewest points)
    instead of taking every ``num_replicas``-th scene; the global batch is the same.
    The last incomplete global batch is dropped when it cannot give every rank a
    scene.
    """

    def __init__(self, num_items: int, batch_size: int, num_replicas: int = 1, rank: int = 0, seed: int = 0,
                 sizes: Optional[Sequence[int]] = None) -> None:
        if num_items < num_replicas:
            raise ValueError(f"GlobalBatchSampler: {num_items} items cannot feed {num_replicas} ranks")
        self.num_items, self.batch_size = num_items, batch_size
        self.num_replicas, self.rank, self.seed = num_replicas, rank, seed
        self.sizes = list(sizes) if sizes is not None else None
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def global_batches(self) -> list[list[int]]:
        g = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
        order = torch.randperm(self.num_items, generator=g).tolist()
        step = self.batch_size * self.num_replicas
        batches = [order[i:i + step] for i in range(0, len(order), step)]
        return [b for b in batches if len(b) >= self.num_replicas]

    def _split(self, batch: list[int]) -> list[int]:
        if self.sizes is None:
            return batch[self.rank::self.num_replicas]
        per_rank = -(-len(batch) // self.num_replicas)
        load = [0] * self.num_replicas
        members: list[list[int]] = [[] for _ in range(self.num_replicas)]
        for item in sorted(batch, key=lambda i: -self.sizes[i]):
            r = min((r for r in range(self.num_replicas) if len(members[r]) < per_rank), key=lambda r: load[r])
            members[r].append(item)
            load[r] += self.sizes[item]
        return members[self.rank]

    def __iter__(self) -> Iterator[list[int]]:
        for batch in self.global_batches():
            yield self._split(batch)

    def __len__(self) -> int:
        return len(self.global_batches())
