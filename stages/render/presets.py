"""The two simulation presets of the contract: ``thesis`` and ``demo``."""
from __future__ import annotations

from dataclasses import replace

from stages.render.drum import DrumSpec
from stages.render.lot import DefectRates
from stages.render.rig import Ambient, RigSpec

#: The thesis rig: Genie Nano M4020 (4112x3008, 3.45 um pixels), 16 mm lens,
#: 130 mm baseline, the drum's near side about 450 mm away, 2500 pulses.
THESIS = RigSpec(name="thesis", image_size=(4112, 3008), focal_px=16.0 / 3.45e-3,
                 window_width_px=480, pulses_per_rev=2500, frames=2500)

#: Small and quick: the same geometry on a 1024x752 sensor, 400 pulses.
DEMO = RigSpec(name="demo", image_size=(1024, 752), focal_px=16.0 / 3.45e-3 * 1024 / 4112,
               window_width_px=128, pulses_per_rev=400, frames=400, blur_px=0.6,
               principal_offset_px=(1.0, -0.5))

PRESETS = {"thesis": THESIS, "demo": DEMO}

#: The demo lot's defects, drawn at sizes the demo rig resolves (its product
#: spec, schemas/products/drum-demo.toml, judges defects deeper than 0.1 mm
#: over 10 profiles, 40 mm): 0.15 to 0.3 mm deep, 50 to 80 mm along the turn;
#: scratches 1 mm wide (the scratch detector's widest) and nearly
#: circumferential, so that they stay in their height bins from profile to
#: profile. One part in three or so is drawn without any.
DEMO_DEFECTS = DefectRates(dents=0.5, bumps=0.3, scratches=0.4,
                           dent_depth_mm=(-0.3, -0.15), bump_height_mm=(0.15, 0.3),
                           size_mm=(50.0, 80.0), scratch_depth_mm=(-0.3, -0.15),
                           scratch_length_mm=(60.0, 100.0), scratch_width_mm=1.0,
                           scratch_turn_deg=2.0)
#: The product the demo lot is judged as.
DEMO_PRODUCT = "drum-demo"


def preset(name: str, **overrides) -> RigSpec:
    """A preset by name, with fields replaced (``frames=24``)."""
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return replace(PRESETS[name], **overrides)


def default_drum(**overrides) -> DrumSpec:
    return replace(DrumSpec(), **overrides)


def default_ambient(**overrides) -> Ambient:
    return Ambient.thesis(**overrides)
