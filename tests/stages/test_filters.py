import warnings

import numpy as np

from stages.filters import running_nanmedian


def _numpy_running(x: np.ndarray, half: int) -> np.ndarray:
    """``np.nanmedian`` over the window of ``half`` either side, NaN-padded."""
    pad = np.pad(x, half, constant_values=np.nan)
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * half + 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(win, axis=1)


def test_running_nanmedian_matches_numpy():
    rng = np.random.default_rng(0)
    x = rng.normal(size=200)
    x[rng.random(200) < 0.3] = np.nan
    x[50:70] = np.nan
    for half in (0, 1, 5, 12):
        np.testing.assert_array_equal(running_nanmedian(x, half), _numpy_running(x, half))


def test_running_nanmedian_matches_numpy_on_ties_infinities_and_long_windows():
    # The window slid by one replacement (one value in, one out) where both
    # are finite: ties (the first equal goes), infinities, long windows.
    rng = np.random.default_rng(3)
    for trial in range(40):
        n = int(rng.integers(1, 300))
        if trial % 3 == 0:
            x = rng.integers(-3, 4, n).astype(np.float64)
        elif trial % 3 == 1:
            x = np.cumsum(rng.normal(size=n))
        else:
            x = rng.choice([0.0, 1.0, -1.0, 2.5, np.inf, -np.inf], n)
        x[rng.random(n) < rng.random() * 0.5] = np.nan
        half = int(rng.integers(0, 110))
        np.testing.assert_array_equal(running_nanmedian(x, half), _numpy_running(x, half))


def test_running_nanmedian_rows_equals_numpy_on_padded_windows():
    import warnings

    import numpy as np

    from stages.filters import running_nanmedian_rows

    rng = np.random.default_rng(4)
    a = rng.normal(size=(40, 57))
    a[rng.random(a.shape) < 0.3] = np.nan
    a[5] = np.nan
    pad = 4
    padded = np.pad(a, ((0, 0), (pad, pad)), mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(padded, 2 * pad + 1, axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        want = np.nanmedian(win, axis=-1)
    got = running_nanmedian_rows(padded, pad)[:, pad:pad + a.shape[1]]
    np.testing.assert_array_equal(got, want)


def test_nanmedian_axis_equals_numpys():
    from stages.filters import nanmedian_axis

    rng = np.random.default_rng(3)
    a = rng.normal(size=(40, 7))
    a[rng.random(a.shape) < 0.3] = np.nan
    a[:, 2] = np.nan          # an empty column
    a[5] = np.nan             # an empty row
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for axis in (0, 1):
            np.testing.assert_array_equal(nanmedian_axis(a, axis), np.nanmedian(a, axis=axis))
            np.testing.assert_array_equal(nanmedian_axis(a, axis, keepdims=True),
                                          np.nanmedian(a, axis=axis, keepdims=True))


def test_nanmedian_axis_by_selection_equals_numpys_on_many_shapes():
    # Selection, not a sort: every shape, share of NaN, tie and infinity
    # gives numpy's medians exactly (slices with an odd and an even count).
    from stages.filters import nanmedian_axis

    rng = np.random.default_rng(11)
    for trial in range(150):
        shape = tuple(int(n) for n in rng.integers(1, 60, 2))
        a = rng.normal(size=shape)
        if trial % 3 == 0:
            a = np.round(a, 1)  # many ties
        a[rng.random(shape) < rng.uniform(0, 0.9)] = np.nan
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            for axis in (0, 1):
                np.testing.assert_array_equal(nanmedian_axis(a, axis), np.nanmedian(a, axis=axis))
