"""What the contact model is not told: per-contact normal stiffness identified online,
and the disc's centre from the contact geometry when no object pose is measured.

Vectorised over the ``k`` candidate contacts (state in, state out). The stiffness
update is one CasADi expression (:func:`stiffness_update_function`): the tick's graph
carries it (``wamqp.control.stages``: its ``memory`` holds the state, the maps and the
compliance-model forces use ``k̂``), and :class:`StiffnessIdentifier` evaluates the
same function on numpy arrays.

**Stiffness.** Per contact ``i`` each tick gives the penetration ``δ_i`` [m] (the
capsule–disc geometry at the measured ``q`` and object pose, :func:`penetrations_m`)
and the normal force ``f_i`` [N] (measured, or estimated from the efforts). The
contact law is taken as ``δ = f / k + δ₀``: the offset ``δ₀`` absorbs what the geometry
does not model (a simulator's soft-contact margin, an error of a link radius), so only
*changes* inform ``k``. The *compliance* ``1/k`` is the slope of ``δ`` regressed on
``f`` — the penetration, whose joint noise (σ_q = 1 mrad is ≈ 0.3 mm at a contact)
swamps a stiff contact's deformation, is the response, so its noise only adds
variance, while regressed the other way it attenuates the slope (−76 % at ×17 on
the matrix's plants). Exponentially weighted least squares with an intercept (weight
``α = 1 − λ`` per sample, memory ≈ ``1/α`` samples), West's recursion,

    d_δ = δ − m_δ,  d_f = f − m_f,  m ← m + α d,
    C_ff ← (1 − α)(C_ff + α d_f²),  C_δf ← (1 − α)(C_δf + α d_δ d_f),

and a prior compliance ``1/k₀`` (the configured stiffness) of weight ``w₀`` [N²]:

    k̂ = clip((C_ff + w₀) / max(C_δf + w₀/k₀, (C_ff + w₀)/k_max), k_min, k_max).

Without excitation (``C_ff ≪ w₀``) ``k̂ → k₀``; with it ``k̂ → var(f)/cov(δ, f)``.
A contact only updates while ``use`` (active, with a geometric penetration and a
force); its first sample only seeds the means. ``k̂`` is stored as ``ρ = ln(k̂/k₀)``,
so a zeroed state is the prior.

**Tangential stiffness.** The same update identifies a sticking contact's tangential
stiffness (``contacts.identify_tangential``, ``wamqp.control.stages``): the
"penetration" is then the contact's tangential deformation ``u`` [m] — the link point's
motion relative to the object's along the tangent, ``(J Δq − Gᵀ e(x, x_prev))_t``,
summed over the ticks the contact sticks — and the "force" its ``f_t`` [N]; the prior is
the sticking model's ``k_t`` and the bounds run from it (factor 1) to the rigid limit.
A spring plant gives ``u = f_t / k_t + u₀``; a rigid one (stock MuJoCo: a sticking
contact creeps, with no restoring spring) a ``u`` that does not follow ``f_t``, so
``C_uf → 0`` and ``k̂_t`` goes to the upper bound.

**Disc centre.** With no measured pose, the centre ``c`` [m] is where the touching
links' capsules sit at their expected distances ``R + r_i − δ_i`` (``δ_i = f_i/k_i``
from the force estimate, or 0): Gauss–Newton on ``Σ (dist_i(c) − R − r_i + δ_i)²``,
whose Jacobian row is the unit normal ``n_i`` (``∂ dist_i/∂c = n_i``, exact while the
closest point is inside the segment). Two touching links with non-parallel normals fix
``c``; the disc's rotation is not observable from its outline and stays integrated.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from wamqp.model.contacts import capsule_disc_geometry
from wamqp.model.robot import RobotModel

#: Entries of one contact's identifier state: ``ρ = ln(k̂/k₀)``, ``m_δ`` [m], ``m_f``
#: [N], ``C_ff`` [N²], ``C_δf`` [N·m], samples taken.
STATE_SIZE = 6

_UPDATE: dict[int, ca.Function] = {}


def stiffness_update_function(k: int) -> ca.Function:
    """One identifier update of ``k`` contacts (module docstring) as a ``ca.Function``.

    ``(state (k×6, numpy row-major), penetration (k), force (k), use (k), k0,
    forgetting, prior_weight, k_lo, k_hi, pooled) → (state_next, stiffness (k) [N/m])``
    with ``k_lo``, ``k_hi`` the bounds as factors of ``k0``; ``pooled`` 1: one
    stiffness for all contacts, from the moments summed over them (0: per contact).
    Element-wise, no branch on data; a non-finite sample (or ``use = 0``) leaves a
    contact's moments as they were.
    """
    cached = _UPDATE.get(k)
    if cached is not None:
        return cached
    sym = ca.SX.sym
    state, delta, force, use_in = sym("state", STATE_SIZE * k), sym("penetration", k), \
        sym("force", k), sym("use", k)
    k0, lam, w0, lo, hi, pooled = (sym(n) for n in ("k0", "forgetting", "prior_weight",
                                                     "k_lo", "k_hi", "pooled"))
    st = ca.reshape(state, STATE_SIZE, k).T  # row i: contact i
    rho, m_d, m_f, c_ff, c_df, samples = (st[:, j] for j in range(STATE_SIZE))
    finite = ca.logic_and(ca.fabs(delta) < 1e10, ca.fabs(force) < 1e10)  # False for NaN
    use = ca.logic_and(use_in > 0.5, finite)
    first = ca.logic_and(use, samples < 0.5)
    upd = ca.logic_and(use, samples > 0.5)
    alpha = 1.0 - lam
    d_safe, f_safe = ca.if_else(use, delta, m_d), ca.if_else(use, force, m_f)
    dd, df = d_safe - m_d, f_safe - m_f
    m_d1 = ca.if_else(first, d_safe, m_d + alpha * dd)
    m_f1 = ca.if_else(first, f_safe, m_f + alpha * df)
    c_ff1 = ca.if_else(upd, (1.0 - alpha) * (c_ff + alpha * df * df), c_ff)
    c_df1 = ca.if_else(upd, (1.0 - alpha) * (c_df + alpha * dd * df), c_df)
    k_max = hi * k0
    # pooled: one scale of k₀ for every contact, from the moments summed over contacts
    c_ff_p = (1.0 - pooled) * c_ff1 + pooled * ca.sum1(c_ff1)
    c_df_p = (1.0 - pooled) * c_df1 + pooled * ca.sum1(c_df1)
    num = c_ff_p + w0
    k_hat = ca.fmin(ca.fmax(num / ca.fmax(c_df_p + w0 / k0, num / k_max), lo * k0), k_max)
    # pooled, every contact takes the common value once any contact has data
    take = ca.logic_or(use, pooled * (ca.sum1(samples + use) > 0.5) > 0.5)
    rho1 = ca.if_else(take, ca.log(k_hat / k0), rho)
    k_out = k0 * ca.exp(rho1)
    nxt = ca.horzcat(rho1, m_d1, m_f1, c_ff1, c_df1, samples + use)
    f = ca.Function("wamqp_stiffness_update",
                    [state, delta, force, use_in, k0, lam, w0, lo, hi, pooled],
                    [ca.vec(nxt.T), k_out],
                    ["state", "penetration", "force", "use", "k0", "forgetting",
                     "prior_weight", "k_lo", "k_hi", "pooled"], ["state_next", "stiffness"])
    _UPDATE[k] = f
    return f


@dataclass(frozen=True)
class StiffnessEstimate:
    """Per-contact state of the identifier (k contacts): ``state`` (k×6, as
    :data:`STATE_SIZE`) and the current estimate."""

    stiffness_n_per_m: np.ndarray  #: (k,) current estimate k̂ [N/m]
    state: np.ndarray  #: (k, 6) the recursion's state

    @property
    def samples(self) -> np.ndarray:
        """(k,) updates taken (int)."""
        return self.state[:, 5].astype(int)


@dataclass(frozen=True)
class StiffnessIdentifier:
    """The identifier's constants (module docstring); units in the names.

    ``prior_n_per_m``: ``k₀``, the configured normal stiffness; ``bounds``: ``k̂`` is
    kept in ``[lo·k₀, hi·k₀]``; ``forgetting``: ``λ`` in (0, 1); ``prior_weight_n2``:
    ``w₀``, the force variance at which data and prior weigh equally; ``pooled``:
    one stiffness for all contacts (the moments summed over them).
    """

    prior_n_per_m: float
    bounds: tuple[float, float] = (0.02, 50.0)
    forgetting: float = 0.998
    prior_weight_n2: float = 1e-3
    pooled: bool = False

    def __post_init__(self) -> None:
        check_identifier(prior_n_per_m=self.prior_n_per_m, bounds=self.bounds,
                         forgetting=self.forgetting, prior_weight_n2=self.prior_weight_n2)

    def initial(self, n_contacts: int) -> StiffnessEstimate:
        """No data yet: every contact at the prior."""
        return StiffnessEstimate(np.full(n_contacts, self.prior_n_per_m),
                                 np.zeros((n_contacts, STATE_SIZE)))

    def update(self, est: StiffnessEstimate, *, penetration_m: np.ndarray,
               normal_force_n: np.ndarray, active: np.ndarray) -> StiffnessEstimate:
        """One sample per contact (an evaluation of :func:`stiffness_update_function`);
        inactive contacts (and non-finite samples) keep their state."""
        k = est.state.shape[0]
        out = stiffness_update_function(k)(
            est.state.reshape(-1), np.asarray(penetration_m, float),
            np.asarray(normal_force_n, float), np.asarray(active, float),
            self.prior_n_per_m, self.forgetting, self.prior_weight_n2, *self.bounds,
            float(self.pooled))
        return StiffnessEstimate(np.asarray(out[1]).reshape(k),
                                 np.asarray(out[0]).reshape(k, STATE_SIZE))

    def forget(self, est: StiffnessEstimate, mask: np.ndarray) -> StiffnessEstimate:
        """Contacts in ``mask`` back to the prior (e.g. a link that left the object)."""
        m = np.asarray(mask, bool)
        return StiffnessEstimate(np.where(m, self.prior_n_per_m, est.stiffness_n_per_m),
                                 np.where(m[:, None], 0.0, est.state))


def check_identifier(*, prior_n_per_m: float, bounds: tuple[float, float], forgetting: float,
                     prior_weight_n2: float, field: str = "identification") -> None:
    """:class:`~wamqp.exceptions.ConfigError` unless ``k₀ > 0``, ``0 < lo ≤ 1 ≤ hi``,
    ``0 < λ < 1`` and ``w₀ > 0``."""
    lo, hi = bounds
    if not (prior_n_per_m > 0 and 0 < lo <= 1 <= hi and 0 < forgetting < 1
            and prior_weight_n2 > 0):
        from wamqp.exceptions import ConfigError

        raise ConfigError("needs k₀ > 0, 0 < lo ≤ 1 ≤ hi, 0 < λ < 1, w₀ > 0", field=field)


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
