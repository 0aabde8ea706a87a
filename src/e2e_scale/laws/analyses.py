"""The paper's protocol (§4.2) and every analysis of §5.2 and appendices C-E, on curves in memory.

Steps, per (backbone, cameras) group, on the primary metric (FDE):

1. selection: all estimators fitted on the first 6 rungs, scored on the next 2 (MSE of FDE; RMSLE too),
   ties within a relative tolerance going to the estimator with fewer parameters (the paper's Occam rule);
2. Table 1: the chosen estimator refitted on the first 8 rungs predicts the hours needed to reach the FDE
   observed at every later rung;
3. Table 2: the chosen estimators fitted on all rungs of each action type's FDE divided by its maximum;
4. Table 3: ADE, FDE and MR@2m each divided by its maximum and fitted with M2;
5. extrapolation: extra hours for a 1/3/5 % FDE improvement over the largest rung;
6. number of points (appendix Table 5): M2 on the first 5-8 rungs, extrapolation loss on the rest;
7. model size (hours the larger backbone needs for the baseline's FDE at its largest rung) and cameras
   (FDE with one vs three cameras at a rung);
8. estimator comparison: all four fitted on the full ladder;
9. bootstrap intervals on every parameter and hours prediction.

A step that needs more rungs than a curve has is skipped with its reason; nothing is extrapolated from
points that are not there.
"""

from __future__ import annotations

import logging
import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from e2e_scale.laws import estimators
from e2e_scale.laws.bootstrap import BootstrapFit, BootstrapSpec, bootstrap_fit, interval
from e2e_scale.laws.data import Curve, scenario_sort_key
from e2e_scale.laws.errors import FitFailedError, LawInputError
from e2e_scale.laws.estimators import ESTIMATORS
from e2e_scale.laws.fitting import FitResult, fit

log = logging.getLogger(__name__)

PARAM_ORDER = ("beta", "c", "eps_inf", "gamma", "eps_0", "alpha")


@dataclass(frozen=True)
class ProtocolSettings:
    """Knobs of the protocol; the defaults are the paper's."""

    metric: str = "fde"
    estimators: tuple[str, ...] = ESTIMATORS
    selection_fit_rungs: int = 6
    selection_val_rungs: int = 2
    tie_tolerance: float = 0.1
    fallback_estimator: str = "M2"
    holdout_fit_rungs: int = 8
    improvements_pct: tuple[float, ...] = (1.0, 3.0, 5.0)
    extrapolation_base: str = "fitted"
    points_rungs: tuple[int, ...] = (5, 6, 7, 8)
    points_estimator: str = "M2"
    metrics: tuple[str, ...] = ("fde", "ade", "mr")
    metrics_scenario: str = "all"
    metrics_estimator: str = "M2"
    baseline_backbone: str = "rn18"
    larger_backbone: str = "rn50"
    cameras_compare: tuple[int, int] = (1, 3)
    cameras_rung_hours: float = 512.0
    bootstrap: BootstrapSpec = field(default_factory=BootstrapSpec)

    def check(self) -> None:
        for name in (
            *self.estimators,
            self.fallback_estimator,
            self.points_estimator,
            self.metrics_estimator,
        ):
            estimators.get(name)
        if self.selection_fit_rungs < 3 or self.selection_val_rungs < 1 or self.holdout_fit_rungs < 3:
            raise LawInputError(
                "selection needs >= 3 fitting rungs and >= 1 validation rung; holdout >= 3 rungs"
            )
        if any(k < 3 for k in self.points_rungs):
            raise LawInputError(f"points_rungs {list(self.points_rungs)}: every fit needs at least 3 rungs")
        if self.tie_tolerance < 0 or not 0 < self.bootstrap.level < 1:
            raise LawInputError("tie_tolerance must be >= 0 and the bootstrap level in (0, 1)")
        if self.extrapolation_base not in ("fitted", "observed"):
            raise LawInputError(f"extrapolation_base={self.extrapolation_base!r}: choose fitted or observed")
        if self.bootstrap.method not in ("pairs", "residual") or self.bootstrap.replicates < 0:
            raise LawInputError("bootstrap method must be pairs or residual, replicates >= 0")
        if any(not 0 < p < 100 for p in self.improvements_pct):
            raise LawInputError(f"improvements_pct {list(self.improvements_pct)}: each must be in (0, 100)")


@dataclass
class Analysis:
    """Everything the protocol produced: tables, what was skipped and why, warnings, data for figures."""

    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    skipped: list[dict[str, str]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    plots: dict[str, dict[str, Any]] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)


def group_label(backbone: str, cameras: int) -> str:
    return f"{backbone}-{cameras}cam"


class _Runner:
    """One run of the protocol; holds the shared state (settings, bootstrap stream, notes)."""

    def __init__(self, curves: dict[tuple, Curve], settings: ProtocolSettings, progress: bool) -> None:
        settings.check()
        self.curves = curves
        self.s = settings
        self.level = settings.bootstrap.level
        self.out = Analysis()
        self.progress = progress
        self.bar: tqdm | None = None

    # ---- small helpers -------------------------------------------------------------------------------------
    def skip(self, step: str, where: str, reason: str) -> None:
        self.out.skipped.append({"step": step, "where": where, "reason": reason})
        log.info("skipped %s for %s: %s", step, where, reason)

    def warn(self, line: str) -> None:
        self.out.warnings.append(line)
        log.warning("%s", line)

    def try_fit(self, est: str, x: np.ndarray, y: np.ndarray, where: str) -> tuple[FitResult | None, str]:
        try:
            res = fit(est, x, y)
        except (FitFailedError, LawInputError) as err:
            return None, str(err)
        if res.diagnostics.duplicates_averaged:
            self.warn(f"{where}: duplicate hours averaged: {res.diagnostics.duplicates_averaged}")
        return res, ""

    def boot(self, res: FitResult, per_seed: np.ndarray, tag: str) -> BootstrapFit | None:
        spec = self.s.bootstrap
        if spec.replicates <= 0:
            return None
        rng = np.random.default_rng([spec.seed, zlib.crc32(tag.encode())])
        bf = bootstrap_fit(res, per_seed, spec, rng)
        if self.bar is not None:
            self.bar.update()
        if bf.n_ok < 0.5 * spec.replicates:
            self.out.notes.append(f"{tag}: only {bf.n_ok} of {spec.replicates} bootstrap refits converged")
        return bf

    def param_cols(self, res: FitResult, bf: BootstrapFit | None) -> dict[str, float]:
        row: dict[str, float] = {}
        pb = bf.params() if bf is not None else {}
        params = res.params
        for k in PARAM_ORDER:
            if k not in params:
                continue
            row[k] = params[k]
            lo, hi = interval(pb[k], self.level) if k in pb else (np.nan, np.nan)
            row[f"{k}_lo"], row[f"{k}_hi"] = lo, hi
        return row

    def hours_ci(self, samples: np.ndarray | None, what: str) -> dict[str, float]:
        """CI columns for hours samples, with a note when the interval is unbounded."""
        if samples is None or samples.size == 0:
            return {"lo": np.nan, "hi": np.nan, "unreachable_share": np.nan}
        lo, hi = interval(samples, self.level)
        share = float(np.mean(~np.isfinite(samples)))
        if not np.isfinite(hi):
            self.out.notes.append(
                f"{what}: the {self.level:.0%} interval is unbounded above; "
                f"{share:.0%} of bootstrap replicates find the target unreachable"
            )
        return {"lo": lo, "hi": hi, "unreachable_share": share}

    def flag_rising(self, res: FitResult, where: str) -> None:
        if res.diagnostics.rising:
            self.warn(
                f"{where}: the curve rises with data; fitted anyway, but a falling law cannot describe "
                "it and its predictions are not meaningful"
            )

    # ---- the protocol ------------------------------------------------------------------------------------
    def groups(self) -> list[tuple[str, int]]:
        return sorted({(b, k) for (m, _s, b, k) in self.curves if m == self.s.metric})

    def scen_curves(self, backbone: str, cameras: int, metric: str | None = None) -> dict[str, Curve]:
        metric = metric or self.s.metric
        found = {
            s: c for (m, s, b, k), c in self.curves.items() if m == metric and b == backbone and k == cameras
        }
        return {s: found[s] for s in sorted(found, key=scenario_sort_key)}

    def run(self) -> Analysis:
        groups = self.groups()
        if not groups:
            raise LawInputError(
                f"no '{self.s.metric}' curve in the input (metrics present: "
                f"{sorted({k[0] for k in self.curves})})"
            )
        n_boot_tasks = self._count_boot_tasks(groups)
        if self.progress and self.s.bootstrap.replicates > 0:
            self.bar = tqdm(total=n_boot_tasks, desc="bootstrap fits", unit="fit")
        rows: dict[str, list[dict]] = {
            k: []
            for k in (
                "selection",
                "table1",
                "table2",
                "table3",
                "extrapolation",
                "points",
                "comparison",
                "model_size",
                "cameras",
            )
        }
        table2_fits: dict[tuple[str, int, str], tuple[FitResult, BootstrapFit | None, float, Curve]] = {}
        summary_groups: dict[str, Any] = {}
        for backbone, cameras in groups:
            g = group_label(backbone, cameras)
            curves = self.scen_curves(backbone, cameras)
            plots: dict[str, Any] = {"scenarios": [], "metrics": [], "points": {}, "comparison": {}}
            chosen = {sc: self.select(g, c, rows["selection"]) for sc, c in curves.items()}
            for sc, c in curves.items():
                self.compare(g, c, rows["comparison"], plots)
                self.holdout(g, c, chosen[sc], rows["table1"])
                fitted = self.all_rungs(g, c, chosen[sc], rows["table2"], plots)
                if fitted is not None:
                    table2_fits[(backbone, cameras, sc)] = (*fitted, c)
                    self.extrapolate(g, c, *fitted, rows["extrapolation"])
                self.points(g, c, rows["points"], plots)
            self.metrics(backbone, cameras, rows["table3"], plots)
            self.out.plots[g] = plots
            summary_groups[g] = {
                "rungs": {sc: c.n for sc, c in curves.items()},
                "chosen_estimator": chosen,
                "extrapolation_extra_hours": {
                    sc: {
                        f"{r['improvement_pct']:g}%": {
                            "hours": _json_hours(r["extra_hours"]),
                            "ci": [_json_hours(r["lo"]), _json_hours(r["hi"])],
                        }
                        for r in rows["extrapolation"]
                        if r["group"] == g and r["scenario"] == sc
                    }
                    for sc in curves
                },
            }
        self.model_size(table2_fits, rows["model_size"])
        self.camera_counts(rows["cameras"])
        if self.bar is not None:
            self.bar.close()
        for name, rs in rows.items():
            self.out.tables[name] = pd.DataFrame(rs)
        self.out.summary = {
            "groups": summary_groups,
            "model_size_reduction_pct": {
                f"{r['group']}/{r['scenario']}": {
                    "pct": r["reduction_pct"],
                    "ci": [r["reduction_lo"], r["reduction_hi"]],
                }
                for r in rows["model_size"]
            },
            "skipped_steps": len(self.out.skipped),
            "bootstrap": {
                "replicates": self.s.bootstrap.replicates,
                "method": self.s.bootstrap.method,
                "level": self.level,
            },
        }
        return self.out

    def _count_boot_tasks(self, groups: list[tuple[str, int]]) -> int:
        n = 0
        for b, k in groups:
            for c in self.scen_curves(b, k).values():
                n += 1 + (c.n > self.s.holdout_fit_rungs) + sum(kk < c.n for kk in self.s.points_rungs)
            sc = self.s.metrics_scenario
            n += sum((m, sc, b, k) in self.curves for m in self.s.metrics)
        return n

    # step 1
    def select(self, g: str, c: Curve, rows: list[dict]) -> str:
        s = self.s
        fb = estimators.get(s.fallback_estimator).name
        nf, nv = s.selection_fit_rungs, s.selection_val_rungs
        where = f"{g}/{c.scenario}"
        if c.n < nf + nv:
            self.skip(
                "selection",
                where,
                f"needs {nf + nv} rungs ({nf} to fit, {nv} to score), has {c.n}; "
                f"using the fallback estimator {fb}",
            )
            return fb
        x_fit, y_fit = c.hours[:nf], c.values[:nf]
        x_val, y_val = c.hours[nf : nf + nv], c.values[nf : nf + nv]
        scored = []
        for name in s.estimators:
            est = estimators.get(name)
            row = {
                "group": g,
                "scenario": c.scenario,
                "estimator": est.name,
                "n_params": est.n_params,
                "fit_hours": f"{x_fit[0]:g}-{x_fit[-1]:g}",
                "val_hours": f"{x_val[0]:g}-{x_val[-1]:g}",
                "mse_val": np.nan,
                "rmsle_val": np.nan,
                "rmsle_fit": np.nan,
                "chosen": False,
                "status": "ok",
            }
            res, err = self.try_fit(est.name, x_fit, y_fit, where)
            if res is None:
                row["status"] = f"failed: {err}"
                self.warn(f"selection {where}: {err}")
            else:
                pred = np.asarray(res.predict(x_val))
                row["mse_val"] = float(np.mean((pred - y_val) ** 2))
                row["rmsle_val"] = float(np.sqrt(np.mean(np.log(pred / y_val) ** 2)))
                row["rmsle_fit"] = res.diagnostics.rmsle
                if res.diagnostics.rising:
                    row["status"] = "ok (curve rises with data)"
                scored.append(row)
            rows.append(row)
        if not scored:
            self.skip("selection", where, f"every estimator failed to converge; using the fallback {fb}")
            return fb
        best = min(r["mse_val"] for r in scored)
        tied = [r for r in scored if r["mse_val"] <= best * (1.0 + s.tie_tolerance) + 1e-15]
        pick = min(tied, key=lambda r: (r["n_params"], r["mse_val"]))
        pick["chosen"] = True
        return str(pick["estimator"])

    # step 8
    def compare(self, g: str, c: Curve, rows: list[dict], plots: dict) -> None:
        fits = {}
        for name in self.s.estimators:
            est = estimators.get(name)
            res, err = self.try_fit(est.name, c.hours, c.values, f"{g}/{c.scenario}")
            row: dict[str, Any] = {"group": g, "scenario": c.scenario, "estimator": est.name, "n_rungs": c.n}
            if res is None:
                row["status"] = f"failed: {err}"
                self.warn(f"comparison {g}/{c.scenario}: {err}")
            else:
                fits[est.name] = res
                row.update({k: v for k, v in res.params.items()})
                row.update(
                    {
                        "rmsle": res.diagnostics.rmsle,
                        "mse": res.diagnostics.mse,
                        "status": "ok",
                        "converged": f"{res.diagnostics.n_converged}/{res.diagnostics.n_polished} of "
                        f"{res.diagnostics.n_starts} starts",
                    }
                )
            rows.append(row)
        plots["comparison"][c.scenario] = (c, fits)

    # step 2
    def holdout(self, g: str, c: Curve, chosen: str, rows: list[dict]) -> None:
        k = self.s.holdout_fit_rungs
        where = f"{g}/{c.scenario}"
        if c.n <= k:
            self.skip(
                "table1", where, f"needs more than {k} rungs ({k} to fit, at least one to predict), has {c.n}"
            )
            return
        res, err = self.try_fit(chosen, c.hours[:k], c.values[:k], where)
        if res is None:
            self.skip("table1", where, f"{chosen} failed on the first {k} rungs: {err}")
            return
        bf = self.boot(res, c.per_seed[:, :k], f"table1/{where}")
        for j in range(k, c.n):
            target, actual = float(c.values[j]), float(c.hours[j])
            pred = float(res.invert(target))
            samples = res.estimator.invert(bf.good, np.array([target]))[:, 0] if bf is not None else None
            ci = self.hours_ci(samples, f"Table 1 {where} target {target:.4g}")
            direction = (
                "unreachable"
                if not np.isfinite(pred)
                else "↓ optimistic"
                if pred < actual
                else "↑ pessimistic"
            )
            rows.append(
                {
                    "group": g,
                    "scenario": c.scenario,
                    "estimator": chosen,
                    "fit_rungs": k,
                    "target": target,
                    "actual_hours": actual,
                    "pred_hours": pred,
                    "pred_lo": ci["lo"],
                    "pred_hi": ci["hi"],
                    "direction": direction,
                    "unreachable_share": ci["unreachable_share"],
                }
            )

    # step 3
    def all_rungs(
        self, g: str, c: Curve, chosen: str, rows: list[dict], plots: dict
    ) -> tuple[FitResult, BootstrapFit | None, float] | None:
        where = f"{g}/{c.scenario}"
        norm = float(np.max(c.values))
        res, err = self.try_fit(chosen, c.hours, c.values / norm, where)
        if res is None:
            self.skip("table2", where, f"{chosen} failed on all rungs: {err}")
            return None
        self.flag_rising(res, where)
        bf = self.boot(res, c.per_seed / norm, f"table2/{where}")
        rows.append(
            {
                "group": g,
                "scenario": c.scenario,
                "estimator": chosen,
                "n_rungs": c.n,
                "normaliser": norm,
                **self.param_cols(res, bf),
                "rmsle": res.diagnostics.rmsle,
                "rising": res.diagnostics.rising,
            }
        )
        plots["scenarios"].append((c, res, norm))
        return res, bf, norm

    # step 5
    def extrapolate(
        self, g: str, c: Curve, res: FitResult, bf: BootstrapFit | None, norm: float, rows: list[dict]
    ) -> None:
        where = f"{g}/{c.scenario}"
        x_max = float(c.hours[-1])
        observed = float(c.values[-1]) / norm
        base = float(res.predict(x_max)) if self.s.extrapolation_base == "fitted" else observed
        base_b = None
        if bf is not None:
            base_b = (
                res.estimator.predict(bf.good, np.array([x_max]))[:, 0]
                if self.s.extrapolation_base == "fitted"
                else np.full(bf.n_ok, observed)
            )
        for pct in self.s.improvements_pct:
            target = base * (1.0 - pct / 100.0)
            extra = float(res.invert(target)) - x_max
            samples = None
            if bf is not None and base_b is not None:
                xb = res.estimator.invert(bf.good, (base_b * (1.0 - pct / 100.0))[:, None])[:, 0]
                samples = xb - x_max
            ci = self.hours_ci(samples, f"extrapolation {where} {pct:g}%")
            rows.append(
                {
                    "group": g,
                    "scenario": c.scenario,
                    "estimator": res.name,
                    "improvement_pct": pct,
                    "largest_hours": x_max,
                    "base_fde": base * norm,
                    "target_fde": target * norm,
                    "extra_hours": extra,
                    "lo": ci["lo"],
                    "hi": ci["hi"],
                    "unreachable_share": ci["unreachable_share"],
                }
            )

    # step 6
    def points(self, g: str, c: Curve, rows: list[dict], plots: dict) -> None:
        where = f"{g}/{c.scenario}"
        est = estimators.get(self.s.points_estimator).name
        too_many = [k for k in self.s.points_rungs if k >= c.n]
        if too_many:
            self.skip("points", where, f"{too_many} point(s) leave no rung to score with {c.n} rungs")
        fits = []
        for k in (k for k in self.s.points_rungs if k < c.n):
            res, err = self.try_fit(est, c.hours[:k], c.values[:k], where)
            if res is None:
                self.skip("points", f"{where} k={k}", f"{est} failed: {err}")
                continue
            x_test, y_test = c.hours[k:], c.values[k:]
            loss = float(np.mean((np.asarray(res.predict(x_test)) - y_test) ** 2))
            bf = self.boot(res, c.per_seed[:, :k], f"points/{where}/{k}")
            lo = hi = sd = np.nan
            if bf is not None and bf.n_ok:
                lb = np.mean((res.estimator.predict(bf.good, x_test) - y_test) ** 2, axis=1)
                lo, hi = interval(lb, self.level)
                sd = float(np.std(lb))
            rows.append(
                {
                    "group": g,
                    "scenario": c.scenario,
                    "estimator": est,
                    "n_points": k,
                    **self.param_cols(res, bf),
                    "extrapolation_loss": loss,
                    "loss_sd": sd,
                    "loss_lo": lo,
                    "loss_hi": hi,
                    "test_rungs": int(c.n - k),
                }
            )
            fits.append((k, res))
        plots["points"][c.scenario] = (c, fits)

    # step 4
    def metrics(self, backbone: str, cameras: int, rows: list[dict], plots: dict) -> None:
        g = group_label(backbone, cameras)
        sc = self.s.metrics_scenario
        est = estimators.get(self.s.metrics_estimator).name
        present = [m for m in self.s.metrics if (m, sc, backbone, cameras) in self.curves]
        if len(present) < 2:
            self.skip(
                "table3",
                g,
                f"needs at least two of the metrics {list(self.s.metrics)} for scenario '{sc}', "
                f"has {present}",
            )
        for m in present:
            c = self.curves[(m, sc, backbone, cameras)]
            norm = float(np.max(c.values))
            res, err = self.try_fit(est, c.hours, c.values / norm, f"{g}/{sc}/{m}")
            if res is None:
                self.skip("table3", f"{g}/{m}", f"{est} failed: {err}")
                continue
            self.flag_rising(res, f"{g}/{sc}/{m}")
            bf = self.boot(res, c.per_seed / norm, f"table3/{g}/{m}")
            rows.append(
                {
                    "group": g,
                    "scenario": sc,
                    "metric": m,
                    "estimator": est,
                    "n_rungs": c.n,
                    "normaliser": norm,
                    **self.param_cols(res, bf),
                    "rmsle": res.diagnostics.rmsle,
                }
            )
            plots["metrics"].append((c, res, norm))

    # step 7a
    def model_size(self, fits: dict, rows: list[dict]) -> None:
        s = self.s
        base_b, large_b = s.baseline_backbone.lower(), s.larger_backbone.lower()
        pairs = sorted(
            {k for (b, k, _sc) in fits if b == base_b} & {k for (b, k, _sc) in fits if b == large_b}
        )
        if not pairs:
            have = sorted({b for (b, _k, _sc) in fits})
            self.skip(
                "model_size",
                "all",
                f"needs backbones '{base_b}' and '{large_b}' with the same cameras; the input has {have}",
            )
            return
        for k in pairs:
            for sc in sorted({sc for (b, kk, sc) in fits if kk == k}, key=scenario_sort_key):
                if (base_b, k, sc) not in fits or (large_b, k, sc) not in fits:
                    self.skip("model_size", f"{k}cam/{sc}", f"scenario '{sc}' missing for one backbone")
                    continue
                _r18, _b18, _n18, c18 = fits[(base_b, k, sc)]
                res, bf, norm, c50 = fits[(large_b, k, sc)]
                target, base_hours = float(c18.values[-1]), float(c18.hours[-1])
                hours = float(res.invert(target / norm))
                samples = (
                    res.estimator.invert(bf.good, np.array([target / norm]))[:, 0] if bf is not None else None
                )
                where = f"model size {k}cam/{sc}"
                ci = self.hours_ci(samples, where)
                note = ""
                if np.isfinite(hours) and not c50.hours[0] <= hours <= c50.hours[-1]:
                    note = f"outside {large_b}'s ladder ({c50.hours[0]:g}-{c50.hours[-1]:g} h): extrapolated"
                rows.append(
                    {
                        "group": f"{large_b}-vs-{base_b}-{k}cam",
                        "scenario": sc,
                        "estimator": res.name,
                        "target_fde": target,
                        "baseline_hours": base_hours,
                        "larger_hours": hours,
                        "larger_lo": ci["lo"],
                        "larger_hi": ci["hi"],
                        "reduction_pct": 100.0 * (1.0 - hours / base_hours),
                        "reduction_lo": 100.0 * (1.0 - ci["hi"] / base_hours),
                        "reduction_hi": 100.0 * (1.0 - ci["lo"] / base_hours),
                        "unreachable_share": ci["unreachable_share"],
                        "note": note,
                    }
                )

    # step 7b
    def camera_counts(self, rows: list[dict]) -> None:
        s = self.s
        k1, k3 = s.cameras_compare
        rung = float(s.cameras_rung_hours)
        groups = self.groups()
        backbones = sorted({b for b, k in groups if (b, k1) in groups and (b, k3) in groups})
        if not backbones:
            self.skip(
                "cameras",
                "all",
                f"needs one backbone with both {k1} and {k3} cameras; groups are "
                f"{[group_label(*gg) for gg in groups]}",
            )
            return
        rng = np.random.default_rng([s.bootstrap.seed, 7])
        for b in backbones:
            c1s, c3s = self.scen_curves(b, k1), self.scen_curves(b, k3)
            for sc in [sc for sc in c1s if sc in c3s]:
                c1, c3 = c1s[sc], c3s[sc]
                if rung not in c1.hours or rung not in c3.hours:
                    self.skip("cameras", f"{b}/{sc}", f"rung {rung:g} h missing for {k1} or {k3} cameras")
                    continue
                v1 = c1.per_seed[:, int(np.flatnonzero(c1.hours == rung)[0])]
                v3 = c3.per_seed[:, int(np.flatnonzero(c3.hours == rung)[0])]
                v1, v3 = v1[np.isfinite(v1)], v3[np.isfinite(v3)]
                f1, f3 = float(v1.mean()), float(v3.mean())
                lo = hi = np.nan
                if max(v1.size, v3.size) > 1 and s.bootstrap.replicates > 0:
                    B = s.bootstrap.replicates
                    m1 = v1[rng.integers(0, v1.size, (B, v1.size))].mean(axis=1)
                    m3 = v3[rng.integers(0, v3.size, (B, v3.size))].mean(axis=1)
                    lo, hi = interval(100.0 * (m1 - m3) / m1, self.level)
                rows.append(
                    {
                        "backbone": b,
                        "scenario": sc,
                        "rung_hours": rung,
                        f"fde_{k1}cam": f1,
                        f"fde_{k3}cam": f3,
                        "improvement_pct": 100.0 * (f1 - f3) / f1,
                        "lo": lo,
                        "hi": hi,
                        "seeds": f"{v1.size}/{v3.size}",
                    }
                )


def _json_hours(v: float) -> float | str | None:
    """Hours for JSON: a number, 'unreachable' for an infinite prediction, None when there is none."""
    return (
        "unreachable"
        if not np.isfinite(v) and not np.isnan(v)
        else (None if np.isnan(v) else round(float(v), 1))
    )


def run_protocol(
    curves: dict[tuple, Curve], settings: ProtocolSettings | None = None, progress: bool = True
) -> Analysis:
    """Every step of the protocol on ``curves`` (from :func:`e2e_scale.laws.data.build_curves`)."""
    return _Runner(curves, settings or ProtocolSettings(), progress).run()
