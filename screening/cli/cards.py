"""Commands that make cards: parametrise, validate, mix, demix."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import click

from screening.cli.errors import refuse_overwrite
from screening.cli.errors import user_errors as _errors
from screening.cli.options import FRICTION, Number
from screening.errors import UserError

MIX_HELP = "CARD=W pairs: card files and their weight fractions."
ALPHA = Number("the cap eccentricity alpha", 0, 1, hi_open=True, symbol="alpha")


def _sha(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


@click.command()
@click.argument("dataset", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False))
@click.option("--alpha", type=ALPHA, default=0.03, show_default=True,
              help="Cap transition parameter alpha, 0 <= alpha < 1.")
@click.option("--friction-estimator",
              type=click.Choice(["auto", "ejection", "janssen", "paper"]), default="auto",
              show_default=True,
              help="auto: the ejection force where the data have it, else Eq 7 with K "
                   "measured at the sensor (single-ended data), else none (friction 0, a "
                   "warning); ejection and janssen name one; paper: K from beta (biased "
                   "high).")
@click.option("--ejection-model", type=click.Choice(["auto", "column", "simple", "fem"]),
              default="auto", show_default=True,
              help="How the friction from the ejection force is refined: auto is one FEM "
                   "run of the card where the data carry the die-wall sensor during "
                   "ejection (eject_sigma_r) and the column model's ejection otherwise; "
                   "simple is plain Coulomb.")
@click.option("--wall-friction", type=FRICTION, default=None,
              help="Use this die-wall friction coefficient (e.g. measured single-ended) "
                   "instead of estimating it.")
@click.option("--friction-correction/--no-friction-correction", default=True,
              show_default=True,
              help="Take the tablet's height-averaged stresses at A (Janssen) instead of "
                   "the mean punch stress.")
@click.option("--cap-points", type=click.Choice(["loading", "tablets"]), default="loading",
              show_default=True,
              help="pb also from the loading curves between and below the tablets, or "
                   "only at the tablets (the paper).")
@_errors
def parametrise(dataset, output, alpha, friction_estimator, ejection_model, wall_friction,
                friction_correction, cap_points):
    """Turn a compaction data set into a formulation card (Eq 1-8, 13-18)."""
    refuse_overwrite(output, [dataset])
    import warnings

    from screening.cards.card import write_card
    from screening.data.dataset import read_dataset
    from screening.parametrise import FrictionNotIdentified
    from screening.parametrise import parametrise as run

    ds = read_dataset(dataset)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FrictionNotIdentified)
        card = run(ds, alpha=alpha, where=str(dataset), friction=friction_estimator,
                   wall_friction=wall_friction, friction_correction=friction_correction,
                   cap_points=cap_points, ejection_model=ejection_model)
    for w in caught:  # one line each on stderr, the others as Python gives them
        if issubclass(w.category, FrictionNotIdentified):
            click.echo(f"tabletscreen: warning: {w.message}", err=True)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    write_card(card, output, provenance={"dataset": str(dataset), "sha256": _sha(dataset),
                                         "alpha": alpha, "friction": friction_estimator,
                                         "ejection_model": ejection_model,
                                         "wall_friction": wall_friction,
                                         "friction_correction": friction_correction,
                                         "cap_points": cap_points})
    click.echo(f"{output}: {card.sizes['rho']} densities {float(card.rho[0]):.3f}.."
               f"{float(card.rho[-1]):.3f}, wall friction {card.attrs['wall_friction']:.3f} "
               f"({card.attrs['wall_friction_estimator']})")


@click.command()
@click.argument("card", type=click.Path(dir_okay=False))
@click.argument("dataset", type=click.Path(dir_okay=False))
@click.option("--model", type=click.Choice(["point", "column", "fem"]), default="fem",
              show_default=True)
@click.option("--mesh", default="standard", show_default=True)
@click.option("-o", "--output", type=click.Path(dir_okay=False), default=None)
@_errors
def validate(card, dataset, model, mesh, output):
    """Simulate CARD for each tablet of DATASET; print L1 against replicate variability."""
    if output:
        refuse_overwrite(output, [card, dataset])
    from screening.cards.card import read_card
    from screening.data.dataset import read_dataset
    from screening.io.netcdf import stamp, write_atomic
    from screening.simulation.against_data import card_against_data, format_table

    tab = card_against_data(read_card(card), read_dataset(dataset), model=model, mesh=mesh)
    click.echo(format_table(tab))
    if output:
        write_atomic(stamp(tab, "tabletscreen validation", {"card": card, "dataset": dataset}),
                     output)


def _parse_pairs(pairs):
    """(card names, weights) of ``CARD=W`` arguments, checked before any card is read:
    each weight a fraction in [0, 1], their sum 1."""
    weights, names = [], []
    for p in pairs:
        path, eq, w = p.rpartition("=")
        if not eq or not path:
            raise UserError(f"{p!r}: expected CARD=WEIGHT")
        try:
            weights.append(float(w))
        except ValueError:
            raise UserError(f"{p!r}: weight {w!r} is not a number") from None
        if not 0 <= weights[-1] <= 1:   # also nan and inf
            raise UserError(f"{p}: weight {w} is not a weight fraction in [0, 1]")
        names.append(path)
    total = sum(weights)
    if abs(total - 1) > 1e-6:
        given = ", ".join(f"{n} = {w:g}" for n, w in zip(names, weights, strict=True))
        raise UserError(f"mix: weights {given} sum to {total:g}, not 1")
    return names, weights


def _errorbar(u: dict) -> str:
    """The card's error bar in one phrase (docs/notes/uncertainty.md)."""
    p = [x for x in u["u"]["peak_pressure"] if x is not None]
    return (f"expected L1 {100 * u['expected_l1']:.2f} %, pressure +- "
            f"{100 * sum(p) / max(len(p), 1):.1f} % (1 sigma)")


RULE = click.option("--rule", type=click.Choice(["tto", "paper"]), default="tto",
                    show_default=True, help="Blend model: tangent TTO (components need not "
                    "carry the same stress) or the paper's Eq 19-29.")


@click.command()
@click.argument("pairs", nargs=-1, required=True)
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False))
@RULE
@_errors
def mix(pairs, output, rule):
    """Mix cards: tabletscreen mix A.nc=0.5 B.nc=0.5 -o AB.nc."""
    names, weights = _parse_pairs(pairs)
    refuse_overwrite(output, names)
    from screening.campaign.errorbars import card_uncertainty
    from screening.cards.card import read_card, write_card
    from screening.mixing import BlendModel
    from screening.mixing import mix as run

    inputs = {n: read_card(n) for n in names}
    card = run(list(inputs.values()), weights, names, model=BlendModel.named(rule))
    pure = all(max(json.loads(c.attrs["composition"]).values()) > 1 - 1e-9
               for c in inputs.values())
    u = card_uncertainty(card, "mixed" if pure else "diluted", inputs, weights)
    card.attrs["uncertainty"] = json.dumps(u)
    write_card(card, output, provenance={"inputs": [{"card": n, "weight": w, "sha256": _sha(n)}
                                                    for n, w in zip(names, weights,
                                                                    strict=True)]})
    click.echo(f"{output}: {card.attrs['composition']} (mixed; {_errorbar(u)})")


@click.command()
@click.option("--towards", required=True, help="Target composition, e.g. MCC=1.")
@click.argument("cards", nargs=-1, required=True)
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False))
@RULE
@_errors
def demix(towards, cards, output, rule):
    """Demix known formulations towards a composition (tto: the card fitted to every
    input containing it; paper: Eq 24-29 along their line)."""
    refuse_overwrite(output, cards)
    from screening.campaign.errorbars import card_uncertainty
    from screening.cards.card import read_card, write_card
    from screening.io.composition import parse_composition
    from screening.mixing import BlendModel
    from screening.mixing import demix as run
    from screening.mixing.demix_fit import not_determined_text

    target = parse_composition(towards, "--towards")
    inputs = {c: read_card(c) for c in cards}
    card = run(target, list(inputs.values()), list(cards), model=BlendModel.named(rule))
    u = card_uncertainty(card, "demixed", inputs)
    card.attrs["uncertainty"] = json.dumps(u)
    write_card(card, output, provenance={"towards": target, "inputs": [
        {"card": c, "sha256": _sha(c)} for c in cards]})
    nd = not_determined_text(card)
    click.echo(f"{output}: {json.dumps(target)} (demixed from {len(cards)} cards, rule {rule}"
               + (f", {100 * card.attrs['extrapolated_fraction']:.0f} % of the stress range "
                  "extrapolated" if rule == "paper" else "")
               + (f"; not determined by the fit: {nd}" if nd else "")
               + f"; {_errorbar(u)})")
