"""Learned laser detectors on 1D row intensity profiles (thesis chapter 8).

A model sees one row at a time: a window of ``window_px`` pixels of the
Gaussian-smoothed row, min-max normalised, and predicts where in the window
the line's centre is (px, float), or (``WindowParams.target``
``"correction"``) how far it is from the extractor's sub-pixel centre. A
correction is read from a window resampled on that centre (the line's own
frame, ``WindowParams.frame``), made antisymmetric under mirroring the
window (a mirrored row's pull is the opposite one), and applied only to
the rows whose centre the extractor itself could not fit (``apply_flags``:
a clipped top, centred from its plateau and flanks) or that it moves by
a px or more (``min_correction_px``). On a clean row the
Gaussian fit is the better estimator: a model's correction there is noise
of its own, which moves rows past 0.1 mm of depth (about 0.2 px) that the
fit had right. On a double top (two merged peaks averaged) the fit is
right on a diffused line and pulled on a highlight's hump; the model does
not tell the two apart to the tenth of a px that depth needs, so those
rows keep the fit too unless the correction is a px or more. The rest is
the classical detector's:
its line extractor (the cheapest path through each row's candidates over
the whole image, ``stages.frame.detect.classical``) picks each row's window
and says which rows have no line (holes, blinded rows), and its flags
travel with the rows, so holes, held rows and the cross-camera repair apply
unchanged. A row the path held
(a highlight merged with the line) is given the window its neighbours
point to; the model's centre there keeps the HELD flag (target centre,
or a correction over every row). The model replaces the subpixel
estimator and the choice of the centre inside the window where it
applies; a prediction outside the window is no centre (flag OUTLIER).

Training rows come from the same windows: centred on the true centre
moved by a random ``jitter_px`` (so the model must find the line, not
echo the window's middle), labelled with the true centre (simulator
truth) or a chosen detector's centre. Pure functions; the model is any
object with ``predict(X) -> y`` (scikit-learn estimators, or the optional
PyTorch ones).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import partial
from typing import Any, Callable

import cv2
import numpy as np

from stages.frame.detect import flags as F
from stages.frame.detect.classical import (ClassicalParams, LineDetection, detect_line,
                                     gaussian_kernel, to_grey8)


#: What a model predicts (``WindowParams.target``).
TARGETS = ("centre", "correction")
#: Where a correction's window is sampled (``WindowParams.frame``).
FRAMES = ("line", "grid")
#: The rows a correction applies to by default: the extractor had no top
#: to fit there (``flags.SATURATED``: the centre of a clipped plateau, off
#: by tenths of a px or more on most such rows).
SUSPECT_FLAGS = F.SATURATED
#: A correction window's width in the line's frame (px): +-12 px around the
#: extractor's centre, wider than a highlight merged with the line pulls.
LINE_WINDOW_PX = 25
#: Window fields of artifacts written before ``frame``, ``mirror`` and
#: ``apply_flags`` existed: they were trained and run that way.
LEGACY_WINDOW = {"frame": "grid", "mirror": False, "apply_flags": 0, "min_correction_px": 0.0}


@dataclass(frozen=True)
class WindowParams:
    """How a row becomes a feature vector, and what the model predicts.

    ``target``: ``"centre"``, the line's centre in the window (the model
    finds the line itself; training windows are moved ``jitter_px`` off the
    truth); or ``"correction"``, how far the line's centre is from the
    extractor's sub-pixel centre (px), the window placed on that centre as
    at run time and that centre's place in the window its last feature:
    the model learns where the Gaussian fit is pulled (by a highlight on a
    flank, a clipped top, a diffused band) and keeps the fit's precision
    elsewhere. A model that finds the line alone is as precise as it can
    place a peak from 32 grey levels; 0.2 px is 0.1 mm of depth on the
    thesis rig.

    For target ``correction`` only: ``frame`` ``"line"`` samples the
    window at ``window_px`` offsets around the extractor's sub-pixel centre
    (linear interpolation of the smoothed row; the centre is the window's
    middle, so a clean symmetric line reads the same at every sub-pixel
    place) and ``"grid"`` takes whole pixels with the centre's place as a
    last feature (artifacts before ``frame``). ``mirror``: training rows
    are also given mirrored (the label negated) and a prediction is
    ``(m(x) - m(mirror x)) / 2``, so the model's correction is
    antisymmetric as the physics is (line frame only). A row takes the
    correction where its flags have one of ``apply_flags``
    (``stages.frame.detect.flags``), or where the correction is at least
    ``min_correction_px``; other rows keep the extractor's centre (0 and
    0.0: every row). A correction of a px or more is beyond the fit's
    sub-pixel error on a clean row: it says the fit landed off the line's
    centre (a highlight's hump, a plateau), which the model tells well;
    below it the model's correction is noise of the fit's own size."""

    window_px: int = 32
    smooth_sigma_px: float = 1.2
    jitter_px: float = 8.0   # training only, target "centre": the window's offset from the truth
    target: str = "centre"
    frame: str = "line"
    mirror: bool = True
    apply_flags: int = SUSPECT_FLAGS
    min_correction_px: float = 1.0

    def __post_init__(self):
        if self.target not in TARGETS:
            raise ValueError(f"unknown learned target {self.target!r}; choose from {TARGETS}")
        if self.frame not in FRAMES:
            raise ValueError(f"unknown learned window frame {self.frame!r}; choose from {FRAMES}")
        if self.mirror and self.target == "correction" and self.frame != "line":
            raise ValueError("a mirrored correction needs the line's frame (frame='line'): "
                             "a grid window is not symmetric about the centre")

    @property
    def line_frame(self) -> bool:
        """Whether windows are sampled around the centre (target correction)."""
        return self.target == "correction" and self.frame == "line"

    @property
    def mirrored(self) -> bool:
        return self.line_frame and self.mirror

    def to_dict(self) -> dict:
        return asdict(self)


def smooth_rows(image: np.ndarray, sigma_px: float) -> np.ndarray:
    """Each row smoothed by a Gaussian (8-bit grey units, float32)."""
    grey = to_grey8(image)
    k = gaussian_kernel(sigma_px).astype(np.float32)
    return cv2.sepFilter2D(grey, -1, k, np.ones(1, np.float32), borderType=cv2.BORDER_REPLICATE)


def windows(smoothed: np.ndarray, rows: np.ndarray, centres: np.ndarray,
            window_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Feature vectors and offsets of windows centred near ``centres``.

    Parameters
    ----------
    smoothed:
        (H, W) smoothed image.
    rows, centres:
        (n,) row index and the column the window is centred on (px).

    Returns
    -------
    X:
        (n, window_px) float32, each row min-max normalised to 0..1.
    offset:
        (n,) int: the image column of the window's first pixel (the window
        is moved inside the image where it would cross its edge).
    """
    width = smoothed.shape[1]
    start = np.rint(np.asarray(centres, float) - window_px / 2).astype(np.int64)
    start = np.clip(start, 0, max(width - window_px, 0))
    idx = start[:, None] + np.arange(window_px)[None, :]
    idx = np.minimum(idx, width - 1)
    X = smoothed[np.asarray(rows)[:, None], idx].astype(np.float32)
    lo = X.min(axis=1, keepdims=True)
    span = X.max(axis=1, keepdims=True) - lo
    X = (X - lo) / np.maximum(span, 1e-3)
    return X, start


def line_windows(smoothed: np.ndarray, rows: np.ndarray, centres: np.ndarray,
                 window_px: int) -> np.ndarray:
    """(n, window_px) float32 windows sampled at ``centres + offsets``, the
    offsets ``window_px`` steps of 1 px symmetric about 0 (linear
    interpolation; a sample beyond the image takes its edge pixel), each
    min-max normalised to 0..1. Reversing a window's columns mirrors it
    about its centre."""
    width = smoothed.shape[1]
    offsets = np.arange(window_px) - (window_px - 1) / 2.0
    pos = np.clip(np.asarray(centres, np.float64)[:, None] + offsets[None, :], 0, width - 1)
    i0 = np.minimum(np.floor(pos).astype(np.int64), width - 1)
    i1 = np.minimum(i0 + 1, width - 1)
    f = (pos - i0).astype(np.float32)
    r = np.asarray(rows)[:, None]
    X = smoothed[r, i0] * (1 - f) + smoothed[r, i1] * f
    lo = X.min(axis=1, keepdims=True)
    span = X.max(axis=1, keepdims=True) - lo
    return ((X - lo) / np.maximum(span, 1e-3)).astype(np.float32)


def features(smoothed: np.ndarray, rows: np.ndarray, centres: np.ndarray,
             params: WindowParams) -> tuple[np.ndarray, np.ndarray]:
    """The model's input for windows on ``centres``: in the line's frame
    (``line_windows``; the start returned is the window's first sample's
    column, rounded), else whole pixels (``windows``), with target
    ``correction`` one more column: where the centre lies in the window,
    from its middle (px)."""
    if params.line_frame:
        X = line_windows(smoothed, rows, centres, params.window_px)
        start = np.rint(np.asarray(centres, float) - (params.window_px - 1) / 2).astype(np.int64)
        return X, start
    X, start = windows(smoothed, rows, centres, params.window_px)
    if params.target == "correction":
        where = (np.asarray(centres, np.float64) - start - params.window_px / 2).astype(np.float32)
        X = np.concatenate([X, where[:, None]], axis=1)
    return X, start


def training_rows(image: np.ndarray, centre: np.ndarray, params: WindowParams,
                  rng: np.random.Generator, track: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(X, y, rows) of one image's rows that have a centre (truth or labels):
    ``y`` is the centre's position inside the window (px); with target
    ``correction``, the rows where the extractor's centres ``track`` have
    one too, and ``y`` is the centre minus the track's (px); a mirrored
    window (``WindowParams.mirror``) adds each row once more, reversed,
    with ``-y`` (``rows`` then lists each row twice). Every row trains a
    correction, not only those it will apply to (``apply_flags``): the
    pull's shape is the same on a flagged row and an unflagged one."""
    width = params.window_px + (params.target == "correction" and not params.line_frame)
    if params.target == "correction":
        if track is None:
            raise ValueError("target 'correction' needs the extractor's centres (track)")
        rows = np.flatnonzero(np.isfinite(centre) & np.isfinite(track))
        # A track on something else (the route's business) teaches nothing
        # about the fit's pull.
        rows = rows[np.abs(centre[rows] - track[rows]) <= params.window_px / 4]
    else:
        rows = np.flatnonzero(np.isfinite(centre))
    if rows.size == 0:
        return (np.zeros((0, width), np.float32), np.zeros(0, np.float32), rows)
    sm = smooth_rows(image, params.smooth_sigma_px)
    if params.target == "correction":
        X, _ = features(sm, rows, track[rows], params)
        y = (centre[rows] - track[rows]).astype(np.float32)
        if params.mirrored:
            # The mirror image of a row, its pull the other way: the same
            # physics, so the model learns it antisymmetric.
            return (np.concatenate([X, X[:, ::-1]]), np.concatenate([y, -y]),
                    np.concatenate([rows, rows]))
        return X, y, rows
    guess = centre[rows] + rng.uniform(-params.jitter_px, params.jitter_px, rows.size)
    X, start = windows(sm, rows, guess, params.window_px)
    y = (centre[rows] - start).astype(np.float32)
    inside = (y >= 0) & (y <= params.window_px - 1)
    return X[inside], y[inside], rows[inside]


@dataclass(frozen=True)
class LearnedParams:
    """A learned detector: the model artifact (by content hash), its window,
    and the classical line extractor that supplies each row's window."""

    artifact: str
    artifact_sha256: str
    model: str
    window: WindowParams = WindowParams()
    tracker: ClassicalParams = ClassicalParams()

    def to_dict(self) -> dict:
        # The path is where the model is, not what it is: only the hash keys it.
        return {"artifact_sha256": self.artifact_sha256, "model": self.model,
                "window": self.window.to_dict(), "tracker": self.tracker.to_dict()}


def detect_learned(image: np.ndarray, model: Any, params: LearnedParams) -> LineDetection:
    """The classical extractor's path for context, the model for each row's
    centre. The classical detection's second track and its ``doubt`` travel
    with it (the second track's centres the model's too): the frame route
    chooses between the two tracks on the laser plane and judges rows where
    the cameras disagree by the doubt, as it does for the classical
    detector; without them a highlight one camera's track followed could
    not be traded for the line."""
    track = detect_line(image, params.tracker)
    sm = smooth_rows(image, params.window.smooth_sigma_px)
    det = _on_track(track, sm, model, params)
    if track.alternative is not None:
        det.alternative = _on_track(track.alternative, sm, model, params)
    return det


def _on_track(track: LineDetection, sm: np.ndarray, model: Any,
              params: LearnedParams) -> LineDetection:
    """The model's centre in each row's window on one track (``sm``: the
    image's smoothed rows)."""
    found = np.flatnonzero(np.isfinite(track.centre))
    centre = np.full(track.centre.shape, np.nan)
    flags = track.flags.copy()
    # Rows the track held (a highlight merged with the line) get a window
    # where their neighbours put the line, and the model's answer; they
    # keep the HELD flag, so the profile still trusts the other camera there.
    held = np.flatnonzero(~np.isfinite(track.centre) & ((track.flags & F.HELD) != 0))
    guess = track.centre.copy()
    if held.size and found.size >= 2:
        guess[held] = np.interp(held, found, track.centre[found])
    else:
        held = held[:0]
    rows = np.sort(np.concatenate([found, held]))
    w = params.window
    gated = w.target == "correction" and (w.apply_flags or w.min_correction_px > 0)
    if gated:
        # Only rows the extractor could not fit (apply_flags) or that the
        # model moves by a px or more are corrected; the others (held rows
        # without a centre among them) stay the extractor's.
        centre[found] = track.centre[found]
        rows = found
    if rows.size:
        X, start = features(sm, rows, guess[rows], w)
        pred = predict(model, X, w)
        if gated:
            take = (((track.flags[rows] & w.apply_flags) != 0)
                    | (np.abs(pred) >= w.min_correction_px))
            rows, start, pred = rows[take], start[take], pred[take]
        if w.target == "correction":
            at = guess[rows] + pred
        else:
            at = start + pred
        ok = np.isfinite(pred) & (at >= start - 0.5) & (at <= start + w.window_px - 0.5)
        centre[rows[ok]] = at[ok]
        centre[rows[~ok]] = np.nan
        flags[rows[~ok]] |= F.OUTLIER
    return LineDetection(centre, track.peak, track.width, flags, track.line_width_px,
                         track.seed_row, doubt=track.doubt)


def predict(model: Any, X: np.ndarray, window: WindowParams) -> np.ndarray:
    """The model's output per window (float64); for a mirrored correction
    ``(m(x) - m(mirror x)) / 2``."""
    pred = np.asarray(model.predict(X), dtype=np.float64).reshape(-1)
    if window.mirrored:
        pred = 0.5 * (pred - np.asarray(model.predict(X[:, ::-1]), np.float64).reshape(-1))
    return pred


class LearnedFactory:
    """A detector factory for the registry: ``load(path)`` gives the model
    (once per build, in the process that runs the detector). A class, not a
    closure, so that a detector spec pickles to worker processes."""

    def __init__(self, load: Callable[[str], Any]):
        self.load = load

    def __call__(self, params: LearnedParams) -> Callable[[np.ndarray], LineDetection]:
        return partial(detect_learned, model=self.load(params.artifact), params=params)


# --- metrics (the thesis's Table 8.x and B.1) ---------------------------------

def regression_metrics(y_true: np.ndarray, y_pred: np.ndarray) -> dict[str, float]:
    """MAE, RMSE, MSLE, R squared and the shares within 1 and 2 px (positions
    in px; MSLE on positions shifted to start at 1 so the log is defined)."""
    t = np.asarray(y_true, float)
    p = np.asarray(y_pred, float)
    ok = np.isfinite(t)
    t, p = t[ok], p[ok]
    n = t.size
    if n == 0:
        return {"n": 0, "mae": np.nan, "rmse": np.nan, "msle": np.nan, "r2": np.nan,
                "within_1px": np.nan, "within_2px": np.nan}
    missing = ~np.isfinite(p)
    err = np.abs(np.where(missing, np.inf, p - t))
    fin = ~missing
    e = (p - t)[fin]
    shift = 1.0 - min(t.min(), p[fin].min() if fin.any() else 0.0)
    msle = float(np.mean((np.log(p[fin] + shift) - np.log(t[fin] + shift)) ** 2)) if fin.any() \
        else np.nan
    ss = float(np.sum((t[fin] - t[fin].mean()) ** 2))
    return {"n": int(n), "mae": float(np.mean(np.abs(e))) if fin.any() else np.nan,
            "rmse": float(np.sqrt(np.mean(e ** 2))) if fin.any() else np.nan,
            "msle": msle, "r2": 1.0 - float(np.sum(e ** 2)) / ss if ss > 0 else np.nan,
            "within_1px": float(np.mean(err <= 1.0)), "within_2px": float(np.mean(err <= 2.0))}
