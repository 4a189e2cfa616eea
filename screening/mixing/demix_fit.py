"""Demixing as a constrained fit with the blend model (issue 13; docs/notes/blend-model.md).

The unknown card X (the target) is the card that, blended by the model of
:mod:`screening.mixing.blend` with the known cards, best reproduces every known
formulation containing it. Each known formulation F_j is a blend of *phases*: ``w_j`` of
X, and the rest ``R_j`` (of composition ``(F_j - w_j X) / (1 - w_j)``), which is

* a known card of R_j's composition (the composite end of a line, as in Fig 7), or
* the known pure cards of R_j's components in R_j's proportions, or
* an unknown composite U (one per distinct R_j, as in Fig 6), fitted alongside X.

For a pure target ``{X: 1}`` every input containing X is a formulation to reproduce (all
of them, on a line or not) and every other input a known card. For a target that is
itself a blend, the inputs must lie on one line through it (``w_j`` its position).

Steps, each a least-squares fit over *all* formulations together:

1. true and fill densities: Eq 24 and its ``1 / (rho_t rho0)`` analogue;
2. each unknown's loading curve ``e(s) = ln(rho_m(s) / rho0)`` as a function of its own
   stress (Pa): monotone, piecewise linear in ``t = ln(1 + s / 1 MPa)`` with positive
   increments on :data:`N_NODES` nodes (:class:`LoadingCurve`) spaced evenly in the
   strain of a first estimate of the curve (:func:`strain_nodes`: even in density, where
   p_b and E vary, not in log stress, which crowded the dense states into three nodes),
   fitted with the model's stress partition to every formulation's ``rho_m(sigma)``
   (scipy ``least_squares``, a second-difference penalty keeps it smooth); the transfer
   ratio of each formulation is the model's (Eq 6 read from the formulation's own
   die-wall stress ratio);
3. with the partition fixed, the elastic recovery ``rho_m / rho >= 1`` of the unknowns from
   B3, then nu, beta, d, R, alpha (B4) and the compliance ``1 / M`` (B5') as
   piecewise-linear functions of each unknown's density (on 8-16 nodes, two per tablet
   spacing of the measured formulations, 16 where all are computed cards:
   :meth:`_Linear.n_rho`), by bounded linear least squares (scipy ``lsq_linear``) with
   the physical constraints inside the fit: ``nu`` in [0, 0.449], ``beta`` in [1, 89]
   degree, ``d`` and ``R`` non-decreasing and >= 0, ``alpha`` in [0, :data:`ALPHA_MAX`],
   E non-decreasing and in [:data:`E_MIN`, :data:`E_MAX`], a second-difference penalty
   (smooth in density). Each formulation's residuals are divided by its scatter (the
   rms deviation of its per-tablet values about a quadratic in density, at least
   :data:`SCATTER_FLOOR`);
4. where the data do not determine one of X's parameters (its fit rests on a bound, or the
   data contradict the B4/B5' average by more than :data:`MAX_CHI` scatters), it comes
   from elsewhere and the card says so (``not_determined``, and ``not_determined_from``
   per parameter): a prior for each, the formulations' own values extrapolated to X by
   the geometric rule for E and d (:meth:`_Linear.prior`); for E a second candidate, X's
   own elastic recovery in the die, ``ln(rho_m / rho) = p / K = s (1 + 2 K0) (1 - 2 nu)
   / E`` at X's own stress (the relation that keys a parametrised card,
   :meth:`_Linear.modulus_from_recovery`), taken where the recovery determines it and it
   reproduces the formulations' unloading (B5') at least as well as the prior. X's
   plastic density is then re-derived from its elasticity by the same relation and the
   parameters fitted again (a prior modulus a factor 2 off squeezes the card's densities);
5. the table: X's values on the supported densities, continued to the fill and to full
   density by section 3.4 (:func:`screening.cards.extrapolation.build_table`), ``p_b``
   made consistent with X's fitted loading curve (B6; p_b is never demixed directly);
   :func:`~screening.mixing.physical.physical_problems` is the last guard.

The card carries ``fit_residual`` (rms in rho_m and per parameter, in units of the scatter),
``supported_rho`` (the densities of X the data determine, :func:`determined_range`),
``not_determined`` and the phases. A route is refused
(:class:`~screening.errors.UserError`) only where the data cannot determine the card: fewer
formulations than unknown cards, no lever (every formulation holds X at one fraction), or
X too small a share of every formulation; the message names the formulation that, pressed
next, would determine it.
"""

from __future__ import annotations

import json

import numpy as np
import xarray as xr
from scipy.optimize import least_squares, lsq_linear

from screening.cards.card import composition_of, make_card
from screening.cards.extrapolation import build_table, pb_high
from screening.errors import UserError
from screening.mixing.blend import (
    BlendModel,
    consistent_pb,
    constrained_modulus,
    youngs_modulus,
)
from screening.mixing.component import component_of
from screening.mixing.line import line_positions
from screening.mixing.partition import partition
from screening.mixing.physical import physical_problems
from screening.mixing.transfer import blend_a
from solver.errors import ParameterError
from solver.material.dpc import DPCTable

N_NODES = 19            # loading-curve nodes in t = ln(1 + s / S1)
N_RHO = (8, 16)        # density nodes of the parameter functions: at least, at most
NODES_PER_TABLET = 2   # nodes per tablet spacing of the measured formulations
N_SIGMA_FIT = 32       # stress levels per formulation in the loading fit
N_T_LINEAR = 7         # stress nodes of the recovery and die-wall fits
S1 = 1e6               # Pa
START_SCALES = (1.25, 1.0, 0.85, 0.7, 0.55, 0.4)  # strain factors of the first estimates
RHO_M_SCALE = 0.002    # residual unit of the loading fit (in-die density)
SMOOTH = 0.1           # weight of the second-difference penalties
SMOOTH_CURVE = 0.2     # the same for the loading curves (second differences of log slopes)
NU_MAX = 0.449
E_MIN = 5e7            # Pa: the fit's bounds on a demixed E
E_MAX = 6e10
MIN_SHARE = 0.2        # X must fill at least this share of the die in some formulation
MIN_LEVER = 0.05       # the spread of X's fractions that separates X from a composite
MAX_CHI = 4.0          # rms residual (in scatter units) beyond which E, nu are not determined
SCATTER_FLOOR = {"nu": 0.005, "beta": 0.5, "d": 0.02, "R": 0.01, "alpha": 0.002,
                 "E": 0.02}  # abs / rel
ALPHA_MAX = 0.1        # the fit's bound on the transition-surface parameter alpha
RELATIVE = {"d", "E"}  # scatter relative to the value
COMP_TOL = 1e-6
D_MIN = 1e3            # Pa: a demixed cohesion at or below this rests on its bound
PRIOR_BOUNDS = {"E": (E_MIN, E_MAX), "d": (1e4, 5e7), "nu": (0.05, 0.40),
                "beta": (30.0, 75.0), "R": (0.1, 1.5), "alpha": (0.0, ALPHA_MAX)}


class CurveComponent:
    """A component given by arrays (an unknown card during the fit): what
    :func:`~screening.mixing.partition.partition` reads from a
    :class:`~screening.mixing.component.Component`."""

    def __init__(self, s, rm, rho0, rho_t, n_table=400):
        self.s = np.asarray(s, float)
        self.rm = np.minimum(np.maximum.accumulate(np.asarray(rm, float)), 0.9995)
        self.rho0 = float(rho0)
        self.rho_t = float(rho_t)
        e = np.log(self.rm / self.rho0)
        keep = e > np.maximum.accumulate(np.concatenate([[-np.inf], e[:-1]]))
        self._e, self._s = e[keep], self.s[keep]
        self.e_tab = np.linspace(0.0, float(self._e[-1]), n_table)
        self.s_tab = np.interp(self.e_tab, self._e, self._s)
        self.comp = {}

    def rho_m(self, s):
        return np.interp(s, self.s, self.rm)

    def eps(self, s):
        return np.log(self.rho_m(s) / self.rho0)

    def stress(self, e):
        return np.interp(e, self._e, self._s)


class LoadingCurve:
    """Monotone ``e(s)`` on nodes in ``t = ln(1 + s / S1)``: ``e(t_k) = sum_{j<=k}
    exp(theta_j) dt_j``, linear beyond the last node; rho_m = rho0 exp(e) <= 0.9995."""

    def __init__(self, s_top, rho0, n=N_NODES, t_nodes=None):
        self.t_nodes = np.linspace(0.0, np.log1p(s_top / S1), n) if t_nodes is None \
            else np.asarray(t_nodes, float)
        self.rho0 = rho0
        self.s = np.concatenate([[0.0], S1 * np.expm1(np.linspace(1e-3, np.log1p(
            3 * s_top / S1), 240))])

    def e_of(self, theta, s):
        slopes = np.exp(theta)
        dt = np.diff(self.t_nodes)
        e_nodes = np.concatenate([[0.0], np.cumsum(slopes * dt)])
        t = np.log1p(np.asarray(s, float) / S1)
        e = np.interp(t, self.t_nodes, e_nodes)
        beyond = t > self.t_nodes[-1]
        e[beyond] = e_nodes[-1] + slopes[-1] * (t[beyond] - self.t_nodes[-1])
        return np.minimum(e, np.log(0.9995 / self.rho0))

    def theta_from(self, s, e):
        """Initial parameters from a tabulated curve (s ascending, e(0) = 0)."""
        e_nodes = np.interp(S1 * np.expm1(self.t_nodes), s, e)
        d = np.maximum(np.diff(e_nodes) / np.diff(self.t_nodes), 1e-4)
        return np.log(d)

    def component(self, theta, rho_t):
        e = self.e_of(theta, self.s)
        return CurveComponent(self.s, self.rho0 * np.exp(e), self.rho0, rho_t)


def strain_nodes(comp, s_top, n):
    """``n`` loading-curve nodes in ``t = ln(1 + s / S1)`` from 0 to ``s_top`` (Pa), evenly
    spaced in the in-die strain of ``comp``'s loading curve (a first estimate of the
    unknown's): even in density, where p_b and E vary, rather than in log stress, which
    crowds the dense states into the last few nodes."""
    e = np.log(comp.rm / comp.rho0)
    e_s, s_s = e[np.concatenate([[True], np.diff(e) > 0])], comp.s[np.concatenate(
        [[True], np.diff(e) > 0])]
    e_top = float(np.interp(s_top, comp.s, e))
    sk = np.interp(np.linspace(0.0, e_top, n), e_s, s_s)
    t = np.log1p(np.maximum(sk, 0.0) / S1)
    t[0], t[-1] = 0.0, np.log1p(s_top / S1)
    t = np.maximum.accumulate(t)
    for i in range(1, n):           # at least 1 % of the range between nodes
        t[i] = max(t[i], t[i - 1] + 0.01 * t[-1] / (n - 1))
    return t * (np.log1p(s_top / S1) / t[-1])


def _scaled_start(theta, resid, n_curves, nn, scales=START_SCALES):
    """A second start of the loading fit: the first estimates of the curves, each one's
    strain scaled in turn by the factor of :data:`START_SCALES` that fits the
    formulations best (one residual evaluation per factor). The fit runs from both starts
    and keeps the better end. A formulation's own curve is a poor start for a stiff
    component: from it the fit of the leave-one-out DCPD stalled at 36 times the cost
    (xtol on a kink of the piecewise-linear curves) for some transfer ratios (0.42, 0.45)
    and not for others (0.40, 0.48); the scaled start alone ends worse on smooth
    mixtures (rho_m rms 1.4e-3 against 5e-4)."""
    theta = theta.copy()
    for c in range(n_curves):
        sl = slice(c * nn, (c + 1) * nn)
        costs = []
        for k in scales:
            t = theta.copy()
            t[sl] += np.log(k)
            costs.append(float(np.sum(resid(t) ** 2)))
        theta[sl] += np.log(scales[int(np.argmin(costs))])
    return theta


def _hat(x, nodes):
    """Piecewise-linear interpolation matrix (len(x), len(nodes)), constant beyond."""
    x = np.clip(np.asarray(x, float), nodes[0], nodes[-1])
    H = np.zeros((x.size, nodes.size))
    j = np.clip(np.searchsorted(nodes, x) - 1, 0, nodes.size - 2)
    f = (x - nodes[j]) / (nodes[j + 1] - nodes[j])
    H[np.arange(x.size), j] = 1 - f
    H[np.arange(x.size), j + 1] = f
    return H


def _second_diff(n):
    D = np.zeros((max(n - 2, 0), n))
    for i in range(n - 2):
        D[i, i:i + 3] = (1, -2, 1)
    return D


def comp_name(comp: dict) -> str:
    return "-".join(f"{k}{round(100 * v)}" for k, v in sorted(comp.items(),
                                                            key=lambda kv: (-kv[1], kv[0])))


def _key(comp: dict):
    return tuple(sorted((k, round(v, 6)) for k, v in comp.items() if v > COMP_TOL))


def _scatter(card, k, floor):
    """A formulation's scatter of parameter ``k``: the rms deviation of its per-tablet
    values about a quadratic in density (relative for d and E), at least ``floor``."""
    try:
        rep = json.loads(card.attrs.get("report", "{}"))
        r = np.asarray(rep["rho"], float)
        v = np.asarray(rep[k], float)
    except (KeyError, TypeError, ValueError):
        return floor
    ok = np.isfinite(r) & np.isfinite(v)
    if ok.sum() < 5:
        return floor
    r, v = r[ok], v[ok]
    x = np.log(v) if k in RELATIVE else v
    fit = np.polyval(np.polyfit(r, x, 2), r)
    return max(floor, float(np.sqrt(np.sum((x - fit) ** 2) / (x.size - 3))))


def _tablet_spacing(card):
    """The density spacing (1) a formulation's data resolve: its tablets' (the median
    step between the per-tablet densities of its parametrisation report), or 0 for a
    computed card (mixed, diluted: exact functions of density, no tablets)."""
    try:
        r = np.unique(np.asarray(json.loads(card.attrs["report"])["rho"], float))
    except (KeyError, TypeError, ValueError):
        return 0.0
    r = r[np.isfinite(r)]
    return float(np.median(np.diff(r))) if r.size >= 3 else 0.0


class Formulation:
    """A known formulation: its card, its phases and its stress levels."""

    def __init__(self, card, name, w_x, phases):
        self.card = card
        self.name = name
        self.w = float(w_x)
        self.phases = phases            # [(kind, key, weight)], kind "X" | "known" | "U"
        self.C = component_of(card, name)
        sup = json.loads(card.attrs.get("tablet_rho", "[0, 1]"))
        self.rho_lo, self.rho_hi = min(sup), max(sup)
        # the stress levels the data support: up to the densest tablet (and a margin)
        s_hi = float(np.interp(self.rho_hi + 0.02, self.C.ro, self.C.s))
        top = min(self.C.s_data, 1.1 * s_hi) if s_hi > 0 else self.C.s_data
        self.s_top = top
        s = top * np.linspace(0.0, 1.0, N_SIGMA_FIT + 1)[1:] ** 1.5
        s = s[s >= 0.02 * top]
        self.sigma = s
        self.rho_m = self.C.rho_m(s)
        self.rho = self.C.rho(s)
        self.supported = (self.rho >= self.rho_lo - 0.01) & (self.rho <= self.rho_hi + 0.01)
        self.scatter = {k: _scatter(card, k, f) for k, f in SCATTER_FLOOR.items()}
        self.spacing = _tablet_spacing(card)
        self.comp = composition_of(card)


def _nu_eq6(comp_card, s):
    """Eq 6 with the formulation's own tangent Poisson ratio (its frictionless K0)."""
    nu = comp_card.nu_t(s)
    return 2 * (1 - 2 * nu) / (1 + nu)


def _split(target, cards, names):
    """Formulations (with phases) and known cards; raises where the inputs do not fit."""
    tkey = _key(target)
    pure = len(target) == 1
    X = next(iter(target)) if pure else None
    entries = [(c, n, composition_of(c)) for c, n in zip(cards, names, strict=True)]
    for _, n, cp in entries:
        if _key(cp) == tkey:
            raise UserError(f"demix: {n} already has the target's composition {target}")
    if pure:
        forms = [(c, n, cp, cp.get(X, 0.0)) for c, n, cp in entries if cp.get(X, 0.0) > 1e-9]
        known = [(c, n, cp) for c, n, cp in entries if cp.get(X, 0.0) <= 1e-9]
    else:
        w1, comp1 = line_positions(target, [cp for _, _, cp in entries])
        forms, known = [], []
        for (c, n, cp), x in zip(entries, w1, strict=True):
            if x > 1 - 1e-6:
                known.append((c, n, cp))
            else:
                forms.append((c, n, cp, 1 - x))
    known_by = {_key(cp): (c, n) for c, n, cp in known}
    pure_known = {next(iter(cp)): (c, n) for c, n, cp in known if len(cp) == 1}
    out, unknown = [], {}
    for c, n, cp, w in forms:
        if w >= 1 - 1e-9:
            raise UserError(f"demix: {n} is the target itself")
        rest = {k: (v - w * target.get(k, 0.0)) / (1 - w) for k, v in cp.items()}
        rest = {k: v for k, v in rest.items() if v > COMP_TOL}
        rk = _key(rest)
        if rk in known_by:
            phases = [("X", None, w), ("known", known_by[rk][1], 1 - w)]
        elif all(k in pure_known for k in rest):
            phases = [("X", None, w)] + [("known", pure_known[k][1], (1 - w) * v)
                                         for k, v in sorted(rest.items())]
        else:
            unknown.setdefault(rk, rest)
            phases = [("X", None, w), ("U", rk, 1 - w)]
        out.append((c, n, w, phases))
    return out, {n: c for c, n, _ in known}, unknown


def _suggest(target, forms):
    """The formulation that would best determine the target next: halfway from the
    richest known one to the target, on the same line."""
    f = max(forms, key=lambda f: f.w)
    w_new = min(1.0, f.w + 0.5 * (1 - f.w)) if f.w < 0.95 else 1.0
    parts = {k: w_new * v for k, v in target.items()}
    for k, v in f.comp.items():
        rest = (v - f.w * target.get(k, 0.0)) / (1 - f.w) if f.w < 1 else 0.0
        parts[k] = parts.get(k, 0.0) + (1 - w_new) * rest
    return comp_name({k: v for k, v in parts.items() if v > 1e-4})


def demix_fit(target: dict[str, float], cards, names=None, *,
              model: BlendModel | None = None) -> xr.Dataset:
    """The card of ``target`` fitted to the known formulations (route ``demixed``).

    ``cards``: measured (or any) cards; see the module notes for which are formulations
    to reproduce and which are known cards. ``model``: the blend model (not the paper
    rule; default :class:`~screening.mixing.blend.BlendModel`)."""
    model = model or BlendModel()
    if model.is_paper:
        raise UserError("demix_fit: the paper's rule demixes by Eq 24-29 (demix_paper)")
    names = list(names) if names is not None else [f"card {i}" for i in range(len(cards))]
    target = {k: float(v) for k, v in target.items() if v > 0}
    tname = comp_name(target)
    split, known_cards, unknown = _split(target, cards, names)
    if not split:
        raise UserError(f"demix {tname}: no input contains it")
    forms = [Formulation(c, n, w, ph) for c, n, w, ph in split]
    ukeys = list(unknown)
    n_unknown = 1 + len(ukeys)
    richer = _suggest(target, forms)
    if len(forms) < n_unknown:
        raise UserError(
            f"demix {tname}: {len(forms)} formulation(s) containing it for {n_unknown} "
            f"unknown cards ({tname} and {', '.join(comp_name(unknown[k]) for k in ukeys)}); "
            f"press {richer} (or a card of the composite) to determine it")
    direct = [f for f in forms if all(p[0] != "U" for p in f.phases)]
    if not direct:
        levers = [np.ptp([f.w for f in forms if f.phases[1][1] == k]) for k in ukeys]
        if max(levers) < MIN_LEVER:
            raise UserError(
                f"demix {tname}: every formulation holds it at about the same fraction "
                f"({sorted(round(f.w, 3) for f in forms)}); no lever to separate it from "
                f"the composite: press {richer}")
    known = {n: component_of(c, n) for n, c in known_cards.items()}
    # 1. densities: Eq 24 and its fill analogue, least squares over the formulations
    cols = ["X"] + ukeys
    A = np.zeros((len(forms), len(cols)))
    b_t = np.array([1 / f.C.rho_t for f in forms])
    b_f = np.array([1 / (f.C.rho_t * f.C.rho0) for f in forms])
    for j, f in enumerate(forms):
        for kind, key, u in f.phases:
            if kind == "known":
                kc = known[key]
                b_t[j] -= u / kc.rho_t
                b_f[j] -= u / (kc.rho_t * kc.rho0)
            else:
                A[j, cols.index("X" if kind == "X" else key)] += u
    inv_t = np.linalg.lstsq(A, b_t, rcond=None)[0]
    inv_f = np.linalg.lstsq(A, b_f, rcond=None)[0]
    if (inv_t <= 0).any() or (inv_f <= 0).any():
        raise UserError(f"demix {tname}: the true or fill densities come out non-physical; "
                        f"press {richer}")
    rt = {c: 1 / v for c, v in zip(cols, inv_t, strict=True)}
    r0 = {c: vt / vf for c, vt, vf in zip(cols, inv_t, inv_f, strict=True)}
    if not all(0.05 < v < 0.95 for v in r0.values()):
        raise UserError(f"demix {tname}: fill density {r0['X']:.3g} out of range; "
                        f"press {richer}")

    def inv_fill(kind, key):
        if kind == "known":
            return 1 / (known[key].rho_t * known[key].rho0)
        c = "X" if kind == "X" else key
        return 1 / (rt[c] * r0[c])

    def inv_true(kind, key):
        return 1 / known[key].rho_t if kind == "known" else 1 / rt["X" if kind == "X" else key]

    for f in forms:
        u = np.array([p[2] for p in f.phases])
        vf = u * np.array([inv_fill(p[0], p[1]) for p in f.phases])
        vt = u * np.array([inv_true(p[0], p[1]) for p in f.phases])
        f.y0 = vf / vf.sum()
        f.phi = vt / vt.sum()
    share = max(f.y0[0] for f in forms)
    if share < MIN_SHARE:
        raise UserError(f"demix {tname}: it fills at most {100 * share:.0f} % of the die in "
                        f"the formulations; press {richer} to determine it")
    # the transfer ratio of each formulation on its stress levels
    pairs = model.pairs()
    for f in forms:
        sg = np.concatenate([[0.0], f.sigma])
        if isinstance(model.a, str):
            f.a = _nu_eq6(f.C, sg)
        elif pairs is not None:
            pv = dict(pairs)
            d = pv.pop("default", "tangent-sc")
            default = _nu_eq6(f.C, sg) if isinstance(d, str) else float(d)
            labels = sorted(f.comp)
            f.a = blend_a(labels, np.array([f.comp[k] for k in labels]), pv, default)
        else:
            f.a = float(model.a)
    # 2. loading curves of the unknowns
    s_top = max(f.s_top for f in forms)
    # first estimates: X's curve is the richest formulation's, a composite's the poorest
    # formulation's it enters; the nodes are spaced evenly in that estimate's strain
    first = {"X": max(forms, key=lambda f: f.w)}
    for k in ukeys:
        first[k] = min((f for f in forms if f.phases[1][1] == k), key=lambda f: f.w)
    curves = {c: LoadingCurve(s_top, r0[c], t_nodes=strain_nodes(first[c].C, s_top, N_NODES))
              for c in cols}
    theta0 = [curves[c].theta_from(first[c].C.s, np.log(first[c].C.rm / first[c].C.rho0))
              for c in cols]
    nn = N_NODES - 1          # slopes per loading curve
    theta = np.concatenate(theta0)
    D = _second_diff(nn)
    uses = [[cols.index("X" if p[0] == "X" else p[1]) for p in f.phases if p[0] != "known"]
            for f in forms]

    def components(th):
        return {c: curves[c].component(th[i * nn:(i + 1) * nn], rt[c])
                for i, c in enumerate(cols)}

    def phase_comps(f, cc):
        return [cc["X"] if k == "X" else (cc[key] if k == "U" else known[key])
                for k, key, _ in f.phases]

    def model_of(f, cc):
        comps = phase_comps(f, cc)
        sg = np.concatenate([[0.0], f.sigma])
        p = partition(comps, f.y0, sg, model.rule, a=f.a, iterations=12, tol=5e-4)
        rm = 1 / np.sum(f.phi[:, None] / np.array([c.rho_m(p.s[i])
                                                    for i, c in enumerate(comps)]), axis=0)
        return p, rm[1:]

    def resid_form(f, cc):
        return (model_of(f, cc)[1] - f.rho_m) / RHO_M_SCALE

    def resid(th):
        cc = components(th)
        r = [resid_form(f, cc) for f in forms]
        r += [SMOOTH_CURVE * D @ th[i * nn:(i + 1) * nn] for i in range(len(cols))]
        return np.concatenate(r)

    sizes = [f.sigma.size for f in forms]
    n_res = sum(sizes) + len(cols) * (nn - 2)

    def jac(th):
        """Finite differences, recomputing only the formulations an unknown enters."""
        cc = components(th)
        base = [resid_form(f, cc) for f in forms]
        J = np.zeros((n_res, th.size))
        h = 1e-3
        for i in range(th.size):
            ci = i // nn
            t2 = th.copy()
            t2[i] += h
            cc2 = dict(cc)
            cc2[cols[ci]] = curves[cols[ci]].component(t2[ci * nn:(ci + 1) * nn],
                                                       rt[cols[ci]])
            row = 0
            for j, f in enumerate(forms):
                if ci in uses[j]:
                    J[row:row + sizes[j], i] = (resid_form(f, cc2) - base[j]) / h
                row += sizes[j]
        row = sum(sizes)
        for c in range(len(cols)):
            J[row:row + nn - 2, c * nn:(c + 1) * nn] = SMOOTH_CURVE * D
            row += nn - 2
        return J

    scaled = _scaled_start(theta, resid, len(cols), nn)
    starts = [theta] if np.array_equal(scaled, theta) else [theta, scaled]
    sol = min((least_squares(resid, t, jac=jac, method="trf", x_scale=1.0, max_nfev=40 * nn)
               for t in starts), key=lambda r: r.cost)
    theta = sol.x
    J = sol.jac[: sum(sizes), :nn]
    sv = np.linalg.svd(J, compute_uv=False)
    cc = components(theta)
    parts = [model_of(f, cc) for f in forms]
    rms_rho_m = float(np.sqrt(np.mean(np.concatenate(
        [(rm - f.rho_m) ** 2 for f, (_, rm) in zip(forms, parts, strict=True)]))))
    for f, (p, _) in zip(forms, parts, strict=True):
        f.part = p
        f.comps = phase_comps(f, cc)
    fit = _Linear(forms, cols, cc, curves, known)
    rec = fit.recovery()
    # X's plastic density along its own stress, from its recovery; then the parameters
    s_x = curves["X"].s
    rho_x = cc["X"].rho_m(s_x) / rec["X"](s_x)
    fit.rho_fun = {c: _rho_fun(cc[c], rec[c], curves[c].s) for c in cols}
    fit.rho_fun["X"] = _monotone_fun(s_x, rho_x)
    k0_fun = fit.die_wall_ratio()
    k0_x = k0_fun(s_x)
    fit.s_x, fit.rec_x, fit.k0_x = s_x, rec["X"], k0_fun
    vals, nodes, res, flags = fit.parameters()
    # second pass: X's plastic density from its own fitted elasticity at its own stress,
    # the elastic volumetric strain p / K = s (1 + 2 K0) (1 - 2 nu) / E of its loading
    # (K0 from the tangent Poisson ratio demixed linearly, as Eq 6 mixes it), which B3
    # leaves ill-determined where X is a small share of the blends' compliance; then the
    # parameters again. (A modulus from X's own recovery leaves X's density as it is; a
    # prior modulus a factor 2 off, as the starch's of the leave-one-out was, squeezed its
    # densities below 0.60 and the FEM failed: the recovery is preferred where it fits.)
    E_x = np.interp(rho_x, nodes, vals["E"])
    nu_x = np.interp(rho_x, nodes, vals["nu"])
    rho_x = cc["X"].rho_m(s_x) * np.exp(-s_x * (1 + 2 * k0_x) * (1 - 2 * nu_x) / E_x)
    fit.rho_fun["X"] = _monotone_fun(s_x, rho_x)
    vals, nodes, res, flags = fit.parameters()
    res["inv_rho"] = rec["residual"]
    res["rho_m"] = rms_rho_m
    # 4. the table: supported nodes continued as the parametrisation does
    rho_x = np.maximum.accumulate(rho_x)
    pb0 = 0.83 * np.interp(nodes, rho_x, s_x)
    values = {**vals, "pb": np.maximum.accumulate(np.maximum(pb0, 1e5))}
    keep = nodes > r0["X"] + 1e-3
    if keep.sum() < 2:
        raise UserError(f"demix {tname}: the formulations do not reach above its fill "
                        f"density; press {richer}")
    nodes = nodes[keep]
    values = {k: v[keep] for k, v in values.items()}
    table, _ = build_table(nodes, {k: v for k, v in values.items() if k != "alpha"}, r0["X"],
                           alpha=values["alpha"])
    params = {k: np.asarray(getattr(table, k), float)
              for k in ("E", "nu", "d", "beta", "R", "pb", "alpha")}
    sig = s_x[s_x <= s_top]     # the fitted range: beyond, the 0-D continuation
    rm_x = cc["X"].rho_m(sig)
    params["pb"], pb_err = consistent_pb(table.rho, params, r0["X"], sig, rm_x, passes=10)
    sup = (table.rho >= nodes[0] - 1e-9) & (table.rho <= nodes[-1] + 1e-9)
    # above the supported densities p_b follows section 3.4 from the corrected values (the
    # first p_b, read off X's loading curve at its edge, can rise far too steeply there)
    above = table.rho > nodes[-1] + 1e-9
    if above.any() and sup.sum() >= 2:
        params["pb"][above] = pb_high(table.rho[sup], params["pb"][sup], table.rho[above])[0]
        params["pb"] = np.maximum.accumulate(params["pb"])
    problems = physical_problems(table.rho[sup], {k: v[sup] for k, v in params.items()})
    if problems:
        raise UserError(f"demix {tname}: the fitted card is not a physical material within "
                        f"the densities the data support ({'; '.join(problems)}); press "
                        f"{richer}")
    try:
        tab = DPCTable(rho=table.rho, **params)
    except ParameterError as exc:
        raise UserError(f"demix {tname}: the fitted table is not admissible: {exc}") from None
    W = np.array([f.w for f in forms])
    mu = float(np.clip(np.sum(W * np.array([f.C.mu for f in forms])) / np.sum(W), 0, 1))
    sources = [json.dumps({"card": f.name, "w_target": f.w, "phases": [
        {"kind": k, "card": key if k == "known" else None,
         "composition": unknown[key] if k == "U" else None, "weight": u}
        for k, key, u in f.phases]}) for f in forms]
    card = make_card(tab, true_density=rt["X"], fill_density=r0["X"], wall_friction=mu,
                     composition=target, route="demixed", sources=sources, sigma=sig,
                     rho_m_load=rm_x, rho_out=np.minimum(np.interp(sig, s_x, rho_x), rm_x))
    card.attrs["fit_residual"] = json.dumps({k: float(v) for k, v in res.items()})
    card.attrs["not_determined"] = json.dumps(flags)
    card.attrs["not_determined_from"] = json.dumps({k: fit.sources.get(k, "prior")
                                                    for k in flags})
    card.attrs["supported_rho"] = json.dumps(determined_range(forms, fit.rho_fun["X"], nodes))
    card.attrs["tablet_rho"] = json.dumps([float(nodes[0]), float(nodes[-1])])
    card.attrs["pb_consistency_error"] = float(pb_err)
    card.attrs["loading_singular_values"] = json.dumps([float(sv[0]), float(sv[-1])])
    card.attrs["composites"] = json.dumps([unknown[k] for k in ukeys])
    card.attrs["blend_model"] = model.to_json()
    card.attrs["problems"] = json.dumps([])
    card.attrs["extrapolated_fraction"] = 0.0
    return card


def determined_range(forms, rho_x, nodes):
    """The densities of X the data determine: [lowest, highest] of those that a formulation
    whose other phases are all known holds X at (one formulation separates X there), or
    that two formulations sharing one unknown composite hold X at (two unknown cards need
    two levers; where only one of them reaches, X and the composite trade off and only the
    smoothing of the fit decides). The fitted nodes span every formulation's reach."""
    grid = np.linspace(nodes[0], nodes[-1], 400)
    direct = np.zeros(grid.size, bool)
    count: dict = {}
    for f in forms:
        r = rho_x(f.part.s[0][1:])[f.supported]
        if r.size == 0:
            continue
        inside = (grid >= r.min() - 1e-9) & (grid <= r.max() + 1e-9)
        comp = [key for kind, key, _ in f.phases if kind == "U"]
        if not comp:
            direct |= inside
        for key in comp:
            count[key] = count.get(key, 0) + inside.astype(int)
    ok = direct | np.any([c >= 2 for c in count.values()], axis=0) if count else direct
    if not ok.any():
        return [float(nodes[0]), float(nodes[-1])]
    return [float(grid[ok][0]), float(grid[ok][-1])]


def not_determined_text(card) -> str:
    """The parameters of a demixed card the B4/B5' fit did not determine, and where each
    came from: ``"nu from a prior, E from the elastic recovery"`` ('' for none)."""
    nd = json.loads(card.attrs.get("not_determined", "[]"))
    src = json.loads(card.attrs.get("not_determined_from", "{}"))
    words = {"prior": "a prior", "recovery": "the elastic recovery"}
    return ", ".join(f"{k} from {words.get(src.get(k, 'prior'), src.get(k))}" for k in nd)


def _recovery_fun(tn, rc):
    return lambda s: np.interp(np.log1p(np.asarray(s, float) / S1), tn, rc)


def _monotone_fun(s, rho):
    r = np.maximum.accumulate(np.asarray(rho, float))
    return lambda x: np.interp(x, s, r)


def _rho_fun(cc, rec, s):
    return _monotone_fun(s, cc.rho_m(s) / rec(s))


class _Linear:
    """Step 3: the linear fits with the partition fixed."""

    def __init__(self, forms, cols, cc, curves, known):
        self.forms = forms
        self.cols = cols
        self.cc = cc
        self.curves = curves
        self.known = known
        self.rho_fun = {}

    def n_rho(self, width):
        """Density nodes over ``width`` (1): :data:`NODES_PER_TABLET` per tablet spacing of
        the measured formulations (their data resolve nothing finer; finer nodes follow
        each card's own noise), the most of :data:`N_RHO` where all are computed cards."""
        dx = max((f.spacing for f in self.forms), default=0.0)
        lo, hi = N_RHO
        if dx <= 0:
            return hi
        return int(np.clip(round(width * NODES_PER_TABLET / dx) + 1, lo, hi))

    def t_nodes(self, n=N_T_LINEAR):
        """Nodes in ``t`` of the recovery and die-wall fits: ``n`` of X's loading-curve
        nodes' positions, so even in X's strain as they are."""
        t = self.curves["X"].t_nodes
        return np.interp(np.linspace(0, t.size - 1, n), np.arange(t.size), t)

    def _index(self, kind, key):
        return self.cols.index("X" if kind == "X" else key)

    def recovery(self):
        """Elastic recovery r(s) = rho_m / rho >= 1 of each unknown from B3 (least
        squares): ``1 / rho_F = sum_p phi_p r_p(s_p) / rho_m,p(s_p)``."""
        tn = self.t_nodes()
        nt = tn.size
        rows, rhs = [], []
        for f in self.forms:
            p = f.part
            sel = f.supported
            A = np.zeros((f.sigma.size, nt * len(self.cols)))
            b = 1 / f.rho
            for i, (kind, key, _) in enumerate(f.phases):
                s_i = p.s[i][1:]
                if kind == "known":
                    b = b - f.phi[i] / self.known[key].rho(s_i)
                    continue
                c = self._index(kind, key)
                A[:, c * nt:(c + 1) * nt] += _hat(np.log1p(s_i / S1), tn) * (
                    f.phi[i] / f.comps[i].rho_m(s_i))[:, None]
            rows.append(A[sel])
            rhs.append(b[sel])
        A = np.vstack(rows)
        b = np.concatenate(rhs)
        n = A.shape[1]
        Dm = np.kron(np.eye(len(self.cols)), _second_diff(nt))
        u = 0.01                # unknowns r - 1 in units of 1 % recovery
        A2 = np.vstack([A * u / 1e-3, SMOOTH * Dm])
        b2 = np.concatenate([(b - A @ np.ones(n)) / 1e-3, np.zeros(Dm.shape[0])])
        sol = lsq_linear(A2, b2, bounds=(0.0, 50.0))
        r = 1.0 + u * sol.x
        out = {"residual": float(np.sqrt(np.mean((A @ r - b) ** 2)) / np.mean(b))}
        for c, name in enumerate(self.cols):
            out[name] = _recovery_fun(tn, r[c * nt:(c + 1) * nt])
        return out

    def die_wall_ratio(self):
        """X's die-wall stress ratio K0(s) on loading: its tangent Poisson ratio
        ``K0 / (1 + K0)`` fitted linearly (``nu_t,F = sum_p y_p nu_t,p``, as Eq 6 mixes
        it) on nodes in ``t``, bounded to [0.2, 0.45]."""
        tn = self.t_nodes()
        nt = tn.size
        rows, rhs = [], []
        for f in self.forms:
            p = f.part
            A = np.zeros((f.sigma.size, nt * len(self.cols)))
            b = f.C.nu_t(f.sigma)
            for i, (kind, key, _) in enumerate(f.phases):
                s_i = p.s[i][1:]
                y_i = p.y[i][1:]
                if kind == "known":
                    b = b - y_i * self.known[key].nu_t(s_i)
                    continue
                c = self._index(kind, key)
                A[:, c * nt:(c + 1) * nt] += _hat(np.log1p(s_i / S1), tn) * y_i[:, None]
            rows.append(A)
            rhs.append(b)
        A = np.vstack(rows)
        b = np.concatenate(rhs)
        Dm = np.kron(np.eye(len(self.cols)), _second_diff(nt))
        sol = lsq_linear(np.vstack([A / 0.01, SMOOTH * Dm]),
                         np.concatenate([b / 0.01, np.zeros(Dm.shape[0])]),
                         bounds=(0.2, 0.45))
        nu_t = sol.x[:nt]
        return lambda s: np.interp(np.log1p(np.asarray(s, float) / S1), tn,
                                   nu_t / (1 - nu_t))

    def parameters(self):
        """nu, beta, d, R, alpha (B4) and E (B5') of each unknown on density nodes, bounded
        least squares with the constraints inside; returns X's values, X's nodes, the residuals
        (rms in scatter units) and the list of X's constants the data do not determine."""
        nodes = {}
        for c in self.cols:
            got = []
            for f in self.forms:
                for i, (kind, key, _) in enumerate(f.phases):
                    if kind != "known" and self._index(kind, key) == self.cols.index(c):
                        got.append(self.rho_fun[c](f.part.s[i][1:])[f.supported])
            allr = np.concatenate(got) if got else np.array([0.5])
            lo, hi = float(np.min(allr)), float(np.max(allr))
            nodes[c] = (lo, max(hi, lo + 0.02))
        n_rho = self.n_rho(nodes["X"][1] - nodes["X"][0])
        nodes = {c: np.linspace(lo, hi, n_rho) for c, (lo, hi) in nodes.items()}
        self.nodes = nodes
        nn = nodes["X"].size
        nc = len(self.cols)
        T = np.kron(np.eye(nc), np.tril(np.ones((nn, nn))))  # ramp basis (monotone)
        Dm = np.kron(np.eye(nc), _second_diff(nn))
        out, res, flags = {}, {}, []
        fitted = {}

        def system(k):
            rows, rhs = [], []
            for f in self.forms:
                p = f.part
                sel = f.supported
                if not sel.any():
                    continue
                sig = p.sigma[1:][sel]
                A = np.zeros((sel.sum(), nn * nc))
                if k == "E":
                    meas = 1.0 / constrained_modulus(f.C.xi("E", f.sigma[sel]),
                                                     f.C.xi("nu", f.sigma[sel]))
                else:
                    meas = f.C.xi(k, f.sigma[sel])
                b = meas.copy()
                for i, (kind, key, _) in enumerate(f.phases):
                    s_i = p.s[i][1:][sel]
                    wgt = p.y[i][1:][sel] * (s_i / sig if k == "E" else 1.0)
                    if kind == "known":
                        kc = self.known[key]
                        v = 1.0 / constrained_modulus(kc.xi("E", s_i), kc.xi("nu", s_i)) \
                            if k == "E" else kc.xi(k, s_i)
                        b = b - wgt * v
                        continue
                    c = self._index(kind, key)
                    H = _hat(self.rho_fun[self.cols[c]](s_i), nodes[self.cols[c]])
                    A[:, c * nn:(c + 1) * nn] += H * wgt[:, None]
                sc = f.scatter[k] * (np.abs(meas) if k in RELATIVE else 1.0)
                sc = np.broadcast_to(sc, b.shape)
                rows.append(A / sc[:, None])
                rhs.append(b / sc)
            return np.vstack(rows), np.concatenate(rhs)

        def solve(k, lb_first, ub_first, monotone, scale, decreasing=False):
            """Node values of parameter ``k`` for every unknown (X's first); unknowns in
            units of ``scale``, residuals in units of the formulations' scatter."""
            A, b = system(k)
            Tm = T if monotone else np.eye(nn * nc)
            A_fit = A @ Tm
            b2 = np.concatenate([b, np.zeros(Dm.shape[0])])
            n = A_fit.shape[1]
            if monotone:
                lb = np.zeros(n) if not decreasing else np.full(n, -np.inf)
                ub = np.full(n, np.inf) if not decreasing else np.zeros(n)
                for j in range(0, n, nn):
                    lb[j], ub[j] = lb_first / scale, ub_first / scale
            else:
                lb, ub = np.full(n, lb_first / scale), np.full(n, ub_first / scale)
            sol = lsq_linear(np.vstack([A_fit * scale, SMOOTH * (Dm @ Tm)]), b2,
                             bounds=(lb, ub))
            v = Tm @ sol.x * scale
            res[k] = float(np.sqrt(np.mean((A @ v - b) ** 2)))
            fitted[k] = (A, b, v)
            return v[:nn]

        # bounds (first node for the monotone ones), what counts as resting on a bound
        spec = {"nu": (0.0, NU_MAX, False, 0.02, lambda v: (v <= 1e-4) | (v >= NU_MAX - 1e-4)),
                "beta": (1.0, 89.0, False, 1.0, lambda v: (v <= 1.001) | (v >= 88.999)),
                "d": (0.0, np.inf, True, 2e5, lambda v: v <= D_MIN),
                "R": (1e-3, np.inf, True, 0.02, lambda v: v <= 2e-3),
                # alpha = 0 (no transition surface) is a value, not a bound the data push on
                "alpha": (0.0, ALPHA_MAX, False, 0.01, lambda v: v >= ALPHA_MAX - 1e-6)}
        for k, (lo, hi, mono, scale, at_bound) in spec.items():
            out[k] = solve(k, lo, hi, mono, scale)
            if at_bound(out[k]).any() or res[k] > MAX_CHI:
                flags.append(k)
        inv = solve("E", 1.0 / E_MAX, 1.0 / E_MIN, True, 1e-10, decreasing=True)
        e_flag = self.modulus_undetermined(inv, res["E"])
        inv = np.clip(inv, 1.0 / E_MAX, 1.0 / E_MIN)
        self.sources = {}
        for k in flags:
            out[k] = self.prior(k, nodes["X"])
            self.sources[k] = "prior"
        if e_flag:
            flags.append("E")
            # two candidates: X's own elastic recovery and the prior; the recovery where it
            # determines E and reproduces the formulations' unloading (B5') at least as
            # well as the prior does
            got = self.modulus_from_recovery(nodes["X"], out["nu"])
            inv = 1.0 / constrained_modulus(self.prior("E", nodes["X"]), out["nu"])
            self.sources["E"] = "prior"
            A, b, v = fitted["E"]

            def b5(x):
                w = v.copy()
                w[:nn] = x
                return float(np.sqrt(np.mean((A @ w - b) ** 2)))

            res["E_prior"] = b5(inv)
            if got is not None:
                res["E_recovery"], res["E_recovery_lnr"] = b5(got[0]), got[1]
                if res["E_recovery"] <= res["E_prior"]:
                    inv = got[0]
                    self.sources["E"] = "recovery"
        out["E"] = youngs_modulus(1.0 / inv, out["nu"])
        return out, nodes["X"], res, flags

    @staticmethod
    def modulus_undetermined(inv, residual) -> bool:
        """Whether the B5' fit leaves X's compliance ``inv`` (1 / M on its nodes)
        undetermined: it rests on a bound of E, or its rms residual exceeds
        :data:`MAX_CHI` scatters."""
        return bool(np.any(inv <= 1.0001 / E_MAX) or np.any(inv >= 0.9999 / E_MIN)
                    or residual > MAX_CHI)

    def modulus_from_recovery(self, rho_nodes, nu_nodes):
        """X's compliance ``1 / M`` on its density nodes from its own elastic recovery in
        the die (step 3's B3 fit, which the formulations' out-of-die densities determine):
        ``ln(rho_m / rho) = p / K = s (1 + 2 K0) (1 - nu) / ((1 + nu) M)`` at X's own axial
        stress ``s`` (the hydrostatic correction that keys a parametrised card), linear in
        ``1 / M``; bounded, non-increasing, smoothed as the B5' fit. For an X whose
        unloading the B5' average does not determine: its bulk modulus is then the one that
        makes the card's own loading reproduce its fitted in-die and out-of-die densities.
        None where the recovery does not determine it (rests on ``r = 1`` or on E's bounds).
        Returns (1 / M on the nodes, rms residual in ln r)."""
        s = self.s_x
        rho = self.rho_fun["X"](s)
        sel = (s > 0) & (rho >= rho_nodes[0] - 1e-9) & (rho <= rho_nodes[-1] + 1e-9)
        if sel.sum() < 3:
            return None
        s, rho = s[sel], rho[sel]
        lnr = np.log(self.rec_x(s))
        if np.any(lnr <= 1e-4):
            return None
        nu = np.interp(rho, rho_nodes, nu_nodes)
        c = s * (1 + 2 * self.k0_x(s)) * (1 - nu) / (1 + nu)
        nn = rho_nodes.size
        T = np.tril(np.ones((nn, nn)))
        A = (_hat(rho, rho_nodes) * c[:, None]) @ T
        unit, scale = 1e-3, 1e-10          # residual in ln r; unknowns in 1e-10 / Pa
        D = _second_diff(nn) @ T
        lb = np.full(nn, -np.inf)
        ub = np.zeros(nn)
        lb[0], ub[0] = 1.0 / E_MAX / scale, 1.0 / E_MIN / scale
        sol = lsq_linear(np.vstack([A * scale / unit, SMOOTH * D]),
                         np.concatenate([lnr / unit, np.zeros(D.shape[0])]), bounds=(lb, ub))
        inv = T @ sol.x * scale
        if np.any(inv <= 1.0001 / E_MAX) or np.any(inv >= 0.9999 / E_MIN):
            return None
        return inv, float(np.sqrt(np.mean((A @ sol.x * scale - lnr) ** 2)))

    def prior(self, k, rho_nodes):
        """Parameter ``k`` of X where the data do not determine it (the fit rests on a
        bound, or the data contradict the model's average by more than :data:`MAX_CHI`
        scatters), on X's density nodes: for E and d the formulations' own values
        extrapolated to X by the log-linear (geometric) rule in the volume shares,
        ``ln xi_F = sum_p y_p ln xi_p`` (a phase of unknown value counted at the
        formulation's own); for nu, beta and R the formulations' own values, each
        formulation weighted by X's share squared. Read at X's density, smoothed,
        bounded (:data:`PRIOR_BOUNDS`), E and d non-decreasing."""
        geometric = k in ("E", "d")
        rows = []
        for f in self.forms:
            p = f.part
            sel = f.supported
            if not sel.any():
                continue
            yx = p.y[0][1:][sel]
            rx = self.rho_fun["X"](p.s[0][1:][sel])
            own = f.C.xi(k, f.sigma[sel])
            if geometric:
                own = np.log(np.maximum(own, 1.0))
                rest = np.zeros(sel.sum())
                share = np.zeros(sel.sum())
                for j, (kind, key, _) in enumerate(f.phases):
                    if j == 0 or kind != "known":
                        continue
                    yj = p.y[j][1:][sel]
                    rest += yj * np.log(np.maximum(self.known[key].xi(k, p.s[j][1:][sel]),
                                                   1.0))
                    share += yj
                rest += (1 - yx - share) * own
                own = (own - rest) / yx
            rows.append((rx, own, yx))
        r = np.concatenate([x[0] for x in rows])
        v = np.concatenate([x[1] for x in rows])
        w = np.concatenate([x[2] for x in rows]) ** 2
        lo, hi = PRIOR_BOUNDS[k]
        if geometric:
            lo, hi = np.log(lo), np.log(hi)
        H = _hat(r, rho_nodes)
        Dm = _second_diff(rho_nodes.size)
        A = np.vstack([H * np.sqrt(w)[:, None], 3.0 * Dm])
        b = np.concatenate([np.clip(v, lo, hi) * np.sqrt(w), np.zeros(Dm.shape[0])])
        val = np.clip(np.linalg.lstsq(A, b, rcond=None)[0], lo, hi)
        if geometric:
            return np.maximum.accumulate(np.exp(val))
        return val
