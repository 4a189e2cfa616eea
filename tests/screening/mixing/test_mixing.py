"""The paper's mixing, dilution and demixing (Eq 19-29, ``BlendModel.paper()``):
identities, invariances, limits and the demix(mix(...)) round trip. The default blend
model is tested in test_blend.py."""

import json

import numpy as np
import pytest

from screening.cards.card import add_sigma_functions, card_table, make_card, read_card
from screening.errors import UserError
from screening.mixing.blend import BlendModel
from screening.mixing.demix import demix as demix_any
from screening.mixing.mix import convex_weights
from screening.mixing.mix import dilute as dilute_any
from screening.mixing.mix import mix as mix_any
from solver.material.dpc import PARAMETERS, DPCTable
from tests.conftest import LIBRARY

MCC = read_card(LIBRARY / "mcc-ph102.nc")
PAPER = BlendModel.paper()


def mix(cards, weights, names=None, **kw):
    return mix_any(cards, weights, names, model=PAPER, **kw)


def demix(target, cards, names=None):
    return demix_any(target, cards, names, model=PAPER)


def dilute(target, cards, names=None):
    return dilute_any(target, cards, names, model=PAPER)


def synthetic(name, rho0, rho_t, scale_E=1.0, **kw):
    base = dict(rho=[rho0, 0.6, 0.75, 0.9, 0.99], E=np.array([2e9, 6e9, 14e9, 25e9, 35e9]),
                nu=[0.15, 0.18, 0.22, 0.25, 0.27], d=[0.2e6, 1e6, 3e6, 8e6, 15e6],
                beta=[50, 55, 60, 62, 63], R=[0.5, 0.6, 0.7, 0.8, 0.9],
                pb=[5e6, 60e6, 250e6, 900e6, 3e9], alpha=0.03)
    base.update(kw)
    base["E"] = np.asarray(base["E"]) * scale_E
    return add_sigma_functions(make_card(DPCTable(**base), true_density=rho_t, fill_density=rho0,
                                         wall_friction=0.2, composition={name: 1.0},
                                         route="measured", sources=["synthetic"]))


DCPD = synthetic("DCPD", 0.45, 2389.0)
STA = synthetic("STA", 0.38, 1516.0, E=[0.3e9, 0.8e9, 1.5e9, 2.5e9, 3.5e9],
                pb=[1e6, 20e6, 60e6, 150e6, 1e9], d=[0.1e6, 0.4e6, 1e6, 2e6, 4e6])


def params_on(card, rho):
    t = card_table(card)
    return {k: t.at(rho)[k] for k in PARAMETERS}


def assert_same_card(a, b, rho, rtol, atol=1e-12):
    pa, pb = params_on(a, rho), params_on(b, rho)
    for k in PARAMETERS:
        np.testing.assert_allclose(pa[k], pb[k], rtol=rtol, atol=atol, err_msg=k)


@pytest.mark.parametrize("w", [0.01, 0.3, 0.5, 0.99])
def test_mixing_a_card_with_itself_returns_it(w):
    m = mix([MCC, MCC], [w, 1 - w])
    assert_same_card(m, MCC, np.linspace(0.301, 0.9999, 300), 1e-7)
    assert m.attrs["route"] == "mixed"
    assert json.loads(m.attrs["composition"]) == {"MCC": 1.0}


def test_the_order_of_the_inputs_changes_nothing():
    a = mix([MCC, DCPD, STA], [0.5, 0.3, 0.2])
    b = mix([STA, MCC, DCPD], [0.2, 0.5, 0.3])
    np.testing.assert_allclose(a.rho.values, b.rho.values, rtol=1e-12)
    for k in PARAMETERS:
        np.testing.assert_allclose(a[k].values, b[k].values, rtol=1e-12)
    assert a.attrs["composition"] == b.attrs["composition"]


def test_a_vanishing_component_drops_out_continuously():
    rho = np.linspace(0.36, 0.95, 100)
    zero = mix([MCC, DCPD, STA], [0.6, 0.4, 0.0])
    errors = []
    for eps in (1e-3, 1e-6, 1e-9):
        abc = mix([MCC, DCPD, STA], [0.6 * (1 - eps), 0.4 * (1 - eps), eps])
        pa, pz = params_on(abc, rho), params_on(zero, rho)
        errors.append(max(np.abs(pa[k] / pz[k] - 1).max() for k in ("E", "pb", "d")))
    assert errors[0] < 0.01 and errors[1] < 1e-4 and errors[2] < 1e-7, errors
    # and with weight zero the third card is absent (up to the stress-grid sampling)
    pz, pab = params_on(zero, rho), params_on(mix([MCC, DCPD], [0.6, 0.4]), rho)
    for k in ("E", "pb", "d"):
        assert np.abs(pz[k] / pab[k] - 1).max() < 1e-3, k


@pytest.mark.parametrize("w", [1e-9, 1 - 1e-9])
def test_extreme_fractions_are_finite(w):
    m = mix([MCC, DCPD], [w, 1 - w])
    for k in PARAMETERS:
        assert np.isfinite(m[k].values).all()
    end = MCC if w > 0.5 else DCPD
    rho = np.linspace(end.attrs["fill_density"] + 0.01, 0.93, 50)
    assert_same_card(m, end, rho, 1e-5, atol=1e-8)  # alpha: 0 against 0.03 * 1e-9


def test_eq23_is_volume_additivity_without_elastic_strain():
    """With E huge the in-die and out-of-die densities coincide and Eq 21-23 reduce to
    1/rho = sum_i phi_i / rho_i (docs/design.md 6)."""
    a = synthetic("A", 0.45, 2389.0, scale_E=1e4)
    b = synthetic("B", 0.38, 1516.0, scale_E=1e4, pb=[1e6, 20e6, 60e6, 150e6, 1e9])
    w = np.array([0.3, 0.7])
    m = mix([a, b], w)
    phi = (w / [2389.0, 1516.0]) / np.sum(w / [2389.0, 1516.0])
    s = m.sigma.values[1:-1]
    ra = np.interp(s, a.sigma.values, a.rho_out.values)
    rb = np.interp(s, b.sigma.values, b.rho_out.values)
    expected = 1 / (phi[0] / ra + phi[1] / rb)
    got = np.interp(s, m.sigma.values, m.rho_out.values)
    np.testing.assert_allclose(got, expected, rtol=1e-4)
    assert m.attrs["true_density"] == pytest.approx(1 / np.sum(w / [2389.0, 1516.0]))


@pytest.mark.parametrize("target, truth", [({"MCC": 1.0}, MCC), ({"DCPD": 1.0}, DCPD)])
def test_demixing_mixtures_of_pure_cards_returns_the_pure_card(target, truth):
    knowns = [mix([MCC, DCPD], [w, 1 - w]) for w in (0.25, 0.5, 0.75)]
    for inputs in (knowns[:2], knowns[1:], knowns):
        d = demix(target, inputs)
        assert d.attrs["route"] == "demixed"
        # the density range the inputs support: what a die reaches for the target
        top = float(truth.rho_out.values[-1])
        rho = np.linspace(truth.attrs["fill_density"] + 0.01, top, 60)
        pd, pt = params_on(d, rho), params_on(truth, rho)
        for k in ("E", "pb", "d"):
            assert np.abs(pd[k] / pt[k] - 1).max() < 0.02, k
        assert d.attrs["true_density"] == pytest.approx(truth.attrs["true_density"])
        assert d.attrs["fill_density"] == pytest.approx(truth.attrs["fill_density"])


def test_partial_demixing_towards_a_mixture():
    target = {"MCC": 0.8, "DCPD": 0.2}
    truth = mix([MCC, DCPD], [0.8, 0.2])
    knowns = [mix([MCC, DCPD], [w, 1 - w]) for w in (0.4, 0.6)]
    d = demix(target, knowns)
    rho = np.linspace(0.4, float(truth.rho_out.values[-1]), 40)
    pd, pt = params_on(d, rho), params_on(truth, rho)
    for k in ("E", "pb"):
        assert np.abs(pd[k] / pt[k] - 1).max() < 0.05, k


def test_non_physical_demixing_is_detected():
    """Data that do not follow the mixing rule, extrapolated far (the paper's pure DCPD
    from MCC-starch data): a negative modulus is refused with the cause, not returned."""
    a = mix([STA, DCPD], [0.7, 0.3])
    b = mix([STA, DCPD], [0.5, 0.5])
    b["E"] = b["E"] * 1.3  # a 30 % stiffer measurement of the 50/50 blend
    with pytest.raises(UserError, match="Young's modulus is non-physical"):
        demix({"DCPD": 1.0}, [a, b])


def test_too_short_a_lever_is_refused():
    knowns = [mix([STA, DCPD], [w, 1 - w]) for w in (0.97, 0.99)]
    with pytest.raises(UserError, match="too close together"):
        demix({"DCPD": 1.0}, knowns)


def test_inputs_off_the_line_are_refused():
    a = mix([MCC, DCPD], [0.5, 0.5])
    b = mix([MCC, STA], [0.5, 0.5])
    with pytest.raises(UserError, match="not on one line"):
        demix({"MCC": 1.0}, [a, b])


def test_dilution_reaches_the_centre_from_binaries_and_a_pure_card():
    md = mix([MCC, DCPD], [0.5, 0.5])
    target = {"MCC": 1 / 3, "DCPD": 1 / 3, "STA": 1 / 3}
    card, residual = dilute(target, [md, STA])
    assert residual < 1e-9
    assert card.attrs["route"] == "diluted"
    comp = json.loads(card.attrs["composition"])
    for k, v in target.items():
        assert comp[k] == pytest.approx(v, abs=1e-9)
    direct = mix([MCC, DCPD, STA], [1 / 3, 1 / 3, 1 / 3])
    rho = np.linspace(0.4, 0.9, 30)
    pd, pm = params_on(card, rho), params_on(direct, rho)
    assert np.abs(pd["E"] / pm["E"] - 1).max() < 0.1  # two routes, one formulation


def test_convex_weights_report_targets_outside_the_hull():
    w, res = convex_weights({"MCC": 1.0}, [{"MCC": 0.5, "DCPD": 0.5}, {"DCPD": 1.0}])
    assert res > 0.3 and w.sum() == pytest.approx(1) and (w >= 0).all()


def test_bad_weights_are_refused():
    with pytest.raises(UserError, match="sum to"):
        mix([MCC, DCPD], [0.5, 0.6])
    with pytest.raises(UserError, match="non-negative"):
        mix([MCC, DCPD], [-0.5, 1.5])


def test_physical_problems_name_the_cause():
    from screening.mixing.physical import physical_problems

    rho = np.linspace(0.5, 0.8, 7)
    good = dict(E=np.linspace(1e9, 5e9, 7), nu=np.full(7, 0.25), d=np.linspace(1e6, 4e6, 7),
                beta=np.full(7, 60.0), R=np.full(7, 0.6), pb=np.linspace(20e6, 200e6, 7),
                alpha=np.full(7, 0.03))
    assert physical_problems(rho, good) == []
    cases = {"E falls": dict(E=np.array([1, 2, 3, 2.5, 3, 4, 5]) * 1e9),
             "E <= 0": dict(E=np.array([1, 2, -3, 2.5, 3, 4, 5]) * 1e9),
             "nu = 0.47": dict(nu=np.array([0.25, 0.3, 0.47, 0.3, 0.3, 0.3, 0.3])),
             "p_b falls": dict(pb=np.array([20, 40, 60, 30, 80, 100, 200]) * 1e6),
             "p_a": dict(d=np.full(7, 60e6))}
    for cause, change in cases.items():
        got = physical_problems(rho, {**good, **change})
        assert any(cause in g for g in got), (cause, got)


def test_a_good_demixed_card_passes_the_check_and_says_where_it_is_supported():
    from screening.mixing.demix import MIN_DRHO
    from screening.mixing.physical import check_physical as check_card

    knowns = [mix([STA, DCPD], [w, 1 - w]) for w in (0.5, 0.75)]
    d = demix({"DCPD": 1.0}, knowns)
    assert check_card(d) == [] and json.loads(d.attrs["problems"]) == []
    lo, hi = json.loads(d.attrs["supported_rho"])
    assert d.attrs["fill_density"] - 1e-9 <= lo < hi <= 1
    # the demixed rows are thinned, so that scatter cannot make d(xi)/d(rho) spike
    body = d.rho.values[d.rho.values < float(d.rho_out.values[-1]) - 1e-12]
    assert np.diff(body).min() >= MIN_DRHO - 1e-12


def test_a_demixed_modulus_that_falls_with_density_is_refused():
    """The paper's failing case in our data (pure DCPD from MCC-starch 50/50 and
    33/33/33): E stays positive but falls with density inside the inputs' range."""
    a = mix([STA, DCPD], [0.75, 0.25])
    b = mix([STA, DCPD], [0.5, 0.5])
    b["E"] = b["E"] * np.linspace(1.0, 0.8, b.sizes["rho"])  # softening measurement error
    with pytest.raises(UserError, match="E falls by"):
        demix({"DCPD": 1.0}, [a, b])


def test_the_papers_failing_case_on_the_benchmark_library_is_refused():
    """Pure DCPD demixed from the virtual press's MCC-STA 50/50 and 33/33/33 data sets (the
    case the paper reports as failing) is refused by demix with its cause, not returned
    (here: a p_b plateau the FEM stalls on; on a library with 3 % hardness scatter it was
    a demixed E falling 21 % with density)."""
    from tests.screening.library_cards import library_card

    cards = [library_card(n) for n in ("MCC50-STA50", "MCC33-DCPD33-STA33")]
    with pytest.raises(UserError, match="not a physical material") as exc:
        demix({"DCPD": 1.0}, cards)
    print(exc.value)


def test_a_yield_stress_plateau_is_a_physical_problem():
    """A p_b that stops rising over 0.01 of density (a plateau the FEM stalls on) is
    flagged; the bundled cards harden everywhere."""
    from screening.mixing.physical import check_physical as check_card
    from screening.mixing.physical import physical_problems

    rho = np.linspace(0.5, 0.7, 41)
    pb = 50e6 * np.exp(8 * (rho - 0.5))
    flat = pb.copy()
    flat[(rho > 0.6) & (rho <= 0.62)] = pb[rho > 0.6][0]
    flat[rho > 0.62] *= pb[rho > 0.6][0] / flat[rho > 0.62][0]
    base = dict(E=np.full(41, 2e9), nu=np.full(41, 0.25), d=np.full(41, 1e6),
                beta=np.full(41, 60.0), R=np.full(41, 0.5), alpha=np.full(41, 0.03))
    assert physical_problems(rho, {**base, "pb": pb}) == []
    problems = physical_problems(rho, {**base, "pb": flat})
    assert len(problems) == 1 and "stops hardening" in problems[0], problems
    tab = json.loads(MCC.attrs["tablet_rho"]) if "tablet_rho" in MCC.attrs else None
    assert check_card(MCC, tab and [tab[0], tab[-1]]) == []


def _blend_fe_and_mixed(layout):
    """MCC-DCPD filling half the die each, compacted frictionless to rho_m 0.8 as an FE
    blend (``layers``: horizontal layers; ``random``: the virtual press's stratified
    random elements), and the card mixed from the two cards by Eq 19-23 (0-D)."""
    from screening.cards.card import card_table
    from screening.virtual_press.blend import assign_components, element_volumes
    from solver.fem import compact_fem
    from solver.reduced.point import compact

    dcpd = read_card(LIBRARY / "dcpd.nc")
    rt, r0 = (np.array([c.attrs[k] for c in (MCC, dcpd)]) for k in ("true_density",
                                                                    "fill_density"))
    w_mcc = rt[0] * r0[0] / (rt[0] * r0[0] + rt[1] * r0[1])   # y0 = 1/2 (docs/design.md 6)
    mixed = mix([MCC, dcpd], [w_mcc, 1 - w_mcc], ["MCC", "DCPD"])
    nr, nz = 4, 16
    if layout == "layers":
        card = np.repeat(np.arange(nz) >= nz // 2, nr).astype(int)
    else:
        card = assign_components(np.array([0.5, 0.5]), element_volumes((nr, nz)),
                                 np.random.default_rng(0))
    fe = compact_fem([card_table(MCC), card_table(dcpd)], r0[card], card=card,
                     to_density=0.8, friction=0.0, double_ended=False, mesh=(nr, nz),
                     fill_height=8e-3, die_diameter=11.28e-3)
    pt = compact(card_table(mixed), mixed.attrs["fill_density"], to_density=0.8,
                 fill_height=8e-3, die_diameter=11.28e-3)
    assert fe.attrs["status"] == "ok" and pt.attrs["status"] == "ok"
    # the blend's in-die density: its solid volume (sum of element volume x fill density,
    # equal to the mixed card's fill density here) over the die volume between the punches
    vol = element_volumes((nr, nz))
    solid = float(np.sum(vol * r0[card]) / vol.sum())
    assert abs(solid / mixed.attrs["fill_density"] - 1) < 0.01
    fe["rho_m"] = solid * 8e-3 / fe["height"]
    return fe, pt


def test_mixing_reproduces_an_iso_stress_blend():
    """Eq 19-23 assume every component carries the same stress. Horizontal layers in a
    frictionless die do exactly that: the mixed card's compaction curve is the layered FE
    blend's (measured 0.13 % L1, peak within 0.5 %). The virtual press's random blends
    are stiffer (this one: peak 32 % above the mixed card's, L1 5.5 %), which is why
    mixing misses the paper there."""
    from screening.data.l1 import l1

    out = {}
    for layout in ("layers", "random"):
        fe, pt = _blend_fe_and_mixed(layout)
        lf, lp = fe.stage.values == 0, pt.stage.values == 0
        out[layout] = (l1(pt.rho_m.values[lp], pt.sigma_top.values[lp], fe.rho_m.values[lf],
                          fe.sigma_top.values[lf]),
                       float(fe.sigma_top.values[lf].max() / pt.sigma_top.values[lp].max()))
    print({k: f"L1 {100 * a:.2f} %, FE / mixed peak {b:.3f}" for k, (a, b) in out.items()})
    assert out["layers"][0] < 0.005 and abs(out["layers"][1] - 1) < 0.01
    assert out["random"][1] > 1.05 and out["random"][0] > 4 * out["layers"][0]
