"""A campaign with ``outputs = "ejection"``: the ejection and its risk read-out in the cube
(one schema, solver.schema.RISK_VARS), the status where an ejection stops, the compaction
outputs unchanged by it, and the report's maps (issue 15, item 2)."""

import dataclasses

import numpy as np
import pytest

from screening.campaign.cube import EJECT_VARS, SUMMARY_VARS, collect, task_dataset
from screening.campaign.load import load_campaign
from screening.campaign.plan import estimate_seconds, manifest_of, plan
from screening.campaign.store import RunStore
from screening.campaign.task import execute_task
from screening.cards.card import card_table
from screening.errors import UserError
from screening.io.press_file import PressSpec
from screening.report.html import EJECTION, build_report, chosen_samples
from solver.die.press import Scene
from solver.fem.risk import risk_readout
from solver.schema import RISK_VARS
from solver.simulate import simulate
from tests.conftest import write_campaign

CAMP = """
components = ["MCC", "DCPD", "STA"]
library = ["library/*.nc"]
[targets]
design = "explicit"
points = [{MCC = 1.0}, {MCC = 0.5, STA = 0.5}, {DCPD = 1.0}]
[stages]
to_density = [0.7, 0.8]
[scene]
outputs = "OUTPUTS"
mesh = "coarse"
"""


def _run(root, text):
    c = load_campaign(write_campaign(root, text))
    p = plan(c)
    store = RunStore(root / "run")
    store.write_manifest(manifest_of(p))
    for t in p.tasks:
        store.write_task(t, execute_task(t, {n: c.cards[n] for n in t.inputs}))
    return c, p, collect(store)


@pytest.fixture(scope="module")
def cubes(tmp_path_factory):
    """The same campaign with and without ejection (coarse FEM, in-process)."""
    out = {}
    for outputs in ("ejection", "fields"):
        out[outputs] = _run(tmp_path_factory.mktemp(outputs), CAMP.replace("OUTPUTS", outputs))
    return out


def test_the_cube_carries_the_readout_by_the_schema_names(cubes):
    c, p, cube = cubes["ejection"]
    assert p.model == "fem" and all(t.eject for t in p.tasks)
    assert set(EJECT_VARS) == set(RISK_VARS) - set(SUMMARY_VARS)  # tensile_strength: one
    for k, (units, long_name) in EJECT_VARS.items():
        assert cube[k].dims == ("sample", "level"), k
        assert cube[k].attrs == {"units": units, "long_name": long_name}, k
    assert cube["eject_status"].dims == ("sample", "level")
    assert list(cube["field_stage"].values) == ["load", "unload", "eject"]
    assert list(cube.status.values) == ["ok"] * 3
    # every level: the ejection ran (ok) or says why it stopped, and then still holds
    # its peak force; the free tablet's read-out only where it came out
    for i in range(3):
        for j in range(2):
            st = str(cube.eject_status.values[i, j])
            assert cube.level_status.values[i, j] == "ok"
            assert np.isfinite(cube.peak_eject_force.values[i, j]), (i, j, st)
            free = cube.radial_recovery.values[i, j]
            assert np.isfinite(free) == (st == "ok"), (i, j, st)
            if st != "ok":
                assert st.startswith("ejection"), st
    # the ejected tablet's fields exist where it came out
    ok = cube.eject_status.values == "ok"
    assert ok.any()
    i, j = np.argwhere(ok)[0]
    assert np.isfinite(cube.q.values[i, j, 2]).all()


def test_ejection_leaves_the_compaction_outputs_alone(cubes):
    """Curves (t_hat = 1 at the end of unloading), summaries and the load/unload fields
    are those of the same campaign without ejection."""
    _, _, ej = cubes["ejection"]
    _, _, fi = cubes["fields"]
    for k in ("sigma_top", "rho_m", "sigma_r", "height", "stage", *SUMMARY_VARS):
        if k == "sim_wall_time":
            continue
        np.testing.assert_allclose(ej[k].values, fi[k].values, rtol=1e-12, err_msg=k)
    np.testing.assert_allclose(ej.q.values[:, :, :2], fi.q.values, rtol=1e-12)
    assert "eject_status" not in fi and "peak_eject_force" not in fi


def test_the_cube_holds_what_the_solver_computed(cubes):
    """The measured MCC card simulated directly and read out gives the cube's values."""
    c, p, cube = cubes["ejection"]
    t = p.tasks[0]
    card = c.cards[t.inputs[0]]
    table = card_table(card)
    press = PressSpec(**t.press).to_press(float(card.attrs["true_density"]),
                                          float(card.attrs["fill_density"]))
    res = simulate(table, float(card.attrs["fill_density"]), press, Scene(), model="fem",
                   mesh="coarse", eject=True, to_density=np.array(t.levels),
                   wall_friction=float(card.attrs["wall_friction"]))
    for j, r in enumerate(res):
        risk = risk_readout(r, table)
        for k in EJECT_VARS:
            a, b = float(risk[k]), float(cube[k].values[0, j])
            assert (np.isnan(a) and np.isnan(b)) or a == pytest.approx(b, rel=1e-9), k


def test_the_readout_is_physical(cubes):
    """Coulomb at the breakaway: the peak force is mu sigma_r,res pi D h up to the push's
    amplification (Poisson: the column's kappa is 1.01-1.10); denser tablets need more."""
    c, p, cube = cubes["ejection"]
    D = p.tasks[0].press["die_diameter_mm"] * 1e-3
    for i, t in enumerate(p.tasks):
        if t.route["method"] != "measured":
            continue
        mu = float(c.cards[t.inputs[0]].attrs["wall_friction"])
        for j in range(2):
            F = cube.peak_eject_force.values[i, j]
            s = cube.residual_wall_stress.values[i, j]
            h = cube.peak_eject_force.values[i, j] / cube.peak_eject_stress.values[i, j] / (
                np.pi * D)
            kappa = F / (mu * s * np.pi * D * h)
            assert 0.95 < kappa < 1.3, (i, j, kappa)
        assert np.all(np.diff(cube.peak_eject_force.values[i]) > 0)
        assert np.all(np.diff(cube.residual_wall_stress.values[i]) > 0)
    assert (cube.peak_eject_stress.values > 0).all()


def test_a_frictionless_die_ejects_with_no_force(tmp_path):
    text = CAMP.replace("OUTPUTS", "ejection").replace(
        "[stages]", "[press]\nfriction = 0.0\n[stages]").replace(
        "points = [{MCC = 1.0}, {MCC = 0.5, STA = 0.5}, {DCPD = 1.0}]",
        "points = [{MCC = 1.0}]").replace("[0.7, 0.8]", "[0.8]")
    _, _, cube = _run(tmp_path, text)
    F = float(cube.peak_eject_force.values[0, 0])
    # solver tolerance: far below a newton of the 500 N the MCC tablet needs with friction
    assert abs(F) < 1e-3 and float(cube.residual_wall_stress.values[0, 0]) > 1e6
    assert cube.eject_status.values[0, 0] == "ok"


def test_an_ejection_that_stops_is_a_status_not_a_failed_level(cubes):
    """A result that was not ejected says so; (an ejection that stopped on the way out:
    test_the_cube_carries_the_readout_by_the_schema_names)."""
    c, p, _ = cubes["ejection"]
    t = p.tasks[0]
    card = c.cards[t.inputs[0]]
    table = card_table(card)
    res = simulate(table, float(card.attrs["fill_density"]),
                   PressSpec(**t.press).to_press(), Scene(), model="fem", mesh="coarse",
                   eject=True, to_density=0.8, wall_friction=0.2, max_wall_time=1e-9)
    # the budget stops the loading: nothing is ejected, the level fails with its reason
    assert res.attrs["status"] != "ok" and "eject_increments" not in res.attrs
    ds = task_dataset(dataclasses.replace(t, levels=(0.8,)), card, [res], "ok", 0.0,
                      [risk_readout(res, table)])
    assert ds.level_status.values[0] == res.attrs["status"]
    assert ds.eject_status.values[0] == "not ejected: " + res.attrs["status"]
    assert np.isnan(ds.peak_eject_force.values[0])
    # a route that failed: every level "not ejected" with the reason, no NaN-less value
    failed = task_dataset(t, None, None, "route failed: x", 0.0)
    assert list(failed.eject_status.values) == ["not ejected: route failed: x"] * 2
    assert np.isnan(failed.peak_eject_force.values).all()


def test_plan_and_load(cubes, tmp_path):
    c, p, _ = cubes["ejection"]
    _, q, _ = cubes["fields"]
    # a task without ejection keeps the id it had before issue 15 (eject is not keyed)
    t = dataclasses.replace(q.tasks[0], id="")
    assert t.with_id().id == q.tasks[0].id
    assert dataclasses.replace(t, eject=True).with_id().id != q.tasks[0].id
    assert p.estimate_s > q.estimate_s
    assert estimate_seconds("fem", "standard", 10, 2, 2, eject=True) > estimate_seconds(
        "fem", "standard", 10, 2, 2)
    text = CAMP.replace("OUTPUTS", "ejection")
    with pytest.raises(UserError, match="unload = false: the ejection follows"):
        load_campaign(write_campaign(tmp_path, text.replace("[scene]",
                                                            "unload = false\n[scene]")))
    with pytest.raises(UserError, match="model = 'point': the 0-D model has no die wall"):
        load_campaign(write_campaign(tmp_path, text + 'model = "point"\n'))
    with pytest.raises(UserError, match="outputs"):
        load_campaign(write_campaign(tmp_path, CAMP.replace("OUTPUTS", "eject")))


def test_the_report_maps_the_readout(cubes):
    _, _, cube = cubes["ejection"]
    rep = build_report(cube)
    keys = {f.key for f in rep.figures if f.section == "Ejection"}
    shown = {k.split(":")[1] for k in keys}
    # every read-out with a value somewhere is mapped at every level
    for var in EJECTION:
        if np.isfinite(cube[var].values).any(axis=0).all():
            assert {f"ternary:{var}:0", f"ternary:{var}:1"} <= keys, var
    assert {"peak_eject_stress", "capping_index", "max_shear_eject"} <= shown
    cap = next(f.caption for f in rep.figures if f.key == "ternary:max_shear_eject:1")
    assert "r/R = " in cap and "z/h = " in cap
    stopped = (cube.eject_status.values != "ok").any()
    assert stopped == any("the ejection stopped" in n for n in rep.notes.get("Ejection", []))
    for i in chosen_samples(cube):  # the fields at the end of the ejection, named
        cap = next(f.caption for f in rep.figures if f.key == f"fields:eject:{i}")
        assert ("in the free tablet" in cap) == (cube.eject_status.values[i, 0] == "ok"), i
    # a cube without ejection: no ejection section
    plain = build_report(cube.drop_vars([*EJECT_VARS, "eject_status"]))
    assert not [f for f in plain.figures if f.section == "Ejection"]


def test_an_ejection_at_a_limit_point_stops_instead_of_creeping():
    """The ternary example's MCC67-DCPD33 at rho_m 0.7 (standard FEM, the worker's route
    and press): the push reaches a limit point at 6.68 mm, where nearly the whole tablet
    is on the shear line and Newton converges only increments of ~1e-9 m. Before the
    stall rule (solver.fem.eject.STALL_ATTEMPTS) it crept 6 um in 8497 solves to the
    5000-increment cap (88 s); now it stops there with the shear diagnosis, having given
    its peak ejection force (docs/notes/ejection.md, "The stall")."""
    from screening.campaign.load import examples
    from screening.campaign.routes import build_card

    c = load_campaign(examples()["ternary-ejection"])
    task = next(s.task for s in plan(c, workers=1).samples
                if s.label == "MCC=0.6667,DCPD=0.3333")
    card = build_card(task.route, c.cards, task.components, task.point)
    rho0 = float(card.attrs["fill_density"])
    press = PressSpec(**task.press).to_press(float(card.attrs["true_density"]), rho0)
    r = simulate(card_table(card), rho0, press, Scene(), model=task.model, mesh=task.mesh,
                 eject=True, to_density=0.7, max_wall_time=120.0,
                 wall_friction=float(card.attrs["wall_friction"]))
    status = r.attrs["status"]
    assert status.startswith("ejection stopped at 6.6"), status
    assert "fails in shear as it leaves the die: no progress" in status
    assert r.attrs["eject_increments"] < 500
    risk = risk_readout(r, card_table(card))
    assert float(risk.peak_eject_force) == pytest.approx(535.4, rel=2e-3)  # as before
    assert float(risk.shear_yield_fraction_eject) > 0.5
