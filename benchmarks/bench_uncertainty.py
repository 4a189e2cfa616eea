"""The model-error calibration of the uncertainty of predicted cards (issue 14): the
leave-one-out records on the benchmark library and the fitted calibration.

    python benchmarks/bench_uncertainty.py [--library DIR] [--write [--force]]
        [--records FILE] [--fresh N [--check K] [--calibration FILE]]
        [--out out/closed_loop] [--calibrate-on K [--n 16] [--calibration FILE] [--write]]

Every formulation of the library (self-parametrised) is the reference of the planner's
route to it from three sub-libraries (``screening.uncertainty.loo``: the 11 others, the
pure cards only, the others more than 0.3 away), with the campaign's blend model
(``tto-fit``, the transfer ratio fitted to the known measured blends). Printed: one row
per route (method, distance score, rms relative error of each headline quantity, column
L1 of the route's card and of the self card), then the fitted calibration. ``--write``
writes it to ``screening/uncertainty/calibration.json`` (package data; every cube records
its digest) and the records to ``benchmarks/results/uncertainty_records.json``; it refuses
(exit status 1, nothing computed) when the calibration there says it was fitted on
pressed compositions (its ``convex_records``, written by ``--calibrate-on``: the shipped
one is), unless ``--force`` is given (:func:`overwrite_refusal`).

``--fresh N`` checks the shipped calibration (never refitted here) on ``N`` fresh
compositions the library does not hold, pressed by ``closed_loop_press.py`` with a seed
nothing else uses (its held-out compositions, cached in ``--out``): each one's route from
the whole library and from the three pure cards, the error of the route's card against the
fresh self-parametrised card (peak pressure to each tablet's in-die density, 0-D model)
over the predicted standard uncertainty, and the share inside 1 and 2 sigma with counts;
beside it, as a reference only, the peak pressure's shares under the distance-only model
error refitted on the stored records (``uncertainty_records.json``). ``--check K``: the
same check on the compositions of fresh check ``K`` (2-4) instead
(``closed_loop_press.check_compositions``: another seed, none of an earlier check's or
the closed loop's compositions; ``--out`` its cache). ``--calibration FILE``: check that
calibration instead of the shipped one.

``--calibrate-on K``: the calibration refitted with the convex routes' model error taken
from fresh check ``K``'s compositions instead of the library's own formulations (each
composition's route from the whole library and from the three pure cards, a record of
``screening.uncertainty.loo.route_record`` against its self-parametrised card), the
extrapolating routes' from the library's leave-one-out records as shipped
(``uncertainty_records.json``: only the library has demixing routes), the forms chosen by
the same cross-validation; written to ``--calibration FILE`` (its records beside it,
``FILE.records.json``), and with ``--write`` to ``screening/uncertainty/calibration.json``
(its records to ``benchmarks/results/uncertainty_records_checkK.json``): how the shipped
calibration is made (``--calibrate-on 3 --n 16``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path

import numpy as np
from closed_loop_press import check_seed, check_text, held_out

from screening.campaign.errorbars import library_of, planner, prediction
from screening.data.dataset import read_dataset
from screening.errors import UserError
from screening.io.netcdf import write_text_atomic
from screening.mixing.interaction import interaction_table
from screening.parametrise import parametrise
from screening.uncertainty import QUANTITIES, load_calibration, scatter_of
from screening.uncertainty.calibration import GROUPS, from_dict
from screening.uncertainty.loo import column_l1, fit, point_of, records, route_record
from screening.uncertainty.quantities import card_quantities, relative_errors
from screening.virtual_press.library import benchmark_library_dir
from solver.errors import ParameterError

ROOT = Path(__file__).resolve().parent.parent
CALIBRATION = ROOT / "screening" / "uncertainty" / "calibration.json"  # the shipped one
RESULTS = ROOT / "benchmarks" / "results"
COMPONENTS = ("MCC", "DCPD", "STA")
SHORT = {"peak_pressure": "P", "rho_out": "rho_out", "tensile_strength": "TS",
         "residual_sigma_r": "sr_res"}


def rms(v):
    v = np.array([x for x in v if x is not None], float)
    return float(np.sqrt(np.mean(v**2))) if v.size else float("nan")


def row(r) -> str:
    if r["status"] != "ok":
        return (f"{r['target']:<20} {r['subset']:<5} {r['method']:<14} {r['score']:5.2f}  "
                f"{r['status'][:90]}")
    errs = "".join(f"{100 * rms(r['errors'][q]):>9.2f}" for q in QUANTITIES)
    return (f"{r['target']:<20} {r['subset']:<5} {r['method']:<14} {r['score']:5.2f}{errs}"
            f"{100 * r['l1_route']:>9.2f}{100 * r['l1_self']:>8.2f}  {r['route'][:60]}")


def coverage(recs, cal) -> str:
    """In-sample: the share of the records' errors inside 1 and 2 of their own sigma
    (the target's replicate scatter, the inputs' propagated, the fitted model error)."""
    lines = ["", "in-sample coverage of the leave-one-out errors (|e| / sigma):",
             f"{'quantity':<18}{'group':<15}{'n':>5}{'inside 1 sigma':>18}{'inside 2 sigma':>18}"]
    for q in QUANTITIES:
        for g in ("convex", "extrapolating"):
            z = []
            for r in recs:
                if r.get("status") != "ok" or GROUPS[r["method"]] != g:
                    continue
                lp = r.get("level_pressure")
                m = np.broadcast_to(cal.sigma(q, r["method"], r["score"], None if lp is None
                                              else [np.nan if x is None else x for x in lp]),
                                    (len(r["errors"][q]),))
                for i, e in enumerate(r["errors"][q]):
                    if e is not None:
                        s2 = r["u_self"][q][i] ** 2 + r["u_prop"][q][i] ** 2 + m[i] ** 2
                        z.append(abs(e) / np.sqrt(s2))
            z = np.array(z)
            if z.size:
                i1, i2 = int((z <= 1).sum()), int((z <= 2).sum())
                lines.append(f"{q:<18}{g:<15}{z.size:>5}{i1:>9} ({100 * i1 / z.size:3.0f} %)"
                             f"{i2:>10} ({100 * i2 / z.size:3.0f} %)")
    return "\n".join(lines)


def selection_table(cal) -> str:
    """The model-error forms compared on the leave-one-out records (loo.select)."""
    sel = cal.meta.get("model_selection", {})
    lines = ["", "model-error form per quantity, by the leave-one-out records' likelihood: "
             "distance  sigma = a + b d;  level  sigma = a + b d + c p / (100 MPa), p the "
             "route's level pressure (the largest its input cards need to reach the level). "
             "nll: negative log-likelihood of the errors "
             "(both groups); AIC = 2 nll + 2 k; CV nll: each target's errors under the fit "
             "to the other targets' records (the choice: the lower), and the share of "
             "those held-out errors inside 1 and 2 sigma",
             f"{'quantity':<18}{'form':<10}{'k':>3}{'nll':>11}{'AIC':>11}{'CV nll':>11}"
             f"{'CV inside 1 sigma':>19}{'2 sigma':>12}"]
    for q, s in sel.items():
        for form, v in s.items():
            if form == "chosen":
                continue
            n, (i1, i2) = max(v["cv_n"], 1), v["cv_inside"]
            lines.append(f"{q:<18}{form:<10}{v['k']:>3}{v['nll']:>11.2f}{v['aic']:>11.2f}"
                         f"{v['cv_nll']:>11.2f}{i1:>6}/{n} ({100 * i1 / n:3.0f} %)"
                         f"{i2:>5} ({100 * i2 / n:3.0f} %)"
                         + ("  <- chosen" if form == s["chosen"] else ""))
    return "\n".join(lines)


def calibration_table(cal) -> str:
    lines = [selection_table(cal), "",
             "model error sigma_model = a + b d + c p / (100 MPa) (relative, 1; d the "
             "route's distance score, p its level pressure; p_max: the largest of the records, "
             "taken where p is unknown; c = 0: the distance form), fitted by maximum likelihood:",
             f"{'quantity':<18}{'group':<15}{'a':>9}{'b':>9}{'c':>9}{'p_max MPa':>11}{'n':>6}"]
    for q in QUANTITIES:
        for g, p in cal.model_error[q].items():
            pm = p.get("p_max")
            lines.append(f"{q:<18}{g:<15}{p['a']:>9.4f}{p['b']:>9.4f}{p.get('c', 0.0):>9.4f}"
                         f"{(f'{pm / 1e6:.0f}' if pm else '-'):>11}{p['n']:>6}"
                         + (f"  (from {p['from']})" if "from" in p else ""))
    lines.append("default scatter of a card without data (median of the library's): "
                 + ", ".join(f"{q} {100 * v:.2f} %" for q, v in cal.default_scatter.items())
                 + f"; replicate L1 {100 * cal.default_replicate_l1:.2f} %")
    lines.append(f"expected L1 = sqrt((lambda L1_rep)^2 + (kappa u_P)^2): lambda "
                 f"{cal.l1_lambda:.3f}, kappa {cal.l1_kappa:.3f}")
    return "\n".join(lines)


def check_routes(cards, table, n, out, check, log=print):
    """Per composition of fresh check ``check`` (its first ``n`` pressable ones, cached in
    ``out``) and per route set (``library``: the whole library, ``pure``: its three pure
    cards): ``(name, ds, own, sub, known, route, make)``, ``own`` the composition's
    self-parametrised card, ``route, make`` the planner's (``route`` None: no route)."""
    pure = {k: c for k, c in cards.items() if k in ("MCC100", "DCPD100", "STA100")}
    for comp, ds in held_out(out, n, log=log, check=check):
        name = ds.attrs.get("name") or "-".join(f"{k}{round(100 * v)}" for k, v in comp.items())
        own = parametrise(ds, where=name)
        for sub, known in (("library", cards), ("pure", pure)):
            route, make = planner(point_of(own, COMPONENTS), known, COMPONENTS, "tto-fit", table)
            yield name, ds, own, sub, known, route, make


def fresh(cards, table, n, out, reference=None, log=print, check=1, cal=None) -> str:
    """The calibration check on fresh compositions (module docstring); ``reference``: a
    second calibration whose shares are printed beside (nothing is fitted to them);
    ``check``: the fresh check whose compositions are used (1: the held-out ones);
    ``cal``: the calibration checked (default: the shipped one)."""
    own_cal = cal is not None
    cal = cal or load_calibration()
    zref = {"library": [], "pure": []}
    rows, z = [], {"library": {q: [] for q in QUANTITIES}, "pure": {q: [] for q in QUANTITIES}}
    l1 = {"library": [], "pure": []}
    for name, ds, own, sub, known, route, make in check_routes(cards, table, n, out, check, log):
        levels = scatter_of(own, cal.default()).rho_m
        ref = card_quantities(own, levels)
        point = point_of(own, COMPONENTS)
        if route is None:
            rows.append(f"{name:<20} {sub:<8} no route")
            continue
        lib = library_of(known, {k: point_of(c, COMPONENTS) for k, c in known.items()},
                         levels, "to_density", cal)
        pred = prediction(route, point, lib, cal)
        try:
            card = make()
        except (UserError, ParameterError) as exc:     # a refused route: listed
            rows.append(f"{name:<20} {sub:<8} {route.method:<14} refused: {exc}"[:160])
            continue
        e = relative_errors(card_quantities(card, levels), ref)
        if reference is not None:
            pr = prediction(route, point, lib, reference).u["peak_pressure"]
            zref[sub] += [abs(a) / b for a, b in zip(e["peak_pressure"], pr, strict=True)
                          if np.isfinite(a) and np.isfinite(b) and b > 0]
        for q in QUANTITIES:
            z[sub][q] += [abs(a) / b for a, b in zip(e[q], pred.u[q], strict=True)
                          if np.isfinite(a) and np.isfinite(b) and b > 0]
        actual = column_l1(card, ds)
        l1[sub].append((actual, pred.expected_l1))
        ep, up = 100 * e["peak_pressure"], 100 * pred.u["peak_pressure"]
        cells = " ".join(f"{a:+6.2f}/{b:4.2f}" for a, b in zip(ep, up, strict=True))
        rows.append(f"{name:<20} {sub:<8} {route.method:<14} {route.score:5.2f}  {cells}"
                    f"  {100 * actual:6.2f} {100 * pred.expected_l1:6.2f}")
    seed, text = check_seed(check), check_text(check)
    lines = ["", f"Calibration on fresh compositions (seed {seed} from '{text}', "
             f"closed_loop_press.py; {'the calibration' if own_cal else 'the shipped calibration'} "
             f"{cal.sha256[:12]}, not refitted): per tablet level, the error of "
             "the route's peak pressure against the fresh self-parametrised card / the "
             "predicted standard uncertainty (%); column L1 of the route's card and the "
             "expected L1 (%)",
             f"{'composition':<20} {'library':<8} {'route':<14} {'d':>5}  "
             f"{'e/u per level (%)':<60}  {'L1':>6} {'exp.':>6}", *rows, "",
             f"{'quantity':<18} {'library':<8} {'n':>4} {'inside 1 sigma':>16} "
             f"{'inside 2 sigma':>16}"]
    for q in QUANTITIES:
        for sub in ("library", "pure", "both"):
            v = np.array(z["library"][q] + z["pure"][q] if sub == "both" else z[sub][q])
            if not v.size:
                continue
            i1, i2 = int((v <= 1).sum()), int((v <= 2).sum())
            lines.append(f"{q:<18} {sub:<8} {v.size:>4} {i1:>5} ({100 * i1 / v.size:4.0f} %)"
                         f"  {i2:>5} ({100 * i2 / v.size:4.0f} %)")
    if reference is not None:
        lines += ["", "reference, not the shipped calibration: the distance-only model error "
                  "(sigma = a + b d) refitted on the same leave-one-out records; peak pressure:"]
        for sub in ("library", "pure", "both"):
            v = np.array(zref["library"] + zref["pure"] if sub == "both" else zref[sub])
            if v.size:
                i1, i2 = int((v <= 1).sum()), int((v <= 2).sum())
                lines.append(f"{'peak_pressure':<18} {sub:<8} {v.size:>4} {i1:>5} "
                             f"({100 * i1 / v.size:4.0f} %)  {i2:>5} ({100 * i2 / v.size:4.0f} %)")
    for sub in ("library", "pure"):
        if l1[sub]:
            a, b = np.array(l1[sub]).T
            lines.append(f"mean column L1 from the {sub}: actual {100 * np.nanmean(a):.2f} %, "
                         f"expected {100 * np.mean(b):.2f} % ({len(a)} compositions)")
    lines.append("goal (issue 14): peak pressure 60-80 % inside 1 sigma, >= 90 % inside 2")
    return "\n".join(lines)


def check_records(cards, table, n, out, check, prov, log=print) -> list[dict]:
    """The records of fresh check ``check``'s first ``n`` compositions (``--calibrate-on``):
    each one's route from the whole library and from the three pure cards
    (:func:`check_routes`)."""
    recs, self_l1 = [], {}
    for name, ds, own, sub, known, route, make in check_routes(cards, table, n, out, check, log):
        if route is None or route.method == "measured":
            continue
        if name not in self_l1:
            self_l1[name] = column_l1(own, ds)
        rec = route_record(route, make, own, ds, known, COMPONENTS, prov)
        rec.update(target=name, subset=sub, l1_self=self_l1[name])
        recs.append(rec)
        log(row(rec))
    return recs


def overwrite_refusal(path: Path = CALIBRATION) -> str:
    """Why the library-only calibration of ``--write`` must not replace the calibration
    at ``path``: it says it was fitted on pressed compositions (``convex_records``, which
    only ``--calibrate-on`` writes); "" when it does not, or there is none."""
    if not path.is_file():
        return ""
    meta = json.loads(path.read_text())
    if not meta.get("convex_records"):
        return ""
    return (f"--write: {path} was fitted on pressed compositions ({meta['convex_records']}; "
            f"made by {meta.get('made_by', '?')!r}); the library-only fit would replace it. "
            "Give --force to replace it anyway, or remake it with its own command "
            "(--calibrate-on K ... --write)")


def write_calibration(cal, path: Path, recs: list[dict], records_path: Path) -> None:
    """The calibration ``cal`` to ``path`` and the records it was fitted on to
    ``records_path``, each through a temporary file renamed over it."""
    records_path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(json.dumps(recs, indent=0) + "\n", records_path)
    write_text_atomic(json.dumps(cal.to_dict(), indent=1, sort_keys=True) + "\n", path)
    print(f"-> {path}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--library", default=str(benchmark_library_dir()))
    ap.add_argument("--write", action="store_true",
                    help="write the calibration to the package (and the records)")
    ap.add_argument("--force", action="store_true",
                    help="with --write: replace a calibration fitted on pressed compositions")
    ap.add_argument("--records", default=None, help="refit from stored records")
    ap.add_argument("--fresh", type=int, default=0,
                    help="check the shipped calibration on N fresh compositions instead")
    ap.add_argument("--check", type=int, default=1, choices=(1, 2, 3, 4),
                    help="with --fresh: the compositions of this fresh check")
    ap.add_argument("--out", default="out/closed_loop", help="cache of pressed data sets")
    ap.add_argument("--calibration", default=None,
                    help="with --fresh: the calibration checked; with --calibrate-on: where "
                         "it is written")
    ap.add_argument("--calibrate-on", type=int, default=0, choices=(0, 2, 3, 4))
    ap.add_argument("--n", type=int, default=16, help="with --calibrate-on: compositions")
    a = ap.parse_args()
    if a.write and not (a.fresh or a.calibrate_on or a.force):
        why = overwrite_refusal(CALIBRATION)
        if why:
            raise SystemExit(why)
    t0 = time.perf_counter()
    data = {p.stem: read_dataset(p) for p in sorted(Path(a.library).glob("*.nc"))}
    cards = {n: parametrise(ds, where=n) for n, ds in data.items()}
    prov = load_calibration()       # only the default scatter of cards without data
    if a.fresh:
        ref = None
        stored = RESULTS / "uncertainty_records.json"
        if stored.is_file():        # the distance-only form on the shipped records
            ref = fit(json.loads(stored.read_text()),
                      [scatter_of(c, prov.default()) for c in cards.values()],
                      forms=("distance",))
        chosen = None
        if a.calibration:
            raw = Path(a.calibration).read_bytes()
            chosen = from_dict(json.loads(raw), hashlib.sha256(raw).hexdigest())
            print(f"calibration {a.calibration} ({chosen.sha256[:12]})")
        print(fresh(cards, interaction_table(cards), a.fresh, Path(a.out), ref,
                    check=a.check, cal=chosen))
        return
    if a.calibrate_on:
        stored = json.loads((RESULTS / "uncertainty_records.json").read_text())
        fresh_recs = check_records(cards, interaction_table(cards), a.n, Path(a.out),
                                   a.calibrate_on, prov)
        recs = fresh_recs + [r for r in stored if r.get("status") == "ok"
                             and GROUPS[r["method"]] == "extrapolating"]
        cal = fit(recs, [scatter_of(c, prov.default()) for c in cards.values()],
                  meta={"made_by": f"python benchmarks/bench_uncertainty.py --calibrate-on "
                                   f"{a.calibrate_on} --n {a.n}",
                        "convex_records": f"fresh check {a.calibrate_on} "
                                          f"(seed {check_seed(a.calibrate_on)}), {a.n} "
                                          "compositions from the library and the pure cards",
                        "extrapolating_records": "the library's leave-one-out",
                        "records": len(recs),
                        "levels": "the in-die densities of each target's tablets; 0-D model"})
        print(calibration_table(cal))
        print(coverage(recs, cal))
        if a.calibration:
            write_calibration(cal, Path(a.calibration), fresh_recs,
                              Path(a.calibration).with_suffix(".records.json"))
        if a.write:
            write_calibration(cal, CALIBRATION, fresh_recs,
                              RESULTS / f"uncertainty_records_check{a.calibrate_on}.json")
        return
    if a.records:
        recs = json.loads(Path(a.records).read_text())
    else:
        table = interaction_table(cards)

        def plan(point, known):
            return planner(point, known, COMPONENTS, "tto-fit", table)

        recs = records(cards, data, plan, COMPONENTS, prov,
                       log=lambda r: print(row(r), flush=True))
    head = "".join(f"{'rms ' + SHORT[q] + ' %':>9}" for q in QUANTITIES)
    print(f"\n{'target':<20} {'set':<5} {'method':<14} {'d':>5}{head}{'L1 rt %':>9}"
          f"{'self %':>8}  route")
    for r in recs:
        print(row(r))
    where = ("the bundled benchmark library" if Path(a.library) == benchmark_library_dir()
             else a.library)
    cal = fit(recs, [scatter_of(c, prov.default()) for c in cards.values()],
              meta={"made_by": "python benchmarks/bench_uncertainty.py --write",
                    "library": where, "records": len(recs),
                    "levels": "the in-die densities of each target's tablets; 0-D model"})
    print(calibration_table(cal))
    print(coverage(recs, cal))
    print(f"\n{len(recs)} records, {sum(r['status'] == 'ok' for r in recs)} ran; "
          f"{time.perf_counter() - t0:.0f} s")
    if a.write:
        write_calibration(cal, CALIBRATION, recs, RESULTS / "uncertainty_records.json")


if __name__ == "__main__":
    main()
