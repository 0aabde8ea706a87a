"""Errors of the scaling-law package: user errors for the CLI (one line) and ValueErrors for notebooks."""

from __future__ import annotations

from e2e_scale.errors import UserError


class LawInputError(UserError, ValueError):
    """Points or arguments a law cannot be fitted to (too few, NaN, non-positive, unknown estimator)."""


class FitFailedError(UserError, RuntimeError):
    """No starting point converged; the message names the estimator and each start's reason."""
