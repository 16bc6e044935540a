"""Capsule–disc contact geometry and contact detection with hysteresis.

For link capsule *i* (segment ``a→b``, radius ``r``) and the disc (centre ``p_o``,
radius ``R``), with ``s*`` the closest point of the segment to ``p_o``:

- ``dist = ‖p_o − s*‖``, unit normal ``n = (p_o − s*) / dist`` (from the link into the
  object), tangent ``t = rot90(n) = (−n_y, n_x)``;
- penetration ``δ = R + r − dist`` (> 0 when touching);
- witness point on the link surface ``c = s* + r n``; on the object ``p = p_o − R n``;
  object-side lever ``r_obj = p − p_o = −R n``.

All functions are vectorised over the candidate capsules and pure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wamqp.model.symbolic import capsule_disc_function, evaluate


@dataclass
class ContactGeometry:
    """Contact frames of every candidate capsule (k of them); lengths in m."""

    penetration_m: np.ndarray  # (k,)
    normal: np.ndarray  # (k, 2)
    tangent: np.ndarray  # (k, 2)
    link_point_m: np.ndarray  # (k, 2) witness point on the link surface
    object_point_m: np.ndarray  # (k, 2) witness point on the object surface
    lever_m: np.ndarray  # (k, 2) object_point − object centre


def capsule_disc_geometry(
    seg_a_m: np.ndarray,
    seg_b_m: np.ndarray,
    capsule_radius_m: np.ndarray,
    center_m: np.ndarray,
    disc_radius_m: float,
) -> ContactGeometry:
    """Closest-point geometry between k capsules and one disc (see module docstring).

    An evaluation of :func:`wamqp.model.symbolic.capsule_disc_function`, the expressions
    the tick's contacts stage and the compiled statics are built from: the formula
    exists once.
    """
    a = np.asarray(seg_a_m, dtype=float)
    k = a.shape[0]
    x = np.concatenate([a.reshape(-1), np.asarray(seg_b_m, dtype=float).reshape(-1),
                        np.broadcast_to(np.asarray(capsule_radius_m, dtype=float), (k,)),
                        np.asarray(center_m, dtype=float).reshape(2), [float(disc_radius_m)]])
    y = evaluate(capsule_disc_function(k), x)
    frames = y[k:].reshape(4, k, 2)
    return ContactGeometry(
        penetration_m=y[:k],
        normal=frames[0],
        tangent=frames[1],
        link_point_m=frames[2],
        object_point_m=frames[3] + np.asarray(center_m, dtype=float)[None, :2],
        lever_m=frames[3],
    )


def update_active(
    previous_active: np.ndarray | None, penetration_m: np.ndarray, hysteresis_m: float
) -> np.ndarray:
    """Contact activation with hysteresis.

    A contact switches on when ``δ > 0`` and stays on until ``δ < −hysteresis_m``, so a
    contact grazing at ``δ ≈ 0`` does not flicker the QP's rows on and off.
    """
    on = penetration_m > 0.0
    if previous_active is None:
        return on
    return on | (previous_active & (penetration_m > -hysteresis_m))
