"""``benchmarks/closed_loop_press.py``'s cache of pressed data sets, with the virtual press
replaced by a small data set (no FE run)."""

import importlib
import json

import numpy as np
import pytest

from screening.data.dataset import make_dataset
from screening.errors import UserError
from tests.conftest import ROOT
from tests.screening.data.test_dataset import ATTRS
from tests.screening.data.test_ejection_data import ejected

COMP = {"MCC": 0.15, "DCPD": 0.35, "STA": 0.5}


@pytest.fixture
def clp(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    return importlib.import_module("closed_loop_press")


def fake_press(calls, tensile=False):
    """A stand-in for ``press_formulation``: a small valid data set, or (``tensile``) one
    whose ejection curve reads tension, which the data-set check refuses when it is
    written (not when it is pressed)."""
    def press(comp, **kw):
        calls.append(comp)
        ds = make_dataset([[ejected()]], **ATTRS).copy(deep=True)
        if tensile:
            ds["eject_force"].values[:] = -ds["eject_force"].values
        return ds
    return press


def test_a_refusal_of_the_data_set_check_is_cached(clp, tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(clp, "press_formulation", fake_press(calls, tensile=True))
    name = clp.composition_name(COMP)
    with pytest.raises(UserError, match="compression positive"):
        clp.cached_press(COMP, tmp_path, log=lambda *_: None)
    cached = json.loads((tmp_path / f"{name}.refused.json").read_text())
    assert cached["composition"] == COMP and "compression positive" in cached["reason"]
    with pytest.raises(UserError, match="compression positive"):  # from the cache
        clp.cached_press(COMP, tmp_path, log=lambda *_: None)
    assert len(calls) == 1
    assert clp.pressed(COMP, tmp_path, log=lambda *_: None) is None and len(calls) == 1
    assert [p.name for p in tmp_path.iterdir()] == [f"{name}.refused.json"]  # no temporary


def test_the_temporary_file_is_its_own(clp, tmp_path, monkeypatch):
    """Another process's temporary at the old fixed name ``NAME.tmp.nc`` (here a folder,
    which no one can write over) does not meet this one's; nothing is left behind."""
    calls = []
    monkeypatch.setattr(clp, "press_formulation", fake_press(calls))
    name = clp.composition_name(COMP)
    (tmp_path / f"{name}.tmp.nc").mkdir()
    ds = clp.cached_press(COMP, tmp_path, log=lambda *_: None)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"{name}.nc", f"{name}.tmp.nc"]
    np.testing.assert_allclose(ds["F_ejection_max"].values, [[300.0]])
    again = clp.cached_press(COMP, tmp_path, log=lambda *_: None)  # read, not pressed
    assert len(calls) == 1 and again["F_ejection_max"].values[0, 0] == pytest.approx(300.0)
