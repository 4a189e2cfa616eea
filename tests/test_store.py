"""Task files, resume, locking and the cube: a partial or corrupt file is never collected."""

import shutil

import numpy as np
import pytest
import xarray as xr
from test_campaign_lib import write_campaign

from screening.campaign import execute_task, load_campaign, manifest_of, plan
from screening.errors import UserError
from screening.store import RunStore, tensile_strength

CAMP = """
components = ["MCC", "DCPD", "STA"]
library = ["library/*.nc"]
[targets]
design = "explicit"
points = [{MCC = 1.0}, {MCC = 0.5, STA = 0.5}, {DCPD = 0.5, STA = 0.5}]
[stages]
to_density = [0.7, 0.8]
[scene]
model = "column"
"""


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A run directory with every task executed in-process (no Dask)."""
    root = tmp_path_factory.mktemp("store")
    c = load_campaign(write_campaign(root, CAMP))
    p = plan(c)
    store = RunStore(root / "run")
    store.write_manifest(manifest_of(p))
    for t in p.tasks:
        store.write_task(t, execute_task(t, {n: c.cards[n] for n in t["inputs"]}))
    return c, p, store


def test_cube_contract(finished):
    _, p, store = finished
    cube = store.collect()
    assert dict(cube.sizes) == {"sample": 3, "component": 3, "level": 2, "t_hat": 101}
    assert list(cube.status.values) == ["ok"] * 3
    assert list(cube.route.values) == ["measured", "mixed", "mixed"]
    for v in cube.variables.values():
        assert "units" in v.attrs and "long_name" in v.attrs, v.name
    assert cube.attrs["Conventions"] == "CF-1.11" and "provenance" in cube.attrs
    pk = cube.peak_pressure.values
    assert (np.diff(pk, axis=1) > 0).all()            # denser needs more pressure
    assert np.allclose(cube.peak_rho_m, cube.level, atol=2e-3)
    assert (cube.rho_out < cube.peak_rho_m + 1e-9).all()  # it springs back
    assert (cube.tensile_strength > 0).all()
    # the card's d and beta on the shear line give the diametral strength
    c = finished[0].cards["library/mcc-ph102.nc"]
    rho = float(cube.rho_out[0, 1])
    sig = tensile_strength(c, rho)
    assert float(cube.tensile_strength[0, 1]) == pytest.approx(sig)
    reread = xr.open_dataset(store.cube_path)
    assert reread.sizes["sample"] == 3


def test_corrupt_and_partial_files_are_not_collected(finished, tmp_path):
    _, p, store = finished
    run = tmp_path / "run"
    shutil.copytree(store.root, run)
    s2 = RunStore(run)
    ids = [t["id"] for t in p.tasks]
    # a truncated file, a foreign file renamed, and a leftover temporary file
    good = s2.task_path(ids[0]).read_bytes()
    s2.task_path(ids[0]).write_bytes(good[: len(good) // 2])
    shutil.copy(s2.task_path(ids[2]), s2.task_path(ids[1]))
    (s2.tasks / f".{ids[2]}.nc.abc.tmp").write_bytes(good[:100])
    assert not s2.is_done(ids[0]) and not s2.is_done(ids[1]) and s2.is_done(ids[2])
    cube = s2.collect()
    assert list(cube.status.values) == ["pending", "pending", "ok"]
    assert np.isnan(cube.peak_pressure[:2]).all()
    assert s2.status()["counts"]["pending"] == 2


def test_lock(tmp_path):
    s = RunStore(tmp_path / "r")
    with s.locked(), pytest.raises(UserError, match="another run"):
        with RunStore(tmp_path / "r").locked():
            pass


def test_failed_route_is_a_status(finished):
    c, p, _ = finished
    t = dict(p.tasks[1])
    t["route"] = dict(t["route"], method="demixed", weights=None)  # a line that is not one
    ds = execute_task(t, {n: c.cards[n] for n in t["inputs"]})
    assert ds.attrs["status"].startswith("route failed: demix")
    assert np.isnan(ds.peak_pressure).all()
