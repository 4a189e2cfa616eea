"""Leave-one-out records on a library of data sets, and the calibration fitted to them.

For every formulation ``T`` of the library (its self-parametrised card the reference) and
each of three sub-libraries, the planner's route to ``T`` (the caller's ``planner``:
:func:`screening.campaign.errorbars.planner` in the product) gives one record:

``loo``     every other formulation (the paper's leave-one-out);
``pure``    the pure cards only (T a blend): mixing at the largest distances;
``far``     every other formulation more than :data:`FAR` from ``T``: dilution and
            demixing at larger distances than ``loo``.

A record holds the route's method and distance score, its coefficients, and per level (the
in-die densities of ``T``'s tablets) the relative error of each headline quantity by the
0-D model (:mod:`~screening.uncertainty.quantities`), the route's level pressure
(:func:`~screening.uncertainty.calibration.route_pressure`: the largest of its input
cards' 0-D pressures to the level, what a campaign knows before the card is built), ``T``'s own
scatter, the inputs' propagated scatter, and the column model's L1 (Eq 30) of the route's
card and of the self card against ``T``'s data. :func:`fit` turns the records into a
:class:`~screening.uncertainty.calibration.Calibration`; the model error's form per
quantity (distance only, or distance and level pressure) is the one with the better
leave-one-target-out likelihood on the records (:func:`select`).
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.optimize import minimize, minimize_scalar

from screening.cards.card import composition_of
from screening.data.scatter import QUANTITIES, Scatter, scatter_of
from screening.errors import UserError
from screening.simulation.against_data import card_against_data
from screening.uncertainty.calibration import (
    GROUPS,
    P_UNIT,
    Calibration,
    route_pressure,
)
from screening.uncertainty.propagate import propagated, route_coefficients
from screening.uncertainty.quantities import card_quantities, level_pressure, relative_errors
from solver.errors import ParameterError

FAR = 0.3
SUBSETS = ("loo", "pure", "far")
FORMS = ("distance", "level")           # sigma = a + b d; sigma = a + b d + c p / P_UNIT
GROUP_NAMES = ("convex", "extrapolating")


def point_of(card, components) -> tuple:
    comp = composition_of(card)
    return tuple(float(comp.get(c, 0.0)) for c in components)


def _distance(a, b) -> float:
    return float(np.linalg.norm(np.subtract(a, b)) / math.sqrt(2))


def sub_libraries(name, cards, components):
    """(subset, known cards) for target ``name`` (module docstring)."""
    T = point_of(cards[name], components)
    others = {n: c for n, c in cards.items() if n != name}
    out = [("loo", others)]
    if max(T) < 1 - 1e-9:
        out.append(("pure", {n: c for n, c in others
                             .items() if max(point_of(c, components)) > 1 - 1e-9}))
    far = {n: c for n, c in others.items() if _distance(point_of(c, components), T) > FAR}
    if len(far) < len(others):
        out.append(("far", far))
    return out


def column_l1(card, ds) -> float:
    """Mean L1 (fraction) of the column model of ``card`` against the replicates."""
    try:
        tab = card_against_data(card, ds, model="column")
    except (UserError, ParameterError):
        return math.nan
    v = tab.L1_mean.values
    return float(np.mean(v)) / 100 if np.isfinite(v).all() else math.nan


def route_record(route, make, target_card, ds, known, components, calibration) -> dict:
    """One record (module docstring) of ``route`` to ``target_card`` (whose data set is
    ``ds``); ``make()`` builds the route's card."""
    own = scatter_of(target_card, calibration.default())
    levels = own.rho_m
    T = point_of(target_card, components)
    rec = {"method": route.method, "score": float(route.score), "inputs": list(route.inputs),
           "route": route.describe(), "levels": [float(x) for x in levels]}
    coefs = route_coefficients(route, T, lambda n: point_of(known[n], components))
    scat = [scatter_of(known[n], calibration.default()) for n in coefs]
    rec["coefficients"] = {n: float(c) for n, c in coefs.items()}
    rec["u_self"] = {q: own.at(q, levels).tolist() for q in QUANTITIES}
    rec["u_prop"] = {q: propagated(list(coefs.values()), [s.at(q, levels) for s in scat]).tolist()
                     for q in QUANTITIES}
    rec["replicate_l1"] = own.replicate_l1
    p = route_pressure(coefs, {n: level_pressure(known[n], levels) for n in coefs})
    rec["level_pressure"] = [None if not np.isfinite(x) else float(x) for x in p]
    t0 = time.perf_counter()
    try:
        card = make()
    except (UserError, ParameterError) as exc:
        rec["status"] = f"refused: {exc}"
        return rec
    rec["build_s"] = time.perf_counter() - t0
    err = relative_errors(card_quantities(card, levels), card_quantities(target_card, levels))
    rec["errors"] = {q: [None if not np.isfinite(x) else float(x) for x in v]
                     for q, v in err.items()}
    rec["l1_route"] = column_l1(card, ds)
    rec["status"] = "ok"
    return rec


def records(cards: dict, datasets: dict, planner, components, calibration, log=None,
            subsets=SUBSETS) -> list[dict]:
    """Every record of the library ``cards`` (name -> self-parametrised card) with
    ``datasets`` (name -> its data set). ``planner(point, known_cards)`` returns
    ``(route, make)`` or ``(None, None)``."""
    out = []
    self_l1 = {n: column_l1(c, datasets[n]) for n, c in cards.items()}
    for name, card in cards.items():
        for subset, known in sub_libraries(name, cards, components):
            if subset not in subsets:
                continue
            route, make = planner(point_of(card, components), known)
            if route is None or route.method == "measured":
                continue
            rec = route_record(route, make, card, datasets[name], known, components,
                               calibration)
            rec.update(target=name, subset=subset, l1_self=self_l1[name])
            out.append(rec)
            if log:
                log(rec)
    return out


def _observations(recs, quantity, group):
    """Arrays ``e, s2, d, p`` (errors, their known variance, distance scores, level
    pressures in Pa: NaN where unknown, or every one if a record has none) and the
    records' targets, of ``group``'s ok records."""
    e, s2, d, p, t = [], [], [], [], []
    for r in recs:
        if r.get("status") != "ok" or GROUPS[r["method"]] != group:
            continue
        lp = r.get("level_pressure") or [None] * len(r["errors"][quantity])
        for i, x in enumerate(r["errors"][quantity]):
            if x is None:
                continue
            e.append(x)
            s2.append(r["u_self"][quantity][i] ** 2 + r["u_prop"][quantity][i] ** 2)
            d.append(r["score"])
            p.append(np.nan if lp[i] is None else lp[i])
            t.append(r["target"])
    return np.array(e), np.array(s2), np.array(d), np.array(p, float), np.array(t)


def variance(params: dict, s2, d, p=None) -> np.ndarray:
    """``s2 + sigma^2``, ``sigma`` the model error of ``params``
    (:func:`~screening.uncertainty.calibration.model_sigma`) at distance scores ``d`` and
    level pressures ``p`` (Pa; None: ``params``' conservative end)."""
    c = float(params.get("c", 0.0))
    p_max = float(params.get("p_max", 0.0) or 0.0)
    x = np.full(np.shape(s2), p_max) if p is None else np.where(np.isfinite(p), p, p_max)
    sig = params["a"] + params["b"] * np.maximum(d, 0.0) + c * np.maximum(x, 0.0) / P_UNIT
    return s2 + sig**2


def nll(params: dict, e, s2, d, p=None) -> float:
    """Negative log-likelihood of ``e ~ N(0, s2 + sigma^2)`` (:func:`variance`)."""
    if e.size == 0:
        return 0.0
    v = variance(params, s2, d, p)
    return 0.5 * float(np.sum(np.log(2 * np.pi * v) + e**2 / v))


def fit_line(e, s2, d, p=None) -> dict:
    """Maximum likelihood ``a, b >= 0`` (and ``c >= 0`` with ``p``, the level pressures in
    Pa) of ``e ~ N(0, s2 + (a + b d + c p / P_UNIT)^2)``; without ``p``, ``c = 0``. NaN
    pressures take the largest (``p_max``, as a prediction does)."""
    if e.size == 0:
        return {"a": math.nan, "b": math.nan, "c": 0.0, "n": 0}
    x = None
    p_max = 0.0
    if p is not None:
        fin = np.isfinite(p)
        p_max = float(np.max(p[fin])) if fin.any() else 0.0
        x = np.where(fin, p, p_max) / P_UNIT

    def f(z):
        th = np.exp(z)
        sig = th[0] + th[1] * d + (th[2] * x if x is not None else 0.0)
        v = s2 + sig**2
        return 0.5 * float(np.sum(np.log(v) + e**2 / v))

    rms = float(np.sqrt(np.mean(e**2)))
    md = max(float(np.mean(d)), 1e-3)
    starts = [[rms, 1e-4], [1e-4, rms / md], [rms / 2, rms / 2 / md]]
    if x is not None:
        mx = max(float(np.mean(x)), 1e-3)
        starts = [s + [1e-4] for s in starts] + [[1e-4, 1e-4, rms / mx],
                                                 [rms / 3, rms / 3 / md, rms / 3 / mx]]
    best = None
    for x0 in starts:
        r = minimize(f, np.log(np.maximum(x0, 1e-6)), method="Nelder-Mead",
                     options={"xatol": 1e-7, "fatol": 1e-10, "maxiter": 8000})
        if best is None or r.fun < best.fun:
            best = r
    th = [0.0 if v < 1e-5 else round(float(v), 6) for v in np.exp(best.x)]
    out = {"a": th[0], "b": th[1], "c": th[2] if x is not None else 0.0, "n": int(e.size)}
    if x is not None:
        out["p_max"] = round(p_max, 1)
    return out


def _fit_form(obs, form):
    e, s2, d, p, _ = obs
    if form == "level":
        return fit_line(e, s2, d, p)
    return fit_line(e, s2, d)


def select(recs, quantity, forms=FORMS) -> dict:
    """The model-error forms of ``quantity`` (:data:`FORMS`) compared on the records: per
    form the parameter count ``k`` (both groups), the in-sample ``nll`` and ``aic``, and
    ``cv_nll``: leave one target out (all its records, every group), fit the rest, sum
    the held-out target's negative log-likelihood; ``cv_inside``: the count of held-out
    errors inside 1 and 2 sigma of that fit, of ``cv_n``. ``chosen``: the form of the
    lower ``cv_nll`` (the level form only if the records carry level pressures)."""
    obs = {g: _observations(recs, quantity, g) for g in GROUP_NAMES}
    has_p = all(np.isfinite(o[3]).any() or o[0].size == 0 for o in obs.values()) and \
        any(o[0].size for o in obs.values())
    out = {}
    for form in forms:
        if form == "level" and not has_p:
            continue
        tot = cv = 0.0
        k = 0
        z = []
        for o in obs.values():
            e, s2, d, p, t = o
            if e.size == 0:
                continue
            par = _fit_form(o, form)
            tot += nll(par, e, s2, d, p if form == "level" else None)
            k += 3 if form == "level" else 2
            for tg in np.unique(t):
                m = t == tg
                rest = tuple(a[~m] for a in o)
                if rest[0].size == 0:
                    continue
                par_cv = _fit_form(rest, form)
                pm = p[m] if form == "level" else None
                cv += nll(par_cv, e[m], s2[m], d[m], pm)
                z += list(np.abs(e[m]) / np.sqrt(variance(par_cv, s2[m], d[m], pm)))
        z = np.array(z)
        out[form] = {"k": k, "nll": round(tot, 3), "aic": round(2 * tot + 2 * k, 3),
                     "cv_nll": round(cv, 3), "cv_n": int(z.size),
                     "cv_inside": [int((z <= 1).sum()), int((z <= 2).sum())]}
    out["chosen"] = min((f for f in forms if f in out), key=lambda f: out[f]["cv_nll"])
    return out


def fit(recs: list[dict], scatters: list[Scatter], meta: dict | None = None,
        forms=FORMS) -> Calibration:
    """The calibration of ``recs``; ``scatters``: the library's own (for the default);
    ``forms``: the model-error forms to choose from (:func:`select`)."""
    model, selection = {}, {}
    for q in QUANTITIES:
        model[q] = {}
        selection[q] = select(recs, q, forms)
        for g in GROUP_NAMES:
            model[q][g] = {**_fit_form(_observations(recs, q, g), selection[q]["chosen"]),
                           "form": selection[q]["chosen"]}
        # a group without records takes the other's
        for g, other in (("convex", "extrapolating"), ("extrapolating", "convex")):
            if model[q][g]["n"] == 0:
                model[q][g] = {**model[q][other], "n": 0, "from": other}
    default = {q: round(float(np.median([s.mean(q) for s in scatters])), 6)
               for q in QUANTITIES}
    rep_l1 = float(np.median([s.replicate_l1 for s in scatters]))
    ok = [r for r in recs if r.get("status") == "ok" and np.isfinite(r.get("l1_route", np.nan))]
    selfs = {r["target"]: (r["l1_self"], r["replicate_l1"]) for r in recs
             if np.isfinite(r.get("l1_self", np.nan))}
    lam = float(np.median([a / b for a, b in selfs.values()])) if selfs else 1.0
    cal0 = Calibration(model, default, rep_l1, lam, 0.0)

    def route_u(r):
        lp = r.get("level_pressure")
        m = cal0.sigma("peak_pressure", r["method"], r["score"],
                       None if lp is None else [np.nan if x is None else x for x in lp])
        v = np.hypot(r["u_prop"]["peak_pressure"], m)
        return math.sqrt(float(np.mean(np.square(v))))

    if ok:
        floor = np.array([lam * r["replicate_l1"] for r in ok])
        up = np.array([route_u(r) for r in ok])
        obs = np.array([r["l1_route"] for r in ok])
        res = minimize_scalar(lambda k: float(np.sum((obs - np.hypot(floor, k * up)) ** 2)),
                              bounds=(0.0, 5.0), method="bounded")
        kappa = float(res.x)
    else:
        kappa = 0.5
    return Calibration(model, default, round(rep_l1, 6), round(lam, 4), round(kappa, 4),
                       meta={**dict(meta or {}), "model_selection": selection})
