"""2-D axisymmetric finite elements for die compaction (updated Lagrangian).

The powder occupies ``0 <= r <= R`` (the die radius) between two rigid flat punches.
scikit-fem provides the mesh (``MeshQuad``), the DOF numbering (vector ``ElementQuad1``
basis), the boundary nodes and the reference quadrature; numba kernels do the
constitutive update (``solver.dpc.update_point``) and the assembly of the internal
forces and of the tangent into a fixed sparse pattern, which SuperLU factorises.

Model
-----
* Bilinear quadrilaterals, 2 x 2 Gauss points, a different card per element allowed.
* Updated Lagrangian: the strain increment of a step is the symmetric gradient of the
  displacement increment on the mid-step configuration (second-order accurate log
  strain for the axial compression of the die), the internal forces are integrated on the
  end-of-step configuration. Rotations of the elastic strain are neglected (die
  compaction rotates material little). The tangent omits the geometric stiffness, so
  Newton converges a little slower than quadratically; a backtracking line search
  guards it.
* Die wall: rigid, ``u_r = 0``, Coulomb friction on the nodal wall reaction N with a
  penalty stick stiffness (regularised stick/slip, as Abaqus' slip tolerance): full
  friction ``mu N`` is mobilised over a slip of 1e-4 of the modelled height (1 um for a
  10 mm fill), so the powder sticks where it hardly moves and the friction reverses
  smoothly on unloading. Axis: ``u_r = 0``.
  Punch faces: rigid, frictionless (``u_z`` prescribed, ``u_r`` free).
* Double-ended compaction uses the symmetric upper half with ``u_z = 0`` at mid-height;
  single-ended holds the lower punch (``u_z = 0``) and moves the upper one.
* Adaptive increments: a step whose Newton iteration fails (or in which a material point
  fails) is cut back by half (up to 12 times); after easy steps the size grows again.
* Several target densities share one loading: each unloading branches from the state
  saved when the loading passed its target.

Fields at the end of each stage are given on a normalised grid ``r_hat = r / R``,
``z_hat = z / H`` over the whole tablet (the half model is mirrored), by averaging the
Gauss-point values of the elements around each node and interpolating bilinearly on the
structured mesh's logical grid (which is the physical normalised grid while the mesh
stays rectilinear, as it does in a flat-faced die).
"""

from __future__ import annotations

import functools
import time as _time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numba import njit
from skfem import Basis, ElementQuad1, ElementVector, MeshQuad
from skfem.quadrature import get_quadrature
from skfem.refdom import RefQuad
from threadpoolctl import threadpool_limits

from .dpc import RES_SIZE, W_SIZE, pack_tables, update_point
from .errors import ParameterError

MESHES = {"coarse": (4, 4), "standard": (8, 8), "fine": (16, 16), "finest": (32, 32)}
TWO_PI = 2.0 * np.pi


def mesh_size(mesh: str | tuple[int, int]) -> tuple[int, int]:
    """``(n_r, n_z)`` elements of a named mesh or an ``"NRxNZ"`` string."""
    if isinstance(mesh, tuple):
        nr, nz = mesh
    elif mesh in MESHES:
        nr, nz = MESHES[mesh]
    else:
        try:
            nr, nz = (int(v) for v in str(mesh).lower().split("x"))
        except ValueError:
            raise ParameterError(
                f"mesh {mesh!r}: expected one of {sorted(MESHES)} or NRxNZ (e.g. 12x10)"
            ) from None
    if not (1 <= nr <= 400 and 1 <= nz <= 400):
        raise ParameterError(f"mesh {mesh!r}: element counts must lie in 1..400")
    return int(nr), int(nz)


# ----------------------------------------------------------------------------------
# numba kernels
# ----------------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def _shape(xi, eta, N, dN):
    """Bilinear shape functions on [-1, 1]^2 (counter-clockwise nodes) and derivatives."""
    N[0] = 0.25 * (1 - xi) * (1 - eta)
    N[1] = 0.25 * (1 + xi) * (1 - eta)
    N[2] = 0.25 * (1 + xi) * (1 + eta)
    N[3] = 0.25 * (1 - xi) * (1 + eta)
    dN[0, 0] = -0.25 * (1 - eta)
    dN[1, 0] = 0.25 * (1 - eta)
    dN[2, 0] = 0.25 * (1 + eta)
    dN[3, 0] = -0.25 * (1 + eta)
    dN[0, 1] = -0.25 * (1 - xi)
    dN[1, 1] = -0.25 * (1 + xi)
    dN[2, 1] = 0.25 * (1 + xi)
    dN[3, 1] = 0.25 * (1 - xi)


@njit(cache=True, nogil=True)
def _gradients(xe, dN, G):
    """Physical shape-function gradients G (4, 2) at nodes ``xe`` (4, 2); returns det J."""
    j00 = 0.0
    j01 = 0.0
    j10 = 0.0
    j11 = 0.0
    for a in range(4):
        j00 += dN[a, 0] * xe[a, 0]
        j01 += dN[a, 0] * xe[a, 1]
        j10 += dN[a, 1] * xe[a, 0]
        j11 += dN[a, 1] * xe[a, 1]
    det = j00 * j11 - j01 * j10
    for a in range(4):
        G[a, 0] = (j11 * dN[a, 0] - j01 * dN[a, 1]) / det
        G[a, 1] = (-j10 * dN[a, 0] + j00 * dN[a, 1]) / det
    return det


@njit(cache=True, nogil=True)
def assemble(X, U, dU, conn, dofs, qp, qw, mats, nrows, card, ee_n, rho_n,
             ee, rho, sig, status, fint, data, pos):
    """Stress update at every Gauss point and assembly of f_int and the tangent.

    ``X`` (nn, 2) reference node coordinates, ``U`` displacement at the start of the step
    and ``dU`` its increment (ndof), ``conn`` (ne, 4) nodes, ``dofs`` (ne, 8) DOFs,
    ``qp`` (nq, 2) / ``qw`` (nq,) reference quadrature. Gauss-point arrays are indexed
    ``e * nq + g``. Returns the number of failed points and the smallest det J at the
    end of the step (<= 0: an inverted element).
    """
    ne = conn.shape[0]
    nq = qp.shape[0]
    for i in range(fint.shape[0]):
        fint[i] = 0.0
    for i in range(data.shape[0]):
        data[i] = 0.0
    N = np.empty(4)
    dN = np.empty((4, 2))
    Gm = np.empty((4, 2))
    Ge = np.empty((4, 2))
    xm = np.empty((4, 2))
    xe = np.empty((4, 2))
    du = np.empty(8)
    de = np.empty(4)
    C = np.empty((4, 4))
    Bm = np.zeros((4, 8))
    Be = np.zeros((4, 8))
    CB = np.empty((4, 8))
    Ke = np.empty((8, 8))
    w = np.empty(W_SIZE)
    r = np.empty(RES_SIZE)
    x = np.empty(2)
    nfail = 0
    detmin = 1e300
    for e in range(ne):
        for a in range(4):
            nd = conn[e, a]
            for c in range(2):
                k = dofs[e, 2 * a + c]
                du[2 * a + c] = dU[k]
                xs = X[nd, c] + U[k]
                xe[a, c] = xs + dU[k]
                xm[a, c] = xs + 0.5 * dU[k]
        for i in range(8):
            for j in range(8):
                Ke[i, j] = 0.0
        c_e = card[e]
        for g in range(nq):
            _shape(qp[g, 0], qp[g, 1], N, dN)
            _gradients(xm, dN, Gm)
            dete = _gradients(xe, dN, Ge)
            if dete < detmin:
                detmin = dete
            rm = 0.0
            re = 0.0
            for a in range(4):
                rm += N[a] * xm[a, 0]
                re += N[a] * xe[a, 0]
            for a in range(4):
                Bm[0, 2 * a] = Gm[a, 0]
                Bm[1, 2 * a + 1] = Gm[a, 1]
                Bm[2, 2 * a] = N[a] / rm
                Bm[3, 2 * a] = Gm[a, 1]
                Bm[3, 2 * a + 1] = Gm[a, 0]
                Be[0, 2 * a] = Ge[a, 0]
                Be[1, 2 * a + 1] = Ge[a, 1]
                Be[2, 2 * a] = N[a] / re
                Be[3, 2 * a] = Ge[a, 1]
                Be[3, 2 * a + 1] = Ge[a, 0]
            for i in range(4):
                s = 0.0
                for j in range(8):
                    s += Bm[i, j] * du[j]
                de[i] = s
            k = e * nq + g
            st, rn = update_point(mats[c_e], nrows[c_e], ee_n[k], rho_n[k], de, sig[k], ee[k],
                                  C, w, r, x, True)
            status[k] = st
            if st < 0:
                nfail += 1
                continue
            rho[k] = rn
            dv = TWO_PI * re * dete * qw[g]
            for j in range(8):
                fi = 0.0
                for i in range(4):
                    fi += Be[i, j] * sig[k, i]
                fint[dofs[e, j]] += fi * dv
            for i in range(4):
                for j in range(8):
                    s = 0.0
                    for m in range(4):
                        s += C[i, m] * Bm[m, j]
                    CB[i, j] = s
            for i in range(8):
                for j in range(8):
                    s = 0.0
                    for m in range(4):
                        s += Be[m, i] * CB[m, j]
                    Ke[i, j] += s * dv
        for i in range(8):
            for j in range(8):
                data[pos[e, i, j]] += Ke[i, j]
    return nfail, detmin


@njit(cache=True, nogil=True)
def wall_friction(indptr, indices, data, fint, dU, wall_r, wall_z, mu, k_t, force_n, res,
                  force, normal):
    """Coulomb friction on the wall nodes with a penalty stick stiffness (N).

    The normal force of node i is ``N = -f_int[r_i]`` (the wall's reaction). The trial
    friction force on the powder ``F_n - k_t du_z`` sticks while ``|F| <= mu N`` and
    slips at ``mu N`` otherwise (a return mapping, as Abaqus' penalty friction). Rows z_i
    of the CSR tangent (same column pattern as rows r_i) get the matching derivative.
    """
    for n in range(wall_r.shape[0]):
        kr = wall_r[n]
        kz = wall_z[n]
        Nn = -fint[kr]
        normal[n] = Nn
        if Nn <= 0.0 or mu[n] == 0.0:
            force[n] = 0.0
            continue
        ftr = force_n[n] - k_t[n] * dU[kz]
        lim = mu[n] * Nn
        b0 = indptr[kz]
        if abs(ftr) <= lim:
            force[n] = ftr
            for k in range(indptr[kz + 1] - b0):
                if indices[b0 + k] == kz:
                    data[b0 + k] += k_t[n]
        else:
            sgn = 1.0 if ftr > 0.0 else -1.0
            force[n] = sgn * lim
            a0 = indptr[kr]
            for k in range(indptr[kz + 1] - b0):
                data[b0 + k] += mu[n] * sgn * data[a0 + k]
        res[kz] -= force[n]


@njit(cache=True, nogil=True)
def apply_constraints(indptr, indices, data, fixed):
    """Zero the rows and columns of prescribed DOFs, 1 on their diagonal."""
    for i in range(indptr.shape[0] - 1):
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            if fixed[i]:
                data[k] = 1.0 if j == i else 0.0
            elif fixed[j]:
                data[k] = 0.0


DENSE_LIMIT = 300  # below this many DOFs a dense solve beats SuperLU's overhead
NEWTON_TOL = 1e-8  # residual / reaction force for a converged increment


@njit(cache=True, nogil=True)
def _dense(indptr, indices, data, n):
    K = np.zeros((n, n))
    for i in range(n):
        for k in range(indptr[i], indptr[i + 1]):
            K[i, indices[k]] = data[k]
    return K


# ----------------------------------------------------------------------------------
# model set-up
# ----------------------------------------------------------------------------------


@dataclass
class Model:
    """Mesh, DOFs and sparse pattern of one die-compaction FE model."""

    nr: int
    nz: int
    radius: float
    height: float  # modelled height (half the fill for a double-ended press)
    symmetric: bool
    mesh: MeshQuad
    X: np.ndarray
    conn: np.ndarray
    dofs: np.ndarray
    qp: np.ndarray
    qw: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    pos: np.ndarray
    fixed: np.ndarray
    top_z: np.ndarray
    bottom_z: np.ndarray
    wall_nodes: np.ndarray
    wall_r: np.ndarray
    wall_z: np.ndarray

    @property
    def ndof(self):
        return 2 * self.X.shape[0]

    @property
    def ne(self):
        return self.conn.shape[0]

    @property
    def volumes(self):
        """Initial element volumes 2 pi r A (m3), exact for bilinear quadrilaterals."""
        x = self.X[self.conn]  # (ne, 4, 2)
        r0, z0 = x[:, 0, 0], x[:, 0, 1]
        r1, z1 = x[:, 2, 0], x[:, 2, 1]
        return np.pi * (r1**2 - r0**2) * (z1 - z0)

    def node_grid(self, values):
        """Node values reshaped to (nz + 1, nr + 1) on the logical grid."""
        return values.reshape(self.nz + 1, self.nr + 1)


def build_model(nr, nz, radius, height, symmetric) -> Model:
    """Structured mesh of the powder column; nodes numbered row by row (r fastest)."""
    r = np.linspace(0.0, radius, nr + 1)
    z = np.linspace(0.0, height, nz + 1)
    R, Z = np.meshgrid(r, z)
    X = np.column_stack([R.ravel(), Z.ravel()])
    ids = np.arange(X.shape[0]).reshape(nz + 1, nr + 1)
    conn = np.column_stack([ids[:-1, :-1].ravel(), ids[:-1, 1:].ravel(), ids[1:, 1:].ravel(),
                            ids[1:, :-1].ravel()])
    mesh = MeshQuad(X.T.copy(), conn.T.copy())
    basis = Basis(mesh, ElementVector(ElementQuad1()), intorder=2)
    nodal = basis.nodal_dofs  # (2, nn)
    dofs = np.empty((conn.shape[0], 8), dtype=np.int64)
    for a in range(4):
        for c in range(2):
            dofs[:, 2 * a + c] = nodal[c, conn[:, a]]
    pts, wts = get_quadrature(RefQuad, 2)  # on [0, 1]^2
    qp = np.ascontiguousarray((2.0 * pts - 1.0).T)
    qw = np.ascontiguousarray(4.0 * wts)
    ndof = basis.N
    rows = np.repeat(dofs, 8, axis=1).ravel()
    cols = np.tile(dofs, (1, 8)).ravel()
    keys = rows * ndof + cols
    uniq = np.unique(keys)
    pos = np.searchsorted(uniq, keys).reshape(conn.shape[0], 8, 8)
    indices = (uniq % ndof).astype(np.int64)
    counts = np.bincount(uniq // ndof, minlength=ndof)
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    tol = 1e-12 * max(radius, height)
    axis = mesh.nodes_satisfying(lambda x: x[0] < tol)
    wall = mesh.nodes_satisfying(lambda x: x[0] > radius - tol)
    top = mesh.nodes_satisfying(lambda x: x[1] > height - tol)
    bottom = mesh.nodes_satisfying(lambda x: x[1] < tol)
    fixed = np.zeros(ndof, dtype=np.bool_)
    fixed[nodal[0, axis]] = True
    fixed[nodal[0, wall]] = True
    fixed[nodal[1, top]] = True
    fixed[nodal[1, bottom]] = True
    # friction acts on wall nodes that are not on a punch face
    wall_free = np.array([n for n in wall if n not in set(top) | set(bottom)], dtype=np.int64)
    wall_free = wall_free[np.argsort(X[wall_free, 1])]
    return Model(nr, nz, radius, height, symmetric, mesh, X, conn, dofs, qp, qw, indptr,
                 indices, pos, fixed, nodal[1, top].astype(np.int64),
                 nodal[1, bottom].astype(np.int64), wall_free,
                 nodal[0, wall_free].astype(np.int64), nodal[1, wall_free].astype(np.int64))


# ----------------------------------------------------------------------------------
# the solver state and one increment
# ----------------------------------------------------------------------------------


@dataclass
class State:
    """Converged state at the end of a step."""

    U: np.ndarray
    ee: np.ndarray
    rho: np.ndarray
    sig: np.ndarray
    fint: np.ndarray
    wall_force: np.ndarray
    wall_normal: np.ndarray

    def copy(self):
        return State(*(a.copy() for a in (self.U, self.ee, self.rho, self.sig, self.fint,
                                          self.wall_force, self.wall_normal)))


class Solver:
    """Newton solution of one increment of punch displacement at a time."""

    def __init__(self, model: Model, mats, nrows, card, rho0, mu_of_rho, slip_length=None,
                 bottom_moves=False):
        self.m = model
        self.mats = mats
        self.nrows = nrows
        self.card = np.ascontiguousarray(card, dtype=np.int64)
        self.mu_of_rho = mu_of_rho
        self.slip_length = 1e-4 * model.height if slip_length is None else slip_length
        self.bottom_moves = bottom_moves  # full double-ended model: the lower punch rises
        ng = model.ne * model.qp.shape[0]
        self.ng = ng
        nw = model.wall_r.shape[0]
        nq = model.qp.shape[0]
        rho_gp = np.repeat(np.broadcast_to(np.asarray(rho0, float), (model.ne,)), nq)
        self.state = State(np.zeros(model.ndof), np.zeros((ng, 4)), rho_gp.copy(),
                           np.zeros((ng, 4)), np.zeros(model.ndof), np.zeros(nw), np.zeros(nw))
        self.data = np.zeros(model.indices.shape[0])
        self.status = np.zeros(ng, dtype=np.int64)
        self.newton_iterations = 0
        self.time_update = 0.0
        self.time_solve = 0.0
        self.last_dU = np.zeros(model.ndof)
        self.last_dtop = 0.0
        # the wall node each friction node takes its density from: its neighbouring GPs
        wall_elems = [np.where((model.conn == n).any(axis=1))[0] for n in model.wall_nodes]
        nq = model.qp.shape[0]
        self.wall_gps = [np.concatenate([np.arange(e * nq, e * nq + nq) for e in es])
                         for es in wall_elems]

    def wall_mu(self, rho):
        if self.mu_of_rho is None:
            return np.zeros(len(self.wall_gps))
        return np.array([self.mu_of_rho(float(rho[g].mean())) for g in self.wall_gps])

    def step(self, dtop, max_iter=25):
        """Try one increment of the top punch displacement ``dtop`` (m, negative down).

        Returns ``(new_state, iterations)`` or ``(None, reason)``.
        """
        m = self.m
        s0 = self.state
        # initial guess: the previous increment scaled, or uniform axial strain
        dbottom = -dtop if self.bottom_moves else 0.0
        if self.last_dtop != 0.0 and np.sign(self.last_dtop) == np.sign(dtop):
            dU = self.last_dU * (dtop / self.last_dtop)
        else:
            dU = np.zeros(m.ndof)
            zc = m.X[:, 1] + s0.U[1::2]
            zb = s0.U[m.bottom_z[0]]
            zt = m.height + s0.U[m.top_z[0]]
            dU[1::2] = dbottom + (dtop - dbottom) * (zc - zb) / (zt - zb)
        dU[m.fixed] = 0.0
        dU[m.top_z] = dtop
        dU[m.bottom_z] = dbottom
        ee = np.empty_like(s0.ee)
        rho = np.empty_like(s0.rho)
        sig = np.empty_like(s0.sig)
        fint = np.empty(m.ndof)
        force = np.zeros(m.wall_r.shape[0])
        normal = np.zeros(m.wall_r.shape[0])
        mu = self.wall_mu(s0.rho)
        # penalty stiffness: full friction is mobilised over a slip of slip_length
        n_ref = np.maximum(s0.wall_normal, 0.0)
        k_t = mu * n_ref / self.slip_length
        free = ~m.fixed
        norm_old = np.inf
        alpha = 1.0
        direction = None
        for it in range(max_iter):
            t0 = _time.perf_counter()
            nfail, detmin = assemble(m.X, s0.U, dU, m.conn, m.dofs, m.qp, m.qw, self.mats,
                                     self.nrows, self.card, s0.ee, s0.rho, ee, rho, sig,
                                     self.status, fint, self.data, m.pos)
            self.time_update += _time.perf_counter() - t0
            if nfail:
                if direction is not None and alpha > 1 / 16:
                    alpha *= 0.5
                    dU -= alpha * direction
                    continue
                return None, "material point failed"
            if detmin <= 0:
                return None, "inverted element"
            res = fint.copy()
            wall_friction(m.indptr, m.indices, self.data, fint, dU, m.wall_r, m.wall_z, mu,
                          k_t, s0.wall_force, res, force, normal)
            res[m.fixed] = 0.0
            norm = np.abs(res).max()
            scale = np.abs(fint[m.fixed]).max() + 1e-30
            self.newton_iterations += 1
            if norm <= NEWTON_TOL * scale:
                return State(s0.U + dU, ee, rho, sig, fint, force, normal), it + 1
            if direction is not None and norm > norm_old and alpha > 1 / 16:
                alpha *= 0.5
                dU -= alpha * direction
                continue
            if not np.isfinite(norm):
                return None, "non-finite residual"
            t0 = _time.perf_counter()
            apply_constraints(m.indptr, m.indices, self.data, m.fixed)
            try:
                step = -self._solve(res)
            except (RuntimeError, np.linalg.LinAlgError):
                return None, "singular tangent"
            self.time_solve += _time.perf_counter() - t0
            step[~free] = 0.0
            direction = step
            alpha = 1.0
            norm_old = norm
            dU = dU + step
        return None, "Newton did not converge"

    def _solve(self, rhs):
        """Solve K x = rhs: dense LAPACK for small models, SuperLU otherwise."""
        m = self.m
        if m.ndof <= DENSE_LIMIT:
            K = _dense(m.indptr, m.indices, self.data, m.ndof)
            return np.linalg.solve(K, rhs)
        # the CSR arrays of K are the CSC arrays of K^T
        KT = sp.csc_matrix((self.data, m.indices, m.indptr), shape=(m.ndof, m.ndof))
        return spla.splu(KT).solve(rhs, trans="T")

    def accept(self, state, dtop):
        self.last_dU = state.U - self.state.U
        self.last_dtop = dtop
        self.state = state


# ----------------------------------------------------------------------------------
# outputs of a state
# ----------------------------------------------------------------------------------


def punch_forces(model: Model, state: State) -> tuple[float, float]:
    """Upper and lower punch forces (N, compression positive)."""
    return -state.fint[model.top_z].sum(), state.fint[model.bottom_z].sum()


def wall_pressure(model: Model, state: State, z_sensor: float) -> float:
    """Radial die-wall pressure (Pa, compression positive) at height ``z_sensor`` (m).

    The nodal wall reactions divided by their tributary areas, interpolated in z.
    """
    z = model.X[model.wall_nodes, 1] + state.U[model.wall_z]
    zz = np.concatenate([[state.U[model.bottom_z[0]]], z,
                         [model.height + state.U[model.top_z[0]]]])
    length = 0.5 * (zz[2:] - zz[:-2])
    p = state.wall_normal / (TWO_PI * model.radius * length)
    return float(np.interp(z_sensor, z, p))


def gauss_fields(model: Model, state: State) -> dict:
    """Element-averaged stress (tension positive), p, q and rho on the node grid."""
    nq = model.qp.shape[0]
    s = state.sig.reshape(model.ne, nq, 4).mean(axis=1)
    rho = state.rho.reshape(model.ne, nq).mean(axis=1)
    p = -(s[:, 0] + s[:, 1] + s[:, 2]) / 3
    d = s[:, :3] + p[:, None]
    q = np.sqrt(1.5 * ((d**2).sum(axis=1) + 2 * s[:, 3] ** 2))
    elem = {"sigma_rr": s[:, 0], "sigma_zz": s[:, 1], "sigma_tt": s[:, 2], "sigma_rz": s[:, 3],
            "p": p, "q": q, "rho": rho}
    nn = model.X.shape[0]
    count = np.bincount(model.conn.ravel(), minlength=nn)
    out = {}
    for k, v in elem.items():
        acc = np.bincount(model.conn.ravel(), weights=np.repeat(v, 4), minlength=nn)
        out[k] = model.node_grid(acc / count)
    return out


# ----------------------------------------------------------------------------------
# the die-compaction driver
# ----------------------------------------------------------------------------------

STAGE_LOAD, STAGE_UNLOAD = 0, 1
FIELD_NAMES = {
    "sigma_rr": ("Pa", "radial stress (tension positive)"),
    "sigma_zz": ("Pa", "axial stress (tension positive)"),
    "sigma_tt": ("Pa", "hoop stress (tension positive)"),
    "sigma_rz": ("Pa", "shear stress"),
    "p": ("Pa", "hydrostatic stress (compression positive)"),
    "q": ("Pa", "von Mises stress"),
    "rho": ("1", "plastic (out-of-die) relative density"),
}


def _mu_function(friction):
    if friction is None:
        return None
    if callable(friction):
        return friction
    if isinstance(friction, tuple):
        rho_t, mu_t = (np.asarray(a, float) for a in friction)
        return lambda r: float(np.interp(r, rho_t, mu_t))
    mu = float(friction)
    if not (0.0 <= mu <= 2.0 and np.isfinite(mu)):
        raise ParameterError(f"friction must be a coefficient in [0, 2], got {friction!r}")
    if mu == 0.0:
        return None
    return lambda r: mu


class _Recorder:
    """Collects the step variables of DESIGN.md 4.3 from converged states."""

    def __init__(self, model, area, symmetric, z_sensor, gap0):
        self.m = model
        self.area = area
        self.sym = symmetric
        self.z_sensor = z_sensor
        self.gap0 = gap0
        self.rows = []

    def gap(self, state):
        h = self.m.height + state.U[self.m.top_z[0]] - state.U[self.m.bottom_z[0]]
        return 2 * h if self.sym else h

    def record(self, state, stage):
        ft, fb = punch_forces(self.m, state)
        # net axial force of the wall on the powder (upwards +); zero by symmetry when
        # double-ended, where the gross force says how much friction there is
        wall = 0.0 if self.sym else float(state.wall_force.sum())
        gross = float(np.abs(state.wall_force).sum()) * (2 if self.sym else 1)
        st = ft / self.area
        sb = st if self.sym else fb / self.area
        self.rows.append((self.gap(state), st, sb, wall_pressure(self.m, state, self.z_sensor),
                          wall, gross, stage))

    def snapshot(self):
        return len(self.rows)


def _fields_on_grid(model, state, n_r, n_z):
    """Fields on (z_hat, r_hat) over the whole tablet (the half model mirrored)."""
    from scipy.interpolate import RegularGridInterpolator

    nodal = gauss_fields(model, state)
    if model.symmetric:
        nodal["sigma_rz"][0, :] = 0.0  # shear vanishes on the symmetry plane
    ri = np.linspace(0, 1, model.nr + 1)
    zi = np.linspace(0, 1, model.nz + 1)
    r_hat = np.linspace(0, 1, n_r)
    z_hat = np.linspace(0, 1, n_z)
    if model.symmetric:
        zl = np.abs(2 * z_hat - 1)  # distance from mid-plane, in half heights
    else:
        zl = z_hat
    Zl, Rh = np.meshgrid(zl, r_hat, indexing="ij")
    out = {}
    for k, v in nodal.items():
        f = RegularGridInterpolator((zi, ri), v)
        val = f(np.column_stack([Zl.ravel(), Rh.ravel()])).reshape(Zl.shape)
        if model.symmetric and k == "sigma_rz":
            val = val * np.where(z_hat[:, None] < 0.5, -1.0, 1.0)
        out[k] = val
    return r_hat, z_hat, out


def _one_blas_thread(fn):
    """Run ``fn`` on one BLAS thread: a simulation is one task on one core, and a
    multi-threaded BLAS on a busy machine (or beside other Dask workers) costs many
    times what it saves on these small dense solves."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with threadpool_limits(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return wrapper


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
    unload_increments: int = 20,
    fill_height: float = 10e-3,
    die_diameter: float = 11.28e-3,
    punch_speed: float = 0.2e-3,
    sensor_height: float | None = None,
    field_grid: tuple[int, int] = (21, 21),
    max_wall_time: float = 300.0,
    half_model: bool = True,
):
    """Axisymmetric FE die compaction of one formulation to one or several targets.

    ``tables``: a DPCTable or a list of them, with ``card`` (one index per element,
    elements numbered row by row from the lower punch, r fastest) choosing each
    element's table. ``fill_density`` is a number or one value per element (a blend);
    the in-die density ``rho_m`` is then the solid volume over the die volume.
    Targets: ``to_density`` (in-die relative density) or ``to_pressure`` (upper punch
    stress, Pa), a number or a list; one loading run serves all targets, and
    each unloading branches from the state saved at its target. ``friction``: a
    coefficient, a ``(rho, mu)`` table pair or a function of density. ``mesh``: a name
    of :data:`MESHES` or ``(n_r, n_z)`` for the modelled part (the upper half when
    double-ended; ``half_model=False`` models the whole height with both punches moving,
    to check the symmetry). The die-wall sensor sits at mid-height for a double-ended
    press and
    at ``sensor_height`` (m above the lower punch, default a quarter of the fill height)
    for a single-ended one.

    Returns one result Dataset (DESIGN.md 4.3) per target: a single Dataset for a scalar
    target, else a list. ``status`` is ``ok`` or why the run stopped; a failed run still
    returns what it computed.
    """
    from .dpc import DPCTable

    if isinstance(tables, DPCTable):
        tables = [tables]
    if (to_density is None) == (to_pressure is None):
        raise ParameterError("give exactly one of to_density and to_pressure")
    scalar = np.ndim(to_density if to_density is not None else to_pressure) == 0
    kind = "density" if to_density is not None else "pressure"
    targets = np.atleast_1d(np.asarray(to_density if to_density is not None else to_pressure,
                                       dtype=float))
    rho0_elem = np.asarray(fill_density, dtype=float)
    if not ((rho0_elem > 0) & (rho0_elem < 1)).all():
        raise ParameterError(f"fill_density must be in (0, 1), got {fill_density!r}")
    if kind == "density" and not ((targets > rho0_elem.max()) & (targets < 1)).all():
        raise ParameterError(f"to_density must lie between the fill density "
                             f"{float(rho0_elem.max())} and 1, got {targets.tolist()}")
    if kind == "pressure" and not ((targets > 0) & np.isfinite(targets)).all():
        raise ParameterError(f"to_pressure must be positive (Pa), got {targets.tolist()}")
    order = np.argsort(targets)
    nr, nz = mesh_size(mesh)
    radius = die_diameter / 2
    symmetric = double_ended and half_model
    h_model = fill_height / 2 if symmetric else fill_height
    model = build_model(nr, nz, radius, h_model, symmetric)
    if card is None:
        card = np.zeros(model.ne, dtype=np.int64)
    card = np.asarray(card, dtype=np.int64)
    if card.shape != (model.ne,) or card.min() < 0 or card.max() >= len(tables):
        raise ParameterError(f"card: need {model.ne} element indices into {len(tables)} tables")
    if rho0_elem.ndim and rho0_elem.shape != (model.ne,):
        raise ParameterError(f"fill_density: need a number or {model.ne} element values")
    # the in-die relative density of the blend: solid volume over die volume
    rho0 = float(np.sum(rho0_elem * model.volumes) / model.volumes.sum()) if rho0_elem.ndim \
        else float(rho0_elem)
    mats, nrows = pack_tables(tables)
    solver = Solver(model, mats, nrows, card, rho0_elem, _mu_function(friction),
                    bottom_moves=double_ended and not half_model)
    area = np.pi * radius**2
    if symmetric:
        z_sensor = 0.0
    elif double_ended:
        z_sensor = 0.5 * fill_height  # the die centre, where the punches meet
    else:
        z_sensor = 0.25 * fill_height if sensor_height is None else float(sensor_height)
    rec = _Recorder(model, area, symmetric, z_sensor, fill_height)
    rec.record(solver.state, STAGE_LOAD)
    scale = 0.5 if double_ended else 1.0

    def top_disp_for_density(rho_m):
        return (rho0 * fill_height / rho_m - fill_height) * scale

    if kind == "density":
        d_full = top_disp_for_density(targets.max())
    else:
        d_full = top_disp_for_density(0.99)
    d_limit = top_disp_for_density(0.995)
    dd_nominal = d_full / increments
    t_start = _time.perf_counter()
    status = "ok"
    cutbacks = 0
    d = 0.0
    dd = dd_nominal
    branches = {}
    ti = 0
    easy = 0

    def over_time():
        return _time.perf_counter() - t_start > max_wall_time

    def sigma_top(state):
        return punch_forces(model, state)[0] / area

    while ti < len(order):
        if over_time():
            status = f"wall-clock budget of {max_wall_time:g} s exceeded during loading"
            break
        goal = targets[order[ti]]
        step_d = dd
        hit = False
        if kind == "density":
            d_goal = top_disp_for_density(goal)
            if d + step_d <= d_goal + 1e-12 * abs(d_goal):
                step_d = d_goal - d
                hit = True
        elif d + step_d < d_limit:
            step_d = d_limit - d
        new, info = solver.step(step_d)
        if new is None:
            cutbacks += 1
            dd *= 0.5
            easy = 0
            if abs(dd) < 1e-5 * abs(dd_nominal):
                rho_now = rho0 * fill_height / rec.gap(solver.state)
                status = f"loading stopped at rho_m = {rho_now:.4f}: {info}"
                break
            continue
        if kind == "pressure" and sigma_top(new) >= goal:
            new, info, step_d = _cut_to_stress(solver, step_d, goal, sigma_top, new, info,
                                               1e-6 * goal, 1e-3 * goal)
            if new is None:
                status = f"could not meet the target pressure: {info}"
                break
            hit = True
        solver.accept(new, step_d)
        d += step_d
        rec.record(new, STAGE_LOAD)
        easy = easy + 1 if info <= 5 else 0
        if easy >= 2 and abs(dd) < abs(dd_nominal):
            dd = max(dd * 1.5, dd_nominal) if dd_nominal < 0 else dd
        if hit:
            branches[order[ti]] = (solver.state.copy(), solver.last_dU.copy(), solver.last_dtop,
                                   rec.snapshot())
            ti += 1
        elif kind == "pressure" and d <= d_limit:
            status = "target pressure not reached before rho_m = 0.995"
            break
    load_time = _time.perf_counter() - t_start
    results = []
    base_rows = list(rec.rows)
    for i in range(len(targets)):
        if i not in branches:
            results.append(_result(model, base_rows, None, None, rho0, fill_height, die_diameter,
                                   punch_speed, double_ended, solver, status or "not reached",
                                   load_time, cutbacks, field_grid, mesh))
            continue
        state, last_dU, last_dtop, n_rows = branches[i]
        rows = base_rows[:n_rows]
        load_fields = _fields_on_grid(model, state, *field_grid)
        unload_fields = None
        st_i = "ok"
        t0 = _time.perf_counter()
        if unload:
            solver.state = state.copy()
            solver.last_dU, solver.last_dtop = last_dU, last_dtop
            rec.rows = list(rows)
            st_i = _unload(solver, rec, tables, card, model, area, unload_increments,
                           max_wall_time, sigma_top)
            rows = rec.rows
            unload_fields = _fields_on_grid(model, solver.state, *field_grid)
        results.append(_result(model, rows, load_fields, unload_fields, rho0, fill_height,
                               die_diameter, punch_speed, double_ended, solver,
                               st_i if status == "ok" else status,
                               load_time + _time.perf_counter() - t0, cutbacks, field_grid, mesh))
    return results[0] if scalar else results


def _cut_to_stress(solver, step, goal, sigma_top, new, info, tol, accept):
    """Shorten the last increment ``step`` so that the punch stress equals ``goal`` (Pa).

    Regula falsi on the fraction of the increment between the current state and ``new``
    (which bracket the goal), to ``tol``; returns ``(state, info, step)`` or, when no
    fraction comes within ``accept``, ``(None, reason, step)``.
    """
    lo, f_lo = 0.0, sigma_top(solver.state) - goal
    hi, f_hi = 1.0, sigma_top(new) - goal
    best = (new, info, step)
    for _ in range(30):
        frac = hi - f_hi * (hi - lo) / (f_hi - f_lo) if f_hi != f_lo else 0.5 * (lo + hi)
        if not lo < frac < hi:
            frac = 0.5 * (lo + hi)
        cand, inf = solver.step(frac * step)
        if cand is None:
            hi = frac
            continue
        f = sigma_top(cand) - goal
        best = (cand, inf, frac * step)
        if abs(f) <= tol:
            return best
        if (f > 0) == (f_hi > 0):
            hi, f_hi = frac, f
        else:
            lo, f_lo = frac, f
    if abs(sigma_top(best[0]) - goal) <= accept:
        return best
    return None, "secant on the last increment did not converge", step


UNLOAD_OVERSHOOT = 0.01  # end of unloading: punch tension kept when the cut to 0 fails


def _unload(solver, rec, tables, card, model, area, n_unload, max_wall_time, sigma_top):
    """Raise the upper punch until its force is zero; returns the status string.

    The last increment is cut back to zero punch stress (:func:`_cut_to_stress`); when no
    shorter increment converges, the whole one is kept if its punch tension is below
    ``UNLOAD_OVERSHOOT`` of the peak stress."""
    t0 = _time.perf_counter()
    peak = sigma_top(solver.state)
    if peak <= 0:
        return "ok"
    rho_mean = float(solver.state.rho.mean())
    t = tables[int(np.bincount(card).argmax())].at(rho_mean)
    E, nu = float(t["E"]), float(t["nu"])
    dzz = E * (1 - nu) / ((1 + nu) * (1 - 2 * nu))
    h = model.height + solver.state.U[model.top_z[0]]
    du_nominal = peak / dzz * h / n_unload
    du = du_nominal
    solver.last_dtop = 0.0
    for _ in range(20 * n_unload):
        if _time.perf_counter() - t0 > max_wall_time:
            return f"wall-clock budget of {max_wall_time:g} s exceeded during unloading"
        new, info = solver.step(du)
        if new is None:
            du *= 0.5
            if du < 1e-6 * du_nominal:
                return f"unloading stopped: {info}"
            continue
        s = sigma_top(new)
        if s <= 1e-9 * peak:
            if s < -1e-6 * peak:
                cut, why, du_cut = _cut_to_stress(solver, du, 0.0, sigma_top, new, info,
                                                  1e-6 * peak, 1e-4 * peak)
                if cut is not None:
                    new, info, du = cut, why, du_cut
                elif s < -UNLOAD_OVERSHOOT * peak:
                    return f"unloading stopped: {why}"
                # else: shorter increments fail where the whole one converged (a point
                # reaching the shear apex as the punch lets go); keep its small tension
            solver.accept(new, du)
            rec.record(new, STAGE_UNLOAD)
            return "ok"
        solver.accept(new, du)
        rec.record(new, STAGE_UNLOAD)
        if info <= 4:
            du = min(du * 1.5, du_nominal)
    return "unloading did not release the punch force"


def _result(model, rows, load_fields, unload_fields, rho0, fill_height, die_diameter,
            punch_speed, double_ended, solver, status, wall, cutbacks, field_grid, mesh):
    import xarray as xr

    from .point import STAGE_FLAGS

    a = np.array(rows, dtype=float).reshape(-1, 7)
    gap, st, sb, sr, wall_f, gross, stage = a.T
    gap_speed = punch_speed * (2 if double_ended else 1)
    time = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(gap)))]) / gap_speed
    ds = xr.Dataset(
        {
            "time": ("step", time, {"units": "s", "long_name": "time"}),
            "height": ("step", gap, {"units": "m", "long_name": "punch gap"}),
            "rho_m": ("step", rho0 * fill_height / gap,
                      {"units": "1", "long_name": "in-die relative density"}),
            "sigma_top": ("step", st, {"units": "Pa",
                                       "long_name": "upper punch stress (compression +)"}),
            "sigma_bottom": ("step", sb, {"units": "Pa",
                                          "long_name": "lower punch stress (compression +)"}),
            "sigma_r": ("step", sr, {"units": "Pa", "long_name": "radial stress at the die-wall "
                                     "sensor (compression +)"}),
            "wall_force": ("step", wall_f, {"units": "N", "long_name": "net axial friction "
                                            "force of the die wall on the powder (upwards +)"}),
            "wall_force_gross": ("step", gross, {"units": "N", "long_name": "sum of the "
                                                 "magnitudes of the wall friction forces"}),
            "stage": ("step", stage.astype(np.int8), {"units": "1", "long_name": "stage",
                                                      **STAGE_FLAGS}),
        },
        coords={"step": ("step", np.arange(len(time)), {"units": "1", "long_name": "step"})},
    )
    stages = [(n, f) for n, f in (("load", load_fields), ("unload", unload_fields)) if f]
    if stages:
        r_hat, z_hat = stages[0][1][0], stages[0][1][1]
        ds = ds.assign_coords(
            r_hat=("r_hat", r_hat, {"units": "1", "long_name": "radius / die radius"}),
            z_hat=("z_hat", z_hat, {"units": "1", "long_name": "height / tablet height"}),
            field_stage=("field_stage", [n for n, _ in stages],
                         {"long_name": "stage at whose end the fields are taken"}),
        )
        for k, (units, long) in FIELD_NAMES.items():
            ds[k] = (("field_stage", "z_hat", "r_hat"), np.stack([f[2][k] for _, f in stages]),
                     {"units": units, "long_name": long})
    ds.attrs.update(
        model="fem",
        mesh=f"{model.nr}x{model.nz}" + (" (upper half, symmetric)" if model.symmetric else ""),
        mesh_name=str(mesh),
        die_diameter=float(die_diameter),
        fill_height=float(fill_height),
        fill_density=float(rho0),
        double_ended=int(bool(double_ended)),
        increments=int(len(time) - 1),
        newton_iterations=int(solver.newton_iterations),
        cutbacks=int(cutbacks),
        wall_time_s=float(wall),
        time_stress_update_assembly_s=float(solver.time_update),
        time_linear_solve_s=float(solver.time_solve),
        status=status,
    )
    return ds
