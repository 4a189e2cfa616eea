"""Wall friction from the ejection force (issue 15): the estimators, the frictionless
round trip with default options, the virtual press's friction recovered, and what the
parametrisation does where the data carry no friction signal."""

import json
import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from screening.cards.mcc_ph102 import MCC_TRUE_DENSITY, mcc_ph102_table
from screening.errors import UserError
from screening.parametrise import FrictionNotIdentified, parametrise, parametrise_report
from screening.parametrise.ejection import (
    SWEEP_END,
    friction_standard_error,
    model_ejection,
    residual_state,
    simple_friction,
    sweep_end,
    sweep_friction,
    sweep_integrals,
)
from tests.screening.library_cards import library_card, library_dataset
from tests.screening.parametrise.test_parametrise import D_DIE, TARGETS, dataset, with_alpha

TOL = {"E": 0.01, "nu": 0.01, "d": 0.01, "beta": 0.01, "pb": 0.01, "R": 0.05}


def fem_ejected(table, fill, targets, friction, mesh=(4, 4), sweep=False):
    """A noise-free double-ended FE data set with the FE's peak ejection force of each
    tablet (the same for its two replicates); with ``sweep`` also the ejection curves and
    the die-wall sensor through the ejection."""
    return dataset(table, fill, targets, true_density=MCC_TRUE_DENSITY, model="fem",
                   friction=friction, mesh=mesh, eject=True, sweep=sweep)


@pytest.fixture(scope="module", params=[False, True], ids=["residual", "sweep"])
def frictionless(request):
    table = with_alpha(mcc_ph102_table())
    ds, rho_A = fem_ejected(table, 0.30, TARGETS, 0.0, sweep=request.param)
    return table, ds, rho_A


def card_errors(card, table):
    rho = np.array(json.loads(card.attrs["tablet_rho"]))
    truth = table.at(rho)
    return {k: float(np.abs(card.sel(rho=rho)[k].values / truth[k] - 1).max()) for k in TOL}


def test_a_frictionless_set_with_ejection_forces_comes_back_with_default_options(frictionless):
    """Issue 15's must-show: the frictionless double-ended data set whose default
    parametrisation (the paper's friction estimate, 0.2-0.3) moved R by +40-48 % now reads
    no friction from its ejection forces and gives the card back (E, nu, d, beta, p_b
    within 1 %, R within 5 %; R's few per cent are Eq 16's axial-flow assumption, as in
    the 0-D round trip)."""
    table, ds, _ = frictionless
    assert np.abs(ds["F_ejection_max"].values).max() < 1e-3  # N: a frictionless die
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the friction is identified: no warning
        card = parametrise(ds)
    err = card_errors(card, table)
    paper = card_errors(parametrise(ds, friction="paper"), table)
    print("default", {k: f"{100 * v:.2f} %" for k, v in err.items()},
          "paper's estimate", {k: f"{100 * v:.2f} %" for k, v in paper.items()})
    assert card.attrs["wall_friction_estimator"] == "ejection"
    assert card.attrs["wall_friction"] < 1e-4
    for k, tol in TOL.items():
        assert err[k] < tol, (k, err[k])
    assert paper["R"] > 2 * TOL["R"]  # what the default did before


def test_simple_estimate_is_coulomb_on_the_residual_stress():
    """mu = F / (sigma_r,res pi D h) with the sensor's residual reading and the gap at the
    end of unloading; per tablet sum F / sum (sigma_r,res pi D h)."""
    ds, _ = dataset(with_alpha(mcc_ph102_table()), 0.30, [0.7, 0.8],
                    true_density=MCC_TRUE_DENSITY)
    s_res, h_res = residual_state(ds)
    last = np.isfinite(ds["sigma_r"].values).sum(axis=-1) - 1
    i, j = np.indices(last.shape)
    np.testing.assert_allclose(s_res, ds["sigma_r"].values[i, j, last])
    np.testing.assert_allclose(h_res, ds["height"].values[i, j, last])
    assert np.isnan(simple_friction(ds)).all()  # no ejection force
    ds["F_ejection_max"] = (("tablet", "replicate"), np.full((2, 2), 300.0), {"units": "N"})
    np.testing.assert_allclose(simple_friction(ds), 300.0 / (s_res * math.pi * D_DIE * h_res))
    # per tablet: from the replicates' sums (a point sensor in a blend reads its grains)
    ds["F_ejection_max"][0, 1] = 600.0
    wall = s_res * math.pi * D_DIE * h_res
    np.testing.assert_allclose(simple_friction(ds, per_tablet=True),
                               [900.0 / wall[0].sum(), 600.0 / wall[1].sum()])


def test_column_refinement_recovers_a_known_friction():
    """Double-ended FE data with mu = 0.2 and their ejection forces: the simple Coulomb
    estimate reads high (the push's Poisson coupling, the residual stress's profile); the
    column-refined one is closer."""
    table = with_alpha(mcc_ph102_table())
    ds, _ = fem_ejected(table, 0.30, [0.65, 0.75, 0.85], 0.2, mesh=(6, 6))
    card = parametrise(ds)
    simple = card.attrs["wall_friction_ejection_simple"]
    print(f"simple {simple:.4f}, column {card.attrs['wall_friction']:.4f}")
    assert card.attrs["wall_friction_estimator"] == "ejection"
    assert card.attrs["ejection_model"] == "column" and card.attrs["ejection_converged"] == 1
    assert abs(card.attrs["wall_friction"] / 0.2 - 1) < 0.10
    assert abs(card.attrs["wall_friction"] / 0.2 - 1) < abs(simple / 0.2 - 1)
    rep = json.loads(card.attrs["report"])
    assert len(rep["mu_ejection_column"]) == 3 and all(1.0 < k < 1.2 for k in
                                                       rep["kappa_column"])
    simple_card = parametrise(ds, ejection_model="simple")
    assert simple_card.attrs["wall_friction"] == pytest.approx(simple)


def test_the_sweep_integrals_of_a_steady_slide():
    """A force that builds up (static) and then slides at ``mu p pi D h`` while the sensor
    reads p: the sweep starts where the force reaches 90 % of its peak and ends at
    ``s_end``, and its ratio is mu; samples beyond ``s_end`` (an exit, an uncovered sensor)
    do not count."""
    mu, p, h = 0.2, 40e6, 4e-3
    tr = np.linspace(0.0, 3e-3, 61)
    slide = mu * p * math.pi * D_DIE * h
    f = np.where(tr < 0.2e-3, slide * tr / 0.2e-3, slide)
    sr = np.where(tr < 2e-3, p, 0.0)  # uncovered at 2 mm
    num, den = sweep_integrals(tr, f, sr, h, D_DIE, 1.8e-3)
    assert num / den == pytest.approx(mu, rel=1e-12)
    num, den = sweep_integrals(tr, f, sr, h, D_DIE, 2.9e-3)  # past the uncovering
    assert num / den > 1.3 * mu
    assert all(np.isnan(sweep_integrals(tr[:2], f[:2], sr[:2], h, D_DIE, 1e-3)))
    # the window: half the tablet's height double-ended (the sensor at mid-height), the
    # sensor's height single-ended, never past the exit
    assert sweep_end(4e-3, 10e-3, 5e-3, True) == pytest.approx(0.9 * 2e-3)
    assert sweep_end(4e-3, 10e-3, 1.5e-3, False) == pytest.approx(0.9 * 1.5e-3)
    assert sweep_end(8e-3, 10e-3, 5e-3, True) == pytest.approx(0.9 * 1e-3)
    assert sweep_end(4e-3, 10e-3, 5e-3, True, fraction=1.0) == pytest.approx(2e-3)


def _swept_means(edges, p0, slope):
    """The swept sensor's samples on the travel ``edges``: the exact mean of the wall
    pressure ``p0 (1 + slope s)`` over each increment ``(s_(k-1), s_k]`` (the FEM's
    ``sigma_r_swept``), the first sample the reading at rest."""
    lo, hi = edges[:-1], edges[1:]
    return np.r_[p0, p0 * (1 + slope * 0.5 * (lo + hi))]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.02, 1.0), min_size=3, max_size=40),
       st.floats(0.05, 0.95), st.floats(-300.0, 300.0))
def test_the_sweep_integrals_do_not_depend_on_where_the_increments_fall(steps, cut, slope):
    """The sweep's quadrature: a tablet sliding at a constant force past a sensor whose
    wall pressure varies linearly over the swept side, sampled on any increments (the
    swept sensor's mean over each) with one sample at ``s_end``: both integrals are the
    exact ones, ``F (s_end - s_1)`` and ``pi D h int p ds``, whatever the increments."""
    mu, p0, h, s1 = 0.2, 30e6, 3.6e-3, 1e-5
    inc = np.asarray(steps) / np.sum(steps) * 2e-3
    edges = np.r_[0.0, s1, s1 + np.cumsum(inc)]
    s_end = float(edges[2 + int(cut * (edges.size - 3))])
    slide = mu * p0 * math.pi * D_DIE * h
    f = np.where(edges > 0, slide, 0.0)
    num, den = sweep_integrals(edges, f, _swept_means(edges, p0, slope), h, D_DIE, s_end)
    exact = p0 * ((s_end - s1) + 0.5 * slope * (s_end**2 - s1**2))
    assert num == pytest.approx(slide * (s_end - s1), rel=1e-9)
    assert den == pytest.approx(math.pi * D_DIE * h * exact, rel=1e-9)


def test_the_sweep_ends_at_its_end_inside_a_coarse_increment():
    """The FE push grows its increments, so ``s_end`` falls inside one: the sweep is cut
    there (the increment's mean over the part before ``s_end``), and so reads the same
    window on coarse and fine increments, where the trapezoid over the samples before
    ``s_end`` ended at the last of them (here half the window) and halved a coarse
    increment's weight. Wall pressure rising 60 % towards the lower face."""
    p0, h, slope, s_end = 30e6, 3.6e-3, 300.0, 1.8e-3
    fine = np.r_[0.0, np.linspace(1e-5, 2e-3, 400)]
    coarse = np.r_[0.0, 1e-5 * 2.0 ** np.arange(8), 2.0e-3]  # ... 0.64, 1.28 mm, 2 mm
    slide = 0.2 * p0 * math.pi * D_DIE * h
    ratio = []
    for tr in (fine, coarse):
        f = np.where(tr > 0, slide, 0.0)
        num, den = sweep_integrals(tr, f, _swept_means(tr, p0, slope), h, D_DIE, s_end)
        ratio.append(num / den)
    assert ratio[1] == pytest.approx(ratio[0], rel=0.05)
    # the fine sampling's is the exact one over the window
    exact = slide * (s_end - 1e-5) / (math.pi * D_DIE * h * p0 * (
        (s_end - 1e-5) + 0.5 * slope * (s_end**2 - 1e-10)))
    assert ratio[0] == pytest.approx(exact, rel=1e-3)


def test_the_sweep_of_a_homogeneous_tablet_over_a_share_of_its_travel():
    """On FE data of one homogeneous powder (mu 0.2, the standard mesh) the sweep over a
    share of the lower half, divided by the card's FEM ratio over the same share, gives
    the friction within 3 % from 70 % of the sweep to all of it (the default 90 %:
    within 1 %), though the unrefined sweep itself rises with the share (the lower part
    of a pushed tablet carries more wall pressure; docs/notes/ejection.md, "The sweep's
    quadrature"). Shorter sweeps, next to the mid-plane, lean on the card's 2-D field
    there: half the sweep reads 6 % low at the densest tablet. The model's sweep over a
    share comes from the same runs as its default one."""
    table = with_alpha(mcc_ph102_table())
    ds, _ = dataset(table, 0.30, [0.65, 0.75, 0.85], true_density=MCC_TRUE_DENSITY,
                    model="fem", friction=0.2, mesh="standard", eject=True, sweep=True)
    default = sweep_friction(ds, per_tablet=True)
    np.testing.assert_array_equal(sweep_friction(ds, per_tablet=True, fraction=SWEEP_END),
                                  default)
    assert np.all(sweep_friction(ds, per_tablet=True, fraction=0.5) < default)
    card = parametrise(ds)
    rho_A = np.array(json.loads(card.attrs["report"])["rho_m_A"], float)
    shares = (0.7, SWEEP_END, 1.0)
    run = model_ejection(card, ds, rho_A, 0.2, "fem", basis_="sweep", sweep_fractions=shares)
    np.testing.assert_array_equal(run[f"mu_sweep_{SWEEP_END:g}"], run["mu_sweep"])
    for w in shares:
        refined = sweep_friction(ds, per_tablet=True, fraction=w) / (run[f"mu_sweep_{w:g}"] / 0.2)
        print(w, refined)
        assert np.all(np.abs(refined / 0.2 - 1) < (0.01 if w == SWEEP_END else 0.03))


def test_the_sensor_sweep_recovers_a_known_friction():
    """Double-ended FE data with mu = 0.2, their ejection curves and the die-wall sensor
    through the ejection: the default reads the sweep and refines it by one FEM run of
    the card; within 3 % of the truth, and closer than the residual-state estimate of the
    same data without the sensor."""
    table = with_alpha(mcc_ph102_table())
    ds, _ = dataset(table, 0.30, [0.65, 0.75, 0.85], true_density=MCC_TRUE_DENSITY,
                    model="fem", friction=0.2, mesh=(6, 6), eject=True, sweep=True)
    card = parametrise(ds)
    assert card.attrs["ejection_basis"] == "sweep" and card.attrs["ejection_model"] == "fem"
    without = parametrise(ds.drop_vars(["eject_sigma_r"]))
    assert without.attrs["ejection_basis"] == "residual"
    mu, old = card.attrs["wall_friction"], without.attrs["wall_friction"]
    print(f"sweep {card.attrs['wall_friction_ejection_simple']:.4f} -> {mu:.4f}, "
          f"residual {without.attrs['wall_friction_ejection_simple']:.4f} -> {old:.4f}")
    assert abs(mu / 0.2 - 1) < 0.03
    assert abs(mu / 0.2 - 1) < abs(old / 0.2 - 1)


def test_no_friction_signal_warns_once_and_leaves_the_cap_alone(frictionless):
    """Double-ended data without ejection forces: estimator 'none', no friction and no
    correction of point A (the card is the one --wall-friction 0 gives), one warning that
    says what would identify the friction."""
    table, ds, _ = frictionless
    plain = ds.drop_vars(["F_ejection_max", "eject_travel", "eject_force", "eject_sigma_r"],
                         errors="ignore")
    with pytest.warns(FrictionNotIdentified) as record:
        card = parametrise(plain, where="x.nc")
    assert len(record) == 1
    msg = str(record[0].message)
    assert "x.nc" in msg and "F_ejection_max" in msg and "wall_friction" in msg
    assert card.attrs["wall_friction_estimator"] == "none"
    assert card.attrs["wall_friction"] == 0.0 and card.attrs["friction_correction"] == 0
    given = parametrise(plain, wall_friction=0.0)
    for k in TOL:
        np.testing.assert_array_equal(card[k].values, given[k].values)
    # the explicit choices
    assert parametrise(plain, friction="paper").attrs["wall_friction_estimator"] == "paper"
    with pytest.warns(FrictionNotIdentified):
        assert parametrise(plain, friction="janssen").attrs["wall_friction_estimator"] == "none"
    with pytest.raises(UserError, match="F_ejection_max"):
        parametrise(plain, friction="ejection")
    with pytest.raises(UserError, match="ejection_model"):
        parametrise(ds, ejection_model="fast")
    with pytest.raises(UserError, match="friction = 'x'"):
        parametrise_report(plain, friction="x")


# the bundled library (double-ended virtual press, ejection forces and the sensor through
# the ejection), default parametrisation: the refined sweep friction against the truth (the
# data set's wall_friction), docs/notes/ejection.md, "The sensor sweep" and "The sweep's
# quadrature". Any above 10 % is a strict xfail with its reason, so that a better
# estimator shows up here (none since the quadrature took MCC25-DCPD50-STA25 from +14.0 to
# +7.8 %).
HIGH: dict[str, tuple[float, str]] = {}


def _library_params():
    from screening.virtual_press.blend import composition_name
    from screening.virtual_press.library import LIBRARY_FORMULATIONS

    out = []
    for comp in LIBRARY_FORMULATIONS:
        name = composition_name(comp)
        marks = []
        if name in HIGH:
            marks.append(pytest.mark.xfail(strict=True, reason=f"{HIGH[name][0]:+} %: "
                                           f"{HIGH[name][1]}"))
        out.append(pytest.param(name, marks=marks, id=name))
    return out


@pytest.mark.parametrize("name", _library_params())
def test_the_virtual_press_friction_from_its_ejection_forces(name):
    """Issue 15's must-show: the virtual press's friction within 10 % from its ejection
    forces on double-ended data, with the default options (the sensor sweep refined by
    one FEM run of the card: the library records the sensor through the ejection). The
    cards are the session's shared ones (tests/screening/library_cards.py)."""
    ds, card = library_dataset(name), library_card(name)
    assert ds.attrs["double_ended"] == 1 and "F_ejection_max" in ds and "eject_sigma_r" in ds
    truth = ds.attrs["wall_friction"]
    mu, sweep = card.attrs["wall_friction"], card.attrs["wall_friction_ejection_simple"]
    print(f"{name}: truth {truth:.4f}, sweep {sweep:.4f}, refined {mu:.4f} "
          f"({100 * (mu / truth - 1):+.1f} %), paper {card.attrs['wall_friction_paper']:.4f}")
    assert card.attrs["wall_friction_estimator"] == "ejection"
    assert card.attrs["ejection_basis"] == "sweep" and card.attrs["ejection_model"] == "fem"
    assert abs(mu / truth - 1) < 0.10


def test_the_friction_standard_error_is_the_jackknife_of_the_fills():
    """The fill-to-fill standard error of the ejection friction: 0 for identical fills;
    for fills whose ejection forces are one fill's times f_j the estimate (a ratio of
    sums) is mu f_mean, and its jackknife is exactly the standard error of a mean,
    ``mu sd(f) / sqrt(n)``. On the library's cards it is carried, scaled to the refined
    value, as ``wall_friction_ejection_se`` (a few % of the estimate, most for the blends
    holding starch: docs/notes/ejection.md)."""
    import xarray as xr

    one = library_dataset("MCC100").isel(replicate=[0])
    n = 8
    same = xr.concat([one] * n, dim="replicate", data_vars="all")
    mu = float(np.nanmean(simple_friction(same, per_tablet=True)))
    assert friction_standard_error(same) == pytest.approx(0.0, abs=1e-12 * mu)
    f = 1 + 0.1 * np.sin(np.arange(n))
    scaled = same.copy(deep=True)
    for k in ("eject_force", "F_ejection_max"):
        scaled[k] = scaled[k] * xr.DataArray(f, dims="replicate")
    assert float(np.nanmean(simple_friction(scaled, per_tablet=True))) == pytest.approx(
        mu * f.mean(), rel=1e-9)
    assert friction_standard_error(scaled) == pytest.approx(
        mu * f.std(ddof=1) / math.sqrt(n), rel=1e-9)
    card = library_card("MCC25-DCPD50-STA25")
    se, mu_card = card.attrs["wall_friction_ejection_se"], card.attrs["wall_friction"]
    assert 0 < se < 0.1 * mu_card
