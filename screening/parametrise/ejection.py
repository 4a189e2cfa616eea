"""Wall friction from the ejection force (issue 15): the friction signal of double-ended data.

A double-ended press with its sensor at the tablet's mid-height records equal punch
stresses, so its compaction curves carry no friction signal (docs/parametrise.md). The
ejection force does: after unloading the tablet holds a residual radial stress
``sigma_r,res`` on the die wall, and pushing it out the lower punch has to overcome the
wall friction on it.

* **simple** (per tablet, :func:`simple_friction`): Coulomb at the start of ejection,
  ``F_ej = mu sigma_r,res pi D h`` with ``sigma_r,res`` the sensor's reading and ``h`` the
  punch gap at the end of unloading (:func:`residual_state`), so ``mu = sum F_ej / sum
  (sigma_r,res pi D h)`` over the tablet's replicates. It misses that the push raises
  the radial stress (Poisson; the FE ejection of a frictionless compaction is 2-12 % above
  Coulomb for mu 0.1-0.5, docs/notes/ejection.md) and that the sensor reads one height of
  a residual stress that varies over the wall, so it reads high.
* **column** (:func:`refine`, the default where the data have ejection forces): the
  simple estimate divided by the amplification ``kappa = F / (mu sigma_r,res pi D h)``
  of the 1-D column model's compaction and ejection (:mod:`solver.reduced.column`,
  within about 1 % of the FEM's peak force for the same card, milliseconds a run) of the
  card parametrised with that mu, per tablet, ``kappa`` from the model's own sensor
  reading. The card depends on mu (point A is friction-corrected), so this is a fixed
  point, ``mu_(k+1) = mean(mu_simple / kappa(mu_k))``, converged in 2-3 iterations
  (``kappa`` is evaluated at ``max(mu_k, MU_PROBE)``, so that a frictionless data set
  converges to ~0). Why the amplification and not the mu for which the column's force
  equals the measured one: the parametrised card's residual radial stress is a small
  difference of two large stresses (the radial stress at A less the elastic release) and
  comes out 6-11 % below the data's, which that match turns into a friction 11 % high,
  no better than the simple estimate (measured in docs/notes/ejection.md); the
  amplification takes the residual stress from the data and only its relation to the
  force from the model.
* **fem**: the same with the amplification of one standard FEM run (all tablets, one
  loading) of the card, about 30 s on a busy 2-core machine. It sees what the 1-D column
  cannot: in the 2-D tablet the wall's residual stress is lowest at mid-height, where the
  sensor is (the FE sensor reads 5-20 % below the wall's mean on the virtual press), but
  it relies on the card's 2-D residual field, which the parametrisation constrains
  poorly (starch: 12 % low); measured, not the default.

**The sensor sweep** (the default basis where the data carry the die-wall sensor during
ejection, ``eject_sigma_r``): as the lower punch pushes the tablet up, the fixed sensor
reads the wall pressure of every height of the side that slides past it, from the
height it faced at the end of unloading down to the lower face (a double-ended press's
sensor at mid-height sweeps the lower half). Over that travel, while the tablet is wholly
in the die and sliding (from the static peak on), the same estimate reads
``mu = int F ds / (pi D int sigma_s h ds)`` (:func:`sweep_integrals`, over the travel
:func:`sweep_end`), with the pressure of half the wall instead of one point's: in a
blend the point reading depends on the grain at the sensor (the residual-state basis
misses the virtual press's friction by up to +46 % on the library's DCPD-starch blends),
the swept one on half the wall's. The push's Poisson rise is in both ``F`` and
``sigma_s`` (they are read together); the refinement divides by the model's ratio of the
same sweep estimate to its own friction (``kappa``: the lower half of a pushed tablet
carries less wall pressure than the whole wall). The default on this basis is the FEM's
kappa (1.02-1.21 on the library): the column's (0.98-0.99) does not have the 2-D wall
profile (docs/notes/ejection.md, "The sensor sweep"). Sum over the replicates as above.
The card records the basis (``ejection_basis``: ``sweep`` or ``residual``).

The card carries the simple and the refined value (``wall_friction_ejection_simple``,
``wall_friction_ejection``), the refined value's standard error from the fill-to-fill
scatter (``wall_friction_ejection_se``: :func:`friction_standard_error`, scaled by the
refinement's ratio), the per-tablet values in its report (``mu_ejection``,
``mu_ejection_<model>``, ``kappa_<model>``) and the iterations.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import numpy as np
import xarray as xr

from screening.cards.card import card_table
from screening.data.dataset import EJECTION_SENSOR
from solver.die.friction import MAX_FRICTION
from solver.die.press import Press, Scene
from solver.schema import STAGE_EJECT, STAGE_UNLOAD
from solver.simulate import simulate

RESIDUAL_FRACTION = 0.02  # samples after A below this fraction of the peak: residual state
MU_PROBE = 0.01           # smallest friction at which the column's S = F / mu is evaluated
TOLERANCE = 1e-3          # relative change of mu that ends the fixed point
MAX_ITERATIONS = 12
EJECTION_MODELS = ("column", "fem", "simple")
SLIDING_FRACTION = 0.9  # the sweep starts where the force first reaches this share of its peak
SWEEP_END = 0.9         # ... and ends at this share of the travel to uncover the sensor or exit
SWEEP_INCREMENTS = 100  # the column's ejection increments for its sweep


def has_ejection(ds: xr.Dataset) -> bool:
    """Whether the data set carries a peak ejection force for some compaction."""
    return "F_ejection_max" in ds and bool(np.isfinite(ds["F_ejection_max"].values).any())


def has_sensor_sweep(ds: xr.Dataset) -> bool:
    """Whether the data set carries the die-wall sensor during ejection (``eject_sigma_r``)."""
    return (EJECTION_SENSOR in ds and "eject_travel" in ds
            and bool(np.isfinite(ds[EJECTION_SENSOR].values).any()))


def basis(ds: xr.Dataset) -> str:
    """``sweep`` where the data carry the sensor during ejection, else ``residual``."""
    return "sweep" if has_sensor_sweep(ds) else "residual"


def sweep_integrals(travel, force, sensor, height, die_diameter: float,
                    s_end: float) -> tuple[float, float]:
    """``(int F ds, pi D int sigma_s h ds)`` (N m, N m) of one ejection curve over the
    sweep: from the first sample at which the force reaches :data:`SLIDING_FRACTION` of
    its peak before ``s_end`` (m of travel: the sensor uncovered or the exit reached) to
    ``s_end`` exactly (NaN-padding dropped). ``height``: the tablet's height (m), a number
    or per sample. NaN, NaN when fewer than 2 samples lie before ``s_end``.

    The rule of each integrand follows what its samples are. The force is the load
    cell's at each sample: linear between samples. The sensor's sample ``k`` is its mean
    over the travel ``(s_(k-1), s_k]`` since the sample before (the FEM's
    ``sigma_r_swept``: the wall pressure of the side that slid past in that increment; a
    press sampled much faster than the travel changes reads the same): a step. Both are
    cut at ``s_end`` inside the increment that straddles it. A trapezoid over the samples
    before ``s_end`` would end the sweep at the last of them, wherever the increments
    fall (0.65 of the window on the virtual press's densest MCC tablet, 0.85 on a blend
    pushed in many small increments), and give each increment's mean half the weight of
    its neighbour's: the data and the card's FEM (:func:`model_ejection`) would
    integrate different parts of the wall (docs/notes/ejection.md, "The sweep's
    quadrature")."""
    tr, f, sr = (np.asarray(v, float) for v in (travel, force, sensor))
    h = np.broadcast_to(np.asarray(height, float), tr.shape)
    ok = np.isfinite(tr) & np.isfinite(f) & np.isfinite(sr) & np.isfinite(h)
    tr, f, sr, h = tr[ok], f[ok], sr[ok], h[ok]
    before = int(np.count_nonzero(tr <= s_end))
    if before < 2:
        return math.nan, math.nan
    f_in = f[:before]
    # a tablet that slides out freely (no force above the load cell's noise) starts at once
    start = int(np.argmax(f_in >= SLIDING_FRACTION * f_in.max())) if f_in.max() > 0 else 0
    stop = min(before + 1, tr.size)  # through the sample whose increment straddles s_end
    tr, f, sr, h = tr[start:stop], f[start:stop], sr[start:stop], h[start:stop]
    a, b = tr[0], min(s_end, tr[-1])
    if tr.size < 2 or b <= a:
        return math.nan, math.nan
    lo, hi = np.clip(tr[:-1], a, b), np.clip(tr[1:], a, b)
    width = hi - lo
    seg = np.diff(tr)
    slope = np.divide(np.diff(f), seg, out=np.zeros_like(seg), where=seg > 0)
    f_lo = f[:-1] + slope * (lo - tr[:-1])
    f_hi = f[:-1] + slope * (hi - tr[:-1])
    # the load cell reads compression: noise about zero is no friction, not a negative one
    return (max(float(np.sum(0.5 * (f_lo + f_hi) * width)), 0.0),
            float(math.pi * die_diameter * np.sum(sr[1:] * h[1:] * width)))


def sweep_end(height: float, fill_height: float, sensor_height: float,
              double_ended: bool, fraction: float = SWEEP_END) -> float:
    """The travel (m) over which the sweep holds: ``fraction`` (:data:`SWEEP_END`) of the
    smaller of the travel that uncovers the sensor (the lower face passes it: ``h / 2``
    double-ended, where the sensor faces mid-height; ``sensor_height`` single-ended, the
    lower punch at 0) and the travel at which the top reaches the die top (a die filled
    level with its top: ``(h0 - h) / 2`` double-ended, ``h0 - h`` single-ended)."""
    cover = 0.5 * height if double_ended else sensor_height
    exit_ = 0.5 * (fill_height - height) if double_ended else fill_height - height
    return fraction * max(min(cover, exit_), 0.0)


def sweep_friction(ds: xr.Dataset, per_tablet: bool = False,
                   fraction: float = SWEEP_END) -> np.ndarray:
    """The sensor-sweep estimate (module notes) per compaction on (tablet, replicate),
    or per tablet from the replicates' sums (``sum int F ds / sum pi D int sigma_s h
    ds`` over the replicates whose swept pressure is compressive); NaN where the data
    have no sweep. ``fraction``: the share of the sweep's travel used (:func:`sweep_end`)."""
    return _estimate(*_sweep_terms(ds, fraction), per_tablet, zero_ok=True)


def _estimate(num, den, ok, per_tablet: bool, zero_ok: bool) -> np.ndarray:
    """``num / den`` per compaction (NaN where ``den`` is not positive), or per tablet
    the ratio of the replicates' sums where ``ok`` (:func:`_replicate_ratio`)."""
    if per_tablet:
        return _replicate_ratio(num, den, ok, zero_ok)
    with np.errstate(invalid="ignore", divide="ignore"):
        mu = num / den
    return np.where(np.isfinite(mu) & (den > 0), mu, np.nan)


def _sweep_terms(ds: xr.Dataset,
                 fraction: float = SWEEP_END) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(int F ds, pi D int sigma_s h ds, usable)`` per compaction on (tablet,
    replicate) (:func:`sweep_integrals`); NaN where the data have no sweep."""
    nt, nr = ds.sizes["tablet"], ds.sizes["replicate"]
    num, den = np.full((nt, nr), np.nan), np.full((nt, nr), np.nan)
    if has_sensor_sweep(ds):
        _, h_res = residual_state(ds)
        D = float(ds.attrs["die_diameter"])
        double = bool(int(ds.attrs.get("double_ended", 1)))
        zs = float(ds.attrs["sensor_height"])
        tr, F, sr = (ds[k].values for k in ("eject_travel", "eject_force", EJECTION_SENSOR))
        gap = ds["height"].values
        for i in range(nt):
            for j in range(nr):
                if not np.isfinite(h_res[i, j]):
                    continue
                # the fill height: the data set's, else the gap where the punches first
                # touched the powder
                h0 = float(ds.attrs.get("fill_height", np.nanmax(gap[i, j])))
                num[i, j], den[i, j] = sweep_integrals(
                    tr[i, j], F[i, j], sr[i, j], h_res[i, j], D,
                    sweep_end(h_res[i, j], h0, zs, double, fraction))
    return num, den, np.isfinite(num) & np.isfinite(den) & (den > 0)


def _replicate_ratio(num: np.ndarray, den: np.ndarray, ok: np.ndarray,
                     zero_ok: bool) -> np.ndarray:
    """Per tablet ``sum num / sum den`` over the replicates where ``ok`` (both on
    (tablet, replicate)); NaN for a tablet with none, or whose ratio is not positive
    (``zero_ok``: not negative)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        mu = np.where(ok, num, 0.0).sum(axis=1) / np.where(ok, den, 0.0).sum(axis=1)
    keep = (mu >= 0) if zero_ok else (mu > 0)
    return np.where(ok.any(axis=1) & keep & np.isfinite(mu), mu, np.nan)


def residual_state(ds: xr.Dataset) -> tuple[np.ndarray, np.ndarray]:
    """The residual radial stress at the sensor (Pa) and the punch gap (m) after unloading,
    per compaction on (tablet, replicate): the medians over the samples after the peak
    mean punch stress at which it has fallen below :data:`RESIDUAL_FRACTION` of the peak
    (the last sample if none). NaN for a missing compaction."""
    top, bot, sr, h = (ds[k].values for k in ("sigma_top", "sigma_bottom", "sigma_r",
                                              "height"))
    nt, nr = top.shape[:2]
    s_res, h_res = np.full((nt, nr), np.nan), np.full((nt, nr), np.nan)
    for i in range(nt):
        for j in range(nr):
            sz = 0.5 * (top[i, j] + bot[i, j])
            ok = np.flatnonzero(np.isfinite(sz) & np.isfinite(sr[i, j]) & np.isfinite(h[i, j]))
            if ok.size < 3:
                continue
            a = ok[int(np.argmax(sz[ok]))]
            after = ok[ok > a]
            rest = after[sz[after] <= RESIDUAL_FRACTION * sz[a]]
            if rest.size == 0:
                rest = ok[-1:]
            s_res[i, j] = float(np.median(sr[i, j][rest]))
            h_res[i, j] = float(np.median(h[i, j][rest]))
    return s_res, h_res


def simple_friction(ds: xr.Dataset, per_tablet: bool = False) -> np.ndarray:
    """The unrefined estimate of the data set's :func:`basis`: the sensor sweep
    (:func:`sweep_friction`) where the data carry it, else the residual state
    (:func:`residual_friction`)."""
    if has_sensor_sweep(ds):
        return sweep_friction(ds, per_tablet)
    return residual_friction(ds, per_tablet)


def friction_standard_error(ds: xr.Dataset) -> float:
    """The standard error (1, absolute) of the unrefined estimate's tablet mean
    (:func:`simple_friction`, per tablet, averaged), from the fill-to-fill scatter: the
    jackknife over the replicates, ``sqrt((n - 1) / n sum (mu_(-j) - mean)^2)`` with
    ``mu_(-j)`` the estimate without replicate ``j``. One fill serves all tablets (the
    replicates are the independent draws), and the estimate is a ratio of sums, whose
    jackknife is the standard error estimate. A heterogeneous blend's sweep reads the
    grains of half one wall column, so it scatters by some 10 % from compaction to
    compaction (the library's MCC25-DCPD50-STA25: 0.86-1.55 of the truth over its 60;
    its fills' sums 6.5 %; a pure powder's compactions 4-5 %). NaN with fewer than 3
    replicates that give an estimate."""
    if has_sensor_sweep(ds):
        (num, den, ok), zero_ok = _sweep_terms(ds), True
    elif has_ejection(ds):
        (num, den, ok), zero_ok = _residual_terms(ds), False
    else:
        return math.nan
    nr = num.shape[1]
    loo = []
    for j in range(nr):
        keep = np.arange(nr) != j
        v = _replicate_ratio(num[:, keep], den[:, keep], ok[:, keep], zero_ok)
        if np.isfinite(v).any():
            loo.append(float(np.nanmean(v)))
    if len(loo) < 3:
        return math.nan
    loo = np.asarray(loo)
    n = loo.size
    return float(math.sqrt((n - 1) / n * np.sum((loo - loo.mean()) ** 2)))


def residual_friction(ds: xr.Dataset, per_tablet: bool = False) -> np.ndarray:
    """Coulomb's estimate ``mu = F_ej / (sigma_r,res pi D h)`` per compaction on
    (tablet, replicate), NaN where there is no ejection force or no residual radial
    stress; with ``per_tablet``, per tablet from the replicates' sums, ``sum F_ej / sum
    (sigma_r,res pi D h)`` over the replicates whose sensor reads a compressive residual
    stress: the sensor reads one point, whose residual stress in a blend depends on the
    grains that sit there (0.4-12 MPa over the replicates of MCC50-STA50's lowest tablet,
    down to -10 MPa in an MCC-API blend), and the mean of the ratios would be ruled by the
    smallest readings."""
    nt, nr = ds.sizes["tablet"], ds.sizes["replicate"]
    if not has_ejection(ds):
        return np.full(nt if per_tablet else (nt, nr), np.nan)
    return _estimate(*_residual_terms(ds), per_tablet, zero_ok=False)


def _residual_terms(ds: xr.Dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(F_ej, sigma_r,res pi D h, usable)`` per compaction on (tablet, replicate): a
    sensor left in tension (a grain of a blend) reads no wall pressure; Coulomb needs
    compression, and in a sum it would cancel the others' readings."""
    s_res, h_res = residual_state(ds)
    F = ds["F_ejection_max"].values.astype(float)
    wall = s_res * math.pi * float(ds.attrs["die_diameter"]) * h_res
    return F, wall, np.isfinite(F) & np.isfinite(wall) & (wall > 0)


def _tablet_mean(v: np.ndarray) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(v, axis=1)


def _press(ds: xr.Dataset, card: xr.Dataset, mass: float, mu: float) -> Press:
    """The data set's press with the fill height that holds ``mass`` at the card's fill
    density (single-ended: the data set's sensor)."""
    D = float(ds.attrs["die_diameter"])
    double = bool(int(ds.attrs.get("double_ended", 1)))
    h0 = mass / (float(ds.attrs["true_density"]) * float(card.attrs["fill_density"])
                 * math.pi * D**2 / 4)
    return Press(die_diameter=D, fill_height=float(h0), double_ended=double,
                 sensor_height=None if double else min(float(ds.attrs["sensor_height"]),
                                                       float(h0)),
                 friction=float(mu))


def _ejection_of(r: xr.Dataset, press: Press,
                 fraction: float = SWEEP_END) -> tuple[float, float, float, float]:
    """Peak ejection force (N), residual sensor stress (Pa) and height (m) after
    unloading of one simulation, and its sensor-sweep estimate of the friction
    (:func:`sweep_integrals`: the FEM's ``sigma_r_swept``, the column's sensor, sampled
    finely; over ``fraction`` of the sweep's travel); NaN when it was not ejected."""
    stage = r["stage"].values
    ej = stage == STAGE_EJECT
    if not ej.any():
        return math.nan, math.nan, math.nan, math.nan
    last = np.flatnonzero(stage == STAGE_UNLOAD)[-1]
    h = float(r["height"].values[last])
    sensor = r["sigma_r_swept"] if "sigma_r_swept" in r else r["sigma_r"]
    zs = float(r.attrs.get("sensor_height", press.sensor_height or 0.5 * press.fill_height))
    num, den = sweep_integrals(r["eject_travel"].values[ej], r["eject_force"].values[ej],
                               sensor.values[ej], h, press.die_diameter,
                               sweep_end(h, press.fill_height, zs, press.double_ended,
                                         fraction))
    with np.errstate(invalid="ignore", divide="ignore"):
        mu_sweep = num / den if den > 0 else math.nan
    return (float(np.nanmax(r["eject_force"].values[ej])), float(r["sigma_r"].values[last]),
            h, mu_sweep)


def model_ejection(card: xr.Dataset, ds: xr.Dataset, rho_m_A: np.ndarray, mu: float,
                   model: str = "column", tablets=None, basis_: str = "residual",
                   sweep_fractions=()) -> dict[str, np.ndarray]:
    """The compaction and ejection of ``card`` with wall friction ``mu`` for each tablet
    of ``ds``, to its mean peak in-die density ``rho_m_A``, on the data set's press: the
    column per tablet (fill height holding the tablet's mean mass at the card's fill
    density) or one standard FEM run for all (the data set's mean mass). Returns per
    tablet the peak ejection force ``F`` (N), the residual radial stress at the sensor
    ``sigma_r_res`` (Pa), the height ``h_res`` (m) after unloading, the model's sweep
    estimate ``mu_sweep`` and the amplification ``kappa``: ``F / (mu sigma_r_res pi D
    h_res)`` on the ``residual`` basis, ``mu_sweep / mu`` on the ``sweep`` basis (NaN
    where the model stopped early). ``sweep_fractions``: also the model's sweep estimate
    over each of these shares of the sweep's travel (``mu_sweep_<fraction>``, the same
    runs; :func:`sweep_end`)."""
    table = card_table(card)
    rho0 = float(card.attrs["fill_density"])
    mass = _tablet_mean(ds["mass"].values.astype(float))
    nt = len(rho_m_A)
    idx = [i for i in (range(nt) if tablets is None else tablets)
           if np.isfinite(rho_m_A[i]) and np.isfinite(mass[i]) and rho0 < rho_m_A[i] < 1]
    keys = ("F", "sigma_r_res", "h_res", "mu_sweep")
    shares = tuple(f"mu_sweep_{f:g}" for f in sweep_fractions)
    out = {k: np.full(nt, np.nan) for k in keys + shares}

    def record(i, r, press):
        for k, v in zip(keys, _ejection_of(r, press), strict=True):
            out[k][i] = v
        for f in sweep_fractions:
            out[f"mu_sweep_{f:g}"][i] = _ejection_of(r, press, f)[3]

    if model == "fem" and idx:
        press = _press(ds, card, float(np.nanmean(mass[idx])), mu)
        runs = simulate(table, rho0, press, Scene(outputs="ejection"),
                        to_density=[float(rho_m_A[i]) for i in idx], model="fem",
                        mesh="standard", eject=True)
        for i, r in zip(idx, runs, strict=True):
            record(i, r, press)
    else:
        for i in idx:
            press = _press(ds, card, float(mass[i]), mu)
            r = simulate(table, rho0, press, Scene(outputs="wall"),
                         to_density=float(rho_m_A[i]), model="column", eject=True,
                         eject_increments=SWEEP_INCREMENTS)
            record(i, r, press)
    D = float(ds.attrs["die_diameter"])
    with np.errstate(invalid="ignore", divide="ignore"):
        if basis_ == "sweep":
            out["kappa"] = out["mu_sweep"] / mu
        else:
            out["kappa"] = out["F"] / (mu * out["sigma_r_res"] * math.pi * D * out["h_res"])
    return out


def refine(ds: xr.Dataset, card_for: Callable[[float], xr.Dataset], mu_simple: np.ndarray,
           rho_m_A: np.ndarray, model: str = "column") -> dict:
    """The fixed point of the module notes: ``mu_(k+1) = mean over the tablets of
    mu_simple / kappa``, ``kappa`` the amplification of the model's ejection
    (:func:`model_ejection`) of ``card_for(mu_k)``, the data set parametrised with
    ``mu_k``; from ``mu_0 = mean(mu_simple)`` (the tablets' simple estimates). The FEM
    is run once (kappa hardly depends on mu: 1.9 % between mu 0.1 and 0.2 on the column,
    docs/notes/ejection.md). Returns ``mu``, the per-tablet ``mu_tablet``, the card
    parametrised with ``mu``, ``history`` of mu, ``iterations``, ``converged`` and the
    last model run (``model_run``: F, sigma_r_res, h_res, kappa per tablet)."""
    mu_simple = np.asarray(mu_simple, float)
    use = np.flatnonzero(np.isfinite(mu_simple) & np.isfinite(rho_m_A))
    mu = float(np.clip(np.nanmean(mu_simple[use]), 0.0, MAX_FRICTION)) if use.size else 0.0
    history = [mu]
    converged = False
    run, mu_t, probe = None, np.full(mu_simple.size, np.nan), MU_PROBE
    for _ in range(1 if model == "fem" else MAX_ITERATIONS):
        probe = max(mu, MU_PROBE)
        run = model_ejection(card_for(mu), ds, rho_m_A, probe, model, tablets=use,
                             basis_=basis(ds))
        with np.errstate(invalid="ignore", divide="ignore"):
            mu_t = np.where(run["kappa"] > 0, mu_simple / run["kappa"], np.nan)
        if not np.isfinite(mu_t).any():
            break
        new = float(np.clip(np.nanmean(mu_t), 0.0, MAX_FRICTION))
        history.append(new)
        converged = abs(new - mu) <= TOLERANCE * max(new, MU_PROBE)
        mu = new
        if converged:
            break
    # the other refinement, for comparison: the mu at which the model's force itself
    # equals the measured one (F proportional to mu), which inherits the card's residual
    # stress (module notes)
    F_meas = _tablet_mean(ds["F_ejection_max"].values.astype(float))
    with np.errstate(invalid="ignore", divide="ignore"):
        match = F_meas * probe / run["F"] if run is not None else mu_t * np.nan
    return {"mu": mu, "mu_tablet": mu_t, "card": card_for(mu), "history": history,
            "iterations": len(history) - 1, "converged": converged or model == "fem",
            "model_run": run, "mu_force_match": match}
