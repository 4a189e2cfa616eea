"""Compaction-simulator data sets of one formulation (docs/design.md, "Files").

A data set is an ``xarray.Dataset`` with dims ``tablet`` (one per target density or
pressure), ``replicate`` and ``sample`` (time samples of one compaction, NaN-padded at the
end), and

* on ``(tablet, replicate, sample)``: ``time`` (s), ``sigma_top``, ``sigma_bottom``,
  ``sigma_r`` (Pa, compression positive; ``sigma_r`` is the radial stress at the die-wall
  sensor), ``height`` (m, punch gap) and ``rho_m`` (1, in-die relative density
  ``mass / (true_density pi (D/2)^2 height)``);
* on ``(tablet, replicate)``: ``mass`` (kg), ``out_height``, ``out_diameter`` (m),
  ``F_radial_max``, ``F_axial_max`` (N, crushing forces, NaN where not tested);
* optionally the ejection (:data:`EJECTION_VARS`): ``F_ejection_max`` (N, the peak
  ejection force the lower punch load cell reads, on ``(tablet, replicate)``, NaN where
  not recorded) and, where the press exports it, the ejection curve ``eject_travel`` (m,
  lower punch travel since the start of ejection) and ``eject_force`` (N) on
  ``(tablet, replicate, eject_sample)``, NaN-padded at the end, and on the same samples,
  where the press records it, the die-wall sensor as the tablet slides past it,
  ``eject_sigma_r`` (Pa); the parametrisation takes the wall friction from them
  (:mod:`screening.parametrise.ejection`);
* optionally on ``tablet``: ``target``, the nominal target, with attribute ``target_kind``
  (``density``: in-die relative density, units 1; ``pressure``: peak punch stress, Pa;
  without ``target_kind`` the kind follows from the units);
* attributes ``true_density`` (kg m-3), ``die_diameter`` (m), ``sensor_height`` (m, from the
  lower punch face), ``composition`` (JSON object component -> weight fraction),
  ``double_ended`` (0/1); optionally ``fill_density`` (1), ``name`` and ``data_source`` (where
  the data come from: press, lab, import; the CF attribute ``source`` is the package that
  wrote the file, set by :func:`screening.io.netcdf.stamp`).

A tablet may have fewer replicates than the others: the missing slots are all NaN (curves
and scalars) and :func:`compactions` skips them.

Every variable needs ``units`` (the checks catch files in the wrong units); ``long_name``
is optional on input (CF) and always written. CSV exports of a real press are read by
:func:`screening.data.csv_import.import_csv` (layout in ``docs/csv-import.md``).

>>> import numpy as np
>>> t = np.linspace(0.0, 1.0, 5)
>>> c = dict(time=t, sigma_top=[0, 50e6, 100e6, 40e6, 0], sigma_bottom=[0, 50e6, 100e6, 40e6, 0],
...          sigma_r=[0, 20e6, 40e6, 30e6, 25e6], height=[8e-3, 5e-3, 3.6e-3, 3.65e-3, 3.7e-3],
...          mass=0.3e-3, out_height=3.8e-3, out_diameter=11.3e-3)
>>> ds = make_dataset([[c, c], [c]], true_density=1560.0, die_diameter=11.28e-3,
...                   sensor_height=2e-3, composition={"MCC": 1.0})
>>> dict(ds.sizes)
{'tablet': 2, 'replicate': 2, 'sample': 5}
>>> [(t, r, curve.sizes["sample"]) for t, r, curve in compactions(ds)]
[(0, 0, 5), (0, 1, 5), (1, 0, 5)]
>>> loading_unloading_split(c)
2
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import xarray as xr

from screening.errors import UserError
from screening.io.composition import composition_from_json
from screening.io.netcdf import open_netcdf, stamp, write_atomic
from solver.schema import CURVE_VARS

CURVES = ("time", "sigma_top", "sigma_bottom", "sigma_r", "height")
REQUIRED_ATTRS = ("true_density", "die_diameter", "sensor_height", "composition",
                  "double_ended")
TARGET_KINDS = {"density": ("1", "target in-die relative density"),
                "pressure": ("Pa", "target peak punch stress")}
TARGET_KIND_OF_UNITS = {"1": "density", "Pa": "pressure"}  # when target_kind is not given
# the curves are the simulators' curves (solver.schema); the per-tablet values are the data
# set's own
TABLET_VARS = {
    "mass": ("kg", "tablet mass"),
    "out_height": ("m", "out-of-die tablet height"),
    "out_diameter": ("m", "out-of-die tablet diameter"),
    "F_radial_max": ("N", "diametral (radial) crushing force"),
    "F_axial_max": ("N", "axial crushing force"),
}
UNITS = {k: CURVE_VARS[k][0] for k in CURVES + ("rho_m",)} | {
    k: v[0] for k, v in TABLET_VARS.items()}
LONG_NAMES = {k: CURVE_VARS[k][1] for k in CURVES + ("rho_m",)} | {
    k: v[1] for k, v in TABLET_VARS.items()}
SCALARS = tuple(TABLET_VARS)
# optional: the ejection force per compaction and, where the press exports it, the curve
EJECTION_VARS = {"F_ejection_max": ("N", "peak ejection force (lower punch load cell)"),
                 "eject_travel": CURVE_VARS["eject_travel"],
                 "eject_force": CURVE_VARS["eject_force"],
                 "eject_sigma_r": ("Pa", "radial stress at the die-wall sensor during "
                                         "ejection, as the tablet slides past it "
                                         "(compression positive)")}
EJECTION_CURVES = ("eject_travel", "eject_force")  # on (tablet, replicate, eject_sample)
EJECTION_SENSOR = "eject_sigma_r"  # optional, on the same samples as the curve
UNITS.update({k: v[0] for k, v in EJECTION_VARS.items()})
LONG_NAMES.update({k: v[1] for k, v in EJECTION_VARS.items()})

# plausibility ranges (SI) used to catch files in the wrong units
LENGTH_RANGE = (1e-4, 50e-3)          # heights: 0.1 mm .. 50 mm
DIE_RANGE = (1e-3, 50e-3)             # die diameter: 1 mm .. 50 mm
STRESS_MAX = 2e9                      # 2 GPa
PEAK_STRESS_MIN = 1e5                 # a compaction peaks above 0.1 MPa
TRUE_DENSITY_RANGE = (500.0, 6000.0)  # kg m-3
RHO_M_MAX = 1.2
FORCE_MAX = 1e5                       # crushing forces below 100 kN
NEGATIVE_TOLERANCE = 0.01             # punch / wall stress may dip to -1 % of the peak
GAP_TOLERANCE = 0.005                 # punch gap may rise by 0.5 % of the stroke in loading
GAP_TOLERANCE_MIN = 1e-6              # ... or by 1 micrometre
RHO_M_RTOL = 1e-4                     # stored rho_m against mass / (rho_t A h)
EJECT_FORCE_FLOOR = 5.0               # N: an ejection curve may dip this far below 0 (noise)


@dataclass
class Compaction:
    """One compaction: the curves (equal-length arrays, SI units) and the tablet's scalars.

    ``make_dataset`` also accepts a mapping with the same keys.
    """

    time: Any
    sigma_top: Any
    sigma_bottom: Any
    sigma_r: Any
    height: Any
    mass: float
    out_height: float
    out_diameter: float
    F_radial_max: float = math.nan
    F_axial_max: float = math.nan
    F_ejection_max: float = math.nan
    eject_travel: Any = None
    eject_force: Any = None
    eject_sigma_r: Any = None
    extra: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------
# how a field is named in messages (netCDF variable or CSV column, in the user's units)


@dataclass(frozen=True)
class _Label:
    name: str                 # e.g. "variable 'height'" or "column 'punch_gap_mm'"
    scale: float = 1.0        # SI value * scale = value as the user wrote it
    unit: str = ""
    too_small: str = ""       # hint when all values are implausibly small
    too_large: str = ""       # hint when values are implausibly large

    def show(self, si: float) -> str:
        return f"{si * self.scale:.6g}{' ' + self.unit if self.unit else ''}"


_NC_LABELS = {
    "time": _Label("variable 'time'", 1.0, "s"),
    "height": _Label("variable 'height'", 1.0, "m",
                     "lengths must be in metres: is it a unit error?",
                     "lengths must be in metres: are these millimetres written as metres?"),
    "rho_m": _Label("variable 'rho_m'"),
    **{k: _Label(f"variable '{k}'", 1.0, "Pa",
                 "stresses must be in Pa: are these MPa written as Pa?",
                 "stresses must be in Pa: is it a unit error?")
       for k in ("sigma_top", "sigma_bottom", "sigma_r")},
}


def _nc_scalar_label(k: str) -> _Label:
    if k in ("out_height", "out_diameter"):
        return _Label(f"variable '{k}'", 1.0, "m",
                      "lengths must be in metres: is it a unit error?",
                      "lengths must be in metres: are these millimetres written as metres?")
    return _Label(f"variable '{k}'", 1.0, UNITS[k])


# --------------------------------------------------------------------------------------
# constructor


def _as_compaction(item, where: str) -> Compaction | None:
    if item is None or isinstance(item, Compaction):
        return item
    if isinstance(item, Mapping):
        known = set(Compaction.__dataclass_fields__) - {"extra"}
        unknown = sorted(set(item) - known)
        if unknown:
            raise UserError(f"{where}: unknown compaction field(s) {unknown}; "
                            f"expected {sorted(known)}")
        missing = [k for k in CURVES + SCALARS[:3] if k not in item]
        if missing:
            raise UserError(f"{where}: compaction is missing field(s) {missing}")
        return Compaction(**item)
    return Compaction(**{k: getattr(item, k) for k in CURVES + SCALARS[:3]},
                      F_radial_max=getattr(item, "F_radial_max", math.nan),
                      F_axial_max=getattr(item, "F_axial_max", math.nan),
                      **{k: getattr(item, k) for k in EJECTION_VARS if hasattr(item, k)})


def die_area(ds_or_diameter) -> float:
    """Cross-section of the die, m2, from a data set or a diameter in m."""
    d = (float(ds_or_diameter.attrs["die_diameter"]) if isinstance(ds_or_diameter, xr.Dataset)
         else float(ds_or_diameter))
    return math.pi * (d / 2) ** 2


def make_dataset(
    tablets: Sequence[Sequence[Compaction | Mapping | None]],
    *,
    true_density: float,
    die_diameter: float,
    sensor_height: float,
    composition: Mapping[str, float],
    double_ended: bool | int = True,
    target: Sequence[float] | None = None,
    target_kind: Literal["density", "pressure"] | None = None,
    fill_density: float | None = None,
    name: str | None = None,
    data_source: str | None = None,
    where: str = "data set",
) -> xr.Dataset:
    """Build a validated data set from ``tablets[t][r]``, the compactions of replicate ``r`` of
    tablet ``t`` (:class:`Compaction` objects, mappings with the same keys, or ``None`` for a
    missing replicate). Curves of different lengths are NaN-padded at the end; ``rho_m`` is
    computed from the mass, the true density, the die diameter and the punch gap.
    ``target`` (one per tablet) is an in-die relative density (``target_kind="density"``) or
    a peak punch stress in Pa (``"pressure"``).
    """
    if not tablets or not any(any(c is not None for c in reps) for reps in tablets):
        raise UserError(f"{where}: no compactions given")
    comps = [[_as_compaction(c, f"{where}: tablet {t}, replicate {r}")
              for r, c in enumerate(reps)] for t, reps in enumerate(tablets)]
    nt = len(comps)
    nr = max(len(reps) for reps in comps)
    ns = 0
    for t, reps in enumerate(comps):
        for r, c in enumerate(reps):
            if c is None:
                continue
            lengths = {k: np.size(getattr(c, k)) for k in CURVES}
            if len(set(lengths.values())) != 1:
                raise UserError(f"{where}: tablet {t}, replicate {r}: curves of different "
                                f"lengths {lengths}")
            ns = max(ns, lengths["time"])
    curves = {k: np.full((nt, nr, ns), np.nan) for k in CURVES}
    scalars = {k: np.full((nt, nr), np.nan) for k in SCALARS}
    for t, reps in enumerate(comps):
        for r, c in enumerate(reps):
            if c is None:
                continue
            for k in CURVES:
                v = np.asarray(getattr(c, k), float).ravel()
                curves[k][t, r, : v.size] = v
            for k in SCALARS:
                v = getattr(c, k)
                scalars[k][t, r] = np.nan if v is None else float(v)
    area = die_area(die_diameter)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho_m = scalars["mass"][:, :, None] / (float(true_density) * area * curves["height"])

    def var(dims, k, values):
        return (dims, values, {"units": UNITS[k], "long_name": LONG_NAMES[k]})

    data = {k: var(("tablet", "replicate", "sample"), k, curves[k]) for k in CURVES}
    data["rho_m"] = var(("tablet", "replicate", "sample"), "rho_m", rho_m)
    data.update({k: var(("tablet", "replicate"), k, scalars[k]) for k in SCALARS})
    if target is not None:
        if target_kind not in TARGET_KINDS:
            raise UserError(f"{where}: target_kind = {target_kind!r}, expected one of "
                            f"{sorted(TARGET_KINDS)}")
        tv = np.asarray(target, float).ravel()
        if tv.size != nt:
            raise UserError(f"{where}: {tv.size} targets for {nt} tablets")
        units, long_name = TARGET_KINDS[target_kind]
        data["target"] = ("tablet", tv, {"units": units, "long_name": long_name,
                                         "target_kind": target_kind})
    coords = {
        "tablet": ("tablet", np.arange(nt), {"units": "1", "long_name": "tablet index"}),
        "replicate": ("replicate", np.arange(nr), {"units": "1",
                                                   "long_name": "replicate index"}),
        "sample": ("sample", np.arange(ns), {"units": "1", "long_name": "time sample index"}),
    }
    attrs = {
        "true_density": float(true_density),
        "die_diameter": float(die_diameter),
        "sensor_height": float(sensor_height),
        "composition": json.dumps(dict(composition)),
        "double_ended": int(bool(double_ended)),
    }
    if fill_density is not None:
        attrs["fill_density"] = float(fill_density)
    if name:
        attrs["name"] = name
    if data_source:
        attrs["data_source"] = data_source
    ds = xr.Dataset(data, coords=coords, attrs=attrs)
    ds = _with_ejection(ds, comps, where)
    validate_dataset(ds, where)
    return ds


def _with_ejection(ds: xr.Dataset, comps, where: str) -> xr.Dataset:
    """``ds`` with the ejection variables of the compactions that carry them
    (:data:`EJECTION_VARS`; none when no compaction does). ``F_ejection_max`` defaults to
    the peak of the ejection curve."""
    nt, nr = ds.sizes["tablet"], ds.sizes["replicate"]
    peak = np.full((nt, nr), np.nan)
    curves: dict = {}
    for t, reps in enumerate(comps):
        for r, c in enumerate(reps):
            if c is None:
                continue
            if c.F_ejection_max is not None:
                peak[t, r] = float(c.F_ejection_max)
            if (c.eject_travel is None) != (c.eject_force is None):
                raise UserError(f"{where}: tablet {t}, replicate {r}: give both eject_travel "
                                "and eject_force, or neither")
            if c.eject_force is not None:
                tr, f = (np.asarray(v, float).ravel() for v in (c.eject_travel, c.eject_force))
                if tr.size != f.size:
                    raise UserError(f"{where}: tablet {t}, replicate {r}: eject_travel has "
                                    f"{tr.size} samples, eject_force {f.size}")
                sr = None
                if c.eject_sigma_r is not None:
                    sr = np.asarray(c.eject_sigma_r, float).ravel()
                    if sr.size != f.size:
                        raise UserError(f"{where}: tablet {t}, replicate {r}: eject_sigma_r "
                                        f"has {sr.size} samples, eject_force {f.size}")
                curves[t, r] = (tr, f, sr)
                if math.isnan(peak[t, r]) and np.isfinite(f).any():
                    peak[t, r] = max(float(np.nanmax(f)), 0.0)
    if not curves and not np.isfinite(peak).any():
        return ds
    ds = ds.assign(F_ejection_max=(("tablet", "replicate"), peak,
                                   {"units": UNITS["F_ejection_max"],
                                    "long_name": LONG_NAMES["F_ejection_max"]}))
    if curves:
        ne = max(v[0].size for v in curves.values())
        names = EJECTION_CURVES + ((EJECTION_SENSOR,) if any(
            v[2] is not None for v in curves.values()) else ())
        arr = {k: np.full((nt, nr, ne), np.nan) for k in names}
        for (t, r), (tr, f, sr) in curves.items():
            arr["eject_travel"][t, r, : tr.size] = tr
            arr["eject_force"][t, r, : f.size] = f
            if sr is not None:
                arr[EJECTION_SENSOR][t, r, : sr.size] = sr
        ds = ds.assign({k: (("tablet", "replicate", "eject_sample"), arr[k],
                            {"units": UNITS[k], "long_name": LONG_NAMES[k]})
                        for k in names})
    return ds


# --------------------------------------------------------------------------------------
# validation


def _number_attr(ds, where, a, lo, hi, unit, hint_small="", hint_large="",
                 inclusive_lo=False) -> float:
    v = ds.attrs[a]
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise UserError(f"{where}: attribute '{a}' = {v!r} is not a number") from None
    ok_lo = v >= lo if inclusive_lo else v > lo
    if not (math.isfinite(v) and ok_lo and v <= hi):
        hint = hint_small if math.isfinite(v) and v <= lo else hint_large
        raise UserError(f"{where}: attribute '{a}' = {v!r} {unit} outside "
                        f"[{lo:g}, {hi:g}] {unit}" + (f"; {hint}" if hint else ""))
    return v


def check_curve(curve: Mapping[str, np.ndarray], where: str,
                labels: Mapping[str, _Label] | None = None, row0: int = 0,
                index_name: str = "sample") -> int:
    """Check one compaction's curves (SI arrays, possibly NaN-padded at the end); return the
    number of valid samples. ``labels`` name the fields in messages (netCDF variables by
    default); ``row0`` is added to sample indices in messages, which call them
    ``index_name`` (e.g. ``line`` of a CSV file)."""
    labels = {**_NC_LABELS, **(labels or {})}
    sample = index_name
    arrays = {k: np.asarray(curve[k], float).ravel() for k in CURVES}
    # padding: the valid samples are a prefix, the same for all curves
    finite = {k: np.isfinite(v) for k, v in arrays.items()}
    n = max((int(np.flatnonzero(f)[-1]) + 1 if f.any() else 0) for f in finite.values())
    for k in CURVES:
        bad = np.flatnonzero(~finite[k][:n])
        if bad.size:
            i = int(bad[0])
            raise UserError(f"{where}: {labels[k].name} is {float(arrays[k][i])!r} at {sample} "
                            f"{i + row0} in the middle of the curve (NaN is allowed only as "
                            f"padding at the end)")
    if n < 3:
        raise UserError(f"{where}: only {n} valid samples; a compaction needs at least 3")
    a = {k: v[:n] for k, v in arrays.items()}
    dt = np.diff(a["time"])
    if (dt <= 0).any():
        i = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise UserError(f"{where}: {labels['time'].name} is not strictly increasing: "
                        f"{labels['time'].show(a['time'][i - 1])} then "
                        f"{labels['time'].show(a['time'][i])} at {sample} {i + row0}")
    # units: lengths
    h, lab = a["height"], labels["height"]
    lo, hi = LENGTH_RANGE
    if h.max() < lo:
        raise UserError(f"{where}: {lab.name}: all values are below "
                        f"{lab.show(lo)} (largest {lab.show(h.max())}); {lab.too_small}")
    if h.max() > hi or h.min() < lo:
        i = int(np.argmax(h)) if h.max() > hi else int(np.argmin(h))
        hint = lab.too_large if h.max() > hi else lab.too_small
        raise UserError(f"{where}: {lab.name} = {lab.show(h[i])} at {sample} {i + row0} "
                        f"outside [{lab.show(lo)}, {lab.show(hi)}]; {hint}")
    # units: stresses
    for k in ("sigma_top", "sigma_bottom", "sigma_r"):
        s, lab = a[k], labels[k]
        if np.abs(s).max() >= STRESS_MAX:
            i = int(np.argmax(np.abs(s)))
            raise UserError(f"{where}: {lab.name} = {lab.show(s[i])} at {sample} {i + row0}: a "
                            f"stress of {s[i] / 1e6:.6g} MPa is above "
                            f"{STRESS_MAX / 1e6:g} MPa; {lab.too_large}")
    peak = max(a["sigma_top"].max(), a["sigma_bottom"].max())
    if peak < PEAK_STRESS_MIN:
        k = "sigma_top" if a["sigma_top"].max() >= a["sigma_bottom"].max() else "sigma_bottom"
        lab = labels[k]
        shown = "" if lab.unit == "Pa" else f" ({lab.show(a[k].max())})"
        raise UserError(f"{where}: {lab.name}: the peak punch stress is {peak:.6g} Pa"
                        f"{shown}, below {PEAK_STRESS_MIN / 1e6:g} MPa; "
                        f"{lab.too_small}")
    # (the radial stress is not checked for sign: a die wall may read tension in unloading)
    for k in ("sigma_top", "sigma_bottom"):
        s, lab = a[k], labels[k]
        if s.min() < -NEGATIVE_TOLERANCE * peak:
            i = int(np.argmin(s))
            tol = lab.show(-NEGATIVE_TOLERANCE * peak)
            raise UserError(f"{where}: {lab.name} = {lab.show(s[i])} at {sample} {i + row0} is "
                            f"negative beyond the noise tolerance ({tol}, "
                            f"-{NEGATIVE_TOLERANCE:.0%} of the peak): compression must be "
                            f"positive (if the press writes it negative, flip the sign)")
    s, lab = a["sigma_r"], labels["sigma_r"]
    if s.max() > 1.5 * peak:
        i = int(np.argmax(s))
        raise UserError(f"{where}: {lab.name} = {lab.show(s[i])} at {sample} {i + row0} is "
                        f"{s[i] / peak:.3g} times the peak punch stress; {lab.too_large}")
    # the punch gap closes during loading
    ipk = loading_unloading_split(a)
    hl = h[: ipk + 1]
    tol = max(GAP_TOLERANCE_MIN, GAP_TOLERANCE * (hl[0] - hl.min()))
    rise = hl - np.minimum.accumulate(hl)
    if (rise > tol).any():
        i = int(np.flatnonzero(rise > tol)[0])
        j = int(np.argmin(hl[:i]))
        lab = labels["height"]
        raise UserError(f"{where}: {lab.name} goes backwards during loading: "
                        f"{lab.show(hl[j])} at {sample} {j + row0} then {lab.show(hl[i])} at "
                        f"{sample} {i + row0}, before the peak punch stress at {sample} "
                        f"{ipk + row0} (tolerance {lab.show(tol)})")
    return n


def _check_scalars(ds, t, r, where) -> None:
    lo, hi = LENGTH_RANGE
    for k in ("mass", "out_height", "out_diameter"):
        v = float(ds[k].values[t, r])
        if not (math.isfinite(v) and v > 0):
            raise UserError(f"{where}: variable '{k}' = {v!r} must be positive and finite")
    for k in ("out_height", "out_diameter"):
        v = float(ds[k].values[t, r])
        if not lo <= v <= hi:
            lab = _nc_scalar_label(k)
            raise UserError(f"{where}: variable '{k}' = {v!r} m outside [{lo:g}, {hi:g}] m; "
                            f"{lab.too_small if v < lo else lab.too_large}")
    d, d_out = float(ds.attrs["die_diameter"]), float(ds["out_diameter"].values[t, r])
    if not 0.8 * d <= d_out <= 1.25 * d:
        raise UserError(f"{where}: variable 'out_diameter' = {d_out!r} m is not close to the "
                        f"die diameter {d!r} m")
    for k in ("F_radial_max", "F_axial_max"):
        v = float(ds[k].values[t, r])
        if not math.isnan(v) and not 0 < v < FORCE_MAX:
            raise UserError(f"{where}: variable '{k}' = {v!r} N must be positive and below "
                            f"{FORCE_MAX:g} N (NaN where not tested)")


def validate_dataset(ds: xr.Dataset, where: str = "data set") -> None:
    """Check a data set against docs/design.md 5.2; raise :class:`UserError` naming the file
    (``where``), the field, the tablet and replicate and the value."""
    for d in ("tablet", "replicate", "sample"):
        if d not in ds.dims:
            raise UserError(f"{where}: missing dimension '{d}'")
    for k in CURVES + ("rho_m",):
        if k not in ds:
            raise UserError(f"{where}: missing variable '{k}'")
        if ds[k].dims != ("tablet", "replicate", "sample"):
            raise UserError(f"{where}: variable '{k}' must be on dims (tablet, replicate, "
                            f"sample), has {ds[k].dims}")
    for k in SCALARS:
        if k not in ds:
            raise UserError(f"{where}: missing variable '{k}'")
        if ds[k].dims != ("tablet", "replicate"):
            raise UserError(f"{where}: variable '{k}' must be on dims (tablet, replicate), "
                            f"has {ds[k].dims}")
    for k in list(CURVES) + ["rho_m"] + list(SCALARS):
        if "units" not in ds[k].attrs:
            raise UserError(f"{where}: variable '{k}' has no 'units' attribute (expected "
                            f"{UNITS[k]!r})")
        if ds[k].attrs["units"] != UNITS[k]:
            raise UserError(f"{where}: variable '{k}' has units {ds[k].attrs['units']!r}, "
                            f"expected {UNITS[k]!r}")
    for a in REQUIRED_ATTRS:
        if a not in ds.attrs:
            raise UserError(f"{where}: missing attribute '{a}'")
    _number_attr(ds, where, "true_density", *TRUE_DENSITY_RANGE, "kg m-3",
                 "true density must be in kg m-3: is it g cm-3?",
                 "true density must be in kg m-3: is it a unit error?", inclusive_lo=True)
    _number_attr(ds, where, "die_diameter", *DIE_RANGE, "m",
                 "lengths must be in metres: is it a unit error?",
                 "lengths must be in metres: is this millimetres written as metres?",
                 inclusive_lo=True)
    _number_attr(ds, where, "sensor_height", 0.0, LENGTH_RANGE[1], "m", "",
                 "lengths must be in metres: is this millimetres written as metres?",
                 inclusive_lo=True)
    if "fill_density" in ds.attrs:
        _number_attr(ds, where, "fill_density", 0.0, 1.0, "(relative)",
                     "", "fill_density is relative to the true density (0..1)")
    composition_from_json(ds.attrs["composition"], where)
    if str(ds.attrs["double_ended"]) not in ("0", "1", "True", "False"):
        raise UserError(f"{where}: attribute 'double_ended' = {ds.attrs['double_ended']!r}, "
                        f"expected 0 or 1")
    if "target" in ds:
        kind = ds["target"].attrs.get("target_kind") or TARGET_KIND_OF_UNITS.get(
            ds["target"].attrs["units"])
        if ds["target"].dims != ("tablet",):
            raise UserError(f"{where}: variable 'target' must be on dim 'tablet'")
        if kind not in TARGET_KINDS:
            raise UserError(f"{where}: variable 'target' has target_kind = {kind!r}, "
                            f"expected one of {sorted(TARGET_KINDS)}")
        if ds["target"].attrs["units"] != TARGET_KINDS[kind][0]:
            raise UserError(f"{where}: variable 'target' ({kind}) has units "
                            f"{ds['target'].attrs['units']!r}, expected "
                            f"{TARGET_KINDS[kind][0]!r}")
    rho_t = float(ds.attrs["true_density"])
    area = die_area(ds)
    for t in range(ds.sizes["tablet"]):
        present = 0
        for r in range(ds.sizes["replicate"]):
            here = f"{where}: tablet {t}, replicate {r}"
            cur = {k: ds[k].values[t, r] for k in CURVES}
            if not np.isfinite(cur["time"]).any():
                others = [k for k in CURVES + ("rho_m",) + SCALARS
                          if np.isfinite(ds[k].values[t, r]).any()]
                if others:
                    raise UserError(f"{here}: no time samples (a missing replicate) but "
                                    f"values in {others}")
                continue
            present += 1
            n = check_curve(cur, here)
            _check_scalars(ds, t, r, here)
            rho_m = ds["rho_m"].values[t, r]
            if np.isfinite(rho_m[n:]).any():
                raise UserError(f"{here}: variable 'rho_m' has values after the end of the "
                                f"curve (sample {n})")
            rho_m = rho_m[:n]
            if not np.isfinite(rho_m).all():
                i = int(np.flatnonzero(~np.isfinite(rho_m))[0])
                raise UserError(f"{here}: variable 'rho_m' is {float(rho_m[i])!r} at sample {i}")
            if rho_m.max() >= RHO_M_MAX or rho_m.min() <= 0:
                i = int(np.argmax(rho_m)) if rho_m.max() >= RHO_M_MAX else int(np.argmin(rho_m))
                raise UserError(f"{here}: variable 'rho_m' = {rho_m[i]:.6g} at sample {i} "
                                f"outside (0, {RHO_M_MAX}); check the units of 'mass' (kg), "
                                f"'height' (m), true_density (kg m-3) and die_diameter (m)")
            expect = float(ds["mass"].values[t, r]) / (rho_t * area * cur["height"][:n])
            err = np.abs(rho_m / expect - 1)
            if err.max() > RHO_M_RTOL:
                i = int(np.argmax(err))
                raise UserError(f"{here}: variable 'rho_m' = {rho_m[i]:.6g} at sample {i} is "
                                f"not mass / (true_density pi (D/2)^2 height) = "
                                f"{expect[i]:.6g}")
        if present == 0:
            raise UserError(f"{where}: tablet {t} has no compaction")
    _check_ejection(ds, where)


def _check_ejection(ds: xr.Dataset, where: str) -> None:
    """The optional ejection variables (:data:`EJECTION_VARS`): dims, units, a peak
    force NaN or in [0, FORCE_MAX) N, curves given together, NaN only as padding."""
    dims = {"F_ejection_max": ("tablet", "replicate"),
            **{k: ("tablet", "replicate", "eject_sample")
               for k in EJECTION_CURVES + (EJECTION_SENSOR,)}}
    for k, want in dims.items():
        if k not in ds:
            continue
        if ds[k].dims != want:
            raise UserError(f"{where}: variable '{k}' must be on dims {want}, has {ds[k].dims}")
        if ds[k].attrs.get("units") != UNITS[k]:
            raise UserError(f"{where}: variable '{k}' has units {ds[k].attrs.get('units')!r}, "
                            f"expected {UNITS[k]!r}")
    if "F_ejection_max" in ds:
        v = ds["F_ejection_max"].values
        bad = np.isinf(v) | (v < 0) | (v >= FORCE_MAX)
        if bad.any():
            t, r = (int(i[0]) for i in np.nonzero(bad))
            raise UserError(f"{where}: tablet {t}, replicate {r}: variable 'F_ejection_max' = "
                            f"{float(v[t, r])!r} N must be in [0, {FORCE_MAX:g}) N (NaN where "
                            "not recorded)")
    if ("eject_travel" in ds) != ("eject_force" in ds):
        raise UserError(f"{where}: the ejection curve needs both 'eject_travel' and "
                        "'eject_force'")
    if "eject_force" not in ds:
        if EJECTION_SENSOR in ds:
            raise UserError(f"{where}: variable '{EJECTION_SENSOR}' needs the ejection "
                            "curve ('eject_travel', 'eject_force') it was sampled with")
        return
    _check_ejection_sensor(ds, where)
    tr, f = ds["eject_travel"].values, ds["eject_force"].values
    for t in range(tr.shape[0]):
        for r in range(tr.shape[1]):
            ok = np.isfinite(tr[t, r]) & np.isfinite(f[t, r])
            n = int(np.flatnonzero(ok)[-1]) + 1 if ok.any() else 0
            here = f"{where}: tablet {t}, replicate {r}"
            if not ok[:n].all() or np.isfinite(tr[t, r, n:]).any() \
                    or np.isfinite(f[t, r, n:]).any():
                raise UserError(f"{here}: the ejection curve ('eject_travel', 'eject_force') "
                                "has NaN in the middle or a value in one and not the other "
                                "(NaN is allowed only as padding at the end)")
            if n and np.abs(tr[t, r, :n]).max() > LENGTH_RANGE[1]:
                raise UserError(f"{here}: variable 'eject_travel' reaches "
                                f"{np.abs(tr[t, r, :n]).max()!r} m, beyond "
                                f"{LENGTH_RANGE[1]:g} m; lengths must be in metres")
            if n and tensile_ejection(f[t, r, :n]):
                raise UserError(f"{here}: variable 'eject_force' reaches "
                                f"{f[t, r, :n].min()!r} N and at most {f[t, r, :n].max()!r} N: "
                                "the ejection force must be compression positive (if the "
                                "press writes it negative, flip the sign)")
            if n and np.abs(f[t, r, :n]).max() >= FORCE_MAX:
                raise UserError(f"{here}: variable 'eject_force' reaches "
                                f"{np.abs(f[t, r, :n]).max()!r} N, beyond {FORCE_MAX:g} N; "
                                "forces must be in N")


def tensile_ejection(force) -> bool:
    """Whether an ejection curve (``force``: N, its recorded samples) reads tension, as a
    curve written with the wrong sign does: its lowest value is below minus the larger of
    twice its highest and :data:`EJECT_FORCE_FLOOR` (5 N). The data-set check refuses such
    a curve; noise about 0 (a tablet sliding out freely) passes."""
    f = np.asarray(force, float)
    return bool(f.size) and bool(-f.min() > max(2 * f.max(), EJECT_FORCE_FLOOR))


def _check_ejection_sensor(ds: xr.Dataset, where: str) -> None:
    """The optional die-wall sensor during ejection: on the curve's samples; for each
    compaction either not recorded (all NaN) or finite wherever its curve is; in Pa."""
    if EJECTION_SENSOR not in ds:
        return
    sr, f = ds[EJECTION_SENSOR].values, ds["eject_force"].values
    recorded = np.isfinite(sr).any(axis=-1, keepdims=True)
    gap = recorded & np.isfinite(f) & ~np.isfinite(sr)
    if gap.any():
        t, r, k = (int(i[0]) for i in np.nonzero(gap))
        raise UserError(f"{where}: tablet {t}, replicate {r}: variable '{EJECTION_SENSOR}' "
                        f"is NaN at ejection sample {k}, where 'eject_force' is "
                        f"{float(f[t, r, k])!r} N (record the sensor on every sample of the "
                        "curve, or on none of that compaction's)")
    if np.isfinite(sr).any() and np.nanmax(np.abs(sr)) >= STRESS_MAX:
        raise UserError(f"{where}: variable '{EJECTION_SENSOR}' reaches "
                        f"{float(np.nanmax(np.abs(sr)))!r} Pa, beyond {STRESS_MAX / 1e6:g} "
                        "MPa; stresses must be in Pa")


# --------------------------------------------------------------------------------------
# files and access


def read_dataset(path) -> xr.Dataset:
    """Read and validate a data set file."""
    ds = open_netcdf(path, "compaction data set")
    validate_dataset(ds, str(path))
    return ds


def write_dataset(ds: xr.Dataset, path, provenance: dict | None = None, *,
                  float32_curves: bool = False) -> Path:
    """Check and write a data set atomically with CF attributes (nothing is written when
    it is not valid). ``provenance`` replaces the data set's own, if given;
    ``float32_curves`` stores the curves as compressed float32 (a benchmark library: half
    the size, 7 significant digits), all but ``time``, which stays float64: it must be
    strictly increasing, and float32 rounds two samples under a microsecond apart at 12 s
    to the same value (a library file written so would not read back)."""
    validate_dataset(ds, str(path))
    ds = ds.copy()
    for k in ds.variables:  # optional on input (CF), always written
        if k in LONG_NAMES and "long_name" not in ds[k].attrs:
            ds[k].attrs["long_name"] = LONG_NAMES[k]
    if float32_curves:
        for k, v in ds.data_vars.items():
            enc = {"zlib": True, "complevel": 4}
            if v.dtype.kind == "f":
                single = v.ndim == 3 and k != "time"
                enc["dtype"] = "float32" if single else "float64"
                enc["_FillValue"] = np.float32(np.nan) if single else np.nan
            ds[k].encoding = enc
    title = "tabletscreen compaction data set"
    if ds.attrs.get("name"):
        title += f": {ds.attrs['name']}"
    return write_atomic(stamp(ds, title, provenance), path)


def n_samples(ds: xr.Dataset) -> xr.DataArray:
    """Number of valid (not padding) samples of each compaction, 0 for a missing one."""
    finite = np.isfinite(ds["time"].values)
    rev = finite[..., ::-1]
    n = np.where(finite.any(-1), finite.shape[-1] - np.argmax(rev, axis=-1), 0)
    return xr.DataArray(n, dims=("tablet", "replicate"),
                        attrs={"units": "1", "long_name": "number of time samples"})


def compactions(ds: xr.Dataset) -> Iterator[tuple[int, int, xr.Dataset]]:
    """Iterate ``(tablet, replicate, curve)`` over the compactions that are present, where
    ``curve`` is ``ds`` at that tablet and replicate without the NaN padding: the curves on
    dim ``sample``, the scalars (``mass`` ...) and ``target`` as 0-d variables, and the
    data set's attributes."""
    n = n_samples(ds).values
    for t in range(ds.sizes["tablet"]):
        for r in range(ds.sizes["replicate"]):
            if n[t, r]:
                yield t, r, ds.isel(tablet=t, replicate=r, sample=slice(0, int(n[t, r])))


def loading_unloading_split(curve) -> int:
    """Index of the peak upper punch stress of one compaction (the first if several): the
    loading part is ``[: i + 1]``, the unloading part ``[i:]``. ``curve`` is a Dataset or a
    mapping with ``sigma_top``; NaN padding is ignored."""
    s = np.asarray(curve["sigma_top"], float)
    if not np.isfinite(s).any():
        raise UserError("compaction: no finite sigma_top")
    return int(np.nanargmax(s))


def out_of_die_density(ds: xr.Dataset) -> xr.DataArray:
    """Out-of-die relative density of each tablet,
    ``mass / (true_density pi (out_diameter/2)^2 out_height)`` (NaN for a missing one)."""
    rho = ds["mass"] / (float(ds.attrs["true_density"]) * math.pi
                        * (ds["out_diameter"] / 2) ** 2 * ds["out_height"])
    return rho.rename("rho_out").assign_attrs(units="1",
                                              long_name="out-of-die relative density")
