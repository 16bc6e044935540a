"""What the contact model is not told: per-contact normal stiffness identified online,
and the disc's centre from the contact geometry when no object pose is measured.

Pure functions on numpy arrays, vectorised over the ``k`` candidate contacts (state in,
state out), so that one tick can carry them as stages.

**Stiffness.** Per contact ``i`` each tick gives the penetration ``δ_i`` [m] (the
capsule–disc geometry at the measured ``q`` and object pose,
:func:`penetrations_m`) and the normal force ``f_i`` [N] (measured, or estimated). The
contact law is taken as ``f = k δ + f₀``: the offset ``f₀`` absorbs what the geometry
does not model (a simulator's soft-contact margin, an error of a link radius), so only
*changes* of ``δ`` inform ``k``. The estimate is exponentially weighted least squares
with an intercept (weight ``α = 1 − λ`` per sample, memory ≈ ``1/α`` samples), West's
recursion for the weighted moments,

    d_δ = δ − m_δ,  d_f = f − m_f,  m ← m + α d,
    C_δδ ← (1 − α)(C_δδ + α d_δ²),  C_δf ← (1 − α)(C_δf + α d_δ d_f),

and a prior ``k₀`` (the configured stiffness) of weight ``w₀`` [m²] with the
errors-in-variables correction for a known penetration noise variance ``σ²`` [m²]
(joint noise seen at the contact):

    k̂ = clip((C_δf + w₀ k₀) / (max(C_δδ − σ², 0) + w₀), k_min, k_max).

Without excitation (``C_δδ ≪ w₀``) ``k̂ → k₀``; with it, ``k̂ → cov(δ, f)/var(δ)``, the
slope of the plant's force–penetration line. A contact only updates while active.

**Disc centre.** With no measured pose, the centre ``c`` [m] is where the touching
links' capsules sit at their expected distances ``R + r_i − δ_i`` (``δ_i = f_i/k_i``
from the force estimate, or 0): Gauss–Newton on ``Σ (dist_i(c) − R − r_i + δ_i)²``,
whose Jacobian row is the unit normal ``n_i`` (``∂ dist_i/∂c = n_i``, exact while the
closest point is inside the segment). Two touching links with non-parallel normals fix
``c``; the disc's rotation is not observable from its outline and stays integrated.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from wamqp.model.contacts import capsule_disc_geometry
from wamqp.model.robot import RobotModel


@dataclass(frozen=True)
class StiffnessEstimate:
    """Per-contact state of the identifier (k contacts): weighted means and moments."""

    stiffness_n_per_m: np.ndarray  #: (k,) current estimate k̂ [N/m]
    mean_penetration_m: np.ndarray  #: (k,) m_δ [m]
    mean_force_n: np.ndarray  #: (k,) m_f [N]
    var_penetration_m2: np.ndarray  #: (k,) C_δδ [m²]
    cov_n_m: np.ndarray  #: (k,) C_δf [N·m]
    samples: np.ndarray  #: (k,) updates taken (int)


@dataclass(frozen=True)
class StiffnessIdentifier:
    """The identifier's constants (module docstring); units in the names.

    ``prior_n_per_m``: ``k₀``, the configured normal stiffness; ``bounds``: ``k̂`` is
    kept in ``[lo·k₀, hi·k₀]``; ``forgetting``: ``λ`` in (0, 1); ``prior_weight_m2``:
    ``w₀`` (the penetration variance at which data and prior weigh equally; (1 µm)²
    by default, a few ticks of motion); ``noise_var_m2``: ``σ²``.
    """

    prior_n_per_m: float
    bounds: tuple[float, float] = (0.02, 50.0)
    forgetting: float = 0.998
    prior_weight_m2: float = 1e-12
    noise_var_m2: float = 0.0

    def __post_init__(self) -> None:
        lo, hi = self.bounds
        if not (self.prior_n_per_m > 0 and 0 < lo <= 1 <= hi and 0 < self.forgetting < 1
                and self.prior_weight_m2 > 0 and self.noise_var_m2 >= 0):
            from wamqp.exceptions import ConfigError

            raise ConfigError("needs k₀ > 0, 0 < lo ≤ 1 ≤ hi, 0 < λ < 1, w₀ > 0, σ² ≥ 0",
                              field="identification")

    def initial(self, n_contacts: int) -> StiffnessEstimate:
        """No data yet: every contact at the prior."""
        z = np.zeros(n_contacts)
        return StiffnessEstimate(np.full(n_contacts, self.prior_n_per_m), z, z.copy(),
                                 z.copy(), z.copy(), np.zeros(n_contacts, int))

    def update(self, est: StiffnessEstimate, *, penetration_m: np.ndarray,
               normal_force_n: np.ndarray, active: np.ndarray) -> StiffnessEstimate:
        """One sample per contact; inactive contacts (and non-finite samples) keep their
        state. A contact's first sample only seeds its means."""
        d = np.asarray(penetration_m, float)
        f = np.asarray(normal_force_n, float)
        use = np.asarray(active, bool) & np.isfinite(d) & np.isfinite(f)
        first = use & (est.samples == 0)
        alpha = 1.0 - self.forgetting
        dd = np.where(use, d - est.mean_penetration_m, 0.0)
        df = np.where(use, f - est.mean_force_n, 0.0)
        m_d = np.where(first, d, est.mean_penetration_m + alpha * dd)
        m_f = np.where(first, f, est.mean_force_n + alpha * df)
        upd = use & ~first
        var = np.where(upd, (1 - alpha) * (est.var_penetration_m2 + alpha * dd * dd),
                       est.var_penetration_m2)
        cov = np.where(upd, (1 - alpha) * (est.cov_n_m + alpha * dd * df), est.cov_n_m)
        k0, w0 = self.prior_n_per_m, self.prior_weight_m2
        k = (cov + w0 * k0) / (np.maximum(var - self.noise_var_m2, 0.0) + w0)
        lo, hi = self.bounds
        k = np.clip(k, lo * k0, hi * k0)
        return StiffnessEstimate(np.where(use, k, est.stiffness_n_per_m), m_d, m_f, var, cov,
                                 est.samples + use.astype(int))

    def forget(self, est: StiffnessEstimate, mask: np.ndarray) -> StiffnessEstimate:
        """Contacts in ``mask`` back to the prior (e.g. a link that left the object)."""
        m = np.asarray(mask, bool)
        fresh = self.initial(m.shape[0])
        return replace(est, **{
            name: np.where(m, getattr(fresh, name), getattr(est, name))
            for name in ("stiffness_n_per_m", "mean_penetration_m", "mean_force_n",
                         "var_penetration_m2", "cov_n_m", "samples")})


def penetrations_m(robot: RobotModel, q_rad: np.ndarray, object_pose: np.ndarray,
                   disc_radius_m: float) -> np.ndarray:
    """Penetration ``δ = R + r − dist`` [m] of every candidate capsule (k,)."""
    kin = robot.kinematics(np.asarray(q_rad, float))
    geo = capsule_disc_geometry(kin.seg_a_m, kin.seg_b_m, robot.radius_m,
                                np.asarray(object_pose, float)[:2], disc_radius_m)
    return geo.penetration_m


@dataclass(frozen=True)
class CentreFit:
    """The disc centre from the links (:func:`disc_centre_from_links`)."""

    centre_m: np.ndarray  #: (2,) [m]
    residual_m: float  #: RMS of dist_i − (R + r_i − δ_i) over the links used [m]
    used: np.ndarray  #: (k,) links the fit used
    observable: bool  #: two or more non-parallel normals: the centre is fixed


def disc_centre_from_links(robot: RobotModel, q_rad: np.ndarray, centre_guess_m: np.ndarray,
                           disc_radius_m: float, *, touching: np.ndarray,
                           expected_penetration_m: np.ndarray | None = None,
                           iterations: int = 8, min_sin: float = 0.2) -> CentreFit:
    """Gauss–Newton fit of the disc centre to the ``touching`` links (module docstring).

    ``expected_penetration_m`` (k,): ``δ_i`` of each link (e.g. ``f̂_i / k̂_i``), 0 if
    None. ``min_sin``: the normals used must span the plane with ``|sin ∠| ≥ min_sin``
    for the centre to count as observable; otherwise the guess is returned unchanged.
    """
    kin = robot.kinematics(np.asarray(q_rad, float))
    use = np.asarray(touching, bool)
    delta = (np.zeros(robot.n_capsules) if expected_penetration_m is None
             else np.asarray(expected_penetration_m, float))
    target = disc_radius_m + robot.radius_m - delta
    c = np.asarray(centre_guess_m, float)[:2].copy()

    def residual(centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        geo = capsule_disc_geometry(kin.seg_a_m, kin.seg_b_m, robot.radius_m, centre,
                                    disc_radius_m)
        dist = disc_radius_m + robot.radius_m - geo.penetration_m
        return (dist - target)[use], geo.normal[use]

    r, n = residual(c)
    observable = bool(n.shape[0] >= 2 and np.max(np.abs(
        n[:, None, 0] * n[None, :, 1] - n[:, None, 1] * n[None, :, 0])) >= min_sin)
    if not observable:
        return CentreFit(c, float(np.sqrt(np.mean(r**2))) if r.size else float("nan"), use,
                         False)
    for _ in range(iterations):
        step = np.linalg.lstsq(n, -r, rcond=None)[0]
        c = c + step
        r, n = residual(c)
        if float(np.linalg.norm(step)) < 1e-9:
            break
    return CentreFit(c, float(np.sqrt(np.mean(r**2))), use, True)
