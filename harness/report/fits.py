"""Fits of frame rate against scene size, as in the paper's figure 7.

The paper plots FPS(N) for N = 1,464 x 4^k triangles with two curves, ``a / log N`` and
``a / log^2 N``, *anchored at the first point*: the constant is fixed by the smallest scene,
``a = FPS_1 * log^p N_1``, and the curve then predicts the rest. An ideal kd-tree has
O(log N) traversal per ray, so FPS ~ 1 / log N; the 1 / log^2 N curve is the pessimistic
bound. Besides the anchored constant we also fit ``a`` by least squares, and give R^2 of
each fit against the measured points.

The logarithm is natural. Its base only rescales ``a`` (log_b N = ln N / ln b), so the shape
of the curves, their predictions and R^2 do not depend on it.

Library use::

    from harness.report.fits import fit_all
    for f in fit_all(triangles, fps):
        f.label, f.a, f.r2, f.predict([1e6])
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Fit", "fit", "fit_all", "model", "r_squared", "POWERS", "METHODS"]

POWERS = (1, 2)             # FPS = a / log^p N
METHODS = ("anchored", "lsq")


def _check(n, fps) -> tuple[np.ndarray, np.ndarray]:
    n = np.asarray(n, dtype=np.float64).ravel()
    y = np.asarray(fps, dtype=np.float64).ravel()
    if n.shape != y.shape:
        raise ValueError(f"fit: {n.size} scene sizes but {y.size} frame rates")
    if n.size == 0:
        raise ValueError("fit: no points")
    if not (np.isfinite(n).all() and np.isfinite(y).all()):
        raise ValueError("fit: scene sizes and frame rates must be finite")
    if (n <= 1).any():
        raise ValueError("fit: scene sizes must be > 1 (log N must be positive)")
    return n, y


def model(n, a: float, power: int):
    """``a / ln(N)^power`` (array or scalar)."""
    return a / np.log(np.asarray(n, dtype=np.float64)) ** power


def r_squared(y, y_hat) -> float:
    """Coefficient of determination 1 - SS_res / SS_tot; NaN when SS_tot is 0 (fewer than 2
    distinct values: R^2 is undefined there)."""
    y = np.asarray(y, dtype=np.float64)
    y_hat = np.asarray(y_hat, dtype=np.float64)
    ss_tot = float(((y - y.mean()) ** 2).sum())
    if y.size < 2 or ss_tot == 0.0:
        return math.nan
    return 1.0 - float(((y - y_hat) ** 2).sum()) / ss_tot


@dataclass(frozen=True)
class Fit:
    power: int      # 1: a / log N, 2: a / log^2 N
    method: str     # "anchored" (a from the first point, as in figure 7) or "lsq"
    a: float
    r2: float
    points: int

    @property
    def label(self) -> str:
        curve = "a/log N" if self.power == 1 else "a/log² N"
        return f"{curve} ({'anchored at first point' if self.method == 'anchored' else 'least squares'})"

    def predict(self, n):
        return model(n, self.a, self.power)


def fit(n, fps, power: int = 1, method: str = "anchored") -> Fit:
    """Fit FPS(N) = a / ln(N)^power.

    ``method="anchored"``: a = FPS_1 * ln(N_1)^power with point 1 the smallest N (the
    paper's figure 7). ``method="lsq"``: a minimises sum (FPS_i - a x_i)^2 with
    x_i = 1 / ln(N_i)^power, i.e. a = sum(x y) / sum(x^2).
    """
    if power not in POWERS:
        raise ValueError(f"fit: power must be one of {POWERS}, got {power!r}")
    if method not in METHODS:
        raise ValueError(f"fit: method must be one of {METHODS}, got {method!r}")
    n, y = _check(n, fps)
    order = np.argsort(n, kind="stable")
    n, y = n[order], y[order]
    x = 1.0 / np.log(n) ** power
    if method == "anchored":
        a = float(y[0] / x[0])
    else:
        a = float((x * y).sum() / (x * x).sum())
    return Fit(power, method, a, r_squared(y, a * x), int(n.size))


def fit_all(n, fps) -> list[Fit]:
    """The four fits: (1/log N, 1/log^2 N) x (anchored, least squares)."""
    return [fit(n, fps, p, m) for p in POWERS for m in METHODS]
