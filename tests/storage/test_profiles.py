"""A staged profile store is gone after an abort, whatever other threads were
writing, and a killed run's staged store is removed by the next one."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from storage.profiles import ProfileWriter, WriterClosed


def _writer(tmp_path, part="P-1"):
    return ProfileWriter(tmp_path, "det-1", "L-1", part, frames=4, rows=5, block=1).open({})


def test_no_write_lands_after_an_abort(tmp_path):
    writer = _writer(tmp_path)
    writer.write_block(0, {"xyz": np.zeros((1, 5, 3), np.float32)})
    writer.abort()
    assert not writer.staging.exists()
    with pytest.raises(WriterClosed):
        writer.write_block(1, {"xyz": np.ones((1, 5, 3), np.float32)})
    assert not writer.staging.exists()


def test_an_abort_waits_for_the_write_under_way(tmp_path):
    writer = _writer(tmp_path)
    started, finished = threading.Event(), threading.Event()
    real = writer._write_block

    def slow(k, values):
        started.set()
        time.sleep(0.5)
        real(k, values)
        finished.set()

    writer._write_block = slow
    thread = threading.Thread(target=writer.write_block,
                              args=(2, {"xyz": np.ones((1, 5, 3), np.float32)}))
    thread.start()
    assert started.wait(10)
    writer.abort()
    assert finished.is_set()  # the abort waited for it ...
    thread.join()
    assert not writer.staging.exists()  # ... and then removed what it wrote


def test_a_run_removes_the_staged_stores_a_killed_run_left_of_its_part(tmp_path):
    lot = tmp_path / "profiles" / "det-1" / "L-1"
    stale = [lot / ".staging-P-1-0123abcd.zarr", lot / ".staging-P-1-deadbeef.zarr"]
    other = lot / ".staging-P-1-x-0123abcd.zarr"  # part P-1-x, maybe running now
    for path in stale + [other]:
        (path / "xyz").mkdir(parents=True)
    writer = _writer(tmp_path)
    assert not any(p.exists() for p in stale)
    assert other.exists() and writer.staging.exists()


@pytest.fixture
def sigint_raises():
    """SIGINT raises KeyboardInterrupt in this process, as at a terminal, even
    where the suite was started with SIGINT ignored (a shell's background
    job without job control, ``nohup ... &``)."""
    import signal

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_ctrl_c_during_a_main_thread_write_leaves_no_staged_store(tmp_path, monkeypatch, sigint_raises):
    """Zarr does a write's I/O on its own event-loop thread: a Ctrl-C while
    the main thread waits for it must not let the abort run before the write
    ends (the write would make the staged folder again after the abort)."""
    import asyncio
    import os
    import signal

    import zarr

    writer = _writer(tmp_path)
    real_set = zarr.storage.LocalStore.set

    async def slow_set(self, key, value):
        await asyncio.sleep(0.4)
        await real_set(self, key, value)

    monkeypatch.setattr(zarr.storage.LocalStore, "set", slow_set)
    timer = threading.Timer(0.1, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    with pytest.raises(KeyboardInterrupt):
        try:
            writer.add_array("vibration_mm", np.zeros((4, 3)))
        except BaseException:
            writer.abort()
            raise
    timer.join()
    time.sleep(0.6)  # time for a write left running to land
    assert not writer.staging.exists()


def test_deferred_interrupt_is_raised_when_the_block_ends(sigint_raises):
    import signal

    from storage.atomic import interrupts_deferred

    done = []
    with pytest.raises(KeyboardInterrupt):
        with interrupts_deferred():
            signal.raise_signal(signal.SIGINT)
            done.append("rest of the block")
    assert done == ["rest of the block"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_an_ignored_interrupt_stays_ignored_in_a_deferred_block():
    import signal

    from storage.atomic import interrupts_deferred

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with interrupts_deferred():
            # Not taken over by the block: a held interrupt would be one the
            # user's shell meant this process never to get.
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            signal.raise_signal(signal.SIGINT)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


def test_a_second_commit_of_the_same_store_keeps_the_one_in_place(tmp_path):
    """Two runs of the same part at once: the later commit, finding a
    complete store made from the same inputs, keeps it (a swap would take
    it away, between two renames, from the run reading it); one made from
    other inputs is replaced."""
    import zarr

    def staged(fingerprint, mark):
        w = ProfileWriter(tmp_path, "det-1", "L-1", "P-1", frames=4, rows=5, block=4)
        w.open({"scan_fingerprint": fingerprint, "mark": mark})
        w.write_block(0, {"xyz": np.full((4, 5, 3), mark, np.float32)})
        return w

    same = ("scan_fingerprint",)
    first, second = staged("f1", 1.0), staged("f1", 2.0)
    path = first.commit({}, same_as=same)
    assert second.commit({}, same_as=same) == path
    assert zarr.open_group(str(path), mode="r").attrs["mark"] == 1.0
    assert not second.staging.exists()
    other = staged("f2", 3.0)
    other.commit({}, same_as=same)
    assert zarr.open_group(str(path), mode="r").attrs["mark"] == 3.0
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]
