"""Detectors by name: each has a version and parameters, and its key
``name-version-hash`` (a short hash of the canonical parameter JSON) names
its results, so two parameter sets never share a results partition."""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Callable

import numpy as np

from stages.frame.detect.centroid import CentroidParams, detect_centroid
from schemas.canonical import canonical_json
from stages.frame.detect.classical import ClassicalParams, LineDetection, detect_line


@dataclass(frozen=True)
class DetectorSpec:
    name: str
    version: str
    description: str
    params: Any
    factory: Callable[[Any], Callable[[np.ndarray], LineDetection]] = field(repr=False)

    @property
    def key(self) -> str:
        digest = hashlib.sha256(canonical_json(self.params.to_dict()).encode()).hexdigest()
        return f"{self.name}-{self.version}-{digest[:8]}"

    def build(self) -> Callable[[np.ndarray], LineDetection]:
        return self.factory(self.params)


def _classical(params: ClassicalParams):
    return partial(detect_line, params=params)


def _centroid(params: CentroidParams):
    return partial(detect_centroid, params=params)


_REGISTRY: dict[str, DetectorSpec] = {}


def register(spec: DetectorSpec) -> None:
    _REGISTRY[spec.name] = spec


register(DetectorSpec("classical", "11", "the thesis's ambient-light detector as a global "
                      "line extractor: per-row candidates, the cheapest path over all rows "
                      "(dynamic programming), the six special cases as checks, Gaussian "
                      "subpixel fit", ClassicalParams(), _classical))
register(DetectorSpec("centroid", "1", "baseline: grey centre of gravity above a threshold "
                      "around each row's brightest pixel (HALCON sheet-of-light, Horus)",
                      CentroidParams(), _centroid))


def detectors() -> list[DetectorSpec]:
    return list(_REGISTRY.values())


def get_detector(name: str) -> DetectorSpec:
    """A detector by name or by its full key."""
    for spec in _REGISTRY.values():
        if name in (spec.name, spec.key):
            return spec
    known = ", ".join(f"{s.name} ({s.key})" for s in _REGISTRY.values())
    raise KeyError(f"unknown detector {name!r}; known: {known}")
