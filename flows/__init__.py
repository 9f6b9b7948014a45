"""Dask graphs and the command line: wiring only, the arithmetic is in stages.

Importing ``flows`` turns off numpy's transparent huge pages for large arrays
(``numpy_huge_pages``) unless ``NUMPY_MADVISE_HUGEPAGE`` is set.
"""

import os as _os


def numpy_huge_pages(enabled: bool) -> bool | None:
    """Whether numpy asks the kernel for transparent huge pages on arrays of
    4 MiB and more (``madvise(MADV_HUGEPAGE)``); returns the old setting, or
    None where this numpy has no such switch.

    The pipeline makes and drops many arrays of tens to hundreds of MB (a
    part's points, maps and their temporaries). Where the kernel's THP
    ``defrag`` is ``madvise`` (a common default), each fault on such an
    array may first compact memory to find a huge page, synchronously: on a
    busy machine that took 4-5 s of system time of a 2500-frame part's part
    stages, against about 1 s with huge pages off, for the same user time.
    The values computed are the same either way.
    """
    try:
        from numpy._core import multiarray
    except ImportError:  # pragma: no cover - a numpy without it
        return None
    switch = getattr(multiarray, "_set_madvise_hugepage", None)
    return None if switch is None else bool(switch(bool(enabled)))


# Only when the user has not chosen (numpy reads the variable at import).
if "NUMPY_MADVISE_HUGEPAGE" not in _os.environ:
    numpy_huge_pages(False)
