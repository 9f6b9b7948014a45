"""``njit`` as numba's, compiled (or loaded from numba's cache) on first call.

Importing numba takes most of a second; with this, only the commands that
run a kernel pay it, and ``stereolaser --help`` or ``stereolaser detectors``
do not. The first call of any kernel of a module compiles every kernel that
module's globals hold (its own and those it imported), and puts numba's
dispatchers in their place there, so kernels calling kernels see numba's
dispatchers as numba requires. The kernels compiled are numba's from the
same functions and options: their results are the same.
"""
from __future__ import annotations

import functools
import threading
from typing import Any, Callable

_LOCK = threading.RLock()
_REALIZED: set[int] = set()


class LazyKernel:
    """A function that becomes ``numba.njit(**options)(fn)`` on first call."""

    def __init__(self, fn: Callable, options: dict[str, Any]):
        self._fn, self._options, self._real = fn, options, None
        functools.update_wrapper(self, fn)

    def real(self):
        """numba's dispatcher of the function (made once)."""
        with _LOCK:
            if self._real is None:
                import numba

                self._real = numba.njit(**self._options)(self._fn)
                _realize(self._fn.__globals__)
            return self._real

    def __call__(self, *args, **kwargs):
        real = self._real  # set once, read without the lock
        return (real if real is not None else self.real())(*args, **kwargs)

    def __reduce__(self):
        return (_by_name, (self._fn.__module__, self._fn.__qualname__))


def _by_name(module: str, qualname: str):
    import importlib

    obj = importlib.import_module(module)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def _realize(namespace: dict) -> None:
    """Put numba's dispatchers in the place of every lazy kernel in a module's
    globals (once per module)."""
    if id(namespace) in _REALIZED:
        return
    _REALIZED.add(id(namespace))
    for name, value in list(namespace.items()):
        if isinstance(value, LazyKernel):
            namespace[name] = value.real()


def njit(*args, **options):
    """``@njit`` or ``@njit(cache=True, ...)``, as numba's."""
    if len(args) == 1 and callable(args[0]) and not options:
        return LazyKernel(args[0], {})
    if args:
        raise TypeError("stages.jit.njit takes keyword options only (no signatures)")
    return lambda fn: LazyKernel(fn, options)
