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

_TINY = 1e-12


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
    """Closest-point geometry between k capsules and one disc (see module docstring)."""
    ab = seg_b_m - seg_a_m
    ap = center_m[None, :] - seg_a_m
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), _TINY)
    s = np.clip(np.einsum("ij,ij->i", ap, ab) / denom, 0.0, 1.0)
    closest = seg_a_m + s[:, None] * ab
    d = center_m[None, :] - closest
    dist = np.sqrt(np.einsum("ij,ij->i", d, d))
    # A disc centre exactly on a segment has no defined normal; pick the segment's
    # left normal so the geometry stays finite (the penetration is then huge anyway).
    degenerate = dist < _TINY
    safe = np.where(degenerate, 1.0, dist)
    normal = d / safe[:, None]
    if degenerate.any():
        left = np.stack([-ab[:, 1], ab[:, 0]], axis=1)
        left /= np.maximum(np.linalg.norm(left, axis=1, keepdims=True), _TINY)
        normal[degenerate] = left[degenerate]
    tangent = np.stack([-normal[:, 1], normal[:, 0]], axis=1)
    penetration = disc_radius_m + capsule_radius_m - dist
    link_point = closest + capsule_radius_m[:, None] * normal
    object_point = center_m[None, :] - disc_radius_m * normal
    return ContactGeometry(
        penetration_m=penetration,
        normal=normal,
        tangent=tangent,
        link_point_m=link_point,
        object_point_m=object_point,
        lever_m=object_point - center_m[None, :],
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
