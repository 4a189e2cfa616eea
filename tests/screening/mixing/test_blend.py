"""The default blend model (tangent TTO, Eq 6, B3, B5', B6) and the demixing fit:
identities, invariances, limits, the partition's physics and the demix(mix(...)) round
trip (docs/notes/blend-model.md)."""

import json

import numpy as np
import pytest

from screening.cards.card import card_table
from screening.errors import UserError
from screening.mixing import BlendModel, demix, dilute, mix
from screening.mixing.blend import self_consistency, self_consistent
from screening.mixing.mix import mix_paper
from solver.reduced.point import compact
from tests.conftest import bundled_card

MODELS = {"tto-eq6": BlendModel(), "tto-0.45": BlendModel(a=0.45),
          "iso-stress": BlendModel(rule="iso-stress", elastic="harmonic")}


@pytest.fixture(scope="module")
def pure():
    return {k: bundled_card(k) for k in ("MCC", "DCPD", "STA")}


def pressure_at(card, levels=(0.6, 0.7, 0.8)):
    """Axial stress (Pa) the card's frictionless 0-D loading needs at each in-die density."""
    r = compact(card_table(card), float(card.attrs["fill_density"]), to_density=0.82,
                increments=300, unload=False)
    return np.interp(levels, r["rho_m"].values, r["sigma_top"].values)


def values(card, k, rho):
    return np.interp(rho, card.rho.values, card[k].values)


def assert_close(a, b, rtol, keys=("E", "nu", "d", "beta", "R", "pb")):
    lo = max(a.rho.values[0], b.rho.values[0]) + 0.01
    r = np.linspace(lo, 0.9, 30)
    for k in keys:
        np.testing.assert_allclose(values(a, k, r), values(b, k, r), rtol=rtol, err_msg=k)


def test_the_default_is_the_tangent_tto_model_and_cards_record_it(pure):
    m = mix([pure["MCC"], pure["DCPD"]], [0.5, 0.5], ["MCC", "DCPD"])
    rec = json.loads(m.attrs["blend_model"])
    assert rec["rule"] == "tto" and rec["a"] == "tangent-sc" and rec["fitted_on"] == []
    assert BlendModel.from_dict(rec) == BlendModel()
    a_lo, a_hi = json.loads(m.attrs["transfer_ratio"])
    assert 0.25 < a_lo <= a_hi < 0.7          # Eq 6 for K0 0.46-0.63
    paper = mix([pure["MCC"], pure["DCPD"]], [0.5, 0.5], model=BlendModel.paper())
    assert json.loads(paper.attrs["blend_model"])["rule"] == "paper"


@pytest.mark.parametrize("name", list(MODELS))
def test_mixing_a_card_with_itself_returns_it(pure, name):
    c = pure["MCC"]
    m = mix([c, c], [0.3, 0.7], ["a", "b"], model=MODELS[name])
    # p_b is made consistent with the card's own rho_m_load(sigma), which its 0-D curve
    # meets to a fraction of a per cent, so p_b may move by that much
    np.testing.assert_allclose(pressure_at(m), pressure_at(c), rtol=0.01)
    assert_close(m, c, 0.01, keys=("E", "nu", "d", "beta", "R"))
    assert_close(m, c, 0.03, keys=("pb",))


@pytest.mark.parametrize("name", list(MODELS))
def test_the_order_of_the_inputs_changes_nothing(pure, name):
    a = mix([pure["MCC"], pure["DCPD"], pure["STA"]], [0.5, 0.3, 0.2], model=MODELS[name])
    b = mix([pure["STA"], pure["MCC"], pure["DCPD"]], [0.2, 0.5, 0.3], model=MODELS[name])
    np.testing.assert_allclose(pressure_at(a), pressure_at(b), rtol=1e-3)
    assert_close(a, b, 2e-3)
    assert a.attrs["composition"] == b.attrs["composition"]


def test_a_vanishing_component_drops_out(pure):
    ref = mix([pure["MCC"], pure["DCPD"]], [0.6, 0.4])
    for eps in (1e-3, 1e-6):
        m = mix([pure["MCC"], pure["DCPD"], pure["STA"]],
                [0.6 * (1 - eps), 0.4 * (1 - eps), eps])
        np.testing.assert_allclose(pressure_at(m), pressure_at(ref), rtol=5 * eps + 3e-3)
    m = mix([pure["MCC"], pure["DCPD"]], [1 - 1e-4, 1e-4])
    np.testing.assert_allclose(pressure_at(m), pressure_at(pure["MCC"]), rtol=0.01)


def test_the_paper_rule_is_available_and_unchanged(pure):
    cards, w = [pure["MCC"], pure["DCPD"], pure["STA"]], [0.5, 0.25, 0.25]
    a = mix(cards, w, model=BlendModel.paper())
    b = mix_paper(cards, w)
    for k in ("rho", "E", "pb", "d", "nu"):
        np.testing.assert_array_equal(a[k].values, b[k].values)


def test_self_consistent_limits():
    M = np.array([[1.0], [10.0]])
    y = np.array([[0.5], [0.5]])
    assert np.isclose(self_consistent(M, y, 0.0)[0], 1 / (0.5 / 1 + 0.5 / 10))
    assert np.isclose(self_consistent(M, y, 1e9)[0], 5.5, rtol=1e-3)
    assert np.isclose(self_consistent(M, y, 1.0)[0], np.sqrt(10.0), rtol=1e-6)  # geometric


def test_the_stiff_phase_carries_more_than_the_punch_stress(pure):
    """DCPD (stiff in strain) carries more than the blend stress, MCC less; the stress
    average (Eq 2) is the blend's."""
    m = mix([pure["MCC"], pure["DCPD"]], [0.5, 0.5], ["MCC", "DCPD"])
    p = json.loads(m.attrs["partition"])
    s = np.array(p["sigma"])
    sel = (s > 10e6) & (s < 400e6)
    assert sel.sum() >= 4
    assert (np.array(p["component_stress"]["DCPD"])[sel] > 1.05 * s[sel]).all()
    assert (np.array(p["component_stress"]["MCC"])[sel] < 0.98 * s[sel]).all()
    iso = mix([pure["MCC"], pure["DCPD"]], [0.5, 0.5], ["MCC", "DCPD"],
              model=MODELS["iso-stress"])
    # so the blend is stiffer than the iso-stress blend of the same cards
    assert (pressure_at(m) > 1.05 * pressure_at(iso)).all()


@pytest.mark.parametrize("w", [(0.5, 0.5, 0.0), (0.2, 0.3, 0.5), (0.25, 0.0, 0.75)])
def test_a_mixed_card_reproduces_its_own_sigma_functions(pure, w):
    """B6: the card's frictionless 0-D curve is the model's rho_m(sigma) (the table the
    FEM simulates describes the powder the mixing reads). Measured: 0.01-0.1 % for the
    benchmark library's cards, up to 1.3 % for starch-rich blends of the bundled cards
    (the paper's rule: 8-13 % for starch blends)."""
    m = mix([pure["MCC"], pure["DCPD"], pure["STA"]], list(w))
    assert np.nanmax(np.abs(self_consistency(m))) < (0.005 if w[2] < 0.6 else 0.015)


def test_pair_values_and_a_global_value_are_used_and_recorded(pure):
    cards, w = [pure["MCC"], pure["DCPD"]], [0.5, 0.5]
    names = ["MCC", "DCPD"]
    lo = mix(cards, w, names, model=BlendModel(a=0.2))
    hi = mix(cards, w, names, model=BlendModel(a=0.7))
    pair = mix(cards, w, names, model=BlendModel(a={"DCPD+MCC": 0.7, "default": 0.2},
                                                 fitted_on=("X", "Y")))
    assert (pressure_at(hi) > pressure_at(lo)).all()
    np.testing.assert_allclose(pressure_at(pair), pressure_at(hi), rtol=1e-6)
    rec = json.loads(pair.attrs["blend_model"])
    assert rec["a"] == {"DCPD+MCC": 0.7, "default": 0.2} and rec["fitted_on"] == ["X", "Y"]


def test_dilution_uses_the_model(pure):
    md = mix([pure["MCC"], pure["DCPD"]], [0.5, 0.5], ["MCC", "DCPD"])
    card, res = dilute({"MCC": 1 / 3, "DCPD": 1 / 3, "STA": 1 / 3}, [md, pure["STA"]])
    assert res < 1e-9 and card.attrs["route"] == "diluted"
    assert json.loads(card.attrs["blend_model"])["rule"] == "tto"


def test_bad_models_are_refused():
    for kw in (dict(rule="voronoi"), dict(elastic="x"), dict(a=-1), dict(a="fitted")):
        with pytest.raises(UserError):
            BlendModel(**kw)
    with pytest.raises(UserError, match="expected 'tto' or 'paper'"):
        BlendModel.named("iso")


def _knowns(pure, target, other, fractions, model):
    out = []
    for wt in fractions:
        m = mix([pure[target], pure[other]], [wt, 1 - wt], [target, other], model=model)
        m.attrs["tablet_rho"] = json.dumps([0.55, 0.8])
        out.append(m)
    return out


@pytest.mark.parametrize("target, other", [("MCC", "DCPD"), ("DCPD", "STA")])
def test_demixing_mixtures_returns_the_pure_card(pure, target, other):
    """demix(mix(...)) with the same model gives back the pure card over the densities the
    data determine (``supported_rho``), with the other pure card known and with it unknown
    (a composite fitted alongside): the loading curve within 1 % (measured 0.12-0.65 %),
    E, p_b and d within 2 % (measured 0.6-1.7 %; docs/notes/blend-model.md 6.2). Before
    (smooth loading curves on nodes even in log stress, 8 density nodes, alpha fixed at
    0.03): 2.6-5.6 %."""
    model = BlendModel(a=0.45)
    knowns = _knowns(pure, target, other, (0.75, 0.5), model)
    truth = pure[target]
    for inputs in (knowns + [pure[other]], knowns):
        d = demix({target: 1.0}, inputs, model=model)
        assert d.attrs["route"] == "demixed" and json.loads(d.attrs["not_determined"]) == []
        lo, hi = json.loads(d.attrs["supported_rho"])
        r = np.linspace(lo + 0.01, min(hi, 0.85), 20)
        for k in ("E", "pb", "d"):
            err = np.abs(values(d, k, r) / values(truth, k, r) - 1).max()
            assert err < 0.02, (k, err, len(inputs))
        s = np.linspace(0.1, 1.0, 10) * float(np.interp(hi, truth.rho_out.values,
                                                        truth.sigma.values))
        got = np.interp(s, d.sigma.values, d.rho_m_load.values)
        want = np.interp(s, truth.sigma.values, truth.rho_m_load.values)
        assert np.abs(got / want - 1).max() < 0.01
        assert d.attrs["fill_density"] == pytest.approx(truth.attrs["fill_density"], rel=1e-6)
        assert json.loads(d.attrs["fit_residual"])["rho_m"] < 1e-3      # measured 1.5-5.9e-4


@pytest.mark.parametrize("target, other", [("MCC", "DCPD"), ("DCPD", "STA")])
def test_a_modulus_the_averages_do_not_determine_comes_back_from_the_recovery(
        pure, target, other, monkeypatch):
    """demix(mix(...)) with the B5' fit of E declared undetermined: E comes from the pure
    card's own elastic recovery (``ln(rho_m / rho) = p / K``, which the bundled cards obey
    exactly) within 8 % over the supported densities (measured 4.0-7.1 %, against
    1.1-1.7 % from B5'), with the other card known and as a composite fitted alongside."""
    from screening.mixing import demix_fit

    monkeypatch.setattr(demix_fit._Linear, "modulus_undetermined",
                        staticmethod(lambda inv, residual: True))
    model = BlendModel(a=0.45)
    knowns = _knowns(pure, target, other, (0.75, 0.5), model)
    truth = pure[target]
    for inputs in (knowns + [pure[other]], knowns):
        d = demix({target: 1.0}, inputs, model=model)
        assert json.loads(d.attrs["not_determined"]) == ["E"]
        assert json.loads(d.attrs["not_determined_from"]) == {"E": "recovery"}
        lo, hi = json.loads(d.attrs["supported_rho"])
        r = np.linspace(lo + 0.01, min(hi, 0.85), 20)
        err = np.abs(values(d, "E", r) / values(truth, "E", r) - 1).max()
        assert err < 0.08, (err, len(inputs))


def test_demixing_is_refused_where_the_data_cannot_determine_the_card(pure):
    m = mix([pure["MCC"], pure["DCPD"]], [0.5, 0.5])
    with pytest.raises(UserError, match="formulation.*unknown cards.*press MCC75-DCPD25"):
        demix({"MCC": 1.0}, [m])
    a = mix([pure["MCC"], pure["DCPD"]], [0.5, 0.5])
    b = mix([pure["MCC"], pure["DCPD"]], [0.51, 0.49])
    with pytest.raises(UserError, match="no lever.*press MCC"):
        demix({"MCC": 1.0}, [a, b])
    c = mix([pure["MCC"], pure["DCPD"]], [0.05, 0.95])
    d = mix([pure["MCC"], pure["DCPD"]], [0.03, 0.97])
    with pytest.raises(UserError, match="fills at most .* press MCC52-DCPD48"):
        demix({"MCC": 1.0}, [c, d, pure["DCPD"]])


@pytest.fixture(scope="module")
def library_cards():
    """The benchmark library's 12 formulations, each parametrised from its data set."""
    from tests.screening.library_cards import library_card, library_dataset, library_names

    return {n: (library_card(n), library_dataset(n)) for n in library_names()}


@pytest.fixture(scope="module")
def starch_left_out(library_cards):
    """STA100 demixed from the 11 other formulations of the benchmark library (its
    leave-one-out route, with a = 0.444, the transfer ratio the planner fits there), its
    self-parametrised card and its data set."""
    names = [n for n in library_cards if n != "STA100"]
    own, ds = library_cards["STA100"]
    card = demix({"STA": 1.0}, [library_cards[n][0] for n in names], names,
                 model=BlendModel(a=0.444))
    return card, own, ds


def test_leave_one_out_starch_is_demixed_with_its_modulus_from_its_elastic_recovery(
        starch_left_out):
    """The B4/B5' averages do not determine STA's E (residuals above 4 scatters). E comes
    from its own elastic recovery, ``ln(rho_m / rho) = s (1 + 2 K0) (1 - 2 nu) / E`` (the
    relation the self-parametrised card obeys within 4 % above rho 0.58), which reproduces
    the formulations' unloading about as well as the free B5' fit (7.4 against 6.9
    scatters; the prior: 62). Before, E came from the prior (flat at 0.86 GPa) and the
    second pass squeezed the card's densities below 0.60, p_b was continued to 1e11 Pa and
    the FEM's material point failed at rho_m 0.745. Now: the densities span the tablets',
    the FEM curves within 4 % L1 of the data (measured 2.62 % on the library without
    ejection forces, 2.32 % on the one with them)."""
    from screening.simulation.against_data import card_against_data

    card, own, ds = starch_left_out
    nd = json.loads(card.attrs["not_determined"])
    assert "E" in nd and json.loads(card.attrs["not_determined_from"])["E"] == "recovery"
    lo, hi = json.loads(card.attrs["supported_rho"])
    assert lo < 0.55 and hi > 0.78, (lo, hi)
    tab = card_against_data(card, ds, mesh="standard")
    print(f"rho {lo:.3f}-{hi:.3f}, L1 {float(np.mean(tab.L1_mean.values)):.2f} %")
    assert set(tab.status.values.tolist()) == {"ok"}
    assert float(np.mean(tab.L1_mean.values)) < 4.0


def test_leave_one_out_starch_modulus_follows_its_own_card(starch_left_out):
    """The demixed STA card's E within 40 % of the self-parametrised card's, compared
    where the data are: up to the densest tablet (out of the die); above it both cards
    extrapolate. Measured E / own E 0.88-1.11 on the library with ejection forces (before
    the loading-curve nodes were spaced in strain: 0.84-1.07 below the densest tablet and
    1.66 at it, rho 0.797, where the recovery's E rose at the top of its range)."""
    card, own, ds = starch_left_out
    lo, hi = json.loads(card.attrs["supported_rho"])
    rho_top = float(np.nanmax(np.nanmean(
        ds["mass"].values / (np.pi / 4 * ds["out_diameter"].values ** 2
                             * ds["out_height"].values) / ds.attrs["true_density"], axis=-1)))
    r = np.linspace(lo + 0.01, min(hi, rho_top), 12)
    ratio = values(card, "E", r) / values(own, "E", r)
    assert np.all(np.abs(ratio - 1) < 0.4), ratio


def test_fig6_starch_route_runs_on_the_fem(library_cards):
    """STA demixed from MCC33-DCPD33-STA33 and MCC25-DCPD25-STA50 (Fig 6's starch route,
    default model): the FEM simulates every tablet of STA100's data set. One tablet's
    unloading stalls on a plateau of punch stress below 1 % of the peak (the top yields in
    shear in extension and follows the punch); the FEM counts it as released there
    (``RELEASED_FRACTION``, 2 %) where it used to stop with "Newton did not converge".
    The FEM's L1 against the data within 0.3
    points of the column model's, which has no such stall (measured 2.29 and 2.32 %)."""
    from screening.simulation.against_data import card_against_data

    names = ["MCC33-DCPD33-STA33", "MCC25-DCPD25-STA50"]
    card = demix({"STA": 1.0}, [library_cards[n][0] for n in names], names)
    ds = library_cards["STA100"][1]
    fem = card_against_data(card, ds, model="fem")
    col = card_against_data(card, ds, model="column")
    assert set(fem.status.values.tolist()) == {"ok"}
    assert abs(float(fem.L1_mean.mean()) - float(col.L1_mean.mean())) < 0.3
    assert float(fem.L1_mean.mean()) < 6.9


def test_leave_one_out_dcpd_fit_does_not_stall(library_cards):
    """DCPD100 demixed from the 11 other formulations with a transfer ratio where the
    loading fit from the richest formulation's curve stalled (a = 0.45: rho_m rms 0.028,
    the card's p_b 20-31 % low and the column L1 9.3 %): the second start (curves scaled
    to fit) reaches the fit of the neighbouring ratios (rho_m rms 0.004; column L1
    1.97-2.10 % for a = 0.40-0.45, against 1.62 % for DCPD100's own card)."""
    from screening.simulation.against_data import card_against_data

    names = [n for n in library_cards if n != "DCPD100"]
    card = demix({"DCPD": 1.0}, [library_cards[n][0] for n in names], names,
                 model=BlendModel(a=0.45))
    assert json.loads(card.attrs["fit_residual"])["rho_m"] < 0.008
    tab = card_against_data(card, library_cards["DCPD100"][1], model="column")
    assert float(np.mean(tab.L1_mean.values)) < 3.0


def test_demixing_with_pair_values_and_the_eq6_default(pure):
    """A pair without a value takes Eq 6 in the demixing fit too (there it is an array on
    each formulation's stresses, which the pair weighting used to ``float()``): the
    DCPD+STA pair missing from ``{"DCPD+MCC": 0.45}`` gives the same card as the model
    with Eq 6 throughout."""
    knowns = _knowns(pure, "DCPD", "STA", (0.75, 0.5), BlendModel())
    pairs = BlendModel(a={"DCPD+MCC": 0.45, "default": "tangent-sc"})
    got = demix({"DCPD": 1.0}, knowns + [pure["STA"]], model=pairs)
    want = demix({"DCPD": 1.0}, knowns + [pure["STA"]], model=BlendModel())
    r = np.linspace(*json.loads(want.attrs["supported_rho"]), 12)
    for k in ("E", "pb", "d"):
        np.testing.assert_allclose(values(got, k, r), values(want, k, r), rtol=1e-9)
