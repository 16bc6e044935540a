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

from wamqp.field.graph import field_velocity_function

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
    """``u = −k a`` (the ``u0`` of :func:`perturbed_field`)."""
    u = _evaluate(a, 0.0, np.zeros((3, np.size(a))), np.eye(np.size(a)), gain_per_s, 0.0,
                  0.0, 1.0, 0.0, 0.0)["u0"]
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
    """The jamming-aware field of the module docstring (κ = ``correction_cap``).

    An evaluation of the tick graph's own field
    (:func:`wamqp.field.graph.field_velocity_function`): the formula exists once.
    """
    out = _evaluate(a, V, M, W, gain_per_s, decay_per_s, rho_low, rho_high, pinv_damping,
                    correction_cap)
    return FieldOutput(out["u"], out["u0"], float(out["rho"][0]), float(out["lam"][0]),
                       out["correction"], bool(out["progress_possible"][0] > 0.5))


def _evaluate(a: np.ndarray, V: float, M: np.ndarray, W: np.ndarray, gain_per_s: float,
              decay_per_s: float, rho_low: float, rho_high: float, pinv_damping: float,
              correction_cap: float) -> dict[str, np.ndarray]:
    a = np.asarray(a, dtype=float)
    f = field_velocity_function(a.size)
    res = f(a=a, V=V, M=np.asarray(M, dtype=float), W=np.asarray(W, dtype=float),
            gain=gain_per_s, decay=decay_per_s, rho_low=rho_low, rho_high=rho_high,
            pinv_damping=pinv_damping, correction_cap=correction_cap)
    return {key: np.asarray(value, dtype=float).ravel() for key, value in res.items()}
