"""The four scaling-law estimators M1-M4 of §5.2: forms, parameterisation, Jacobians and inversion.

Every estimator is fitted in an *optimiser space* ``theta`` where positive parameters appear through their
logs (``ln beta``, ``ln gamma``, ``ln(eps0 - eps_inf)``, ``ln alpha``) and the others carry box bounds, so a
bounded optimiser can never leave the valid domain. The functions here work on batches (``theta`` of shape
``(B, p)``) because the bootstrap refits a thousand replicates at once; a single fit is a batch of one.

Sign conventions follow the paper: ``c < 0`` for M1, M2 and M4, where the error falls as ``x**c``; M3's
``y = beta (1/x + gamma)**c`` falls with data for ``c > 0`` (the paper's Table 2 reports ``c = 0.110`` for
turning), so its exponent is bounded positive.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from e2e_scale.laws.errors import LawInputError

#: Smallest magnitude of an exponent: keeps inversion (which divides by c) finite.
C_MIN = 1e-6
C_MAX = 5.0
ESTIMATORS = ("M1", "M2", "M3", "M4")


def _sigmoid(z: np.ndarray) -> np.ndarray:
    """Logistic function, accurate in both tails (exp of minus softplus, never 1 - something)."""
    return np.exp(-np.logaddexp(0.0, -z))


def _softplus(z: np.ndarray) -> np.ndarray:
    return np.logaddexp(0.0, z)


def solve_m4_u(R: np.ndarray, alpha: np.ndarray, tol: float = 1e-12, max_iter: int = 100) -> np.ndarray:
    """Root u of ``u + (alpha - 1) softplus(u) = R``: M4's implicit prediction in a logit coordinate.

    With ``s = (y - eps_inf) / (eps0 - eps_inf) = sigmoid(u)``, M4's equation
    ``ln(y - eps_inf) - alpha ln(eps0 - y) = ln beta + c ln x`` becomes ``g(u) = R`` with ``g`` strictly
    increasing and slope between ``min(1, alpha)`` and ``max(1, alpha)``. That gives a guaranteed bracket
    around ``g(0) = (alpha - 1) ln 2``; the solver is Newton's method safeguarded by bisection inside the
    bracket (a bracketed root finder, vectorised over every point of every replicate).
    """
    R, alpha = np.broadcast_arrays(np.asarray(R, float), np.asarray(alpha, float))
    R = R.copy()
    alpha = alpha.copy()
    lo_slope, hi_slope = np.minimum(1.0, alpha), np.maximum(1.0, alpha)
    r0 = R - (alpha - 1.0) * np.log(2.0)
    a = np.where(r0 >= 0, r0 / hi_slope, r0 / lo_slope) - 1e-9 - 1e-12 * np.abs(r0)
    b = np.where(r0 >= 0, r0 / lo_slope, r0 / hi_slope) + 1e-9 + 1e-12 * np.abs(r0)
    # start on the asymptote (g ~ u below zero, ~ alpha u above): Newton then needs a handful of steps
    u = np.clip(np.where(R < 0, R, R / alpha), a, b)
    for _ in range(max_iter):
        g = u + (alpha - 1.0) * _softplus(u) - R
        a = np.where(g < 0, u, a)
        b = np.where(g > 0, u, b)
        slope = 1.0 + (alpha - 1.0) * _sigmoid(u)
        newton = u - g / slope
        inside = (newton >= a) & (newton <= b)
        u_next = np.where(inside, newton, 0.5 * (a + b))
        if np.all(np.abs(u_next - u) <= tol * (1.0 + np.abs(u))):
            return u_next
        u = u_next
    return u


class Estimator(ABC):
    """One scaling-law form: parameter names, optimiser-space bounds, predictions, inversion, starts.

    Each law is a subclass that defines its own ``_bounds``, ``_logpred``, ``_invert``, ``_floor`` and
    ``_starts``; parameters whose optimiser-space name is ``ln_<name>`` are fitted through their logs.
    """

    name: str
    formula: str
    param_names: tuple[str, ...]
    theta_names: tuple[str, ...]

    def __init_subclass__(cls, *, name: str, formula: str, params: str, theta: str, **kw: object) -> None:
        """A law declares itself in its class line: name, formula, parameters and optimiser-space names."""
        super().__init_subclass__(**kw)
        cls.name, cls.formula = name, formula
        cls.param_names, cls.theta_names = tuple(params.split()), tuple(theta.split())

    def __repr__(self) -> str:
        return f"Estimator({self.name}: {self.formula})"

    # ---- what each law defines ------------------------------------------------------------------------
    @abstractmethod
    def _bounds(self, y_max: float) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of theta for a curve whose largest value is ``y_max``."""

    @abstractmethod
    def _logpred(self, theta: np.ndarray, lx: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """ln ŷ at ln x (and its Jacobian in theta when ``jac``)."""

    @abstractmethod
    def _invert(self, p: dict[str, np.ndarray], y: np.ndarray) -> np.ndarray:
        """Hours at which the law reaches ``y`` (inf below its floor)."""

    @abstractmethod
    def _floor(self, p: dict[str, np.ndarray]) -> np.ndarray:
        """The value the law approaches with unlimited data."""

    @abstractmethod
    def _starts(self, x: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
        """Initial thetas of the multi-start fit."""

    def _to_params(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """Natural parameters of a theta batch: ``ln_<name>`` columns exponentiated, the rest as they are."""
        return {
            p: np.exp(t[:, i]) if tn == f"ln_{p}" else t[:, i]
            for i, (p, tn) in enumerate(zip(self.param_names, self.theta_names, strict=True))
        }

    def _from_params(self, params: dict[str, float]) -> np.ndarray:
        return np.array(
            [
                np.log(params[p]) if tn == f"ln_{p}" else params[p]
                for p, tn in zip(self.param_names, self.theta_names, strict=True)
            ]
        )

    @property
    def n_params(self) -> int:
        return len(self.param_names)

    def bounds(self, y_max: float) -> tuple[np.ndarray, np.ndarray]:
        """Optimiser-space bounds; offsets (eps) are bounded by the data's scale so fits stay meaningful."""
        return self._bounds(float(y_max))

    def log_predict(
        self, theta: np.ndarray, log_x: np.ndarray, jac: bool = False
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """``ln y_hat`` of shape (B, n) for theta (B, p) and log_x (n,) or (B, n); Jacobian (B, n, p)."""
        theta = np.atleast_2d(np.asarray(theta, float))
        log_x = np.asarray(log_x, float)
        if log_x.ndim == 1:
            log_x = np.broadcast_to(log_x, (theta.shape[0], log_x.size))
        return self._logpred(theta, log_x, jac)

    def params(self, theta: np.ndarray) -> dict[str, float]:
        """Natural parameters (beta, c, eps_inf, gamma, eps_0, alpha) of one theta vector."""
        out = self._to_params(np.atleast_2d(np.asarray(theta, float)))
        return {k: float(v[0]) for k, v in out.items()}

    def params_batch(self, theta: np.ndarray) -> dict[str, np.ndarray]:
        return self._to_params(np.atleast_2d(np.asarray(theta, float)))

    def theta(self, params: dict[str, float]) -> np.ndarray:
        """Optimiser-space vector of natural parameters (e.g. the paper's published values)."""
        missing = set(self.param_names) - set(params)
        if missing:
            raise LawInputError(
                f"{self.name} needs parameters {list(self.param_names)}; missing {sorted(missing)}"
            )
        return self._from_params(params)

    def predict(self, theta: np.ndarray, x: np.ndarray) -> np.ndarray:
        """y(x) for one theta (p,) -> (n,), or a batch (B, p) -> (B, n)."""
        theta = np.asarray(theta, float)
        logy, _ = self.log_predict(theta, np.log(np.atleast_1d(np.asarray(x, float))))
        return np.exp(logy[0]) if theta.ndim == 1 else np.exp(logy)

    def invert(self, theta: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Hours x at which the law reaches y; ``inf`` where y is at or below the floor (unreachable).

        ``theta`` (p,) with y (m,) -> (m,); a batch (B, p) with y (m,) or (B, m) -> (B, m).
        """
        theta = np.asarray(theta, float)
        params = self._to_params(np.atleast_2d(theta))
        y = np.asarray(y, float)
        yb = np.atleast_1d(y)
        if yb.ndim == 1:
            yb = np.broadcast_to(yb, (np.atleast_2d(theta).shape[0], yb.size))
        p = {k: v[:, None] for k, v in params.items()}
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            x = self._invert(p, yb)
        x = np.where(np.isnan(x), np.inf, x)
        return x[0] if theta.ndim == 1 else x

    def floor(self, theta: np.ndarray) -> float | np.ndarray:
        """The value the law approaches with infinite data (targets at or below it are unreachable)."""
        theta = np.asarray(theta, float)
        out = self._floor(self._to_params(np.atleast_2d(theta)))
        return float(out[0]) if theta.ndim == 1 else out

    def starts(self, x: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
        """A grid of data-driven starting points inside the bounds (see each estimator's ``_starts``)."""
        lo, hi = self.bounds(float(np.max(y)))
        span = hi - lo
        out = []
        for s in self._starts(np.asarray(x, float), np.asarray(y, float)):
            s = np.clip(np.where(np.isfinite(s), s, 0.5 * (lo + hi)), lo + 1e-6 * span, hi - 1e-6 * span)
            if not any(np.allclose(s, o) for o in out):
                out.append(s)
        return out


def _ols(u: np.ndarray, v: np.ndarray) -> tuple[float, float]:
    """Intercept and slope of v on u: the log-linear part of every start."""
    A = np.stack([np.ones_like(u), u], axis=1)
    (b, c), *_ = np.linalg.lstsq(A, v, rcond=None)
    return float(b), float(c)


class _M1(Estimator, name="M1", formula="y = β x^c", params="beta c", theta="ln_beta c"):
    """M1, the pure power law: a straight line in log-log space, with no floor."""

    def _bounds(self, y_max: float) -> tuple[np.ndarray, np.ndarray]:
        return np.array([-50.0, -C_MAX]), np.array([50.0, -C_MIN])

    def _logpred(self, theta: np.ndarray, lx: np.ndarray, jac: bool):
        b, c = theta[:, 0:1], theta[:, 1:2]
        logy = b + c * lx
        J = np.stack([np.ones_like(lx), lx], axis=-1) if jac else None
        return logy, J

    def _starts(self, x: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
        b, c = _ols(np.log(x), np.log(y))
        lm = np.mean(np.log(x))
        return [np.array([b, c])] + [
            np.array([np.mean(np.log(y)) - cc * lm, cc]) for cc in (-0.05, -0.3, -1.0)
        ]

    def _invert(self, p: dict[str, np.ndarray], y: np.ndarray) -> np.ndarray:
        return np.where(y > 0, (y / p["beta"]) ** (1.0 / p["c"]), np.inf)

    def _floor(self, p: dict[str, np.ndarray]) -> np.ndarray:
        return np.zeros_like(p["beta"])


M1 = _M1()


class _M2(Estimator, name="M2", formula="y − ε∞ = β x^c", params="beta c eps_inf", theta="ln_beta c eps_inf"):
    """M2, a power law above a floor eps_inf (the error with infinite data).

    eps_inf lies in [0, max y]: the log objective needs only y_hat > 0 (the reference one keeps it < min y).
    """

    def _bounds(self, y_max: float) -> tuple[np.ndarray, np.ndarray]:
        return np.array([-50.0, -C_MAX, 0.0]), np.array([50.0, -C_MIN, y_max])

    def _logpred(self, theta: np.ndarray, lx: np.ndarray, jac: bool):
        b, c, e = theta[:, 0:1], theta[:, 1:2], theta[:, 2:3]
        p = np.exp(b + c * lx)
        yhat = e + p
        logy = np.log(yhat)
        J = np.stack([p / yhat, p * lx / yhat, 1.0 / yhat], axis=-1) if jac else None
        return logy, J

    def _starts(self, x: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
        out = []
        for f in (0.0, 0.25, 0.5, 0.75, 0.9, 0.97):
            e = f * np.min(y)
            b, c = _ols(np.log(x), np.log(y - e))
            out.append(np.array([b, min(c, -0.01), e]))
        return out

    def _invert(self, p: dict[str, np.ndarray], y: np.ndarray) -> np.ndarray:
        return np.where(y > p["eps_inf"], ((y - p["eps_inf"]) / p["beta"]) ** (1.0 / p["c"]), np.inf)

    def _floor(self, p: dict[str, np.ndarray]) -> np.ndarray:
        return p["eps_inf"]


M2 = _M2()


class _M3(
    Estimator, name="M3", formula="y = β (x⁻¹ + γ)^c", params="beta c gamma", theta="ln_beta c ln_gamma"
):
    """M3, a power law in ``1/x + gamma``: the shift gamma bends the curve at large x.

    The exponent is positive here (the paper's Table 2 reports c = 0.110 for turning): y falls as
    ``1/x`` falls towards ``gamma``, and the floor is ``beta gamma^c``.
    """

    def _bounds(self, y_max: float) -> tuple[np.ndarray, np.ndarray]:
        return np.array([-50.0, C_MIN, np.log(1e-14)]), np.array([50.0, C_MAX, np.log(1e4)])

    def _logpred(self, theta: np.ndarray, lx: np.ndarray, jac: bool):
        b, c, g = theta[:, 0:1], theta[:, 1:2], theta[:, 2:3]
        q = np.logaddexp(-lx, g)  # ln(1/x + gamma)
        logy = b + c * q
        J = np.stack([np.ones_like(q), q, c * _sigmoid(g + lx)], axis=-1) if jac else None
        return logy, J

    def _starts(self, x: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
        out = []
        for f in (1e-3, 1e-2, 0.1, 0.3, 1.0, 3.0):
            g = np.log(f / np.max(x))
            b, c = _ols(np.logaddexp(-np.log(x), g), np.log(y))
            out.append(np.array([b, max(c, 0.01), g]))
        return out

    def _invert(self, p: dict[str, np.ndarray], y: np.ndarray) -> np.ndarray:
        inv = (y / p["beta"]) ** (1.0 / p["c"])  # 1/x + gamma
        return np.where(inv > p["gamma"], 1.0 / (inv - p["gamma"]), np.inf)

    def _floor(self, p: dict[str, np.ndarray]) -> np.ndarray:
        return p["beta"] * p["gamma"] ** p["c"]


M3 = _M3()


class _M4(
    Estimator,
    name="M4",
    formula="(y − ε∞) / (ε0 − y)^α = β x^c",
    params="beta c eps_inf eps_0 alpha",
    theta="ln_beta c eps_inf ln_eps0_minus_eps_inf ln_alpha",
):
    """M4 (Alabdulmohsin et al.): the excess error over eps_inf, normalised by (eps_0 - y)^alpha.

    Its prediction is implicit, solved by :func:`solve_m4_u`; eps_0 is fitted as ``ln(eps_0 - eps_inf)``
    so that eps_0 > eps_inf always holds, and alpha within [0.01, 10] keeps the optimum finite on curves
    that show no upper plateau.
    """

    def _bounds(self, y_max: float) -> tuple[np.ndarray, np.ndarray]:
        return (
            np.array([-50.0, -C_MAX, 0.0, np.log(1e-6 * y_max), np.log(1e-2)]),
            np.array([50.0, -C_MIN, y_max, np.log(10.0 * y_max), np.log(10.0)]),
        )

    def _logpred(self, theta: np.ndarray, lx: np.ndarray, jac: bool):
        b, c, e, d, a = (theta[:, i : i + 1] for i in range(5))
        alpha, D = np.exp(a), np.exp(d)
        u = solve_m4_u(b + c * lx + (alpha - 1.0) * d, alpha)
        s, one_minus_s = _sigmoid(u), _sigmoid(-u)
        yhat = e + D * s
        logy = np.log(yhat)
        if not jac:
            return logy, None
        denom = one_minus_s + alpha * s
        inv = D * s * one_minus_s / denom  # dy/d ln beta = 1 / F_y
        cols = [inv, lx * inv, np.ones_like(inv), alpha * D * s / denom, alpha * (d - _softplus(u)) * inv]
        J = np.stack(cols, axis=-1) / yhat[..., None]
        return logy, J

    def _starts(self, x: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
        out = []
        for fe in (0.0, 0.5, 0.9):
            for f0 in (1.02, 1.3, 3.0):
                for alpha in (0.5, 1.0, 2.0):
                    e, e0 = fe * np.min(y), f0 * np.max(y)
                    b, c = _ols(np.log(x), np.log(y - e) - alpha * np.log(e0 - y))
                    out.append(np.array([b, min(c, -0.01), e, np.log(e0 - e), np.log(alpha)]))
        return out

    def _invert(self, p: dict[str, np.ndarray], y: np.ndarray) -> np.ndarray:
        e, e0 = p["eps_inf"], p["eps_0"]
        lhs = (y - e) / np.maximum(e0 - y, 1e-300) ** p["alpha"]
        x = (lhs / p["beta"]) ** (1.0 / p["c"])
        return np.where(y <= e, np.inf, np.where(y >= e0, 0.0, x))

    def _floor(self, p: dict[str, np.ndarray]) -> np.ndarray:
        return p["eps_inf"]

    def _to_params(self, t: np.ndarray) -> dict[str, np.ndarray]:
        out = super()._to_params(t)
        out["eps_0"] = t[:, 2] + np.exp(t[:, 3])  # fitted as ln(eps_0 - eps_inf): eps_0 > eps_inf always
        return out

    def _from_params(self, params: dict[str, float]) -> np.ndarray:
        theta = super()._from_params(params)
        theta[3] = np.log(params["eps_0"] - params["eps_inf"])
        return theta


M4 = _M4()

REGISTRY: dict[str, Estimator] = {e.name: e for e in (M1, M2, M3, M4)}


def get(name: str) -> Estimator:
    """The estimator called ``name`` (M1-M4, case-insensitive)."""
    est = REGISTRY.get(str(name).upper())
    if est is None:
        raise LawInputError(f"unknown estimator {name!r}: choose from {list(REGISTRY)}")
    return est
