"""The classical detector on random laser-line photographs.

    .venv/bin/python benchmarks/photos.py [--photos 60] [--save DIR]

Each photograph is ``stages.render.photo.random_photo(seed)`` for the seeds
fixed below (ranges in ``PHOTO_RANGES``, chosen before any detector was run
on one): a line laser across a room scene with chessboards, bright objects,
glows and JPEG, judged as ``benchmarks/horus.py`` judges the real ones: the
share of ``LINE`` rows found within 1 px and within 0.5 px, and the
``NOLINE`` rows where the detector reports a line. Lists the worst
photographs; ``--save`` writes each worst one as PNG with its reference.
Goal, as for the real photographs: at least 95 % of LINE rows within 1 px
on every photograph, nothing on NOLINE rows.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from stages.frame.detect.classical import detect_line
from stages.render.photo import random_photo

PHOTO_SEEDS = tuple(range(5001, 5201))


def judge(seed: int) -> dict:
    ph = random_photo(seed)
    t0 = time.perf_counter()
    det = detect_line(ph.image)
    ms = (time.perf_counter() - t0) * 1e3
    line = ph.status == "LINE"
    noline = ph.status == "NOLINE"
    err = np.abs(det.centre - ph.centre)
    n = int(line.sum())
    return {"seed": seed, "line_rows": n,
            "within_1": float(np.mean(err[line] <= 1.0)) if n else 1.0,
            "within_05": float(np.mean(err[line] <= 0.5)) if n else 1.0,
            "found": float(np.mean(np.isfinite(det.centre[line]))) if n else 1.0,
            "noline_rows": int(noline.sum()),
            "noline_reported": int(np.isfinite(det.centre[noline]).sum()),
            "ms": ms, "params": ph.params}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--photos", type=int, default=60)
    ap.add_argument("--skip", type=int, default=0, help="start at this photograph of the list")
    ap.add_argument("--worst", type=int, default=8)
    ap.add_argument("--save", type=Path, default=None,
                    help="write the worst photographs and their references here")
    args = ap.parse_args()
    results = []
    for seed in PHOTO_SEEDS[args.skip:args.skip + args.photos]:
        r = judge(seed)
        p = r["params"]
        print(f"photo {seed}: LINE rows {r['line_rows']:5d}, found {r['found'] * 100:5.1f} %, "
              f"within 0.5 px {r['within_05'] * 100:5.1f} %, within 1 px "
              f"{r['within_1'] * 100:5.1f} %; NOLINE rows {r['noline_rows']}, reported on "
              f"{r['noline_reported']}; line sigma {p['sigma']:.1f} px, peak {p['power']:.0f}, "
              f"glow {p['glow_ratio']:.2f}, noise {p['noise']:.1f}, texture {p['texture']:.2f}, "
              f"board {p['board_square_px']:.0f} px, steps {p['steps']}, gaps {p['gaps']}; "
              f"{r['ms']:.1f} ms", flush=True)
        results.append(r)
    worst = sorted(results, key=lambda r: r["within_1"])[:args.worst]
    print("worst photographs (within 1 px):")
    for r in worst:
        print(f"  photo {r['seed']}: {r['within_1'] * 100:.1f} % within 1 px, NOLINE reported "
              f"{r['noline_reported']}")
        if args.save:
            # Made again from its seed: a run keeps no image.
            ph = random_photo(r["seed"])
            det = detect_line(ph.image)
            args.save.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(args.save / f"photo-{r['seed']}.png"), ph.image)
            np.savez(args.save / f"photo-{r['seed']}.npz", centre=ph.centre, status=ph.status,
                     found=det.centre, flags=det.flags)
    w1 = np.array([r["within_1"] for r in results])
    print(f"{len(results)} photographs: within 1 px median {np.median(w1) * 100:.1f} %, worst "
          f"{w1.min() * 100:.1f} % (goal >= 95 on every one); {int((w1 < 0.95).sum())} below 95 %;"
          f" NOLINE rows reported {sum(r['noline_reported'] for r in results)} of "
          f"{sum(r['noline_rows'] for r in results)} (goal 0)")


if __name__ == "__main__":
    main()
