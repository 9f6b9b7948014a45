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
        self._fn, self._options = fn, options
        self._made = None   # the dispatcher, once made
        self._real = None   # the same, published once its module's globals are all dispatchers
        functools.update_wrapper(self, fn)

    def _make(self):
        """The dispatcher, made once (under ``_LOCK``), with every lazy kernel
        of its module made too; not yet published to other threads."""
        if self._made is None:
            import numba

            self._made = numba.njit(**_supported(self._options))(self._fn)
            _realize(self._fn.__globals__)
        return self._made

    def real(self):
        """numba's dispatcher of the function (made once)."""
        with _LOCK:
            if self._real is None:
                self._real = self._make()
            return self._real

    def __call__(self, *args, **kwargs):
        real = self._real  # set once, read without the lock
        return (real if real is not None else self.real())(*args, **kwargs)

    def __reduce__(self):
        return (_by_name, (self._fn.__module__, self._fn.__qualname__))


#: Private numba options a kernel may ask for, dropped where this numba's
#: CPU target does not know them (an upgrade may remove them): ``_nrt``
#: (False: no reference counting, for kernels that make no array) only
#: saves time, the results are the same without it.
_PRIVATE = ("_nrt",)


def _supported(options: dict[str, Any]) -> dict[str, Any]:
    """``options`` less the private ones this numba does not accept."""
    from numba.core.cpu import CPUTargetOptions

    return {k: v for k, v in options.items()
            if k not in _PRIVATE or hasattr(CPUTargetOptions, k)}


def _by_name(module: str, qualname: str):
    import importlib

    obj = importlib.import_module(module)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def _realize(namespace: dict) -> None:
    """Put numba's dispatchers in the place of every lazy kernel in a module's
    globals (once per module), and only then publish them: a thread that
    called a published kernel while its module's globals still held lazy
    ones would have numba compile against an untyped global."""
    if id(namespace) in _REALIZED:
        return
    _REALIZED.add(id(namespace))
    lazies = [(name, value) for name, value in list(namespace.items())
              if isinstance(value, LazyKernel)]
    for name, value in lazies:
        namespace[name] = value._make()
    for _, value in lazies:
        value._real = value._made


def njit(*args, **options):
    """``@njit`` or ``@njit(cache=True, ...)``, as numba's."""
    if len(args) == 1 and callable(args[0]) and not options:
        return LazyKernel(args[0], {})
    if args:
        raise TypeError("stages.jit.njit takes keyword options only (no signatures)")
    return lambda fn: LazyKernel(fn, options)
