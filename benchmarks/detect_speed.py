"""The classical detector's speed, and whether its detections stay the same.

    NUMBA_NUM_THREADS=1 .venv/bin/python benchmarks/detect_speed.py [--against REV]
        [--repeats 5] [--rounds 1] [--breakdown] [--photos 20] [--layouts 12]

Runs ``stages.frame.detect.classical.detect_line`` as it is in the working
tree ("new") and as it is at git revision ``REV`` ("old", default HEAD; its
``classical.py`` and ``subpixel.py`` are loaded from git into a scratch
package) on the same images:

- thesis-preset frames (both cameras, 3008 x 480 px; one also as uint16),
- frames of random scene layouts (``Ambient.random``, the seeds of
  ``benchmarks/robust.py``),
- random photographs (``stages.render.photo.random_photo``),
- the real photographs in ``../shared/data`` (every channel, as
  ``benchmarks/horus.py`` runs them).

Every ``LineDetection`` field of the two (both tracks) must be equal: the
same flags, the same NaNs, and centres, peaks, widths and doubts equal to
the bit, else the largest difference is printed and the run fails.

Timing: each image best of ``--repeats`` calls (CPU time of the thread, which
the other processes on a shared machine disturb less than the wall clock),
old and new alternating
call by call (the machine is shared: both see the same load), one thread.
Printed per group of images: ms per image old and new, and new / old.
``--breakdown`` also times the new code's steps one by one (the candidate
scan with and without shoulders, the two paths, the refinement and its fits,
the splits, the second track) on the thesis and the layout images apart.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.gitrev import cached_images, modules_at  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
SCRATCH = Path(os.environ.get("DETECT_SPEED_SCRATCH", "/tmp/detect_speed"))
THESIS_FRAMES = (0, 625, 1250, 1875)
LAYOUT_SEEDS = tuple(range(1001, 1101))
FIELDS = ("centre", "peak", "width", "flags", "doubt")


def old_module(rev: str):
    """``classical`` at git revision ``rev``, with its own ``subpixel``."""
    mods, sha = modules_at(
        rev, {"classical": "stages/frame/detect/classical.py",
              "subpixel": "stages/frame/detect/subpixel.py"},
        {"stages.frame.detect.subpixel": "subpixel"}, "detect_ref", SCRATCH)
    return mods["classical"], sha


def _cached(name: str, make):
    return cached_images(SCRATCH / f"images-{name}.npz", make)


def rig_images(layouts: int) -> dict[str, list[np.ndarray]]:
    from stages.render.presets import default_drum, preset
    from stages.render.rig import Ambient, make_renderer

    def thesis():
        ren = make_renderer(preset("thesis", frames=2500), default_drum(), Ambient.thesis(), 0)
        out = []
        for k in THESIS_FRAMES:
            images, _ = ren.render(k)
            out += [images["left"], images["right"]]
        return out

    def layout(seed):
        def make():
            ren = make_renderer(preset("thesis", frames=2500), default_drum(),
                                Ambient.random(seed), seed)
            images, _ = ren.render(seed % 2500)
            return [images["left"], images["right"]]
        return make

    th = _cached("thesis", thesis)
    lay = [im for s in LAYOUT_SEEDS[:layouts] for im in _cached(f"layout{s}", layout(s))]
    wide = th[0].astype(np.uint16) * 257 if th[0].dtype == np.uint8 else th[0]
    return {"thesis": th, "layouts": lay, "uint16": [wide]}


def photo_images(photos: int) -> dict[str, list[np.ndarray]]:
    from stages.render.photo import random_photo
    rnd = [_cached(f"photo{s}", lambda s=s: [random_photo(s).image])[0] for s in range(photos)]
    real = []
    pngs = sorted((DATA / "laser-lines").glob("*.png")) + [DATA / "horus-laser" / "laser.png"]
    for png in pngs:
        if png.stem.endswith("_background") or not png.exists():
            continue
        photo = cv2.imread(str(png))
        real += [np.ascontiguousarray(photo[:, :, c]) for c in (2, 1, 0)]
        real.append(cv2.cvtColor(photo, cv2.COLOR_BGR2GRAY))
    return {"random photos": rnd, "real photos": real}


def _differences(a, b) -> list[str]:
    """What differs between two LineDetections (both tracks); [] if none."""
    out = []
    for track, (x, y) in (("best", (a, b)), ("second", (a.alternative, b.alternative))):
        if (x is None) != (y is None):
            out.append(f"{track}: one is missing")
            continue
        if x is None:
            continue
        for f in FIELDS:
            u, v = getattr(x, f), getattr(y, f)
            if (u is None) != (v is None):
                out.append(f"{track}.{f}: one is None")
                continue
            if u is None:
                continue
            if u.dtype != v.dtype or u.shape != v.shape:
                out.append(f"{track}.{f}: {u.dtype}{u.shape} vs {v.dtype}{v.shape}")
                continue
            same = (u == v) | (np.isnan(u) & np.isnan(v)) if u.dtype.kind == "f" else u == v
            if not same.all():
                bad = np.flatnonzero(~same)
                d = np.abs(u.astype(np.float64) - v.astype(np.float64))[bad]
                out.append(f"{track}.{f}: {bad.size} rows differ (first {bad[0]}, largest "
                           f"{np.nanmax(d) if np.isfinite(d).any() else 'NaN'})")
        for f in ("line_width_px", "seed_row"):
            u, v = getattr(x, f), getattr(y, f)
            if not (u == v or (u != u and v != v)):
                out.append(f"{track}.{f}: {u} vs {v}")
    return out


def _best(fn, image, repeats):
    best = np.inf
    for _ in range(repeats):
        t = time.thread_time()
        fn(image)
        best = min(best, time.thread_time() - t)
    return best


def compare(groups: dict, old, new, repeats: int) -> tuple[int, int, dict]:
    """Equality over every image, and best-of-``repeats`` times alternating."""
    checked = failed = 0
    times = {}
    for name, images in groups.items():
        t_old = t_new = 0.0
        for i, image in enumerate(images):
            a, b = old.detect_line(image), new.detect_line(image)
            diff = _differences(a, b)
            checked += 1
            if diff:
                failed += 1
                print(f"  {name} #{i} {image.shape}: DIFFERENT: " + "; ".join(diff))
            bo = bn = np.inf
            for _ in range(repeats):
                bo = min(bo, _best(old.detect_line, image, 1))
                bn = min(bn, _best(new.detect_line, image, 1))
            t_old += bo
            t_new += bn
        times[name] = (t_old / len(images), t_new / len(images), len(images))
    return checked, failed, times


def breakdown(images: list[np.ndarray], repeats: int) -> None:
    """The new code's steps one by one on the given (uint8) images, ms per
    image: the candidate scan with and without the shoulder walks, the two
    paths, the refinement (and its Gaussian fits: the same refinement with
    no fit iteration, the difference), the two-Gaussian splits and the
    second track, each on the inputs ``_extract`` gives it."""
    from stages.frame.detect import classical as C
    p = C.ClassicalParams()
    kern = tuple(np.float32(w) for w in C.gaussian_kernel(p.smooth_sigma_px))
    costs = C._costs(p)
    keys = ("candidates, no shoulders", "candidates", "plateau+logs", "path 1", "path 2",
            "refine", "refine, no fit iteration", "splits", "off-track", "path alt",
            "refine alt", "whole detect_line")
    steps = {k: 0.0 for k in keys}

    def timed(key, fn, *args):
        best = np.inf
        for _ in range(repeats):
            t = time.thread_time()
            out = fn(*args)
            best = min(best, time.thread_time() - t)
        steps[key] += best
        return out

    half, bgw = p.fit_half_px, p.background_px
    scale = np.float32(1.0)
    for img in images:
        rows, cols = img.shape
        scan = (img, scale, kern, p.min_peak_grey, p.probe_px, half, half + bgw,
                p.saturation_grey, p.max_candidates)
        timed("candidates, no shoulders", C._candidates, *scan, 0, p.shoulder_rise_grey)
        pos, con, wid, clip, count, sh = timed("candidates", C._candidates, *scan,
                                               p.shoulder_reach_px, p.shoulder_rise_grey)

        def logs():
            C._plateau_widths(wid, clip, count, 2.0 * (half + bgw))
            return C._log_of(con, count, 1e-3), C._log_of(wid, count, 0.3)
        # (``_plateau_widths`` changes nothing a second time)
        lcon, lwid = timed("plateau+logs", logs)
        choice = np.full(rows, -1, np.int64)
        timed("path 1", C._path, pos, lcon, lwid, clip, count, cols, 0.0, 0.0, False, costs,
              choice)
        det = C.detect_line(img, p)
        fit_w = det.line_width_px
        on = np.flatnonzero(choice >= 0)
        if on.size < 3 or not np.isfinite(fit_w):
            continue
        sel = choice[on]
        # The path's width and contrast: the median over its rows (near the
        # detector's, which leaves out clipped rows where it can).
        lw = float(np.median(wid[on, sel]))
        lc = float(np.median(con[on, sel]))
        timed("path 2", C._path, pos, lcon, lwid, clip, count, cols, np.log(lw), np.log(lc),
              True, costs, choice)
        hh = max(half, int(np.ceil(0.85 * fit_w)))
        fit_extra = max(hh, int(np.ceil(p.fit_span * fit_w))) - hh
        out = [np.full(rows, np.nan), np.zeros(rows), np.zeros(rows), np.zeros(rows, np.uint16),
               np.full(rows, np.nan)]

        def args(iters):
            return (p.double_merge_px, p.width_tolerance, p.diffuse_ratio, p.saturation_grey,
                    iters, p.low_contrast_grey, p.window_px, p.held_reach_px,
                    p.double_balance, p.merged_ratio)
        common = (img, scale, kern, choice, pos, con, wid, count, sh, fit_w, hh, fit_extra, hh,
                  hh + bgw)
        timed("refine, no fit iteration", C._refine, *common, *args(0), *out)
        timed("refine", C._refine, *common, *args(p.fit_iterations), *out)
        split = np.empty((2, rows))
        timed("splits", C._splits, img, scale, out[0], out[2], out[3], p.diffuse_ratio,
              hh + 2 + fit_extra, p.saturation_grey, p.fit_iterations, split)
        pos2, con2, wid2, clip2, count2, sh2 = timed("off-track", C._off_track, pos, con, wid,
                                                     clip, count, sh, choice, lw)
        l2c, l2w = C._log_of(con2, count2, 1e-3), C._log_of(wid2, count2, 0.3)
        timed("path alt", C._path, pos2, l2c, l2w, clip2, count2, cols, np.log(lw), np.log(lc),
              True, costs, choice)
        timed("refine alt", C._refine, img, scale, kern, choice, pos2, con2, wid2, count2, sh2,
              fit_w, hh, fit_extra, hh, hh + bgw, *args(p.fit_iterations), *out, False)
        timed("whole detect_line", C.detect_line, img, p)
    n = len(images)
    print(f"breakdown of the new code, best of {repeats}, ms per image over {n} rig images:")
    for k, v in steps.items():
        print(f"  {k:26s} {v * 1e3 / n:6.3f}")
    parts = sum(steps[k] for k in ("candidates", "plateau+logs", "path 1", "path 2", "refine",
                                   "splits", "off-track", "path alt", "refine alt"))
    print(f"  {'sum of the steps':26s} {parts * 1e3 / n:6.3f}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--against", default="HEAD", help="git revision of the old code")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=1, help="timing rounds (equality each)")
    ap.add_argument("--layouts", type=int, default=12)
    ap.add_argument("--photos", type=int, default=20)
    ap.add_argument("--rig-only", action="store_true", help="no photographs (a quick look)")
    ap.add_argument("--breakdown", action="store_true")
    ap.add_argument("--no-compare", action="store_true", help="only the breakdown")
    args = ap.parse_args()
    if os.environ.get("NUMBA_NUM_THREADS") != "1":
        print("note: NUMBA_NUM_THREADS is not 1")
    sys.path.insert(0, str(ROOT))
    from stages.frame.detect import classical as new
    groups = rig_images(args.layouts)
    if not args.rig_only:
        groups.update(photo_images(args.photos))
    if not args.no_compare:
        old, sha = old_module(args.against)
        for g in groups.values():       # compile and load both first
            old.detect_line(g[0])
            new.detect_line(g[0])
        total = 0
        for rnd in range(args.rounds):
            checked, failed, times = compare(groups, old, new, args.repeats)
            total += failed
            print(f"round {rnd + 1}: {checked} images, {failed} with different detections "
                  f"(old = {sha}, new = working tree); ms per image, best of {args.repeats}, "
                  f"old and new alternating:")
            for name, (to, tn, n) in times.items():
                print(f"  {name:14s} {n:3d} images  old {to * 1e3:7.3f}  new {tn * 1e3:7.3f}  "
                      f"new/old {tn / to:5.3f}")
            rig = [times[k] for k in ("thesis", "layouts")]
            n = sum(t[2] for t in rig)
            to = sum(t[0] * t[2] for t in rig) / n
            tn = sum(t[1] * t[2] for t in rig) / n
            print(f"  {'rig 3008x480':14s} {n:3d} images  old {to * 1e3:7.3f}  new {tn * 1e3:7.3f}"
                  f"  new/old {tn / to:5.3f}", flush=True)
        if total:
            raise SystemExit(f"{total} detections differ")
    if args.breakdown:
        for name in ("thesis", "layouts"):
            print(f"{name}:")
            breakdown(groups[name], args.repeats)


if __name__ == "__main__":
    main()
