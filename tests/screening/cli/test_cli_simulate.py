"""Command-line paths of the simulation and card commands, run as a user would."""

import subprocess
import sys

import numpy as np
import pytest
import xarray as xr
from click.testing import CliRunner

from screening.cli import main
from tests.conftest import LIBRARY, ROOT

CARD = str(LIBRARY / "mcc-ph102.nc")
EXAMPLE = ROOT / "tests" / "data" / "csv_example"


def run(*args):
    r = CliRunner().invoke(main, list(args))
    return r.exit_code, r.output


@pytest.mark.parametrize("model, extra", [("column", []), ("fem", ["--mesh", "coarse"])])
def test_simulate_column_and_fem(tmp_path, model, extra):
    out = tmp_path / "r.nc"
    code, text = run("simulate", CARD, "--model", model, *extra, "--friction", "0.2",
                     "--single-ended", "--to-pressure", "100", "-o", str(out))
    assert code == 0, text
    ds = xr.open_dataset(out)
    assert ds.attrs["model"] == model and ds.attrs["double_ended"] == 0
    assert float(ds.sigma_top.max()) == pytest.approx(100e6, rel=1e-5)
    assert ds.attrs["wall_friction"] == pytest.approx(0.2)


def test_press_file_sets_the_tooling(tmp_path):
    press = tmp_path / "press.toml"
    press.write_text("die_diameter_mm = 8.0\nfill_height_mm = 6.0\nfriction = 0.1\n")
    out = tmp_path / "r.nc"
    code, text = run("simulate", CARD, "--model", "column", "--press", str(press),
                     "--to-density", "0.8", "-o", str(out))
    assert code == 0, text
    ds = xr.open_dataset(out)
    assert ds.attrs["die_diameter"] == pytest.approx(8e-3)
    assert float(ds.height[0]) == pytest.approx(6e-3)


@pytest.mark.parametrize("content, message", [
    ("die_diameter_mm = 'wide'\n", "die_diameter_mm = 'wide'"),
    ("colour = 'red'\n", "colour"),
    ("friction = 5\n", "friction = 5"),
])
def test_bad_press_files_are_one_line_errors(tmp_path, content, message):
    press = tmp_path / "press.toml"
    press.write_text(content)
    r = subprocess.run([sys.executable, "-m", "screening.cli", "simulate", CARD, "--model",
                        "column", "--press", str(press), "--to-density", "0.8", "-o",
                        str(tmp_path / "r.nc")], capture_output=True, text=True)
    assert r.returncode == 1
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "r.nc").exists()


def test_point_refuses_friction(tmp_path):
    code, text = run("simulate", CARD, "--model", "point", "--friction", "0.2", "--to-pressure",
                     "50", "-o", str(tmp_path / "r.nc"))
    assert code == 1 and "frictionless" in text


def test_import_parametrise_validate_mix_demix(tmp_path):
    ds, card = tmp_path / "ds.nc", tmp_path / "card.nc"
    assert run("import-csv", str(EXAMPLE), "-o", str(ds))[0] == 0
    # the example is double-ended without ejection forces: friction not identified, one
    # warning line on stderr (issue 15), the card says so
    r = subprocess.run([sys.executable, "-m", "screening.cli", "parametrise", str(ds), "-o",
                        str(card)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    warn = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(warn) == 1 and warn[0].startswith("tabletscreen: warning: ")
    assert "the wall friction is not identified" in warn[0] and "F_ejection_max" in warn[0]
    assert "wall friction 0.000 (none)" in r.stdout
    code, text = run("validate", str(card), str(ds), "--mesh", "coarse")
    assert code == 0, text
    assert "replicate var." in text and "all" in text
    from screening.cards.card import add_sigma_functions, make_card, write_card
    from solver.material.dpc import DPCTable

    DCPD_LIKE = DPCTable(rho=[0.45, 0.6, 0.75, 0.9, 0.99], E=[2e9, 6e9, 14e9, 25e9, 35e9],
                         nu=[0.15, 0.18, 0.22, 0.25, 0.27], d=[0.2e6, 1e6, 3e6, 8e6, 15e6],
                         beta=[50, 55, 60, 62, 63], R=[0.5, 0.6, 0.7, 0.8, 0.9],
                         pb=[5e6, 60e6, 250e6, 900e6, 3e9], alpha=0.03)

    other = tmp_path / "dcpd.nc"
    write_card(add_sigma_functions(make_card(
        DCPD_LIKE, true_density=2389.0, fill_density=0.45, wall_friction=0.2,
        composition={"DCPD": 1.0}, route="measured", sources=["test"])), other)
    m1, m2 = tmp_path / "m1.nc", tmp_path / "m2.nc"
    assert run("mix", f"{card}=0.25", f"{other}=0.75", "-o", str(m1))[0] == 0
    assert run("mix", f"{card}=0.75", f"{other}=0.25", "-o", str(m2))[0] == 0
    out = tmp_path / "d.nc"
    code, text = run("demix", "--towards", "MCC=1", str(m1), str(m2), "-o", str(out))
    assert code == 0, text
    assert xr.open_dataset(out).attrs["route"] == "demixed"
    code, text = run("demix", "--towards", "MCC=0.5,DCPD=0.6", str(m1), str(m2), "-o",
                     str(tmp_path / "x.nc"))
    assert code == 1 and "sum to 1.1" in text


def test_fidelity_prints_every_level(tmp_path):
    out = tmp_path / "f.nc"
    code, text = run("fidelity", CARD, "--to-pressure", "80", "-o", str(out))
    assert code == 0, text
    for level in ("point", "column", "fem coarse", "fem standard", "fem fine"):
        assert level in text
    ds = xr.open_dataset(out)
    assert ds.sizes["level"] == 5 and float(ds.L1_curve[-1]) == 0.0


def test_simulate_eject_column_and_fem_agree_on_the_breakaway(tmp_path):
    """``--eject``: the column and the FEM eject, write the risk read-out, print the peak;
    their peak ejection forces (the breakaway, tablet wholly in the die) within 2 %; the
    column has no exit and no free tablet (NaN), the FEM has both."""
    from solver.schema import RISK_VARS

    res = {}
    for model, extra in (("column", []), ("fem", ["--mesh", "coarse"])):
        out = tmp_path / f"{model}.nc"
        code, text = run("simulate", CARD, "--model", model, *extra, "--friction", "0.2",
                         "--to-density", "0.8", "--eject", "-o", str(out))
        assert code == 0, text
        assert "ejection: peak force" in text and "capping index" in text
        res[model] = ds = xr.open_dataset(out)
        assert set(RISK_VARS) <= set(ds.data_vars)
        assert float(ds.peak_eject_force) == pytest.approx(float(ds.eject_force.max()))
    assert float(res["column"].peak_eject_force) == pytest.approx(
        float(res["fem"].peak_eject_force), rel=0.02)
    assert float(res["column"].radial_recovery) != float(res["column"].radial_recovery)
    assert float(res["fem"].radial_recovery) > 0 and float(res["fem"].axial_recovery) > 0


@pytest.mark.parametrize("args, message", [
    ([], "--eject: the point model (0-D) has no die wall"),
    (["--model", "point"], "--eject: the point model (0-D) has no die wall"),
    (["--model", "fem", "--no-unload"], "--eject with --no-unload"),
])
def test_simulate_eject_refused_in_one_line(tmp_path, args, message):
    r = subprocess.run([sys.executable, "-m", "screening.cli", "simulate", CARD, *args,
                        "--to-density", "0.8", "--eject", "-o", str(tmp_path / "r.nc")],
                       capture_output=True, text=True)
    assert r.returncode == 1
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "r.nc").exists()


def test_fidelity_eject_adds_the_ejection_columns(tmp_path):
    """``fidelity --eject``: the point model is listed as unable to eject (NaN, not
    dropped), the column gives the breakaway force and residual wall stress but not what
    needs the exit ("cannot"), the reference's errors against itself are 0, and the
    compaction table above it is the one without the option."""
    from solver.schema import RISK_VARS

    out = tmp_path / "f.nc"
    code, text = run("fidelity", CARD, "--to-pressure", "80", "--eject",
                     "--levels", "point,column,coarse", "-o", str(out))
    assert code == 0, text
    assert "cannot eject: the 0-D model has no die wall" in text
    assert "the column ejects while the tablet is wholly in the die" in text
    col_row = next(line for line in text.splitlines()
                   if line.startswith("column") and "cannot" in line)
    assert col_row.count("cannot") == 5  # shear, tension, yield fraction, recoveries
    ds = xr.open_dataset(out)
    assert list(ds.level.values) == ["point", "column", "fem coarse"]
    assert list(ds.can_eject.values) == [0, 1, 1]
    for k in RISK_VARS:
        assert f"{k}_error" in ds and np.isnan(float(ds[f"{k}_error"][0])), k
        assert float(ds[f"{k}_error"][-1]) == 0.0, k  # the reference against itself
    for k in ("peak_eject_force", "peak_eject_stress", "residual_wall_stress",
              "capping_index"):
        assert np.isfinite(float(ds[f"{k}_error"][1])), k  # the column gives these
        assert abs(float(ds[f"{k}_error"][1])) < 5, k
    for k in ("max_shear_eject", "radial_recovery", "shear_yield_fraction_eject"):
        assert np.isnan(float(ds[k][1])), k  # the column has no exit, no free tablet
    # the breakaway: the column and the FEM within a few per cent (measured 0.4 %)
    assert float(ds.peak_eject_force[1]) == pytest.approx(float(ds.peak_eject_force[2]),
                                                          rel=0.03)
    # without the option: the same compaction table (no ejection variables)
    code, plain = run("fidelity", CARD, "--to-pressure", "80", "--levels", "point,column,coarse")
    assert code == 0 and "ejection, errors against" not in plain
    assert plain.splitlines()[0] == text.splitlines()[0]


@pytest.mark.parametrize("args, message", [
    (["--eject", "--levels", "point"], "--eject: no level given can eject"),
    (["--eject", "--levels", "coarse,column"], "--eject: the reference (the last level) is "
                                               "'column'; it must be an FEM mesh"),
    (["--levels", "coarse,medium"], "--levels: 'medium' is not point, column"),
])
def test_fidelity_bad_combination_in_one_line(tmp_path, args, message):
    r = subprocess.run([sys.executable, "-m", "screening.cli", "fidelity", CARD, *args,
                        "-o", str(tmp_path / "f.nc")], capture_output=True, text=True)
    assert r.returncode == 1
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "f.nc").exists()
