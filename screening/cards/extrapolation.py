"""Section 3.4 of the paper: a card's table beyond the densities its data support.

Both the parametrisation (below the lowest tablet, above the densest) and demixing
(where a demixed value rests on extrapolated inputs) complete a card the same way:

* at the low end, E and p_b follow a quadratic from a start value at the fill density
  (0.1 GPa and 1.0 MPa, :data:`E_START`, :data:`PB_START`, or half the first supported
  value when that is lower, so the quadratic rises) to the first supported value,
  matching its slope there when that keeps the quadratic monotone, else with zero slope
  at the start (:func:`quadratic_start`); the other parameters are held or continued
  linearly (:func:`linear_low`);
* at the high end, p_b follows ``c1 exp(-c2 (c3 - rho)) + c4`` fitted to the highest
  0.05-wide window of supported density (:func:`pb_high`), E, d and R a bounded linear
  continuation (:func:`linear_high`). The paper does not say how E is continued; the
  linear continuation capped at :data:`LINEAR_CAP` times the last value is monotone and
  bounded as rho -> 1.

>>> import numpy as np
>>> q = quadratic_start(0.3, 1e6, 0.5, 10e6, 0.0)
>>> [round(float(q(r)) / 1e6, 3) for r in (0.3, 0.4, 0.5)]
[1.0, 7.75, 10.0]
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.optimize import OptimizeWarning, curve_fit

from screening.errors import UserError
from solver.material.dpc import DPCTable

E_START = 0.1e9    # Pa: the low-density quadratic of E starts here at the fill density
PB_START = 1.0e6   # Pa: and that of p_b here
PB_WINDOW = 0.05   # p_b's high-density fit uses the highest 0.05 of supported density
PB_CAP = 100.0     # p_b(1) <= PB_CAP x the last supported value
LINEAR_CAP = 2.0   # d, R, E at rho = 1 <= LINEAR_CAP x the last supported value


def quadratic_start(r0, start, r1, v1, slope):
    """The rising quadratic from ``min(start, v1 / 2)`` at ``r0`` to ``v1`` at ``r1``
    (a function of rho): with ``slope`` at ``r1`` when that keeps it monotone on
    ``[r0, r1]``, else with zero slope at ``r0``."""
    v0 = min(start, 0.5 * v1)
    h = r1 - r0
    c = (v0 - v1 + slope * h) / h**2
    if slope >= 0 and slope - 2 * c * h >= 0:
        return lambda r: v1 + slope * (r - r1) + c * (r - r1) ** 2
    return lambda r: v0 + (v1 - v0) * ((r - r0) / h) ** 2


def pb_high(rho, pb, grid):
    """p_b beyond the densest supported density ``rho[-1]``, on ``grid``.

    ``c1 exp(-c2 (c3 - rho)) + c4`` with c3 fixed at ``rho[-1]`` (c1 exp(-c2 c3) is one
    constant), fitted to the highest :data:`PB_WINDOW` of ``rho``, widened to the three
    densest points when it holds fewer, with c1, c2 > 0, 0 <= c4 <= p_b(rho[-1]); when
    that fails (concave data, two points) the log-linear continuation of the last two.
    Continuous at ``rho[-1]``, capped at :data:`PB_CAP` times its value. Returns the
    values and the fit constants."""
    rho = np.asarray(rho, float)
    pb = np.asarray(pb, float)
    rn, pn = rho[-1], pb[-1]
    sel = rho >= rn - PB_WINDOW
    if sel.sum() < 3 and rho.size >= 3:
        sel = np.arange(rho.size) >= rho.size - 3
    x, y = rho[sel], pb[sel]
    b0 = np.log(pb[-1] / pb[-2]) / (rho[-1] - rho[-2]) if rho.size >= 2 else 10.0
    b0 = float(np.clip(b0, 1e-3, 500))

    def f(r, c1, c2, c4):
        return c1 * np.exp(-c2 * (rn - r)) + c4

    fitted = None
    if x.size >= 3:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", OptimizeWarning)
                c, _ = curve_fit(f, x, y, p0=(pn, b0, 0.0),
                                 bounds=([0, 0, 0], [np.inf, 500, pn]), max_nfev=2000)
            if np.all(np.abs(f(x, *c) / y - 1) < 0.05):
                fitted = c
        except (RuntimeError, ValueError):
            fitted = None
    if fitted is None:
        fitted = (pn, b0, 0.0)
    v = f(np.asarray(grid, float), *fitted)
    v = v * pn / f(rn, *fitted)
    return np.minimum(v, PB_CAP * pn), {"c1": float(fitted[0]), "c2": float(fitted[1]),
                                        "c3": float(rn), "c4": float(fitted[2])}


def linear_high(rho, v, grid, cap=LINEAR_CAP):
    """The last supported slope (not negative) continued, at most ``cap`` x the last
    value."""
    s = (v[-1] - v[-2]) / (rho[-1] - rho[-2]) if len(rho) >= 2 else 0.0
    return np.minimum(v[-1] + max(s, 0.0) * (np.asarray(grid) - rho[-1]), cap * v[-1])


def linear_low(rho, v, grid, floor=0.1):
    """The first supported slope (not negative) continued downwards, between ``floor`` x
    the first value and the first value."""
    s = (v[1] - v[0]) / (rho[1] - rho[0]) if len(rho) >= 2 else 0.0
    return np.clip(v[0] + max(s, 0.0) * (np.asarray(grid) - rho[0]), floor * v[0], v[0])


def slope_at_start(rho, v) -> float:
    """The slope of the first two supported values (0 with one)."""
    return (v[1] - v[0]) / (rho[1] - rho[0]) if len(rho) >= 2 else 0.0


def build_table(rho, values: dict, fill_density: float, alpha=0.03):
    """A card's table from values on supported densities (ascending ``rho``: a
    parametrisation's tablets, a demixed card's fitted nodes) plus the section 3.4
    continuations: down to ``fill_density`` (the quadratics of E and pb,
    :func:`linear_low` of d and R, nu and beta held; ``alpha`` a number, or values on
    ``rho`` held beyond them) and up to full density
    (:func:`pb_high`, :func:`linear_high`), then d, R, pb made non-decreasing. Returns
    (DPCTable, info dict)."""
    rho = np.asarray(rho, float)
    v = {k: np.asarray(values[k], float) for k in ("E", "nu", "d", "beta", "R", "pb")}
    r0, r1, rn = float(fill_density), rho[0], rho[-1]
    if not r0 < r1:
        raise UserError(f"fill density {r0:.4g} is not below the lowest tablet density "
                        f"{r1:.4g}")
    low = np.linspace(r0, r1, 9)[:-1]
    high = np.concatenate([np.arange(rn + 0.01, 0.975, 0.01), [0.98, 0.99, 1.0]])
    high = high[high > rn + 1e-9]
    grid = np.concatenate([low, rho, high])
    out = {}
    for k, start in (("E", E_START), ("pb", PB_START)):
        q = quadratic_start(r0, start, r1, v[k][0], slope_at_start(rho, v[k]))
        out[k] = [q(low)]
    out["E"].append(v["E"])
    out["E"].append(linear_high(rho, v["E"], high, cap=LINEAR_CAP))
    out["pb"].append(v["pb"])
    pb_top, pb_fit = pb_high(rho, v["pb"], high)
    out["pb"].append(pb_top)
    for k in ("d", "R"):
        out[k] = [linear_low(rho, v[k], low), v[k], linear_high(rho, v[k], high)]
    for k in ("nu", "beta"):
        out[k] = [np.full(low.size, v[k][0]), v[k], np.full(high.size, v[k][-1])]
    table = {k: np.concatenate(a) for k, a in out.items()}
    for k in ("d", "R", "pb"):
        table[k] = np.maximum.accumulate(table[k])
    info = {"pb_high_fit": pb_fit, "n_low": int(low.size), "n_high": int(high.size)}
    a = np.asarray(alpha, float)
    a = np.full(grid.size, float(a)) if a.ndim == 0 else np.concatenate(
        [np.full(low.size, a[0]), a, np.full(high.size, a[-1])])
    return DPCTable(rho=grid, alpha=a, **table), info
