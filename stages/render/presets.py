"""The two simulation presets of the contract: ``thesis`` and ``demo``."""
from __future__ import annotations

from dataclasses import replace

from stages.render.drum import DrumSpec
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


def preset(name: str, **overrides) -> RigSpec:
    """A preset by name, with fields replaced (``frames=24``)."""
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return replace(PRESETS[name], **overrides)


def default_drum(**overrides) -> DrumSpec:
    return replace(DrumSpec(), **overrides)


def default_ambient(**overrides) -> Ambient:
    return Ambient.thesis(**overrides)
