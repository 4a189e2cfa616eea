"""2-D axisymmetric FE die compaction (updated Lagrangian): the stages and the result.

The model (:mod:`solver.fem.mesh`, :mod:`solver.fem.kernels`, :mod:`solver.fem.newton`):

* bilinear quadrilaterals, 2 x 2 Gauss points, a different card per element allowed;
* die wall rigid, ``u_r = 0``, Coulomb friction on the nodal wall reaction with a penalty
  stick stiffness: full friction ``mu N`` is mobilised over a slip of 1e-4 of the
  modelled height (1 um for a 10 mm fill), so the powder sticks where it hardly moves and
  the friction reverses smoothly on unloading; axis ``u_r = 0``; punch faces rigid and
  frictionless (``u_z`` prescribed, ``u_r`` free);
* double-ended compaction on the symmetric upper half (``u_z = 0`` at mid-height);
  single-ended holds the lower punch and moves the upper one.

The stages, each a function of its own here:

* :func:`load_stage`: the upper punch moves down in increments of punch displacement,
  sized by :class:`solver.fem.increments.CurveControl` to keep the interpolation error
  of the punch stress and mean die-wall pressure curves even (short where they bend,
  long where they are straight);
  an increment whose Newton iteration fails (or in which a material point fails) is cut
  back by half (down to 1e-5 of the nominal); the increment that would pass a pressure
  target is aimed at it and then cut to meet it (:mod:`solver.die.targeting`). Several
  targets share one loading: the state at each target is saved as a branch.
* :func:`unload_stage`: from a branch, the upper punch rises until its force is zero.

Fields at the end of each stage are given on the normalised grid of
:func:`solver.fem.outputs.fields_on_grid`.
"""

from __future__ import annotations

import functools
import time as _time
from dataclasses import dataclass

import numpy as np
import xarray as xr
from threadpoolctl import ThreadpoolController

from ..die.friction import friction_table
from ..die.press import check_one_target, check_stages
from ..die.targeting import falsi_fraction, illinois_update
from ..errors import ParameterError
from ..material.dpc import ROW_PB, ROW_RHO, DPCTable, pack_tables
from ..material.elastic import constrained_modulus
from ..schema import CURVE_VARS, STAGE_LOAD, STAGE_UNLOAD, STATE_VARS, curve_dataset, with_fields
from .eject import EjectOutcome, eject_tablet
from .increments import CurveControl
from .mesh import Model, build_model, mesh_size
from .newton import Solver, State
from .outputs import Recorder, fields_on_grid, punch_forces

UNLOAD_OVERSHOOT = 0.01  # end of unloading: punch tension kept when the cut to 0 fails
# an unloading that cannot go on (no increment converges, or the increments run out) with
# the punch stress below this fraction of the peak counts as released (the residual state
# of the parametrisation, screening.parametrise.ejection.RESIDUAL_FRACTION)
RELEASED_FRACTION = 0.02
MIN_CUTBACK = 1e-5       # smallest increment, relative to the nominal one
# loading increments (solver.fem.increments): the curve's interpolation error per increment
# relative to the stress scale, and the largest increment relative to a hundredth of the
# loading to rho = 0.99, both for increments=100 (the tolerance scales as increments^-2)
CURVE_TOL = 1.5e-4
DD_MAX = 0.02


@dataclass
class Die:
    """One FE run's geometry and state: the model, the solver, the recorder and the
    conversions between punch displacement, in-die density and punch stress."""

    model: Model
    solver: Solver
    recorder: Recorder
    rho0: float            # in-die relative density of the fill (solid / die volume)
    fill_height: float     # m
    area: float            # punch area, m2
    scale: float           # upper punch displacement per unit change of the gap

    def __post_init__(self):
        self.wall_dofs = self.model.wall_reaction_dofs

    def top_displacement(self, rho_m: float) -> float:
        """Upper punch displacement (m, negative down) at which the blend reaches
        in-die density ``rho_m``."""
        return (self.rho0 * self.fill_height / rho_m - self.fill_height) * self.scale

    def sigma_top(self, state: State) -> float:
        """Upper punch stress (Pa, compression positive)."""
        return punch_forces(self.model, state)[0] / self.area

    def curve_stresses(self, state: State) -> tuple[float, float, float]:
        """The stresses the loading increments are sized on (Pa): upper and lower punch,
        and the mean die-wall pressure (the wall's normal force over its area: the same
        in the half and the full model of a double-ended press, unlike the sensor's
        reading, which the half model takes at the first wall node off the mid-plane)."""
        top, bottom = punch_forces(self.model, state)
        m = self.model
        if m.symmetric:
            bottom = top  # the half model's lower face is the mid-plane (as Recorder has it)
        height = m.height + state.U[m.top_z[0]] - state.U[m.bottom_z[0]]
        wall = -state.fint[self.wall_dofs].sum() / (2 * np.pi * m.radius * height)
        return top / self.area, bottom / self.area, wall

    def rho_m(self, state: State) -> float:
        return self.rho0 * self.fill_height / self.recorder.gap(state)


@dataclass
class Branch:
    """The saved state at a loading target, from which its unloading starts."""

    state: State
    last_dU: np.ndarray
    last_dtop: float
    n_rows: int


@dataclass
class LoadOutcome:
    status: str
    branches: dict          # target index -> Branch
    cutbacks: int
    wall_time: float


def _one_blas_thread(fn):
    """Run ``fn`` on one BLAS thread: a simulation is one task on one core, and a
    multi-threaded BLAS on a busy machine (or beside other Dask workers) costs many
    times what it saves on these small dense solves."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with _blas_controller().limit(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return wrapper


@functools.cache
def _blas_controller() -> ThreadpoolController:
    """The thread pools of the loaded libraries, found once (threadpool_limits looks
    for them on every call: 2 ms, a tenth of a coarse FE run). Created at the first run,
    after numpy and scipy's LAPACK are loaded."""
    return ThreadpoolController()


@_one_blas_thread
def compact_fem(
    tables,
    fill_density: float,
    *,
    card=None,
    to_density=None,
    to_pressure=None,
    unload: bool = True,
    friction=0.0,
    double_ended: bool = True,
    mesh="standard",
    increments: int = 100,
    unload_increments: int = 10,
    fill_height: float = 10e-3,
    die_diameter: float = 11.28e-3,
    punch_speed: float = 0.2e-3,
    sensor_height: float | None = None,
    field_grid: tuple[int, int] = (21, 21),
    max_wall_time: float = 300.0,
    half_model: bool = True,
    eject: bool = False,
    die_top: float = 0.0,
    eject_friction=None,
    release_length: float | None = None,
    released_fraction: float = RELEASED_FRACTION,
):
    """Axisymmetric FE die compaction of one formulation to one or several targets.

    ``tables``: a DPCTable or a list of them, with ``card`` (one index per element,
    elements numbered row by row from the lower punch, r fastest) choosing each
    element's table. ``fill_density`` is a number or one value per element (a blend);
    the in-die density ``rho_m`` is then the solid volume over the die volume.
    Targets: ``to_density`` (in-die relative density) or ``to_pressure`` (upper punch
    stress, Pa), a number or a list; one loading run serves all targets, and each
    unloading branches from the state saved at its target. ``friction``: a coefficient
    or a ``(rho, mu)`` table pair (:mod:`solver.die.friction`). ``mesh``: a name of
    :data:`solver.fem.mesh.MESHES` or ``(n_r, n_z)`` for the modelled part (the upper half
    when double-ended; ``half_model=False`` models the whole height with both punches
    moving, to check the symmetry). The die-wall sensor sits at mid-height for a
    double-ended press and at ``sensor_height`` (m above the lower punch, default a
    quarter of the fill height) for a single-ended one.

    ``eject``: after unloading, push the tablet out of the die (:mod:`solver.fem.eject`):
    the die top stands ``die_top`` (m) above the top of the fill; ``eject_friction``
    (default ``friction``) is the wall friction while ejecting; ``release_length`` (m,
    default :data:`solver.fem.eject.DIE_EXIT`) the length over which a wall node's
    reaction is released at the die exit. Adds the ``eject`` steps, the ejection curves and
    diagnostics (:data:`solver.schema.STATE_VARS`) and the ``eject`` field stage.

    ``released_fraction``: an unloading that cannot go on counts as released below this
    fraction of the peak punch stress (:func:`unload_stage`; 0: only a release to zero);
    each result records the stress left (``unload_residual``, a fraction of the peak).

    Returns one result Dataset (:mod:`solver.schema`) per target: a single Dataset for a
    scalar target, else a list. ``status`` is ``ok`` or why the run stopped; a failed run
    still returns what it computed.
    """
    tables = [tables] if isinstance(tables, DPCTable) else list(tables)
    check_stages(unload=unload, eject=eject, die_top=die_top)
    check_one_target(to_density=to_density, to_pressure=to_pressure)
    scalar = np.ndim(to_density if to_density is not None else to_pressure) == 0
    kind = "density" if to_density is not None else "pressure"
    targets = np.atleast_1d(np.asarray(to_density if to_density is not None else to_pressure,
                                       dtype=float))
    die, card = _set_up(tables, fill_density, card, kind, targets, friction, double_ended,
                        mesh, fill_height, die_diameter, sensor_height, half_model)
    load = load_stage(die, kind, targets, increments, max_wall_time)
    meta = dict(fill_height=fill_height, die_diameter=die_diameter, punch_speed=punch_speed,
                double_ended=double_ended, cutbacks=load.cutbacks, field_grid=field_grid,
                mesh=mesh)
    eject_args = dict(friction=friction if eject_friction is None else eject_friction,
                      z_top=fill_height + die_top, release_length=release_length,
                      z_sensor=0.5 * fill_height if double_ended else die.recorder.z_sensor)
    results = []
    base_rows = list(die.recorder.rows)
    for i in range(len(targets)):
        if i not in load.branches:
            results.append(_result(die, base_rows, {}, load.status or "not reached",
                                   load.wall_time, **meta))
            continue
        b = load.branches[i]
        rows = base_rows[:b.n_rows]
        fields = {"load": fields_on_grid(die.model, b.state, *field_grid)}
        status, residual = "ok", float("nan")
        t0 = _time.perf_counter()
        if unload:
            die.solver.state = b.state.copy()
            die.solver.last_dU, die.solver.last_dtop = b.last_dU, b.last_dtop
            die.recorder.rows = list(rows)
            status, residual = unload_stage(die, tables, card, unload_increments,
                                            max_wall_time, released_fraction)
            rows = die.recorder.rows
            fields["unload"] = fields_on_grid(die.model, die.solver.state, *field_grid)
        ejected = None
        if eject and status == "ok" and load.status == "ok":
            ejected = eject_tablet(die.model, die.solver.state, die.solver.mats,
                                   die.solver.nrows, card, slip_length=die.solver.slip_length,
                                   area=die.area, max_wall_time=max_wall_time, **eject_args)
            status = ejected.status
            fields["eject"] = fields_on_grid(ejected.model, ejected.state, *field_grid)
        results.append(_result(die, rows, fields, status if load.status == "ok" else
                               load.status, load.wall_time + _time.perf_counter() - t0,
                               ejected=ejected, **meta))
        # the punch stress left at the end of unloading / peak (0: released; NaN: none)
        results[-1].attrs["unload_residual"] = float(residual)
    return results[0] if scalar else results


def _set_up(tables, fill_density, card, kind, targets, friction, double_ended, mesh,
            fill_height, die_diameter, sensor_height, half_model):
    """Check the inputs and build the :class:`Die`; returns it and the element cards."""
    rho0_elem = np.asarray(fill_density, dtype=float)
    if not ((rho0_elem > 0) & (rho0_elem < 1)).all():
        raise ParameterError(f"fill_density must be in (0, 1), got {fill_density!r}")
    if kind == "density" and not ((targets > rho0_elem.max()) & (targets < 1)).all():
        raise ParameterError(f"to_density must lie between the fill density "
                             f"{float(rho0_elem.max())} and 1, got {targets.tolist()}")
    if kind == "pressure" and not ((targets > 0) & np.isfinite(targets)).all():
        raise ParameterError(f"to_pressure must be positive (Pa), got {targets.tolist()}")
    nr, nz = mesh_size(mesh)
    radius = die_diameter / 2
    symmetric = double_ended and half_model
    model = build_model(nr, nz, radius, fill_height / 2 if symmetric else fill_height,
                        symmetric)
    card = np.zeros(model.ne, dtype=np.int64) if card is None else np.asarray(card, np.int64)
    if card.shape != (model.ne,) or card.min() < 0 or card.max() >= len(tables):
        raise ParameterError(f"card: need {model.ne} element indices into {len(tables)} tables")
    if rho0_elem.ndim and rho0_elem.shape != (model.ne,):
        raise ParameterError(f"fill_density: need a number or {model.ne} element values")
    # the in-die relative density of the blend: solid volume over die volume
    rho0 = float(np.sum(rho0_elem * model.volumes) / model.volumes.sum()) if rho0_elem.ndim \
        else float(rho0_elem)
    mats, nrows = pack_tables(tables)
    solver = Solver(model, mats, nrows, card, rho0_elem, friction_table(friction),
                    bottom_moves=double_ended and not half_model)
    if symmetric:
        z_sensor = 0.0
    elif double_ended:
        z_sensor = 0.5 * fill_height  # the die centre, where the punches meet
    else:
        z_sensor = 0.25 * fill_height if sensor_height is None else float(sensor_height)
    area = np.pi * radius**2
    rec = Recorder(model, area, z_sensor)
    rec.record(solver.state, STAGE_LOAD)
    return Die(model, solver, rec, rho0, fill_height, area,
               0.5 if double_ended else 1.0), card


def load_stage(die: Die, kind: str, targets, increments: int, max_wall_time: float
               ) -> LoadOutcome:
    """Load to every target in turn (ascending), saving a :class:`Branch` at each."""
    solver, rec = die.solver, die.recorder
    order = np.argsort(targets)
    d_full = die.top_displacement(targets.max() if kind == "density" else 0.99)
    d_limit = die.top_displacement(0.995)
    dd_nominal = d_full / increments
    control = CurveControl(dd_nominal, DD_MAX * d_full / increments * 100,
                           _stress_scale(die, kind, targets),
                           CURVE_TOL * (100 / increments) ** 2)
    t_start = _time.perf_counter()
    status, cutbacks, d, dd, ti = "ok", 0, 0.0, dd_nominal, 0
    branches = {}
    while ti < len(order):
        if _time.perf_counter() - t_start > max_wall_time:
            status = f"wall-clock budget of {max_wall_time:g} s exceeded during loading"
            break
        goal = targets[order[ti]]
        step_d = dd
        hit = False
        if kind == "density":
            d_goal = die.top_displacement(goal)
            if d + step_d <= d_goal + 1e-12 * abs(d_goal):
                step_d, hit = d_goal - d, True
        else:
            step_d = control.aim(step_d, goal)
            if d + step_d < d_limit:
                step_d = d_limit - d
        new, info = solver.step(step_d)
        if new is None:
            cutbacks += 1
            dd *= 0.5
            if abs(dd) < MIN_CUTBACK * abs(dd_nominal):
                status = f"loading stopped at rho_m = {die.rho_m(solver.state):.4f}: {info}"
                break
            continue
        curves = die.curve_stresses(new)
        sigma_new = curves[0]
        if not (kind == "pressure" and sigma_new >= goal):
            shorter = control.rejects(step_d, die.rho_m(new), curves)
            if shorter is not None:
                dd = shorter
                continue
        if kind == "pressure" and sigma_new >= goal:
            new, info, step_d = cut_to_stress(die, step_d, goal, new, info, 1e-6 * goal,
                                              1e-3 * goal)
            if new is None:
                status = f"could not meet the target pressure: {info}"
                break
            hit = True
        solver.accept(new, step_d)
        d += step_d
        rec.record(new, STAGE_LOAD)
        dd = control.accepted(step_d, dd, die.rho_m(new), die.curve_stresses(new), info)
        if hit:
            branches[order[ti]] = Branch(solver.state.copy(), solver.last_dU.copy(),
                                         solver.last_dtop, len(rec.rows))
            ti += 1
        elif kind == "pressure" and d <= d_limit:
            status = "target pressure not reached before rho_m = 0.995"
            break
    return LoadOutcome(status, branches, cutbacks, _time.perf_counter() - t_start)


def _stress_scale(die: Die, kind: str, targets) -> float:
    """The stress scale of a loading (Pa): the highest target pressure, or for density
    targets the largest consolidation pressure pb of the cards at the highest target."""
    if kind == "pressure":
        return float(np.max(targets))
    mats, n = die.solver.mats, die.solver.nrows
    rho = float(np.max(targets))
    return float(max(np.interp(rho, mats[i, ROW_RHO, :n[i]], mats[i, ROW_PB, :n[i]])
                     for i in range(len(n))))


def cut_to_stress(die: Die, step, goal, new, info, tol, accept):
    """Shorten the last increment ``step`` so that the punch stress equals ``goal`` (Pa).

    Regula falsi (:mod:`solver.die.targeting`) on the fraction of the increment between
    the current state and ``new`` (which bracket the goal), to ``tol``; a fraction whose
    increment does not converge becomes the upper end of the bracket. Plain false
    position, without Illinois' halving: that steers the marginal unloading of a soft-hard
    blend (``tests/test_lab.py::test_pilot_of_a_soft_hard_blend_unloads``) into fractions
    whose increments fail, while plain false position converges there.
    Returns ``(state, info, step)`` or, when no fraction comes within ``accept``,
    ``(None, reason, step)``.
    """
    solver = die.solver
    lo, f_lo = 0.0, die.sigma_top(solver.state) - goal
    hi, f_hi = 1.0, die.sigma_top(new) - goal
    best = (new, info, step)
    for _ in range(30):
        frac = falsi_fraction(lo, hi, f_lo, f_hi)
        cand, inf = solver.step(frac * step)
        if cand is None:
            hi = frac
            continue
        f = die.sigma_top(cand) - goal
        best = (cand, inf, frac * step)
        if abs(f) <= tol:
            return best
        lo, hi, f_lo, f_hi, _ = illinois_update(frac, f, lo, hi, f_lo, f_hi, 0)
    if abs(die.sigma_top(best[0]) - goal) <= accept:
        return best
    return None, "secant on the last increment did not converge", step


def unload_stage(die: Die, tables, card, n_unload: int, max_wall_time: float,
                 released_fraction: float = RELEASED_FRACTION) -> tuple[str, float]:
    """Raise the upper punch until its force is zero; returns the status string.

    The nominal increment releases the peak stress elastically in ``n_unload`` steps
    (constrained modulus of the predominant card at the mean density). The last
    increment is cut back to zero punch stress (:func:`cut_to_stress`); when no shorter
    increment converges, the whole one is kept if its punch tension is below
    ``UNLOAD_OVERSHOOT`` of the peak stress.

    An unloading that cannot go on (no increment converges any more, or the increments
    run out) is released if the punch stress is below ``released_fraction`` (default
    :data:`RELEASED_FRACTION`) of the peak: a plateau, where the tablet's top yields in
    shear in extension (the radial stress held by the die, the axial one released) and
    follows the rising punch plastically at a nearly constant small stress while Newton
    creeps (the demixed starch
    card of Fig 6 sat at 0.9 % of the peak for 20 nominal increments). A compaction
    simulator's decompression also ends at a force threshold. Only unloadings that
    failed before end differently: every other one is unchanged.

    Returns ``(status, residual)``: ``residual`` the punch stress left, as a fraction of
    the peak (0 when released to zero)."""
    solver, rec, model = die.solver, die.recorder, die.model
    t0 = _time.perf_counter()
    peak = die.sigma_top(solver.state)
    if peak <= 0:
        return "ok", 0.0
    t = tables[int(np.bincount(card).argmax())].at(float(solver.state.rho.mean()))
    M = float(constrained_modulus(t["E"], t["nu"]))
    h = model.height + solver.state.U[model.top_z[0]]
    du_nominal = peak / M * h / n_unload
    du = du_nominal
    solver.last_dtop = 0.0
    s_now = peak
    for _ in range(20 * n_unload):
        if _time.perf_counter() - t0 > max_wall_time:
            return f"wall-clock budget of {max_wall_time:g} s exceeded during unloading", \
                s_now / peak
        new, info = solver.step(du)
        if new is None:
            du *= 0.5
            if du < 1e-6 * du_nominal:
                if s_now <= released_fraction * peak:
                    return "ok", s_now / peak
                return f"unloading stopped: {info}", s_now / peak
            continue
        s = die.sigma_top(new)
        if s <= 1e-9 * peak:
            if s < -1e-6 * peak:
                cut, why, du_cut = cut_to_stress(die, du, 0.0, new, info, 1e-6 * peak,
                                                 1e-4 * peak)
                if cut is not None:
                    new, info, du = cut, why, du_cut
                elif s < -UNLOAD_OVERSHOOT * peak:
                    return f"unloading stopped: {why}", s_now / peak
                # else: shorter increments fail where the whole one converged (a point
                # reaching the shear apex as the punch lets go); keep its small tension
            solver.accept(new, du)
            rec.record(new, STAGE_UNLOAD)
            return "ok", 0.0
        solver.accept(new, du)
        rec.record(new, STAGE_UNLOAD)
        s_now = s
        if info <= 4:
            du = min(du * 1.5, du_nominal)
    if s_now <= released_fraction * peak:
        return "ok", s_now / peak
    return "unloading did not release the punch force", s_now / peak


def _result(die: Die, rows, fields: dict, status: str, wall: float, *, fill_height,
            die_diameter, punch_speed, double_ended, cutbacks, field_grid, mesh,
            ejected: EjectOutcome | None = None) -> xr.Dataset:
    """The result Dataset (:mod:`solver.schema`) of one target: its curve ``rows`` (and
    those of the ejection) and the fields of each stage reached (``fields``: stage ->
    (r_hat, z_hat, arrays))."""
    model, solver = die.model, die.solver
    n_pre = len(rows)
    rows = list(rows) + (ejected.rows if ejected is not None else [])
    curves, stage = die.recorder.curves(rows)
    curves["rho_m"] = die.rho0 * fill_height / curves["height"]
    extra = {k: curves.pop(k) for k in list(curves) if k in STATE_VARS}
    if ejected is not None:
        for k in ejected.extra[0]:
            extra[k] = np.concatenate([np.full(n_pre, np.nan),
                                       [e[k] for e in ejected.extra]])
    mesh_words = f"{model.nr}x{model.nz}" + (" (upper half, symmetric)" if model.symmetric
                                            else "")
    newton, t_up, t_solve = solver.newton_iterations, solver.time_update, solver.time_solve
    if ejected is not None:
        e = ejected.solver
        newton, t_up, t_solve = (newton + e.newton_iterations, t_up + e.time_update,
                                 t_solve + e.time_solve)
        if model.symmetric:
            mesh_words += f"; ejected on the mirrored {ejected.model.nr}x{ejected.model.nz}"
    attrs = dict(
        model="fem", mesh=mesh_words,
        mesh_name=str(mesh), die_diameter=float(die_diameter), fill_height=float(fill_height),
        fill_density=float(die.rho0), double_ended=int(bool(double_ended)),
        increments=int(len(stage) - 1), newton_iterations=int(newton),
        cutbacks=int(cutbacks), wall_time_s=float(wall),
        time_stress_update_assembly_s=float(t_up),
        time_linear_solve_s=float(t_solve), status=status)
    if ejected is not None:
        attrs.update(eject_increments=int(ejected.increments),
                     eject_separations=int(ejected.separations),
                     eject_liftoffs=int(ejected.liftoffs),
                     eject_newton_iterations=int(ejected.solver.newton_iterations),
                     eject_free_axial_force=ejected.free_forces[0],
                     eject_free_hoop_force=ejected.free_forces[1])
    extra_curves = {k: v for k, v in extra.items() if k in CURVE_VARS}
    curves.update(extra_curves)
    ds = curve_dataset(curves, stage, punch_speed=punch_speed, double_ended=double_ended,
                       attrs=attrs, extra={k: v for k, v in extra.items()
                                           if k not in extra_curves})
    if not fields:
        return ds
    r_hat, z_hat = next(iter(fields.values()))[:2]
    return with_fields(ds, r_hat, z_hat, {k: v[2] for k, v in fields.items()})
