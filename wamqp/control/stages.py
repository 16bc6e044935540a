"""The tick's math, written once, as CasADi expressions: contacts → maps → field → QP.

Every formula of the per-tick pipeline lives here, as named ``ca.Function`` stages
that a reader (and a test) can call one by one, and that :func:`build_tick` composes
into the one function a tick evaluates — generated as C (:mod:`wamqp.control.native`)
or evaluated by CasADi itself where no compiler exists. Shapes are fixed: all ``k``
candidate contacts are present, an inactive one is a 0/1 mask ``m_i`` on its rows
(zero rows of ``G``, ``J``, ``K``, neutral QP rows), so no branch depends on data.

Every stage also takes ``params``, the scene's numbers (stiffnesses, friction, dt,
window, weights, gains, limits; :func:`parameter_layout`), so the graph — and its C —
depends only on the robot and the field: another scene of the same robot needs no
new build.

Stages (``k`` candidates, ``n`` joints, per-contact pairs stacked ``(·_n, ·_t)``):

``contacts(q, pose, prev_active)``
    capsule–disc geometry (:func:`wamqp.model.symbolic.capsule_disc`, which
    :mod:`wamqp.model.contacts` evaluates): penetration ``δ = R + r − dist``,
    normal ``n`` (link → object), tangent ``t = rot90(n)``, link witness point
    ``c = s* + r n``, object lever ``−R n``; activation with hysteresis
    ``m = [δ > 0] ∨ (m_prev ∧ [δ > −h])``.
    Composed into the tick, a blind tick with efforts also keeps a contact active while
    its last estimated normal force is at least ``contacts.effort_keep_n``.
``prior_forces(measured, has_measured, penetration, active, slip_speed)``
    the forces that decide sliding: measured, else the compliance model
    ``(k_n max(δ, 0), 0)``; ``sliding = m [f_n > 0] [|f_t| ≥ 0.999 μ f_n] [s ≥ s_min]``,
    ``μ̃ = μ sign f_t``, ``s`` the contact's filtered slip speed of the last ticks
    (:func:`slip_speed_expression`, carried in the memory; ``s_min`` =
    ``contacts.slip_speed_min_m_s``, 0: the force ratio alone). The tick hands a blind
    tick with efforts its last estimate as ``measured`` (``controller.effort_sliding``).
``maps(q, geometry, active, sliding, mu_sign)``
    (:mod:`wamqp.model.grasp`) ``G``, ``J``; ``K_c`` (sliding: ``[[k_n,0],[μ̃k_n,0]]``;
    the blocks of :mod:`wamqp.model.symbolic`),
    servo compliance in series ``K = K_c (I + J K_θ⁻¹ Jᵀ K_c)⁻¹`` (``K⁻¹ = K_c⁻¹ +
    J K_θ⁻¹ Jᵀ`` when ``K_c`` is invertible, and finite when it is not); ``H = G K Gᵀ``,
    its 1-norm condition ``‖H‖₁ ‖adj H‖₁ / |det H|`` decided without a division
    (full rank iff ``‖H‖₁ ‖adj H‖₁ < c_max |det H|``); ``M = H⁻¹ G K J``,
    ``D = J − Gᵀ M`` (``J`` when rank is lost), ``F = K D``.
``forces(prior, has_measured, has_effort, effort, active, G, J, full_rank)``
    measured ▸ least squares of ``Jᵀ f = τ, G f = −w_ext`` (from the efforts) ▸ the
    model normal forces with least-norm tangential ones balancing the object (when
    the grasp has full rank). The least-squares solves are Tikhonov-regularised by
    ``ε = 1e−8 · mean diag(AᵀA)``: the least-norm solution to ``O(ε/σ²_min)`` (≈ 2e−6
    relative at the default grasp) while CasADi's symbolic (unpivoted) solve stays
    accurate — at 1e−10 it lost 2e−5 N on forces of 1e−9 N.
``squeeze(which, F, K, mask, D)``
    ``Fᵀ K_s⁻¹ F`` (``K_s`` the symmetric part of ``K``): ``Fᵀ D`` when no active
    contact slides (``which = 0``), else the solve (:func:`wamqp.field.graph.squeeze_switch`).
``field(q, pose, goal, M, squeeze)``
    (:mod:`wamqp.field`) ``e_q``, ``e_o`` (angle wrapped), ``V``, ``a = W_q e_q + MᵀPe_o``,
    ``W = I + λ_f Fᵀ K_s⁻¹ F``, the field's ``u`` and ``ρ``
    (naive or perturbed), the at-goal flag and the distance to the goal.
``qp(q, forces, active, sliding, F, D, M, W, u, a, V, lag_forces, dq_prev)``
    the QP of :mod:`wamqp.control.qp` as dense ``H, g, C, l, u, lb, ub``; the rows that
    ``controller.servo_lag_rows`` names start from ``forces + lag_forces`` (the servo's
    command line: :func:`servo_lag_function`), and with ``accel_max`` > 0 the box keeps
    ``q̇`` within ``dq_prev ± accel_max dt`` (widened to include 0); with
    ``force_rate`` = ``r dt`` finite the window rows also ask ``|dt F_n q̇| ≤ r dt``
    (``controller.force_rate_max_n_s``, still slacked). Composed into the tick, a
    tick without measured forces shrinks the window by ``margin_est`` more at each edge
    (``controller.force_window_margin_estimated_n``).
``post(x, lb, ub, J, K, F, a, forces, squeeze)``
    clip to the box, ``χ = √(q̇ᵀ Fᵀ K_s⁻¹ F q̇ / (Jq̇)ᵀ K_s (Jq̇))`` (``squeeze = Fᵀ K_s⁻¹ F``
    from the squeeze stage), ``aᵀq̇``, predicted forces ``f + dt F q̇``.

Where each piece lives (one concept per module; this module composes them):
the symbolic chain :mod:`wamqp.model.chain`, the arms' rigid-body torque
:mod:`wamqp.model.dynamics`, the contact geometry :mod:`wamqp.model.contact_geometry`
(planar: :mod:`wamqp.model.symbolic`), the maps :mod:`wamqp.model.contact_maps`, the
poses :mod:`wamqp.model.pose`, the field :mod:`wamqp.field.graph`, the QP's contact
rows :mod:`wamqp.control.qp_rows`, the shared symbolic linear algebra
:mod:`wamqp.model.linalg` and the ``params`` vector :mod:`wamqp.parameters`.

Spatial scenes (issue 11): the same stages configured with frames of 3 axes, twist 6
and poses ``(x, y, z, qx, qy, qz, qw)``; the contacts and maps stages in 3-D are
chosen by :func:`build_stages` for a robot with ``dimension == 3`` (docs/method.md,
"Spatial").

Matrices cross to numpy transposed (CasADi is column-major): a CasADi ``(c, r)``
output is the numpy ``(r, c)`` array. Units as in :mod:`wamqp.model.grasp`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from wamqp.config import ControllerConfig, SceneConfig
from wamqp.control.qp import INF, QPParams
from wamqp.control.qp_rows import contact_rows, friction_facets
from wamqp.exceptions import CompileError, ConfigError
from wamqp.field.fields import FIELDS
from wamqp.field.graph import (
    CORRECTION_CAP,
    field_velocity_function,
    lyapunov_function,
    metric_functions,
    squeeze_switch,
)
from wamqp.model.chain import capsule_segments, symbolic_chain
from wamqp.model.contact_geometry import spatial_contacts_function
from wamqp.model.contact_maps import RIGID_TANGENTIAL_FACTOR, contact_maps, spatial_maps_function
from wamqp.model.dynamics import contact_torque_function
from wamqp.model.identification import STATE_SIZE, stiffness_update_function
from wamqp.model.linalg import least_squares, pairs
from wamqp.model.pose import integrate_pose_expression, pose_error_expression
from wamqp.model.primitives import Primitive
from wamqp.model.robot import RobotModel
from wamqp.model.symbolic import (
    capsule_disc,
    normal_force,
    stiffness_block,
)
from wamqp.parameters import Layout, parameter_layout

#: Largest constraint violation [N, rad/s, m/s] an in-graph solution may have and still
#: be used (DAQP's own primal tolerance is 1e-6; above this the bindings re-solve).
QP_FEASIBILITY_TOL = 1e-5


#: Time constant [s] of the low-pass on each contact's tangential slip speed (the
#: sliding test's ``slip`` memory).
SLIP_FILTER_S = 0.01

#: Commands the servo-lag model keeps (its line, newest first): the dead times it can
#: identify are 0 … ``SERVO_LINE − 1`` ticks (62 ms at 500 Hz).
SERVO_LINE = 32
#: The QP rows ``controller.servo_lag_rows`` may name, and their 0/1 ``params``.
SERVO_LAG_ROWS = {"low": "lag_low", "high": "lag_high", "cone": "lag_cone",
                  "regulation": "lag_reg"}


@dataclass
class Stages:
    """The named stages of one scene (see the module docstring) and their sizes."""

    n: int
    k: int
    contacts: ca.Function
    prior_forces: ca.Function
    maps: ca.Function
    forces: ca.Function
    pose: ca.Function
    field: ca.Function
    qp: ca.Function
    post: ca.Function
    #: Layout of the ``params`` input every stage takes (see :func:`parameter_layout`).
    params: Layout
    fields: dict[str, ca.Function] = field(default_factory=dict)
    #: 2 (task plane) or 3 (spatial); the QP's variables and rows.
    dimension: int = 2
    nv: int = 0
    ni: int = 0
    #: The efforts less the arms' inertial torque (:func:`contact_torque_function`).
    contact_torque: ca.Function | None = None
    #: ``(which, F, K, mask, D) → Fᵀ K_s⁻¹ F`` (:func:`wamqp.field.graph.squeeze_switch`;
    #: ``which``: 1 if an active contact slides).
    squeeze: ca.Function | None = None


def parameter_values(cfg: SceneConfig, params: QPParams, velocity_max_rad_s: np.ndarray,
                     q_min_rad: np.ndarray, q_max_rad: np.ndarray) -> np.ndarray:
    """The ``params`` vector of a scene, in :func:`parameter_layout`'s order."""
    n = int(np.asarray(velocity_max_rad_s).size)
    con, ctl = cfg.contacts, cfg.controller
    length, w_ext, twist = cfg.object.radius_m, cfg.object.wrench_ext, params.object_twist_max
    if cfg.dimension == 3:
        from wamqp.model.primitives import primitive_from_config
        from wamqp.model.spatial_maps import gravity_wrench

        length = primitive_from_config(cfg.object).characteristic_length_m
        w_ext = gravity_wrench(cfg.object.mass_kg, cfg.object.gravity_m_s2) + cfg.wrench_ext
        # (v_x, v_y, ω) of the plane: every translation within max(v_x, v_y), rotation ω
        v, om = max(twist[0], twist[1]), twist[2]
        twist = (v, v, v, om, om, om)
    values = {
        "kn": con.normal_stiffness_n_per_m,
        "kt": (RIGID_TANGENTIAL_FACTOR * con.normal_stiffness_n_per_m
               if con.sticking == "rigid" else con.tangential_stiffness_n_per_m),
        "mu": con.friction_mu,
        "kth": np.broadcast_to(np.asarray(cfg.robot.joint_stiffness_nm_per_rad, float), (n,)),
        "R_obj": length, "w_ext": w_ext,
        "hysteresis": con.hysteresis_m, "dt": params.dt_s, "force_min": params.force_min_n,
        "force_max": params.force_max_n, "force_desired": params.force_desired_n,
        "mu_safe": params.friction_mu_safe, "vc": params.contact_velocity_max_m_s,
        "twist_max": twist, "decay": params.decay_per_s,
        "beta": params.force_barrier_gain, "wf": params.force_regulation_weight,
        "eps_v": params.velocity_regularization, "slack_f": params.force_slack_weight,
        "slack_V": params.lyapunov_slack_weight, "squeeze_w": ctl.squeeze_metric_weight,
        "gain": ctl.gain_per_s, "pinv_damping": ctl.pinv_damping, "rho_low": ctl.rho_low,
        "rho_high": ctl.rho_high, "v_max": velocity_max_rad_s, "q_min": q_min_rad,
        "q_max": q_max_rad, "effort_inertia": float(ctl.effort_inertia),
        "slip_min": con.slip_speed_min_m_s,
        "id_on": float(con.identify_stiffness), "id_forgetting": con.stiffness_forgetting,
        "id_weight": con.stiffness_prior_weight_n2, "id_bounds": con.stiffness_bounds,
        "id_pooled": float(con.stiffness_pooled),
        "pending_decay": (float(np.exp(-params.dt_s / ctl.pending_leak_s))
                          if ctl.pending_leak_s > 0.0 else 0.0),
        "effort_sliding": float(ctl.effort_sliding),
        "id_blind": float(con.identify_blind),
        # the tangential identifier: prior the sticking model's k_t, up to the rigid limit;
        # planar only (in 3-D it reads t1 alone, and the spatial quick set's stock-MuJoCo
        # squeeze opened a contact with it: docs/method.md, Robustness)
        "idt_on": float(con.identify_tangential and cfg.dimension == 2),
        # (the bound's ratio to the prior: 1 when the sticking model already is rigid)
        "idt_hi": (1.0 if con.sticking == "rigid" else
                   max(1.0, RIGID_TANGENTIAL_FACTOR * con.normal_stiffness_n_per_m
                       / con.tangential_stiffness_n_per_m)),
        "pending_rigid": float(ctl.pending_when_rigid),
        "accel_max": ctl.command_accel_max_rad_s2,
        "accel_release": ctl.command_accel_release_n,
        "keep_n": con.effort_keep_n, "boost_dist": ctl.gain_boost_distance_m,
        "boost_max": ctl.gain_boost_max, "margin_est": ctl.force_window_margin_estimated_n,
        "force_rate": (ctl.force_rate_max_n_s * params.dt_s if ctl.force_rate_max_n_s > 0
                       else INF),
        **servo_lag_values(ctl, params.dt_s)}
    lay = parameter_layout(n, cfg.dimension)
    out = np.zeros(lay.size)
    for name, value in values.items():
        out[lay.slices[name]] = np.ravel(np.asarray(value, dtype=float))
    return out


def servo_lag_values(ctl: ControllerConfig, dt_s: float) -> dict[str, float]:
    """The servo-lag model's ``params`` (:func:`servo_lag_function`) from the controller
    config: on, the candidate dead times 0 … ``lag_ticks`` [ticks], the fixed one (−1:
    identified), the ramp's discrete gain ``1 − e^{−dt/τ}`` and ``τ`` [s], the
    identification's forgetting ``e^{−dt/window}``; ``lag_ramp`` is the ramp's own
    remaining motion per unit of its output, ``dt (1 − α)/α`` [s] (``τ`` as dt → 0)."""
    ticks, fixed = _servo_delay_ticks(ctl, dt_s)
    if max(ticks, fixed) > SERVO_LINE - 1:
        raise ConfigError(f"at most {(SERVO_LINE - 1) * dt_s:.3f} s at this rate",
                          field=("controller.servo_delay_max_s" if ticks >= fixed
                                 else "controller.servo_delay_s"))
    alpha = 1.0 - float(np.exp(-dt_s / ctl.servo_ramp_s)) if ctl.servo_ramp_s > 0 else 1.0
    return {"lag_on": float(servo_line_of(ctl, dt_s) > 0), "lag_ticks": float(ticks),
            "lag_fixed": fixed, "lag_alpha": alpha, "lag_ramp": dt_s * (1.0 - alpha) / alpha,
            "lag_forget": float(np.exp(-dt_s / ctl.servo_delay_window_s)),
            **{key: float(name in ctl.servo_lag_rows) for name, key in SERVO_LAG_ROWS.items()}}


def _servo_delay_ticks(ctl: ControllerConfig, dt_s: float) -> tuple[int, float]:
    """The largest dead time to identify [ticks] and the fixed one [ticks] (−1: none)."""
    ticks = round(ctl.servo_delay_max_s / dt_s)
    fixed = -1.0 if ctl.servo_delay_s is None else float(round(ctl.servo_delay_s / dt_s))
    return ticks, fixed


def servo_line_of(ctl: ControllerConfig, dt_s: float) -> int:
    """The command line :func:`build_tick` keeps for this config at the tick ``dt_s``
    [s]: :data:`SERVO_LINE` when the servo-lag model is on (a dead time of at least one
    tick to identify, or a fixed one), else 0 — the one test of "on" (``lag_on``)."""
    ticks, fixed = _servo_delay_ticks(ctl, dt_s)
    return SERVO_LINE if ticks > 0 or fixed >= 0 else 0


def servo_lag_function(n: int, layout: Layout, line: int = SERVO_LINE) -> ca.Function:
    """The servo's command pipeline, identified: ``(line, v, err, dq, has_dq, params) →
    (v_next, err_next, pending, delay)``.

    ``line`` (line×n): the last commands, newest first (``line[j] = q̇_cmd,k−1−j``). The
    plant is taken to be a dead time of ``d`` ticks and a first-order ramp ``τ``
    between the command and the joint's reference velocity. One candidate per ``d`` =
    0 … line−1 runs the ramp on its delayed command, ``v_d ← v_d + α (line[d] − v_d)``,
    ``α = 1 − e^{−dt/τ}``, and scores its error against the measured ``q̇``,
    ``ε_d ← λ ε_d + (1 − λ) ‖q̇ − v_d‖²`` (only while ``q̇`` is measured); the
    identified ``d̂`` minimises ``ε`` over ``d ≤ lag_ticks`` (ties: the longer delay, so
    that before any motion came back every command counts as still in the line) unless
    ``lag_fixed ≥ 0`` fixes it. The motion the servo still makes of the commands
    already sent, whatever comes next: ``e = dt Σ_{j < d̂} line[j] + dt (1 − α)/α v_d̂``
    [rad] (the commands in the line, each passing the ramp whole, and the ramp's decay;
    ``τ v`` as dt → 0); ``lag_on = 0``: ``e = 0``. ``delay`` is ``d̂`` [ticks].
    """
    sym = ca.SX.sym
    cmds, v_prev, err_prev = sym("line", line, n), sym("v", line, n), sym("err", line)
    dq, has_dq = sym("dq", n), sym("has_dq")
    P = sym("params", layout.size)
    lay = layout

    def par(name: str) -> ca.SX:
        return P[lay.slices[name]]

    dt = par("dt")
    v = v_prev + par("lag_alpha") * (cmds - v_prev)
    resid = ca.repmat(dq.T, line, 1) - v
    forget = par("lag_forget")
    err = forget * err_prev + has_dq * (1.0 - forget) * ca.sum2(resid * resid)
    best, best_err = ca.SX(0.0), ca.SX(INF)
    for j in range(line):
        take = (j <= par("lag_ticks")) * (err[j] <= best_err)
        best = ca.if_else(take, float(j), best)
        best_err = ca.if_else(take, err[j], best_err)
    delay = ca.if_else(par("lag_fixed") >= 0.0, par("lag_fixed"), best)
    flight = sum((j < delay) * cmds[j, :] for j in range(line))
    ramp = sum((delay == j) * v[j, :] for j in range(line))
    pending = par("lag_on") * (dt * flight + par("lag_ramp") * ramp).T
    return ca.Function("wamqp_servo_lag", [cmds, v_prev, err_prev, dq, has_dq, P],
                       [v, err, pending, delay],
                       ["line", "v", "err", "dq", "has_dq", "params"],
                       ["v_next", "err_next", "pending", "delay"])


def build_stages(robot: RobotModel, field_name: str, primitive: Primitive | None = None,
                 facets: int = 4) -> Stages:
    """The stage functions of one robot and field; the scene's numbers are the input
    ``params`` of every stage (:func:`parameter_values`).

    A spatial robot (``robot.dimension == 3``) takes the object ``primitive`` (sphere or
    box) and the friction pyramid's ``facets``: the same stages with frames of 3 axes,
    twist 6, poses ``(x, y, z, qx, qy, qz, qw)`` (docs/method.md, "Spatial").
    """
    if field_name not in FIELDS:
        raise ConfigError(f"must be one of {FIELDS}, got {field_name!r}", field="controller.field")
    n, k = robot.n_joints, robot.n_capsules
    spatial = robot.dimension == 3
    if spatial and primitive is None:
        raise CompileError("a spatial robot's tick needs the object primitive")
    d, w, ps = (3, 6, 7) if spatial else (2, 3, 3)  # frame axes, twist rows, pose entries
    sym = ca.SX.sym
    playout = parameter_layout(n, robot.dimension)
    P = sym("params", playout.size)

    def par(name: str) -> ca.SX:
        return P[playout.slices[name]]

    kn, kt, mu, kth = par("kn"), par("kt"), par("mu"), par("kth")
    R_obj, w_ext, dt = par("R_obj"), par("w_ext"), par("dt")

    # contacts ------------------------------------------------------------------
    q = sym("q", n)
    pose = sym("pose", ps)
    prev = sym("prev_active", k)
    chain = symbolic_chain(robot, q)
    if spatial:
        contacts = spatial_contacts_function(robot, primitive)
    else:
        center = pose[0:2]
        pen, act, nrm_l, tan_l, link_l, lev_l = [], [], [], [], [], []
        for i, (a3, b3) in enumerate(capsule_segments(robot, chain)):
            geo = capsule_disc(a3[0:2], b3[0:2], float(robot.radius_m[i]), center, R_obj)
            delta = geo.penetration
            pen.append(delta)
            act.append(ca.fmax(delta > 0.0, prev[i] * (delta > -par("hysteresis"))))
            nrm_l.append(geo.normal)
            tan_l.append(geo.tangent)
            link_l.append(geo.link_point)
            lev_l.append(geo.lever)
        penetration, active = ca.vertcat(*pen), ca.vertcat(*act)
        normal, tangent = ca.vertcat(*nrm_l), ca.vertcat(*tan_l)
        link_point, lever = ca.vertcat(*link_l), ca.vertcat(*lev_l)
        contacts = ca.Function(
            "wamqp_contacts", [q, pose, prev, P],
            [penetration, active, normal, tangent, link_point, lever],
            ["q", "pose", "prev_active", "params"],
            ["penetration", "active", "normal", "tangent", "link_point", "lever"])

    # forces that decide sliding ------------------------------------------------------
    measured = sym("measured", d * k)
    has_measured = sym("has_measured")
    pen_in, act_in = sym("penetration", k), sym("active", k)
    slip_speed = sym("slip_speed", k)  # filtered |v_t| of the last ticks [m/s]
    moving = slip_speed >= par("slip_min")  # slip_min = 0: the force ratio alone
    # per-contact k_n = k₀ exp(ρ), ρ the identified log ratio (0: the configured one)
    stiff_log = sym("stiffness_log", k)
    model_fn = act_in * normal_force(kn * ca.exp(stiff_log), pen_in)
    model_f = ca.vec(ca.horzcat(model_fn, ca.SX.zeros(k, d - 1)).T)
    prior = ca.if_else(has_measured > 0.5, measured, model_f)
    fn_p = prior[0::d]
    if spatial:
        ft1, ft2 = prior[1::3], prior[2::3]
        ft_norm = ca.sqrt(ft1 * ft1 + ft2 * ft2)
        sliding = act_in * moving * (fn_p > 0.0) * (ft_norm >= 0.999 * mu * fn_p)
        moving = ft_norm > 0.0
        safe = ca.if_else(moving, ft_norm, 1.0)
        slide_dir = mu * ca.vec(ca.horzcat(moving * ft1 / safe, moving * ft2 / safe).T)
        slide_name = "slip"
    else:
        ft_p = prior[1::2]
        sliding = act_in * moving * (fn_p > 0.0) * (ca.fabs(ft_p) >= 0.999 * mu * fn_p)
        slide_dir = mu * ca.sign(ft_p)
        slide_name = "mu_sign"
    prior_forces = ca.Function(
        "wamqp_prior_forces", [measured, has_measured, pen_in, act_in, slip_speed, stiff_log,
                               P],
        [prior, sliding, slide_dir],
        ["measured", "has_measured", "penetration", "active", "slip_speed", "stiffness_log",
         "params"],
        ["forces", "sliding", slide_name])

    # maps ----------------------------------------------------------------------
    slide_in = sym("sliding", k)
    tang_log = sym("tangential_log", k)  # per-contact sticking k_t = k_t0 exp(ρ_t)
    if spatial:
        maps = spatial_maps_function(robot)
    else:
        nrm_in, tan_in = sym("normal", 2 * k), sym("tangent", 2 * k)
        link_in, lev_in = sym("link_point", 2 * k), sym("lever", 2 * k)
        musign_in = sym("mu_sign", k)
        frames, links, levers, blocks = [], [], [], []
        for i in range(k):
            m_i, sl = act_in[i], slide_in[i]
            frames.append([nrm_in[2 * i:2 * i + 2], tan_in[2 * i:2 * i + 2]])
            links.append(link_in[2 * i:2 * i + 2])
            levers.append(lev_in[2 * i:2 * i + 2])
            blocks.append(m_i * stiffness_block(kn * ca.exp(stiff_log[i]),
                                                kt * ca.exp(tang_log[i]), sl,
                                                [musign_in[i]]))
        G, J, K, H, M, D, F, full_rank, cond = contact_maps(robot, chain, frames, links,
                                                             levers, act_in, blocks, kth)
        maps = ca.Function(
            "wamqp_maps", [q, nrm_in, tan_in, link_in, lev_in, act_in, slide_in, musign_in,
                           stiff_log, tang_log, P],
            [G, J, K, H, M, F, D, full_rank, cond],
            ["q", "normal", "tangent", "link_point", "lever", "active", "sliding",
             "mu_sign", "stiffness_log", "tangential_log", "params"],
            ["G", "J", "K", "H", "M", "F", "D", "full_rank", "cond"])

    # forces ---------------------------------------------------------------------
    prior_in = sym("prior", d * k)
    has_effort, effort = sym("has_effort"), sym("effort", n)
    G_in, J_in = sym("G", w, d * k), sym("J", d * k, n)
    full_in = sym("full_rank")
    pair_mask = pairs(act_in, d)
    f_eff = least_squares(ca.vertcat(J_in.T, G_in), ca.vertcat(effort, -w_ext), pair_mask)
    fn_model = prior_in[0::d]
    tangential = [d * i + a for i in range(k) for a in range(1, d)]
    ft_bal = least_squares(G_in[:, tangential], -w_ext - G_in[:, 0::d] @ fn_model,
                            pairs(act_in, d - 1))
    f_blind = ca.vec(ca.horzcat(fn_model, full_in * ca.reshape(ft_bal, d - 1, k).T).T)
    f_est = ca.if_else(has_effort > 0.5, f_eff, f_blind)
    f_out = ca.if_else(has_measured > 0.5, prior_in, f_est)
    forces = ca.Function(
        "wamqp_forces", [prior_in, has_measured, has_effort, effort, act_in, G_in, J_in,
                         full_in, P],
        [f_out], ["prior", "has_measured", "has_effort", "effort", "active", "G", "J",
                  "full_rank", "params"], ["forces"])

    # object pose: measured, else integrated with the last full-rank M ----------------
    pose_meas, has_pose = sym("pose_measured", ps), sym("has_pose")
    pose_prev, q_prev = sym("pose_prev", ps), sym("q_prev", n)
    M_prev, has_M = sym("M_prev", w, n), sym("has_M")
    integrated = integrate_pose_expression(pose_prev, has_M * (M_prev @ (q - q_prev)))
    pose_est = ca.Function(
        "wamqp_pose", [q, pose_meas, has_pose, pose_prev, q_prev, M_prev, has_M, P],
        [ca.if_else(has_pose > 0.5, pose_meas, integrated)],
        ["q", "pose_measured", "has_pose", "pose_prev", "q_prev", "M_prev", "has_M", "params"],
        ["pose"])

    # field ----------------------------------------------------------------------
    q_goal, x_goal = sym("q_goal", n), sym("pose_goal", ps)
    wq, pdiag = sym("wq", n), sym("p", w)
    has_q, has_o = sym("has_q"), sym("has_o")
    tol = sym("tolerances", 3)  # joint [rad], position [m], angle [rad]
    # the maps' structural patterns (another arm's joints are zeros of J, F's rows of
    # their contacts, K is block-diagonal by arm): the field, QP and post-solve stages
    # skip them (docs/performance.md, Baxter)
    M_in, F_in, K_in = (sym(name, maps.sparsity_out(name)) for name in ("M", "F", "K"))
    lv = lyapunov_function(n, robot.dimension)(
        q=q, pose=pose, q_goal=q_goal, pose_goal=x_goal, has_q=has_q, has_o=has_o, wq=wq,
        p=pdiag, M=M_in)
    e_q, e_o, V, a_grad = lv["e_q"], lv["e_o"], lv["V"], lv["a"]
    patterns = (maps.sparsity_out("F"), maps.sparsity_out("K"))
    _, incompatibility = metric_functions(d * k, n, patterns)
    # Fᵀ K_s⁻¹ F, its own stage: a switch the composed tick calls (squeeze_switch)
    squeeze_stage = squeeze_switch(d * k, n, patterns)
    squeeze = sym("squeeze", n, n)
    W = ca.SX.eye(n) + par("squeeze_w") * squeeze
    at_q = 1.0 - has_q + has_q * (ca.mmax(ca.fabs(e_q)) <= tol[0])
    if spatial:
        e_p, e_r = e_o[0:3], e_o[3:6]
        at_o = 1.0 - has_o + has_o * (ca.norm_2(e_p) <= tol[1]) * (ca.norm_2(e_r) <= tol[2])
        distance = ca.sqrt(ca.dot(e_q, e_q) + ca.dot(e_p, e_p) + R_obj ** 2 * ca.dot(e_r, e_r))
    else:
        at_o = (1.0 - has_o + has_o * (ca.norm_2(e_o[0:2]) <= tol[1])
                * (ca.fabs(e_o[2]) <= tol[2]))
        distance = ca.sqrt(ca.dot(e_q, e_q) + ca.dot(e_o[0:2], e_o[0:2])
                           + (R_obj * e_o[2]) ** 2)
    # within boost_dist of the goal the gain grows as boost_dist / distance, up to
    # boost_max × gain: the approach keeps the speed it had there instead of slowing
    # exponentially (controller.gain_boost_distance_m; 0 gives exactly 1, since
    # boost_max ≥ 1)
    boost = ca.fmin(ca.fmax(par("boost_dist") / ca.fmax(distance, 1e-12), 1.0),
                    par("boost_max"))
    fv = field_velocity_function(n, w)(
        a=a_grad, V=V, M=M_in, W=W, gain=par("gain") * boost, decay=par("decay"),
        rho_low=par("rho_low"), rho_high=par("rho_high"), pinv_damping=par("pinv_damping"),
        correction_cap=CORRECTION_CAP)
    u_naive, u_pert, rho = fv["u0"], fv["u"], fv["rho"]
    field_in = [q, pose, q_goal, x_goal, wq, pdiag, has_q, has_o, tol, M_in, squeeze, P]
    field_in_names = ["q", "pose", "q_goal", "pose_goal", "wq", "p", "has_q", "has_o",
                      "tolerances", "M", "squeeze", "params"]
    field_out_names = ["e_q", "e_o", "V", "a", "W", "u", "rho", "at_goal", "distance"]
    fields = {
        name: ca.Function(f"wamqp_field_{name}", field_in,
                          [e_q, e_o, V, a_grad, W, u, r, at_q * at_o, distance],
                          field_in_names, field_out_names)
        for name, u, r in (("naive", u_naive, ca.SX(0.0)), ("perturbed", u_pert, rho))}

    # QP (wamqp.control.qp) --------------------------------------------------------
    friction = friction_facets(d, facets)
    per_contact = 2 + len(friction) + d
    nv, ni = n + k + 1, per_contact * k + 1 + w
    f_in = sym("forces", d * k)
    # the forces the servo's command line still brings (servo_lag_function), in the rows
    # that controller.servo_lag_rows names (SERVO_LAG_ROWS)
    lag_in = sym("lag_forces", d * k)
    f_cone = f_in + par("lag_cone") * lag_in
    D_in, W_in = sym("D", maps.sparsity_out("D")), sym("W", n, n)
    u_in, a_in = sym("u", n), sym("a", n)
    V_in = sym("V")
    Fn = F_in[0::d, :]
    fn_all = f_in[0::d] + par("lag_reg") * lag_in[0::d]
    wf = par("wf")
    Hq = W_in + par("eps_v") * ca.SX.eye(n) + (wf * dt * dt) * (Fn.T @ Fn)
    gq = -(W_in @ u_in) + (wf * dt) * (Fn.T @ (act_in * (fn_all - par("force_desired"))))
    Hqp = ca.SX.zeros(nv, nv)
    Hqp[:n, :n] = Hq
    Hqp[n:, n:] = ca.SX.eye(k + 1)
    gqp = ca.vertcat(gq, par("slack_f") * ca.SX.ones(k, 1), par("slack_V"))
    C = ca.SX.zeros(ni, nv)
    lo: list[ca.SX] = [ca.SX(-INF)] * ni
    up: list[ca.SX] = [ca.SX(INF)] * ni
    mu_s, vc, beta = par("mu_safe"), par("vc"), par("beta")
    force_min, force_max = par("force_min"), par("force_max")
    for i in range(k):
        m_i = act_in[i]
        contact_rows(C, lo, up, per_contact * i, n + i, n, m_i, m_i * (1.0 - slide_in[i]),
                     f_cone[d * i:d * i + d], F_in[d * i:d * i + d, :],
                     D_in[d * i:d * i + d, :], friction, dt=dt, beta=beta, mu_s=mu_s, vc=vc,
                     force_min=force_min, force_max=force_max,
                     window=(f_in[d * i] + par("lag_low") * lag_in[d * i],
                             f_in[d * i] + par("lag_high") * lag_in[d * i]),
                     rate=par("force_rate"))
    row = per_contact * k
    a_norm = ca.norm_2(a_in)
    big = a_norm > 1e-12
    safe_norm = ca.if_else(big, a_norm, 1.0)
    C[row, :n] = (big * a_in / safe_norm).T  # convergence row, normalised to rad/s
    C[row, n + k] = -big
    up[row] = ca.if_else(big, -par("decay") * V_in / safe_norm, INF)
    C[row + 1:row + 1 + w, :n] = M_in  # object twist
    for r in range(w):
        lo[row + 1 + r] = -par("twist_max")[r]
        up[row + 1 + r] = par("twist_max")[r]
    v_max = par("v_max")
    lower = ca.fmin(ca.fmax(-v_max, (par("q_min") - q) / dt), 0.0)
    upper = ca.fmax(ca.fmin(v_max, (par("q_max") - q) / dt), 0.0)
    # the command's acceleration away from zero bounded by accel_max [rad/s²] (0: off):
    # q̇ within q̇_prev ± a dt, widened to include 0 so that stopping stays feasible
    # (lifted while an active contact's force, with the command line's, is at or above
    # accel_release [N]: the command may then reverse at once; 0: never lifted)
    dq_prev = sym("dq_prev", n)
    f_top = ca.mmax(act_in * (f_in[0::d] + lag_in[0::d])) if k else ca.SX(0.0)
    release = (par("accel_release") > 0.0) * (f_top >= par("accel_release"))
    step = ca.if_else(ca.logic_and(par("accel_max") > 0.0, release < 0.5),
                      par("accel_max") * dt, INF)
    lower = ca.fmax(lower, ca.fmin(dq_prev - step, 0.0))
    upper = ca.fmin(upper, ca.fmax(dq_prev + step, 0.0))
    lb = ca.vertcat(lower, ca.SX.zeros(k + 1, 1))
    ub = ca.vertcat(upper, INF * ca.SX.ones(k + 1, 1))
    qp = ca.Function(
        "wamqp_qp", [q, f_in, act_in, slide_in, F_in, D_in, M_in, W_in, u_in, a_in, V_in, P,
                     lag_in, dq_prev],
        [Hqp, gqp, C, ca.vertcat(*lo), ca.vertcat(*up), lb, ub],
        ["q", "forces", "active", "sliding", "F", "D", "M", "W", "u", "a", "V", "params",
         "lag_forces", "dq_prev"],
        ["H", "g", "C", "lo", "up", "lb", "ub"])

    # after the solve --------------------------------------------------------------
    x_in, lb_in, ub_in = sym("x", nv), sym("lb", nv), sym("ub", nv)
    dq = ca.fmin(ca.fmax(x_in[:n], lb_in[:n]), ub_in[:n])
    squeeze_in = sym("squeeze", n, n)  # Fᵀ K_s⁻¹ F from the squeeze stage
    fdot = F_in @ dq
    chi = incompatibility(dq, J_in, K_in, squeeze_in)
    post = ca.Function(
        "wamqp_post", [x_in, lb_in, ub_in, J_in, K_in, F_in, a_in, f_in, squeeze_in, P],
        [dq, chi, ca.dot(a_in, dq), f_in + dt * fdot, x_in[n:n + k], x_in[n + k]],
        ["x", "lb", "ub", "J", "K", "F", "a", "forces", "squeeze", "params"],
        ["dq", "chi", "lyapunov_rate", "predicted", "force_slack", "lyapunov_slack"])

    return Stages(n, k, contacts, prior_forces, maps, forces, pose_est, fields[field_name],
                  qp, post, playout, fields, dimension=robot.dimension, nv=nv, ni=ni,
                  contact_torque=contact_torque_function(robot, chain, q, P, playout),
                  squeeze=squeeze_stage)


def _flat(x: ca.MX) -> ca.MX:
    """Row-major flattening (numpy order) of a CasADi matrix."""
    return ca.vec(x.T)


def _unflat(v: ca.MX, shape: tuple[int, ...]) -> ca.MX:
    if len(shape) <= 1:
        return v
    r, c = shape
    return ca.reshape(v, c, r).T


#: The pieces of the ``qp`` output stored column-major (as their transposes, row-major):
#: read them as ``qp.view(buf, name).T``.
QP_TRANSPOSED = ("H", "C")


@dataclass
class TickFunctions:
    """The composed tick and its buffer layouts.

    ``tick(state, goal, memory, params) → (report, memory_next, qp)`` solves the QP
    in-graph with CasADi's ``daqp`` conic; ``tick_given(state, goal, memory, params, x)``
    is the same graph with the QP solution ``x`` given (the fallback solvers and
    cross-checks use it: with ``x = 0`` for the QP data, then with their solution).
    """

    stages: Stages
    tick: ca.Function
    tick_given: ca.Function
    state: Layout
    goal: Layout
    memory: Layout
    report: Layout
    qp: Layout


def contact_motion_expression(*, J: ca.MX, G: ca.MX, dq: ca.MX, pose: ca.MX,
                              pose_prev: ca.MX) -> ca.MX:
    """The link points' motion relative to the object's along each contact's axes
    (d·k, stacked ``(n, t, …)`` per contact) [m]: ``J Δq − Gᵀ e(x, x_prev)`` for the
    joint step ``dq`` = ``Δq`` [rad], ``e`` the pose step (:func:`pose_error_expression`:
    the wrapped angle, in 3-D the rotation vector). Its tangential part is the slip, or,
    while a contact sticks, the change of its tangential deformation."""
    return J @ dq - G.T @ pose_error_expression(pose, pose_prev)


def rigidity_expression(*, tangential_log: ca.MX, active: ca.MX, params: ca.MX,
                        layout: Layout) -> ca.MX:
    """How rigidly the active contacts stick, by the tangential identifier, in [0, 1]:
    the mean over the active contacts of ``ρ_t / ln(k_t,rigid / k_t0)`` (``ρ_t =
    ln(k̂_t / k_t0)``) clipped to [0, 1]: 0 at the configured spring, 1 at the rigid
    limit; 1 when the sticking model already is the rigid one (``contacts.sticking =
    "rigid"``), 0 with no active contact."""
    log_hi = ca.log(params[layout.slices["idt_hi"]])
    share = ca.if_else(log_hi > 1e-9,
                       ca.fmin(ca.fmax(tangential_log / ca.fmax(log_hi, 1e-9), 0.0), 1.0),
                       1.0)
    return ca.sum1(active * share) / ca.fmax(ca.sum1(active), 1.0)


def slip_speed_expression(*, J: ca.MX, G: ca.MX, dq: ca.MX, pose: ca.MX, pose_prev: ca.MX,
                          slip_prev: ca.MX, params: ca.MX, layout: Layout) -> ca.MX:
    """Each contact's tangential slip speed [m/s], low-passed: the sliding test's memory.

    The link point's velocity along the contact axes is ``J q̇`` (measured ``q̇``), the
    object point's ``Gᵀ ẋ`` with the object twist ``ẋ = e(x, x_prev) / dt``
    (:func:`pose_error_expression`: the wrapped angle, in 3-D the rotation vector);
    their tangential difference ``v_t`` is the slip. ``s ← s + α (‖v_t‖ − s)``,
    ``α = dt / (dt + SLIP_FILTER_S)``. Inactive contacts have zero rows, so their
    ``s`` decays to 0. Without a measured pose the pose is the model's (integrated with
    ``M``), and ``v_t = D q̇`` is the model's own deformation rate. A non-finite
    speed (a memory without a previous pose) counts as 0.
    """
    d = J.shape[0] // slip_prev.numel()
    dt = params[layout.slices["dt"]]
    v = contact_motion_expression(J=J, G=G, dq=dt * dq, pose=pose, pose_prev=pose_prev) / dt
    vt = ca.reshape(v, d, slip_prev.numel())[1:, :]
    speed = ca.sqrt(ca.sum1(vt * vt)).T
    speed = ca.if_else(speed < INF, speed, 0.0)  # no previous pose (zero quaternion)
    alpha = dt / (dt + SLIP_FILTER_S)
    return slip_prev + alpha * (speed - slip_prev)


def forces_switch_function(stages: Stages) -> ca.Function:
    """``(which, *forces inputs, q, dq, has_dq, dq_prev, has_dq_prev, dt) → forces``: the
    ``forces`` stage as a switch of three.

    ``which`` 0: the measured forces (the stage's pass-through), 1: the estimate from
    the efforts less the arms' inertial torque (the ``contact_torque`` stage of the
    ``effort`` input and the trailing ones), 2: the blind one — each the stage with its
    flags fixed, so SX drops the branches it does not take. The stage itself is
    branch-free; switched, a tick neither runs nor loads into its instruction cache the
    code of the estimates (and the Newton–Euler) it does not use (docs/performance.md,
    issue 9).
    """
    fi = stages.forces.sx_in()
    ti = stages.contact_torque.sx_in()[:6]  # q, dq, has_dq, dq_prev, has_dq_prev, dt
    inputs = [*fi, *ti]
    torque = stages.contact_torque(*ti, fi[3], fi[8])

    def fixed(name: str, has_effort: float, effort: ca.SX) -> ca.Function:
        return ca.Function(name, inputs,
                           [stages.forces(fi[0], 0.0, has_effort, effort, *fi[4:])])

    return ca.Function.conditional(
        "wamqp_forces_switch",
        [ca.Function("wamqp_forces_measured", inputs, [fi[0]]),
         fixed("wamqp_forces_effort", 1.0, torque)],
        fixed("wamqp_forces_blind", 0.0, fi[3]))


def build_tick(stages: Stages, *, servo_line: int = 0) -> TickFunctions:
    """Compose the stages into one tick with the QP solved in-graph (see TickFunctions).

    ``servo_line``: the commands the servo-lag model keeps (:data:`SERVO_LINE` when
    ``controller.servo_delay_max_s`` or ``servo_delay_s`` turns it on, :func:`servo_line_of`);
    0 builds the tick without it — no command line in the memory and ``lag_forces = 0``
    — so that the default tick pays nothing for it (Baxter: 1.5–3 µs a tick with the
    line kept and the model switched off)."""
    n, k = stages.n, stages.k
    nv, ni = stages.nv, stages.ni
    spatial = stages.dimension == 3
    d, w, ps = (3, 6, 7) if spatial else (2, 3, 3)  # frame axes, twist rows, pose entries
    # dq and dt [s] (the measured tick) difference the velocities for the efforts' tick
    state = Layout.of([("q", (n,)), ("pose", (ps,)), ("forces", (k, d)), ("effort", (n,)),
                       ("dq", (n,)), ("has_pose", ()), ("has_forces", ()), ("has_effort", ()),
                       ("has_dq", ()), ("dt", ())])
    goal = Layout.of([("q_goal", (n,)), ("pose_goal", (ps,)), ("wq", (n,)), ("p", (w,)),
                      ("has_q", ()), ("has_o", ()), ("tolerances", (3,))])
    # lam: the last in-graph solve's multipliers (box, then rows), its warm start; in 3-D
    # the contacts' tangent axes (one-hot) carry their hysteresis; dq: the last q̇
    axes = [("axis", (k, 3))] if spatial else []
    # slip: each contact's filtered tangential slip speed, for the next sliding test;
    # stiffness: the identifier's state per contact (wamqp.model.identification);
    # pending, dq_cmd: the motion commanded but not yet made, the last command; tau_c:
    # the contacts' joint torque Jᵀ f of the last tick (tau_set: 1 once there is one);
    # shear, tangential: each sticking contact's tangential deformation [m] (along t1)
    # and the tangential identifier's state
    memory = Layout.of([("active", (k,)), ("pose", (ps,)), ("q", (n,)), ("M", (w, n)),
                        ("has_M", ()), *axes, ("dq", (n,)), ("has_dq", ()),
                        ("slip", (k,)), ("stiffness", (k, STATE_SIZE)),
                        ("shear", (k,)), ("tangential", (k, STATE_SIZE)),
                        ("pending", (n,)), ("dq_cmd", (n,)), ("tau_c", (n,)),
                        ("tau_set", ()), ("f_est", (k, d)), ("f_est_set", ()),
                        *(((("cmd_line", (servo_line, n)), ("lag_v", (servo_line, n)),
                            ("lag_err", (servo_line,)), ("lag_delay", ())))
                          if servo_line else ()),
                        ("lam", (nv + ni,))])
    report = Layout.of([
        ("dq", (n,)), ("u", (n,)), ("forces", (k, d)), ("predicted", (k, d)),
        ("active", (k,)), ("sliding", (k,)), ("pose", (ps,)), ("force_slack", (k,)),
        ("full_rank", ()), ("cond", ()), ("at_goal", ()), ("distance", ()), ("V", ()),
        ("rho", ()), ("chi", ()), ("lyapunov_rate", ()), ("lyapunov_slack", ()),
        ("qp_violation", ()), ("x_sum", ()), ("memory_sum", ()), ("state_sum", ()),
        ("force_slack_max", ()), ("report_sum", ())])
    # H and C column-major (CasADi's own order, so the output is a copy and not a
    # transpose: 2 553 strided writes for Baxter's C): stored as Hᵀ (nv×nv) and Cᵀ
    # (nv×ni) row-major; the controller views them transposed (QP_TRANSPOSED)
    qp_layout = Layout.of([("H", (nv, nv)), ("g", (nv,)), ("C", (nv, ni)), ("lo", (ni,)),
                           ("up", (ni,)), ("lb", (nv,)), ("ub", (nv,))])

    s_in, g_in, m_in, p_in = (ca.MX.sym(name, lay.size) for name, lay in
                              (("state", state), ("goal", goal), ("memory", memory),
                               ("params", stages.params)))
    x_given = ca.MX.sym("x", nv)

    def piece(v: ca.MX, lay: Layout, name: str) -> ca.MX:
        sl = lay.slices[name]
        return _unflat(v[sl.start:sl.stop], lay.shapes[name])

    S = {name: piece(s_in, state, name) for name in state.slices}
    Gl = {name: piece(g_in, goal, name) for name in goal.slices}
    Mm = {name: piece(m_in, memory, name) for name in memory.slices}
    q = S["q"]
    stiff_log = Mm["stiffness"][:, 0]  # the identified ln(k̂/k₀) of the last tick
    tang_log = Mm["tangential"][:, 0]  # the identified ln(k̂_t/k_t0) of the last tick
    pose = stages.pose(q=q, pose_measured=S["pose"], has_pose=S["has_pose"],
                       pose_prev=Mm["pose"], q_prev=Mm["q"], M_prev=Mm["M"],
                       has_M=Mm["has_M"], params=p_in)["pose"]
    if spatial:
        c = stages.contacts(q=q, pose=pose, prev_active=Mm["active"],
                            prev_axis=_flat(Mm["axis"]), params=p_in)
    else:
        c = stages.contacts(q=q, pose=pose, prev_active=Mm["active"], params=p_in)
    # blind with efforts: a contact stays active while its last estimated normal force is
    # at least keep_n [N] (the integrated pose drifts; a loaded link that the drifted
    # geometry calls open would hand its torque to the others' estimates)
    blind_effort = (1.0 - S["has_forces"]) * (1.0 - S["has_pose"]) * S["has_effort"]
    keep_n = p_in[stages.params.slices["keep_n"]]
    kept = blind_effort * Mm["f_est_set"] * (keep_n > 0.0) * Mm["active"] \
        * (Mm["f_est"][:, 0] >= keep_n)
    c = dict(c)
    c["active"] = ca.fmax(c["active"], kept)
    # the forces that decide sliding: measured, else (efforts) the last tick's estimate
    # (f_est: one tick late), else the compliance model's
    from_estimate = (1.0 - S["has_forces"]) * S["has_effort"] * Mm["f_est_set"] \
        * p_in[stages.params.slices["effort_sliding"]]
    pf = stages.prior_forces(measured=ca.if_else(S["has_forces"] > 0.5, _flat(S["forces"]),
                                                 _flat(Mm["f_est"])),
                             has_measured=ca.fmax(S["has_forces"], from_estimate),
                             penetration=c["penetration"], active=c["active"],
                             slip_speed=Mm["slip"], stiffness_log=stiff_log, params=p_in)
    if spatial:
        mp = stages.maps(q=q, frame=c["frame"], link_point=c["link_point"], lever=c["lever"],
                         active=c["active"], sliding=pf["sliding"], slip=pf["slip"],
                         stiffness_log=stiff_log, tangential_log=tang_log, params=p_in)
    else:
        mp = stages.maps(q=q, normal=c["normal"], tangent=c["tangent"],
                         link_point=c["link_point"], lever=c["lever"], active=c["active"],
                         sliding=pf["sliding"], mu_sign=pf["mu_sign"], stiffness_log=stiff_log,
                         tangential_log=tang_log, params=p_in)
    forces_switch = forces_switch_function(stages)
    which = ca.if_else(S["has_forces"] > 0.5, 0, ca.if_else(S["has_effort"] > 0.5, 1, 2))
    f = forces_switch(which, pf["forces"], S["has_forces"], S["has_effort"], S["effort"],
                      c["active"], mp["G"], mp["J"], mp["full_rank"], p_in, q, S["dq"],
                      S["has_dq"], Mm["dq"], Mm["has_dq"], S["dt"])
    # Fᵀ K_s⁻¹ F: Fᵀ D when no active contact slides (K symmetric), else the solve; a
    # switch called here, on MX, so that a tick runs only its branch
    squeeze = stages.squeeze(ca.mmax(c["active"] * pf["sliding"]) > 0.5, mp["F"], mp["K"],
                             pairs(c["active"], d), mp["D"])
    fd = stages.field(q=q, pose=pose, q_goal=Gl["q_goal"], pose_goal=Gl["pose_goal"],
                      wq=Gl["wq"], p=Gl["p"], has_q=Gl["has_q"], has_o=Gl["has_o"],
                      tolerances=Gl["tolerances"], M=mp["M"], squeeze=squeeze, params=p_in)
    # e ← λ (e + dt (q̇_cmd,prev − q̇) − K_θ⁻¹ Δ(Jᵀ f)): what the servo still owes of past
    # commands, less its deflection under the changing contact torque (static, and in K
    # already); the QP's window and cone rows see the forces that motion will bring
    # (λ = 0: off); pending_rigid: λ scaled by r, how rigidly the contacts were identified
    # to stick (the last tick's tangential identifier): the memory 1/(1/leak − ln r / dt)
    # falls from the leak (r = 1) to nothing (r = 0) as the contacts look less rigid
    dt_tick = p_in[stages.params.slices["dt"]]
    tau_c = mp["J"].T @ f
    deflection = Mm["tau_set"] * (tau_c - Mm["tau_c"]) / p_in[stages.params.slices["kth"]]
    pending_rigid = p_in[stages.params.slices["pending_rigid"]]
    rigidity = rigidity_expression(tangential_log=tang_log, active=c["active"], params=p_in,
                                   layout=stages.params)
    pending = p_in[stages.params.slices["pending_decay"]] \
        * (1.0 - pending_rigid + pending_rigid * rigidity) * (
        Mm["pending"] + dt_tick * (Mm["dq_cmd"] - S["dq"]) - deflection)
    # the command line's own motion still to come (the dead time and ramp identified
    # from commanded against measured q̇: servo_lag_function), whatever the servo owes
    if servo_line:  # built only when the model is on (servo_line_of), so no switch
        lag = servo_lag_function(n, stages.params, servo_line)(
            line=Mm["cmd_line"], v=Mm["lag_v"], err=Mm["lag_err"], dq=S["dq"],
            has_dq=S["has_dq"], params=p_in)
        lag_forces = mp["F"] @ lag["pending"]
    else:
        lag_forces = ca.MX.zeros(d * k, 1)
    # forces not measured are estimates: the QP's window shrinks by margin_est more at
    # each edge (controller.force_window_margin_estimated_n)
    edges = np.zeros(stages.params.size)
    edges[stages.params.slices["force_min"]] = 1.0
    edges[stages.params.slices["force_max"]] = -1.0
    p_qp = p_in + ((1.0 - S["has_forces"]) * p_in[stages.params.slices["margin_est"]]) \
        * ca.DM(edges)
    qd = stages.qp(q=q, forces=f + mp["F"] @ pending, lag_forces=lag_forces,
                   dq_prev=Mm["dq_cmd"],
                   active=c["active"],
                   sliding=pf["sliding"], F=mp["F"],
                   D=mp["D"], M=mp["M"], W=fd["W"], u=fd["u"], a=fd["a"], V=fd["V"],
                   params=p_qp)
    qp_out = ca.densify(ca.vertcat(*(ca.vec(qd[name]) for name in qp_layout.slices)))
    slip = slip_speed_expression(J=mp["J"], G=mp["G"], dq=S["dq"], pose=pose,
                                 pose_prev=Mm["pose"], slip_prev=Mm["slip"], params=p_in,
                                 layout=stages.params)
    par = {name: p_in[stages.params.slices[name]] for name in
           ("kn", "id_on", "id_forgetting", "id_weight", "id_bounds", "id_pooled",
            "id_blind")}
    # identified where the penetration is geometric (pose measured) and the force is
    # not the model's own (measured, or from the efforts); used from the next tick on.
    # Blind (id_blind): the efforts' estimate against the model's penetration, whose
    # changes are the deformation D Δq the maps predict — one pooled stiffness
    blind_id = par["id_blind"] * (1.0 - S["has_pose"]) * (1.0 - S["has_forces"]) \
        * S["has_effort"]
    identify = par["id_on"] * ca.fmax(S["has_pose"] * ca.fmax(S["has_forces"],
                                                              S["has_effort"]), blind_id)
    ident = stiffness_update_function(k)(
        state=_flat(Mm["stiffness"]), penetration=c["penetration"], force=f[0::d],
        use=identify * c["active"], k0=par["kn"], forgetting=par["id_forgetting"],
        prior_weight=par["id_weight"], k_lo=par["id_bounds"][0], k_hi=par["id_bounds"][1],
        pooled=ca.fmax(par["id_pooled"], blind_id))
    # the tangential stiffness of sticking contacts: their deformation along t1 (the
    # link points' motion relative to the object's since the last tick, summed while
    # they stick) regressed on the measured (or effort-estimated) f_t, pose measured
    idt = p_in[stages.params.slices["idt_on"]]
    step = contact_motion_expression(J=mp["J"], G=mp["G"], dq=q - Mm["q"], pose=pose,
                                     pose_prev=Mm["pose"])[1::d]
    step_ok = ca.logic_and(ca.fabs(step) < INF, Mm["tau_set"] > 0.5)  # a last tick
    stick = idt * S["has_pose"] * ca.fmax(S["has_forces"], S["has_effort"]) \
        * c["active"] * (1.0 - pf["sliding"]) * step_ok
    shear = Mm["shear"] + ca.if_else(stick > 0.5, step, 0.0)
    ident_t = stiffness_update_function(k)(
        state=_flat(Mm["tangential"]), penetration=shear, force=f[1::d], use=stick,
        k0=p_in[stages.params.slices["kt"]], forgetting=par["id_forgetting"],
        prior_weight=par["id_weight"], k_lo=1.0,
        k_hi=p_in[stages.params.slices["idt_hi"]], pooled=par["id_pooled"])
    f_est = ca.if_else(ca.fabs(f) < INF, f, 0.0)  # the next tick's sliding test (above)
    memory_model = ca.vertcat(c["active"], pose, q, _flat(mp["M"]), mp["full_rank"],
                              *([c["axis"]] if spatial else []), S["dq"], S["has_dq"],
                              slip, ident["state_next"], shear, ident_t["state_next"])

    def remember(lam: ca.MX, x: ca.MX) -> ca.MX:
        # a non-finite multiplier (failed solve) restarts the next solve cold, never NaN
        dq_cmd = ca.fmin(ca.fmax(x[:n], qd["lb"][:n]), qd["ub"][:n])
        dq_cmd = ca.if_else(ca.fabs(dq_cmd) < INF, dq_cmd, 0.0)
        servo = []
        if servo_line:
            line = ca.vertcat(dq_cmd.T, Mm["cmd_line"][:servo_line - 1, :])
            servo = [_flat(line), _flat(lag["v_next"]), lag["err_next"], lag["delay"]]
        return ca.densify(ca.vertcat(memory_model, pending, dq_cmd, tau_c, 1.0, f_est, 1.0,
                                     *servo, ca.if_else(ca.fabs(lam) < INF, lam, 0.0)))

    def finish(x: ca.MX, memory_next: ca.MX) -> ca.MX:
        po = stages.post(x=x, lb=qd["lb"], ub=qd["ub"], J=mp["J"], K=mp["K"], F=mp["F"],
                         a=fd["a"], forces=f, squeeze=squeeze, params=p_in)
        cx = qd["C"] @ x
        violation = ca.mmax(ca.vertcat(qd["lo"] - cx, cx - qd["up"], qd["lb"] - x,
                                       x - qd["ub"], 0.0))
        pieces = {
            "dq": po["dq"], "u": fd["u"], "forces": f, "predicted": po["predicted"],
            "active": c["active"], "sliding": pf["sliding"], "pose": pose,
            "force_slack": po["force_slack"], "full_rank": mp["full_rank"],
            "cond": mp["cond"], "at_goal": fd["at_goal"], "distance": fd["distance"],
            "V": fd["V"], "rho": fd["rho"], "chi": po["chi"],
            "lyapunov_rate": po["lyapunov_rate"], "lyapunov_slack": po["lyapunov_slack"],
            "qp_violation": violation,
            # NaN if any entry of x is (C's fmin/fmax would hide it in the clipped q̇)
            "x_sum": ca.sum1(x),
            # NaN/inf if the carried state is
            "memory_sum": ca.sum1(memory_next),
            # NaN/inf if any input is, used or not: the tick's test of the state it was
            # given (the controller then names the field, Controller._check_state)
            "state_sum": ca.sum1(s_in),
            "force_slack_max": ca.mmax(po["force_slack"]) if k else ca.MX(0.0)}
        body = ca.vertcat(*(pieces[name] for name in report.slices if name != "report_sum"))
        # NaN/inf if any entry is: the one scalar a tick reads to trust the whole report
        return ca.densify(ca.vertcat(body, ca.sum1(body)))

    # the conic takes H and C in their structural patterns (C's slack columns are almost
    # all zeros): its call densifies them once, into DAQP's arrays, not twice
    solver = ca.conic("wamqp_daqp", "daqp", {"h": qd["H"].sparsity(), "a": qd["C"].sparsity()},
                      {"error_on_fail": False, "print_problem": False})
    lam0 = Mm["lam"]
    sol = solver(h=qd["H"], g=qd["g"], a=qd["C"], lba=qd["lo"],
                 uba=qd["up"], lbx=qd["lb"], ubx=qd["ub"], lam_x0=lam0[:nv],
                 lam_a0=lam0[nv:])
    names_in = ["state", "goal", "memory", "params"]
    names_out = ["report", "memory_next", "qp"]
    mem_solved = remember(ca.vertcat(sol["lam_x"], sol["lam_a"]), sol["x"])
    # no multipliers: the next solve is cold
    mem_given = remember(ca.MX.zeros(nv + ni, 1), x_given)
    tick = ca.Function("wamqp_tick", [s_in, g_in, m_in, p_in],
                       [finish(sol["x"], mem_solved), mem_solved, qp_out], names_in, names_out)
    tick_given = ca.Function("wamqp_tick_given", [s_in, g_in, m_in, p_in, x_given],
                             [finish(x_given, mem_given), mem_given, qp_out],
                             [*names_in, "x"], names_out)
    return TickFunctions(stages, tick, tick_given, state, goal, memory, report, qp_layout)
