"""Kernels compile on first call, as numba's njit would, and a command that
runs none does not import numba."""
from __future__ import annotations


import numpy as np

from stages.jit import LazyKernel, njit
from fresh_python import fresh_python


@njit(cache=False, nogil=True)
def _inner(x):
    return x * 2.0


@njit
def _outer(a):
    total = 0.0
    for v in a:
        total += _inner(v)
    return total


def test_a_kernel_calling_a_kernel_compiles_and_matches_python():
    a = np.arange(5.0)
    assert isinstance(_outer, LazyKernel) or hasattr(_outer, "py_func")
    assert _outer(a) == 20.0
    import numba.core.registry

    # the module's globals now hold numba's dispatchers
    assert isinstance(globals()["_outer"], numba.core.registry.CPUDispatcher)
    assert isinstance(globals()["_inner"], numba.core.registry.CPUDispatcher)
    assert globals()["_outer"].py_func(a) == 20.0


HEAVY = ("numba", "open3d", "sklearn", "scipy", "zarr", "pyarrow", "dask", "joblib")


def _heavy_imported(*argv: str) -> list[str]:
    code = ("import atexit, sys\n"
            f"atexit.register(lambda: print('HEAVY', sorted(m for m in {HEAVY!r} "
            "if m in sys.modules), file=sys.stderr))\n"
            f"sys.argv = ['stereolaser', *{list(argv)!r}]\n"
            "from flows.cli import main\nmain()\n")
    res = fresh_python(code)
    line = [ln for ln in res.stderr.splitlines() if ln.startswith("HEAVY")][-1]
    return eval(line[len("HEAVY "):])


def test_help_and_detectors_import_no_heavy_library():
    assert _heavy_imported("--help") == []
    assert _heavy_imported("detectors") == []


def test_a_private_option_this_numba_lacks_is_dropped_not_fatal(monkeypatch):
    """``_nrt`` is a private numba option: an upgrade that drops it must
    leave the kernels compiling (without it), not fail at first call."""
    import numba.core.cpu

    import stages.jit as jit
    opts = {"cache": False, "nogil": True, "_nrt": False}
    assert jit._supported(opts) == opts
    monkeypatch.setattr(numba.core.cpu, "CPUTargetOptions", type("Older", (), {}))
    assert jit._supported(opts) == {"cache": False, "nogil": True}
