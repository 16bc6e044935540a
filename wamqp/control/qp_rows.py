"""The QP's per-contact constraint rows, written into the graph's dense ``C, l, u``.

For each candidate contact: the force window ``[f_min, f_max]`` [N] as barriers on
the one-step force change, and the linearised friction cone (a pyramid of
``facets ≥ 4`` planes in 3-D, two rows in the plane) with the configured safety
margin; an inactive contact's rows are neutral so the QP's shape is fixed
(:func:`contact_rows` has the rows' exact form).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from wamqp.control.qp import INF
from wamqp.model.linalg import sel
from wamqp.model.spatial_maps import friction_pyramid


def friction_facets(dimension: int, facets: int = 4) -> list[tuple[np.ndarray, float]]:
    """Friction rows ``(c, κ)``: ``cᵀ f_t ≤ κ μ_s f_n`` per row. In the plane the cone is
    the two rows ``±f_t ≤ μ_s f_n``; in 3-D the inscribed pyramid of
    :func:`wamqp.model.spatial_maps.friction_pyramid` (``κ = cos(π/m)``)."""
    if dimension == 2:
        return [(np.array([1.0]), 1.0), (np.array([-1.0]), 1.0)]
    return [(row[1:], float(-row[0])) for row in friction_pyramid(facets, 1.0)]


def contact_rows(C: ca.SX, lo: list, up: list, base: int, col: int, n: int, m_i: ca.SX,
                 roll: ca.SX, f_i: ca.SX, F_i: ca.SX, D_i: ca.SX,
                 facets: list[tuple[np.ndarray, float]], *, dt: ca.SX, beta: ca.SX,
                 mu_s: ca.SX, vc: ca.SX, force_min: ca.SX, force_max: ca.SX,
                 window: tuple[ca.SX, ca.SX] | None = None,
                 rate: ca.SX | float = INF) -> int:
    """The QP rows of one contact from ``base`` (its slack in column ``col``); the count.

    ``f_i`` its force ``(f_n, f_t…)`` (d), ``F_i``, ``D_i`` its rows of ``F`` and ``D``
    (d×n); ``m_i`` the active mask, ``roll`` active and not sliding. Rows, in order: the
    normal window as barriers (``Δh ≥ −β h − s`` for ``h = f_n − f_min`` and
    ``f_max − f_n``); one row per friction facet for rolling contacts (a sliding one
    sits on the cone's edge), ``cᵀ(f_t + dt F_t q̇) ≤ κ μ_s (f_n + dt F_n q̇)`` as a
    barrier; the deformation rates, normal always, tangential when rolling.
    ``window`` (default ``(f_n, f_n)``): the normal forces the lower and the upper
    window rows start from. ``rate`` [N per tick] also bounds those rows' change
    ``dt F_n q̇`` to ``[−rate, rate]`` (a command may not move a force faster, either
    way; ``INF``: off); ``q̇ = 0`` stays inside both while ``f_n`` is in the window.
    """
    fn, Fn = f_i[0], F_i[0, :]
    fn_low, fn_high = (fn, fn) if window is None else window
    C[base, :n] = dt * Fn
    C[base, col] = m_i
    lo[base] = sel(m_i, ca.fmax(-beta * (fn_low - force_min), -rate), -INF)
    C[base + 1, :n] = dt * Fn
    C[base + 1, col] = -m_i
    up[base + 1] = sel(m_i, ca.fmin(beta * (force_max - fn_high), rate), INF)
    d = f_i.numel()
    for j, (c, kappa) in enumerate(facets):
        r = base + 2 + j
        ct_F = sum(float(c[a]) * F_i[1 + a, :] for a in range(d - 1))
        ct_f = sum(float(c[a]) * f_i[1 + a] for a in range(d - 1))
        C[r, :n] = roll * dt * (ct_F - kappa * mu_s * Fn)
        C[r, col] = -roll
        up[r] = sel(roll, beta * (kappa * mu_s * fn - ct_f), INF)
    r0 = base + 2 + len(facets)
    for a in range(d):
        mask = m_i if a == 0 else roll
        C[r0 + a, :n] = mask * D_i[a, :]
        lo[r0 + a] = sel(mask, -vc, -INF)
        up[r0 + a] = sel(mask, vc, INF)
    return 2 + len(facets) + d
