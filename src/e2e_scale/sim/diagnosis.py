"""Why a policy leaves the road: lateral error against curvature, predicted against true curvature.

Pure functions over the loop's own objects (routes, driven poses, waypoints), so the closed-loop stage,
``benchmarks/closed_loop_diagnosis.py`` and the tests measure the same things:
- ``lateral_offsets``: the signed offset of driven poses from the route's centre line (left positive) and
  the route's signed curvature there; ``curve_table`` bins them by curvature, signed towards the inside of
  the curve, so "cuts curves" (inside, positive) and "drives too straight" (outside, negative) read apart;
- ``arc_curvature``: the curvature of the circle through the ego, tangent to its heading, that best fits a
  waypoint path (exact for a circular arc): the predicted path's against the true path's on the same frames;
- ``failure_sides``: on which side of the curve each failure left the road.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from e2e_scale.fields import setting

if TYPE_CHECKING:
    from e2e_scale.sim.road import Route


@dataclass
class DiagnosisSettings:
    """What the closed-loop stage measures beside MDBF (``closed_loop.diagnosis``)."""

    enabled: bool = setting(
        True, "", "measure lateral error against curvature, predicted curvature, controller sweep"
    )
    shadow_every: int = setting(3, "steps", "the model predicts on every n-th frame of the oracle's drive")
    lookahead_s: list[float] = setting(
        [0.5, 1.0, 1.5, 2.0, 3.0], "s", "look-ahead times of the oracle's controller sweep"
    )
    speed_factors: list[float] = setting([0.8, 1.0, 1.2], "x the scenario's", "cruise speeds of the sweep")
    offsets_m: list[float] = setting(
        [-1.0, -0.5, 0.0, 0.5, 1.0], "m, left +", "lateral offsets of the return-to-centre probe"
    )
    probe_poses: int = setting(20, "count", "places per scenario the probe renders at each offset")


#: curvature bins [1/m]: straight, motorway curves (R > 1 km), rural curves (R 300 m-1 km), tighter
CURVATURE_BINS = (0.0, 2.5e-4, 1e-3, 3.3e-3, np.inf)


def route_curvature(route: Route, smooth_m: float = 10.0) -> np.ndarray:
    """(M,) signed curvature [1/m] (left positive) at each route vertex, smoothed over ``smooth_m``.

    From the heading's change per metre; unwrapped, so a ring's wrap-around at ±π is no spike.
    """
    heading = np.unwrap(route.heading)
    ds = np.gradient(route.s)
    kappa = np.gradient(heading) / np.maximum(ds, 1e-6)
    step = float(np.median(np.diff(route.s))) if len(route.s) > 1 else 1.0
    n = max(1, round(smooth_m / max(step, 1e-6)))
    if n > 1 and len(kappa) > n:
        kappa = np.convolve(kappa, np.ones(n) / n, mode="same")
    return kappa


def lateral_offsets(route: Route, poses: np.ndarray, kappa: np.ndarray | None = None) -> pd.DataFrame:
    """Signed lateral offset [m] (left of the centre line positive) of each pose, with the route's
    arc length and signed curvature at the nearest vertex, and the heading error [rad]."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    kappa = route_curvature(route) if kappa is None else kappa
    _d, idx = route._tree.query(poses[:, :2])
    h = route.heading[idx]
    d = poses[:, :2] - route.points[idx]
    offset = -np.sin(h) * d[:, 0] + np.cos(h) * d[:, 1]
    dh = (poses[:, 2] - h + np.pi) % (2 * np.pi) - np.pi
    return pd.DataFrame({"s_m": route.s[idx], "offset_m": offset, "kappa": kappa[idx], "heading_err": dh})


def curve_table(frame: pd.DataFrame, bins: Sequence[float] = CURVATURE_BINS) -> pd.DataFrame:
    """Per bin of |curvature|: samples, mean offset towards the inside of the curve (positive: the policy
    cuts the curve; negative: it drives too straight), mean and 95th percentile of |offset| [m].

    ``frame`` has ``kappa`` and ``offset_m`` (``lateral_offsets``), optionally a ``policy`` column.
    """
    f = frame.assign(
        abs_kappa=frame["kappa"].abs(),
        inside_m=frame["offset_m"] * np.sign(frame["kappa"]),
        abs_m=frame["offset_m"].abs(),
    )
    f["curvature"] = pd.cut(f["abs_kappa"], list(bins), right=False, labels=_bin_labels(bins))
    keys = ["policy", "curvature"] if "policy" in f else ["curvature"]
    g = f.groupby(keys, observed=True)
    out = g.agg(
        samples=("abs_m", "size"),
        mean_inside_m=("inside_m", "mean"),
        mean_abs_m=("abs_m", "mean"),
        p95_abs_m=("abs_m", lambda x: float(np.quantile(x, 0.95))),
    ).reset_index()
    return out


def _bin_labels(bins: Sequence[float]) -> list[str]:
    """Bins as radius ranges, which a reader pictures more easily than curvatures."""
    labels = []
    for lo, hi in pairwise(bins):
        r_hi = "inf" if lo == 0 else f"{1 / lo:.0f}"
        r_lo = "0" if not np.isfinite(hi) else f"{1 / hi:.0f}"
        labels.append(f"R {r_lo}-{r_hi} m")
    return labels


def arc_curvature(path: np.ndarray, max_dist_m: float | None = None) -> np.ndarray:
    """(N,) curvature [1/m] (left positive) of the circle through the origin, tangent to the x axis, that
    best fits each (N, T, 2) ego-frame path in least squares; points beyond ``max_dist_m`` are left out.

    A circle of curvature k through the origin tangent to x satisfies k (x² + y²) = 2 y, hence
    k = 2 Σ y r² / Σ r⁴: exact for an arc, and the curvature pure pursuit steers for at that distance.
    """
    p = np.asarray(path, dtype=float)
    r2 = (p**2).sum(axis=-1)
    w = np.ones_like(r2) if max_dist_m is None else (r2 <= max_dist_m**2).astype(float)
    num = 2.0 * (w * p[..., 1] * r2).sum(axis=-1)
    den = (w * r2**2).sum(axis=-1)
    return np.where(den > 0, num / np.maximum(den, 1e-12), 0.0)


def curvature_agreement(pred_kappa: np.ndarray, true_kappa: np.ndarray) -> dict[str, float]:
    """How much of the true path's curvature the prediction carries: the least-squares slope of predicted
    on true curvature (1: all of it; 0: straight paths), their correlation, and the mean |error| [1/m]."""
    p, t = np.asarray(pred_kappa, dtype=float), np.asarray(true_kappa, dtype=float)
    den = float((t**2).sum())
    slope = float((p * t).sum() / den) if den > 0 else float("nan")
    corr = float(np.corrcoef(p, t)[0, 1]) if len(p) > 2 and p.std() > 0 and t.std() > 0 else float("nan")
    return {
        "frames": len(p),
        "slope": slope,
        "corr": corr,
        "mean_abs_err": float(np.abs(p - t).mean()) if len(p) else float("nan"),
        "mean_abs_true": float(np.abs(t).mean()) if len(t) else float("nan"),
    }


def failure_sides(failures: Sequence, routes: Sequence[Route]) -> pd.DataFrame:
    """Per failure: the route's curvature where it happened and whether the ego left on the inside of the
    curve (offset towards the curve's centre) or the outside; ``failures`` are ``loop.Failure``."""
    rows = []
    for f in failures:
        route = routes[f.instance]
        lat = lateral_offsets(route, np.array([[f.x, f.y, f.heading]])).iloc[0]
        side = "straight"
        if abs(lat["kappa"]) >= CURVATURE_BINS[1]:
            side = "inside" if lat["offset_m"] * np.sign(lat["kappa"]) > 0 else "outside"
        rows.append(
            {
                "instance": f.instance,
                "scenario": f.scenario,
                "offset_m": float(lat["offset_m"]),
                "kappa": float(lat["kappa"]),
                "side": side,
            }
        )
    return pd.DataFrame(rows, columns=["instance", "scenario", "offset_m", "kappa", "side"])


class ShadowPolicy:
    """Drives with ``driver`` (the oracle) while ``observer`` (the model) predicts on the same frames every
    ``every``-th step: the model's paths open-loop, on the states a perfect driver visits, beside the
    driver's own (the true path there)."""

    def __init__(self, driver, observer, every: int = 5) -> None:
        self.driver, self.observer, self.every = driver, observer, max(1, int(every))
        self.needs_images = True
        self._calls = 0
        self.true: list[np.ndarray] = []
        self.pred: list[np.ndarray] = []
        self.speed: list[np.ndarray] = []

    def __call__(self, obs) -> np.ndarray:
        out = self.driver(obs)
        if self._calls % self.every == 0:
            self.true.append(out.copy())
            self.pred.append(np.asarray(self.observer(obs), dtype=float))
            self.speed.append(np.asarray(obs.kin[:, 0], dtype=float))
        self._calls += 1
        return out

    def pairs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(true (N, T, 2), predicted (N, T, 2), speed (N,)) over every recorded frame."""
        if not self.true:
            z = np.zeros((0, 0, 2))
            return z, z, np.zeros(0)
        return np.concatenate(self.true), np.concatenate(self.pred), np.concatenate(self.speed)


def driven_offsets(result, insts: Sequence, policy: str) -> pd.DataFrame:
    """``lateral_offsets`` of every pose a loop drove (``loop.LoopResult``), labelled with the policy and
    the scenario index; a ring's routes are long, so each route's curvature is computed once."""
    frames = []
    for i, (inst, path) in enumerate(zip(insts, result.paths, strict=True)):
        f = lateral_offsets(inst.route, path)
        frames.append(f.assign(policy=policy, instance=i, scenario=inst.scenario))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def controller_sweep(
    scenarios: Sequence,
    insts: Sequence,
    policy,
    vehicle,
    gains,
    settings,
    lookahead_s: Sequence[float],
    speed_factors: Sequence[float] = (1.0,),
    renderer=None,
    distance_bins_m: Sequence[float] | None = None,
) -> pd.DataFrame:
    """MDBF and lateral error of ``policy`` for each pure-pursuit look-ahead time x cruise-speed factor:
    how sensitive the loop is to the controller (on the oracle's paths, or a model's)."""
    from dataclasses import replace

    from e2e_scale.sim.loop import run_loop
    from e2e_scale.sim.mdbf import mdbf

    kw = {} if distance_bins_m is None else {"distance_bins_m": tuple(distance_bins_m)}
    rows = []
    for factor in speed_factors:
        scs = [replace(sc, speed_mps=sc.speed_mps * float(factor)) for sc in scenarios]
        for la in lookahead_s:
            g = replace(gains, lookahead_s=float(la))
            res = run_loop(scs, insts, policy, vehicle, g, settings, renderer, **kw)
            lat = driven_offsets(res, insts, "sweep")
            m = mdbf(float(res.distance_m.sum() / 1000.0), len(res.failures))
            rows.append(
                {
                    "lookahead_s": float(la),
                    "speed_factor": float(factor),
                    "distance_km": m["distance_km"],
                    "failures": m["failures"],
                    "mdbf_km": m["estimate"],
                    "mdbf_lower_km": m["lower"],
                    "mean_abs_offset_m": float(lat["offset_m"].abs().mean()),
                    "p95_abs_offset_m": float(lat["offset_m"].abs().quantile(0.95)),
                }
            )
    return pd.DataFrame(rows)


def oracle_sweep(scenarios: Sequence, insts: Sequence, vehicle, gains, settings, d: DiagnosisSettings):
    """The oracle's controller sweep of :func:`diagnose` (the same for every model on these scenarios)."""
    from e2e_scale.sim.policies import OraclePolicy

    quiet = type(settings)(**{**settings.__dict__, "record_steps": 0})
    return controller_sweep(
        scenarios, insts, OraclePolicy(), vehicle, gains, quiet, d.lookahead_s, d.speed_factors
    )


@dataclass
class Diagnosis:
    """What ``diagnose`` measured: the tables the stage writes and the report shows."""

    curves: pd.DataFrame  # curve_table of the model and the oracle
    sides: pd.DataFrame  # failure_sides of the model's failures
    agreement: dict  # curvature_agreement on the oracle's frames, over the whole path and at 1 s x speed
    shadow: pd.DataFrame  # per shadow frame: true and predicted curvature, speed, lateral error at 1 s
    sweep: pd.DataFrame  # controller_sweep of the oracle
    response: pd.DataFrame  # offset_response: does the model steer back when it is off the centre?
    offsets: pd.DataFrame = field(repr=False, default_factory=pd.DataFrame)  # driven_offsets, both

    def summary(self) -> dict:
        """Headline figures for the manifest: where the model leaves the road and how straight it plans."""
        counts = self.sides["side"].value_counts().to_dict() if len(self.sides) else {}
        return {
            "failures_outside": int(counts.get("outside", 0)),
            "failures_inside": int(counts.get("inside", 0)),
            "failures_straight": int(counts.get("straight", 0)),
            "curvature_slope": round(float(self.agreement["path"]["slope"]), 3),
            "curvature_corr": round(float(self.agreement["path"]["corr"]), 3),
            "return_gain_3s": round(feedback_gain(self.response), 3) if len(self.response) else None,
        }


def diagnose(
    scenarios: Sequence,
    insts: Sequence,
    model_policy,
    model_result,
    oracle_result,
    vehicle,
    gains,
    settings,
    renderer,
    distance_bins_m: Sequence[float],
    d: DiagnosisSettings,
    sweep: pd.DataFrame | None = None,
) -> Diagnosis:
    """Lateral error against curvature (model and oracle), the model's path curvature against the true
    path's on the oracle's frames, where the failures left the road, and the oracle's controller sweep
    (``sweep``: one already run on these scenarios, as it does not depend on the model)."""
    from e2e_scale.sim.loop import run_loop
    from e2e_scale.sim.policies import OraclePolicy

    offsets = pd.concat(
        [driven_offsets(model_result, insts, "model"), driven_offsets(oracle_result, insts, "oracle")],
        ignore_index=True,
    )
    shadow = ShadowPolicy(OraclePolicy(), model_policy, d.shadow_every)
    quiet = type(settings)(**{**settings.__dict__, "record_steps": 0})
    run_loop(
        scenarios, insts, shadow, vehicle, gains, quiet, renderer, distance_bins_m=tuple(distance_bins_m)
    )
    true, pred, speed = shadow.pairs()
    reach = np.maximum(gains.min_lookahead_m, gains.lookahead_s * speed)  # the controller's look-ahead
    kt, kp = arc_curvature(true), arc_curvature(pred)
    i1 = min(true.shape[1] - 1, 4) if true.size else 0  # the waypoint at 1 s
    shadow_frame = pd.DataFrame(
        {
            "speed_mps": speed,
            "kappa_true": kt,
            "kappa_pred": kp,
            "lateral_err_1s_m": (pred[:, i1, 1] - true[:, i1, 1]) if true.size else [],
            "lateral_err_3s_m": (pred[:, -1, 1] - true[:, -1, 1]) if true.size else [],
            "longitudinal_err_3s_m": (pred[:, -1, 0] - true[:, -1, 0]) if true.size else [],
        }
    )
    agreement = {
        "path": curvature_agreement(kp, kt),
        "lookahead": curvature_agreement(_curvature_within(pred, reach), _curvature_within(true, reach)),
    }
    if sweep is None:
        sweep = oracle_sweep(scenarios, insts, vehicle, gains, settings, d)
    response = pd.concat(
        [
            offset_response(
                model_policy, sc, inst.route, renderer, d.offsets_m, d.probe_poses, distance_bins_m
            )
            for sc, inst in _first_instance_per_scenario(scenarios, insts)
        ],
        ignore_index=True,
    )
    return Diagnosis(
        response=response,
        curves=curve_table(offsets[["policy", "kappa", "offset_m"]]),
        sides=failure_sides(model_result.failures, [i.route for i in insts]),
        agreement=agreement,
        shadow=shadow_frame,
        sweep=sweep,
        offsets=offsets,
    )


def _curvature_within(path: np.ndarray, reach_m: np.ndarray) -> np.ndarray:
    """arc_curvature of each path over its own reach (the controller's look-ahead distance)."""
    if not len(path):
        return np.zeros(0)
    r2 = (path**2).sum(axis=-1)
    keep = r2 <= (np.asarray(reach_m)[:, None] * 1.05) ** 2
    keep[:, 0] = True  # at least the first waypoint
    num = 2.0 * (keep * path[..., 1] * r2).sum(axis=-1)
    den = (keep * r2**2).sum(axis=-1)
    return np.where(den > 0, num / np.maximum(den, 1e-12), 0.0)


def _first_instance_per_scenario(scenarios: Sequence, insts: Sequence) -> list[tuple]:
    seen: dict[int, object] = {}
    for inst in insts:
        seen.setdefault(inst.scenario, inst)
    return [(scenarios[k], inst) for k, inst in sorted(seen.items())]


def offset_response(
    policy,
    scenario,
    route: Route,
    renderer,
    offsets_m: Sequence[float],
    poses: int,
    distance_bins_m: Sequence[float],
    margin_m: float = 100.0,
) -> pd.DataFrame:
    """The policy's predicted lateral position at 1 s and 3 s when the ego sits ``offset`` metres left of
    the lane centre, heading along it, at ``poses`` places of the route, at the cruise speed.

    A driver that returns to the lane plans y(3 s) ≈ -offset (gain -1 per metre); one trained only on
    centred driving may plan the same path whatever its offset (gain 0): no lateral feedback, the
    covariate shift of behaviour cloning the paper names (§6.3).
    """
    from e2e_scale.sim.loop import Observation, route_commands
    from e2e_scale.training.samples import waypoint_times

    s = np.linspace(margin_m, max(margin_m + 1.0, route.length - 2 * margin_m), int(poses))
    base = route.pose_at(s)
    true = _route_ahead(route, s, base, scenario.speed_mps)
    v = np.full(len(s), float(scenario.speed_mps))
    kin = np.stack([v, np.zeros_like(v), np.zeros_like(v)], axis=1).astype(np.float32)
    action = route_commands([route] * len(s), s, v, distance_bins_m)
    times = waypoint_times()
    i1 = int(np.argmin(np.abs(times - 1.0)))
    rows = []
    for off in offsets_m:
        p = base.copy()
        p[:, 0] -= np.sin(p[:, 2]) * off
        p[:, 1] += np.cos(p[:, 2]) * off
        images = renderer([scenario] * len(p), p) if getattr(policy, "needs_images", False) else None
        obs = Observation(images, action, kin, p, s, [route] * len(s), v)
        pred = np.asarray(policy(obs), dtype=float) - true  # relative to the lane-centre path ahead
        rows.append(
            {
                "scenario": scenario.name,
                "offset_m": float(off),
                "dy_1s_m": float(pred[:, i1, 1].mean()),
                "dy_3s_m": float(pred[:, -1, 1].mean()),
            }
        )
    return pd.DataFrame(rows)


def _route_ahead(route: Route, s: np.ndarray, poses: np.ndarray, speed: float) -> np.ndarray:
    """(N, T, 2) the lane centre ahead of each pose at ``speed``, in the ego frame of the centred pose."""
    from e2e_scale.sim.policies import to_ego
    from e2e_scale.training.samples import waypoint_times

    pts = route.xy_at(s[:, None] + speed * waypoint_times()[None, :])
    return to_ego(pts, poses)


def feedback_gain(response: pd.DataFrame) -> float:
    """Least-squares slope of the planned lateral position at 3 s on the offset [m/m]: -1 returns to the
    centre within the horizon, 0 ignores the offset."""
    x, y = response["offset_m"].to_numpy(float), response["dy_3s_m"].to_numpy(float)
    x = x - x.mean()
    return float((x * (y - y.mean())).sum() / max((x**2).sum(), 1e-12))


class DampedOracle:
    """The oracle's path with its lateral coordinate scaled by ``slope``: a planner that carries that share
    of the road's curvature and of the way back to the lane centre (0: straight ahead, 1: the oracle).

    It measures what a model's measured ``curvature_agreement`` slope buys in closed loop, without a model.
    """

    needs_images = False

    def __init__(self, slope: float) -> None:
        from e2e_scale.sim.policies import OraclePolicy

        self.oracle, self.slope = OraclePolicy(), float(slope)

    def __call__(self, obs) -> np.ndarray:
        path = self.oracle(obs)
        path[..., 1] *= self.slope
        return path


def mdbf_by_slope(
    scenarios: Sequence, insts: Sequence, vehicle, gains, settings, slopes: Sequence[float]
) -> pd.DataFrame:
    """MDBF of ``DampedOracle`` for each slope: how much of the curvature a planner must carry to drive a
    given distance between failures on these scenarios."""
    from e2e_scale.sim.loop import run_loop
    from e2e_scale.sim.mdbf import mdbf

    rows = []
    for a in slopes:
        res = run_loop(scenarios, insts, DampedOracle(a), vehicle, gains, settings)
        m = mdbf(float(res.distance_m.sum() / 1000.0), len(res.failures))
        rows.append(
            {
                "slope": float(a),
                **{k: m[k] for k in ("distance_km", "failures", "estimate", "lower", "upper")},
            }
        )
    return pd.DataFrame(rows)
