"""Scaling laws M1-M4 (§4.2 of the paper): fit, predict, invert; the paper's protocol and analyses.

Notebook use::

    from e2e_scale.laws import fit
    law = fit("M2", hours, fde)
    law.params, law.predict(16384), law.invert(0.9)
"""

from e2e_scale.laws.errors import FitFailedError, LawInputError
from e2e_scale.laws.estimators import ESTIMATORS, REGISTRY, Estimator, get
from e2e_scale.laws.fitting import FitDiagnostics, FitResult, fit

__all__ = [
    "ESTIMATORS",
    "REGISTRY",
    "Estimator",
    "FitDiagnostics",
    "FitFailedError",
    "FitResult",
    "LawInputError",
    "fit",
    "get",
]
