"""The public ``fit``: one scaling law (M1-M4, :func:`e2e_scale.laws.fitting.fit`) or a rule over them
(``select``: the paper's selection; ``average``: the laws weighted by their validation error,
:func:`e2e_scale.laws.averaging.fit_rule`). Both return a ``FitResult`` with ``predict`` and ``invert``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from e2e_scale.laws import estimators, fitting
from e2e_scale.laws.averaging import fit_rule
from e2e_scale.laws.estimators import Estimator
from e2e_scale.laws.fitting import FitResult
from e2e_scale.laws.settings import SELECTION_RULES


def fit(
    estimator: str | Estimator,
    x: Any,
    y: Any,
    *,
    candidates: Sequence[str] = estimators.ESTIMATORS,
    val_points: int = 2,
    tie_tolerance: float = 0.01,
    **options: Any,
) -> FitResult:
    """``estimator`` is a law (``"M1"`` .. ``"M4"``; ``options`` go to its fit) or a rule: ``"select"`` (the
    ``candidates`` fitted on all but the last ``val_points`` points and scored on those, the winner under
    ``tie_tolerance`` refitted on all) or ``"average"`` (every candidate refitted on all points, averaged in
    log space with Akaike-style weights from rolling-origin validation scores).

    >>> from e2e_scale.laws import fit
    >>> law = fit("M2", [16, 32, 64, 128, 256, 512], [1.5, 1.3, 1.15, 1.05, 0.98, 0.93])
    >>> law.params, law.predict(4096), law.invert(0.9)  # doctest: +SKIP
    """
    if isinstance(estimator, str) and estimator.lower() in SELECTION_RULES:
        return fit_rule(
            estimator.lower(),
            x,
            y,
            candidates=candidates,
            val_points=val_points,
            tie_tolerance=tie_tolerance,
            objective=options.get("objective", "log"),
            weights=options.get("weights"),
        )
    return fitting.fit(estimator, x, y, **options)
