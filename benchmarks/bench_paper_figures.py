"""The paper's validation tables on the virtual-press benchmark library, with the paper's
rule (Eq 19-29) as the baseline beside the blend model (issue 13, docs/notes/blend-model.md).

    python benchmarks/bench_paper_figures.py [--library DIR] [--mesh standard]
        [--only friction,fig1,mixing,dilution,demixing,binary,loo,fresh] [--rule tto|paper|both]
        [--fresh N] [--fresh-cache DIR] [--friction-models simple,column[,fem]]

For every formulation of the library (one data set each), with the standard FEM:

* Fig 1: the card parametrised from the formulation's own data set;
* Fig 2-3: mixing from the three parametrised pure cards (binaries, ternaries);
* Fig 4: dilution towards 33/33/33 from each 50/50 binary plus the third pure card;
* Fig 6-7: demixing of each pure component from two and from three formulations on a
  line through it (and the paper's failing case, DCPD from MCC-STA 50/50 and 33/33/33);
* beyond the paper, demixing MCC and DCPD along the MCC-DCPD binary line;
* ``loo``: leave-one-out over the 12 formulations: each one's card made by the campaign
  planner (``screening.campaign.routes``) from the 11 others, with the transfer ratio
  fitted to the measured blends among those 11 (``blend = "tto-fit"``);
* ``fresh``: compositions the library does not hold, drawn and pressed here with a seed
  derived from a fixed string that nothing else uses (:data:`FRESH_SEED_TEXT`): the
  self-parametrised card, mixing from the pure library cards, and the planner's route
  from all 12 formulations (interaction fitted to the 9 library blends).

The paper-protocol tables (Fig 2-7) use only the route's cards: no parameter is fitted to
a blend (the model's transfer ratio is Eq 6). Each card is simulated for every tablet of
the target's data set and compared with the replicates (Eq 30): mean +- sd of the
per-tablet mean L1, beside the replicate variability. A refused route prints its reason.
``friction``: the wall friction each formulation's card takes from its ejection forces
(simple Coulomb; the column's force matched to the measured one; column-refined, the
default; ``fem`` on request, about 30 s a data set) against the virtual press's truth (the
data set's ``wall_friction``), beside the paper's estimate.
A run of every table writes benchmarks/results/paper_figures.txt.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
import warnings
from pathlib import Path

import numpy as np
from closed_loop_press import cached_press

from screening.campaign.errorbars import planner, planner_model
from screening.cards.card import composition_of
from screening.data.dataset import read_dataset
from screening.errors import UserError
from screening.mixing import BlendModel, demix, dilute, mix
from screening.mixing.demix_fit import not_determined_text
from screening.mixing.interaction import interaction_table
from screening.parametrise import FrictionNotIdentified, parametrise
from screening.simulation.against_data import card_against_data as validate
from screening.virtual_press.blend import composition_name
from screening.virtual_press.library import benchmark_library_dir, replicate_l1
from screening.virtual_press.press import press_formulation

ROOT = Path(__file__).resolve().parent.parent
THIRD = 1 / 3
ALL = "friction,fig1,mixing,dilution,demixing,binary,loo,fresh"
COMPONENTS = ("MCC", "DCPD", "STA")
FRESH_SEED_TEXT = "tabletscreen issue 13: fresh compositions, pressed only by this benchmark"
FRESH_SEED = int(hashlib.sha256(FRESH_SEED_TEXT.encode()).hexdigest()[:8], 16)


def key(comp: dict) -> tuple:
    return tuple(round(comp.get(c, 0.0), 3) for c in COMPONENTS)


def point(comp: dict) -> tuple:
    return tuple(float(comp.get(c, 0.0)) for c in COMPONENTS)


def load_library(folder: Path):
    data = {}
    for p in sorted(folder.glob("*.nc")):
        ds = read_dataset(p)
        data[key(json.loads(ds.attrs["composition"]))] = (p.stem, ds)
    return data


def comp(m, d, s):
    """A composition from MCC, DCPD and STA fractions."""
    return {k: v for k, v in (("MCC", m), ("DCPD", d), ("STA", s)) if v > 0}


def fem(card, ds, mesh):
    """(mean L1 %, sd, replicate variability %, seconds, status) of a card vs a data set."""
    t0 = time.perf_counter()
    tab = validate(card, ds, mesh=mesh)
    v = tab.L1_mean.values
    ok = np.isfinite(v).all()
    return (float(np.mean(v)) if ok else float("nan"), float(np.std(v)) if ok else float("nan"),
            float(np.nanmean(tab.variability_mean)), time.perf_counter() - t0,
            ", ".join(sorted(set(tab.status.values.tolist())))[:60])


def attempt(make, ds, mesh):
    """FEM figures of the card ``make()`` builds, or the refusal."""
    t0 = time.perf_counter()
    try:
        card = make()
    except UserError as exc:
        return (float("nan"), float("nan"), float("nan"), time.perf_counter() - t0,
                "refused: " + str(exc))
    build = time.perf_counter() - t0
    m, s, v, t, st = fem(card, ds, mesh)
    nd = not_determined_text(card)
    return m, s, v, build + t, st + (f"; {nd}" if nd else "")


def table(title, rows, rules):
    """rows: (label, {rule: result}); the mean over the routes that ran, per rule."""
    head = "".join(f"{r + ' L1 %':>16}" for r in rules)
    lines = [f"\n{title}", f"{'formulation / route':<52}{head}{'repl. var.':>11}  status"]
    for label, res in rows:
        cells = ""
        for r in rules:
            m, s = res[r][0], res[r][1]
            cells += f"{m:>9.2f} +- {s:<4.2f}" if np.isfinite(m) else f"{'failed':>16}"
        v = np.nanmean([res[r][2] for r in rules]) if any(np.isfinite(res[r][2])
                                                           for r in rules) else float("nan")
        # each rule's status, so that the last rule's refusal is not cut off by the first's
        st = " | ".join(f"{r}: {res[r][4][:150]}" for r in rules if res[r][4] != "ok")
        lines.append(f"{label:<52}{cells}{v:>10.2f}%  {st or 'ok'}")
    cells = ""
    counts = []
    for r in rules:
        ok = [res[r][0] for _, res in rows if np.isfinite(res[r][0])]
        cells += f"{np.mean(ok):>9.2f} +- {np.std(ok):<4.2f}" if ok else f"{'-':>16}"
        counts.append(f"{r} {len(ok)} of {len(rows)} ran")
    lines.append(f"{'mean over the routes that ran':<52}{cells}   ({', '.join(counts)})")
    return "\n".join(lines)


def friction_table(lib, cards, models) -> str:
    """The wall friction of each card against the virtual press's truth."""
    head = f"{'formulation':<22}{'truth':>8}{'replicates':>11}" + "".join(
        f"{m:>16}" for m in models) + f"{'paper':>16}  estimator"
    lines = ["\nWall friction from the ejection force (issue 15): estimate (error against "
             "the data set's wall_friction)", head]
    errs = {m: [] for m in models + ["paper"]}
    for k, (name, ds) in lib.items():
        truth = float(ds.attrs["wall_friction"])
        reps = json.loads(ds.attrs["provenance"]).get("replicates_detail", [])
        mean_rep = np.mean([r["friction"] for r in reps]) if reps else float("nan")
        line = f"{name:<22}{truth:>8.4f}{mean_rep:>11.4f}"
        report = json.loads(cards[k].attrs["report"])
        for m in models:
            mu = (cards[k].attrs["wall_friction"] if m == "column" else
                  cards[k].attrs["wall_friction_ejection_simple"] if m == "simple" else
                  float(np.nanmean(np.array(report.get("mu_ejection_column_force_match", [None]),
                                            float))) if m == "match" else
                  parametrise(ds, where=name, ejection_model=m).attrs["wall_friction"])
            errs[m].append(100 * (mu / truth - 1))
            line += f"{mu:>9.4f} {errs[m][-1]:>+5.1f}%"
        paper = cards[k].attrs["wall_friction_paper"]
        errs["paper"].append(100 * (paper / truth - 1))
        used = cards[k].attrs["wall_friction_estimator"]
        line += f"{paper:>9.4f} {errs['paper'][-1]:>+5.1f}%  {used}"
        lines.append(line)
    lines.append(f"{'max |error|':<41}" + "".join(
        f"{np.max(np.abs(errs[m])) if errs[m] else float('nan'):>15.1f}%"
        for m in models + ["paper"]))
    return "\n".join(lines)


def models(rules):
    return {r: BlendModel.named(r) for r in rules}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--library", default=str(benchmark_library_dir()),
                    help="folder of data sets (default: the bundled benchmark library)")
    ap.add_argument("--mesh", default="standard")
    ap.add_argument("--only", default=ALL)
    ap.add_argument("--friction-models", default="simple,match,column",
                    help="ejection estimators in the friction table: simple, match (the "
                         "column's force equal to the measured one), column (the default "
                         "estimator), fem")
    ap.add_argument("--rule", default="both", choices=("both", "tto", "paper"))
    ap.add_argument("--fresh", type=int, default=6, help="number of fresh compositions")
    ap.add_argument("--fresh-cache", default=None,
                    help="folder of pressed fresh data sets: read if there, written if not")
    a = ap.parse_args()
    lib = load_library(Path(a.library))
    if not lib:
        raise SystemExit(f"no data sets in {a.library}; run `tabletscreen lab-library` first")
    only = set(a.only.split(","))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FrictionNotIdentified)
        cards = {k: parametrise(ds, where=name) for k, (name, ds) in lib.items()}
    if caught:
        print(f"{len(caught)} data sets carry no friction signal (no ejection force): their "
              "cards take wall_friction 0 without friction correction")
    rules = ["paper", "tto"] if a.rule == "both" else [a.rule]
    M = models(rules)
    where = ("the bundled benchmark library" if Path(a.library) == benchmark_library_dir()
             else a.library)
    out = [f"library: {where}; mesh {a.mesh}; rules {', '.join(rules)} "
           "(tto: tangent TTO, Eq 6, no parameter fitted unless a table says so)"]
    if "friction" in only:
        out.append(friction_table(lib, cards, a.friction_models.split(",")))
    pure = {c: cards[key({c: 1.0})] for c in COMPONENTS}
    if "fig1" in only:
        rows = [(name, {r: fem(cards[k], ds, a.mesh) for r in rules})
                for k, (name, ds) in lib.items()]
        out.append(table("Fig 1: self-parametrised cards (paper 2.93 +- 1.70 %, replicate "
                         "variability 1.85 %; the same card under both rules)", rows, rules))
    if "mixing" in only:
        rows = []
        for name, ds in lib.values():
            c = json.loads(ds.attrs["composition"])
            if len(c) < 2:
                continue
            names = sorted(c)
            res = {r: attempt(lambda r=r, c=c, names=names: mix(
                [pure[n] for n in names], [c[n] for n in names], names, model=M[r]), ds, a.mesh)
                for r in rules}
            rows.append((f"{name} mixed from pure", res))
        out.append(table("Fig 2-3: mixing from pure components (paper 4.94 +- 2.95 %; goal "
                         "<= 3.7 %)", rows, rules))
    if "dilution" in only:
        centre = key(comp(THIRD, THIRD, THIRD))
        rows = []
        for binary, third in ((comp(0.5, 0.5, 0), "STA"), (comp(0.5, 0, 0.5), "DCPD"),
                              (comp(0, 0.5, 0.5), "MCC")):
            ins = [cards[key(binary)], pure[third]]
            res = {r: attempt(lambda r=r, ins=ins: dilute(
                {"MCC": THIRD, "DCPD": THIRD, "STA": THIRD}, ins, model=M[r])[0],
                lib[centre][1], a.mesh) for r in rules}
            rows.append((f"33/33/33 from {lib[key(binary)][0]} + {third}", res))
        out.append(table("Fig 4: dilution towards the centre (paper 4.09 +- 1.02 %; goal "
                         "<= 3.1 %)", rows, rules))

    def demix_rows(specs):
        rows = []
        for target, use, label in specs:
            names = [lib[key(c)][0] for c in use]
            ins = [cards[key(c)] for c in use]
            res = {r: attempt(lambda r=r, t=target, ins=ins, names=names: demix(
                {t: 1.0}, ins, names, model=M[r]), lib[key({target: 1.0})][1], a.mesh)
                for r in rules}
            rows.append((label or f"{target} from {' + '.join(names)}", res))
        return rows

    if "demixing" in only:
        lines = {
            "MCC": [comp(THIRD, THIRD, THIRD), comp(0.5, 0.25, 0.25), comp(0, 0.5, 0.5)],
            "DCPD": [comp(THIRD, THIRD, THIRD), comp(0.25, 0.5, 0.25), comp(0.5, 0, 0.5)],
            "STA": [comp(THIRD, THIRD, THIRD), comp(0.25, 0.25, 0.5), comp(0.5, 0.5, 0)],
        }
        two = [(t, k[:2], None) for t, k in lines.items()]
        two.append(("DCPD", [comp(0.5, 0, 0.5), comp(THIRD, THIRD, THIRD)],
                    "DCPD from MCC-STA 50/50 + 33/33/33 (paper: fails)"))
        out.append(table("Fig 6: demixing from two formulations (paper 9.15 +- 3.12 %; goal: "
                         "every route runs or is refused naming the data, <= 6.9 %)",
                         demix_rows(two), rules))
        out.append(table("Fig 7: demixing from three formulations (paper 6.35 +- 3.85 %; "
                         "goal: every route runs, <= 4.8 %)",
                         demix_rows([(t, k, None) for t, k in lines.items()]), rules))
    if "binary" in only:
        m75, m50, m25 = comp(0.75, 0.25, 0), comp(0.5, 0.5, 0), comp(0.25, 0.75, 0)
        out.append(table(
            "Demixing along the MCC-DCPD line (not in the paper; the target one input spacing "
            "beyond the nearest input, about 3 in Fig 6-7)",
            demix_rows([("MCC", [m75, m50], None), ("DCPD", [m25, m50], None),
                        ("MCC", [m75, m50, m25], None), ("DCPD", [m25, m50, m75], None)]),
            rules))
    if "loo" in only:
        out.append(loo(lib, cards, rules, a.mesh))
    if "fresh" in only:
        out.append(fresh(lib, cards, pure, rules, a.mesh, a.fresh, a.fresh_cache))
    text = "\n".join(out)
    print(text)
    if set(only) == set(ALL.split(",")) and a.rule == "both":
        res = ROOT / "benchmarks" / "results"
        res.mkdir(exist_ok=True)
        (res / "paper_figures.txt").write_text(text + "\n")


def planner_card(target: dict, known_cards: dict, rule: str, inter_table=None):
    """The campaign planner's card of ``target`` from ``known_cards`` (name -> card):
    :func:`screening.campaign.errorbars.planner` with the campaign's blend model
    (``tto-fit``: the transfer ratio fitted to the measured blends among the known cards,
    ``paper``: Eq 19-29); returns (card maker or None, route description, model)."""
    blend = "paper" if rule == "paper" else "tto-fit"
    model = planner_model(known_cards, blend, inter_table)
    r, make = planner(point(target), known_cards, COMPONENTS, model=model)
    if r is None:
        return None, "no route", model
    return make, r.describe(), model


def loo(lib, cards, rules, mesh):
    """Each of the 12 formulations from the 11 others, by the planner."""
    named = {name: cards[k] for k, (name, _) in lib.items()}
    inter = interaction_table(named)
    rows, info = [], []
    for k, (name, ds) in lib.items():
        others = {n: c for n, c in named.items() if n != name}
        res = {}
        for r in rules:
            make, desc, model = planner_card(composition_of(cards[k]), others, r, inter)
            res[r] = attempt(make, ds, mesh) if make else (np.nan,) * 4 + ("no route",)
            if r != "paper":
                info.append(f"  {name}: {desc}; {model.describe()}")
        rows.append((f"{name} from the other 11", res))
    variability = 100 * np.mean([replicate_l1(ds)[1] for _, ds in lib.values()])
    return (table("Leave-one-out over the 12 formulations: the planner's route from the 11 "
                  "others, transfer ratio fitted to the blends among them (goal <= 2.5 %; "
                  f"replicate variability {variability:.2f} %)", rows, rules)
            + "\n routes (tto):\n" + "\n".join(info))


def fresh_compositions(library_keys):
    """Compositions on a 0.05 grid drawn with :data:`FRESH_SEED` (binaries and ternaries,
    none in the library, none with a component below 0.1), one after the other."""
    rng = np.random.default_rng(FRESH_SEED)
    out = []
    while True:
        k = int(rng.integers(2, 4))
        names = sorted(rng.choice(COMPONENTS, size=k, replace=False).tolist())
        w = rng.dirichlet(np.ones(k))
        w = np.round(w / 0.05) * 0.05
        if w.min() < 0.1 or abs(w.sum() - 1) > 1e-9:
            continue
        c = {nm: float(x) for nm, x in zip(names, w, strict=True)}
        if key(c) in library_keys or any(key(c) == key(o) for o in out):
            continue
        out.append(c)
        yield c


def pressed_fresh(c, cache=None):
    """The data set of fresh composition ``c`` pressed with :data:`FRESH_SEED`; with a
    ``cache`` folder, read from it if pressed before (a refusal too), else written there
    (``closed_loop_press.cached_press``: the same press, 6 tablets x 10 replicates)."""
    if cache is None:
        return press_formulation(c, seed=FRESH_SEED)
    return cached_press(c, Path(cache), seed=FRESH_SEED, log=lambda _: None)


def fresh(lib, cards, pure, rules, mesh, n, cache=None):
    """Fresh compositions pressed here (seed :data:`FRESH_SEED`; ``cache``: see
    :func:`pressed_fresh`)."""
    named = {name: cards[k] for k, (name, _) in lib.items()}
    inter = interaction_table(named)
    rows, info, skipped = [], [], []
    for c in fresh_compositions(set(lib)):
        if len(rows) >= n:
            break
        name = composition_name(c)
        t0 = time.perf_counter()
        try:
            ds = pressed_fresh(c, cache)
        except UserError as exc:     # the virtual press itself cannot press it: next one
            skipped.append(f"  {name}: not pressed ({exc})")
            continue
        press_s = time.perf_counter() - t0
        own = parametrise(ds, where=name)
        names = sorted(c)
        res = {"self": fem(own, ds, mesh)}
        for r in rules:
            res[f"{r} mixed"] = attempt(lambda r=r, c=c, names=names: mix(
                [pure[x] for x in names], [c[x] for x in names], names,
                model=BlendModel.named(r)), ds, mesh)
        for r in rules:
            make, desc, model = planner_card(c, named, r, inter)
            res[f"{r} route"] = attempt(make, ds, mesh) if make else (np.nan,) * 4 + (
                "no route",)
            info.append(f"  {name} ({r}): {desc}; {model.describe()}; pressed in "
                        f"{press_s:.0f} s")
        rows.append((name, res))
    cols = ["self"] + [f"{r} mixed" for r in rules] + [f"{r} route" for r in rules]
    text = table(f"Fresh compositions pressed here (seed {FRESH_SEED} from "
                 f"'{FRESH_SEED_TEXT}'; goals: mixed from pure <= 3.7 %, the planner's route "
                 "within 0.5 points of the self-parametrised card)", rows, cols)
    gaps = [res["tto route"][0] - res["self"][0] for _, res in rows
            if "tto route" in res and np.isfinite(res["tto route"][0])
            and np.isfinite(res["self"][0])]
    if gaps:
        text += (f"\n tto route minus self: mean {np.mean(gaps):+.2f}, worst "
                 f"{np.max(gaps):+.2f} points")
    return text + "\n routes:\n" + "\n".join(info + skipped)


if __name__ == "__main__":
    main()
