"""Feedback velocity fields: the naive baseline and the jamming-aware perturbed field.

Both return a nominal joint velocity ``u`` [rad/s] from the Lyapunov gradient ``a``.

**naive**: ``u₀ = −k a`` — for a joint goal the straight line ``−k (q − q_g)``.

**perturbed** (DESIGN §4): split ``u₀`` into its motion-inducing part
``u₀ᵐ = P_m u₀`` (``P_m = M_W⁺ M``, the W-orthogonal projector onto
``range(W⁻¹Mᵀ)``) and its redundant part ``u₀ʳ = u₀ − u₀ᵐ``; fade the redundant part
with the redundancy ratio, ``u_ref = u₀ᵐ + (1 − σ(ρ)) u₀ʳ``; then correct along the
motion-inducing direction ``d = P_m W⁻¹ a`` just enough to keep the decrease::

    u = u_ref − λ d,    λ = max(0, (aᵀu_ref + γV) / aᵀd)

``aᵀd = ‖P_m W⁻¹a‖²_W ≥ 0``. Near a jam ``aᵀd → 0`` and λ would blow up (a huge,
sign-flipping velocity the QP can only clip): the correction is capped at
``κ k‖a‖`` — κ times the naive field's speed: beyond it λ is replaced by
``λ_max²/λ`` (continuous, and vanishing when the demand is hopeless) and the field
reports that motion-inducing progress at rate γ is not available; the QP's
Lyapunov slack then measures the stall. For object goals ``W⁻¹a ∈ range(W⁻¹Mᵀ)`` already, so
``d = W⁻¹a`` as in the paper's reconstruction; for joint goals the projection keeps
the correction in the motion-inducing set (we never add squeeze to make progress).
Then ``V̇ = aᵀu ≤ −γV`` whenever ``aᵀd > 0``, and ``λ ∝ V`` vanishes at the goal. When
``aᵀd ≈ 0`` while ``aᵀu_ref + γV > 0`` no motion-inducing progress exists: the field
reports it and the QP's Lyapunov slack shows the stall.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wamqp.model.grasp import redundancy_ratio


def smoothstep(x: float, low: float, high: float) -> float:
    """C¹ ramp: 0 below ``low``, 1 above ``high``."""
    s = min(max((x - low) / (high - low), 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


#: The fields a controller can run (``controller.field``).
FIELDS = ("naive", "perturbed")

@dataclass
class FieldOutput:
    """Nominal velocity and what went into it."""

    u_rad_s: np.ndarray
    u0_rad_s: np.ndarray
    rho: float
    lam: float
    correction_rad_s: np.ndarray
    progress_possible: bool


def naive_field(a: np.ndarray, gain_per_s: float) -> FieldOutput:
    """``u = −k a``."""
    u = -gain_per_s * a
    return FieldOutput(u, u, 0.0, 0.0, np.zeros_like(u), True)


def scale_into_limits(u_rad_s: np.ndarray, velocity_max_rad_s: np.ndarray) -> np.ndarray:
    """Uniform scaling of ``u`` so every joint is within its limit (direction kept)."""
    ratio = float(np.max(np.abs(u_rad_s) / velocity_max_rad_s))
    return u_rad_s / ratio if ratio > 1.0 else u_rad_s


def perturbed_field(
    a: np.ndarray,
    V: float,
    M: np.ndarray,
    W: np.ndarray,
    gain_per_s: float,
    decay_per_s: float,
    rho_low: float,
    rho_high: float,
    pinv_damping: float,
    correction_cap: float = 3.0,
) -> FieldOutput:
    """The jamming-aware field of the module docstring (κ = ``correction_cap``)."""
    u0 = -gain_per_s * a
    # one solve with W for both W⁻¹Mᵀ (the pseudo-inverse) and W⁻¹a (the correction)
    Winv = np.linalg.solve(W, np.column_stack([M.T, a]))
    WinvMt, Winv_a = Winv[:, :-1], Winv[:, -1]
    A = M @ WinvMt + pinv_damping * np.eye(M.shape[0])
    P_m = np.linalg.solve(A, WinvMt.T).T @ M  # M_W⁺ M
    u0m = P_m @ u0
    u0r = u0 - u0m
    rho = redundancy_ratio(u0, P_m, W)
    u_ref = u0m + (1.0 - smoothstep(rho, rho_low, rho_high)) * u0r
    d = P_m @ Winv_a
    ad = float(a @ d)
    need = float(a @ u_ref) + decay_per_s * V
    scale = max(float(a @ a), 1e-300)
    d_norm = float(np.linalg.norm(d))
    if ad > 1e-12 * scale and d_norm > 0.0:
        lam = max(0.0, need / ad)
        lam_max = correction_cap * gain_per_s * np.sqrt(scale) / d_norm
        possible = lam <= lam_max
        if not possible:
            # Fade rather than saturate: λ_max²/λ is continuous at the cap and → 0 for a
            # hopeless demand, so a jam gives a small, smooth velocity, not a chattering one.
            lam = lam_max * lam_max / lam
        correction = -lam * d
    else:
        lam, correction, possible = 0.0, np.zeros_like(a), need <= 0.0
    return FieldOutput(u_ref + correction, u0, rho, lam, correction, possible)
