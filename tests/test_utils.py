r"""The shared helpers: a file written whole or not at all, a run folder held by one process at a time,
and Ctrl-C turned into a stop after the step under way."""
import os
import signal

import pytest

from torch_unisoma.utils import atomic_path
from torch_unisoma.utils.signals import StopAfterStep


def test_a_failed_write_leaves_neither_the_file_nor_its_temporary(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(str(target)) as tmp, open(tmp, "w") as f:
            f.write("half")
            raise RuntimeError("crash mid-write")
    assert target.read_text() == "old" and os.listdir(tmp_path) == ["out.txt"]
    with atomic_path(str(target), suffix=".txt") as tmp:
        assert tmp.endswith(".txt")
        with open(tmp, "w") as f:
            f.write("new")
    assert target.read_text() == "new" and os.listdir(tmp_path) == ["out.txt"]


def test_a_run_folder_is_held_by_one_process_at_a_time(tmp_path):
    import subprocess
    import sys

    from torch_unisoma.utils.lock import RunFolderInUse, run_lock

    holder = subprocess.Popen([sys.executable, "-c", "import sys, time\n"
                               "from torch_unisoma.utils.lock import run_lock\n"
                               f"with run_lock({str(tmp_path)!r}):\n"
                               "    print('held', flush=True); sys.stdin.readline()"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunFolderInUse, match=rf"is in use: process {holder.pid} is training into it"):
            with run_lock(str(tmp_path)):
                pass
    finally:
        holder.communicate("\n", timeout=60)          # the holder lets go and exits
    with run_lock(str(tmp_path)):                     # released with its process
        pass


def test_a_signal_asks_to_stop_after_the_step_and_a_second_stops_at_once():
    before = signal.getsignal(signal.SIGINT)
    heard = []
    stop = StopAfterStep(heard.append)
    with stop:
        assert not stop.requested and stop.signum == signal.SIGTERM
        signal.raise_signal(signal.SIGTERM)
        assert stop.requested and (stop.name, stop.signum, heard) == ("SIGTERM", signal.SIGTERM, ["SIGTERM"])
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before                   # the handlers put back
    with stop:                                                          # a second block starts unasked
        assert not stop.requested
