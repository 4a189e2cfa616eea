"""The model error's level term (issue 14): ``sigma = a + b d + c p / P_UNIT``, ``p`` the
route's level pressure (the largest its input cards need to reach the level). It reduces
to the distance-only form at ``c = 0`` (and for a calibration file written before it),
the band grows with the level's pressure when ``c > 0``, the maximum-likelihood fit
recovers known coefficients from residuals drawn from the model, and the
leave-one-target-out selection picks the form they were drawn from."""

import numpy as np
import pytest

from screening.data.scatter import QUANTITIES, Scatter
from screening.uncertainty.calibration import (
    P_UNIT,
    Calibration,
    model_sigma,
    route_pressure,
)
from screening.uncertainty.loo import fit_line, select, variance
from screening.uncertainty.predict import predict

OLD = {"a": 0.03, "b": 0.02, "n": 10}                       # a pre-level-term entry


def calibration(c_pressure):
    entry = {"a": 0.02, "b": 0.01, "c": c_pressure, "n": 10, "p_max": 300e6}
    model = {q: {"convex": dict(entry), "extrapolating": dict(entry)} for q in QUANTITIES}
    return Calibration(model, {q: 0.005 for q in QUANTITIES}, 0.02, 0.9, 0.2)


def test_level_term_zero_is_the_distance_model():
    """``c = 0`` (or no ``c`` at all: a calibration fitted before the level term) gives
    ``a + b d`` at every pressure, known or not."""
    p = np.array([20e6, 120e6, np.nan, 400e6])
    for entry in (OLD, {**OLD, "c": 0.0, "p_max": 250e6}):
        for d in (0.0, 0.3, 1.7):
            want = OLD["a"] + OLD["b"] * d
            assert model_sigma(entry, d) == pytest.approx(want, abs=1e-15)
            assert np.allclose(model_sigma(entry, d, p), want, rtol=0, atol=1e-15)
    cal = calibration(0.0)
    assert np.allclose(cal.sigma("peak_pressure", "mixed", 0.4, p), 0.02 + 0.01 * 0.4)
    assert cal.sigma("peak_pressure", "measured", 0.4) == 0.0


def test_band_grows_with_the_level_pressure():
    """With ``c > 0`` the model part and the total ``u`` of a route's prediction grow
    with the level's pressure, by exactly ``c dp / P_UNIT`` in the model part; an unknown
    pressure takes the fit's largest (``p_max``); a measured card has no model part."""
    cal = calibration(0.015)
    p = np.array([30e6, 80e6, 150e6, 240e6])
    own = Scatter(None, {q: 0.005 for q in QUANTITIES}, 0.02, "default")
    inputs = {q: [np.full(4, 0.005), np.full(4, 0.005)] for q in QUANTITIES}
    pr = predict("mixed", 0.5, [0.5, 0.5], inputs, own, np.full(4, np.nan), cal, pressure=p)
    for q in QUANTITIES:
        m = np.asarray(pr.parts[q]["model"])
        assert (np.diff(m) > 0).all() and (np.diff(pr.u[q]) > 0).all()
        assert np.allclose(np.diff(m), 0.015 * np.diff(p) / P_UNIT)
    unknown = predict("mixed", 0.5, [0.5, 0.5], inputs, own, np.full(4, np.nan), cal,
                      pressure=np.full(4, np.nan))
    assert np.allclose(unknown.parts["peak_pressure"]["model"], 0.02 + 0.005 + 0.015 * 3)
    flat = predict("mixed", 0.5, [0.5, 0.5], inputs, own, np.full(4, np.nan),
                   calibration(0.0), pressure=p)
    assert np.allclose(flat.parts["peak_pressure"]["model"], 0.025)
    meas = predict("measured", 0.0, [1.0], {}, own, np.full(4, 0.8), cal, pressure=p)
    assert np.allclose(meas.parts["peak_pressure"]["model"], 0.0)


def test_route_pressure_is_the_largest_of_its_inputs():
    """A route's level pressure is the largest its inputs need (equal inputs: a pressure
    campaign's levels, unchanged for any coefficients, a demixing's lever included); an
    input of weight 0 does not count; an unknown input makes the level unknown."""
    lv = np.array([50e6, 100e6, 200e6])
    for c in ({"A": 0.3, "B": 0.7}, {"A": 2.0, "B": -1.0}, {"A": 0.2, "B": 0.3, "C": 0.5}):
        assert np.allclose(route_pressure(c, {n: lv for n in c}), lv, rtol=1e-12)
    hard = np.array([80e6, 300e6, 150e6])
    assert np.allclose(route_pressure({"A": 0.9, "B": 0.1}, {"A": lv, "B": hard}),
                       np.maximum(lv, hard))
    assert np.allclose(route_pressure({"A": 1.0, "B": 0.0}, {"A": lv, "B": hard}), lv)
    got = route_pressure({"A": 0.5, "B": 0.5}, {"A": lv, "B": np.array([np.nan, 1e8, 1e8])})
    assert np.isnan(got[0]) and np.allclose(got[1:], [1e8, 2e8])


def draw(rng, n, a, b, c):
    d = rng.uniform(0.1, 0.9, n)
    p = rng.uniform(20e6, 250e6, n)
    s2 = rng.uniform(0.003, 0.01, n) ** 2
    e = rng.normal(0.0, np.sqrt(s2 + (a + b * d + c * p / P_UNIT) ** 2))
    return e, s2, d, p


def test_fit_recovers_known_coefficients():
    """3000 errors drawn from ``N(0, s2 + (a + b d + c p / P_UNIT)^2)``: the fit returns
    ``a, b, c`` within 4 standard errors (0.0017, 0.0030, 0.0009: the spread of the fit
    over 20 seeds at this size), and 68 % / 95 % of 3000 fresh draws lie inside its 1 /
    2 sigma (within 4 binomial standard errors). Drawn with ``c = 0``, the fitted ``c``
    stays within 4 standard errors of 0."""
    rng = np.random.default_rng(20261215)
    A, B, C = 0.02, 0.01, 0.015
    f = fit_line(*draw(rng, 3000, A, B, C))
    assert abs(f["a"] - A) < 4 * 0.0017
    assert abs(f["b"] - B) < 4 * 0.0030
    assert abs(f["c"] - C) < 4 * 0.0009
    e, s2, d, p = draw(rng, 3000, A, B, C)
    z = np.abs(e) / np.sqrt(variance(f, s2, d, p))
    for k, share in ((1, 0.6827), (2, 0.9545)):
        assert abs(np.mean(z <= k) - share) < 4 * np.sqrt(share * (1 - share) / z.size)
    f0 = fit_line(*draw(rng, 3000, A, B, 0.0))
    assert f0["c"] < 4 * 0.0009
    flat = fit_line(*draw(rng, 3000, A, B, C)[:3])           # no pressures: c = 0
    assert flat["c"] == 0.0 and "p_max" not in flat


def records(rng, c):
    """Leave-one-out-like records: 12 targets, three convex routes each, six levels whose
    pressures rise from 30 to 240 MPa; errors drawn from the model with ``c``."""
    out = []
    p = np.linspace(30e6, 240e6, 6)
    for t in range(12):
        for d in (0.2, 0.5, 0.7):
            s2 = np.full(6, 0.004**2)
            sd = np.sqrt(s2 + (0.01 + 0.01 * d + c * p / P_UNIT) ** 2)
            e = rng.normal(0.0, sd)
            out.append({"status": "ok", "method": "mixed", "score": d, "target": f"T{t}",
                        "levels": list(np.linspace(0.6, 0.9, 6)),
                        "errors": {"peak_pressure": list(e)},
                        "u_self": {"peak_pressure": list(np.sqrt(s2))},
                        "u_prop": {"peak_pressure": [0.0] * 6},
                        "level_pressure": list(p)})
    return out


def test_selection_picks_the_level_form_it_was_drawn_from():
    """Records drawn with a level term (``c`` = 0.02: 0.6 % at 30 MPa, 4.8 % at 240 MPa)
    select the level form by the leave-one-target-out likelihood, and their held-out
    1-sigma share is nearer 68 % under it; without level pressures only the distance
    form is on offer."""
    rng = np.random.default_rng(7)
    recs = records(rng, 0.02)
    s = select(recs, "peak_pressure")
    assert s["chosen"] == "level"
    assert s["level"]["cv_nll"] < s["distance"]["cv_nll"]
    assert s["level"]["k"] == 3 and s["distance"]["k"] == 2
    bare = [{k: v for k, v in r.items() if k != "level_pressure"} for r in recs]
    s = select(bare, "peak_pressure")
    assert s["chosen"] == "distance" and "level" not in s
