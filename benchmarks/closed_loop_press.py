"""The pressed data sets of the closed-loop benchmark (benchmarks/bench_closed_loop.py),
pressed once and cached: the held-out fresh compositions and the regular-lattice blends.

    python benchmarks/closed_loop_press.py [--out out/closed_loop] [--held-out 16]
        [--replicates 5] [--lattice] [--check K --check-n N --out-check out/check_K]

Every data set is pressed by the virtual press (``press_formulation``, standard mesh, 6
tablets, ``--replicates`` replicates, 10 as in the library)
with the seed :data:`SEED` derived from :data:`SEED_TEXT`, a string nothing else uses.
A composition the virtual press cannot press is skipped and listed.

``--check K --check-n N``: the ``N`` compositions of the calibration's fresh check ``K``
(2-4; the first is the held-out compositions' first 10), drawn and pressed with the
seed of :data:`CHECK_SEED_TEXTS` ``[K]``, which nothing else uses (:func:`check_seed`);
none of them is one of the first :data:`FIRST_HELD_OUT` held-out compositions (the first
check's and the closed loop's) or of an earlier check's first :data:`FIRST_HELD_OUT`
(:func:`check_compositions`).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path

import numpy as np

from screening.data.dataset import read_dataset, write_dataset
from screening.errors import UserError
from screening.io.netcdf import write_text_atomic
from screening.virtual_press.blend import composition_name
from screening.virtual_press.library import LIBRARY_FORMULATIONS
from screening.virtual_press.press import press_formulation

COMPONENTS = ("MCC", "DCPD", "STA")
SEED_TEXT = "tabletscreen issue 14: the closed loop's held-out and suggested blends"
SEED = int(hashlib.sha256(SEED_TEXT.encode()).hexdigest()[:8], 16)
REPLICATES = 10
TABLETS = 6
# the regular lattice of the comparison: the {3, 4} lattice's edge midpoints and its
# three interior points (six blends, as many as three rounds of suggest -n 2)
LATTICE = ({"MCC": 0.5, "DCPD": 0.5}, {"MCC": 0.5, "STA": 0.5}, {"DCPD": 0.5, "STA": 0.5},
           {"MCC": 0.5, "DCPD": 0.25, "STA": 0.25}, {"MCC": 0.25, "DCPD": 0.5, "STA": 0.25},
           {"MCC": 0.25, "DCPD": 0.25, "STA": 0.5})
CAMPAIGN_M = 10            # the campaign's lattice (the candidates of suggest): 0.1 steps
CHECK_SEED_TEXTS = {2: "tabletscreen issue 14: the second fresh check of the calibration",
                    3: "tabletscreen issue 14: the third fresh check of the calibration",
                    4: "tabletscreen issue 14: the fourth fresh check of the calibration"}
FIRST_HELD_OUT = 16        # the compositions of a seed that its runs use (at most)


def key(comp: dict) -> tuple:
    return tuple(round(comp.get(c, 0.0), 3) for c in COMPONENTS)


def on_grid(comp: dict, m: int) -> bool:
    return all(abs(comp.get(c, 0.0) * m - round(comp.get(c, 0.0) * m)) < 1e-9
               for c in COMPONENTS)


def held_out_compositions(seed: int = SEED, exclude=()):
    """Binaries and ternaries on a 0.05 grid, drawn with ``seed`` (:data:`SEED`), none in
    the benchmark library, none on the campaign's 0.1 lattice (so never a candidate of
    suggest), none on the comparison's {3, 4} lattice, none in ``exclude``, no component
    below 0.1."""
    rng = np.random.default_rng(seed)
    taken = ({key(c) for c in LIBRARY_FORMULATIONS} | {key(c) for c in LATTICE}
             | {key(c) for c in exclude})
    while True:
        k = int(rng.integers(2, 4))
        names = sorted(rng.choice(COMPONENTS, size=k, replace=False).tolist())
        w = np.round(rng.dirichlet(np.ones(k)) / 0.05) * 0.05
        if w.min() < 0.1 or abs(w.sum() - 1) > 1e-9:
            continue
        c = {nm: float(round(x, 2)) for nm, x in zip(names, w, strict=True)}
        if key(c) in taken or on_grid(c, CAMPAIGN_M) or on_grid(c, 4):
            continue
        taken.add(key(c))
        yield c


def cached_press(comp: dict, out: Path, seed: int = SEED, replicates: int = REPLICATES,
                 log=print):
    """The data set of ``comp`` pressed by the virtual press (standard mesh,
    :data:`TABLETS` tablets, ``replicates`` replicates, ``seed``), cached in ``out``: read
    if pressed before, else pressed and written there (``write_dataset``: through a
    temporary file of its own beside it, renamed over it, so that two processes pressing
    the same composition into ``out`` do not meet). A composition refused by the press or
    by the data-set check when it is written raises its :class:`UserError`, now and, from
    the reason cached in ``NAME.refused.json``, on every later call."""
    out.mkdir(parents=True, exist_ok=True)
    name = composition_name(comp)
    path = out / f"{name}.nc"
    bad = out / f"{name}.refused.json"
    if path.is_file():
        return read_dataset(path)
    if bad.is_file():
        raise UserError(json.loads(bad.read_text())["reason"])
    t0 = time.perf_counter()
    try:
        ds = press_formulation(comp, tablets=TABLETS, replicates=replicates, seed=seed,
                               mesh="standard")
        write_dataset(ds, path)  # float64: float32 times of a slow step repeat
    except UserError as exc:
        write_text_atomic(json.dumps({"composition": comp, "reason": str(exc)}), bad)
        raise
    log(f"  {name}: pressed in {time.perf_counter() - t0:.0f} s -> {path}")
    return read_dataset(path)


def pressed(comp: dict, out: Path, replicates: int = REPLICATES, log=print, seed=SEED):
    """The cached data set of ``comp`` with ``seed`` (:data:`SEED`; :func:`cached_press`),
    or None if the virtual press cannot press it (the reason cached too)."""
    try:
        return cached_press(comp, out, seed, replicates, log)
    except UserError as exc:
        log(f"  {composition_name(comp)}: not pressed ({exc})")
        return None


def check_text(k: int) -> str:
    """The string fresh check ``k``'s seed comes from (:data:`SEED_TEXT` for the first)."""
    return SEED_TEXT if k == 1 else CHECK_SEED_TEXTS[k]


def check_seed(k: int) -> int:
    """The seed of fresh check ``k``, derived from :func:`check_text` as :data:`SEED` is."""
    return int(hashlib.sha256(check_text(k).encode()).hexdigest()[:8], 16)


def check_compositions(k: int):
    """The compositions of fresh check ``k``: drawn as :func:`held_out_compositions` with
    :func:`check_seed`, leaving out the first :data:`FIRST_HELD_OUT` of every earlier
    check's draw (pressable or not)."""
    taken = []
    for j in range(1, k):
        draw = check_compositions(j)
        taken += [next(draw) for _ in range(FIRST_HELD_OUT)]
    return held_out_compositions(check_seed(k), taken)


def held_out(out: Path, n: int, replicates: int = REPLICATES, log=print, check: int = 1):
    """The first ``n`` held-out compositions the virtual press can press: [(comp, ds)];
    ``check``: those of fresh check ``check`` (:func:`check_compositions`, pressed with
    its seed; 1: the held-out compositions)."""
    got = []
    draw, seed = check_compositions(check), check_seed(check)
    for c in draw:
        if len(got) >= n:
            break
        ds = pressed(c, out, replicates, log, seed)
        if ds is not None:
            got.append((c, ds))
    return got


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="out/closed_loop")
    ap.add_argument("--held-out", type=int, default=16)
    ap.add_argument("--replicates", type=int, default=REPLICATES)
    ap.add_argument("--lattice", action="store_true", help="press the lattice blends too")
    ap.add_argument("--check", type=int, default=0, choices=(0, 2, 3, 4),
                    help="press the compositions of this fresh check instead")
    ap.add_argument("--check-n", type=int, default=16)
    ap.add_argument("--out-check", default=None, help="default: out/check_K")
    a = ap.parse_args()
    out = Path(a.out)
    if a.check:
        print(f"fresh check {a.check}: seed {check_seed(a.check)} from '{check_text(a.check)}'")
        held_out(Path(a.out_check or f"out/check_{a.check}"), a.check_n, a.replicates,
                 check=a.check)
        return
    print(f"seed {SEED} from '{SEED_TEXT}'")
    held_out(out, a.held_out, a.replicates)
    if a.lattice:
        for c in LATTICE:
            pressed(c, out, a.replicates)


if __name__ == "__main__":
    main()
