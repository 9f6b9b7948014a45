"""Lot statistics from the parts of a lot."""
from __future__ import annotations


def lot_row(lot_id: str, detector: str, parts: list[dict]) -> dict:
    """The ``lots`` row of a lot: counts, yield (passed / parts judged, errors
    excluded from neither: an unmeasured part is not a good part) and defects
    per unit (over the parts measured)."""
    n = len(parts)
    passed = sum(p["verdict"] == "pass" for p in parts)
    failed = sum(p["verdict"] == "fail" for p in parts)
    errors = sum(p["verdict"] == "error" for p in parts)
    measured = passed + failed
    defects = sum(int(p.get("n_defects") or 0) for p in parts if p["verdict"] != "error")
    return {"lot_id": lot_id, "detector": detector, "parts": n, "passed": passed,
            "failed": failed, "errors": errors, "yield": passed / n if n else float("nan"),
            "defects_per_unit": defects / measured if measured else float("nan")}
