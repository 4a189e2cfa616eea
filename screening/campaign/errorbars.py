"""The error bars of a campaign's samples (issue 14): the campaign's side of
:mod:`screening.uncertainty`.

:func:`sample_prediction` gives a planned sample's :class:`~screening.uncertainty.Prediction`
from its route (the inputs' scatter propagated, the model error of its method and distance
score, the composition's own scatter); :func:`annotate` puts one on every sample of a plan
(the manifest carries it; it is no part of any task id, so a new calibration reruns
nothing). :func:`cube_variables` turns the manifest's predictions into the cube's CF
ancillary variables. :func:`card_uncertainty` is the same prediction for a card that
``tabletscreen mix`` / ``demix`` writes. :func:`planner` is the campaign planner's card
of one composition from a set of known cards (the calibration's leave-one-out and the
benchmarks use it).

The cube (:mod:`screening.campaign.cube`) gets, for each headline summary ``X`` on
(sample, level) (``peak_pressure``, ``rho_out``, ``tensile_strength``,
``residual_sigma_r``), ``X_std``: the standard uncertainty in ``X``'s units
(``u |X|``), linked by ``X``'s attribute ``ancillary_variables = "X_std"`` (CF 3.4) and
named by its ``long_name``; no ``standard_name``: CF's ``standard_error`` modifier
qualifies a name of the CF standard name table, and ``X`` is not one; and per sample
``expected_l1`` (Eq 30, per cent) and ``uncertainty_source`` (the composition's own
scatter: ``replicates`` when measured, else ``default``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from screening.campaign import routes, simplex
from screening.campaign.load import Campaign
from screening.cards.card import composition_of
from screening.data.scatter import QUANTITIES, Scatter, scatter_of
from screening.mixing import BlendModel
from screening.mixing.interaction import fit_interaction, usable_blends
from screening.uncertainty import Prediction, load_calibration, predict
from screening.uncertainty.calibration import route_pressure
from screening.uncertainty.propagate import route_coefficients
from screening.uncertainty.quantities import level_pressure

STD_SUFFIX = "_std"


def planner(point, known_cards: dict, components, blend: str = "tto-fit", table=None,
            model=None):
    """``(route, make)``: the planner's route to ``point`` from ``known_cards`` (name ->
    card) built with the campaign's blend model (``tto-fit``: fitted to the measured
    blends whose pure cards are known; ``table`` a precomputed
    :func:`~screening.mixing.interaction.interaction_table`; ``model``: the
    :func:`planner_model` already fitted), or ``(None, None)``."""
    known = {n: tuple(float(composition_of(c).get(k, 0.0)) for k in components)
             for n, c in known_cards.items()}
    model = model if model is not None else planner_model(known_cards, blend, table)
    r = routes.with_model(routes.choose(point, known, len(components)), model, known, point)
    if r is None:
        return None, None
    return r, (lambda: routes.build_card(r, known_cards, components, point))


def planner_model(known_cards: dict, blend: str = "tto-fit", table=None):
    """The blend model :func:`planner` builds routes with: ``tto-fit`` with a ``table``
    fits the transfer ratio to the blends whose pure cards are among ``known_cards`` only
    (a held-out pure card must not enter the fit through the blends' objective);
    otherwise :func:`~screening.campaign.routes.campaign_model`."""
    if blend == "tto-fit" and table is not None:
        usable = usable_blends(known_cards)[0]
        return fit_interaction(known_cards, "global",
                               table={n: v for n, v in table.items() if n in usable})
    return routes.campaign_model(blend, known_cards)


def level_densities(card, levels, kind: str) -> np.ndarray:
    """The in-die densities of a campaign's ``levels`` for ``card`` (``kind``
    ``to_density``, or ``to_pressure`` in Pa: through the card's ``rho_m_load(sigma)``);
    NaN where a pressure level cannot be mapped (the scatter then takes its mean)."""
    levels = np.asarray(levels, float)
    if kind == "to_density":
        return levels
    if "sigma" in card.coords and "rho_m_load" in card:
        return np.interp(levels, card["sigma"].values, card["rho_m_load"].values,
                         right=np.nan)
    return np.full(levels.shape, np.nan)


def level_pressures(card, levels, kind: str) -> np.ndarray:
    """The pressure (Pa) to bring ``card`` to each of a campaign's ``levels``: the levels
    themselves for ``to_pressure``, else the 0-D model's
    (:func:`~screening.uncertainty.quantities.level_pressure`, milliseconds per level):
    the level variable of the model error."""
    levels = np.asarray(levels, float)
    if kind == "to_pressure":
        return levels.copy()
    return level_pressure(card, levels)


@dataclass
class Library:
    """What the uncertainty of a route needs of the library: each card's composition, its
    scatter and its pressure at the campaign's levels (:meth:`add`: a hypothetical card,
    pressed next, at the default scatter, its pressure to each level estimated from its
    route from the others: the route's coefficients on the logarithms of its inputs')."""

    points: dict                       # name -> point
    u: dict                            # name -> quantity -> array over the levels
    own: dict                          # name -> the card's Scatter at the levels
    rho_m: dict                        # name -> the levels as in-die densities
    n_levels: int
    default: Scatter
    hypothetical: set = field(default_factory=set)
    p: dict = field(default_factory=dict)  # name -> pressure (Pa) to each level

    def add(self, name, point) -> None:
        est = np.full(self.n_levels, np.nan)
        if self.points:
            r = routes.choose(tuple(point), self.points, len(point))
            if r is not None:
                coefs = route_coefficients(r, point, self.points.__getitem__)
                with np.errstate(divide="ignore", invalid="ignore"):
                    est = np.exp(sum(c * np.log(self.p[n]) for n, c in coefs.items()))
        self.points[name] = tuple(point)
        self.u[name] = {q: self.default.at(q, np.full(self.n_levels, np.nan))
                        for q in QUANTITIES}
        self.own[name] = self.default
        self.rho_m[name] = np.full(self.n_levels, np.nan)
        self.p[name] = est
        self.hypothetical.add(name)

    def remove(self, name) -> None:
        for d in (self.points, self.u, self.own, self.rho_m, self.p):
            d.pop(name, None)
        self.hypothetical.discard(name)

    def route_pressure(self, route, point) -> np.ndarray:
        """The route's level pressures (Pa; NaN: unknown;
        :func:`~screening.uncertainty.calibration.route_pressure`)."""
        if not self.p:
            return np.full(self.n_levels, np.nan)
        coefs = route_coefficients(route, point, self.points.__getitem__)
        return route_pressure(coefs, {n: self.p.get(n, np.full(self.n_levels, np.nan))
                                      for n in coefs})


def library_of(cards: dict, points: dict, levels, kind, cal) -> Library:
    """``cards`` (name -> card) at ``points`` (name -> composition) as a :class:`Library`
    at ``levels`` (SI, of ``kind``)."""
    u, own, rho_m, p = {}, {}, {}, {}
    for n in points:
        s = scatter_of(cards[n], cal.default())
        rho = level_densities(cards[n], levels, kind)
        u[n] = {q: s.at(q, rho) for q in QUANTITIES}
        own[n], rho_m[n] = s, rho
        p[n] = level_pressures(cards[n], levels, kind)
    return Library(dict(points), u, own, rho_m, len(levels), cal.default(), p=p)


def library(c: Campaign, levels, kind, cal) -> Library:
    """The campaign's library cards as a :class:`Library` at its ``levels``."""
    return library_of(c.cards, c.known, levels, kind, cal)


def route_of(point, lib: Library, q: int, paper: bool):
    """The planner's route to ``point`` from ``lib`` (geometry only: no card is built);
    unless the campaign uses the paper's rule, a demixing towards a pure component is
    fitted to the whole library (its inputs, :func:`~screening.campaign.routes.with_model`)."""
    r = routes.choose(point, lib.points, q)
    if r is not None and not paper:
        r = routes.with_model(r, BlendModel(), lib.points, point)
    return r


def prediction(route, point, lib: Library, cal) -> Prediction:
    """The :class:`~screening.uncertainty.Prediction` of ``route`` to ``point``."""
    n = lib.n_levels
    if route.method == "measured":
        name = route.inputs[0]
        return predict("measured", 0.0, [1.0], {}, lib.own[name], lib.rho_m[name], cal)
    coefs = route_coefficients(route, point, lib.points.__getitem__)
    input_u = {q: [lib.u[m][q] for m in coefs] for q in QUANTITIES}
    return predict(route.method, route.score, list(coefs.values()), input_u, lib.default,
                   np.full(n, np.nan), cal, pressure=lib.route_pressure(route, point))


def campaign_levels(c: Campaign) -> tuple[list[float], str]:
    """The campaign's levels in SI and their kind (``to_density`` or ``to_pressure``)."""
    st = c.spec.stages
    if st.to_density is not None:
        return [float(v) for v in st.to_density], "to_density"
    return [float(v) * 1e6 for v in st.to_pressure_mpa], "to_pressure"


def annotate(samples, c: Campaign, levels, kind, cal=None) -> None:
    """``sample.uncertainty`` (a :meth:`Prediction.to_dict`) on every routed sample."""
    cal = cal or load_calibration()
    lib = library(c, levels, kind, cal)
    for s in samples:
        if s.route is not None:
            s.uncertainty = prediction(s.route, s.point, lib, cal).to_dict()


CARD_LEVELS = (0.6, 0.7, 0.8, 0.9)     # in-die densities of a card without tablets


def card_uncertainty(card, method: str, inputs: dict, weights=None, cal=None) -> dict:
    """The uncertainty of ``card`` made by ``mix`` (``method`` mixed or diluted, with
    ``weights``) or ``demix`` (demixed) from ``inputs`` (name -> card), as the card's
    JSON-ready ``uncertainty`` attribute: a :meth:`Prediction.to_dict` at ``rho_m``, the
    inputs' tablet levels (or :data:`CARD_LEVELS`), with the distance score of the
    campaign's routes (:mod:`~screening.campaign.routes`) and the calibration's digest."""
    cal = cal or load_calibration()
    comps = sorted({k for c in [card, *inputs.values()] for k in composition_of(c)})
    points = {n: tuple(float(composition_of(c).get(k, 0.0)) for k in comps)
              for n, c in inputs.items()}
    target = tuple(float(composition_of(card).get(k, 0.0)) for k in comps)
    d = max(simplex.distance(target, p) for p in points.values())
    if method == "demixed":
        d *= routes.EXTRAPOLATION_PENALTY
    route = routes.Route(method, list(inputs), list(weights) if weights else None, d)
    rho = sorted({round(float(x), 4) for c in inputs.values()
                  for x in (scatter_of(c, cal.default()).rho_m
                            if scatter_of(c, cal.default()).rho_m is not None else ())})
    rho = rho or list(CARD_LEVELS)
    lib = library_of(inputs, points, rho, "to_density", cal)
    out = prediction(route, target, lib, cal).to_dict()
    return {"rho_m": rho, **out, "calibration_sha256": cal.sha256}


def std_name(quantity: str) -> str:
    return quantity + STD_SUFFIX


def cube_variables(samples: list[dict], summaries: dict, long_names: dict) -> dict:
    """The cube's uncertainty variables (name -> (dims, values, attrs); module docstring)
    from the manifest's ``samples``; ``summaries``: quantity -> (n, L) values of the cube,
    ``long_names``: quantity -> (units, long name); works on the whole cube or on one
    slab of its samples. The cube sets ``ancillary_variables`` on each summary that has
    one (:func:`std_name`)."""
    n = len(samples)
    out = {}
    for q in QUANTITIES:
        if q not in summaries:
            continue
        v = np.asarray(summaries[q], float)
        std = np.full(v.shape, np.nan)
        for i, s in enumerate(samples):
            u = (s.get("uncertainty") or {}).get("u", {}).get(q)
            if u is not None and len(u) == v.shape[1]:
                rel = np.array([np.nan if x is None else x for x in u], float)
                std[i] = rel * np.abs(v[i])
        units, long = long_names[q]
        out[std_name(q)] = (("sample", "level"), std, {
            "units": units,
            "long_name": f"standard uncertainty of {long}",
            "comment": "sqrt(replicate^2 + propagated^2 + model^2) of the sample's route "
                       "(docs/notes/uncertainty.md)"})
    el = np.full(n, np.nan)
    src = np.array([""] * n, dtype=object)
    for i, s in enumerate(samples):
        u = s.get("uncertainty")
        if u:
            el[i] = 100 * u["expected_l1"]
            src[i] = u["scatter_source"]
    out["expected_l1"] = ("sample", el, {
        "units": "%", "long_name": "expected L1 (Eq 30) of the sample's card against a data "
        "set of its composition"})
    out["uncertainty_source"] = ("sample", src.astype(str), {
        "units": "1", "long_name": "the composition's own scatter: replicates (a measured card) or "
        "default (the calibration's)"})
    return out
