"""Errors of the scaling-law package: user errors for the CLI (one line) and ValueErrors for notebooks."""

from __future__ import annotations

import math
from typing import Any

from e2e_scale.errors import UserError


class LawInputError(UserError, ValueError):
    """Points or arguments a law cannot be fitted to (too few, NaN, non-positive, unknown estimator)."""


class FitFailedError(UserError, RuntimeError):
    """No starting point converged; the message names the estimator and each start's reason."""


class StartOutcomes:
    """What became of each start of a fit: the best converged result and why the others failed."""

    def __init__(self) -> None:
        self.best: Any = None
        self.best_cost = math.inf
        self.n_ok = 0
        self.failed: list[str] = []

    def fail(self, i: int, why: str) -> None:
        self.failed.append(f"start {i}: {why}")

    def converged(self, result: Any, cost: float) -> None:
        self.n_ok += 1
        if self.best is None or cost < self.best_cost:
            self.best, self.best_cost = result, float(cost)

    def best_or_raise(self, what: str, n_starts: int) -> Any:
        """The best converged result; :class:`FitFailedError` naming the first reasons when none is."""
        if self.best is None:
            more = "; ..." if len(self.failed) > 3 else ""
            raise FitFailedError(
                f"{what} did not converge from any of {n_starts} starts ({'; '.join(self.failed[:3])}{more})"
            )
        return self.best
