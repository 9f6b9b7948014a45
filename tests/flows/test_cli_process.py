"""The main commands as a user runs them: each its own process, with the
default options (the progress bar on), each exiting with its own code every
time (an abort at interpreter exit would show as 134 after the work is done)."""
from __future__ import annotations

import subprocess
import sys

import pytest
from fresh_python import fresh_python

RUNS_OF_RUN, RUNS_OF_REPORT = 3, 5


def cli(*args, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "flows.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


def _ok(res: subprocess.CompletedProcess, code: int = 0) -> None:
    assert res.returncode == code, f"exit {res.returncode}\n{res.stdout}\n{res.stderr}"
    assert "terminate called" not in res.stderr
    assert "Traceback" not in res.stderr


@pytest.fixture(scope="module")
def lot(tmp_path_factory):
    base = tmp_path_factory.mktemp("proc")
    _ok(cli("simulate", base / "scans", "--parts", "1", "--frames", "4"))
    return base


def test_main_commands_with_defaults_exit_with_their_code_every_time(lot):
    scans, archive, results = lot / "scans", lot / "a.zarr", lot / "r"
    _ok(cli("validate", scans))
    _ok(cli("ingest", scans / "G-000000", scans / "D-000000", "--archive", archive))
    res = cli("golden", archive / "L-SIM" / "G-000000", "--results", results)
    _ok(res)
    assert "golden " in res.stdout
    for i in range(RUNS_OF_RUN):
        res = cli("run", archive, "--results", results, *(["--force"] if i == 1 else []))
        _ok(res)
        assert "2 parts:" in res.stdout and "0 errors" in res.stdout
        if i != 2:  # a rerun of current parts reads no frame: no bar to see
            # tqdm's bar: "D-000000: 50%|...| 2/4 [00:00<...frame/s]"
            assert "/4 [" in res.stderr and "frame" in res.stderr, res.stderr
    res = cli("reprocess", archive, "--results", results)
    _ok(res)
    assert "processed 0 part(s)" in res.stdout
    for _ in range(RUNS_OF_REPORT):
        res = cli("report", "--results", results)
        _ok(res)
        assert res.stdout.strip().endswith("report.html")


def test_reprocess_shows_the_progress_bar(lot, tmp_path):
    res = cli("reprocess", lot / "scans", "--results", tmp_path / "r")
    # No golden in these results: the parts are errors that say what to do.
    _ok(res, 1)
    assert "/4 [" in res.stderr and "frame" in res.stderr, res.stderr
    assert "stereolaser golden" in res.stdout


def test_sigint_exits_130_with_a_message_and_leaves_nothing_staged(tmp_path):
    import signal
    import time

    scans, results = tmp_path / "scans", tmp_path / "r"
    # A full turn of the demo rig: two blocks of frames (storage.profiles'
    # FRAMES_PER_CHUNK), so that the first block's flags land while the
    # second block's frames are still being processed. With one block the
    # staged store lives a few milliseconds and the poll below can miss it
    # (here the window is about 0.6 s with two blocks).
    _ok(cli("simulate", scans, "--parts", "0", "--frames", "400"))
    # SIGINT at its default in the child, as at a terminal, even where the
    # suite runs with it ignored (a shell's background job without job control).
    proc = subprocess.Popen([sys.executable, "-m", "flows.cli", "run", str(scans), "--results",
                             str(results)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    # Interrupt once frames are being written into the staged store: blocks
    # of flags land while frames are processed (the points wait for the
    # vibration correction, just before the commit).
    deadline = time.monotonic() + 300
    while not list(results.glob("profiles/*/*/.staging-*/flags/c/*")):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, (out, err)
    assert "interrupted" in err
    assert "Traceback" not in err
    assert not list(results.rglob(".staging-*"))


@pytest.mark.parametrize("argv, code", [(["detectors"], 0), (["validate", "/no/such/scan"], 2),
                                        (["--help"], 0)])
def test_the_command_ends_after_its_exit_work(argv, code):
    """``flows.cli.main`` ends the process without the interpreter's
    tear-down, but only after what a normal exit does: its status, every
    line of output (into a pipe), the ``atexit`` handlers, and a non-daemon
    thread joined."""
    script = ("import atexit, sys, threading, time\n"
              "atexit.register(lambda: print('ATEXIT RAN', file=sys.stderr))\n"
              "t = threading.Thread(target=lambda: (time.sleep(0.3), print('THREAD DONE')))\n"
              "t.start()\n"
              f"sys.argv = ['stereolaser', *{argv!r}]\n"
              "from flows.cli import main\nmain()\n")
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == code, res.stderr
    assert res.stderr.rstrip().endswith("ATEXIT RAN")
    assert "THREAD DONE" in res.stdout
    if argv == ["detectors"]:
        assert "classical" in res.stdout


def test_the_run_route_imports_no_part_stage_before_its_frames():
    """scipy and the part stages that need it are imported beside a part's
    frames (``flows.part.import_part_stages_beside``), not with the route."""
    code = ("import sys, flows.lot, flows.reprocess, flows.cli.parts\n"
            "print(sorted(m for m in ('scipy', 'stages.part.inspect', 'stages.part.register')"
            " if m in sys.modules))")
    res = fresh_python(code)
    assert res.stdout.strip() == "[]"



def test_no_collection_runs_during_the_part_stages_import_beside_the_frames():
    """The beside import's objects are frozen after it: a collection during
    it (a full one walks every object holding the GIL, with the frame tasks
    waiting) is not run, and the collector is on again after it."""
    code = ("import gc, threading\n"
            "from flows.part import import_part_stages_beside, part_stages_imported\n"
            "seen = []\n"
            "gc.callbacks.append(lambda phase, info: seen.append("
            "threading.current_thread().name) if phase == 'start' else None)\n"
            "import_part_stages_beside(); part_stages_imported()\n"
            "print('import-part-stages' in seen, gc.isenabled())")
    res = fresh_python(code)
    assert res.stdout.strip() == "False True"


def test_the_part_stages_import_freezes_the_collectors_objects_once():
    """Once the part stages are imported (beside the frames), what the
    collector tracks is frozen, once a process: later full collections do
    not walk the modules again, and garbage made afterwards is still
    collected."""
    code = ("import gc, sys\n"
            "from flows.part import import_part_stages_beside, part_stages_imported\n"
            "assert gc.get_freeze_count() == 0\n"
            "import_part_stages_beside(); part_stages_imported()\n"
            "first = gc.get_freeze_count()\n"
            "part_stages_imported()\n"
            "class Node: pass\n"
            "gc.disable()\n"
            "for _ in range(1000):\n"
            "    a, b = Node(), Node(); a.b, b.a = b, a\n"
            "del a, b\n"
            "print(first > 10000, gc.get_freeze_count() == first, gc.collect() >= 2000,"
            " 'stages.part.inspect' in sys.modules)")
    res = fresh_python(code)
    assert res.stdout.strip() == "True True True True"
