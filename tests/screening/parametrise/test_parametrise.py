"""Parametrisation (Eq 1-8, 13-18): round trips through the 0-D model, the FEM friction
check, the extrapolations and the card contract."""

import json

import numpy as np
import pytest
import xarray as xr

from screening.cards.card import check_card_schema
from screening.cards.mcc_ph102 import MCC_TRUE_DENSITY, mcc_ph102_table
from screening.errors import UserError
from screening.parametrise import parametrise, parametrise_report
from solver.material.dpc import DPCTable
from solver.material.strength import cohesion_friction, crushing_forces
from solver.material.strength import crushing_stresses as fracture_stresses
from solver.material.surfaces import cap_residual, eccentricity, p_a_at_A, p_a_printed

D_DIE = 11.28e-3
TARGETS = [0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9]


def dataset(table, fill, targets, *, true_density, model="point", replicates=2,
            fill_height=10e-3, friction=0.0, double_ended=True, sensor_height=None,
            mesh=(8, 16), eject=False, sweep=False):
    """A noise-free data set (docs/design.md 5.2) from the 0-D model or the FEM (with
    ``eject``: and the FE peak ejection force of each tablet, ``F_ejection_max``; with
    ``sweep`` also the ejection curves with the die-wall sensor, ``eject_sigma_r``).

    Crushing forces from the true d and beta at the plastic density at A (inverse of
    Eq 3-6; replicate 0 crushed diametrally, the others axially); out-of-die diameter =
    die diameter, height from the final plastic density.
    """
    from solver.fem import compact_fem
    from solver.reduced.point import compact

    area = np.pi * D_DIE**2 / 4
    mass = true_density * fill * area * fill_height
    if model == "point":
        runs = [compact(table, fill, to_density=r, fill_height=fill_height,
                        die_diameter=D_DIE) for r in targets]
        rho_A = [float(r.rho[int(np.argmax(r.sigma_top.values))]) for r in runs]
        rho_end = [float(r.rho[-1]) for r in runs]
    else:
        runs = compact_fem(table, fill, to_density=list(targets), friction=friction,
                           double_ended=double_ended, mesh=mesh, fill_height=fill_height,
                           die_diameter=D_DIE, sensor_height=sensor_height, eject=eject)
        if eject:
            ejected = [float(np.nanmax(r.eject_force.values[r.stage.values == 2]))
                       for r in runs]
            curves = [{k: r[v].values[r.stage.values == 2] for k, v in (
                ("eject_travel", "eject_travel"), ("eject_force", "eject_force"),
                ("eject_sigma_r", "sigma_r_swept"))} for r in runs]
            runs = [r.isel(step=r.stage.values < 2).sel(field_stage=["load", "unload"])
                    for r in runs]
        rho_A = rho_end = [float(r.rho.isel(field_stage=-1).mean()) for r in runs]
    ns = max(r.sizes["step"] for r in runs)
    nt = len(runs)
    arr = {k: np.full((nt, replicates, ns), np.nan) for k in
           ("time", "sigma_top", "sigma_bottom", "sigma_r", "height", "rho_m")}
    per = {k: np.full((nt, replicates), np.nan) for k in
           ("mass", "out_height", "out_diameter", "F_radial_max", "F_axial_max")}
    for i, r in enumerate(runs):
        n = r.sizes["step"]
        t = table.at(rho_A[i])
        h_out = mass / (true_density * area * rho_end[i])
        Fr, Fz = crushing_forces(float(t["d"]), float(t["beta"]), D_DIE, h_out)
        for j in range(replicates):
            for k in arr:
                arr[k][i, j, :n] = r[k].values
            per["mass"][i, j] = mass
            per["out_height"][i, j] = h_out
            per["out_diameter"][i, j] = D_DIE
            per["F_radial_max" if j == 0 else "F_axial_max"][i, j] = Fr if j == 0 else Fz
    data = {k: (("tablet", "replicate", "sample"), v) for k, v in arr.items()}
    data.update({k: (("tablet", "replicate"), v) for k, v in per.items()})
    ds = xr.Dataset(data, coords={"tablet": np.arange(nt), "replicate": np.arange(replicates)},
                    attrs={"true_density": float(true_density), "die_diameter": D_DIE,
                           "sensor_height": fill_height / 2 if sensor_height is None
                           else sensor_height,
                           "double_ended": int(double_ended),
                           "composition": json.dumps({"X": 1.0})})
    if eject:
        ds["F_ejection_max"] = (("tablet", "replicate"),
                                np.repeat(np.array(ejected)[:, None], replicates, axis=1),
                                {"units": "N"})
    if eject and sweep:
        ne = max(c["eject_travel"].size for c in curves)
        for k in curves[0]:
            a = np.full((nt, replicates, ne), np.nan)
            for i, c in enumerate(curves):
                a[i, :, : c[k].size] = c[k]
            ds[k] = (("tablet", "replicate", "eject_sample"), a,
                     {"units": "m" if k == "eject_travel" else "N" if k == "eject_force"
                      else "Pa"})
        ds.attrs["fill_height"] = float(fill_height)
    return ds, np.array(rho_A)


def with_alpha(t, alpha=0.03):
    return DPCTable(rho=t.rho, E=t.E, nu=t.nu, d=t.d, beta=t.beta, R=t.R, pb=t.pb,
                    alpha=np.full(t.n, alpha))


def smooth_table():
    rho = np.linspace(0.3, 1.0, 71)
    return DPCTable(rho=rho, E=12e9 * rho**3.5, nu=0.1 + 0.2 * rho, d=30e6 * rho**6,
                    beta=66 - 4 * rho, R=0.4 + 0.6 * rho, pb=2e6 * np.exp(7 * (rho - 0.3)),
                    alpha=0.03)


@pytest.fixture(scope="module", params=["mcc", "smooth"])
def case(request):
    table = with_alpha(mcc_ph102_table()) if request.param == "mcc" else smooth_table()
    ds, rho_A = dataset(table, 0.30, TARGETS, true_density=MCC_TRUE_DENSITY)
    return request.param, table, ds, rho_A


TOL = {"E": 0.01, "nu": 0.01, "pb": 0.01, "d": 0.005, "beta": 0.005, "R": 0.05}


def test_round_trip_per_tablet(case):
    """Parametrising the 0-D compaction of a known card gives that card back."""
    name, table, ds, rho_A = case
    rep = parametrise_report(ds, wall_friction=0.0)  # the 0-D die has no friction
    truth = table.at(rho_A)
    assert np.abs(rep.rho.values / rho_A - 1).max() < 1e-6
    errors = {k: np.abs(rep[k].values / truth[k] - 1) for k in TOL}
    print(name, {k: f"{100 * v.max():.3f} %" for k, v in errors.items()})
    for k, tol in TOL.items():
        assert errors[k].max() < tol, (k, errors[k])
    # Eq 16 assumes purely axial plastic flow at A; the elastic radial strain increment
    # makes the plastic one not quite axial: R is a few per cent off, not more
    assert errors["R"].max() > 1e-4


def test_round_trip_card(case):
    """The card at the tablet densities equals the truth there."""
    _, table, ds, _ = case
    card = parametrise(ds, wall_friction=0.0)
    check_card_schema(card)
    rho = np.array(json.loads(card.attrs["tablet_rho"]))
    truth = table.at(rho)
    got = card.sel(rho=rho)
    for k, tol in TOL.items():
        assert np.abs(got[k].values / truth[k] - 1).max() < tol, k
    assert card.attrs["route"] == "measured"
    assert abs(card.attrs["fill_density"] / 0.30 - 1) < 5e-3


def test_density_estimates(case):
    """Eq 18 as printed over-estimates the plastic density on the cap; the hydrostatic
    form and the out-of-die density are exact in the 0-D model."""
    _, _, ds, rho_A = case
    rep = parametrise_report(ds, wall_friction=0.0)
    eq18 = rep.rho_eq18.values / rho_A - 1
    assert np.abs(rep.rho_hydrostatic.values / rho_A - 1).max() < 1e-6
    assert np.abs(rep.rho_out.values / rho_A - 1).max() < 1e-6
    assert (eq18 > 0).all() and eq18.max() < 0.03


def test_printed_p_a_is_off_the_cap(case):
    """The p_a printed after Eq 16 misses the cap for alpha > 0; the derived one is on it."""
    _, _, ds, _ = case
    rep = parametrise_report(ds, wall_friction=0.0)
    assert np.abs(rep.cap_residual.values).max() < 1e-10
    assert np.abs(rep.cap_residual_printed.values).min() > 1e-3
    # with alpha = 0 both formulas agree
    p, q, d, b = 80e6, 40e6, 5e6, 65.0
    assert np.isclose(p_a_at_A(p, q, d, b, 0.0), p_a_printed(p, q, d, b, 0.0))
    pa = p_a_at_A(p, q, d, b, 0.03)
    R = eccentricity(p, q, pa, b, 0.03)
    assert abs(cap_residual(p, q, pa, R, d, b, 0.03)) < 1e-6 * p


def test_crushing_inverse_and_shear_line():
    Fr, Fz = crushing_forces(3e6, 64.0, D_DIE, 4e-3)
    sr, sz = fracture_stresses(Fr, Fz, D_DIE, 4e-3)
    d, beta = cohesion_friction(sr, sz)
    assert np.isclose(d, 3e6) and np.isclose(beta, 64.0)
    t = np.tan(np.radians(beta))
    assert np.isclose(13**0.5 * sr, d + 2 * sr / 3 * t)  # diametral on the shear line
    assert np.isclose(sz, d + sz / 3 * t)  # axial on the shear line


def test_loading_curve_points_follow_the_card_between_tablets(case):
    """Every loading sample is plastic loading like point A: pb from the mean loading
    curve between the tablets equals the truth there (0-D data, no friction), where the
    paper's linear interpolation between tablets is off; below the lowest tablet (where
    R, d and beta are extrapolated, so pb need not be the truth's) the card's own 0-D
    loading curve follows the data."""
    from screening.cards.card import card_table
    from screening.data.l1 import l1
    from solver.reduced.point import compact

    _, table, ds, _ = case
    card = parametrise(ds, wall_friction=0.0)
    paper = parametrise(ds, wall_friction=0.0, cap_points="tablets")
    tab = np.array(json.loads(card.attrs["tablet_rho"]))
    extra = np.setdiff1d(card.rho.values, paper.rho.values)
    extra = extra[(extra > tab[0]) & (extra < tab[-1])]
    assert card.attrs["n_loading_points"] > 2 * (tab.size - 1)
    assert extra.size == 2 * (tab.size - 1)
    err = np.abs(card.pb.sel(rho=extra).values / table.at(extra)["pb"] - 1)
    err_paper = np.abs(np.interp(extra, paper.rho.values, paper.pb.values)
                       / table.at(extra)["pb"] - 1)
    c = ds.isel(tablet=0, replicate=0)
    a = int(np.nanargmax(c.sigma_top.values))
    curve = {}
    for k, cd in (("loading", card), ("tablets", paper)):
        r = compact(card_table(cd), cd.attrs["fill_density"], to_density=float(c.rho_m[a]),
                    fill_height=10e-3, die_diameter=D_DIE)
        load = r.stage.values == 0
        curve[k] = l1(r.rho_m.values[load], r.sigma_top.values[load],
                      c.rho_m.values[: a + 1], c.sigma_top.values[: a + 1])
    print(f"pb between tablets: loading points {100 * err.max():.3f} %, tablets only "
          f"{100 * err_paper.max():.3f} %; lowest tablet's loading L1 "
          f"{100 * curve['loading']:.3f} % against {100 * curve['tablets']:.3f} %")
    assert err.max() < 0.01
    assert err_paper.max() > 2 * err.max()
    assert curve["loading"] < 0.005 and curve["loading"] < 0.5 * curve["tablets"]


def test_janssen_mean_stress_inverts_the_sensor():
    """A sensor reading made from K, mu by Janssen gives K back; the mean stress is the
    average of sigma_p exp(-4 mu K z / D) over the friction length; mu = 0 is the
    identity."""
    from solver.die.janssen import janssen_mean_stress

    K, mu, H, D, sp = 0.45, 0.25, 4e-3, D_DIE, 120e6
    for length, zs in ((H / 2, H / 2), (H, 0.6 * H)):
        sr = K * sp * np.exp(-4 * mu * K * zs / D)
        sz, srm, Kg = janssen_mean_stress(sp, sr, length, zs, D, mu)
        z = np.linspace(0, length, 20001)
        mean = np.trapezoid(sp * np.exp(-4 * mu * K * z / D), z) / length
        assert Kg == pytest.approx(K, rel=1e-10)
        assert sz == pytest.approx(mean, rel=1e-8) and srm == pytest.approx(K * mean)
    sz, srm, _ = janssen_mean_stress(sp, 50e6, H / 2, H / 2, D, 0.0)
    assert sz == sp and srm == pytest.approx(50e6)
    # a sample at no punch stress stays finite
    out = janssen_mean_stress(np.array([0.0, 1e3]), np.array([1e5, 1e6]), H, H, D, 0.3)
    assert all(np.isfinite(o).all() for o in out)


def test_friction_correction_gives_back_the_punch_curve():
    """Double-ended FEM data with mu = 0.2, parametrised with that friction: simulating
    the card with it gives back the punch-stress curve; without the correction the
    card carries the friction and the simulation counts it twice."""
    from screening.simulation.against_data import card_against_data as validate

    table = with_alpha(mcc_ph102_table())
    ds, _ = dataset(table, 0.30, [0.6, 0.7, 0.8, 0.9], true_density=MCC_TRUE_DENSITY,
                    model="fem", friction=0.2, replicates=2, mesh=(8, 8))
    ds["out_diameter"][:] = D_DIE
    l1 = {}
    for corr in (True, False):
        card = parametrise(ds, wall_friction=0.2, friction_correction=corr)
        l1[corr] = float(validate(card, ds, mesh=(8, 8)).L1_mean.mean())
    print(f"L1 with the friction correction {l1[True]:.2f} %, without {l1[False]:.2f} %")
    assert l1[True] < 0.6 * l1[False]
    assert l1[True] < 1.5
    # the card's rho_m(sigma) (what mixing reads) is its own frictionless 0-D curve
    from screening.cards.card import card_table
    from solver.reduced.point import compact

    card = parametrise(ds, wall_friction=0.2)
    s, rl = card.sigma.values, card.rho_m_load.values
    r = compact(card_table(card), card.attrs["fill_density"], to_pressure=0.95 * s[-1],
                fill_height=10e-3, die_diameter=D_DIE)
    load = r.stage.values == 0
    at = np.linspace(0.1, 0.9, 9) * s[-1]
    # 4.5e-3: at 0.6 of the peak (rho_m 0.823, by a kink of the card's pb table) the data
    # set's curve, time-converged (FEM with increments=400), gives 0.8230 against the 0-D
    # curve's 0.8192; the FEM's old uniform increments (a point every 0.015 of rho_m there)
    # read 0.8216, inside the former 3e-3 by their interpolation error
    np.testing.assert_allclose(np.interp(at, s, rl), np.interp(at, r.sigma_top.values[load],
                                                               r.rho_m.values[load]), atol=4.5e-3)


def test_extrapolations_bounded_and_monotone(case):
    from screening.parametrise import FrictionNotIdentified

    _, _, ds, _ = case
    with pytest.warns(FrictionNotIdentified):
        card = parametrise(ds)
    rho = card.rho.values
    assert rho[0] == pytest.approx(card.attrs["fill_density"]) and rho[-1] == 1.0
    for k in ("E", "nu", "d", "beta", "R", "pb", "alpha"):
        assert np.isfinite(card[k].values).all(), k
    for k in ("d", "R", "pb", "E"):
        assert (np.diff(card[k].values) >= 0).all(), k
    tab = np.array(json.loads(card.attrs["tablet_rho"]))
    at_n = card.sel(rho=tab[-1])
    assert card.E.values[-1] <= 2 * float(at_n.E) and card.pb.values[-1] <= 100 * float(at_n.pb)
    assert card.d.values[-1] <= 2 * float(at_n.d) and card.R.values[-1] <= 2 * float(at_n.R)
    assert card.E.values[0] == pytest.approx(0.1e9) and card.pb.values[0] == pytest.approx(1e6)
    assert (card.alpha.values == 0.03).all()
    # the sigma-grid functions: from 0, monotone, rho_out below rho_m_load (elastic part)
    assert card.sigma.values[0] == 0
    assert (np.diff(card.rho_m_load.values) >= 0).all()
    assert (np.diff(card.rho_out.values) >= 0).all()
    assert (card.rho_out.values <= card.rho_m_load.values + 1e-12).all()


def test_friction_estimators_against_fem():
    """Single-ended FEM with mu = 0.2: the Janssen estimator (K measured at the sensor)
    recovers it within 10 %; the paper's K from beta (Eq 8) does not."""
    table = with_alpha(mcc_ph102_table())
    ds, _ = dataset(table, 0.30, [0.7, 0.8, 0.9], true_density=MCC_TRUE_DENSITY,
                    model="fem", friction=0.2, double_ended=False, sensor_height=2.0e-3,
                    replicates=2)
    rep = parametrise_report(ds)
    mu_j = rep.mu_janssen.values
    print("janssen", mu_j, "paper", rep.mu_paper.values)
    assert np.abs(mu_j / 0.2 - 1).max() < 0.10
    card = parametrise(ds)
    assert card.attrs["wall_friction_estimator"] == "janssen"
    assert card.attrs["wall_friction"] == pytest.approx(np.mean(mu_j))
    assert np.isfinite(card.attrs["wall_friction_paper"])


def test_double_ended_without_ejection_forces_identifies_no_friction(case):
    """No friction signal: estimator none, no friction, no correction; the paper's estimate
    is still reported (and used when asked for)."""
    from screening.parametrise import FrictionNotIdentified

    _, _, ds, _ = case
    with pytest.warns(FrictionNotIdentified):
        card = parametrise(ds)
    assert np.isnan(card.attrs["wall_friction_janssen"])
    assert card.attrs["wall_friction_estimator"] == "none"
    assert card.attrs["wall_friction"] == 0.0 and card.attrs["friction_correction"] == 0
    assert card.attrs["wall_friction_paper"] > 0.1
    paper = parametrise(ds, friction="paper")
    assert paper.attrs["wall_friction_estimator"] == "paper"
    assert paper.attrs["wall_friction"] == pytest.approx(card.attrs["wall_friction_paper"])


def test_user_errors(case):
    _, _, ds, _ = case
    with pytest.raises(UserError, match="missing variable 'F_axial_max'"):
        parametrise(ds.drop_vars("F_axial_max"))
    bad = ds.copy()
    bad["F_axial_max"] = bad["F_axial_max"] * 0.1
    with pytest.raises(UserError, match="tablet 0: crushing stresses"):
        parametrise(bad)


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=200, deadline=None)
@given(K=st.floats(0.05, 1.5), mu=st.floats(0.0, 0.6), H=st.floats(1e-3, 15e-3),
       frac=st.floats(0.05, 1.0), double=st.booleans(), sp=st.floats(1e5, 5e8))
def test_janssen_mean_stress_property(K, mu, H, frac, double, sp):
    """For any K, mu and geometry, a sensor reading made by Janssen gives K back (while
    ``4 mu K z / D < 1``: beyond, a second K gives the same reading and the smaller is
    returned), and the mean stress lies between the far-end and the punch stress."""
    from hypothesis import assume

    from solver.die.janssen import janssen_mean_stress

    length = H / 2 if double else H
    zs = frac * length
    assume(4 * mu * K * zs / D_DIE < 0.99)
    sr = K * sp * np.exp(-4 * mu * K * zs / D_DIE)
    sz, srm, Kg = janssen_mean_stress(sp, sr, length, zs, D_DIE, mu)
    assert Kg == pytest.approx(K, rel=1e-8)
    assert sp * np.exp(-4 * mu * K * length / D_DIE) * (1 - 1e-12) <= sz <= sp * (1 + 1e-12)
    assert srm == pytest.approx(K * sz, rel=1e-12)


@settings(max_examples=300, deadline=None)
@given(p=st.floats(1e6, 3e8), ratio=st.floats(0.05, 2.0), R=st.floats(0.1, 1.5),
       d=st.floats(1e4, 2e7), beta=st.floats(20.0, 75.0), alpha=st.floats(0.0, 0.1))
def test_cap_through_a_point_property(p, ratio, R, d, beta, alpha):
    """p_a_on_cap puts (p, q) on the cap of Eq 10 whenever the point lies below the shear
    line, and says NaN otherwise."""
    from solver.material.surfaces import cap_factor, p_a_on_cap

    q = ratio * p
    pa = p_a_on_cap(p, q, R, d, beta, alpha)
    below = q / cap_factor(beta, alpha) < d + p * np.tan(np.radians(beta))
    if not below:
        assert np.isnan(pa)
        return
    assert -d / np.tan(np.radians(beta)) < pa < p
    assert abs(cap_residual(p, q, pa, R, d, beta, alpha)) <= 1e-7 * p
