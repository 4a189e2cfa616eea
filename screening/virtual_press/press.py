"""The virtual press: synthetic compaction data sets from ground-truth materials.

No laboratory data come with the project, so validation runs the pipeline on data made
here: the ground-truth cards of :mod:`screening.virtual_press.ground_truth` compacted with
the project's axisymmetric FEM (:func:`solver.fem.compact_fem`) in the paper's press,
with replicate scatter, written as data sets (:mod:`screening.data.dataset`); blends are
heterogeneous FE meshes (:mod:`screening.virtual_press.blend`).

The press (paper section 2.2)
-----------------------------
Double-ended compaction in an 11.28 mm die, punches centred on the die-wall radial
pressure sensor (so it reads the tablet's mid-height; ``sensor_height`` is the die centre
above the lower punch face at fill, ``fill_height / 2``, as in :mod:`solver.reduced.column`), a
V-shaped profile at 0.2 mm/s per punch, a lubricated die (Coulomb friction of the ground
truth, :func:`screening.virtual_press.ground_truth.ground_truth`). The fill height is
chosen so that a tablet at rho_m = 0.8 is 3.5 mm thick (:data:`TABLET_HEIGHT_AT_08`):
2.9-4.8 mm tablets.

Tablets
-------
A pilot compaction (nominal fill, no scatter, coarse mesh) to the press limit
:data:`P_MAX` (250 MPa, well inside the 80 kN load cell: 800 MPa on this die; the upper
end the paper's curves reach) gives the loading curve rho_m(sigma_z). The highest target
is the in-die density at 95 % of ``P_MAX`` (room for the replicates' scatter); the lowest
is the first density at which the tablet is cohesive, i.e. its diametral tensile strength
(ground truth at the estimated out-of-die density ``rho_m / (1 + ER)``, ER the pilot's
elastic recovery) reaches :data:`COHESIVE_STRENGTH`
(0.15 MPa), and not below the density at :data:`P_MIN` (20 MPa). The ``tablets`` targets
are spaced evenly in rho_m between the two, rounded to 0.001. The press sets the punch
gap of each target from the *nominal* fill (``target`` is the nominal in-die density);
a replicate whose fill is denser than nominal reaches a slightly higher density, as on
a real press. One loading run per replicate serves all its tablets (``compact_fem``
with a list of densities, each unloading branching from the loading). A fill the FEM
cannot press (a blend whose soft component reaches full density locally) is discarded
and a new one drawn, up to :data:`MAX_ATTEMPTS` times (``redrawn_fills`` attribute); a
compaction still failing then is left out: NaN curve and tablet values, its FE status in
the provenance (``fem_status``), counted in the ``failed_compactions`` attribute. The
press unloads to zero punch force (``compact_fem(released_fraction=0)``): an unloading
that stalls on a plateau of small punch stress, which a card's simulation counts as
released, is a fill it cannot press, as when its library was pressed.

Replicates (the paper's mean pairwise L1 between replicates: 1.85 %)
---------------------------------------------------------------------
Each replicate has a new random microstructure (new element assignment for a blend and
an independent local fill-density scatter of :data:`LOCAL_SCATTER` per element), a fill
density scatter of :data:`FILL_SCATTER` (1 %, common to the whole fill: it changes the
mass and so the density reached at the set gap), a lubrication scatter of the friction
coefficient (:data:`FRICTION_SCATTER`), a powder-lot hardness scatter: ``pb`` of every
card times ``exp(s N(0,1))``, ``s = `` :data:`HARDNESS_SCATTER` (the knob that sets the
replicate L1; see ``benchmarks/bench_groundtruth.py`` for what it gives), and Gaussian
sensor noise on every recorded sample: 1 N on each punch force, 1 um on the punch gap,
0.02 MPa on the radial pressure. Masses carry 0.1 mg, tablet dimensions 5 um.

Crushing
--------
The fracture forces follow from the ground truth (Eq 3-6 inverted,
:func:`solver.material.strength.fracture_stresses`) at the
tablet's out-of-die (plastic) density: ``F_radial_max = sigma_r^f pi D t / 2``,
``F_axial_max = sigma_z^f pi D^2 / 4`` with ``sigma_r^f = d / (sqrt(13) - 2 tan(b) / 3)``,
``sigma_z^f = d / (1 - tan(b) / 3)``, times ``exp(0.05 N(0,1))``. A tablet is crushed
once: as in the paper, three replicates per density are broken diametrally (replicates
0-2) and three axially (3-5); the others are NaN (with fewer than six replicates the
first half is broken diametrally, the rest axially). For a blend, ``d`` and ``beta`` are
the y0-weighted means of the components' values, each at the blend's relative density
(the FE fields do not separate the components; this is only the crushing truth).

Ejection
--------
After unloading, each tablet is pushed out of the die (``compact_fem(eject=True)``,
:mod:`solver.fem.eject`: the upper punch withdrawn, the lower punch pushes the tablet out
of a die filled level with its top, over a 0.2 mm exit chamfer) with the replicate's
friction. The data set records what the lower punch load cell reads: the ejection curve
``eject_travel``, ``eject_force`` (with 1 um and 1 N noise) and its peak
``F_ejection_max`` (:data:`screening.data.dataset.EJECTION_VARS`; 0 where the noisy curve
of a tablet that slides out freely stays below 0), and what the die-wall sensor reads
while the tablet slides past it, ``eject_sigma_r`` (the FEM's ``sigma_r_swept``: the
wall pressure averaged over the side that passed the sensor in each increment, with the
compaction's radial noise; 0 once the tablet's lower face has passed the sensor). The
ejection noise comes from its own random streams (:data:`EJECT_STREAM`, and
:data:`SENSOR_STREAM` for the sensor, so that adding the sensor changed no force), and
the ejection neither
changes the compaction curves nor the out-of-die tablet (still from the unloaded state,
below): a data set pressed with ``eject=False`` has the same values bit for bit, less the
ejection. An ejection the FEM stops early (a brittle tablet failing in shear as it leaves
the die) keeps its curve and peak when it got past the start of the exit (where the
peak lies); otherwise its peak and curve are NaN; each ejection's FE status is in the
provenance (``eject_status``). Nor is an ejection measured whose FE lower punch force is
tensile beyond the load cell's noise (:data:`EJECT_TENSION`, 1 N: a punch cannot pull),
or whose noisy curve the data-set check would take for one of the wrong sign
(:func:`screening.data.dataset.tensile_ejection`): its peak and curve are NaN and its
``eject_status`` says ``not measured: `` and why (:func:`_ejection_record`).

A tablet whose diametral strength (the ground truth at its out-of-die density) is below
:data:`INTACT_STRENGTH` (0.1 MPa: a 3.5 mm tablet of this die would break under about
6 N) falls apart on ejection or handling, as the pure API of
:mod:`~screening.virtual_press.ground_truth` does at every density: it is not crushed
(both forces NaN; its curve, mass and ejected dimensions are kept). The data set then
says so in its ``crushing_note`` attribute (one line) and in the provenance
(``crushing``), and ``tabletscreen parametrise`` refuses it with that note when no
tablet at all could be crushed. The planned targets of every other formulation start
at the cohesive threshold (0.15 MPa), so none of their tablets falls apart.

The out-of-die dimensions: after unloading in the die the tablet still holds a residual
(mostly radial) stress; ejection releases its elastic volumetric strain ``p / K`` (the
FE fields, K the bulk modulus of each point's card), split between diameter and
thickness as the release of a radial stress would (radial strain e, axial
``-2 nu e / (1 - nu)``). The out-of-die relative density ``mass / (rho_t V)`` of these
dimensions is the tablet's plastic density, at which the crushing forces are taken.

>>> ds = press_formulation({"MCC": 1.0}, tablets=5, replicates=2, mesh="coarse")
>>> dict(ds.sizes)["tablet"], ds.attrs["double_ended"]
(5, 1)
"""
from __future__ import annotations

import json
import math
import time as _time
import zlib

import numpy as np
import xarray as xr

from screening import __version__
from screening.data.dataset import (
    CURVES,
    EJECTION_CURVES,
    EJECTION_SENSOR,
    LONG_NAMES,
    TABLET_VARS,
    UNITS,
    tensile_ejection,
)
from screening.errors import UserError
from screening.io.netcdf import stamp
from screening.virtual_press.blend import (
    DIE_DIAMETER,
    Blend,
    assign_components,
    blend,
    composition_name,
    element_volumes,
    scaled,
)
from screening.virtual_press.ground_truth import TARGETS
from solver.fem import compact_fem, mesh_size
from solver.material.elastic import bulk_modulus
from solver.material.strength import fracture_stresses
from solver.schema import STAGE_EJECT

MPA = 1e6
PUNCH_SPEED = 0.2e-3
TABLET_HEIGHT_AT_08 = 3.5e-3
P_MAX = 250 * MPA
SINGLE_ENDED_SENSOR = 1.5e-3  # m above the fixed lower punch: inside the densest tablet
P_MIN = 20 * MPA
COHESIVE_STRENGTH = 0.15 * MPA
INTACT_STRENGTH = 0.10 * MPA  # below it a tablet falls apart and cannot be crushed

FILL_SCATTER = 0.01
LOCAL_SCATTER = 0.02
FRICTION_SCATTER = 0.03
HARDNESS_SCATTER = 0.01
FORCE_NOISE = 1.0  # N, each punch
EJECT_TENSION = FORCE_NOISE  # N: an FE ejection force below -EJECT_TENSION is no reading
GAP_NOISE = 1e-6  # m
RADIAL_NOISE = 0.02 * MPA  # Pa
MASS_NOISE = 1e-7  # kg
DIMENSION_NOISE = 5e-6  # m
CRUSH_SCATTER = 0.05
EJECT_STREAM = 1  # the ejection noise: its own stream, keyed (seed, composition, 1)
SENSOR_STREAM = 2  # the die-wall sensor's noise during ejection: (seed, composition, 2)
CRUSHED_PER_TEST = 3
MAX_ATTEMPTS = 4  # fills drawn per replicate before a failed FE run is kept
PILOT_MESH = "coarse"  # the pilot only plans the targets
TOP_MARGIN = 0.95  # the highest target is the pilot's density at TOP_MARGIN * P_MAX

def fill_height_for(fill_density: float) -> float:
    """Fill height (m) that makes a tablet at rho_m = 0.8 :data:`TABLET_HEIGHT_AT_08`
    thick."""
    return TABLET_HEIGHT_AT_08 * 0.8 / fill_density


def _strength(bl: Blend, rho) -> tuple[np.ndarray, np.ndarray]:
    """Blend fracture stresses (Pa) at relative density ``rho`` from y0-weighted d, beta."""
    rho = np.asarray(rho, float)
    d = sum(y * t.at(rho)["d"] for y, t in zip(bl.y0, bl.tables, strict=True))
    beta = sum(y * t.at(rho)["beta"] for y, t in zip(bl.y0, bl.tables, strict=True))
    return fracture_stresses(d, beta)


def plan_targets(bl: Blend, tablets: int, *, mesh="coarse", seed: int = 0,
                 p_max: float = P_MAX) -> tuple[np.ndarray, dict]:
    """Nominal in-die target densities from a pilot compaction (see the module notes)."""
    rng = np.random.default_rng(seed)
    vol = element_volumes(mesh)
    card = assign_components(bl.y0, vol, rng)
    fill_e = bl.fill_densities[card]
    h0 = fill_height_for(bl.fill_density)
    res = compact_fem(list(bl.tables), fill_e, card=card, to_pressure=p_max,
                      friction=bl.friction, double_ended=True, mesh=mesh, fill_height=h0,
                      die_diameter=DIE_DIAMETER, punch_speed=PUNCH_SPEED,
                      released_fraction=0.0)
    if res.attrs["status"] != "ok":
        raise UserError(f"virtual press: the pilot compaction of {bl.composition} failed: "
                        f"{res.attrs['status']}")
    load = res["stage"].values == 0
    rho_m = res["rho_m"].values[load]
    sig = res["sigma_top"].values[load]
    rho_out = _mean_field_density(res)
    recovery = float(rho_m[-1]) / rho_out - 1.0
    rho_hi = float(np.interp(TOP_MARGIN * p_max, sig, rho_m))
    sr, _ = _strength(bl, rho_m / (1.0 + recovery))
    cohesive = np.nonzero((sr >= COHESIVE_STRENGTH) & (sig >= P_MIN))[0]
    rho_lo = float(rho_m[cohesive[0]]) if cohesive.size else float(np.interp(P_MIN, sig, rho_m))
    if rho_lo >= rho_hi - 0.01 * tablets:
        rho_lo = rho_hi - 0.01 * tablets
    targets = np.round(np.linspace(rho_lo, rho_hi, tablets), 3)
    info = {"pilot_rho_m_at_p_max": float(rho_m[-1]), "highest_rho_m": rho_hi,
            "pilot_recovery": recovery, "cohesive": bool(cohesive.size),
            "lowest_cohesive_rho_m": rho_lo, "p_max_Pa": p_max, "p_min_Pa": P_MIN,
            "cohesive_strength_Pa": COHESIVE_STRENGTH}
    return targets, info


def _grid_weights(res: xr.Dataset) -> np.ndarray:
    """Weights of the (z_hat, r_hat) field grid: the initial volume each node stands for
    (uniform in z_hat, ring areas in r_hat)."""
    r = res["r_hat"].values
    edges = np.clip(np.concatenate([[r[0]], 0.5 * (r[1:] + r[:-1]), [r[-1]]]), 0.0, None)
    wr = edges[1:] ** 2 - edges[:-1] ** 2
    wz = np.ones(res.sizes["z_hat"])
    wz[[0, -1]] = 0.5
    return np.outer(wz, wr)


def _grid_cards(res: xr.Dataset, card, mesh, double_ended: bool = True) -> np.ndarray:
    """The element (hence card index) each field-grid node lies in, on the logical grid
    of the modelled part: the upper half when double-ended (the field grid covers the
    mirrored whole tablet), the whole height when single-ended."""
    nr, nz = mesh_size(mesh)
    z = res["z_hat"].values
    zl = np.abs(2 * z - 1) if double_ended else z
    iz = np.minimum((zl * nz).astype(int), nz - 1)
    ir = np.minimum((res["r_hat"].values * nr).astype(int), nr - 1)
    return np.asarray(card)[iz[:, None] * nr + ir[None, :]]


def _mean_field_density(res: xr.Dataset) -> float:
    """Initial-volume-weighted mean of the plastic density field after the last stage."""
    w = _grid_weights(res)
    return float(np.sum(w * res["rho"].isel(field_stage=-1).values) / w.sum())


def _out_of_die(res: xr.Dataset, bl: Blend, card, mesh, solid_volume: float,
                double_ended: bool = True):
    """Plastic density and dimensions (m) of the ejected, stress-free tablet.

    The elastic volumetric strain ``p / K`` left after unloading (K the bulk modulus
    of the card at the local density) is released; the volume grows by the weighted
    mean of ``exp(p / K)``, split between radius (e) and thickness (``-2 nu e / (1 - nu)``)
    as the release of a radial stress would.
    """
    f = res.isel(field_stage=-1)
    p = f["p"].values
    rho = f["rho"].values
    cards = _grid_cards(res, card, mesh, double_ended)
    E = np.empty_like(rho)
    nu = np.empty_like(rho)
    for i, t in enumerate(bl.tables):
        sel = cards == i
        if sel.any():
            at = t.at(rho[sel])
            E[sel], nu[sel] = at["E"], at["nu"]
    K = bulk_modulus(E, nu)
    w = _grid_weights(res)
    grow = float(np.sum(w * np.exp(p / K)) / w.sum())
    nu_m = float(np.sum(w * nu) / w.sum())
    k = 2 * nu_m / (1 - nu_m)
    gap_end = float(res["height"].values[-1])
    area = np.pi * DIE_DIAMETER**2 / 4
    v_out = area * gap_end * grow
    e_r = (grow - 1.0) / (2.0 - k)
    t_out = gap_end * (1 - k * e_r)
    d_out = math.sqrt(4 * v_out / (np.pi * t_out))
    return solid_volume / v_out, t_out, d_out


def _one_replicate(bl: Blend, targets, rng, *, mesh, assignment, h0, hardness, friction,
                   max_wall_time, double_ended=True, eject=True):
    """Run one fill; returns the FE results per target and the fill's masses etc."""
    halves = 2.0 if double_ended else 1.0  # the FE model is the upper half when double-ended
    vol = element_volumes(mesh, height=h0 / halves)
    card = assign_components(bl.y0, vol, rng, assignment)
    fill_factor = 1.0 + FILL_SCATTER * rng.standard_normal()
    local = 1.0 + LOCAL_SCATTER * rng.standard_normal(vol.size)
    fill_e = np.clip(bl.fill_densities[card] * fill_factor * local, 0.05, 0.95)
    pb_factor = np.exp(hardness * rng.standard_normal())
    tables = [scaled(t, pb_factor) for t in bl.tables]
    mu = friction * np.exp(FRICTION_SCATTER * rng.standard_normal())
    rho0 = float(np.sum(fill_e * vol) / vol.sum())
    solid_volume = halves * float(np.sum(fill_e * vol))  # m3
    mass = halves * float(np.sum(fill_e * bl.true_densities[card] * vol))
    area = np.pi * DIE_DIAMETER**2 / 4
    mass_nominal = bl.true_density * bl.fill_density * area * h0
    gaps = mass_nominal / (bl.true_density * area * np.asarray(targets))
    to_density = np.minimum(rho0 * h0 / gaps, 0.995)
    res = compact_fem(tables, fill_e, card=card, to_density=list(to_density), friction=mu,
                      double_ended=double_ended, mesh=mesh, fill_height=h0,
                      die_diameter=DIE_DIAMETER, punch_speed=PUNCH_SPEED,
                      sensor_height=None if double_ended else SINGLE_ENDED_SENSOR,
                      max_wall_time=max_wall_time, eject=eject, released_fraction=0.0)
    y_actual = np.bincount(card, weights=vol, minlength=len(bl.y0)) / vol.sum()
    return res, dict(mass=mass, solid_volume=solid_volume, rho0=rho0, pb_factor=pb_factor,
                     card=card,
                     friction=mu, fill_factor=fill_factor, y_actual=y_actual)


def _split_ejection(r: xr.Dataset) -> tuple[xr.Dataset, xr.Dataset | None]:
    """One FE result as its compaction (loading and unloading steps, their field stages:
    what it was before the ejection was simulated) and its ejection steps (None when it
    was not ejected)."""
    stage = r["stage"].values
    ej = stage == STAGE_EJECT
    if not ej.any():
        return r, None
    comp = r.isel(step=np.flatnonzero(~ej))
    comp = comp.sel(field_stage=[s for s in comp["field_stage"].values if s != "eject"])
    # a new dict: isel shares the attributes with r, so setting one would set the
    # ejection's status too (which then always read "ok")
    comp.attrs = {**r.attrs, "status": "ok"}  # the ejection runs only after an ok unloading
    return comp, r.isel(step=np.flatnonzero(ej))


def _ejection_peak(ej: xr.Dataset, gap: float, h0: float, double_ended: bool) -> bool:
    """Whether the ejection ``ej`` holds its peak force: it finished, or it got past the
    start of the exit (the tablet's top at the die top) before it stopped."""
    if ej.attrs["status"] == "ok":
        return True
    to_exit = (h0 - gap) / 2 if double_ended else h0 - gap
    return bool(np.nanmax(ej["eject_travel"].values) >= to_exit)


def _ejection_record(ej: xr.Dataset, gap: float, h0: float, double_ended: bool,
                     noise: float, rng_eject, rng_sensor):
    """One compaction's ejection ``ej`` (its FE steps) as the press records it:
    ``(status, curve, peak)``, ``curve`` the noisy ``(eject_travel (m), eject_force (N),
    eject_sigma_r (Pa))`` and ``peak`` the load cell's (N, not below 0), or ``None`` and
    NaN when it is no measurement; ``status`` the FE status, or why it is not measured.
    Not measured: an ejection stopped before the exit began (:func:`_ejection_peak`), one
    whose FE lower punch force is tensile beyond the load cell's noise
    (:data:`EJECT_TENSION`: a punch cannot pull), and one whose noisy curve the data-set
    check would take for a sign error (:func:`screening.data.dataset.tensile_ejection`).
    The noise is drawn from ``rng_eject``, ``rng_sensor`` (``noise``: 1 or 0) in every case,
    so that no other compaction's changes."""
    m = ej.sizes["step"]
    fe = ej["eject_force"].values
    f = fe + noise * FORCE_NOISE * rng_eject.standard_normal(m)
    tr = ej["eject_travel"].values + noise * GAP_NOISE * rng_eject.standard_normal(m)
    sr = ej["sigma_r_swept"].values + noise * RADIAL_NOISE * rng_sensor.standard_normal(m)
    status = ej.attrs["status"]
    if not _ejection_peak(ej, gap, h0, double_ended):
        return status, None, math.nan
    if float(fe.min()) < -EJECT_TENSION:
        return (f"not measured: the lower punch would pull ({float(fe.min()):.1f} N at "
                f"{1e3 * float(ej['eject_travel'].values[int(fe.argmin())]):.3f} mm of travel, "
                f"beyond the {EJECT_TENSION:g} N of its load cell's noise); FE: {status}",
                None, math.nan)
    if tensile_ejection(f):
        return (f"not measured: the recorded curve reads tension ({float(f.min()):.1f} N, "
                f"at most {float(f.max()):.1f} N); FE: {status}", None, math.nan)
    return status, (tr, f, sr), max(float(f.max()), 0.0)  # a load cell's peak


def _compaction_ok(r: xr.Dataset) -> bool:
    """Whether one tablet's FE compaction reached its target and unloaded to zero stress.

    ``compact_fem`` reports a failure late in the shared loading on every target; a
    tablet whose branch was reached and unloaded before it is still good.
    """
    if (r["stage"].values == STAGE_EJECT).any():
        return True  # ejected: its unloading was ok
    if r.attrs["status"] == "ok":
        return True
    if "rho" not in r or "unload" not in r["field_stage"].values:
        return False
    s = r["sigma_top"].values
    return bool(r["stage"].values[-1] == 1 and abs(s[-1]) <= 1e-4 * max(float(s.max()), 1.0))


def _crush_plan(replicates: int) -> tuple[list[int], list[int]]:
    """Replicate indices broken diametrally and axially."""
    if replicates >= 2 * CRUSHED_PER_TEST:
        return list(range(CRUSHED_PER_TEST)), list(range(CRUSHED_PER_TEST,
                                                         2 * CRUSHED_PER_TEST))
    n_r = min(CRUSHED_PER_TEST, (replicates + 1) // 2)
    return list(range(n_r)), list(range(n_r, min(replicates, n_r + CRUSHED_PER_TEST)))


def press_formulation(
    composition: dict,
    *,
    tablets: int = 6,
    replicates: int = 10,
    seed: int = 0,
    mesh="standard",
    friction: float | None = None,
    assignment: str = "stratified",
    hardness_scatter: float = HARDNESS_SCATTER,
    noise: bool = True,
    targets=None,
    max_wall_time: float = 300.0,
    double_ended: bool = True,
    eject: bool = True,
) -> xr.Dataset:
    """Compact a formulation on the virtual press: a compaction data set.

    ``composition``: weight fractions of the ground-truth components
    (:data:`screening.virtual_press.ground_truth.COMPONENTS`) summing to 1. ``tablets``
    target densities (5-7 in the paper), each compacted ``replicates`` times; ``seed`` makes the
    data set reproducible (the stream is also keyed by the composition). ``mesh``: the FE
    mesh of the modelled upper half (``coarse`` 4x4, ``standard`` 8x8, or NRxNZ).
    ``friction``: the die-wall coefficient (default: the ground truth). ``targets``:
    nominal in-die densities instead of the planned ones. ``double_ended=False``: the
    lower punch stays put, the whole height is modelled, and the die-wall sensor sits
    1.5 mm above the lower punch (the press on which Eq 7's Janssen estimator can measure
    the wall friction). ``eject``: push each tablet out of the die and record the
    ejection force (see the module notes; ``False`` gives the same data set less the
    ejection variables, faster). Returned stamped with the CF attributes (write it with
    :func:`screening.data.dataset.write_dataset`).
    """
    bl = blend(composition)
    if not (1 <= int(tablets) <= 20):
        raise UserError(f"tablets = {tablets!r}: use 1 to 20 target densities")
    if not (1 <= int(replicates) <= 50):
        raise UserError(f"replicates = {replicates!r}: use 1 to 50")
    mesh_size(mesh)
    name = composition_name(bl.composition)
    t_start = _time.perf_counter()
    mu = bl.friction if friction is None else float(friction)
    if targets is None:
        targets, plan = plan_targets(bl, int(tablets), mesh=PILOT_MESH, seed=seed)
    else:
        targets, plan = np.sort(np.asarray(targets, float)), {"targets": "given"}
    rng = np.random.default_rng([int(seed), zlib.crc32(name.encode())])
    rng_eject = np.random.default_rng([int(seed), zlib.crc32(name.encode()), EJECT_STREAM])
    rng_sensor = np.random.default_rng([int(seed), zlib.crc32(name.encode()), SENSOR_STREAM])
    run = _press_replicates(bl, targets, int(replicates), rng, mesh=mesh,
                            assignment=assignment, hardness=hardness_scatter, friction=mu,
                            noise=1.0 if noise else 0.0, max_wall_time=max_wall_time,
                            double_ended=double_ended, eject=eject, rng_eject=rng_eject,
                            rng_sensor=rng_sensor)
    ds = _as_dataset(run, targets)
    provenance = {
        "built_by": "screening.virtual_press.press.press_formulation",
        "composition": bl.composition, "seed": int(seed), "tablets": len(targets),
        "replicates": int(replicates), "mesh": str(mesh), "assignment": assignment,
        "ground_truth": {c: {"true_density": TARGETS[c].true_density,
                             "fill_density": TARGETS[c].fill_density,
                             "wall_friction": TARGETS[c].wall_friction}
                         for c in bl.composition},
        "y0": dict(zip(bl.components, bl.y0.tolist(), strict=True)),
        "plan": plan,
        "scatter": {"fill": FILL_SCATTER, "local_fill": LOCAL_SCATTER,
                    "friction": FRICTION_SCATTER, "hardness": hardness_scatter,
                    "crushing": CRUSH_SCATTER},
        "noise": {k: v * (1.0 if noise else 0.0) for k, v in (
            ("force_N", FORCE_NOISE), ("gap_m", GAP_NOISE), ("radial_Pa", RADIAL_NOISE),
            ("mass_kg", MASS_NOISE), ("dimension_m", DIMENSION_NOISE))},
        "replicates_detail": [{"friction": f["friction"], "pb_factor": f["pb_factor"],
                               "fill_factor": f["fill_factor"],
                               "volume_fractions": f["y_actual"].tolist()}
                              for f in run["fills"]],
        "crushed_diametrally": run["radial"], "crushed_axially": run["axial"],
        "fem_status": run["status"].tolist(),
        **({"eject_status": run["eject_status"].tolist(),
            "eject_noise": {"force_N": FORCE_NOISE * (1.0 if noise else 0.0),
                            "travel_m": GAP_NOISE * (1.0 if noise else 0.0),
                            "radial_Pa": RADIAL_NOISE * (1.0 if noise else 0.0)}}
           if eject else {}),
        "crushing": run["crushing"],
        "wall_time_s": _time.perf_counter() - t_start,
    }
    ds = stamp(ds, f"virtual-press compaction data set {name}", provenance)
    h0 = fill_height_for(bl.fill_density)
    ds.attrs.update(
        true_density=bl.true_density,
        die_diameter=DIE_DIAMETER,
        sensor_height=h0 / 2 if double_ended else SINGLE_ENDED_SENSOR,
        sensor_position=("die wall, 1.5 mm above the fixed lower punch" if not double_ended
                         else "die centre: the punches stay centred on it (double-ended), so "
                         "it reads the tablet's mid-height"),
        fill_height=h0,
        composition=json.dumps(bl.composition),
        double_ended=int(double_ended),
        fill_density=bl.fill_density,
        wall_friction=mu,
        punch_speed=PUNCH_SPEED,
        name=name,
        source=f"tabletscreen {__version__} virtual press (screening.virtual_press), seed "
               f"{int(seed)}; ground truth: FEM ({mesh} mesh, heterogeneous {assignment} "
               f"microstructure) of the cards of screening.virtual_press.ground_truth ("
               + ", ".join(f"{c}: rho_t {TARGETS[c].true_density:g}, rho0 "
                           f"{TARGETS[c].fill_density:g}, mu {TARGETS[c].wall_friction:g}"
                           for c in bl.composition) + ")",
        failed_compactions=int(sum(s != "ok" for s in run["status"].ravel())),
        redrawn_fills=int(run["retries"]),
    )
    if run["crushing"]["note"]:
        ds.attrs["crushing_note"] = run["crushing"]["note"]
    return ds


def _press_replicates(bl: Blend, targets, nrep: int, rng, *, mesh, assignment, hardness,
                      friction, noise, max_wall_time, double_ended, eject=False,
                      rng_eject=None, rng_sensor=None) -> dict:
    """Press every replicate (a new fill each, redrawn up to ``MAX_ATTEMPTS`` times when
    the FEM cannot press it), record the noisy curves, the out-of-die tablets and the
    crushing forces (and, with ``eject``, the ejection curves from ``rng_eject``). Returns
    the curves ``[replicate][tablet]``, the per-tablet values, the FE status of each
    compaction (and ejection), the fills and the crushing plan."""
    nt = len(targets)
    h0 = fill_height_for(bl.fill_density)
    area = np.pi * DIE_DIAMETER**2 / 4
    curves, fills = [], []
    per = {k: np.full((nt, nrep), np.nan) for k in TABLET_VARS}
    status = np.empty((nt, nrep), dtype=object)
    eject_status = np.full((nt, nrep), "not ejected", dtype=object)
    eject_peak = np.full((nt, nrep), np.nan)
    eject_curves = {}
    radial, axial = _crush_plan(nrep)
    retries = 0
    fell_apart, strengths = 0, []
    for j in range(nrep):
        for attempt in range(MAX_ATTEMPTS):
            res, fill = _one_replicate(bl, targets, rng, mesh=mesh, assignment=assignment,
                                       h0=h0, hardness=hardness, friction=friction,
                                       max_wall_time=max_wall_time, double_ended=double_ended,
                                       eject=eject)
            if all(_compaction_ok(r) for r in res) or attempt == MAX_ATTEMPTS - 1:
                break
            retries += 1  # a fill the FEM could not press: draw a new one, as a lab would
        fills.append(fill)
        row = []
        mass = fill["mass"] + noise * MASS_NOISE * rng.standard_normal()
        for i, r in enumerate(res):
            status[i, j] = "ok" if _compaction_ok(r) else r.attrs["status"]
            r, ej = _split_ejection(r)
            if ej is not None:
                eject_status[i, j], curve, eject_peak[i, j] = _ejection_record(
                    ej, float(r["height"].values[-1]), h0, double_ended, noise, rng_eject,
                    rng_sensor)
                if curve is not None:
                    eject_curves[i, j] = curve
            n = r.sizes["step"]
            gap = r["height"].values + noise * GAP_NOISE * rng.standard_normal(n)
            c = {"time": r["time"].values, "height": gap,
                 "sigma_top": r["sigma_top"].values
                 + noise * FORCE_NOISE / area * rng.standard_normal(n),
                 "sigma_bottom": r["sigma_bottom"].values
                 + noise * FORCE_NOISE / area * rng.standard_normal(n),
                 "sigma_r": r["sigma_r"].values + noise * RADIAL_NOISE * rng.standard_normal(n),
                 "stage": r["stage"].values.astype(np.int8)}
            c["rho_m"] = mass / (bl.true_density * area * gap)
            row.append(c)
            per["mass"][i, j] = mass
            if status[i, j] != "ok":
                continue
            # out-of-die tablet: release of the elastic strain left after unloading
            rho_out, t_out, d_out = _out_of_die(r, bl, fill["card"], mesh,
                                                fill["solid_volume"], double_ended)
            per["out_height"][i, j] = t_out + noise * DIMENSION_NOISE * rng.standard_normal()
            per["out_diameter"][i, j] = d_out + noise * DIMENSION_NOISE * rng.standard_normal()
            sr, sz = _strength(bl, rho_out)
            scatter = np.exp(CRUSH_SCATTER * rng.standard_normal(2))
            strengths.append(float(sr))
            if sr < INTACT_STRENGTH:  # it falls apart: nothing to crush
                fell_apart += 1
                continue
            if j in radial:
                per["F_radial_max"][i, j] = float(sr) * np.pi * d_out * t_out / 2 * scatter[0]
            if j in axial:
                per["F_axial_max"][i, j] = float(sz) * np.pi * d_out**2 / 4 * scatter[1]
        curves.append(row)
    # a compaction the FEM could not finish (after MAX_ATTEMPTS fills) gives no tablet:
    # its tablet values are NaN (its curve too, in _as_dataset), its status is kept
    for i, j in zip(*np.nonzero(status != "ok"), strict=True):
        for k in per:
            per[k][i, j] = np.nan
        eject_peak[i, j] = np.nan
        eject_curves.pop((i, j), None)
    return {"curves": curves, "per": per, "status": status, "fills": fills,
            "radial": radial, "axial": axial, "retries": retries,
            "eject": {"peak": eject_peak, "curves": eject_curves} if eject else None,
            "eject_status": eject_status,
            "crushing": _crushing_note(fell_apart, strengths)}


def _crushing_note(fell_apart: int, strengths: list) -> dict:
    """What the crushing found: how many of the pressed tablets fell apart (diametral
    strength below :data:`INTACT_STRENGTH`) and a one-line note when any did."""
    out = {"intact_strength_Pa": INTACT_STRENGTH, "tablets": len(strengths),
           "fell_apart": int(fell_apart), "note": ""}
    if fell_apart:
        weak = [s for s in strengths if s < INTACT_STRENGTH]
        out["note"] = (f"{fell_apart} of {len(strengths)} tablets fell apart on ejection "
                       f"(diametral tensile strength {min(weak) / MPA:.3f}-"
                       f"{max(weak) / MPA:.3f} MPa at their out-of-die density, below the "
                       f"{INTACT_STRENGTH / MPA:g} MPa an intact tablet needs), so "
                       + ("no crushing force was measured" if fell_apart == len(strengths)
                          else "their crushing forces are NaN"))
    return out


def _as_dataset(run: dict, targets) -> xr.Dataset:
    """The NaN-padded arrays of a pressed formulation as a data set (without its
    attributes)."""
    curves, status = run["curves"], run["status"]
    nt, nrep = status.shape
    n_samp = max(c["time"].size for row in curves for c in row)
    names = CURVES + ("rho_m",)
    arrays = {k: np.full((nt, nrep, n_samp), np.nan) for k in names}
    stage = np.full((nt, nrep, n_samp), -1, dtype=np.int8)
    for j, row in enumerate(curves):
        for i, c in enumerate(row):
            if status[i, j] != "ok":
                continue
            n = c["time"].size
            for k in names:
                arrays[k][i, j, :n] = c[k]
            stage[i, j, :n] = c["stage"]
    dims3 = ("tablet", "replicate", "sample")
    data = {k: (dims3, arrays[k], {"units": UNITS[k], "long_name": LONG_NAMES[k]})
            for k in names}
    data["stage"] = (dims3, stage, {"units": "1", "long_name": "stage of the compaction "
                                    "(-1 past its end)",
                                    "flag_values": np.array([-1, 0, 1], np.int8),
                                    "flag_meanings": "padding load unload"})
    for k, (u, ln) in TABLET_VARS.items():
        data[k] = (("tablet", "replicate"), run["per"][k], {"units": u, "long_name": ln})
    data["target"] = ("tablet", np.asarray(targets, float),
                      {"units": "1", "long_name": "nominal in-die relative density"})
    if run.get("eject") is not None:
        data.update(_ejection_arrays(run["eject"], nt, nrep))
    return xr.Dataset(data, coords={
        "tablet": ("tablet", np.arange(nt), {"units": "1", "long_name": "tablet"}),
        "replicate": ("replicate", np.arange(nrep), {"units": "1", "long_name": "replicate"}),
        "sample": ("sample", np.arange(n_samp), {"units": "1", "long_name": "time sample"})})


def _ejection_arrays(eject: dict, nt: int, nrep: int) -> dict:
    """The ejection variables (:data:`screening.data.dataset.EJECTION_VARS`) of the
    pressed compactions: the peak force and the NaN-padded curves."""
    def attrs(k):
        return {"units": UNITS[k], "long_name": LONG_NAMES[k]}

    out = {"F_ejection_max": (("tablet", "replicate"), eject["peak"],
                              attrs("F_ejection_max"))}
    curves = eject["curves"]
    ne = max((c[0].size for c in curves.values()), default=1)
    names = EJECTION_CURVES + (EJECTION_SENSOR,)
    arr = {k: np.full((nt, nrep, ne), np.nan) for k in names}
    for (i, j), (tr, f, sr) in curves.items():
        arr["eject_travel"][i, j, : tr.size] = tr
        arr["eject_force"][i, j, : f.size] = f
        arr[EJECTION_SENSOR][i, j, : sr.size] = sr
    dims = ("tablet", "replicate", "eject_sample")
    out.update({k: (dims, arr[k], attrs(k)) for k in names})
    return out
