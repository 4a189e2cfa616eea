"""The transfer ratio ``a`` of the tangent-TTO partition (docs/notes/blend-model.md Eq 4, 6).

``q = a M*`` (Eq 4): the transfer modulus is the blend's tangent compaction modulus times a
dimensionless ratio ``a``. Three sources of ``a``:

* parameter-free (Eq 6, :func:`tangent_sc`): the self-consistent bulk estimate of an
  isotropic incremental medium, ``a = (4/3) G* / K* = 2 (1 - 2 nu_t) / (1 + nu_t)``, whose
  tangent Poisson ratio ``nu_t = sum_i y_i K0_i / (1 + K0_i)`` reproduces the die-wall
  stress ratio ``K0_i = sigma_r / sigma_z`` of each component's own frictionless loading at
  its own stress (``1 - 2 nu_t`` in 2-D). For these powders ``K0`` is 0.46-0.63, ``a``
  0.33-0.57;
* one global number fitted to measured blends (:mod:`~screening.mixing.interaction`);
* per-pair values ``a_AB``, combined for a blend as
  ``a = sum_{i<j} y0_i y0_j a_ij / sum_{i<j} y0_i y0_j`` (:func:`blend_a`); a pair without a
  value takes the default (a number, or Eq 6).
"""

from __future__ import annotations

import numpy as np


def tangent_sc(comps, dim: int = 3):
    """Eq 6 as a callable of the current partition: ``a`` (1) on each blend stress."""
    def a_of(part):
        nu = np.sum(part.y * np.array([c.nu_t(part.s[i]) for i, c in enumerate(comps)]),
                    axis=0)
        return 2 * (1 - 2 * nu) / (1 + nu) if dim == 3 else 1 - 2 * nu
    return a_of


def pair_key(a: str, b: str) -> str:
    """The name of a pair in an interaction mapping: the two labels sorted, joined by '+'."""
    return "+".join(sorted((a, b)))


def blend_a(labels, y0, a, default):
    """The blend's transfer ratio from pair values ``a`` (a mapping pair_key -> a_ij).

    ``default`` (a number, an array on the blend's stresses, or a callable of the
    partition) for pairs without a value. With
    a callable default the result is a callable too (each pair's weight times its value or
    the default's value on the path)."""
    terms, missing, den = [], 0.0, 0.0
    for i in range(len(labels)):
        for j in range(i + 1, len(labels)):
            wij = float(y0[i] * y0[j])
            den += wij
            v = a.get(pair_key(labels[i], labels[j]))
            if v is None:
                missing += wij
            else:
                terms.append(wij * float(v))
    if den <= 0:
        return default
    fixed = sum(terms) / den
    share = missing / den
    if share == 0:
        return fixed
    if callable(default):
        return lambda part: fixed + share * default(part)
    d = np.asarray(default, float)     # a number, or values on the blend's stresses
    return fixed + share * (float(d) if d.ndim == 0 else d)
