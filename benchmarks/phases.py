"""Where a whole ``stereolaser`` process spends its time, phase by phase.

    PYTHONPATH=. .venv/bin/python benchmarks/phases.py run SCAN --results R --no-progress

Runs the command as ``stereolaser`` would, in this process, with timers
around the phases of a part (start-up, the scan's check and status, the
frame flow and its waves, the vibration correction, the golden, each part
stage, the map and the tables) and prints, after it, each phase's first
start (s after this process began), wall time and CPU time (user and system,
every thread of the process while it ran), then the process's totals and
peak resident set size, and the garbage collector's time by generation. Nothing is changed in what the command computes.
The CPU figures are the process's: on a shared machine a phase's wall time
holds other processes' time too, its CPU time does not. The part stages are
imported before the command starts (to be timed), not beside the frames.
"""
from __future__ import annotations

import atexit
import resource
import sys
import threading
import time
from pathlib import Path

T0 = time.perf_counter()
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: (name, start, wall, cpu) of every timed call.
_RECORDS: list[tuple[str, float, float, float]] = []
_LOCK = threading.Lock()

#: (module, functions) timed; a name the module lacks is skipped.
PHASES = {
    "flows.part": ["checked", "part_status", "profile_part", "read_golden", "render_defect_map",
                   "write_map", "upsert_part_rows", "update_lots", "_profiles"],
    "flows.frames": ["frame_setup", "compute", "current_profiles", "estimate_shifts",
                     "confirm_shifts"],
    "stages.part.inspect": ["part_points", "register", "grid_points", "maps_from_points",
                            "inspectable", "find_defects", "_holes_and_form", "refine_scratch",
                            "noise_sigma", "judge", "unmeasured_surface", "inspect_part"],
}


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _timed(name: str, fn):
    def timed(*args, **kwargs):
        start, cpu = time.perf_counter(), _cpu()
        try:
            return fn(*args, **kwargs)
        finally:
            with _LOCK:
                _RECORDS.append((name, start - T0, time.perf_counter() - start, _cpu() - cpu))
    return timed


#: Per collector generation: [collections, seconds] (``gc.callbacks``).
_GC: dict[int, list[float]] = {}
_GC_START: dict[int, float] = {}


def _gc_timer(phase: str, info: dict) -> None:
    ident = threading.get_ident()
    if phase == "start":
        _GC_START[ident] = time.perf_counter()
    elif ident in _GC_START:
        g = _GC.setdefault(info["generation"], [0, 0.0])
        g[0] += 1
        g[1] += time.perf_counter() - _GC_START.pop(ident)


def instrument() -> None:
    import gc
    import importlib
    gc.callbacks.append(_gc_timer)
    for module, names in PHASES.items():
        mod = importlib.import_module(module)
        for name in names:
            if hasattr(mod, name):
                setattr(mod, name, _timed(name, getattr(mod, name)))


def report() -> None:
    r = resource.getrusage(resource.RUSAGE_SELF)
    out = sys.stderr
    print(f"process: wall {time.perf_counter() - T0:.2f} s, user {r.ru_utime:.2f} s, "
          f"system {r.ru_stime:.2f} s, peak RSS {r.ru_maxrss / 2 ** 20:.2f} GiB", file=out)
    print("  garbage collector: " + ", ".join(
        f"generation {g}: {int(n)} in {t:.2f} s" for g, (n, t) in sorted(_GC.items())), file=out)
    phases: dict[str, list[float]] = {}
    for name, start, wall, cpu in _RECORDS:
        p = phases.setdefault(name, [0, start, 0.0, 0.0])
        p[0] += 1
        p[2] += wall
        p[3] += cpu
    for name, (n, start, wall, cpu) in sorted(phases.items(), key=lambda kv: kv[1][1]):
        print(f"  {name:20s} x{n:<3d} from {start:7.2f} s  wall {wall:7.2f} s  cpu {cpu:7.2f} s",
              file=out)


def main() -> None:
    instrument()
    atexit.register(report)
    sys.argv = ["stereolaser", *sys.argv[1:]]
    from flows.cli import main as cli
    cli()


if __name__ == "__main__":
    main()
