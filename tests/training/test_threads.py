r"""train.threads: the governor gives up the cores other work takes, and takes them back;
a fixed count holds for the loop and the process's own count comes back after it."""
import pytest
import torch

from torch_unisoma.training import TrainConfig, Trainer, build_predictor
from torch_unisoma.training.threads import ThreadGovernor, describe_change, mean_threads, threads_for


@pytest.mark.parametrize("cpus, others, most, expected", [
    (2, 0.0, 2, 2), (2, 0.3, 2, 2), (2, 0.7, 2, 1), (2, 1.9, 2, 1), (2, 4.0, 2, 1),
    (16, 3.2, 16, 13), (16, 0.0, 8, 8)])
def test_the_threads_are_the_cores_other_work_leaves_between_one_and_the_most(cpus, others, most, expected):
    assert threads_for(cpus, others, most) == expected


class FakeMachine:
    r"""Clocks a governor reads: others_cores of the machine busy besides our own CPU."""

    def __init__(self, own_cores: float = 1.0):
        self.wall = self.own = self.busy = 0.0
        self.own_cores = own_cores

    def advance(self, seconds: float, others_cores: float) -> None:
        self.wall += seconds
        self.own += self.own_cores * seconds
        self.busy += (self.own_cores + others_cores) * seconds


@pytest.fixture
def governor():
    before = torch.get_num_threads()
    machine = FakeMachine()
    g = ThreadGovernor(most=2, cpus=2, interval=5.0)
    g._now, g._own, g._busy = (lambda: machine.wall), (lambda: machine.own), (lambda: machine.busy)
    g._mark()
    g.threads = 2
    yield g, machine
    torch.set_num_threads(before)


def test_the_governor_drops_a_thread_while_others_hold_the_cores_and_takes_it_back(governor):
    g, machine = governor
    machine.advance(2.0, others_cores=1.9)
    assert g.step(2.0, 10) is None                      # the interval has not passed: no look yet
    machine.advance(4.0, others_cores=1.9)
    change = g.step(6.0, 20)
    assert change == {"wall_seconds": 6.0, "step": 20, "threads": 1, "before": 2, "others_cores": 1.9}
    assert torch.get_num_threads() == 1 and g.threads == 1
    machine.advance(6.0, others_cores=1.3)              # still busy: it stays at one
    assert g.step(12.0, 30) is None and torch.get_num_threads() == 1
    machine.advance(6.0, others_cores=0.05)             # the other work ended
    assert g.step(18.0, 40)["threads"] == 2 and torch.get_num_threads() == 2
    assert [c["threads"] for c in g.changes] == [1, 2]
    assert describe_change(g.changes[0], 2) == ("threads 2 → 1 at 6 s (step 20): other processes used 1.9 of "
                                                "2 cores")


def test_without_the_machines_busy_time_the_governor_changes_nothing(governor):
    g, machine = governor
    g._busy = lambda: None
    g._mark()
    machine.advance(10.0, others_cores=2.0)
    assert g.step(10.0, 5) is None and g.changes == []


def test_the_mean_thread_count_weighs_each_count_by_its_time():
    assert mean_threads(2, [], 30.0) == 2
    assert mean_threads(2, [{"wall_seconds": 10.0, "threads": 1}], 20.0) == pytest.approx(1.5)
    assert mean_threads(2, [{"wall_seconds": 5.0, "threads": 1}, {"wall_seconds": 15.0, "threads": 2}],
                        20.0) == pytest.approx(1.5)       # 2 for 5 s, 1 for 10 s, 2 for 5 s


def test_a_fixed_thread_count_holds_for_the_loop_and_the_process_gets_its_own_back(press):
    train, _ = press
    before = torch.get_num_threads()
    predictor = build_predictor("unisoma", train, dict(hidden_channels=16, num_slices=4, heads=2, mlp_ratio=2))
    trainer = Trainer(predictor, train, None, TrainConfig(epochs=1, batch_size=2, progress=False, threads=1))
    seen = []
    step = trainer.step
    trainer.step = lambda *a, **k: (seen.append(torch.get_num_threads()), step(*a, **k))[1]
    state = trainer.train()
    assert seen and set(seen) == {1} and state.threads == 1
    assert torch.get_num_threads() == before


def test_the_thread_setting_is_checked():
    assert TrainConfig().threads == "auto"
    with pytest.raises(ValueError, match=r"threads must be 'auto' or a positive number of threads, got 0"):
        TrainConfig(threads=0)
    with pytest.raises(ValueError, match="threads must be 'auto'"):
        TrainConfig(threads="many")
