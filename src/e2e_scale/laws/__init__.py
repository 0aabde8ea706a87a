"""Scaling laws M1-M4 (§5.2 of the paper): fit, predict, invert; the paper's protocol and analyses.

Notebook use::

    from e2e_scale.laws import fit
    law = fit("M2", hours, fde)
    law.params, law.predict(16384), law.invert(0.9)
    fit("select", hours, fde)   # the paper's selection over M1-M4, refitted on every point
    fit("average", hours, fde)  # M1-M4 averaged by validation error (docs/laws-averaging.md)

The names below are imported on first use, so the config schema can import :mod:`e2e_scale.laws.settings`
without loading scipy.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "FitFailedError": "e2e_scale.laws.errors",
    "LawInputError": "e2e_scale.laws.errors",
    "ESTIMATORS": "e2e_scale.laws.estimators",
    "REGISTRY": "e2e_scale.laws.estimators",
    "Estimator": "e2e_scale.laws.estimators",
    "get": "e2e_scale.laws.estimators",
    "FitDiagnostics": "e2e_scale.laws.fitting",
    "FitResult": "e2e_scale.laws.fitting",
    "fit": "e2e_scale.laws.api",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'e2e_scale.laws' has no attribute {name!r}")
