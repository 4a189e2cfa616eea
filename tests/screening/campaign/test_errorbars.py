"""A campaign's error bars (issue 14): a measured card's uncertainty, its growth along a
demixing line, ``plan``'s listing, the cube's CF ancillary variables, and ``suggest``
(and its command)."""

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from screening.campaign.cube import collect
from screening.campaign.load import load_campaign
from screening.campaign.plan import plan
from screening.campaign.run import run_campaign
from screening.campaign.simplex import distance, feasible
from screening.campaign.store import RunStore
from screening.campaign.suggest import suggest
from screening.cards.card import read_card, write_card
from screening.cli.main import main
from screening.data.dataset import read_dataset
from screening.data.scatter import QUANTITIES, scatter_of
from screening.uncertainty import load_calibration
from screening.uncertainty.calibration import route_pressure
from screening.uncertainty.quantities import level_pressure
from screening.virtual_press.library import benchmark_library_dir
from tests.conftest import lattice_campaign, write_campaign
from tests.screening.library_cards import library_card

CAL = load_calibration()
NAMES = ("MCC100", "MCC75-DCPD25", "MCC50-DCPD50", "DCPD100", "STA100")


def dataset(name):
    return read_dataset(benchmark_library_dir() / f"{name}.nc")


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    """Self-parametrised cards of five benchmark formulations, written to a folder."""
    d = tmp_path_factory.mktemp("unc")
    (d / "library").mkdir()
    cards = {}
    for n in NAMES:
        cards[n] = library_card(n)
        write_card(cards[n], d / "library" / f"{n}.nc")
    return d, cards


def camp(folder, cards, points, levels=(0.75, 0.85), extra=""):
    lib = ", ".join(f'"library/{n}.nc"' for n in cards)
    pts = "\n".join("[[targets.points]]\n" + "\n".join(f"{k} = {v}" for k, v in p.items())
                    for p in points)
    text = (f'components = ["MCC", "DCPD", "STA"]\nlibrary = [{lib}]\nblend = "tto"\n'
            f'[targets]\ndesign = "explicit"\n{extra}{pts}\n[stages]\n'
            f'to_density = [{", ".join(map(str, levels))}]\n[scene]\nmodel = "point"\n')
    path = folder / "c.toml"
    path.write_text(text)
    return load_campaign(path)


def test_measured_card_is_its_replicate_scatter_and_demixing_grows(library):
    """A measured formulation's card has exactly its replicate scatter, no model error;
    along the MCC-DCPD line beyond the two blends of the library the uncertainty grows
    at every level with the distance to the data."""
    folder, cards = library
    use = {n: cards[n] for n in ("MCC75-DCPD25", "MCC50-DCPD50")}
    pts = [{"MCC": 0.75, "DCPD": 0.25}, {"MCC": 0.8, "DCPD": 0.2}, {"MCC": 0.9, "DCPD": 0.1},
           {"MCC": 0.95, "DCPD": 0.05}]
    c = camp(folder, use, pts)
    p = plan(c)
    s = [x for x in p.samples]
    assert [x.route.method for x in s] == ["measured", "demixed", "demixed", "demixed"]
    own = scatter_of(cards["MCC75-DCPD25"], CAL.default())
    m = s[0].uncertainty
    for q in QUANTITIES:
        assert np.allclose(m["u"][q], own.at(q, [0.75, 0.85]), rtol=0, atol=1e-6), q  # 6 dp
        assert np.allclose(m["parts"][q]["model"], 0.0)
    assert m["scatter_source"] == "replicates"
    for q in QUANTITIES:
        u = np.array([x.uncertainty["u"][q] for x in s])      # (targets, levels)
        assert (np.diff(u, axis=0) > 0).all(), (q, u)
    el = [x.uncertainty["expected_l1"] for x in s]
    assert all(a < b for a, b in zip(el, el[1:], strict=False))
    listing = p.table()
    assert "exp. L1" in listing
    for x in s:
        u_p = np.mean(x.uncertainty["u"]["peak_pressure"])
        assert (f"{100 * x.uncertainty['expected_l1']:6.2f}%  {100 * u_p:5.1f}%"
                in listing), listing


def test_cube_has_cf_ancillary_uncertainty_variables(tmp_path):
    c = load_campaign(write_campaign(tmp_path, lattice_campaign("point", 2, (0.7, 0.8))))
    s = run_campaign(c)
    assert s.exit_code == 0
    m = json.loads(RunStore(tmp_path / "run").manifest_path.read_text())
    cube = collect(RunStore(tmp_path / "run"))
    for q in QUANTITIES:
        std = q + "_std"
        assert cube[q].attrs["ancillary_variables"] == std
        # not a CF standard name, so no standard_name "X standard_error" (CF 3.3)
        assert "standard_name" not in cube[std].attrs and "standard_name" not in cube[q].attrs
        assert cube[std].attrs["long_name"].startswith("standard uncertainty of")
        assert cube[std].attrs["units"] == cube[q].attrs["units"]
        for i, smp in enumerate(m["samples"]):
            want = np.array(smp["uncertainty"]["u"][q]) * np.abs(cube[q].values[i])
            assert np.allclose(cube[std].values[i], want, equal_nan=True)
    for v in ("expected_l1", "uncertainty_source"):
        assert "units" in cube[v].attrs and "long_name" in cube[v].attrs
    assert np.isfinite(cube["expected_l1"].values).all()
    assert set(cube["uncertainty_source"].values) == {"default"}   # bundled cards: no data
    assert cube.attrs.get("provenance") and "calibration_sha256" in cube.attrs["provenance"]


def test_suggest_spreads_a_batch_inside_bounds_and_constraints(library):
    folder, cards = library
    pure = {n: cards[n] for n in ("MCC100", "DCPD100", "STA100")}
    extra = ('m = 10\n[targets.upper]\nMCC = 0.8\n[[targets.constraints]]\n'
             'coefficients = { DCPD = 1.0, STA = 1.0 }\nmax = 0.7\n')
    path = folder / "s.toml"
    lib = ", ".join(f'"library/{n}.nc"' for n in pure)
    path.write_text(f'components = ["MCC", "DCPD", "STA"]\nlibrary = [{lib}]\n'
                    f'[targets]\ndesign = "lattice"\n{extra}[stages]\nto_density = [0.8]\n'
                    '[scene]\nmodel = "point"\n')
    c = load_campaign(path)
    picks = suggest(c, 3)
    assert len(picks) == 3
    for p in picks:
        assert feasible(p.point, [0, 0, 0], [0.8, 1, 1], [((0, 1, 1), None, 0.7)])
        assert all(distance(p.point, k) > 1e-9 for k in c.known.values())
        assert p.after < p.before and p.improved
    for a, b in zip(picks, picks[1:], strict=False):
        assert math.isclose(a.after, b.before)            # each scored after the earlier
    spacing = 0.1
    for i, a in enumerate(picks):
        for b in picks[i + 1:]:
            assert distance(a.point, b.point) > 2 * spacing - 1e-9, (a.label, b.label)
    r = CliRunner().invoke(main, ["suggest", str(path), "-n", "2"])
    assert r.exit_code == 0 and "expected reduction" in r.output, r.output
    assert picks[0].label in r.output
    bad = CliRunner().invoke(main, ["suggest", str(path), "-n", "0"])
    assert bad.exit_code != 0 and "Traceback" not in bad.output


def test_mix_and_demix_write_the_cards_error_bars(library):
    """``tabletscreen mix`` / ``demix`` store the card's uncertainty: a 50/50 mix of two
    pure cards at distance 0.5 with the convex model error at the route's level
    pressures (the larger of its inputs' 0-D pressures to each level), a demixing to
    the pure component beyond two blends (the lever 2, -1) with the extrapolating one,
    wider at every level than a convex route's at its distance and pressures."""
    folder, cards = library
    lib = folder / "library"
    run = CliRunner()
    r = run.invoke(main, ["mix", f"{lib}/MCC100.nc=0.5", f"{lib}/DCPD100.nc=0.5", "-o",
                          str(folder / "mix.nc")])
    assert r.exit_code == 0 and "expected L1" in r.output, r.output
    r = run.invoke(main, ["demix", "--towards", "MCC=1", f"{lib}/MCC75-DCPD25.nc",
                          f"{lib}/MCC50-DCPD50.nc", "-o", str(folder / "demix.nc")])
    assert r.exit_code == 0 and "expected L1" in r.output, r.output
    m = json.loads(read_card(folder / "mix.nc").attrs["uncertainty"])
    d = json.loads(read_card(folder / "demix.nc").attrs["uncertainty"])
    assert m["method"] == "mixed" and m["distance"] == pytest.approx(0.5)
    assert d["method"] == "demixed" and d["distance"] == pytest.approx(2 * 0.5)
    assert m["calibration_sha256"] == CAL.sha256
    pm = route_pressure({"MCC100": 0.5, "DCPD100": 0.5},
                        {n: level_pressure(cards[n], m["rho_m"]) for n in ("MCC100", "DCPD100")})
    pd = route_pressure({"MCC75-DCPD25": 2.0, "MCC50-DCPD50": -1.0},
                        {n: level_pressure(cards[n], d["rho_m"])
                         for n in ("MCC75-DCPD25", "MCC50-DCPD50")})
    for q in QUANTITIES:
        assert np.allclose(m["parts"][q]["model"], CAL.sigma(q, "mixed", 0.5, pm),
                           atol=1e-6), q
        assert np.allclose(d["parts"][q]["model"], CAL.sigma(q, "demixed", 1.0, pd),
                           atol=1e-6), q
    # wider than a convex route of the same distance score at the same pressures
    assert (np.array(d["parts"]["peak_pressure"]["model"])
            > CAL.sigma("peak_pressure", "mixed", 1.0, pd)).all()
    assert d["expected_l1"] > m["expected_l1"]
