"""The per-frame path against a git revision: the same detections and profiles, and their speed.

    NUMBA_NUM_THREADS=1 .venv/bin/python benchmarks/frame_equal.py [--against main]
        [--thesis-frames 16] [--layouts 24] [--frames 2] [--repeats 3]

Runs the classical detector and the frame route (``stages.frame.profile
.frame_tracks``) as they are in the working tree ("new") and at git revision
``REV`` ("old": its ``classical.py``, ``subpixel.py``, ``filters.py`` and
``profile.py`` loaded from git into a scratch package) on the same frames:

- thesis-preset frames (``--thesis-frames``, spread over the turn),
- frames of random scene layouts (``Ambient.random``, the first
  ``--layouts`` seeds of ``benchmarks/robust.py``, ``--frames`` each).

Every ``LineDetection`` field (both tracks and the split components) and
every ``FrameProfile`` field (with both tracks the route chose) must be
equal to the bit, NaNs in the same places, else what differs is printed and
the run fails.

Timing: per frame the best of ``--repeats`` (CPU time of the thread), old
and new alternating call by call (the machine is shared: both see the same
load), one thread: the detector on both images, and the route alone on
detections made beforehand (each side on its own code's detections).
Printed: ms per image (detector) and ms per frame (route), old, new and
new / old. Rendered frames are cached under ``$FRAME_EQUAL_SCRATCH``
(default /tmp/frame_equal).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.gitrev import cached_images, modules_at  # noqa: E402

SCRATCH = Path(os.environ.get("FRAME_EQUAL_SCRATCH", "/tmp/frame_equal"))
LAYOUT_SEEDS = tuple(range(1001, 1101))
DET_FIELDS = ("centre", "peak", "width", "flags", "doubt", "split")
PROFILE_FIELDS = ("xyz", "flags", "u_left", "u_right", "plane", "reference", "edge")


def old_modules(rev: str):
    """``classical`` and ``profile`` at git revision ``rev``, the first with
    its own ``subpixel``, the second with its own ``filters`` (the rest of
    ``stages`` is the working tree's)."""
    mods, sha = modules_at(
        rev, {"classical": "stages/frame/detect/classical.py",
              "subpixel": "stages/frame/detect/subpixel.py",
              "filters": "stages/filters.py",
              "profile": "stages/frame/profile.py"},
        {"stages.frame.detect.subpixel": "subpixel", "stages.filters": "filters"},
        "frame_ref", SCRATCH)
    return mods["classical"], mods["profile"], sha


def _cached(name: str, make):
    return cached_images(SCRATCH / f"{name}.npz", make)


def scenes(thesis_frames: int, layouts: int, frames: int) -> list[tuple]:
    """(group, label, left, right, rect, world) for every frame."""
    from stages.render.presets import default_drum, preset
    from stages.render.rig import Ambient, make_renderer
    from stages.frame.rectify import stereo_rectification
    from stages.geometry import turntable_frame

    out = []
    jobs = [("thesis", None, thesis_frames)] + [("layouts", s, frames)
                                                for s in LAYOUT_SEEDS[:layouts]]
    for group, seed, n in jobs:
        ambient = Ambient.thesis() if seed is None else Ambient.random(seed)
        ren = make_renderer(preset("thesis", frames=2500), default_drum(), ambient,
                            0 if seed is None else seed)
        pulses = ren.rig.pulses_per_rev
        ks = [int(round(i * pulses / max(n, 1))) % pulses for i in range(n)]

        def make(ren=ren, ks=ks):
            ims = []
            for k in ks:
                images, _ = ren.render(k)
                ims += [images["left"], images["right"]]
            return ims
        ims = _cached(f"{group}-{seed}-{n}", make)
        rect = stereo_rectification(ren.calib, ren.windows)
        world = turntable_frame(ren.calib)
        for i, k in enumerate(ks):
            out.append((group, f"{group} {seed or ''} k={k}", ims[2 * i], ims[2 * i + 1], rect,
                        world))
    return out


def _same(u, v) -> str | None:
    if (u is None) != (v is None):
        return "one is None"
    if u is None:
        return None
    u, v = np.asarray(u), np.asarray(v)
    if u.dtype != v.dtype or u.shape != v.shape:
        return f"{u.dtype}{u.shape} vs {v.dtype}{v.shape}"
    same = (u == v) | (np.isnan(u) & np.isnan(v)) if u.dtype.kind == "f" else u == v
    if same.all():
        return None
    bad = np.flatnonzero(~same.reshape(-1))
    d = np.abs(u.astype(np.float64) - v.astype(np.float64)).reshape(-1)[bad]
    return f"{bad.size} values differ (largest {np.nanmax(d) if np.isfinite(d).any() else 'NaN'})"


def det_differences(a, b, what: str) -> list[str]:
    out = []
    for track, (x, y) in (("best", (a, b)), ("second", (a.alternative, b.alternative))):
        if (x is None) != (y is None):
            out.append(f"{what} {track}: one is missing")
            continue
        if x is None:
            continue
        for f in DET_FIELDS:
            d = _same(getattr(x, f), getattr(y, f))
            if d:
                out.append(f"{what} {track}.{f}: {d}")
        for f in ("line_width_px", "seed_row"):
            u, v = getattr(x, f), getattr(y, f)
            if not (u == v or (u != u and v != v)):
                out.append(f"{what} {track}.{f}: {u} vs {v}")
    return out


def profile_differences(p, q) -> list[str]:
    out = []
    for f in PROFILE_FIELDS:
        d = _same(getattr(p, f), getattr(q, f))
        if d:
            out.append(f"profile.{f}: {d}")
    return out


def _time(fn, *args) -> float:
    t = time.thread_time()
    fn(*args)
    return time.thread_time() - t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--against", default="main", help="git revision of the old code")
    ap.add_argument("--thesis-frames", type=int, default=16)
    ap.add_argument("--layouts", type=int, default=24)
    ap.add_argument("--frames", type=int, default=2, help="frames per layout")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    if os.environ.get("NUMBA_NUM_THREADS") != "1":
        print("note: NUMBA_NUM_THREADS is not 1")
    sys.path.insert(0, str(ROOT))
    from stages.frame import profile as new_profile
    from stages.frame.detect import classical as new_det
    old_det, old_profile, sha = old_modules(args.against)
    frames = scenes(args.thesis_frames, args.layouts, args.frames)
    geos = {}
    failed = 0
    times: dict[str, list[float]] = {}
    for group, label, left, right, rect, world in frames:
        key = id(rect)
        if key not in geos:
            geos[key] = (new_profile.frame_geometry(rect, world),
                         old_profile.frame_geometry(rect, world))
        geo_new, geo_old = geos[key]
        dets = {}
        diffs = []
        for side, mod in (("old", old_det), ("new", new_det)):
            dets[side] = (mod.detect_line(left), mod.detect_line(right))
        for cam, (a, b) in enumerate(zip(dets["old"], dets["new"])):
            diffs += det_differences(a, b, ("left", "right")[cam])

        def route(mod, geo, side):
            d = dict(zip((id(left), id(right)), dets[side]))
            return mod.frame_tracks(left, right, rect, world, lambda im: d[id(im)],
                                    geometry=geo)
        po, *to = route(old_profile, geo_old, "old")
        pn, *tn = route(new_profile, geo_new, "new")
        diffs += profile_differences(po, pn)
        for cam in (0, 1):
            diffs += det_differences(to[cam], tn[cam], f"route {('left', 'right')[cam]}")
        if diffs:
            failed += 1
            print(f"  {label}: DIFFERENT: " + "; ".join(diffs), flush=True)
        t = times.setdefault(group, [0.0, 0.0, 0.0, 0.0, 0])
        bo = bn = ro = rn = np.inf
        for _ in range(args.repeats):
            bo = min(bo, _time(old_det.detect_line, left) + _time(old_det.detect_line, right))
            bn = min(bn, _time(new_det.detect_line, left) + _time(new_det.detect_line, right))
            ro = min(ro, _time(route, old_profile, geo_old, "old"))
            rn = min(rn, _time(route, new_profile, geo_new, "new"))
        t[0] += bo
        t[1] += bn
        t[2] += ro
        t[3] += rn
        t[4] += 1
    print(f"{len(frames)} frames, {failed} with different detections or profiles "
          f"(old = {sha}, new = working tree); best of {args.repeats}, old and new alternating:")
    for group, (do, dn, ro, rn, n) in times.items():
        print(f"  {group:8s} {n:3d} frames  detector ms/image old {do * 500 / n:6.3f} "
              f"new {dn * 500 / n:6.3f} new/old {dn / do:5.3f}   route ms/frame old "
              f"{ro * 1e3 / n:6.2f} new {rn * 1e3 / n:6.2f} new/old {rn / ro:5.3f}", flush=True)
    if failed:
        raise SystemExit(f"{failed} frames differ")


if __name__ == "__main__":
    main()
