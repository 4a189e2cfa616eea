"""The ejection stage of the FEM: the lower punch pushes the tablet up and out of the die.

Geometry (die frame: z = 0 at the lower punch face at fill). The die top stands
``die_top`` (m, :class:`solver.die.press.Press`, default 0) above the top of the fill, at
``z_top = fill_height + die_top``: a die filled level with its top, as a feed frame
scrapes it. The lower punch rises from where it ended (0 single-ended, half the
compression double-ended) until its face reaches ``z_top``: the tablet first slides
inside the die, then leaves it top first.

Sub-stages, each of converged increments recorded with stage ``eject``:

1. *withdraw*: the upper punch lets go; the top face's nodal reactions (the punch force
   is already ~0 after unloading, but the flat punch still holds a self-equilibrated
   traction) are replaced by external forces ramped to zero over
   :data:`RELEASE_STEPS` increments; the top face is traction-free from then on.
2. *push*: increments of lower punch travel. The wall nodes (now including the two
   corner nodes: friction on the lower corner acts on the die, not on the punch, so
   the punch load excludes it) are in one of four modes:
   *in* (``u_r = 0``, Coulomb friction with the penalty stick stiffness of
   :mod:`solver.fem.kernels`: static, then sliding, with one coefficient), *band*,
   *out* and *separated*. A node entering the band ``z_top - l < z < z_top`` loses
   its radial constraint and carries instead the external force ``lambda N_rel``
   (``N_rel`` its last wall reaction while *in*, ``lambda = (z_top - z) / l`` with ``z``
   its height at entry moved on by the punch travel since, so that ``lambda`` is
   continuous in the increment) with friction on it, so each reaction goes to
   zero over the release length ``l`` (:data:`DIE_EXIT`, 0.2 mm, by default, but at
   least one wall element height): a die exit chamfered over ``l``, a physical length,
   so that the exit does not sharpen as the mesh is refined (the shear there would grow
   without bound), and never sharper than the mesh resolves. Increments that reach the
   band are cut to ``l / RELEASE_STEPS``, so a node's reaction falls by at most a
   quarter per increment and Newton never sees a jump. Contact is unilateral: an *in*
   node whose wall reaction turns tensile separates (free, no friction) and the
   increment is solved again; a separated node that would cross the wall is put back
   at ``u_r = 0``. The tablet's axial position is held by the lower punch (prescribed
   ``u_z`` of the bottom face), radially by the axis; the top is free. Newton starts
   each increment from the previous one scaled while the tablet is wholly in the die,
   and from a rigid translation once a node is released (:data:`SCALED_GUESS`). The push
   stops with a status when the halved increment falls below ``1e-7 l`` or when
   :data:`STALL_ATTEMPTS` solves have not advanced it by ``STALL_TRAVEL l`` (a limit
   point: the tablet yields through on the shear line and no equilibrium lies further on).
3. *free*: once the lower face is at the die top, the bottom face's reactions except
   that of the axis node (which pins the rigid-body translation) are ramped to zero:
   the tablet is free; its fields are the ``eject`` field stage.

The ejection force is what a compaction simulator's lower punch load cell reads: the
sum of the bottom face's axial nodal reactions less the friction the die wall exerts on
the lower corner node. The upper punch stress is recorded (it is ~0, the Newton
tolerance: a check).

The symmetric half model of a double-ended press cannot eject (the ejection is not
symmetric): its converged state after unloading is mirrored onto a full-height mesh
(:func:`mirror_to_full`: nodes mirrored about the mid-plane with ``u_z`` negated,
Gauss points mirrored in the local eta with the rz shear components negated). The
mirror is exact: the full model compacted with both punches moving agrees with the half
model to 1e-6 (``tests/test_axisym.py``), and loading the half model costs half as much
(measured in docs/notes/ejection.md).
"""

from __future__ import annotations

import dataclasses
import time as _time

import numpy as np

from ..die.friction import friction_table
from .kernels import TWO_PI, assemble
from .mesh import Model, build_model
from .newton import Solver, State
from .outputs import gauss_points
from .risk import stress_extremes

RELEASE_STEPS = 4        # increments over which a released reaction goes to zero
DIE_EXIT = 0.2e-3        # m: default release length, a die-exit chamfer of 0.2 mm
MAX_INCREMENTS = 5000    # push increments before the stage gives up
# a push that has not advanced STALL_TRAVEL * l in STALL_ATTEMPTS increment solves
# (accepted or not) has stalled at a limit point: the tablet has no equilibrium further on
# and the stage stops as when the halved increment falls below 1e-7 l. Found on the
# ternary example's MCC67-DCPD33 at rho_m 0.7 (docs/notes/ejection.md, "The stall"): at
# 6.684 mm of travel 95 % of the tablet is on the shear line, Newton's residual cycles
# just above its tolerance, increments of about 1e-9 m converge in 2 iterations only
# because the first iterate is already within it, their doubles fail, and 8497 solves
# (4926 accepted) gained 6 um until MAX_INCREMENTS, 68 of the level's 88 s. 0 disables.
STALL_TRAVEL = 1e-3
STALL_ATTEMPTS = 100
MAX_CONTACT_PASSES = 8   # unilateral-contact re-solves of one increment
SWEEP_POINTS = 32        # points of the side that slid past the sensor in one increment
IN, BAND, OUT, SEPARATED = 0, 1, 2, 3
# the first Newton iterate of a push increment (docs/notes/ejection.md, "Speed"): while
# every wall node is inside the die the previous increment scaled (the tablet slides, and
# the static friction builds up, in a repeating pattern); once a node reaches the exit a
# rigid translation by the punch travel. The previous increment scaled overshoots there
# (twice the last one after a halved increment, with the released nodes' and the lifted
# bottom's motion in it) into shear yielding at the lifted bottom centre, and Newton
# diverged: 49 of 169 standard increments failed, 1179 iterations. SCALED_GUESS (the
# scaled previous increment everywhere, as before) and GUESS_IN_DIE = False (the rigid
# translation everywhere) are the benchmark's ablations.
SCALED_GUESS = False
GUESS_IN_DIE = True
EASY_ITERATIONS = 4      # a push increment that took more Newton iterations does not grow


class EjectSolver(Solver):
    """The Newton solver of :mod:`solver.fem.newton` with the ejection's boundary
    conditions: the lower punch prescribes the bottom face, the top is free, each wall
    node's friction is switched by ``contact`` (1 touching the die, 0 free) and
    ``offsets`` prescribes other DOF increments (a separated node put back on the wall)."""

    def __init__(self, model: Model, mats, nrows, card, friction, slip_length):
        super().__init__(model, mats, nrows, card, 0.5, friction, slip_length=slip_length)
        self.contact = np.ones(model.wall_r.shape[0])
        self.in_die = True  # every wall node inside the die, none released
        self.offsets: dict[int, float] = {}

    def wall_mu(self, rho):
        return super().wall_mu(rho) * self.contact

    def initial_guess(self, d):
        """The first iterate of an increment of ``d`` (m of lower punch travel): the
        previous increment scaled while the whole tablet is in the die (``in_die``), else
        a rigid translation by ``d`` (see :data:`SCALED_GUESS`)."""
        m = self.m
        if (SCALED_GUESS or self.in_die) and self.last_dtop > 0.0 and d > 0.0:
            dU = self.last_dU * (d / self.last_dtop)
        else:
            dU = np.zeros(m.ndof)
            dU[1::2] = d
        dU[m.fixed] = 0.0
        dU[m.bottom_z] = d
        for k, v in self.offsets.items():
            dU[k] = v
        return dU


def mirror_to_full(half: Model, state: State, card) -> tuple[Model, State, np.ndarray]:
    """The full-height model, state and element cards of the symmetric upper-half model.

    Node ``(j, i)`` of the full mesh (``2 n_z`` element rows, mid-plane row ``n_z``) is
    half node ``(j - n_z, i)`` above the mid-plane and ``(n_z - j, i)`` below it, with
    ``u_z`` negated; Gauss point ``(xi, eta)`` of a lower element is ``(xi, -eta)`` of
    its mirror with ``sigma_rz`` and ``eps_rz`` negated; the friction forces below the
    mid-plane change sign. The internal forces are left to be recomputed.
    """
    nr, nh = half.nr, half.nz
    full = build_model(nr, 2 * nh, half.radius, 2 * half.height, symmetric=False)
    jz = np.arange(2 * nh + 1)
    up = jz >= nh
    src_node = (np.where(up, jz - nh, nh - jz)[:, None] * (nr + 1) + np.arange(nr + 1)).ravel()
    sgn_node = np.repeat(np.where(up, 1.0, -1.0), nr + 1)
    U = np.empty(full.ndof)
    U[0::2] = state.U[0::2][src_node]
    U[1::2] = sgn_node * state.U[1::2][src_node]
    ez = np.arange(2 * nh)
    eup = ez >= nh
    src_e = (np.where(eup, ez - nh, nh - 1 - ez)[:, None] * nr + np.arange(nr)).ravel()
    mirrored = np.repeat(~eup, nr)
    qp = half.qp
    flip = np.array([int(np.argmin(np.abs(qp - [q[0], -q[1]]).sum(axis=1))) for q in qp])
    nq = qp.shape[0]
    g = src_e[:, None] * nq + np.where(mirrored[:, None], flip[None, :], np.arange(nq))
    g = g.ravel()
    gsign = np.repeat(np.where(mirrored, -1.0, 1.0), nq)
    ee, sig, rho = state.ee[g].copy(), state.sig[g].copy(), state.rho[g].copy()
    ee[:, 3] *= gsign
    sig[:, 3] *= gsign
    wf_node = np.zeros(half.X.shape[0])
    wf_node[half.wall_nodes] = state.wall_force
    wall_force = (sgn_node * wf_node[src_node])[full.wall_nodes]
    return full, State(U, ee, rho, sig, np.zeros(full.ndof), wall_force,
                       np.zeros(full.wall_nodes.shape[0])), np.asarray(card)[src_e]


def eject_model(model: Model) -> Model:
    """A copy of ``model`` for ejection: the top face free in z, every node on the die
    wall (the corners too) a friction node, sorted from the bottom up."""
    tol = 1e-12 * max(model.radius, model.height)
    wall = np.nonzero(model.X[:, 0] > model.radius - tol)[0]
    wall = wall[np.argsort(model.X[wall, 1], kind="stable")].astype(np.int64)
    fixed = model.fixed.copy()
    fixed[model.top_z] = False
    return dataclasses.replace(model, fixed=fixed, wall_nodes=wall, wall_r=2 * wall,
                               wall_z=2 * wall + 1)


@dataclasses.dataclass
class EjectOutcome:
    status: str
    rows: list            # rows in the Recorder's columns
    extra: list           # per row: the eject CURVE_VARS and the STATE_VARS
    model: Model
    state: State
    solver: EjectSolver
    separations: int      # wall nodes that separated in tension inside the die
    liftoffs: int         # bottom nodes that lifted off the lower punch
    increments: int
    free_forces: tuple    # section_forces() of the final state


def face_weights(r: np.ndarray) -> np.ndarray:
    """Areas (m2) ``int N_i 2 pi r dr`` of the nodes at radii ``r`` (ascending) of a face
    with linear interpolation."""
    w = np.zeros_like(r)
    a, b = r[:-1], r[1:]
    w[:-1] += np.pi / 3 * (b - a) * (2 * a + b)
    w[1:] += np.pi / 3 * (b - a) * (a + 2 * b)
    return w


class Ejection:
    """The ejection of one tablet (see the module notes)."""

    def __init__(self, model: Model, state: State, mats, nrows, card, friction,
                 slip_length, z_top, z_sensor, area, release_length=None):
        self.m = eject_model(model)
        self.solver = EjectSolver(self.m, mats, nrows, card, friction_table(friction),
                                  slip_length)
        self.z_top = float(z_top)
        self.z_sensor = float(z_sensor)
        self.area = area
        wf_node = np.zeros(model.X.shape[0])
        wf_node[model.wall_nodes] = state.wall_force
        nw = self.m.wall_nodes.shape[0]
        st = State(state.U.copy(), state.ee.copy(), state.rho.copy(), state.sig.copy(),
                   np.zeros(self.m.ndof), wf_node[self.m.wall_nodes], np.zeros(nw))
        st.fint = self._fint(st)
        st.wall_normal = -st.fint[self.m.wall_r]
        self.solver.state = st
        self.solver.force_scale = float(np.abs(st.wall_normal).max() + 1e-300)
        self.mode = np.full(nw, IN)
        self.n_rel = st.wall_normal.copy()
        self.z_ref = np.zeros(nw)  # a band node's height and punch travel at its entry
        self.t_ref = np.zeros(nw)
        self.bottom_on = np.ones(self.m.bottom_z.shape[0], dtype=bool)
        self.bottom_contact = True  # off once the tablet is free
        self.u_punch = float(st.U[self.m.bottom_z[0]])  # lower punch displacement (m)
        self.liftoffs = 0
        self.separations = 0
        self.increments = 0
        self.exit_row = None  # the first row recorded with a wall node released
        h = self.height(st)
        # the exit is never sharper than the mesh resolves: at least one wall element
        self.ell = max(DIE_EXIT if release_length is None else float(release_length),
                       h / model.nz)
        self.h_start = h
        self.z_bottom0 = self.z_bottom(st)
        self.rows, self.extra = [], []
        self.record(st)

    # ------------------------------------------------------------------ geometry
    def _fint(self, st: State) -> np.ndarray:
        """Internal forces of ``st`` (no increment)."""
        s, m = self.solver, self.m
        fint = np.empty(m.ndof)
        ee, rho, sig = np.empty_like(st.ee), np.empty_like(st.rho), np.empty_like(st.sig)
        guess = np.empty((s.ng, 3))
        guess[:, 0] = -1.0  # no plastic increment to start the return mapping from
        assemble(m.X, st.U, np.zeros(m.ndof), m.conn, m.dofs, m.qp, m.qw, s.mats, s.nrows,
                 s.card, st.ee, st.rho, ee, rho, sig, s.status, fint, s.data, m.pos, guess)
        return fint

    def z_bottom(self, st: State) -> float:
        """Height (m) of the lower punch face."""
        return float(self.m.X[self.m.bottom_z[0] // 2, 1] + self.u_punch)

    def _face_z(self, st: State, zdofs) -> float:
        nodes = zdofs // 2
        w = face_weights(self.m.X[nodes, 0] + st.U[2 * nodes])
        return float(np.sum(w * (self.m.X[nodes, 1] + st.U[zdofs])) / np.sum(w))

    def height(self, st: State) -> float:
        """Tablet height (m): area-weighted mean top face less mean bottom face."""
        return self._face_z(st, self.m.top_z) - self._face_z(st, self.m.bottom_z)

    def wall_z(self, st: State) -> np.ndarray:
        return self.m.X[self.m.wall_nodes, 1] + st.U[self.m.wall_z]

    # ------------------------------------------------------------------ recording
    def record(self, st: State) -> None:
        m = self.m
        zb = self.z_bottom(st)
        h = self.height(st)
        force = float(st.fint[m.bottom_z].sum() - st.wall_force[0])
        top = float(-(st.fint[m.top_z].sum() - st.wall_force[-1]))
        z = self.wall_z(st)
        touching = (self.mode == IN) | (self.mode == BAND)
        trib = np.zeros_like(z)
        trib[:-1] += 0.5 * np.diff(z)
        trib[1:] += 0.5 * np.diff(z)
        N = np.where(touching, st.wall_normal, 0.0)
        pressure = N / (TWO_PI * m.radius * trib)
        zt = z.max()
        sensor = float(np.interp(self.z_sensor, z, pressure)) if zb <= self.z_sensor <= zt \
            else 0.0
        swept = self._swept_sensor(z, pressure, zb, zt)
        contact = float(np.clip(self.z_top - zb, 0.0, zt - zb))
        mean_r = float(N.sum() / (TWO_PI * m.radius * trib[touching].sum())) \
            if touching.any() else 0.0
        r_side = m.X[m.wall_nodes, 0] + st.U[m.wall_r]
        diameter = 2 * float(np.sum(r_side * trib) / trib.sum())
        self.rows.append((h, top / self.area, force / self.area, sensor,
                          float(st.wall_force.sum()), float(np.abs(st.wall_force).sum()),
                          mean_r, 2))
        ex = {"eject_travel": zb - self.z_bottom0, "eject_force": force,
              "contact_height": contact, "tablet_diameter": diameter,
              "sigma_r_swept": swept}
        ex.update(stress_extremes(m, st, self.solver.status, zb, h))
        self.extra.append(ex)

    def _swept_sensor(self, z, pressure, zb, zt) -> float:
        """The die-wall sensor's mean reading over the increment just solved (Pa): the
        wall pressure averaged over the part of the tablet's side that slid past the
        sensor, ``z_sensor <= z <= z_sensor + ds`` with ``ds`` the punch travel of the
        increment (zero outside the tablet). The tablet slides nearly rigidly within an
        increment, so this is what a sensor sampled much faster than the increments
        would read on average; integrated over the travel it gives the wall pressure
        over the side that passed the sensor, however coarse the increments
        (:mod:`screening.parametrise.ejection`, the ``sweep`` estimator)."""
        ds = zb - getattr(self, "_zb_last", zb)
        self._zb_last = zb
        zs = self.z_sensor
        if ds <= 0.0:
            return float(np.interp(zs, z, pressure)) if zb <= zs <= zt else 0.0
        zq = zs + ds * (np.arange(SWEEP_POINTS) + 0.5) / SWEEP_POINTS
        inside = (zq >= zb) & (zq <= zt)
        return float(np.where(inside, np.interp(zq, z, pressure), 0.0).mean())

    # ------------------------------------------------------------------ sub-stages
    def release(self, dofs, keep=(), n_steps=RELEASE_STEPS, t_end=np.inf) -> str:
        """Free the prescribed ``dofs`` (but ``keep``), ramping their reactions to zero
        in ``n_steps`` increments (halved where one fails)."""
        s, m = self.solver, self.m
        free = np.array([k for k in dofs if k not in set(keep)], dtype=np.int64)
        reaction = s.state.fint[free].copy()
        m.fixed[free] = False
        f_ext = np.zeros(m.ndof) if s.f_ext is None else s.f_ext
        lam, dlam = 1.0, 1.0 / n_steps
        while lam > 0:
            if _time.perf_counter() > t_end:
                return "wall-clock budget exceeded during ejection"
            trial = max(lam - dlam, 0.0)
            f_ext[free] = trial * reaction
            s.f_ext = f_ext
            new, info = self._solve(0.0)
            if new is None:
                dlam *= 0.5
                if dlam < 1e-4:
                    return f"ejection stopped releasing a face: {info}"
                continue
            s.accept(new, 0.0)
            self.increments += 1
            lam = trial
            self.record(new)
        f_ext[free] = 0.0
        return "ok"

    def _set_contact(self, d: float) -> None:
        """Wall boundary conditions of the increment ``d`` from the predicted end
        positions of the wall nodes (see the module notes)."""
        s, m = self.solver, self.m
        travel = self.z_bottom(s.state) - self.z_bottom0
        entering = self.mode == IN
        self.z_ref[entering] = self.wall_z(s.state)[entering]
        self.t_ref[entering] = travel
        # a node in the band moves down it with the punch travel since it entered, so
        # that lambda is continuous in d (its own position would jump by its deformation)
        lam = np.clip((self.z_top - self.z_ref - (travel + d - self.t_ref)) / self.ell,
                      0.0, 1.0)
        f_ext = s.f_ext if s.f_ext is not None else np.zeros(m.ndof)
        free = self.mode != SEPARATED
        inside = free & (lam >= 1.0)
        band = free & ~inside & (lam > 0.0)
        self.mode[inside] = IN
        self.mode[band] = BAND
        self.mode[free & ~inside & ~band] = OUT
        m.fixed[m.wall_r] = inside
        f_ext[m.wall_r] = np.where(band, -lam * self.n_rel, 0.0)
        s.contact[:] = inside | band
        s.in_die = GUESS_IN_DIE and bool(np.all(self.mode == IN))
        s.f_ext = f_ext

    def _solve(self, d: float):
        """Solve the increment ``d`` (m of punch travel) with unilateral contact on the
        die wall and the lower punch: solved again while the contact set changes; on
        failure the contact set of the start is restored. Returns ``(state, info)``."""
        s, m = self.solver, self.m
        saved = (self.mode.copy(), self.z_ref.copy(), self.t_ref.copy(),
                 self.bottom_on.copy(), m.fixed.copy())
        s.offsets = {}
        new, info = None, "no pass"
        for _ in range(MAX_CONTACT_PASSES):
            self._set_contact(d)
            new, info = s.step(d)
            if new is None or not self._contact_changes(new, d):
                break
        s.offsets = {}
        if new is None:
            self.mode, self.z_ref, self.t_ref, self.bottom_on = saved[:4]
            m.fixed[:] = saved[4]
        return new, info

    def _contact_changes(self, new: State, d: float) -> bool:
        """Unilateral contact: separate *in* wall nodes in tension, put back separated
        nodes that cross the wall; lift bottom nodes that the lower punch would pull (but
        the most compressed), put back lifted ones that cross the punch face. True when
        the increment must be solved again."""
        s, m = self.solver, self.m
        changed = False
        tol = 1e-6 * s.force_scale
        if self.bottom_contact:
            bz = m.bottom_z
            R = new.fint[bz].copy()
            R[-1] -= new.wall_force[0]  # the corner node's friction acts on the die
            on = self.bottom_on
            pull = on & (R < -tol)
            if pull.any():
                pull[int(np.argmax(np.where(on, R, -np.inf)))] = False
                on[pull] = False
                m.fixed[bz[pull]] = False
                self.liftoffs += int(pull.sum())
                changed = changed or bool(pull.any())
            u_punch = self.u_punch + d
            back = ~on & (new.U[bz] < u_punch - 1e-9 * m.height)
            if back.any():
                on[back] = True
                m.fixed[bz[back]] = True
                for k in bz[back]:
                    s.offsets[int(k)] = u_punch - float(s.state.U[k])
                changed = True
        tension = (self.mode == IN) & (new.wall_normal < -tol)
        back = (self.mode == SEPARATED) & (new.U[m.wall_r] > 1e-9 * m.radius) & (
            self.wall_z(new) < self.z_top - self.ell)
        self.mode[tension] = SEPARATED
        self.separations += int(tension.sum())
        self.mode[back] = IN
        for kr in m.wall_r[back]:
            s.offsets[int(kr)] = -float(s.state.U[kr])
        return changed or bool(tension.any() or back.any())

    def push(self, t_end=np.inf) -> str:
        """Raise the lower punch until its face reaches the die top."""
        s = self.solver
        du_max = 4 * self.ell
        du = min(0.5 * s.slip_length, du_max)
        s.last_dtop = 0.0
        mark, attempts = self.z_bottom(s.state), 0  # the stall rule's last progress
        last = ""
        while True:
            left = self.z_top - self.z_bottom(s.state)
            if left <= 1e-9 * self.ell:
                return "ok"
            if self.increments > MAX_INCREMENTS:
                return "ejection: too many increments"
            if self.z_bottom(s.state) - mark >= STALL_TRAVEL * self.ell:
                mark, attempts = self.z_bottom(s.state), 0
            if STALL_ATTEMPTS and attempts >= STALL_ATTEMPTS:
                return self._stopped(
                    f"no progress: {attempts} increment solves advanced less than "
                    f"{STALL_TRAVEL * self.ell:.2e} m (a limit point; the last: {last})")
            attempts += 1
            if _time.perf_counter() > t_end:
                return "wall-clock budget exceeded during ejection"
            d = min(du, left)
            z = self.wall_z(s.state)
            near = (self.mode != OUT) & (z < self.z_top) & (z + d > self.z_top - self.ell)
            if near.any():  # the first increment in the band is at most ell / RELEASE_STEPS
                d = min(d, float(np.min(np.maximum(self.z_top - self.ell - z[near], 0.0)))
                        + self.ell / RELEASE_STEPS)
            if left - d < 1e-6 * self.ell:
                d = left
            new, info = self._solve(d)
            if new is None:
                last = info
                du = 0.5 * d
                if du < 1e-7 * self.ell:
                    return self._stopped(info)
                continue
            last = f"converged in {info} iterations"
            touching = self.mode == IN
            self.n_rel[touching] = new.wall_normal[touching]
            s.accept(new, d)
            self.u_punch += d
            self.increments += 1
            self.record(new)
            if self.exit_row is None and not s.in_die:
                self.exit_row = len(self.extra) - 1
            if info <= EASY_ITERATIONS:
                du = min(2 * d, du_max)

    def _stopped(self, info: str) -> str:
        """The status of a push that found no equilibrium further on (``info``: why)."""
        s = self.solver
        where = f"ejection stopped at {self.z_bottom(s.state) - self.z_bottom0:.3e} m of travel"
        # the largest fraction on the shear line since the exit began (the last converged
        # state may have unloaded elastically)
        rows = self.extra[-1:] if self.exit_row is None else self.extra[self.exit_row:]
        yielding = max(e["shear_yield_fraction"] for e in rows)
        if yielding > 0:
            # dilatancy on the shear line lowers the density and with it the cohesion
            # d(rho): the tablet softens and fails
            where += (f", up to {100 * yielding:.1f} % of the tablet yielding on the shear "
                      "line: the tablet fails in shear as it leaves the die")
        return f"{where}: {info}"

    def section_forces(self) -> tuple[float, float]:
        """Self-equilibrium of the state: the largest net axial force (N) across an
        element row (``sum sigma_zz dv / row height`` over its Gauss points) and the net
        hoop force (N) on a meridian half-plane (``sum sigma_tt dv / (2 pi r)``); both
        vanish in a free tablet."""
        m, st = self.m, self.solver.state
        r, z, dv = gauss_points(m, st.U)
        nq = m.qp.shape[0]
        zn = (m.X[:, 1] + st.U[1::2]).reshape(m.nz + 1, m.nr + 1).mean(axis=1)
        rows = (np.arange(m.ne) // m.nr).repeat(nq)
        fz = np.bincount(rows, st.sig[:, 1] * dv, minlength=m.nz) / np.diff(zn)
        return float(np.abs(fz).max()), float(np.sum(st.sig[:, 2] * dv / (TWO_PI * r)))

    def _free(self, t_end) -> str:
        """Release the bottom face but its axis node, which pins the translation."""
        self.bottom_contact = False
        self.m.fixed[self.m.bottom_z[0]] = True
        self.bottom_on[:] = True
        return self.release(self.m.bottom_z[1:], t_end=t_end)

    def run(self, max_wall_time=np.inf) -> str:
        t_end = _time.perf_counter() + max_wall_time
        for stage in (lambda: self.release(self.m.top_z, t_end=t_end),
                      lambda: self.push(t_end),
                      lambda: self._free(t_end)):
            status = stage()
            if status != "ok":
                return status
        return "ok"


def eject_tablet(model: Model, state: State, mats, nrows, card, friction, slip_length,
                 z_top, z_sensor, area, release_length=None, max_wall_time=np.inf
                 ) -> EjectOutcome:
    """Eject the tablet of the converged, unloaded ``state`` (mirrored first when
    ``model`` is the symmetric half); see the module notes."""
    if model.symmetric:
        model, state, card = mirror_to_full(model, state, card)
    ej = Ejection(model, state, mats, nrows, card, friction, slip_length, z_top, z_sensor,
                  area, release_length)
    status = ej.run(max_wall_time)
    return EjectOutcome(status, ej.rows, ej.extra, ej.m, ej.solver.state, ej.solver,
                        ej.separations, ej.liftoffs, ej.increments, ej.section_forces())
