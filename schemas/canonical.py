"""The one JSON form that is hashed: sorted keys, no spaces.

Detector keys, run keys and profile-store reuse hash configuration objects in
this form, so that equal parameters give equal hashes whatever their order.
"""
from __future__ import annotations

import json
from typing import Any


def canonical_json(obj: Any) -> str:
    """Sorted keys, no spaces: the form that is hashed."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))
