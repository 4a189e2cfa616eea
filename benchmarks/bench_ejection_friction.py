"""Wall friction from the ejection force on data the library does not hold (issue 15).

    python benchmarks/bench_ejection_friction.py [--fresh 3] [--tablets 4] [--replicates 3]
        [--mesh standard] [--only fresh,frictionless,library,windows,truth] [--check 1|2]
        [--save DIR]

* ``fresh``: compositions drawn with a seed from a fixed string that nothing else uses
  (:data:`SEED_TEXT`), pressed here on the double-ended virtual press with their ejection
  forces and the die-wall sensor through the ejection, parametrised with the default
  options: the friction each card takes (the sensor sweep, unrefined and refined by one
  FEM run, the default) against the truth (the data set's ``wall_friction``), beside the
  same data without the sensor (the residual-state basis) and the paper's estimate
  (Eq 7-8). ``--check 2``: the second check's compositions and presses (a seed from its
  own string, :data:`CHECK_SEED_TEXTS`, none of the first check's 6), declared before it
  ran; ``--save DIR`` keeps the pressed data sets.
* ``library``: the same estimates on the bundled benchmark library (10 replicates).
* ``windows``: where on the library the sweep's error sits: per formulation the sweep
  over the first 30, 50, 70, 90 (the default) and 100 % of its travel, unrefined and
  refined by the default card's FEM ratio over the same travel (one FEM run a data set).
* ``truth``: the pure formulations' refinement with their default card, with the
  virtual press's ground-truth card, and with the default card given the truth's p_b
  between its tablets: per tablet the FEM ratio ``kappa`` and the model's residual sensor
  stress and peak ejection force against the data's (one FEM run each).
* ``frictionless``: MCC pressed on the double-ended virtual press without friction and
  without ejection forces (no friction signal): the default card (estimator ``none``)
  against the card of ``wall_friction=0`` and the paper's estimate, each against the
  ground-truth card at the tablets' densities (max relative error of E, nu, d, beta, p_b,
  R); as pressed (noise, hardness scatter) and noise-free.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import time
import warnings
from pathlib import Path

import numpy as np

from screening.parametrise import FrictionNotIdentified, parametrise
from screening.virtual_press.blend import composition_name
from screening.virtual_press.ground_truth import ground_truth_table
from screening.virtual_press.library import LIBRARY_FORMULATIONS
from screening.virtual_press.press import press_formulation

SEED_TEXT = "tabletscreen issue 15: fresh compositions for the ejection friction"
# a later check's compositions and press: a seed from its own string, declared in a commit
# before it ran (docs/notes/ejection.md, "The sweep's quadrature")
CHECK_SEED_TEXTS = {1: SEED_TEXT,
                    2: SEED_TEXT + ", check 2 (after the sweep's quadrature)"}
COMPONENTS = ("MCC", "DCPD", "STA")
KEYS = ("E", "nu", "d", "beta", "pb", "R")


def check_seed(check: int = 1) -> int:
    """The seed of fresh check ``check`` (:data:`CHECK_SEED_TEXTS`): its compositions'
    draw and its presses."""
    return int(hashlib.sha256(CHECK_SEED_TEXTS[check].encode()).hexdigest()[:8], 16)


SEED = check_seed(1)  # the first check's, and the frictionless press's


@functools.cache
def library_set(stem: str):
    """The bundled library's data set ``stem`` and its default card, parametrised once
    for the ``library``, ``windows`` and ``truth`` parts."""
    from screening.data.dataset import read_dataset
    from screening.virtual_press.library import benchmark_library_dir

    ds = read_dataset(benchmark_library_dir() / f"{stem}.nc")
    return ds, parametrise(ds, where=stem)


def fresh_compositions(n, check: int = 1):
    """``n`` compositions on a 0.05 grid (binaries and ternaries, no component below 0.1,
    none of the library's), drawn with check ``check``'s seed; a later check's exclude the
    first 6 of each earlier one (the 6 the earlier checks pressed)."""
    rng = np.random.default_rng(check_seed(check))
    lib = {composition_name(c) for c in LIBRARY_FORMULATIONS}
    for k in range(1, check):
        lib |= {composition_name(c) for c in fresh_compositions(6, k)}
    out = []
    while len(out) < n:
        k = int(rng.integers(2, 4))
        names = sorted(rng.choice(COMPONENTS, size=k, replace=False).tolist())
        w = np.round(rng.dirichlet(np.ones(k)) / 0.05) * 0.05
        if w.min() < 0.1 or abs(w.sum() - 1) > 1e-9:
            continue
        c = {nm: float(x) for nm, x in zip(names, w, strict=True)}
        if composition_name(c) in lib | {composition_name(o) for o in out}:
            continue
        out.append(c)
    return out


def fresh(a) -> str:
    seed = check_seed(a.check)
    lines = [f"Fresh compositions, check {a.check} (seed {seed} from "
             f"'{CHECK_SEED_TEXTS[a.check]}'), {a.tablets} tablets x "
             f"{a.replicates} replicates, mesh {a.mesh}, double-ended, default options",
             f"{'formulation':<22}{'truth':>8}{'sweep':>16}{'default':>16}"
             f"{'residual':>16}{'paper':>16}  basis  press s   se(default)  error / se"]
    errs = {"sweep": [], "default": [], "residual": [], "paper": []}
    for c in fresh_compositions(a.fresh, a.check):
        name = composition_name(c)
        t0 = time.perf_counter()
        ds = press_formulation(c, tablets=a.tablets, replicates=a.replicates, seed=seed,
                               mesh=a.mesh)
        press_s = time.perf_counter() - t0
        if a.save:
            from screening.data.dataset import write_dataset

            Path(a.save).mkdir(parents=True, exist_ok=True)
            write_dataset(ds, Path(a.save) / f"{name}.nc")
        card, truth, mu = estimates(ds, name)
        lines.append(_row(name, truth, mu, errs)
                     + f"  {card.attrs['ejection_basis']:<5}  {press_s:6.0f}"
                     + _se_cells(card, mu, truth))
        print(lines[-1], flush=True)
    lines += [_max_error(errs), _within(errs)]
    return "\n".join(lines)


def _row(name, truth, mu, errs) -> str:
    """A table row: the truth, then each estimate with its error (appended to ``errs``)."""
    line = f"{name:<22}{truth:>8.4f}"
    for k, v in mu.items():
        errs[k].append(100 * (v / truth - 1))
        line += f"{v:>9.4f} {errs[k][-1]:>+5.1f}%"
    return line


def _within(errs) -> str:
    return f"{'within 10 %':<30}" + "".join(f"{int(np.sum(np.abs(v) < 10)):>13d}/{len(v)}"
                                            for v in errs.values())


def _se_cells(card, mu, truth) -> str:
    """The default estimate's standard error (% of it) and its error in those units."""
    se = float(card.attrs.get("wall_friction_ejection_se", np.nan))
    return f"  {100 * se / mu['default']:10.1f} %  {(mu['default'] - truth) / se:+10.1f}"


def _max_error(errs) -> str:
    return f"{'max |error|':<30}" + "".join(f"{np.max(np.abs(v)):>15.1f}%"
                                            for v in errs.values())


def estimates(ds, name, card=None):
    """The default card of ``ds`` and the truth (its ``wall_friction``), with the friction
    of each estimate: the sensor sweep unrefined (``sweep``), the default (the sweep
    refined by one FEM run of the card), the same data without the sensor through the
    ejection (``residual``: the residual-state basis, column-refined) and the paper's.
    ``card``: the default card of ``ds`` where it is already made."""
    card = parametrise(ds, where=name) if card is None else card
    without = parametrise(ds.drop_vars(["eject_sigma_r"], errors="ignore"), where=name)
    mu = {"sweep": card.attrs["wall_friction_ejection_simple"],
          "default": card.attrs["wall_friction"], "residual": without.attrs["wall_friction"],
          "paper": card.attrs["wall_friction_paper"]}
    return card, float(ds.attrs["wall_friction"]), mu


def library(a) -> str:
    """The bundled benchmark library: each formulation's default card against its
    virtual-press friction (10 replicates)."""
    from screening.virtual_press.library import benchmark_library_dir

    lines = ["The benchmark library (screening/virtual_press/benchmark), default options",
             f"{'formulation':<22}{'truth':>8}{'sweep':>16}{'default':>16}"
             f"{'residual':>16}{'paper':>16}  kappa (fem)  parametrise s   se(default)  "
             "error / se"]
    errs = {"sweep": [], "default": [], "residual": [], "paper": []}
    for p in sorted(benchmark_library_dir().glob("*.nc")):
        t0 = time.perf_counter()
        ds, card = library_set(p.stem)
        card, truth, mu = estimates(ds, p.stem, card)
        line = _row(p.stem, truth, mu, errs)
        kappa = np.array(json.loads(card.attrs["report"]).get(
            f"kappa_{card.attrs['ejection_model']}", [np.nan]), float)
        lines.append(line + f"  {np.nanmin(kappa):.2f}-{np.nanmax(kappa):.2f}"
                     f"  {time.perf_counter() - t0:13.0f}{_se_cells(card, mu, truth)}")
        print(lines[-1], flush=True)
    lines += [_max_error(errs), _within(errs)]
    return "\n".join(lines)


WINDOWS = (0.3, 0.5, 0.7, 0.9, 1.0)


def windows(a) -> str:
    """The sweep over shares of its travel (module docstring, ``windows``)."""
    from screening.parametrise.ejection import model_ejection, sweep_friction
    from screening.virtual_press.library import benchmark_library_dir

    lines = ["Sweep over a share of its travel (the default 0.9): error of the unrefined "
             "sweep / of the sweep refined by the default card's FEM ratio over the same "
             "travel, against the truth, mean over the tablets (%)",
             f"{'formulation':<22}" + "".join(f"{'w ' + format(w, 'g'):>15}" for w in WINDOWS)]
    for p in sorted(benchmark_library_dir().glob("*.nc")):
        ds, card = library_set(p.stem)
        truth, mu = float(ds.attrs["wall_friction"]), float(card.attrs["wall_friction"])
        rho_A = np.array(json.loads(card.attrs["report"])["rho_m_A"], float)
        run = model_ejection(card, ds, rho_A, mu, "fem", basis_="sweep",
                             sweep_fractions=WINDOWS)
        cells = []
        for w in WINDOWS:
            data = sweep_friction(ds, per_tablet=True, fraction=w)
            kappa = run[f"mu_sweep_{w:g}"] / mu
            cells.append(f"{100 * (np.nanmean(data) / truth - 1):+7.1f}/"
                         f"{100 * (np.nanmean(data / kappa) / truth - 1):+6.1f}")
        lines.append(f"{p.stem:<22}" + "".join(f"{c:>15}" for c in cells))
        print(lines[-1], flush=True)
    return "\n".join(lines)


def truth(a) -> str:
    """The pure formulations' refinement by three cards (module docstring, ``truth``)."""
    from screening.parametrise.ejection import model_ejection, residual_state
    from screening.virtual_press.library import ground_truth_card

    lines = ["The refinement's FEM of the pure formulations: per tablet the ratio kappa of "
             "the model's sweep estimate to its friction, the model's residual sensor stress "
             "(MPa) and peak ejection force (N), each run at the data set's friction; the data's "
             "readings above",
             f"{'formulation':<12}{'card':<26}{'kappa':<38}{'sigma_r,res MPa':<44}"
             "peak ejection force N"]
    for comp in ("MCC", "DCPD", "STA"):
        ds, card = library_set(f"{comp}100")
        rep = json.loads(card.attrs["report"])
        rho_A = np.array(rep["rho_m_A"], float)
        gt = ground_truth_card(comp)
        between = card.copy(deep=True)
        r = card["rho"].values
        inside = (r >= rep["rho"][0]) & (r <= rep["rho"][-1])
        between["pb"] = ("rho", np.maximum.accumulate(np.where(
            inside, np.interp(r, gt["rho"].values, gt["pb"].values), card["pb"].values)))
        sr, _ = residual_state(ds)
        data = (np.nanmean(sr, axis=1) / 1e6, np.nanmean(ds["F_ejection_max"].values, axis=1))
        lines.append(f"{comp + '100':<12}{'data':<26}{'':<38}"
                     f"{' '.join(f'{x:6.2f}' for x in data[0]):<44}"
                     + " ".join(f"{x:5.0f}" for x in data[1]))
        for label, c in (("default card", card), ("ground truth", gt),
                         ("default, truth p_b inside", between)):
            m = model_ejection(c, ds, rho_A, float(ds.attrs["wall_friction"]), "fem",
                               basis_="sweep")
            lines.append(f"{'':<12}{label:<26}{' '.join(f'{x:5.3f}' for x in m['kappa']):<38}"
                         f"{' '.join(f'{x / 1e6:6.2f}' for x in m['sigma_r_res']):<44}"
                         + " ".join(f"{x:5.0f}" for x in m["F"]))
            print(lines[-1], flush=True)
    return "\n".join(lines)


def card_errors(card, truth_table) -> dict:
    rho = np.array(json.loads(card.attrs["tablet_rho"]))
    truth = truth_table.at(rho)
    return {k: float(np.abs(card.sel(rho=rho)[k].values / truth[k] - 1).max()) for k in KEYS}


def frictionless(a) -> str:
    return "\n".join(_frictionless(a, quiet) for quiet in (False, True))


def _frictionless(a, quiet) -> str:
    t0 = time.perf_counter()
    extra = dict(noise=False, hardness_scatter=0.0) if quiet else {}
    ds = press_formulation({"MCC": 1.0}, tablets=6, replicates=a.replicates, seed=SEED,
                           mesh=a.mesh, friction=0.0, eject=False, **extra)
    press_s = time.perf_counter() - t0
    truth = ground_truth_table("MCC")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FrictionNotIdentified)
        default = parametrise(ds, where="MCC frictionless")
    cards = {"default": default, "wall_friction=0": parametrise(ds, wall_friction=0.0),
             "paper": parametrise(ds, friction="paper")}
    lines = [("noise-free (no noise, no hardness scatter): " if quiet else "")
             + f"Frictionless double-ended MCC, no ejection force (6 tablets x {a.replicates} "
             f"replicates, mesh {a.mesh}, pressed in {press_s:.0f} s): "
             f"{sum(issubclass(w.category, FrictionNotIdentified) for w in caught)} "
             "FrictionNotIdentified warning(s)",
             f"{'card':<18}{'estimator':<11}{'mu':>7}" + "".join(f"{k:>8}" for k in KEYS)
             + "   (max |error| against the ground truth at the tablets, %)"]
    for label, card in cards.items():
        e = card_errors(card, truth)
        lines.append(f"{label:<18}{card.attrs['wall_friction_estimator']:<11}"
                     f"{card.attrs['wall_friction']:>7.4f}"
                     + "".join(f"{100 * e[k]:>8.2f}" for k in KEYS))
    diff = max(float(np.nanmax(np.abs(default[k].values / cards["wall_friction=0"][k].values
                                      - 1))) for k in KEYS)
    lines.append(f"default against wall_friction=0: max relative difference {diff:.2e}")
    moved = {k: float(np.nanmax(np.abs(cards["paper"][k].values / default[k].values - 1)))
             for k in ("pb", "R")}
    lines.append("the paper's estimate moves the card from the default by (max over the "
                 "table): " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in moved.items()))
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--fresh", type=int, default=3)
    ap.add_argument("--tablets", type=int, default=4)
    ap.add_argument("--replicates", type=int, default=3)
    ap.add_argument("--mesh", default="standard")
    ap.add_argument("--only", default="fresh,frictionless")
    ap.add_argument("--check", type=int, default=1, choices=sorted(CHECK_SEED_TEXTS),
                    help="fresh: which check's seed (1, the first; 2, declared later)")
    ap.add_argument("--save", default=None,
                    help="fresh: write each pressed data set into this folder")
    a = ap.parse_args()
    only = set(a.only.split(","))
    out = []
    if "frictionless" in only:
        out.append(frictionless(a))
        print(out[-1], flush=True)
    if "fresh" in only:
        out.append(fresh(a))
        print(out[-1], flush=True)
    if "library" in only:
        out.append(library(a))
        print(out[-1], flush=True)
    for name, part in (("windows", windows), ("truth", truth)):
        if name in only:
            out.append(part(a))
            print(out[-1], flush=True)


if __name__ == "__main__":
    main()
