"""``flows.simulate``: a simulated lot on disk is a set of recorded scans
with their ground truth beside them."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flows.simulate import simulate_lot
from schemas.scan import check_window, parse_manifest
from storage.images import read_image
from storage.scans.folder import read_truth

FRAMES = 3


def files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def lot(tmp_path_factory) -> tuple[Path, list[Path]]:
    out = tmp_path_factory.mktemp("lot")
    return out, simulate_lot(out, parts=1, frames=FRAMES, lot_id="L-T1", seed=7)


def test_a_golden_and_one_part(lot):
    out, folders = lot
    assert [f.parent for f in folders] == [out, out]
    assert sorted(p.name for p in out.iterdir()) == sorted(f.name for f in folders)
    golden, part = (parse_manifest(json.loads((f / "scan.json").read_text()),
                                   str(f / "scan.json")) for f in folders)
    assert golden.extra == {"simulated": True, "golden": True}
    assert part.extra == {"simulated": True, "golden": False}
    assert golden.part_id == folders[0].name and part.part_id == folders[1].name
    assert golden.part_id != part.part_id
    for m in (golden, part):
        assert m.lot_id == "L-T1"
        assert m.product == "drum"
        assert m.frames == FRAMES
        assert m.encoder.pulses_per_rev == 400 and m.encoder.direction == "ccw"
        assert m.rig_id == "sim-demo"


def test_no_staging_folders_left(lot):
    out, _ = lot
    assert not [p for p in out.rglob(".staging*")]
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("which", [0, 1], ids=["golden", "part"])
def test_scan_folder_layout(lot, which):
    folder = lot[1][which]
    manifest = parse_manifest(json.loads((folder / "scan.json").read_text()), "scan.json")
    frames = [f"{k:06d}.png" for k in range(FRAMES)]
    for cam in ("left", "right"):
        assert sorted(p.name for p in (folder / cam).iterdir()) == frames
        for name in frames:
            image = read_image(folder / cam / name)
            assert image.dtype == np.uint8
            assert image.shape == (752, 128)
            check_window(manifest, cam, image.shape, str(folder / cam / name))
    assert (folder / "truth" / "truth.json").is_file()
    assert (folder / "truth" / "rows.zarr").is_dir()


def test_truth_beside_the_scan(lot):
    for folder in lot[1]:
        manifest = parse_manifest(json.loads((folder / "scan.json").read_text()), "scan.json")
        description, rows = read_truth(folder)
        assert description["format"] == "stereolaser.simtruth/1"
        assert description["part_id"] == manifest.part_id
        assert description["windows"] == {c: list(w) for c, w in manifest.window.items()}
        assert len(description["vibration_mm"]) == FRAMES
        assert description["holes"] and description["cases"]["4"] == "hole"
        assert rows["centre_left"].shape == (FRAMES, 752)
        assert rows["cases_right"].shape == (FRAMES, 752)
        assert rows["points_left"].shape == (FRAMES, 752, 3)
        centre = rows["centre_left"][:]
        # Every frame was written (no frame left at the fill value).
        assert np.isfinite(centre).mean(axis=1).min() > 0.7
        points = rows["points_left"][:]
        np.testing.assert_array_equal(np.isfinite(points[..., 0]), np.isfinite(centre))
        # The truth is in the stored image's columns: the line is bright there.
        image = read_image(folder / "left" / "000001.png")
        r = np.flatnonzero(np.isfinite(centre[1]) & (rows["cases_left"][1] == 0))
        at_line = image[r, np.rint(centre[1, r]).astype(int)].astype(float)
        assert np.median(at_line - np.median(image[r], axis=1)) > 50


def test_same_seed_same_png_bytes(lot, tmp_path):
    out, folders = lot
    again = simulate_lot(tmp_path / "again", parts=1, frames=FRAMES, lot_id="L-T1", seed=7,
                         scheduler="synchronous")
    assert [f.name for f in again] == [f.name for f in folders]
    for a, b in zip(folders, again):
        pngs = [p for p in files(a) if p.endswith(".png")]
        assert pngs == [p for p in files(b) if p.endswith(".png")]
        assert len(pngs) == 2 * FRAMES
        for name in pngs:
            assert (a / name).read_bytes() == (b / name).read_bytes(), name
        assert (a / "scan.json").read_text() == (b / "scan.json").read_text()
        ta, tb = read_truth(a)[1], read_truth(b)[1]
        for key in ("centre_left", "centre_right", "cases_left", "points_left"):
            np.testing.assert_array_equal(ta[key][:], tb[key][:])


def test_other_seed_other_lot(lot, tmp_path):
    _, folders = lot
    other = simulate_lot(tmp_path, parts=1, frames=1, lot_id="L-T1", seed=8,
                         scheduler="synchronous")
    assert other[1].name != folders[1].name
    assert (other[0] / "left" / "000000.png").read_bytes() != (
        folders[0] / "left" / "000000.png").read_bytes()


def test_an_existing_scan_is_not_overwritten(lot):
    out, folders = lot
    before = (folders[0] / "left" / "000000.png").read_bytes()
    with pytest.raises(FileExistsError):
        simulate_lot(out, parts=0, frames=1, lot_id="L-T1", seed=7, scheduler="synchronous")
    assert (folders[0] / "left" / "000000.png").read_bytes() == before
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
