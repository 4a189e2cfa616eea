"""Compaction data set -> formulation card: the automated parametrisation (Eq 1-8, 13-18).

Input: one formulation's data set (:mod:`screening.data.dataset`). Output: a card
(:mod:`screening.cards.card`) with route ``measured``. The steps:

1. per compaction, point A and the unloading fit (:mod:`screening.parametrise.compaction`);
2. per tablet, replicates averaged: crushing stresses, d and beta, wall friction, p_a, R,
   pb, with point A at the tablet's height-averaged stress under that friction
   (:mod:`screening.parametrise.tablets`);
3. the card's table: the tablets, the cap points of the loading curves, section 3.4's
   extrapolations, and the sigma functions (:mod:`screening.parametrise.table`).

Where this departs from the paper (docs/design.md says why, with the measurements): the
p_a after Eq 16 (the print has a wrong denominator), the density of Eq 18 (hydrostatic
elastic strain), point A friction-corrected, pb also from the loading curves, the wall
friction from the ejection force where the data have it
(:mod:`screening.parametrise.ejection`), and none (with a warning) where the data carry
no friction signal. ``density="eq18"``, ``friction="paper"``,
``friction_correction=False`` and ``cap_points="tablets"`` give the paper's procedure.

Use: ``card = parametrise(ds)``; ``parametrise_report(ds)`` gives the per-tablet table.
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import xarray as xr

from screening.cards.card import make_card
from screening.data.scatter import scatter_attrs
from screening.errors import UserError
from screening.io.composition import composition_from_json
from screening.parametrise.compaction import NOISE
from screening.parametrise.ejection import EJECTION_MODELS, friction_standard_error, refine
from screening.parametrise.ejection import basis as ejection_basis
from screening.parametrise.loading_curve import loading_curves
from screening.parametrise.table import (
    build_table,
    friction_geometry,
    sigma_functions,
    with_loading_points,
)
from screening.parametrise.tablets import (
    FRICTION_CHOICES,
    FRICTION_ESTIMATORS,
    NOT_IDENTIFIED,
    parametrise_report,
)

CAP_POINTS = ("loading", "tablets")
# on a single-ended press the wall friction only takes load off the lower punch: a lower
# punch peak above the upper one by more than sensor noise is a mislabelled file
BOTTOM_OVER_TOP = 0.05


def check_punches(ds: xr.Dataset, where: str = "data set") -> None:
    """Refuse single-ended data (``double_ended = 0``) whose lower punch peaks more than
    :data:`BOTTOM_OVER_TOP` above the upper one in some compaction (swapped punch
    channels, or a double-ended press): the Janssen friction of such data is nonsense
    (a friction of 1.98 from a data set with sigma_bottom = 1.3 sigma_top)."""
    if str(ds.attrs.get("double_ended")) not in ("0", "False"):
        return
    with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # all-NaN (missing) replicates
        top = np.nanmax(ds["sigma_top"].values, axis=-1)
        bottom = np.nanmax(ds["sigma_bottom"].values, axis=-1)
        ratio = bottom / top
    ratio = np.where(np.isfinite(ratio) & (top > 0), ratio, -np.inf)
    t, r = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
    if ratio[t, r] > 1 + BOTTOM_OVER_TOP:
        n = int((ratio > 1 + BOTTOM_OVER_TOP).sum())
        raise UserError(
            f"{where}: tablet {t}, replicate {r}: peak sigma_bottom {bottom[t, r] / 1e6:.4g} "
            f"MPa is {100 * (ratio[t, r] - 1):.0f} % above peak sigma_top "
            f"{top[t, r] / 1e6:.4g} MPa ({n} of {int(np.isfinite(top).sum())} compactions "
            "so) on a single-ended press (double_ended = 0), where wall friction only "
            "lowers the bottom punch stress: are sigma_top and sigma_bottom swapped, or "
            "is the press double-ended?")


class FrictionNotIdentified(UserWarning):
    """The data set carries no wall-friction signal; the card is parametrised without
    friction (``wall_friction_estimator = "none"``)."""


NOT_IDENTIFIED_MESSAGE = (
    "{where}: the wall friction is not identified: a double-ended press with its sensor "
    "at mid-height records equal punch stresses and no ejection force is given, so the "
    "card takes wall_friction = 0 with point A at the mean punch stress (the die-wall "
    "friction stays lumped into the cap: the punch curve comes back in a frictionless "
    "simulation, the stress and density distribution inside the tablet do not). To "
    "identify it, give the peak ejection force per compaction (F_ejection_max; import-csv: "
    "F_ejection_max_N or eject_file), single-ended data with the sensor off mid-height, "
    "or a known coefficient (wall_friction=, --wall-friction)")


def parametrise(ds: xr.Dataset, *, alpha: float = 0.03, where: str = "data set",
                density: str = "hydrostatic", friction: str = "auto",
                cap_points: str = "loading", wall_friction: float | None = None,
                friction_correction: bool = True, name: str | None = None,
                ejection_model: str = "auto") -> xr.Dataset:
    """Data set -> card with route ``measured`` (Eq 1-8, 13-18).

    ``density``: which tablet density keys the table (``hydrostatic``, the default;
    ``eq18`` as printed in the paper; ``out_of_die``). ``friction``: the estimator for
    ``wall_friction``: ``auto`` (the default) takes the ejection force where the data
    have it (``F_ejection_max``), else Janssen's K measured at the sensor where the punch
    stresses carry the friction (single-ended), else none; ``ejection`` and ``janssen``
    (which falls back like ``auto``) name one; ``paper`` is K from beta (Eq 8), biased
    high. ``ejection_model``: how the estimate from the ejection force is refined
    (:mod:`screening.parametrise.ejection`): ``fem`` by one standard FEM run of the card,
    ``column`` by the column model's ejection, ``simple`` not at all; ``auto`` (the
    default) is ``fem`` where the data carry the die-wall sensor during ejection (the
    sensor-sweep basis: the correction is the 2-D wall profile's, which the column lacks;
    a few seconds) and ``column`` otherwise. The card records the basis
    (``ejection_basis``) and the model. ``wall_friction``: a
    known coefficient (``wall_friction_estimator = "given"``). Where the data carry no
    friction signal (double-ended, no ejection force) the card takes ``wall_friction =
    0`` without friction correction (``wall_friction_estimator = "none"``) and a
    :class:`FrictionNotIdentified` warning says what would identify it.
    ``cap_points``: ``tablets`` is the paper (the cap at each tablet's point A, section
    3.4 below the lowest); ``loading`` (the default) adds pb at points of the mean
    loading curve between and below the tablets (:mod:`screening.parametrise.loading_curve`).
    The per-tablet report (:func:`parametrise_report`) is attached as the JSON
    attribute ``report``; every friction estimate as ``wall_friction_janssen``,
    ``wall_friction_paper``, ``wall_friction_ejection_simple`` and
    ``wall_friction_ejection``, with ``wall_friction_ejection_se`` the refined value's
    standard error from the fill-to-fill scatter
    (:func:`~screening.parametrise.ejection.friction_standard_error`).
    """
    if friction not in FRICTION_CHOICES:
        raise UserError(f"{where}: friction = {friction!r}, expected one of "
                        f"{FRICTION_CHOICES}")
    if ejection_model not in EJECTION_MODELS + ("auto",):
        raise UserError(f"{where}: ejection_model = {ejection_model!r}, expected one of "
                        f"{('auto',) + EJECTION_MODELS}")
    if ejection_model == "auto":
        ejection_model = "fem" if ejection_basis(ds) == "sweep" else "column"
    if cap_points not in CAP_POINTS:
        raise UserError(f"{where}: cap_points = {cap_points!r}, expected one of {CAP_POINTS}")
    if wall_friction is not None and not (math.isfinite(wall_friction)
                                          and 0 <= wall_friction < 5):
        raise UserError(f"{where}: wall_friction = {wall_friction!r}, expected 0 <= mu < 5")
    check_punches(ds, where)
    opts = dict(alpha=alpha, where=where, density=density, friction_correction=friction_correction)
    rep = parametrise_report(ds, friction=friction, wall_friction=wall_friction, **opts)
    used = rep.attrs["wall_friction_estimator"]
    simple = _mean(rep["mu_ejection"].values)
    se = friction_standard_error(ds) if used == "ejection" else float("nan")
    ejection = {"wall_friction_ejection_simple": simple, "wall_friction_ejection": simple,
                "wall_friction_ejection_se": se}
    if used == "ejection" and ejection_model != "simple":
        def card_for(mu):
            r = parametrise_report(ds, wall_friction=mu, **opts)
            return _card(ds, r, alpha=alpha, where=where, density=density,
                         cap_points=cap_points, name=name)

        fit = refine(ds, card_for, rep["mu_ejection"].values, rep["rho_m_A"].values,
                     ejection_model)
        card = fit["card"]
        report = json.loads(card.attrs["report"])
        report[f"mu_ejection_{ejection_model}"] = _listed(fit["mu_tablet"])
        report[f"kappa_{ejection_model}"] = _listed(fit["model_run"]["kappa"])
        report[f"mu_ejection_{ejection_model}_force_match"] = _listed(fit["mu_force_match"])
        ejection.update(wall_friction_ejection=fit["mu"],
                        wall_friction_ejection_se=se * fit["mu"] / simple if simple > 0
                        else se,
                        ejection_iterations=fit["iterations"],
                        ejection_converged=int(fit["converged"]),
                        ejection_history=json.dumps(fit["history"]))
        card.attrs.update(report=json.dumps(report), wall_friction_estimator="ejection")
    else:
        card = _card(ds, rep, alpha=alpha, where=where, density=density,
                     cap_points=cap_points, name=name)
        if used == NOT_IDENTIFIED:
            warnings.warn(NOT_IDENTIFIED_MESSAGE.format(where=where), FrictionNotIdentified,
                          stacklevel=2)
    card.attrs.update(ejection_model=ejection_model if used == "ejection" else "",
                      ejection_basis=ejection_basis(ds) if used == "ejection" else "",
                      **ejection)
    return card


def _listed(v) -> list:
    return [None if not np.isfinite(x) else float(x) for x in np.asarray(v, float)]


def _mean(v) -> float:
    v = np.asarray(v, float)
    return float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")


def _card(ds: xr.Dataset, rep: xr.Dataset, *, alpha, where, density, cap_points,
          name) -> xr.Dataset:
    """The card of the per-tablet report ``rep`` (its friction and correction)."""
    rho = rep["rho"].values
    order = np.argsort(rho)
    if (np.diff(rho[order]) <= 0).any():
        raise UserError(f"{where}: two tablets have the same density ({rho[order].tolist()})")
    if "fill_density" in ds.attrs:
        fill = float(ds.attrs["fill_density"])
        fill_how = "data set attribute fill_density"
    else:
        fill = float(np.nanmean(rep["rho_m_fill"].values))
        fill_how = (f"in-die density at the last sample before the punch stress exceeds "
                    f"{NOISE:g} x peak (mean over compactions)")
    vals = {k: rep[k].values[order] for k in ("E", "nu", "d", "beta", "R", "pb")}
    for k, v in vals.items():
        if not np.isfinite(v).all():
            i = int(order[np.argmin(np.isfinite(v))])
            raise UserError(f"{where}: tablet {i}: {k} is not finite (check its unloading and "
                            "crushing data)")
    table, info = build_table(rho[order], vals, fill, alpha)
    n_loading = 0
    curves = loading_curves(ds, friction_geometry(ds, rep))
    if cap_points == "loading":
        table, info, n_loading = with_loading_points(curves, table, rho[order], vals,
                                                      rep["rho_m_A"].values[order], fill,
                                                      alpha, info)
    mu = {e: _mean(rep[f"mu_{e}"].values) for e in FRICTION_ESTIMATORS}
    used = rep.attrs["wall_friction_estimator"]
    wall = float(rep.attrs["wall_friction"])
    sigma, rho_m_load, rho_out, _ = sigma_functions(curves, rep["rho_m_A"].values, rho, fill)
    comp = composition_from_json(ds.attrs["composition"], where)
    card = make_card(table, true_density=float(ds.attrs["true_density"]), fill_density=fill,
                     wall_friction=wall, composition=comp, route="measured", sources=[where],
                     sigma=sigma, rho_m_load=rho_m_load, rho_out=rho_out,
                     name=name or ds.attrs.get("name"))
    card.attrs.update(
        wall_friction_estimator=used,
        wall_friction_janssen=mu["janssen"],
        wall_friction_paper=mu["paper"],
        density_estimate=density,
        skipped_compactions=rep.attrs["skipped_compactions"],
        fill_density_from=fill_how,
        tablet_rho=json.dumps(rho[order].tolist()),
        cap_points=cap_points,
        friction_correction=int(rep.attrs["friction_correction"]),
        n_loading_points=n_loading,
        pb_high_fit=json.dumps(info["pb_high_fit"]),
        report=json.dumps({k: [None if not np.isfinite(x) else float(x) for x in
                               rep[k].values.astype(float)] for k in rep.data_vars}),
    )
    card.attrs.update(scatter_attrs(ds))     # the replicate scatter (issue 14)
    return card
