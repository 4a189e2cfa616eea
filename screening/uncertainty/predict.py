"""The uncertainty of one prediction: combine the parts.

For a target on a route with coefficients ``c_i`` (:mod:`~screening.uncertainty.propagate`)
and level ``l``, per headline quantity ``q`` (all relative, 1)::

    u_rep(q, l)   = the composition's own replicate scatter (measured), else the default
    u_prop(q, l)  = sqrt(sum_i (c_i u_i(q, l))^2)          (0 for a measured card)
    u_model(q, l) = a_qg + b_qg d + c_qg p_l / P_UNIT       (0 for a measured card)
    u(q, l)       = sqrt(u_rep^2 + u_prop^2 + u_model^2)
    expected L1   = sqrt((lambda L1_rep)^2 + (kappa u_P)^2),
                    u_P = rms over levels of sqrt(u_prop^2 + u_model^2) for the pressure

``p_l`` the route's pressure of level ``l`` (the largest its input cards need to reach
it, :func:`~screening.uncertainty.calibration.route_pressure`). ``u`` is the standard
uncertainty of the composition's card (what parametrising a data set of it would give),
so a measured card's ``u`` is its replicate scatter, and the cube's ``X_std = u |X|``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from screening.data.scatter import QUANTITIES, Scatter
from screening.uncertainty.propagate import propagated


@dataclass
class Prediction:
    method: str
    distance: float
    u: dict                 # quantity -> total relative standard uncertainty per level
    parts: dict             # quantity -> {"replicate", "propagated", "model"} per level
    expected_l1: float      # fraction
    scatter_source: str     # the composition's own scatter: replicates or default

    def to_dict(self) -> dict:
        def arr(v):
            return [None if not np.isfinite(x) else round(float(x), 6) for x in v]
        return {"method": self.method, "distance": self.distance,
                "u": {q: arr(v) for q, v in self.u.items()},
                "parts": {q: {k: arr(v) for k, v in p.items()} for q, p in self.parts.items()},
                "expected_l1": round(float(self.expected_l1), 6),
                "scatter_source": self.scatter_source}

    def mean_u(self, quantity: str = "peak_pressure") -> float:
        v = np.asarray(self.u[quantity], float)
        return float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")


def predict(method: str, distance: float, coefs, input_u: dict, own: Scatter,
            own_rho_m, calibration, pressure=None) -> Prediction:
    """Combine the parts (module docstring). ``input_u``: quantity -> one array per input
    (the inputs' scatter at the levels, in ``coefs`` order); ``own``: the composition's own
    scatter (the card's if measured, else the default) evaluated at ``own_rho_m``;
    ``pressure``: the route's level pressures (Pa; None or NaN: unknown, the
    calibration's conservative end)."""
    n = len(np.atleast_1d(own_rho_m))
    u, parts = {}, {}
    for q in QUANTITIES:
        rep = own.at(q, own_rho_m)
        if method == "measured":
            prop = np.zeros(n)
            model = np.zeros(n)
        else:
            prop = propagated(coefs, input_u[q]) if len(coefs) else np.zeros(n)
            pl = None if pressure is None else np.broadcast_to(np.asarray(pressure, float), (n,))
            model = np.broadcast_to(calibration.sigma(q, method, distance, pl),
                                    (n,)).astype(float)
        u[q] = np.sqrt(rep**2 + prop**2 + model**2)
        parts[q] = {"replicate": rep, "propagated": prop, "model": model}
    p = parts["peak_pressure"]
    route_u = np.sqrt(p["propagated"] ** 2 + p["model"] ** 2)
    u_p = float(np.sqrt(np.nanmean(route_u**2))) if np.isfinite(route_u).any() else 0.0
    l1 = float(np.hypot(calibration.l1_lambda * own.replicate_l1, calibration.l1_kappa * u_p))
    return Prediction(method, float(distance), u, parts, l1, own.source)
