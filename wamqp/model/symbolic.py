"""The contact model's formulas, written once, as CasADi expressions.

The building blocks that the tick's stages (:mod:`wamqp.control.stages`), the compiled
quasi-static residual (:func:`wamqp.model.equilibrium.build_residual_function`) and the
numpy-facing model API (:func:`wamqp.model.contacts.capsule_disc_geometry`, which
evaluates :func:`capsule_disc_function`) share. Each formula exists here once; the
others build on these expressions or evaluate a ``ca.Function`` made of them.

Planar capsule–disc contact (segment ``a→b``, capsule radius ``r``, disc centre
``p_o``, disc radius ``R``), lengths in m:

- closest point ``s* = a + s (b − a)``, ``s = clip((p_o − a)·(b − a) / max(‖b − a‖², ε),
  0, 1)``; ``dist = ‖p_o − s*‖``;
- normal ``n = (p_o − s*) / dist`` (link → object); at ``dist < ε`` (no defined normal)
  the segment's left normal ``(−Δy, Δx) / max(‖b − a‖, ε)`` keeps it finite;
- tangent ``t = rot90(n) = (−n_y, n_x)``; penetration ``δ = R + r − dist``;
- link witness point ``c = s* + r n``; object lever ``−R n``.

Contact law (the quasi-static plant's, :mod:`wamqp.model.equilibrium`): ``f_n = k_n
max(δ, 0)`` [N], the tangential spring's free force capped at the friction cone,
``f_t = clip(f_t,free, −μ f_n, μ f_n)``, slipping when ``|f_t,free| > μ f_n``.

Wrench column of a contact axis ``a`` at lever ``r``: ``(a, r × a)`` (planar: the
z-component ``r_x a_y − r_y a_x``). Planar contact stiffness block ``K_c,i``: sticking
``diag(k_n, k_t)``, sliding ``[[k_n, 0], [μ̃ k_n, 0]]`` (``μ̃ = μ sign f_t``).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

#: Below this a length (squared or not) counts as zero [m, m²].
TINY = 1e-12


@dataclass
class CapsuleDisc:
    """The capsule–disc geometry of one contact, as expressions (see module docstring)."""

    penetration: ca.SX  # δ [m]
    normal: ca.SX  # 2×1
    tangent: ca.SX  # 2×1
    link_point: ca.SX  # 2×1 witness point on the link surface [m]
    lever: ca.SX  # 2×1 object point − object centre [m]
    distance: ca.SX  # centre-to-segment distance [m]


def cross2(u: ca.SX, v: ca.SX) -> ca.SX:
    """z-component of the planar cross product ``u × v``."""
    return u[0] * v[1] - u[1] * v[0]


def capsule_disc(a: ca.SX, b: ca.SX, capsule_radius: ca.SX | float, center: ca.SX,
                 disc_radius: ca.SX | float) -> CapsuleDisc:
    """Closest-point geometry of one capsule (segment ``a→b``, 2×1 each) and a disc."""
    ab = b - a
    s = ca.fmin(ca.fmax(ca.dot(center - a, ab) / ca.fmax(ca.dot(ab, ab), TINY), 0.0), 1.0)
    closest = a + s * ab
    dv = center - closest
    dist = ca.sqrt(ca.dot(dv, dv))
    # a disc centre exactly on the segment: the segment's left normal keeps it finite
    degenerate = dist < TINY
    left = ca.vertcat(-ab[1], ab[0]) / ca.fmax(ca.norm_2(ab), TINY)
    nrm = ca.if_else(degenerate, left, dv / ca.if_else(degenerate, 1.0, dist))
    return CapsuleDisc(penetration=disc_radius + capsule_radius - dist, normal=nrm,
                       tangent=ca.vertcat(-nrm[1], nrm[0]),
                       link_point=closest + capsule_radius * nrm, lever=-disc_radius * nrm,
                       distance=dist)


_CAPSULE_DISC: dict[int, ca.Function] = {}


def capsule_disc_function(k: int) -> ca.Function:
    """:func:`capsule_disc` of ``k`` capsules and one disc as a ``ca.Function`` (cached).

    One flat vector in, one out (the cheapest call from numpy), both in numpy's
    row-major order: ``x = (a (k×2), b (k×2), r (k), center (2), R)`` →
    ``y = (penetration (k), normal (k×2), tangent (k×2), link_point (k×2),
    lever (k×2))``. What :func:`wamqp.model.contacts.capsule_disc_geometry` evaluates.
    """
    cached = _CAPSULE_DISC.get(k)
    if cached is not None:
        return cached
    x = ca.SX.sym("x", 5 * k + 3)
    center, R = x[5 * k:5 * k + 2], x[5 * k + 2]
    pieces: list[list[ca.SX]] = [[] for _ in range(5)]
    for i in range(k):
        g = capsule_disc(x[2 * i:2 * i + 2], x[2 * k + 2 * i:2 * k + 2 * i + 2], x[4 * k + i],
                         center, R)
        for slot, value in enumerate((g.penetration, g.normal, g.tangent, g.link_point,
                                      g.lever)):
            pieces[slot].append(value)
    f = ca.Function("wamqp_capsule_disc", [x], [ca.vertcat(*(v for p in pieces for v in p))],
                    ["x"], ["y"])
    _CAPSULE_DISC[k] = f
    return f


def wrench_column(axis: ca.SX, lever: ca.SX) -> ca.SX:
    """``(a, r × a)``: the object wrench of a unit force along ``axis`` at ``lever``
    (3×1 in the plane, 6×1 in 3-D) — one column of the grasp matrix ``G``."""
    moment = cross2(lever, axis) if axis.numel() == 2 else ca.cross(lever, axis)
    return ca.vertcat(axis, moment)


def planar_stiffness_block(normal_stiffness: ca.SX | float,
                           tangential_stiffness: ca.SX | float, sliding: ca.SX,
                           sliding_mu: ca.SX) -> ca.SX:
    """``K_c,i`` (2×2): sticking ``diag(k_n, k_t)``; sliding (``sliding`` = 1)
    ``[[k_n, 0], [μ̃ k_n, 0]]`` with ``μ̃ = sliding_mu`` (``μ sign f_t``) [N/m]."""
    block = ca.SX.zeros(2, 2)
    block[0, 0] = normal_stiffness
    block[1, 1] = (1.0 - sliding) * tangential_stiffness
    block[1, 0] = sliding * sliding_mu * normal_stiffness
    return block


def normal_force(normal_stiffness: ca.SX | float, penetration: ca.SX) -> ca.SX:
    """``f_n = k_n max(δ, 0)`` [N]: the compliant normal force of a penetration."""
    return normal_stiffness * ca.fmax(penetration, 0.0)


def capped_tangential_force(free_force: ca.SX, normal: ca.SX, mu: ca.SX | float
                            ) -> tuple[ca.SX, ca.SX]:
    """``(f_t, slipping)``: the tangential spring's force ``free_force`` capped at the
    friction cone ``|f_t| ≤ μ f_n``, and whether the cap acts (``|f_t,free| > μ f_n``)."""
    cap = mu * normal
    return ca.fmin(ca.fmax(free_force, -cap), cap), ca.fabs(free_force) > cap
