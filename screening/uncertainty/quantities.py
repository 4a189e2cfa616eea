"""A card's headline quantities at in-die density levels, by the 0-D model.

Used to measure route errors against a self-parametrised card (the calibration,
:mod:`screening.uncertainty.loo`): the frictionless 0-D die (``solver.reduced.point``,
milliseconds per level) loaded to each level and unloaded, so that an error is the
difference between the two cards, not the die's, and a leave-one-out over the library
takes a minute and a half. Not checked against the FEM with friction
(docs/notes/uncertainty.md, section 7).
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr

from screening.cards.card import card_table
from screening.data.scatter import QUANTITIES
from solver.die.press import Press, Scene
from solver.errors import ParameterError
from solver.material.strength import tensile_strength
from solver.simulate import simulate


def card_quantities(card: xr.Dataset, rho_m_levels) -> dict:
    """quantity -> array over the levels (Pa, 1, Pa, Pa); NaN where the 0-D die fails or
    a level is not above the card's fill density."""
    levels = np.asarray(rho_m_levels, float)
    out = {q: np.full(levels.size, math.nan) for q in QUANTITIES}
    rho, d, beta = card["rho"].values, card["d"].values, card["beta"].values
    for i, r in _point_runs(card, levels, unload=True):
        load = r["stage"].values == 0
        out["peak_pressure"][i] = float(r["sigma_top"].values[load].max())
        ro = float(r["rho"].values[-1])
        out["rho_out"][i] = ro
        out["tensile_strength"][i] = float(tensile_strength(np.interp(ro, rho, d),
                                                            np.interp(ro, rho, beta)))
        out["residual_sigma_r"][i] = float(r["sigma_r"].values[-1])
    return out


def level_pressure(card: xr.Dataset, rho_m_levels) -> np.ndarray:
    """The punch stress (Pa) to load ``card`` to each in-die density, by the same 0-D
    model (loading only); NaN where it fails or a level is not above the fill density.
    The level variable of the model error (:mod:`~screening.uncertainty.calibration`)."""
    levels = np.asarray(rho_m_levels, float)
    out = np.full(levels.size, math.nan)
    for i, r in _point_runs(card, levels, unload=False):
        out[i] = float(r["sigma_top"].values.max())
    return out


def _point_runs(card: xr.Dataset, levels: np.ndarray, unload: bool):
    """``(i, result)`` of the frictionless 0-D die run of ``card`` to each level that lies
    above its fill density and whose run finishes ``ok``."""
    rho0 = float(card.attrs["fill_density"])
    table = card_table(card)
    for i, lv in enumerate(levels):
        if not (np.isfinite(lv) and lv > rho0 + 1e-3):
            continue
        try:
            r = simulate(table, rho0, Press(friction=0.0), Scene(), model="point",
                         to_density=float(lv), unload=unload)
        except ParameterError:
            continue
        if r.attrs.get("status") == "ok":
            yield i, r


def relative_errors(pred: dict, ref: dict) -> dict:
    """Per quantity: ``ln(pred / ref)`` (pressure, density, strength: positive values),
    ``(pred - ref) / |ref|`` for the residual radial stress."""
    out = {}
    for q in QUANTITIES:
        a, b = np.asarray(pred[q], float), np.asarray(ref[q], float)
        with np.errstate(divide="ignore", invalid="ignore"):
            if q == "residual_sigma_r":
                out[q] = (a - b) / np.abs(b)
            else:
                out[q] = np.where((a > 0) & (b > 0), np.log(a / b), np.nan)
    return out
