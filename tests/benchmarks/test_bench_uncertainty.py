"""``benchmarks/bench_uncertainty.py --write`` does not replace a calibration fitted on
pressed compositions (the shipped one) with the library-only fit unless ``--force``."""

import importlib
import json
import shutil
import sys

import pytest

from tests.conftest import ROOT


@pytest.fixture
def bench(monkeypatch, tmp_path):
    """The module, its ``CALIBRATION`` a copy of the shipped one in ``tmp_path``, and the
    first thing past the guard (reading the library) stopping with "past the guard"."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    mod = importlib.import_module("bench_uncertainty")
    cal = tmp_path / "calibration.json"
    shutil.copy(mod.CALIBRATION, cal)
    monkeypatch.setattr(mod, "CALIBRATION", cal)

    def past_the_guard(*a, **k):
        raise RuntimeError("past the guard")

    monkeypatch.setattr(mod, "read_dataset", past_the_guard)
    (tmp_path / "library").mkdir()
    (tmp_path / "library" / "X.nc").write_text("")
    return mod


def run(mod, monkeypatch, tmp_path, *args):
    monkeypatch.setattr(sys, "argv", ["bench_uncertainty.py", "--library",
                                      str(tmp_path / "library"), *args])
    mod.main()


def test_the_shipped_calibration_is_fitted_on_pressed_compositions():
    shipped = json.loads((ROOT / "screening" / "uncertainty" / "calibration.json").read_text())
    assert shipped["convex_records"].startswith("fresh check 3")


def test_write_refuses_to_replace_a_pressed_calibration(bench, monkeypatch, tmp_path):
    before = bench.CALIBRATION.read_bytes()
    with pytest.raises(SystemExit) as exc:
        run(bench, monkeypatch, tmp_path, "--write")
    why = exc.value.code
    assert isinstance(why, str)  # exit status 1, the message on stderr
    assert "fitted on pressed compositions (fresh check 3" in why and "--force" in why
    assert bench.CALIBRATION.read_bytes() == before
    with pytest.raises(RuntimeError, match="past the guard"):
        run(bench, monkeypatch, tmp_path, "--write", "--force")
    with pytest.raises(RuntimeError, match="past the guard"):  # writes intentionally
        run(bench, monkeypatch, tmp_path, "--calibrate-on", "3", "--write")


def test_write_replaces_a_library_only_calibration(bench, monkeypatch, tmp_path):
    meta = json.loads(bench.CALIBRATION.read_text())
    del meta["convex_records"]
    meta["made_by"] = "python benchmarks/bench_uncertainty.py --write"
    bench.CALIBRATION.write_text(json.dumps(meta))
    assert bench.overwrite_refusal(bench.CALIBRATION) == ""
    with pytest.raises(RuntimeError, match="past the guard"):
        run(bench, monkeypatch, tmp_path, "--write")
    bench.CALIBRATION.unlink()
    assert bench.overwrite_refusal(bench.CALIBRATION) == ""
