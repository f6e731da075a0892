"""Vehicle profiles: how big a landing site a VTOL aircraft needs, and how steep it may be.

A site must hold the aircraft's clear area: the heliport convention (ICAO Annex 14 Vol II) sizes
the final-approach and take-off area (FATO) at about 1.5 D, D being the overall length with the
rotors turning (sensors-and-ground-truth.md §3.2). lzbench reads that clear area as a disc of
diameter `clear_factor * length_m` around the touchdown point.

Built-in profiles (overall dimensions, rotors included):

- ``m600``: DJI Matrice 600-class hexacopter, the Holyrood-Paradise vehicle. D = 1.67 m
  (DJI's 1668 x 1518 x 727 mm, arms and propellers unfolded; §3.2 quotes "about 1.7 m").
- ``m300``: DJI Matrice 300 RTK-class quadrotor, the MARS-LVIG / HKairport-AMtown vehicle.
  D = 1.43 m: the 895 mm diagonal wheelbase plus one 21-inch (533 mm) propeller (DJI's
  specification; §3.2 gives no figure for it).
- ``bell412``: Bell 412-class helicopter, the Lighthouse-Bell412 vehicle. D = 17.1 m, the
  overall length with rotors turning (main rotor 14.0 m; §3.2: "D about 17 m").

Slope limits: typical helicopter slope-landing limits are 5-10 degrees (§3.2) and the paper's
tuned heuristic slopes are 4-8 degrees (Table II); the profiles take 5 degrees, Scherer's default,
the conservative end. Multirotor makers publish no limit, so they take the same.

User-defined vehicles come from a spec ``name=heli,length=12.5,slope=6[,clear=1.5]`` or a YAML
file (a mapping ``name: {length: ..., slope: ..., clear_factor: ...}``, or one such record with a
``name`` key); `get_vehicle` accepts a built-in name, a spec, ``FILE.yaml`` or ``FILE.yaml:NAME``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import yaml

from lzbench.errors import DataError, UnknownNameError

HELIPORT_CLEAR_FACTOR = 1.5  # FATO of about 1.5 D


@dataclass(frozen=True)
class Vehicle:
    """A VTOL aircraft as site selection sees it.

    length_m: overall length D with rotors turning.  clear_factor: the clear area's diameter in
    units of D (1.5, the heliport FATO).  max_slope_deg: the steepest ground it may land on.
    """

    name: str
    length_m: float
    clear_factor: float = HELIPORT_CLEAR_FACTOR
    max_slope_deg: float = 5.0
    description: str = ""

    def __post_init__(self) -> None:
        for field_name in ("length_m", "clear_factor"):
            value = getattr(self, field_name)
            if not (math.isfinite(value) and value > 0):
                raise DataError(None, f"vehicle {self.name!r}: {field_name} must be positive, got {value}")
        if not (math.isfinite(self.max_slope_deg) and 0 < self.max_slope_deg < 90):
            raise DataError(None, f"vehicle {self.name!r}: max_slope_deg must be in (0, 90), got {self.max_slope_deg}")

    @property
    def clear_m(self) -> float:
        """Diameter of the clear area that must be all landing zone."""
        return self.clear_factor * self.length_m

    @property
    def clear_radius_m(self) -> float:
        return self.clear_m / 2.0

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "clear_m": self.clear_m}


VEHICLES: dict[str, Vehicle] = {
    "m600": Vehicle("m600", 1.67, max_slope_deg=5.0, description="DJI Matrice 600-class hexacopter (1668 mm overall)"),
    "m300": Vehicle(
        "m300",
        1.43,
        max_slope_deg=5.0,
        description="DJI Matrice 300 RTK-class quadrotor (895 mm wheelbase + 533 mm propeller)",
    ),
    "bell412": Vehicle(
        "bell412", 17.1, max_slope_deg=5.0, description="Bell 412-class helicopter (17.1 m overall, rotors turning)"
    ),
}

# Keys accepted in specs and YAML records, and the Vehicle field each one sets.
_KEYS = {
    "name": "name",
    "length": "length_m",
    "length_m": "length_m",
    "d": "length_m",
    "slope": "max_slope_deg",
    "max_slope": "max_slope_deg",
    "max_slope_deg": "max_slope_deg",
    "clear": "clear_factor",
    "clear_factor": "clear_factor",
    "description": "description",
}


def _vehicle_from_record(record: dict[str, Any], source: str | Path | None, default_name: str = "") -> Vehicle:
    kw: dict[str, Any] = {}
    for key, value in record.items():
        field_name = _KEYS.get(str(key).strip().lower())
        if field_name is None:
            raise DataError(source, f"unknown vehicle key {key!r}; known: {', '.join(sorted(_KEYS))}")
        kw[field_name] = value
    kw.setdefault("name", default_name)
    if not kw["name"]:
        raise DataError(source, "a vehicle needs a name")
    if "length_m" not in kw:
        raise DataError(source, f"vehicle {kw['name']!r} needs a length (overall length D in metres)")
    try:
        for field_name in ("length_m", "clear_factor", "max_slope_deg"):
            if field_name in kw:
                kw[field_name] = float(kw[field_name])
    except (TypeError, ValueError) as exc:
        raise DataError(source, f"vehicle {kw['name']!r}: not a number ({exc})") from exc
    kw["name"] = str(kw["name"])
    try:
        return Vehicle(**kw)
    except DataError as exc:
        raise DataError(source, exc.problem) from exc


def parse_vehicle_spec(spec: str) -> Vehicle:
    """A vehicle from ``name=heli,length=12.5,slope=6[,clear=1.5]`` (slope defaults to 5 degrees)."""
    record: dict[str, str] = {}
    for part in spec.split(","):
        if not part.strip():
            continue
        key, sep, value = part.partition("=")
        if not sep:
            raise DataError(None, f"vehicle spec {spec!r}: {part!r} is not key=value")
        record[key.strip()] = value.strip()
    return _vehicle_from_record(record, None, default_name="custom")


def load_vehicles(path: str | Path) -> dict[str, Vehicle]:
    """Vehicles from a YAML file: ``{name: {length: .., slope: ..}, ...}`` or one record with a name."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise DataError(path, f"cannot read vehicle YAML: {exc}") from exc
    if not isinstance(data, dict) or not data:
        raise DataError(path, "vehicle YAML must be a mapping of name -> {length, slope, clear_factor}")
    if "length" in data or "length_m" in data:  # a single record
        vehicle = _vehicle_from_record(data, path, default_name=path.stem)
        return {vehicle.name: vehicle}
    out = {}
    for name, record in data.items():
        if not isinstance(record, dict):
            raise DataError(path, f"vehicle {name!r}: expected a mapping, got {type(record).__name__}")
        out[str(name)] = _vehicle_from_record({**record, "name": record.get("name", name)}, path)
    return out


def get_vehicle(name: str | Vehicle) -> Vehicle:
    """A built-in name, a ``key=value`` spec, ``FILE.yaml`` (one vehicle) or ``FILE.yaml:NAME``."""
    if isinstance(name, Vehicle):
        return name
    text = str(name).strip()
    if text in VEHICLES:
        return VEHICLES[text]
    if "=" in text:
        return parse_vehicle_spec(text)
    file_part, _, wanted = text.rpartition(":") if ":" in text and not Path(text).exists() else (text, "", "")
    if file_part.lower().endswith((".yaml", ".yml")) or Path(file_part).is_file():
        found = load_vehicles(file_part)
        if wanted:
            if wanted not in found:
                raise UnknownNameError("vehicle", wanted, sorted(found))
            return found[wanted]
        if len(found) != 1:
            raise DataError(
                file_part, f"holds {len(found)} vehicles ({', '.join(sorted(found))}); name one as {file_part}:NAME"
            )
        return next(iter(found.values()))
    raise UnknownNameError("vehicle", text, sorted(VEHICLES))
