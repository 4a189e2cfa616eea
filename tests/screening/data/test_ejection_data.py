"""The optional ejection force of a data set (issue 15): layout, checks, CSV/TOML import."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from screening.data.csv_import import import_csv
from screening.data.dataset import (
    EJECTION_VARS,
    make_dataset,
    read_dataset,
    validate_dataset,
    write_dataset,
)
from screening.errors import UserError
from tests.screening.data.test_dataset import ATTRS, curve

EXAMPLE = Path(__file__).resolve().parents[2] / "data" / "csv_example"


def ejected(n=12, peak=100e6, **kw):
    c = curve(n, peak, **kw)
    tr = np.linspace(0.0, 4e-3, 9)
    c.update(eject_travel=tr, eject_force=300.0 * np.exp(-tr / 2e-3))
    return c


def test_peak_and_curve_are_optional_and_written():
    # tablet 0: a curve (the peak from it), a given peak only; tablet 1: nothing
    given = curve(10, 51e6, h_min=4.4e-3, F_ejection_max=250.0)
    ds = make_dataset([[ejected(12, 50e6, h_min=4.5e-3), given], [curve(14, 100e6)]], **ATTRS)
    assert ds["F_ejection_max"].dims == ("tablet", "replicate")
    assert ds["F_ejection_max"].values[0, 0] == pytest.approx(300.0)
    assert ds["F_ejection_max"].values[0, 1] == 250.0
    assert np.isnan(ds["F_ejection_max"].values[1]).all()
    assert ds["eject_force"].dims == ("tablet", "replicate", "eject_sample")
    assert np.isnan(ds["eject_force"].values[0, 1]).all()
    for k, (units, _) in EJECTION_VARS.items():
        if k != "eject_sigma_r":  # the sensor through the ejection: below
            assert ds[k].attrs["units"] == units
    without = make_dataset([[curve(12, 50e6)]], **ATTRS)
    assert not set(EJECTION_VARS) & set(without.data_vars)


def test_round_trip(tmp_path):
    ds = make_dataset([[ejected(), ejected(11)]], **ATTRS)
    back = read_dataset(write_dataset(ds, tmp_path / "e.nc", float32_curves=True))
    np.testing.assert_allclose(back["eject_force"].values, ds["eject_force"].values,
                               rtol=1e-6)
    np.testing.assert_array_equal(back["F_ejection_max"].values, ds["F_ejection_max"].values)
    assert back["F_ejection_max"].attrs["long_name"]


@pytest.mark.parametrize("edit, message", [
    (lambda ds: ds["F_ejection_max"].__setitem__((0, 0), -5.0), "F_ejection_max"),
    (lambda ds: ds["F_ejection_max"].__setitem__((0, 0), 2e5), "F_ejection_max"),
    (lambda ds: ds["eject_force"].__setitem__((0, 0, 3), np.nan), "NaN in the middle"),
    (lambda ds: ds["eject_travel"].__setitem__((0, 0, 2), 0.2), "eject_travel"),
    (lambda ds: ds["eject_force"].attrs.__setitem__("units", "kN"), "units"),
])
def test_checks(edit, message):
    ds = make_dataset([[ejected()]], **ATTRS).copy(deep=True)
    edit(ds)
    with pytest.raises(UserError, match=message):
        validate_dataset(ds, "x.nc")
    with pytest.raises(UserError, match="compression positive"):
        c = ejected()
        c["eject_force"] = -c["eject_force"]
        make_dataset([[c]], **ATTRS)
    quiet = ejected()  # a tablet sliding out freely: noise about 0
    quiet["eject_force"] = np.array([-0.5, -1.2, -0.3, -2.0, -0.8, -0.1, -1.0, -0.4, -0.9])
    assert make_dataset([[quiet]], **ATTRS)["F_ejection_max"].values[0, 0] == 0.0
    with pytest.raises(UserError, match="both eject_travel and eject_force"):
        make_dataset([[{**curve(), "eject_force": [1.0, 2.0]}]], **ATTRS)
    with pytest.raises(UserError, match="both 'eject_travel' and 'eject_force'"):
        validate_dataset(make_dataset([[ejected()]], **ATTRS).drop_vars("eject_travel"))


@pytest.fixture
def example(tmp_path):
    d = tmp_path / "press"
    shutil.copytree(EXAMPLE, d, ignore=shutil.ignore_patterns("*.py"))
    return d


def add_ejection(d: Path):
    """Ejection data in the example: a curve for tablet 1 replicate 1, a peak only for
    tablet 2 replicate 1 (docs/csv-import.md)."""
    (d / "t1_r1_eject.csv").write_text(
        "eject_travel_mm,ejection_force_N,lower_punch_position_mm\n"
        "0,0.4,2.9\n0.05,180.2,2.95\n0.1,212.7,3.0\n1.0,150.1,3.9\n2.0,60.3,4.9\n")
    toml = (d / "dataset.toml").read_text()
    toml = toml.replace('file = "t1_r1.csv"\n',
                        'file = "t1_r1.csv"\neject_file = "t1_r1_eject.csv"\n')
    toml = toml.replace('file = "t2_r1.csv"\n', 'file = "t2_r1.csv"\nF_ejection_max_N = 455.5\n')
    (d / "dataset.toml").write_text(toml)


def test_import_of_the_ejection(example):
    add_ejection(example)
    ds = import_csv(example)
    np.testing.assert_array_equal(ds["F_ejection_max"].values,
                                  [[212.7, np.nan], [455.5, np.nan]])
    np.testing.assert_allclose(ds["eject_travel"].values[0, 0], [0, 5e-5, 1e-4, 1e-3, 2e-3])
    np.testing.assert_allclose(ds["eject_force"].values[0, 0], [0.4, 180.2, 212.7, 150.1, 60.3])
    assert np.isnan(ds["eject_force"].values[1]).all()
    validate_dataset(ds)


@pytest.mark.parametrize("old, new, parts", [
    ("ejection_force_N", "ejection_force_kN", ["t1_r1_eject.csv", "ejection_force_N"]),
    ("0.1,212.7", "0.1,", ["t1_r1_eject.csv", "line 4", "ejection_force_N"]),
    ("2.0,60.3", "2000,60.3", ["eject_travel_mm", "micrometres"]),
])
def test_import_errors(example, old, new, parts):
    add_ejection(example)
    p = example / "t1_r1_eject.csv"
    p.write_text(p.read_text().replace(old, new))
    with pytest.raises(UserError) as e:
        import_csv(example)
    for part in parts:
        assert part in str(e.value), (part, str(e.value))


def test_import_errors_in_the_toml(example):
    add_ejection(example)
    t = example / "dataset.toml"
    t.write_text(t.read_text().replace("F_ejection_max_N = 455.5", "F_ejection_max_N = -1.0"))
    with pytest.raises(UserError, match="F_ejection_max_N"):
        import_csv(example)
    t.write_text(t.read_text().replace("F_ejection_max_N = -1.0", "F_ejection_max_N = 1.0")
                 .replace("t1_r1_eject.csv", "missing.csv"))
    with pytest.raises(UserError, match="eject_file.*missing.csv"):
        import_csv(example)


def test_float32_curves_keep_time_strictly_increasing(tmp_path):
    """A library file (float32 curves) whose samples are 0.3 microseconds apart at 12 s: in
    float32 two of them round to the same time (a library blend regenerated with ejection
    could not be read back); time is written in float64."""
    c = curve(12, 50e6)
    c["time"] = 11.8869 + 3e-7 * np.arange(12)
    assert np.unique(c["time"].astype(np.float32)).size < 12   # the case: float32 collides
    ds = make_dataset([[c]], **ATTRS)
    back = read_dataset(write_dataset(ds, tmp_path / "t.nc", float32_curves=True))
    np.testing.assert_array_equal(back["time"].values[0, 0], c["time"])
    assert back["sigma_top"].encoding["dtype"] == np.float32


def test_the_sensor_through_the_ejection_is_optional_and_checked(tmp_path):
    """``eject_sigma_r`` (the die-wall sensor as the tablet slides past it) rides on the
    curve's samples: written and read back, NaN only where the curve is padding, never
    without the curve."""
    with_sensor = {**ejected(), "eject_sigma_r": np.linspace(20e6, 0.0, 9)}
    ds = make_dataset([[with_sensor, ejected(11)]], **ATTRS)
    assert ds["eject_sigma_r"].dims == ("tablet", "replicate", "eject_sample")
    assert ds["eject_sigma_r"].attrs["units"] == "Pa"
    assert np.isnan(ds["eject_sigma_r"].values[0, 1]).all()  # recorded on one compaction
    back = read_dataset(write_dataset(ds, tmp_path / "s.nc", float32_curves=True))
    np.testing.assert_allclose(back["eject_sigma_r"].values[0, 0],
                               with_sensor["eject_sigma_r"], rtol=1e-6)
    assert "eject_sigma_r" not in make_dataset([[ejected()]], **ATTRS)
    with pytest.raises(UserError, match="eject_sigma_r has 3 samples, eject_force 9"):
        make_dataset([[{**ejected(), "eject_sigma_r": [1.0, 2.0, 3.0]}]], **ATTRS)
    bad = make_dataset([[with_sensor]], **ATTRS).copy(deep=True)
    bad["eject_sigma_r"][0, 0, 4] = np.nan
    with pytest.raises(UserError, match="'eject_sigma_r' is NaN at ejection sample 4"):
        validate_dataset(bad, "x.nc")
    bad = make_dataset([[with_sensor]], **ATTRS).copy(deep=True)
    bad["eject_sigma_r"][0, 0, 0] = 5e9
    with pytest.raises(UserError, match="stresses must be in Pa"):
        validate_dataset(bad, "x.nc")
    with pytest.raises(UserError, match="needs the ejection curve"):
        validate_dataset(make_dataset([[with_sensor]], **ATTRS).drop_vars(
            ["eject_travel", "eject_force"]), "x.nc")


def test_import_of_the_sensor_through_the_ejection(example):
    add_ejection(example)
    p = example / "t1_r1_eject.csv"
    rows = p.read_text().splitlines()
    sensor = ["radial_pressure_MPa", "21.0", "22.5", "22.0", "20.0", "0.0"]
    p.write_text("\n".join(f"{r},{s}" for r, s in zip(rows, sensor, strict=True)) + "\n")
    ds = import_csv(example)
    np.testing.assert_allclose(ds["eject_sigma_r"].values[0, 0],
                               [21e6, 22.5e6, 22e6, 20e6, 0.0])
    validate_dataset(ds)
    p.write_text(p.read_text().replace(",22.5\n", ",\n"))
    with pytest.raises(UserError, match="line 3: empty cell in column 'radial_pressure_MPa'"):
        import_csv(example)
    p.write_text(p.read_text().replace("0.05,180.2,2.95,\n", "0.05,180.2,2.95,22e6\n"))
    with pytest.raises(UserError, match="is it in MPa"):
        import_csv(example)
