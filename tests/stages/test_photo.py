"""The random laser-line photographs (stages.render.photo)."""
from __future__ import annotations

import numpy as np
import pytest

from stages.render.photo import END_ROWS, random_photo


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_photograph_is_a_function_of_its_seed(seed):
    a, b = random_photo(seed), random_photo(seed)
    np.testing.assert_array_equal(a.image, b.image)
    np.testing.assert_array_equal(a.centre, b.centre)
    assert a.image.dtype == np.uint8 and a.image.ndim == 2
    assert not np.array_equal(a.image, random_photo(seed + 100).image)


def test_the_reference_marks_line_rows_only_where_the_line_is_lit():
    """LINE rows carry a centre inside the image; the other rows none; a
    LINE row's pixel at its centre is brighter than the same row well away
    from the line (the line is there), NOLINE rows come in the gaps and
    beyond the line's stretch, and rows at a stretch's end are left out."""
    for seed in range(10):
        ph = random_photo(seed)
        rows, cols = ph.image.shape
        line = ph.status == "LINE"
        assert np.all(np.isfinite(ph.centre[line])) and np.all(np.isnan(ph.centre[~line]))
        assert np.all((ph.centre[line] >= 0) & (ph.centre[line] <= cols - 1))
        assert set(np.unique(ph.status)) <= {"LINE", "NOLINE", "WEAK", "WASHED", "ASYM", "EDGE"}
        # No LINE row touches a NOLINE row: a stretch's ends are EDGE.
        for r in np.flatnonzero(line):
            lo, hi = max(r - END_ROWS, 0), min(r + END_ROWS + 1, rows)
            assert not np.any(ph.status[lo:hi] == "NOLINE"), (seed, r)
        sat = ph.saturated & line
        lit = line & ~sat
        if lit.sum() > 20:
            r = np.flatnonzero(lit)
            c = np.rint(ph.centre[r]).astype(int)
            on = ph.image[r, c].astype(float)
            off = np.median(ph.image[r].astype(float), axis=1)
            assert np.median(on - off) > 5.0, seed
