"""``stereolaser.product/1``: a product's limits, read from TOML.

``parse_product`` turns the TOML document (a dict from ``tomllib``) into a
typed, validated ``ProductSpec``; ``loads_product`` parses TOML text. Neither
opens a file: the caller names the source for errors. ``default_product``
reads a spec shipped with the package (``schemas/products/<name>.toml``).
Lengths in mm, angles in deg.
"""
from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

from schemas.errors import SchemaError

PRODUCT_FORMAT = "stereolaser.product/1"
DEFECT_KINDS = ("dent", "bump", "scratch")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")


@dataclass(frozen=True)
class Limit:
    """A nominal value and its symmetric tolerance (mm)."""

    nominal_mm: float
    tolerance_mm: float

    def holds(self, value_mm: float) -> bool:
        return math.isfinite(value_mm) and abs(value_mm - self.nominal_mm) <= self.tolerance_mm


@dataclass(frozen=True)
class DefectRule:
    """The rule for one kind of defect.

    A defect of at least ``min_length_mm`` by ``min_width_mm`` whose depth
    exceeds ``max_depth_mm`` in size (mm) fails the part; smaller ones are
    ignored.
    """

    max_depth_mm: float
    min_length_mm: float = 0.0
    min_width_mm: float = 0.0


@dataclass(frozen=True)
class NominalHoleSpec:
    """A hole of the golden part (deg, mm; diameter optional)."""

    angle_deg: float
    z_mm: float
    diameter_mm: float | None = None


@dataclass(frozen=True)
class HoleRules:
    """Hole tolerances (mm) and the most missing and extra holes allowed."""

    position_tol_mm: float = 2.0
    diameter_tol_mm: float = 0.3
    max_missing: int = 0
    max_extra: int = 0
    nominal: tuple[NominalHoleSpec, ...] = ()
    #: False where the rig cannot resolve ``diameter_tol_mm`` (the demo
    #: rig's pixel is 0.39 mm): hole diameters are then not judged.
    judge_diameter: bool = True


@dataclass(frozen=True)
class ProductSpec:
    """A product's limits.

    Attributes
    ----------
    name:
        The product key, as in a scan manifest's ``product``.
    diameter, height:
        Nominal and tolerance (mm).
    roundness_max_mm:
        Greatest minimum-zone roundness of any band (mm).
    band_z_mm, band_width_mm:
        Height bands (mm) where the form is measured.
    defects:
        The rule for each kind (``dent``, ``bump``, ``scratch``).
    holes:
        Hole tolerances and the golden part's holes.
    source:
        Where the spec was read from.
    description:
        What the spec is for and what it leaves unjudged (shown by ``demo``).
    """

    name: str
    diameter: Limit
    height: Limit
    roundness_max_mm: float
    band_z_mm: tuple[float, ...]
    band_width_mm: float
    defects: dict[str, DefectRule]
    holes: HoleRules = HoleRules()
    source: str = field(default="", compare=False)
    description: str = ""


def _table(obj: dict, key: str, source: str, path: str, required: bool = True) -> dict:
    full = f"{path}.{key}" if path else key
    if key not in obj:
        if required:
            raise SchemaError(source, full, "missing")
        return {}
    if not isinstance(obj[key], dict):
        raise SchemaError(source, full, "expected a table")
    return obj[key]


def _number(obj: dict, key: str, source: str, path: str, default: Any = None,
            minimum: float | None = 0.0, strict: bool = False) -> float:
    full = f"{path}.{key}" if path else key
    if key not in obj:
        if default is None:
            raise SchemaError(source, full, "missing")
        return float(default)
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise SchemaError(source, full, f"expected a finite number, got {v!r}")
    if minimum is not None and (v <= minimum if strict else v < minimum):
        raise SchemaError(source, full, f"must be {'>' if strict else '>='} {minimum:g}, got {v}")
    return float(v)


def _integer(obj: dict, key: str, source: str, path: str, default: int) -> int:
    full = f"{path}.{key}"
    v = obj.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise SchemaError(source, full, f"expected a non-negative integer, got {v!r}")
    return v


def _unknown(obj: dict, allowed: set[str], source: str, path: str) -> None:
    extra = sorted(set(obj) - allowed)
    if extra:
        where = f"{path}.{extra[0]}" if path else extra[0]
        raise SchemaError(source, where, "unknown field")


def parse_product(doc: dict, source: str) -> ProductSpec:
    """A validated product spec from a TOML document.

    Parameters
    ----------
    doc:
        The document, as ``tomllib`` returns it.
    source:
        Where it came from (a file name), for errors.

    Raises
    ------
    SchemaError
        Naming ``source`` and the dotted field that is wrong.
    """
    if not isinstance(doc, dict):
        raise SchemaError(source, "", "expected a table")
    _unknown(doc, {"format", "name", "description", "diameter", "height", "roundness", "form",
                   "defects", "holes"}, source, "")
    if doc.get("format") != PRODUCT_FORMAT:
        raise SchemaError(source, "format", f"expected {PRODUCT_FORMAT!r}, "
                                            f"got {doc.get('format')!r}")
    name = doc.get("name")
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise SchemaError(source, "name", f"expected an identifier, got {name!r}")
    limits = {}
    for key in ("diameter", "height"):
        t = _table(doc, key, source, "")
        _unknown(t, {"nominal_mm", "tolerance_mm"}, source, key)
        limits[key] = Limit(_number(t, "nominal_mm", source, key, strict=True),
                            _number(t, "tolerance_mm", source, key))
    rnd = _table(doc, "roundness", source, "")
    _unknown(rnd, {"max_mm"}, source, "roundness")
    roundness = _number(rnd, "max_mm", source, "roundness")
    form = _table(doc, "form", source, "", required=False)
    _unknown(form, {"band_z_mm", "band_width_mm"}, source, "form")
    bands = form.get("band_z_mm", [])
    if not isinstance(bands, list):
        raise SchemaError(source, "form.band_z_mm", "expected a list of numbers")
    band_z = tuple(_number({"v": b}, "v", source, f"form.band_z_mm[{i}]", minimum=None)
                   for i, b in enumerate(bands))
    band_width = _number(form, "band_width_mm", source, "form", default=2.0, strict=True)
    dtab = _table(doc, "defects", source, "")
    _unknown(dtab, set(DEFECT_KINDS), source, "defects")
    rules = {}
    for kind in DEFECT_KINDS:
        path = f"defects.{kind}"
        t = _table(dtab, kind, source, "defects")
        _unknown(t, {"max_depth_mm", "min_length_mm", "min_width_mm"}, source, path)
        rules[kind] = DefectRule(_number(t, "max_depth_mm", source, path),
                                 _number(t, "min_length_mm", source, path, default=0.0),
                                 _number(t, "min_width_mm", source, path, default=0.0))
    htab = _table(doc, "holes", source, "", required=False)
    _unknown(htab, {"position_tol_mm", "diameter_tol_mm", "max_missing", "max_extra",
                    "nominal", "judge_diameter"}, source, "holes")
    judge_diameter = htab.get("judge_diameter", True)
    if not isinstance(judge_diameter, bool):
        raise SchemaError(source, "holes.judge_diameter", f"expected true or false, "
                                                          f"got {judge_diameter!r}")
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise SchemaError(source, "description", f"expected a string, got {description!r}")
    nominal_list = htab.get("nominal", [])
    if not isinstance(nominal_list, list):
        raise SchemaError(source, "holes.nominal", "expected an array of tables")
    nominal = []
    for i, h in enumerate(nominal_list):
        path = f"holes.nominal[{i}]"
        if not isinstance(h, dict):
            raise SchemaError(source, path, "expected a table")
        _unknown(h, {"angle_deg", "z_mm", "diameter_mm"}, source, path)
        d = h.get("diameter_mm")
        nominal.append(NominalHoleSpec(
            _number(h, "angle_deg", source, path, minimum=None),
            _number(h, "z_mm", source, path, minimum=None),
            None if d is None else _number(h, "diameter_mm", source, path, strict=True)))
    holes = HoleRules(
        position_tol_mm=_number(htab, "position_tol_mm", source, "holes", default=2.0),
        diameter_tol_mm=_number(htab, "diameter_tol_mm", source, "holes", default=0.3),
        max_missing=_integer(htab, "max_missing", source, "holes", 0),
        max_extra=_integer(htab, "max_extra", source, "holes", 0),
        nominal=tuple(nominal), judge_diameter=judge_diameter)
    return ProductSpec(name=name, diameter=limits["diameter"], height=limits["height"],
                       roundness_max_mm=roundness, band_z_mm=band_z, band_width_mm=band_width,
                       defects=rules, holes=holes, source=str(source),
                       description=" ".join(description.split()))


def loads_product(text: str, source: str) -> ProductSpec:
    """A validated product spec from TOML text; ``source`` names it in errors."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SchemaError(source, "", f"not valid TOML: {e}") from e
    return parse_product(doc, source)


def default_product(name: str = "drum") -> ProductSpec:
    """A spec shipped with the package, ``schemas/products/<name>.toml``."""
    if not _NAME.fullmatch(name):
        raise ValueError(f"not a product name: {name!r}")
    ref = resources.files("schemas").joinpath("products", f"{name}.toml")
    if not ref.is_file():
        raise FileNotFoundError(f"no shipped product spec named {name!r} ({ref})")
    return loads_product(ref.read_text(encoding="utf-8"), f"schemas/products/{name}.toml")
