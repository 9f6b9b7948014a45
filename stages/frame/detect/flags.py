"""Per-row quality flags (uint16 bits) of a detected line and of a profile point."""
from __future__ import annotations

HOLE = 1            # no line: a hole, or the line below the minimum grey value
REPAIRED = 2        # point taken from the other camera (laser plane)
WIDENED = 4         # found after widening the search past a height jump
LOW_CONTRAST = 8    # a line, but weak against its background
BLINDED = 16        # neither camera saw the line well
HELD = 32           # a highlight merged with the line: this camera's row is not trusted
DOUBLE = 64         # a diffused line with two close peaks, averaged
OUTLIER = 128       # disagreed with the other camera beyond tolerance
SATURATED = 256     # the line's top is clipped (on a highlight): centre from the plateau

NAMES = {HOLE: "hole", REPAIRED: "repaired", WIDENED: "widened", LOW_CONTRAST: "low_contrast",
         BLINDED: "blinded", HELD: "held", DOUBLE: "double", OUTLIER: "outlier", SATURATED: "saturated"}


def describe(value: int) -> list[str]:
    """Names of the flags set in ``value``."""
    return [name for bit, name in NAMES.items() if value & bit]
