"""Settings of the fit-laws protocol: plain dataclasses, also the config schema's nodes (defaults once).

``e2e_scale.config.FitLawsConfig`` extends :class:`ProtocolSettings` with the stage's own keys (input,
grid, figures), so every protocol default lives here and only here. This module imports nothing heavy:
the config schema imports it at start-up of every stage.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from e2e_scale.fields import setting

#: fitting objectives: ``log`` squared log residuals of y (our default); ``reference`` the log residual of
#: each law's left-hand side, as Alabdulmohsin et al.'s reference code fits it (docs/fit-laws.md)
OBJECTIVES = ("log", "reference")
BOOTSTRAP_METHODS = ("pairs", "residual")
#: estimator rules: ``select`` one law by the paper's rule; ``average`` all of them (laws/averaging.py)
SELECTION_RULES = ("select", "average")
#: a ladder shorter than the selection's rungs: ``shrink`` fits all its rungs but the scored ones (at least
#: 3); ``fallback`` uses the fallback estimator without a selection
SHORT_LADDER_RULES = ("shrink", "fallback")


@dataclass
class BootstrapSpec:
    """Bootstrap of every fit: replicates (0 switches intervals off), resampling method, level, seed."""

    replicates: int = setting(1000, "count", "bootstrap replicates per fit; 0 switches intervals off")
    method: str = setting(
        "pairs", "pairs|residual", "pairs: resample fitting points; residual: resample log residuals"
    )
    level: float = setting(0.95, "fraction", "confidence level of the percentile intervals")
    seed: int = setting(0, "int", "random seed of the resampling")


@dataclass
class ProtocolSettings:
    """Knobs of the protocol; the defaults are the paper's. Rung counts index ``ladder_hours``."""

    metric: str = setting(
        "fde", "fde|ade|mr", "primary metric of selection, Table 1, 2, 4 and the extrapolation"
    )
    objective: str = setting(
        "log",
        "log|reference",
        "log: squared log residuals of the metric; reference: Alabdulmohsin et al.'s log residual of "
        "each law's left-hand side",
    )
    ladder_hours: tuple[float, ...] | None = setting(
        None,
        "h",
        "rungs the protocol counts, smallest first; null: the composed ladder's sizes (study) or every "
        "hours value of input=",
    )
    estimators: tuple[str, ...] = setting(
        ("M1", "M2", "M3", "M4"), "names", "estimators compared in the selection and the comparison figure"
    )
    selection: str = setting(
        "select",
        "select|average",
        "select: one estimator by the paper's rule; average: M1-M4 averaged, weighted by validation "
        "error (docs/laws-averaging.md)",
    )
    selection_fit_rungs: int = setting(
        6, "rungs", "first rungs of ladder_hours the selection fits on (paper: 16-512 h)"
    )
    selection_val_rungs: int = setting(
        2, "rungs", "rungs of ladder_hours after those that score the selection (paper: 1024, 2048 h)"
    )
    short_ladder: str = setting(
        "fallback",
        "fallback|shrink",
        "a ladder shorter than fit + score rungs: fallback uses fallback_estimator; shrink fits all its "
        "rungs but the scored ones (>= 3)",
    )
    tie_tolerance: float = setting(
        0.01,
        "fraction",
        "lowest validation MSE wins; estimators within this relative margin of it tie, and of those "
        "the fewest parameters win (the paper's M2 over M4)",
    )
    fallback_estimator: str = setting(
        "M2", "name", "estimator used where the selection cannot run (too few rungs, every fit failed)"
    )
    holdout_fit_rungs: int = setting(
        8, "rungs", "Table 1: rungs the chosen law is refitted on before predicting the rest"
    )
    improvements_pct: tuple[float, ...] = setting(
        (1.0, 3.0, 5.0), "%", "FDE improvements over the largest rung to price in hours"
    )
    extrapolation_base: str = setting(
        "fitted",
        "fitted|observed",
        "improvement relative to the law's FDE at the largest rung (fitted) or the observed one",
    )
    points_rungs: tuple[int, ...] = setting(
        (5, 6, 7, 8), "rungs", "appendix Table 4: numbers of first rungs M2 is fitted on"
    )
    points_estimator: str = setting("M2", "name", "estimator of the number-of-points study")
    metrics: tuple[str, ...] = setting(
        ("fde", "ade", "mr"), "names", "Table 3: metrics compared, each divided by its maximum"
    )
    metrics_scenario: str = setting("all", "scenario", "Table 3: action type whose metrics are compared")
    metrics_estimator: str = setting("M2", "name", "Table 3: estimator fitted to every metric")
    baseline_backbone: str = setting(
        "rn18", "name", "model size: the smaller backbone whose largest-rung FDE is the target"
    )
    larger_backbone: str = setting("rn50", "name", "model size: the larger backbone whose law is inverted")
    cameras_compare: tuple[int, int] = setting((1, 3), "cameras", "camera counts compared at one rung")
    cameras_rung_hours: float = setting(512.0, "h", "rung of the camera comparison (the paper's 512 h split)")
    bootstrap: BootstrapSpec = setting(BootstrapSpec, "", "")

    @classmethod
    def from_mapping(cls, node: Mapping[str, Any]) -> ProtocolSettings:
        """The protocol's fields of a config section (e.g. ``fit_laws``), canonical: other keys are ignored.

        Generic, not a per-key translator: lists become tuples, the bootstrap mapping its dataclass, names
        their canonical case (estimators upper, metrics lower).
        """
        kw: dict[str, Any] = {}
        for f in fields(cls):
            if f.name not in node:
                continue
            v = node[f.name]
            if f.name == "bootstrap":
                v = BootstrapSpec(**dict(v)) if not isinstance(v, BootstrapSpec) else v
            elif isinstance(v, list | tuple):
                v = tuple(v)
            kw[f.name] = v
        return cls(**kw).canonical()

    def canonical(self) -> ProtocolSettings:
        """A copy with names in canonical case and sequences as tuples (what the protocol compares)."""
        from dataclasses import replace

        return replace(
            self,
            metric=str(self.metric).lower(),
            objective=str(self.objective).lower(),
            selection=str(self.selection).lower(),
            short_ladder=str(self.short_ladder).lower(),
            ladder_hours=None if self.ladder_hours is None else tuple(float(h) for h in self.ladder_hours),
            estimators=tuple(str(e).upper() for e in self.estimators),
            fallback_estimator=str(self.fallback_estimator).upper(),
            points_estimator=str(self.points_estimator).upper(),
            metrics_estimator=str(self.metrics_estimator).upper(),
            metrics=tuple(str(m).lower() for m in self.metrics),
            improvements_pct=tuple(float(p) for p in self.improvements_pct),
            points_rungs=tuple(int(k) for k in self.points_rungs),
            cameras_compare=tuple(int(k) for k in self.cameras_compare),  # type: ignore[arg-type]
            baseline_backbone=str(self.baseline_backbone).lower(),
            larger_backbone=str(self.larger_backbone).lower(),
        )

    def check(self) -> None:
        """One clear error for settings the protocol cannot run with."""
        from e2e_scale.laws import estimators
        from e2e_scale.laws.errors import LawInputError

        for name in (
            *self.estimators,
            self.fallback_estimator,
            self.points_estimator,
            self.metrics_estimator,
        ):
            estimators.get(name)
        if self.selection not in SELECTION_RULES:
            raise LawInputError(f"selection={self.selection!r}: choose one of {list(SELECTION_RULES)}")
        if self.short_ladder not in SHORT_LADDER_RULES:
            raise LawInputError(
                f"short_ladder={self.short_ladder!r}: choose one of {list(SHORT_LADDER_RULES)}"
            )
        if self.objective not in OBJECTIVES:
            raise LawInputError(f"objective={self.objective!r}: choose one of {list(OBJECTIVES)}")
        if self.selection_fit_rungs < 3 or self.selection_val_rungs < 1 or self.holdout_fit_rungs < 3:
            raise LawInputError(
                "selection needs >= 3 fitting rungs and >= 1 validation rung; holdout >= 3 rungs"
            )
        if any(k < 3 for k in self.points_rungs):
            raise LawInputError(f"points_rungs {list(self.points_rungs)}: every fit needs at least 3 rungs")
        if len(self.cameras_compare) != 2:
            raise LawInputError(
                f"cameras_compare={list(self.cameras_compare)}: give two camera counts, e.g. [1, 3]"
            )
        if self.ladder_hours is not None and (
            any(h <= 0 for h in self.ladder_hours)
            or list(self.ladder_hours) != sorted(set(self.ladder_hours))
        ):
            raise LawInputError(
                f"ladder_hours={list(self.ladder_hours)}: give distinct positive hours, ascending"
            )
        if self.tie_tolerance < 0 or not 0 < self.bootstrap.level < 1:
            raise LawInputError("tie_tolerance must be >= 0 and the bootstrap level in (0, 1)")
        if self.extrapolation_base not in ("fitted", "observed"):
            raise LawInputError(f"extrapolation_base={self.extrapolation_base!r}: choose fitted or observed")
        if self.bootstrap.method not in BOOTSTRAP_METHODS or self.bootstrap.replicates < 0:
            raise LawInputError("bootstrap method must be pairs or residual, replicates >= 0")
        if any(not 0 < p < 100 for p in self.improvements_pct):
            raise LawInputError(f"improvements_pct {list(self.improvements_pct)}: each must be in (0, 100)")


def selection_rungs(settings: ProtocolSettings, ladder_size: int) -> tuple[int, int]:
    """Rungs the selection fits and scores on a ladder of ``ladder_size`` rungs: the configured counts, or
    on a shorter ladder with ``short_ladder=shrink`` every rung but the last ``selection_val_rungs`` (the
    paper's split of its 8 selection rungs into fit and score, kept where at least 3 rungs remain to fit)."""
    nf, nv = settings.selection_fit_rungs, settings.selection_val_rungs
    if ladder_size < nf + nv and settings.short_ladder == "shrink" and ladder_size - nv >= 3:
        nf = ladder_size - nv
    return nf, nv
