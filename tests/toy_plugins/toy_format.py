"""A toy import format (``format=toy``): one JSON file per drive, ``{"lat", "lon", "speed_mps", "seconds"}``,
driven due north at a constant speed. One module: its settings dataclass and its ``FORMAT`` line; a package
offers it with ``[project.entry-points."e2e_scale.formats"] toy = "toy_format"``."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from e2e_scale.errors import UserError
from e2e_scale.importers.base import Converted, Format, Session, Unit
from e2e_scale.importers.tracks import geodetic_track

M_PER_DEG_LAT = 111_195.0  # one degree of latitude [m]


@dataclass
class ToyFormat(Format):
    """Toy drives (one JSON file each): straight north at a constant speed, no map, no cameras."""

    _target_: str = "toy_format.ToyFormat"
    name: str = "toy"
    license: str = "made up for a test"
    rate_hz: float = 10.0  # rate the states are resampled to [Hz]

    def check(self) -> None:
        if self.rate_hz <= 0:
            raise UserError(f"format.rate_hz={self.rate_hz}: need > 0 [Hz]")

    def units(self, source: Path) -> list[Unit]:
        files = sorted(source.glob("*.json"))
        if not files:
            raise UserError(f"import format=toy: no *.json drive in {source}")
        return [Unit(id=p.stem, path=p.name, weight=1.0, key="toy") for p in files]

    def convert(self, source: Path, unit: Unit) -> Converted:
        drive = json.loads((source / unit.path).read_text())
        t = np.arange(0.0, float(drive["seconds"]) + 1e-9, 1.0)  # a 1 Hz fix
        lat = float(drive["lat"]) + t * float(drive["speed_mps"]) / M_PER_DEG_LAT
        lon = np.full_like(t, float(drive["lon"]))
        track, glat, glon = geodetic_track(t, lat, lon, None, None, self.rate_hz)
        return Converted(sessions=[Session(session_id=unit.id, track=track, lat=glat, lon=glon)])


FORMAT = ToyFormat  # offered as format=toy
