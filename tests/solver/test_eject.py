"""The FEM's ejection stage checked against physics: no force in a frictionless die,
Coulomb (and Janssen) friction on the residual wall stress, the balance of punch and wall
forces, mesh convergence, the free tablet after it has left the die, the mirrored half
model against the full one, and robustness at the extremes."""

import numpy as np
import pytest

from screening.cards.mcc_ph102 import mcc_ph102_table
from solver.die.press import Press, Scene, choose_fidelity
from solver.errors import ParameterError
from solver.fem import compact_fem
from solver.fem.eject import SWEEP_POINTS
from solver.fem.newton import NEWTON_TOL
from solver.fem.risk import risk_readout
from solver.material.dpc import DPCTable
from solver.reduced.column import compact_column
from solver.schema import RISK_VARS, STAGE_EJECT, STAGE_UNLOAD
from solver.simulate import simulate

MCC = mcc_ph102_table()
D = 11.28e-3
AREA = np.pi * D**2 / 4
DCPD_LIKE = DPCTable(rho=[0.45, 0.6, 0.75, 0.9, 0.99], E=[2e9, 6e9, 14e9, 25e9, 35e9],
                     nu=[0.15, 0.18, 0.22, 0.25, 0.27], d=[0.2e6, 1e6, 3e6, 8e6, 15e6],
                     beta=[50, 55, 60, 62, 63], R=[0.5, 0.6, 0.7, 0.8, 0.9],
                     pb=[5e6, 60e6, 250e6, 900e6, 3e9], alpha=0.03)


def _eject(mesh="standard", friction=0.2, eject_friction=None, double_ended=False, **kw):
    if "to_density" not in kw:
        kw.setdefault("to_pressure", 150e6)
    return compact_fem(kw.pop("tables", MCC), kw.pop("fill_density", 0.3), friction=friction,
                       eject_friction=eject_friction, mesh=mesh, double_ended=double_ended,
                       eject=True, **kw)


def _stages(r):
    ej = r.stage.values == STAGE_EJECT
    un = int(np.nonzero(r.stage.values == STAGE_UNLOAD)[0][-1])
    return ej, un


@pytest.fixture(scope="module")
def frictional():
    return _eject(friction=0.2)


@pytest.mark.parametrize("mesh", ["coarse", "standard"])
def test_frictionless_die_ejects_with_no_force_and_leaves_a_stress_free_tablet(mesh):
    r = _eject(mesh, friction=0.0)
    assert r.attrs["status"] == "ok"
    ej, _ = _stages(r)
    # zero to the solver tolerance
    assert np.abs(r.eject_force.values[ej]).max() <= NEWTON_TOL * 150e6 * AREA
    # uniform compaction leaves a compatible plastic strain, but the radial release at
    # the die exit takes the tablet through states of low p and high q: part of it yields
    # on the shear line (the capping mechanism), which leaves a self-equilibrated field
    assert 0 < r.shear_yield_fraction.values[ej].max() < 0.3
    f = r.sel(field_stage="eject")
    s = np.stack([f[k].values for k in ("sigma_rr", "sigma_zz", "sigma_tt", "sigma_rz")])
    assert r.attrs["eject_free_axial_force"] <= 0.02 * np.abs(s).max() * AREA


@pytest.mark.parametrize("mu", [0.1, 0.2])
def test_peak_ejection_force_is_friction_on_the_residual_wall_stress(mu):
    """Frictionless compaction leaves a uniform residual radial stress sigma_r; ejecting
    with friction mu, the lower punch must overcome mu sigma_r pi D h, raised by the
    Poisson coupling of the axial push into the radial stress: with K0 = nu / (1 - nu) the
    Janssen slab solution from the free top face is F = A sigma_r / K0 (exp(4 mu K0 h / D)
    - 1)."""
    r = _eject(friction=0.0, eject_friction=mu)
    assert r.attrs["status"] == "ok"
    ej, un = _stages(r)
    sr, h = float(r.sigma_r_mean.values[un]), float(r.height.values[un])
    assert float(r.sigma_r.values[un]) == pytest.approx(sr, rel=1e-6)  # uniform
    peak = float(r.eject_force.values[ej].max())
    assert peak == pytest.approx(mu * sr * np.pi * D * h, rel=0.05)
    nu = float(MCC.at(float(r.rho.sel(field_stage="unload").mean()))["nu"])
    k0 = nu / (1 - nu)
    assert peak == pytest.approx(AREA * sr / k0 * np.expm1(4 * mu * k0 * h / D), rel=5e-3)


def test_forces_balance_through_ejection(frictional):
    r = frictional
    assert r.attrs["status"] == "ok"
    ej, _ = _stages(r)
    force = r.eject_force.values[ej]
    wall = r.wall_force.values[ej]
    top = r.sigma_top.values[ej] * AREA
    peak = force.max()
    # the lower punch's load is what the wall's friction takes; the top face is free
    assert np.abs(force + wall - top).max() <= 1e-6 * peak
    assert np.abs(top).max() <= 1e-6 * peak
    assert force.min() >= -1e-6 * peak  # the punch only pushes
    assert peak / (np.pi * D * r.height.values[ej][0]) > 1e6  # a real ejection stress
    # the tablet travels until its lower face is at the die top (single-ended: the fill)
    assert r.eject_travel.values[ej][-1] == pytest.approx(10e-3, rel=1e-9)
    contact = r.contact_height.values[ej]
    assert np.all(np.diff(contact) <= 1e-12) and contact[-1] == 0.0
    assert abs(force[-1]) <= 1e-6 * peak


@pytest.mark.parametrize("ns", [pytest.param([2, 4, 8, 16], id="to 16"),
                                pytest.param([2, 4, 8, 16, 32], id="to 32",
                                             marks=pytest.mark.slow)])
def test_mesh_convergence_of_the_peak_ejection_force(ns):
    """Errors of the peak force on n x n meshes against the finest: the observed order
    (slope of log error vs log h) is about 1.65 (measured 1.64 to 16, 1.66 to 32)."""
    peaks = [float(np.nanmax(_eject((n, n), friction=0.0, eject_friction=0.2)
                             .eject_force.values)) for n in ns]
    err = np.abs(np.array(peaks[:-1]) - peaks[-1])
    order = np.polyfit(np.log(1.0 / np.array(ns[:-1])), np.log(err), 1)[0]
    assert order > 1.4, (peaks, order)
    assert err[-1] < 1e-4 * peaks[-1]


def test_the_free_tablet_is_self_equilibrated_with_a_free_side(frictional):
    r = frictional
    _, un = _stages(r)
    f = r.sel(field_stage="eject")
    s = np.stack([f[k].values for k in ("sigma_rr", "sigma_zz", "sigma_tt", "sigma_rz")])
    scale = np.abs(s).max() * AREA
    assert scale > 0  # friction left a residual field
    assert r.attrs["eject_free_axial_force"] <= 0.02 * scale
    assert abs(r.attrs["eject_free_hoop_force"]) <= 1e-3 * scale
    # the side face, away from its two corners, carries no radial stress
    side = f.sigma_rr.values[2:-2, -1]
    assert np.sqrt(np.mean(side**2)) <= 0.03 * float(r.sigma_r_mean.values[un])
    # the tablet grew out of the die
    assert r.tablet_diameter.values[-1] > D


def test_out_of_die_recovery_is_the_elastic_release_of_the_wall_stress():
    """A uniformly compacted tablet (frictionless die) releases sigma_r = sigma_t = -s
    elastically out of the die: eps_r = (1 - nu) s / E and eps_z = -2 nu s / E, so the
    out-of-die axial change is -2 nu / (1 - nu) times the radial recovery (a Poisson
    contraction: the tablet gets thinner). The shear yielding at the exit (some 13 % of
    the volume, measured) adds plastic strain: 1.5 % on the radial and 4 % on the axial
    recovery on the coarse mesh."""
    r = _eject("coarse", friction=0.0)
    _, un = _stages(r)
    risk = risk_readout(r, MCC)
    t = MCC.at(float(risk.tablet_density))
    nu, E = float(t["nu"]), float(t["E"])
    s = float(r.sigma_r_mean.values[un])
    assert float(risk.radial_recovery) == pytest.approx((1 - nu) * s / E, rel=0.03)
    assert float(risk.axial_recovery_out_of_die) == pytest.approx(
        -2 * nu / (1 - nu) * float(risk.radial_recovery), rel=0.08)


def test_the_mirrored_half_model_ejects_as_the_full_model():
    half = _eject((8, 8), double_ended=True, to_pressure=100e6)
    full = _eject((8, 16), double_ended=True, to_pressure=100e6, half_model=False)
    assert half.attrs["status"] == full.attrs["status"] == "ok"
    ph, pf = (float(np.nanmax(r.eject_force.values)) for r in (half, full))
    assert ph == pytest.approx(pf, rel=1e-4)
    for k in ("rho", "q", "sigma_rr"):
        a, b = (r[k].sel(field_stage="eject").values for r in (half, full))
        assert np.abs(a - b).max() <= 1e-2 * np.abs(b).max(), k


def test_the_die_top_sets_the_travel():
    r = _eject("coarse", double_ended=True, die_top=1e-3)
    ej, un = _stages(r)
    h = float(r.height.values[un])
    # double-ended: the lower punch starts half the compression up and stops at the die top
    assert r.eject_travel.values[ej][-1] == pytest.approx(10e-3 + 1e-3 - (10e-3 - h) / 2,
                                                          rel=1e-6)


def test_risk_readout_names_and_relations(frictional):
    risk = risk_readout(frictional, MCC)
    assert set(risk.data_vars) == set(RISK_VARS)
    for k, v in risk.data_vars.items():
        assert v.attrs["units"] == RISK_VARS[k][0]
        assert np.isfinite(float(v)), k
    ej, un = _stages(frictional)
    h0 = float(frictional.height.values[ej][0])
    assert float(risk.peak_eject_stress) == pytest.approx(
        float(risk.peak_eject_force) / (np.pi * D * h0))
    assert float(risk.capping_index) == pytest.approx(
        float(risk.residual_wall_stress) / float(risk.axial_strength))
    assert float(risk.axial_recovery) > 0 > float(risk.axial_recovery_out_of_die)
    assert float(risk.radial_recovery) > 0
    assert float(risk.max_tension_eject) >= float(risk.max_tension_free)
    assert 0 <= float(risk.max_shear_eject_r_hat) <= 1.05


def _no_nan(r):
    for v in r.data_vars.values():
        if np.issubdtype(v.dtype, np.floating) and "step" not in v.dims:
            assert np.isfinite(v.values).all(), v.name
    for k in ("eject_force", "max_shear", "max_tension"):
        assert np.isfinite(r[k].values[r.stage.values == STAGE_EJECT]).all(), k


@pytest.mark.parametrize(
    "label, kw",
    [
        ("friction 0.5", dict(friction=0.5, to_pressure=150e6)),
        ("MCC to 0.95", dict(friction=0.16, to_density=0.95, double_ended=True)),
    ],
)
def test_extremes_eject_without_nan(label, kw):
    r = _eject("coarse", max_wall_time=60.0, **kw)
    _no_nan(r)
    assert r.attrs["status"] == "ok", (label, r.attrs["status"])
    assert r.attrs["wall_time_s"] < 60


def test_a_stiff_brittle_card_caps_on_ejection():
    """A card whose residual wall stress is many times its strength (capping index >> 1)
    fails in shear as its top leaves the die: the ejection stops with that reason and
    without NaN, having given the peak ejection force."""
    r = _eject("coarse", tables=DCPD_LIKE, fill_density=0.45, to_pressure=200e6,
               friction=0.2, double_ended=True, max_wall_time=60.0)
    _no_nan(r)
    risk = risk_readout(r, DCPD_LIKE)
    assert float(risk.capping_index) > 1
    assert np.isfinite(float(risk.peak_eject_force))
    if r.attrs["status"] != "ok":
        assert "fails in shear as it leaves the die" in r.attrs["status"]
        ej = r.stage.values == STAGE_EJECT
        assert r.contact_height.values[ej][-1] > 0  # it stopped on the way out


@pytest.mark.parametrize("double_ended", [False, True])
def test_the_column_ejects_like_the_fem_while_the_tablet_is_in_the_die(double_ended):
    col = compact_column(MCC, 0.3, to_pressure=150e6, friction=0.2, n_slices=10,
                         increments=100, double_ended=double_ended, eject=True)
    fem = _eject("standard", double_ended=double_ended)
    assert col.attrs["status"] == "ok" and "cannot model the exit" in col.attrs["eject_note"]
    ej = col.stage.values == STAGE_EJECT
    force = col.eject_force.values[ej]
    assert float(force.max()) == pytest.approx(float(np.nanmax(fem.eject_force.values)),
                                               rel=0.02)
    assert np.abs(col.sigma_top.values[ej]).max() <= 1e-6 * 150e6  # the upper face is free
    assert np.abs(force + col.wall_force.values[ej]).max() <= 1e-6 * force.max()
    # it stops when the upper face reaches the die top (the top of the fill)
    zb = np.concatenate([[0.0], col.eject_travel.values[ej]])
    h = col.height.values[ej][-1]
    start = 0.5 * (10e-3 - col.height.values[~ej][-1]) if double_ended else 0.0
    assert start + zb[-1] + h == pytest.approx(10e-3, rel=1e-6)
    assert "eject" in col.stage_end.values


def test_a_frictionless_column_ejects_with_no_force():
    col = compact_column(MCC, 0.3, to_pressure=150e6, friction=0.0, n_slices=10,
                         double_ended=False, eject=True)
    ej = col.stage.values == STAGE_EJECT
    assert ej.sum() >= 10 and np.abs(col.eject_force.values[ej]).max() <= 1e-8 * 150e6 * AREA


def test_simulate_ejects_with_the_model_that_can():
    press = Press(friction=0.2, double_ended=False)
    assert choose_fidelity(Scene(outputs="ejection"), press) == ("fem", "standard")
    assert choose_fidelity(Scene(outputs="ejection", accuracy="high"), press)[0] == "fem"
    col = simulate(MCC, 0.3, press, to_pressure=100e6, eject=True)
    assert col.attrs["model"] == "column" and (col.stage == STAGE_EJECT).any()
    fem = simulate(MCC, 0.3, press, Scene(outputs="ejection", accuracy="low"),
                   to_pressure=100e6, eject=True, mesh="coarse")
    assert fem.attrs["model"] == "fem" and "eject" in fem.field_stage.values
    # the ejection scene ejects without being told twice, with the model choose_fidelity
    # names for it
    auto = simulate(MCC, 0.3, press, Scene(outputs="ejection", accuracy="low"),
                    to_pressure=100e6, mesh="coarse")
    assert auto.attrs["model"] == "fem" and (auto.stage == STAGE_EJECT).any()
    with pytest.raises(ParameterError, match="ejection follows unloading"):
        simulate(MCC, 0.3, press, Scene(outputs="ejection"), to_pressure=100e6, unload=False)
    # the 0-D die has no wall: the frictionless curves scene takes the column to eject
    assert simulate(MCC, 0.3, Press(friction=0.0), to_pressure=100e6,
                    eject=True).attrs["model"] == "column"
    with pytest.raises(ParameterError, match="no die wall"):
        simulate(MCC, 0.3, press, to_pressure=100e6, eject=True, model="point")
    with pytest.raises(ParameterError, match="die_top"):
        Press(die_top=-1e-3)


def test_the_swept_sensor_integrates_the_wall_pressure_of_the_side_that_passed_it():
    """``sigma_r_swept`` integrated over the travel is the wall pressure over the side that
    slid past the sensor, however large the increments. Frictionless compaction and
    ejection: the tablet slides out freely with its uniform residual radial stress
    sigma_r, so the sensor at z_s (the single-ended FEM's default, a quarter of the fill
    height above the lower punch) reads sigma_r until the lower face passes it:
    ``int sigma_r_swept ds = sigma_r z_s`` (to the midpoint rule of the increment that
    uncovers it), while the reading at the increments' ends misses the part of the
    uncovering increment that was still covered."""
    r = _eject(friction=0.0, eject_friction=0.0)
    assert r.attrs["status"] == "ok"
    ej, un = _stages(r)
    sr = float(r.sigma_r_mean.values[un])
    zs = 0.25 * 10e-3
    travel, swept = r.eject_travel.values[ej], r.sigma_r_swept.values[ej]
    ds = np.diff(travel)
    cover = np.flatnonzero(travel >= zs)[0]  # the increment at whose end it is uncovered
    assert ds[cover - 1] > 0.2 * zs  # a coarse increment: half a millimetre or more
    np.testing.assert_allclose(swept[1:cover], sr, rtol=1e-6)
    got = np.sum(swept[1:] * ds)
    # the midpoint rule's error: at most half a point spacing of the uncovering increment
    half_point = 0.5 * ds[cover - 1] / SWEEP_POINTS
    assert got == pytest.approx(sr * zs, abs=sr * half_point)
    point = np.sum(r.sigma_r.values[ej][1:] * ds)
    assert point < 0.9 * sr * zs
