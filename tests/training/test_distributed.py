r"""Two CPU processes with gloo under torchrun end with identical weights, equal to
the single-process run with the same global batch."""
import os
import socket
import subprocess
import sys
import time

import pytest
import torch

pytest.importorskip("mujoco")

from torch_unisoma.datasets import SimulatedScenes  # noqa: E402
from torch_unisoma.training.distributed import GlobalBatchSampler  # noqa: E402

WORKER = os.path.join(os.path.dirname(__file__), "ddp_worker.py")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch(root, out, nproc, batch_size, *extra, ok=True, env=None):
    cmd = [sys.executable, "-m", "torch.distributed.run", f"--nproc_per_node={nproc}", "--master_addr=127.0.0.1",
           f"--master_port={free_port()}", WORKER, root, out, str(batch_size), *extra]
    env = dict(os.environ, OMP_NUM_THREADS="1", **(env or {}))
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    if ok:
        assert done.returncode == 0, done.stderr[-4000:]
    return done


def tiny_dataset(tmp_path) -> str:
    """The cached 8-scene press split the worker trains on; its root."""
    root = str(tmp_path / "data")
    SimulatedScenes(root, "press", "train", num_samples=8, steps=40, frames=5, progress=False, workers=1)
    return root


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory):
    r"""The tiny dataset and one uninterrupted 2-rank run on it (``rank{0,1}_of2.pt`` in
    its folder), shared by the tests that compare other runs with it: each torchrun
    launch costs two interpreters and a process group."""
    folder = tmp_path_factory.mktemp("two_ranks")
    root = tiny_dataset(folder)
    launch(root, str(folder), 2, 2)
    return root, folder


def test_two_ranks_match_each_other_and_the_single_process_run(two_ranks, tmp_path):
    root, straight = two_ranks
    launch(root, str(tmp_path), 1, 4)                     # the same global batch in one process
    r0 = torch.load(straight / "rank0_of2.pt")
    r1 = torch.load(straight / "rank1_of2.pt")
    single = torch.load(tmp_path / "rank0_of1.pt")
    for key in single:
        assert torch.equal(r0[key], r1[key]), key
        # Adam divides by sqrt(v): where a gradient is at rounding level (summed in another
        # order by the all-reduce), its step can differ by a fraction of lr = 3e-4
        torch.testing.assert_close(r0[key], single[key], atol=1e-5, rtol=1e-4, msg=key)
    # normaliser statistics reduced across ranks equal the single-process ones
    torch.testing.assert_close(r0["normalizer.target_std"], single["normalizer.target_std"], rtol=1e-6, atol=0)


def test_a_signal_to_one_rank_stops_every_rank_at_the_same_step_and_resume_finishes_alike(two_ranks, tmp_path):
    root, uninterrupted = two_ranks                                    # 2 epochs of 2 steps
    launch(root, str(tmp_path), 2, 2, env={"STOP_RANK": "1", "STOP_STEP": "3"})
    for rank in (0, 1):                                                # rank 0 stopped too, at the same step
        said = (tmp_path / f"stopped_rank{rank}.txt").read_text()
        assert said.startswith("TrainingInterrupted: training stopped by") and "batch 1 of 2 (step 3)" in said
    state = torch.load(tmp_path / "run" / "last.pt", weights_only=False)["progress"]["state"]
    assert (state["epoch"], state["batch"], state["step"]) == (1, 1, 3)
    launch(root, str(tmp_path), 2, 2, env={"RESUME": "1"})
    straight = torch.load(uninterrupted / "rank0_of2.pt")
    for rank in (0, 1):
        resumed = torch.load(tmp_path / f"rank{rank}_of2_resumed.pt")
        for key in straight:
            torch.testing.assert_close(resumed[key], straight[key], rtol=0, atol=0, msg=key)


def test_the_low_memory_form_trains_the_same_under_ddp(two_ranks, tmp_path):
    # blocks of 64 points: every scene is split across blocks; the recomputed
    # backward passes hand DDP the same gradients as the default form (which
    # memory="auto", the shared run's, is at this size)
    root, straight = two_ranks
    launch(root, str(tmp_path), 2, 2, "-1", '{"memory": "low", "block_points": 64}')
    r0 = torch.load(tmp_path / "rank0_of2_memory-low_block_points-64.pt")
    r1 = torch.load(tmp_path / "rank1_of2_memory-low_block_points-64.pt")
    default = torch.load(straight / "rank0_of2.pt")
    for key in default:
        assert torch.equal(r0[key], r1[key]), key
        torch.testing.assert_close(r0[key], default[key], atol=1e-5, rtol=1e-4, msg=key)


def test_global_batches_are_split_across_ranks_and_balanced_by_points():
    sizes = [5, 100, 7, 90, 3, 80, 60, 1]
    ranks = [GlobalBatchSampler(8, 2, 2, r, seed=1, sizes=sizes) for r in range(2)]
    single = GlobalBatchSampler(8, 4, 1, 0, seed=1)
    for step, (a, b, whole) in enumerate(zip(*ranks, single)):
        assert sorted(a + b) == sorted(whole)
        assert len(a) == len(b) == 2
        # the two largest scenes of a global batch never land on one rank
        big = sorted(whole, key=lambda i: -sizes[i])[:2]
        assert not set(big) <= set(a) and not set(big) <= set(b)


def test_a_failing_rank_stops_the_job_naming_the_rank(tmp_path):
    root = tiny_dataset(tmp_path)
    start = time.perf_counter()
    done = launch(root, str(tmp_path), 2, 2, "1", ok=False)
    assert done.returncode != 0
    assert "error: rank 1 failed: RuntimeError: injected failure" in done.stderr
    assert time.perf_counter() - start < 120          # stopped, not left hanging until the 300 s timeout
