"""Wall time of one load + unload simulation per fidelity level, and for the FEM the
split between stress update + assembly and linear solve (one core, after warm-up).

    python benchmarks/bench_simulation.py [--friction MU] [--single-ended] [--eject-only]
    python benchmarks/bench_simulation.py --eject-fidelity [--levels column,coarse,...]

Also prints the trade table (L1 of the curve and error of the q field after unloading,
against the fine FEM) and the mesh-convergence sequence of the curve L1, and the cost of
the ejection stage: load + unload against load + unload + eject per FEM mesh, with the
peak ejection force (``--eject-only`` prints that table alone). ``--eject-fidelity``
prints the trade table with the ejection (``tabletscreen fidelity --eject``: every level
that can ejects; the ejection read-out's errors against the finest FEM) alone.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from screening.cards.mcc_ph102 import mcc_ph102_table
from screening.data.l1 import l1_curves
from screening.simulation.fidelity import (
    LEVELS,
    fidelity_table,
    format_eject_table,
    format_table,
    parse_levels,
)
from solver.die.press import Press
from solver.fem import compact_fem


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--friction", type=float, default=0.2)
    ap.add_argument("--single-ended", action="store_true")
    ap.add_argument("--pressure", type=float, default=150.0, help="MPa")
    ap.add_argument("--eject-only", action="store_true")
    ap.add_argument("--eject-meshes", default="coarse,standard,fine,finest")
    ap.add_argument("--eject-fidelity", action="store_true")
    ap.add_argument("--levels", default=None, help="with --eject-fidelity, as fidelity's")
    a = ap.parse_args()
    table = mcc_ph102_table()
    press = Press(friction=a.friction, double_ended=not a.single_ended)
    print(f"MCC PH-102, {a.pressure:g} MPa, friction {a.friction}, "
          f"{'single' if a.single_ended else 'double'}-ended\n")
    if a.eject_fidelity:
        with open("/proc/loadavg") as fh:
            print(f"load average: {fh.read().split()[:3]}")
        levels = LEVELS if a.levels is None else parse_levels(a.levels)
        ds = fidelity_table(table, 0.3, press, to_pressure=a.pressure * 1e6, levels=levels,
                            eject=True)
        print(format_table(ds))
        print(format_eject_table(ds))
        return
    if not a.eject_only:
        curves(table, press, a)
    eject_cost(table, a)


def _timed(fn, repeat=3):
    fn()  # warm-up (numba caches, first-call overheads)
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        r = fn()
        best = min(best, time.perf_counter() - t0)
    return best, r


def eject_cost(table, a):
    """Wall time (best of 3) of load + unload and of load + unload + eject per mesh."""
    print(f"\n{'FEM mesh':<10}{'load+unload':>12}{'+eject':>9}{'ratio':>7}{'eject inc.':>11}"
          f"{'eject Newton':>13}{'peak F (N)':>12}{'status':>8}")
    for mesh in a.eject_meshes.split(","):
        kw = dict(to_pressure=a.pressure * 1e6, friction=a.friction,
                  double_ended=not a.single_ended, mesh=mesh)
        t_lu, _ = _timed(lambda kw=kw: compact_fem(table, 0.3, **kw))
        t_ej, r = _timed(lambda kw=kw: compact_fem(table, 0.3, eject=True, **kw))
        peak = float(np.nanmax(r.eject_force.values))
        print(f"{mesh:<10}{t_lu:>11.3f}s{t_ej:>8.3f}s{t_ej / t_lu:>7.2f}"
              f"{r.attrs['eject_increments']:>11}{r.attrs['eject_newton_iterations']:>13}"
              f"{peak:>12.3f}{r.attrs['status']:>8}", flush=True)


def curves(table, press, a):
    print(format_table(fidelity_table(table, 0.3, press, to_pressure=a.pressure * 1e6)))
    print(f"\n{'FEM mesh':<10}{'wall':>9}{'update+assembly':>17}{'solve':>9}{'other':>9}"
          f"{'Newton it.':>11}{'increments':>11}")
    runs = {}
    for mesh in ("coarse", "standard", "fine", "finest"):
        kw = dict(to_pressure=a.pressure * 1e6, friction=a.friction,
                  double_ended=not a.single_ended, mesh=mesh)
        compact_fem(table, 0.3, **kw)
        t0 = time.perf_counter()
        r = compact_fem(table, 0.3, **kw)
        wall = time.perf_counter() - t0
        up, so = r.attrs["time_stress_update_assembly_s"], r.attrs["time_linear_solve_s"]
        print(f"{mesh:<10}{wall:>8.3f}s{up:>16.3f}s{so:>8.3f}s{wall - up - so:>8.3f}s"
              f"{r.attrs['newton_iterations']:>11}{r.attrs['increments']:>11}")
        runs[mesh] = r
    names = list(runs)
    print("\nmesh convergence, curve L1 between successive meshes:")
    for m0, m1 in zip(names[:-1], names[1:], strict=True):
        print(f"  {m0} -> {m1}: {100 * l1_curves(runs[m0], runs[m1]):.4f} %")
    print(f"  standard vs finest: {100 * l1_curves(runs['standard'], runs['finest']):.4f} %")


if __name__ == "__main__":
    main()
