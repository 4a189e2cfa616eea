"""The ejection's stall rule (``solver.fem.eject.STALL_ATTEMPTS``) and its growth rule
(``EASY_ITERATIONS``) against the code before them, in one run.

    python benchmarks/bench_eject_stall.py [--only must-show|ternary] [--repeats 1]
                                           [--variants base,stall,easy5]

``must-show``: the ejections of ``tests/solver/test_eject.py`` and
``test_eject_numerics.py`` (MCC PH-102 and the DCPD-like brittle card of the tests);
``ternary``: the example campaign ``ternary-ejection`` (bundled cards, 10 compositions,
rho_m 0.7 and 0.8, standard FEM) task by task as the campaign's worker runs them
(``simulate`` with the task's levels, one loading). Variants: ``base`` the code before
(no stall rule, growth after <= 4 iterations), ``stall`` the stall rule, ``easy5`` the
stall rule and growth after <= 5 iterations; interleaved case by case in this process
after a warm-up. Per case and variant: wall time, the ejection's increments and Newton
iterations, and against ``base``: whether the status is the same (``same``; ``stop``: both
stopped at the same travel to 0.1 um and differ only in the reason), the travel reached
(largest difference, um), the peak ejection force (relative), and the free tablet's fields
q, sigma_rr, rho (largest difference over the field grid relative to the largest value;
only where both finished).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import solver.fem.eject as eject_module
from screening.cards.mcc_ph102 import mcc_ph102_table
from solver.fem import compact_fem
from solver.material.dpc import DPCTable

MCC = mcc_ph102_table()
DCPD_LIKE = DPCTable(rho=[0.45, 0.6, 0.75, 0.9, 0.99], E=[2e9, 6e9, 14e9, 25e9, 35e9],
                     nu=[0.15, 0.18, 0.22, 0.25, 0.27], d=[0.2e6, 1e6, 3e6, 8e6, 15e6],
                     beta=[50, 55, 60, 62, 63], R=[0.5, 0.6, 0.7, 0.8, 0.9],
                     pb=[5e6, 60e6, 250e6, 900e6, 3e9], alpha=0.03)


def _fem(mesh="standard", friction=0.2, tables=MCC, fill=0.3, **kw):
    if "to_density" not in kw:
        kw.setdefault("to_pressure", 150e6)
    kw.setdefault("double_ended", False)
    return lambda: [compact_fem(tables, fill, friction=friction, mesh=mesh, eject=True,
                                max_wall_time=600.0, **kw)]


MUST_SHOW = {
    "frictionless, coarse": _fem("coarse", friction=0.0),
    "frictionless, standard": _fem(friction=0.0),
    "Janssen, eject mu 0.1": _fem(friction=0.0, eject_friction=0.1),
    "Janssen, eject mu 0.2": _fem(friction=0.0, eject_friction=0.2),
    "mu 0.2, standard (balance, free tablet)": _fem(),
    "double-ended, standard (numerics reference)": _fem(double_ended=True),
    "mu 0.5, coarse": _fem("coarse", friction=0.5),
    "MCC to 0.95, coarse, double": _fem("coarse", friction=0.16, to_density=0.95,
                                        double_ended=True),
    "brittle DCPD-like, coarse": _fem("coarse", tables=DCPD_LIKE, fill=0.45,
                                      to_pressure=200e6, double_ended=True),
    "brittle DCPD-like, standard": _fem(tables=DCPD_LIKE, fill=0.45, to_pressure=200e6,
                                        double_ended=True),
    **{f"convergence {n}x{n}": _fem((n, n), friction=0.0, eject_friction=0.2)
       for n in (2, 4, 8, 16)},
}


def ternary_cases():
    """The example campaign's tasks as its worker runs them (screening.campaign.task)."""
    from screening.campaign.load import examples, load_campaign
    from screening.campaign.plan import plan
    from screening.campaign.routes import build_card
    from screening.cards.card import card_table
    from screening.io.press_file import PressSpec
    from solver.die.press import Scene
    from solver.simulate import simulate

    c = load_campaign(examples()["ternary-ejection"])
    cases = {}
    for s in plan(c, workers=1).samples:
        t = s.task
        card = build_card(t.route, c.cards, t.components, t.point)
        table, rho0 = card_table(card), float(card.attrs["fill_density"])
        press = PressSpec(**t.press).to_press(float(card.attrs["true_density"]), rho0)
        mu = float(card.attrs["wall_friction"])

        def run(table=table, rho0=rho0, press=press, t=t, mu=mu):
            return simulate(table, rho0, press, Scene(), model=t.model, mesh=t.mesh,
                            unload=True, eject=True, max_wall_time=600.0, wall_friction=mu,
                            to_density=np.asarray(t.levels, float))
        cases[s.label] = run
    return cases


def _fields(r):
    if r.attrs["status"] != "ok":
        return None
    f = r.sel(field_stage="eject")
    return {k: f[k].values for k in ("q", "sigma_rr", "rho")}


def _travel(r):
    return float(np.nanmax(r.eject_travel.values))


def _compare(off, on):
    """Differences of the ``on`` results against the ``off`` results, over the levels."""
    peak, travel, fields, same = 0.0, 0.0, {"q": 0.0, "sigma_rr": 0.0, "rho": 0.0}, "same"
    for a, b in zip(off, on, strict=True):
        dt = abs(_travel(a) - _travel(b))
        travel = max(travel, dt)
        if a.attrs["status"] != b.attrs["status"]:
            stop = a.attrs["status"].startswith("ejection stopped") and \
                b.attrs["status"].startswith("ejection stopped") and dt < 1e-7
            same = "stop" if stop and same != "NO" else "NO"
        pa, pb = float(np.nanmax(a.eject_force.values)), float(np.nanmax(b.eject_force.values))
        peak = max(peak, abs(pb - pa) / max(abs(pa), 1e-30))
        fa, fb = _fields(a), _fields(b)
        if fa is not None and fb is not None:
            for k in fields:
                fields[k] = max(fields[k], float(np.abs(fb[k] - fa[k]).max()
                                                 / np.abs(fa[k]).max()))
        elif (fa is None) != (fb is None):
            fields = {k: np.nan for k in fields}
    return same, travel, peak, fields


def _counts(results):
    return (sum(int(r.attrs.get("eject_increments", 0)) for r in results),
            sum(int(r.attrs.get("eject_newton_iterations", 0)) for r in results))


VARIANTS = {"base": dict(STALL_ATTEMPTS=0, EASY_ITERATIONS=4),
            "stall": dict(STALL_ATTEMPTS=100, EASY_ITERATIONS=4),
            "easy5": dict(STALL_ATTEMPTS=100, EASY_ITERATIONS=5)}


def _timed(run, variant):
    for k, v in VARIANTS[variant].items():
        setattr(eject_module, k, v)
    t0 = time.perf_counter()
    res = run()
    return time.perf_counter() - t0, res if isinstance(res, list) else [res]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", choices=["must-show", "ternary"], default=None)
    ap.add_argument("--repeats", type=int, default=1, help="runs of each variant (best of)")
    ap.add_argument("--variants", default="base,stall,easy5")
    a = ap.parse_args()
    variants = a.variants.split(",")
    saved = {k: getattr(eject_module, k) for k in VARIANTS["base"]}
    cases = {}
    if a.only in (None, "must-show"):
        cases.update(MUST_SHOW)
    if a.only in (None, "ternary"):
        cases.update(ternary_cases())
    _timed(MUST_SHOW["frictionless, coarse"], variants[0])  # warm-up (numba caches)
    with open("/proc/loadavg") as fh:
        print(f"load average at start: {fh.read().split()[:3]}")
    print(f"{'case':<44}{'variant':<8}{'wall s':>8}{'incr':>7}{'Newton':>8}  same  "
          f"{'travel um':>9}{'peak F':>10}{'q':>8}{'s_rr':>8}{'rho':>8}  status")
    tot = dict.fromkeys(variants, 0.0)
    for name, run in cases.items():
        best, res = {}, {}
        for _ in range(a.repeats):
            for v in variants:
                t, r = _timed(run, v)
                best[v] = min(best.get(v, np.inf), t)
                res[v] = r
        for v in variants:
            tot[v] += best[v]
            same, travel, peak, f = _compare(res[variants[0]], res[v])
            i, n = _counts(res[v])
            status = "; ".join(r.attrs["status"][:60] for r in res[v])
            print(f"{name if v == variants[0] else '':<44}{v:<8}{best[v]:>8.2f}{i:>7}{n:>8}  "
                  f"{same:<5}{1e6 * travel:>9.3f}{100 * peak:>9.4f}%{100 * f['q']:>7.3f}%"
                  f"{100 * f['sigma_rr']:>7.3f}%{100 * f['rho']:>7.3f}%  {status}", flush=True)
    for k, v in saved.items():
        setattr(eject_module, k, v)
    with open("/proc/loadavg") as fh:
        print("total: " + ", ".join(f"{v} {tot[v]:.1f} s" for v in variants)
              + f"; load average at the end: {fh.read().split()[:3]}")


if __name__ == "__main__":
    main()
