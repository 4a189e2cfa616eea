"""The virtual press's ejection (issue 15): the ejection force recorded, its own random
stream, and nothing else changed."""

import json

import numpy as np
import pytest
import xarray as xr

from screening.data import dataset
from screening.data.dataset import EJECTION_VARS, validate_dataset
from screening.virtual_press import press
from solver.schema import STAGE_EJECT

KW = dict(tablets=3, replicates=2, seed=2, mesh="coarse")


@pytest.fixture(scope="module")
def pair():
    return (press.press_formulation({"MCC": 1.0}, **KW),
            press.press_formulation({"MCC": 1.0}, eject=False, **KW))


def test_ejection_changes_nothing_else(pair):
    """Pressed with and without the ejection, every other variable is the same bit for
    bit (the library's existing curves stay what they were)."""
    ej, plain = pair
    validate_dataset(ej)
    assert set(ej.data_vars) - set(plain.data_vars) == set(EJECTION_VARS)
    for k in plain.data_vars:
        np.testing.assert_array_equal(ej[k].values, plain[k].values, err_msg=k)
    assert (ej["stage"].values <= 1).all()  # the compaction curves hold no ejection steps


def test_ejection_force_is_recorded(pair):
    ds = pair[0]
    F = ds["F_ejection_max"].values
    assert np.isfinite(F).all() and (F > 50).all()
    assert (np.diff(F.mean(axis=1)) > 0).all()  # denser tablets, more residual stress
    f = ds["eject_force"].values
    n = np.isfinite(f).sum(axis=-1)
    assert (n > 10).all()
    np.testing.assert_allclose(np.nanmax(f, axis=-1), F)
    prov = json.loads(ds.attrs["provenance"])
    assert np.array(prov["eject_status"]).shape == F.shape
    assert prov["eject_noise"]["force_N"] == press.FORCE_NOISE
    # Coulomb on the residual sensor reading: within 25 % of the true friction
    from screening.parametrise.ejection import simple_friction

    mu = simple_friction(ds) / np.array([[r["friction"] for r in
                                          prov["replicates_detail"]]])
    assert (np.abs(mu - 1) < 0.25).all()


def test_frictionless_ejection_is_noise():
    ds = press.press_formulation({"MCC": 1.0}, friction=0.0, **KW)
    assert (np.abs(ds["F_ejection_max"].values) < 6 * press.FORCE_NOISE).all()


def test_ejection_noise_has_its_own_stream(pair):
    """The noise of the ejection comes from its own stream: without it the compaction
    noise is the same, and the ejection noise is not the compaction's."""
    quiet = press.press_formulation({"MCC": 1.0}, noise=False, **KW)
    ej = pair[0]
    d = ej["eject_force"].values - quiet["eject_force"].values
    d = d[np.isfinite(d)]
    assert 0.5 < d.std() < 1.5  # 1 N


def test_library_only_some_formulations(tmp_path):
    """``lab-library --only``: only the named formulations, each as in a full run; an
    unknown name is one line naming it."""
    from click.testing import CliRunner

    from screening.cli import main
    from screening.data.dataset import read_dataset
    from screening.virtual_press.library import build_library

    rows = build_library(tmp_path, names=["MCC100"], tablets=3, replicates=2, mesh="coarse")
    assert [r["name"] for r in rows] == ["MCC100"]
    assert [p.name for p in tmp_path.iterdir()] == ["MCC100.nc"]
    alone = read_dataset(tmp_path / "MCC100.nc")
    direct = press.press_formulation({"MCC": 1.0}, tablets=3, replicates=2, mesh="coarse")
    for k in ("F_ejection_max", "F_radial_max", "mass"):  # float32 curves, float64 these
        np.testing.assert_allclose(alone[k].values, direct[k].values, rtol=1e-6)
    r = CliRunner().invoke(main, ["lab-library", "--only", "MCC100,XYZ", "--out-dir",
                                  str(tmp_path / "x")])
    assert r.exit_code == 1 and "no library formulation 'XYZ'" in r.output
    assert len(r.output.strip().splitlines()) == 1 and not (tmp_path / "x").exists()


# ----------------------------------------------------------------------------------
# one FE ejection turned into the data set's arrays (no FE run: synthetic FE results)
# ----------------------------------------------------------------------------------
H0, GAP = 7.4e-3, 3.85e-3  # fill height and tablet gap (m): the exit begins at 1.78 mm


def fe_result(force, travel, status="ok") -> xr.Dataset:
    """A compact_fem result of one tablet (three compaction steps, then the ejection's)
    with the ejection force ``force`` (N) over the lower punch ``travel`` (m)."""
    m = len(force)
    nan = np.full(3, np.nan)
    return xr.Dataset(
        {"stage": ("step", np.r_[0, 0, 1, np.full(m, STAGE_EJECT)]),
         "height": ("step", np.r_[H0, GAP, GAP, np.full(m, GAP)]),
         "eject_force": ("step", np.r_[nan, force]),
         "eject_travel": ("step", np.r_[nan, travel]),
         "sigma_r_swept": ("step", np.r_[nan, np.zeros(m)]),
         "rho": ("field_stage", [0.6, 0.6, 0.6])},
        coords={"field_stage": ["load", "unload", "eject"]}, attrs={"status": status})


def recorded(r, noise=1.0, seed=0, rng=None):
    """``(status, curve, peak)`` of the press for the FE result ``r`` (double-ended)."""
    comp, ej = press._split_ejection(r)
    rng = rng or np.random.default_rng(seed)
    return press._ejection_record(ej, float(comp["height"].values[-1]), H0, True, noise,
                                  rng, rng)


def ejection_arrays(*records):
    """The ejection variables of ``records`` (one replicate each), as the press writes
    them, through the data set's ejection check."""
    peak = np.array([[rec[2] for rec in records]])
    curves = {(0, j): rec[1] for j, rec in enumerate(records) if rec[1] is not None}
    ds = xr.Dataset(press._ejection_arrays({"peak": peak, "curves": curves}, 1,
                                           len(records)))
    dataset._check_ejection(ds, "pressed")
    return ds


def test_split_ejection_keeps_the_ejections_status():
    """The compaction part is "ok" (its unloading was), the ejection keeps the FE status:
    setting the first must not set the second (xarray's isel shares the attributes)."""
    why = "ejection stopped releasing a face: Newton did not converge"
    r = fe_result([-53.48], [0.0], why)
    comp, ej = press._split_ejection(r)
    assert comp.attrs["status"] == "ok"
    assert ej.attrs["status"] == why and r.attrs["status"] == why
    assert (comp["stage"].values < STAGE_EJECT).all() and ej.sizes["step"] == 1


def test_an_ejection_stopped_before_it_moved_is_not_measured():
    """The refused MCC15-DCPD35-STA50 (check 4's 16th draw, tablet 4, replicate 1): the
    unloading kept a punch tension of 54 N, the ejection stopped releasing the upper
    face, and its one sample (no travel) read -53.5 N. No peak, no curve, the FE status
    kept; the data set's check passes."""
    why = "ejection stopped releasing a face: Newton did not converge"
    status, curve, peak = rec = recorded(fe_result([-53.48], [0.0], why))
    assert status == why and curve is None and np.isnan(peak)
    ds = ejection_arrays(rec)
    assert np.isnan(ds["eject_force"].values).all()


def test_an_ejection_whose_punch_would_pull_is_not_measured():
    """A finished ejection whose FE lower punch force is tensile beyond the load cell's
    1 N noise anywhere is not a reading: NaN peak and curve, the reason in its status."""
    tr = np.linspace(0.0, 4e-3, 40)
    f = 300.0 * np.exp(-tr / 2e-3)
    f[0] = -53.5  # the punch pulls at the start
    status, curve, peak = rec = recorded(fe_result(f, tr))
    assert status.startswith("not measured: the lower punch would pull (-53.5 N")
    assert status.endswith("FE: ok") and curve is None and np.isnan(peak)
    ds = ejection_arrays(rec, recorded(fe_result(300.0 * np.exp(-tr / 2e-3), tr)))
    F = ds["F_ejection_max"].values
    assert np.isnan(F[0, 0]) and F[0, 1] == pytest.approx(300.0, abs=5.0)
    assert np.isnan(ds["eject_force"].values[0, 0]).all()
    # just beyond the noise: not measured either; within it: measured
    f[0] = -1.5
    assert recorded(fe_result(f, tr))[1] is None
    f[0] = -0.9
    assert np.isfinite(recorded(fe_result(f, tr))[2])


def test_a_frictionless_ejection_within_the_noise_is_measured():
    """A tablet sliding out of a frictionless die: FE force about 0 (the press's reach
    -0.02 N), once -0.9 N. With the load cell's 1 N noise every ejection is measured, its
    peak at least 0, and the data set's check passes on all of them."""
    tr = np.linspace(0.0, 4e-3, 30)
    f = 0.02 * np.sin(np.arange(30))
    f[3] = -0.9
    recs = [recorded(fe_result(f, tr), seed=k) for k in range(200)]
    assert all(s == "ok" and c is not None for s, c, _ in recs)
    peaks = np.array([p for *_, p in recs])
    assert (peaks >= 0).all() and (peaks < 6 * press.FORCE_NOISE).all()
    ejection_arrays(*recs)


class Pulling:
    """A random stream whose every draw is -6 (a -6 sigma dip of the noise)."""

    def standard_normal(self, n):
        return np.full(n, -6.0)


def test_a_noisy_curve_the_check_would_refuse_is_not_measured():
    """FE force 0, the noise -6 N on every sample: a curve the data-set check would take
    for a sign error is not written (it would make the data set unreadable)."""
    tr = np.linspace(0.0, 4e-3, 30)
    status, curve, peak = rec = recorded(fe_result(np.zeros(30), tr), rng=Pulling())
    assert status.startswith("not measured: the recorded curve reads tension")
    assert curve is None and np.isnan(peak)
    ejection_arrays(rec)
