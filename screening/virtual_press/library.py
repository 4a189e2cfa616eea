"""The benchmark library: the paper's 12 formulations pressed on the virtual press, and the
bundled ground-truth cards of DCPD, starch, lactose and magnesium stearate.

``tabletscreen lab-library`` writes the 12 data sets (seeded, reproducible); the bundled
copy the benchmarks read is :func:`benchmark_library_dir` (package data;
``tabletscreen lab-library --out-dir screening/virtual_press/benchmark`` refreshes it in a
source tree). ``python -m screening.virtual_press.library`` rebuilds the bundled
``dcpd.nc``, ``sta.nc``, ``lactose.nc`` and ``mgst.nc`` cards (:func:`ground_truth_card`,
:data:`BUNDLED`). The API of :mod:`~screening.virtual_press.ground_truth` is not bundled
on purpose: it makes no tablet of its own, so its card can only come from demixing its
blends.
"""

from __future__ import annotations

import time as _time
from importlib import resources
from pathlib import Path

import numpy as np
import xarray as xr

from screening.cards.bundled import library_dir
from screening.cards.card import add_sigma_functions, make_card, write_card
from screening.data.dataset import write_dataset
from screening.data.l1 import replicate_variability
from screening.errors import UserError
from screening.virtual_press.blend import composition_name
from screening.virtual_press.ground_truth import ground_truth
from screening.virtual_press.press import press_formulation

LIBRARY_FORMULATIONS = (
    {"MCC": 1.0},
    {"DCPD": 1.0},
    {"STA": 1.0},
    {"MCC": 0.25, "DCPD": 0.75},
    {"MCC": 0.5, "DCPD": 0.5},
    {"MCC": 0.75, "DCPD": 0.25},
    {"MCC": 0.5, "STA": 0.5},
    {"DCPD": 0.5, "STA": 0.5},
    {"MCC": 1 / 3, "DCPD": 1 / 3, "STA": 1 / 3},
    {"MCC": 0.5, "DCPD": 0.25, "STA": 0.25},
    {"MCC": 0.25, "DCPD": 0.5, "STA": 0.25},
    {"MCC": 0.25, "DCPD": 0.25, "STA": 0.5},
)


def benchmark_library_dir() -> Path:
    """The bundled benchmark library (package data)."""
    return Path(str(resources.files("screening.virtual_press") / "benchmark"))


def replicate_l1(ds: xr.Dataset) -> tuple[np.ndarray, float]:
    """Mean pairwise L1 (Eq 30, fraction) between the replicates of each tablet, and
    its mean over the tablets (compactions left out as failed are skipped)."""
    per = []
    for i in range(ds.sizes["tablet"]):
        curves = []
        for j in range(ds.sizes["replicate"]):
            rho = ds["rho_m"].values[i, j]
            ok = np.isfinite(rho)
            if ok.sum() < 2:  # a compaction left out (failed)
                continue
            stage = ds["stage"].values[i, j][ok] if "stage" in ds else None
            curves.append((rho[ok], ds["sigma_top"].values[i, j][ok], stage))
        per.append(replicate_variability(curves)[0] if len(curves) > 1 else np.nan)
    per = np.array(per)
    return per, float(np.nanmean(per))


def build_library(out_dir, *, seed: int = 0, replicates: int = 10, tablets: int = 6,
                  mesh="standard", log=None, names=None) -> list[dict]:
    """The paper's 12 formulations on the virtual press, one netCDF each in ``out_dir``
    (``names``: only these, by :func:`composition_name`; each is pressed the same way
    whatever else is, its random streams keyed by its own name)."""
    out_dir = Path(out_dir)
    known = [composition_name(c) for c in LIBRARY_FORMULATIONS]
    unknown = sorted(set(names or ()) - set(known))
    if unknown:
        raise UserError(f"no library formulation {unknown[0]!r}; expected some of "
                        f"{', '.join(known)}")
    rows = []
    for comp in LIBRARY_FORMULATIONS:
        if names and composition_name(comp) not in names:
            continue
        t0 = _time.perf_counter()
        ds = press_formulation(comp, tablets=tablets, replicates=replicates, seed=seed,
                               mesh=mesh)
        path = write_dataset(ds, out_dir / f"{composition_name(comp)}.nc", float32_curves=True)
        per, mean = replicate_l1(ds)
        row = {"name": composition_name(comp), "path": str(path),
               "targets": ds["target"].values.tolist(), "replicate_l1": mean,
               "failed": ds.attrs["failed_compactions"],
               "seconds": _time.perf_counter() - t0, "bytes": path.stat().st_size}
        rows.append(row)
        if log is not None:
            log(row)
    return rows


# bundled ground-truth cards: component -> file stem (bundled:NAME); not the API
BUNDLED = {"DCPD": "dcpd", "STA": "sta", "LAC": "lactose", "MGST": "mgst"}
NAMES = {"MCC": "microcrystalline cellulose PH-102 (the published card, as the virtual press "
                "takes it)",
         "DCPD": "dibasic calcium phosphate dihydrate (virtual press ground truth)",
         "STA": "pregelatinised starch (virtual press ground truth)",
         "LAC": "spray-dried lactose monohydrate (virtual press ground truth)",
         "API": "poorly compactable elastic drug, paracetamol-like (virtual press ground "
                "truth; makes no tablet of its own)",
         "MGST": "magnesium stearate (virtual press ground truth)"}


def ground_truth_card(component: str) -> xr.Dataset:
    """The virtual press's ground-truth card of a ``component`` (MCC: the published card
    as the press takes it; DCPD, STA, LAC, API or MGST: built), with its sigma-grid
    functions (:mod:`screening.virtual_press.ground_truth` says how it is built). The
    API's card is for comparisons only (a demixed card against its truth): it is not
    bundled."""
    table, rho_t, rho0, mu = ground_truth(component)
    source = ("screening.cards.mcc_ph102: the published MCC PH-102 card" if component == "MCC"
              else "screening.virtual_press.ground_truth: literature magnitudes, tuned with "
              "the 0-D model")
    card = make_card(table, true_density=rho_t, fill_density=rho0, wall_friction=mu,
                     composition={component: 1.0}, route="measured", sources=[source],
                     name=NAMES[component])
    return add_sigma_functions(card)


def build_bundled_cards(folder: Path | None = None) -> list[Path]:
    """Write the cards of :data:`BUNDLED` (``dcpd.nc``, ``sta.nc``, ``lactose.nc``,
    ``mgst.nc``) into ``folder`` (default: the bundled library)."""
    paths = []
    for component, stem in BUNDLED.items():
        p = (folder or library_dir()) / f"{stem}.nc"
        write_card(ground_truth_card(component), p,
                   provenance={"built_by": "screening.virtual_press.library.ground_truth_card"})
        paths.append(p)
    return paths


if __name__ == "__main__":
    for p in build_bundled_cards():
        print(p)
