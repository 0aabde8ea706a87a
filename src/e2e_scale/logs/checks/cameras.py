"""Checks of cameras.parquet: every frame of the folder depends on its camera's size and calibration."""

from __future__ import annotations

import numpy as np
import pandas as pd

from e2e_scale.logs import schema
from e2e_scale.logs.checks.defects import Defect, Rows
from e2e_scale.logs.schema import CAMERAS_FILE


def check_cameras(cameras: pd.DataFrame, file: str = CAMERAS_FILE) -> list[Defect]:
    """Image sizes positive and calibration finite: every frame of the folder depends on them."""
    num = [c for c in schema.CAMERAS_TABLE.names if c != "camera" and c in cameras]
    values = {c: cameras[c].to_numpy(dtype=np.float64, na_value=np.nan) for c in num}
    bad = []
    for i in range(len(cameras)):
        b = [c for c in num if not np.isfinite(values[c][i])]
        b += [c for c in ("width", "height") if c in values and c not in b and values[c][i] <= 0]
        bad.append(b)
    return Rows(cameras, file).defects(
        np.array([bool(b) for b in bad], dtype=bool),
        "bad_camera",
        lambda i: f"camera {cameras['camera'].iat[i]!r}: bad {', '.join(bad[i])}",
    )
