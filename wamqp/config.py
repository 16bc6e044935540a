"""Validated scene configuration (TOML), cross-checked against the URDF.

A scene file names the URDF (path relative to the scene file), the candidate contact
links, the object, the initial grasp, and the parameters of the controller, the
simulators and the service. Every key carries its unit in its name (``_m``, ``_n``,
``_rad``, ``_s``, ``_hz``, ``_n_per_m`` …). Unknown keys, wrong sizes, non-finite
numbers, links missing from the URDF and limits looser than the URDF's are
:class:`~wamqp.exceptions.ConfigError` naming the key.

pydantic does the validation: it gives per-field error locations for free, which is
exactly what "an error naming the key" needs.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_serializer,
    field_validator,
    model_validator,
)

from wamqp.exceptions import ConfigError
from wamqp.planner.obstacles import (
    Finite,
    ObstacleSpec,
    PositiveFinite,
    check_finite,
    check_unit_quaternion,
    error_path,
    pose_from_wire,
    pose_to_wire,
)


def _finite_list(values: list[float]) -> list[float]:
    for v in values:
        check_finite(v)
    return values


Positive = PositiveFinite
NonNegative = Annotated[float, AfterValidator(check_finite), Field(ge=0.0)]
FiniteList = Annotated[list[float], AfterValidator(_finite_list)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class RobotConfig(_Strict):
    """The arms: URDF and the joint-servo properties not in the URDF."""

    name: str = Field("wam", pattern=r"^[A-Za-z0-9_\-]+$")
    urdf: str = "default.urdf"
    #: Position-servo stiffness of each joint; enters the contact stiffness as
    #: ``K⁻¹ = C_contact + J K_θ⁻¹ Jᵀ``. ``inf`` would mean rigid servos.
    joint_stiffness_nm_per_rad: Positive = 2000.0
    #: Velocity limit used by the controller; must not exceed the URDF's.
    velocity_max_rad_s: Positive = 0.5
    #: Margin kept from the URDF position limits.
    position_margin_rad: NonNegative = 0.02
    #: Joints removed from the model at fixed positions (name → rad or m), e.g. a
    #: head pan and gripper fingers (``pinocchio.buildReducedModel``); every other key
    #: that counts joints (``grasp.q_init_rad`` …) counts the remaining ones.
    locked_joints: dict[str, Finite] = Field(default_factory=dict)


class ObjectConfig(_Strict):
    """The held object: a disc in a planar scene; a sphere, cylinder or box in 3-D.

    Dimensions in the object's own frame (origin at its centre of mass): a disc or
    sphere has ``radius_m``; a cylinder ``radius_m`` and ``length_m`` along its z-axis;
    a box the full edge lengths ``size_m`` (x, y, z). Mass and inertia matter where the
    object's weight does (``gravity_m_s2`` non-zero, 3-D scenes); the inertia defaults
    to the uniform solid's (:func:`wamqp.model.primitives.uniform_inertia`).
    """

    shape: Literal["disc", "sphere", "cylinder", "box"] = "disc"
    radius_m: Positive = 0.12
    length_m: Positive | None = None
    size_m: FiniteList | None = None
    #: [kg]: the one mass every plant uses (MuJoCo's body, the spatial statics' weight).
    mass_kg: Positive = 0.5
    #: Principal moments of inertia about the centre of mass, object axes [kg·m²];
    #: None: the uniform solid's.
    inertia_kgm2: FiniteList | None = None
    #: Gravitational acceleration in the world [m/s²]; zero for the horizontal plane.
    gravity_m_s2: FiniteList = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    #: Nominal pose: planar (x, y, θ) [m, m, rad]; spatial, as written in the scene
    #: file, ``[x, y, z, qw, qx, qy, qz]`` [m, unit quaternion, scalar FIRST] — the
    #: order of protocol v2 and of ``wamqp goal --object``, so a pose is typed one way
    #: everywhere. Held (and read by the code) as wamqp's internal ``(x, y, z, qx, qy,
    #: qz, qw)``, Pinocchio's order; a dump writes the file's order back. The true
    #: initial pose is the static equilibrium found from here.
    pose_init: FiniteList = Field(default_factory=lambda: [0.0, 0.30, 0.0])
    #: External wrench on the object besides gravity: planar (fx, fy, τz), spatial
    #: (fx, fy, fz, τx, τy, τz) about the centre of mass [N, N·m].
    wrench_ext: FiniteList = Field(default_factory=lambda: [0.0, 0.0, 0.0])

    @field_validator("pose_init", mode="after")
    @classmethod
    def _pose_from_file(cls, pose: list[float]) -> list[float]:
        if len(pose) not in (3, 7):
            raise ValueError("pose_init must have 3 entries (x_m, y_m, theta_rad) or, in "
                             "3-D, 7 (x_m, y_m, z_m, qw, qx, qy, qz)")
        if len(pose) == 3:
            return pose
        # the wire's unit-quaternion rule (tolerance, renormalisation, message)
        return [float(v) for v in pose_from_wire(check_unit_quaternion(pose))]

    @field_serializer("pose_init")
    def _pose_to_file(self, pose: list[float]) -> list[float]:
        return pose_to_wire(pose) if len(pose) == 7 else list(pose)

    @model_validator(mode="after")
    def _sizes(self) -> ObjectConfig:
        if len(self.wrench_ext) not in (3, 6):
            raise ValueError("wrench_ext must have 3 entries (fx_n, fy_n, tau_nm) or, in "
                             "3-D, 6 (force [N], torque [N·m])")
        if len(self.gravity_m_s2) != 3:
            raise ValueError("gravity_m_s2 must have 3 entries (x, y, z) [m/s²]")
        if self.shape == "cylinder" and self.length_m is None:
            raise ValueError("a cylinder needs length_m")
        if self.shape == "box" and (
                self.size_m is None or len(self.size_m) != 3 or min(self.size_m) <= 0):
            raise ValueError("a box needs size_m, 3 positive edge lengths [m]")
        if self.inertia_kgm2 is not None and (
                len(self.inertia_kgm2) != 3 or min(self.inertia_kgm2) <= 0):
            raise ValueError("inertia_kgm2 must be 3 positive principal moments [kg·m²]")
        return self


class ContactConfig(_Strict):
    """Candidate contacts and the compliant contact law."""

    #: URDF links whose collision cylinder is a candidate contact capsule.
    links: list[str] = Field(
        default_factory=lambda: [
            "a_link1", "a_link2", "a_link3", "b_link1", "b_link2", "b_link3",
        ],
        min_length=1,
    )
    normal_stiffness_n_per_m: Positive = 10000.0
    tangential_stiffness_n_per_m: Positive = 5000.0
    friction_mu: Positive = 0.5
    #: A contact activates at penetration > 0 and deactivates below ``-hysteresis_m``.
    hysteresis_m: NonNegative = 0.0005
    #: Spatial scenes: facets m of the pyramid inscribed in the friction cone,
    #: ``cⱼᵀ f_t ≤ μ_s cos(π/m) f_n`` (unused in the plane, where the cone is two rows).
    friction_pyramid_facets: int = Field(4, ge=4, le=64)
    #: The model of a sticking contact tangentially: ``"spring"`` the compliant
    #: ``tangential_stiffness_n_per_m``; ``"rigid"`` a tangential stiffness
    #: ``RIGID_TANGENTIAL_FACTOR × k_n`` (the rigid limit: the servo compliance in series
    #: then sets the tangential ``K``), as stock MuJoCo and most rigs stick.
    sticking: Literal["spring", "rigid"] = "spring"
    #: A contact counts as sliding only when its measured ``|f_t| ≥ μ f_n`` *and* its
    #: filtered tangential slip speed exceeds this [m/s]; 0: the force ratio alone.
    #: A contact that sticks above the configured ``μ`` (the rig's μ is higher) is not
    #: called sliding, so the grasp keeps its rank.
    slip_speed_min_m_s: NonNegative = 0.002
    #: Identify each contact's normal stiffness online (``wamqp.model.identification``,
    #: in the tick's graph) from the force against the geometric penetration, while the
    #: object pose is measured and the forces are measured or estimated from efforts;
    #: the identified ``k̂`` is the ``k_n`` of the maps and of the force prediction.
    identify_stiffness: bool = True
    #: The identifier's forgetting factor λ per tick (memory ≈ 1/(1 − λ) ticks).
    stiffness_forgetting: float = Field(0.998, gt=0.0, lt=1.0)
    #: The identifier's prior weight w₀ [N²]: the force variance at which the data
    #: weigh as much as the configured stiffness.
    stiffness_prior_weight_n2: Positive = 1e-3
    #: ``k̂`` stays within these factors of ``normal_stiffness_n_per_m`` (lo ≤ 1 ≤ hi).
    stiffness_bounds: FiniteList = Field(default_factory=lambda: [0.05, 50.0])
    #: One identified stiffness for every contact (the moments pooled over them: one
    #: object, one cover material), instead of one per contact.
    stiffness_pooled: bool = False
    #: Blind ticks (efforts, no pose, no forces) identify one pooled stiffness too: the
    #: efforts' estimate against the model's penetration.
    identify_blind: bool = False
    #: Identify each sticking contact's tangential stiffness online from the measured
    #: tangential force against the contact's tangential deformation (the same
    #: regression as ``identify_stiffness``, prior ``k_t`` of the ``sticking`` model,
    #: bounded between it and the rigid limit ``RIGID_TANGENTIAL_FACTOR × k_n``): the
    #: identified ``k̂_t`` is the sticking ``k_t`` of the maps. Needs the object pose
    #: measured (a blind tick keeps the last estimate). Forgetting, prior weight and
    #: pooling are the normal identifier's. Planar scenes only (spatial: not validated,
    #: the key has no effect). Off by default: on, the stock-MuJoCo matrix's sensed runs
    #: gain (forces within 1.1 f_max 88 → 92 %), but the nominal stock-MuJoCo ±1–2 cm
    #: reaches dip below f_min (0.07–0.28 N; in the window with it off) — docs/method.md.
    identify_tangential: bool = False
    #: Blind (efforts, no pose): a contact stays active while its last estimated normal
    #: force is at least this [N]; 0: geometry alone.
    effort_keep_n: NonNegative = 0.0

    @model_validator(mode="after")
    def _identifier(self) -> ContactConfig:
        b = self.stiffness_bounds
        if len(b) != 2 or not 0.0 < b[0] <= 1.0 <= b[1]:
            raise ValueError("stiffness_bounds must be [lo, hi] with 0 < lo <= 1 <= hi")
        return self


class GraspConfig(_Strict):
    """Initial grasp and the safe force window."""

    q_init_rad: FiniteList = Field(
        default_factory=lambda: [
            0.58241731, 1.72296603, -1.30899694, 2.55917534, -1.72296603, 1.30899694,
        ]
    )
    force_min_n: NonNegative = 1.0
    force_max_n: Positive = 25.0
    #: Preload the squeeze regulator steers toward (between min and max).
    force_desired_n: Positive = 6.0

    @model_validator(mode="after")
    def _window(self) -> GraspConfig:
        if not self.force_min_n < self.force_desired_n < self.force_max_n:
            raise ValueError("need force_min_n < force_desired_n < force_max_n")
        return self


class ControllerConfig(_Strict):
    """Field and QP parameters."""

    rate_hz: Positive = 500.0
    field: Literal["naive", "perturbed"] = "perturbed"
    #: QP solver tried first, the other being its fallback: DAQP (exact active set,
    #: warm-started) or ProxSuite dense (warm-started). docs/performance.md measures both.
    qp_solver: Literal["daqp", "proxqp"] = "daqp"
    #: How the one tick graph is evaluated: ``compiled`` (generated C, needs a C
    #: compiler), ``interpreted`` (CasADi's own evaluation of the same graph), or
    #: ``auto`` (compiled when a compiler works, else interpreted, with a log line).
    backend: Literal["auto", "interpreted", "compiled"] = "auto"
    #: Field gain k in ``u₀ = −k a`` [1/s].
    gain_per_s: Positive = 1.5
    #: Required Lyapunov decay rate γ in ``V̇ ≤ −γV`` [1/s].
    decay_per_s: Positive = 0.5
    #: Weight of the object-pose error relative to the joint error.
    object_weight: Positive = 100.0
    #: Weight λ_f of squeeze in the metric ``W = I + λ_f FᵀK⁻¹F`` [1/(N·m)].
    squeeze_metric_weight: NonNegative = 1.0
    #: Redundancy-ratio ramp: σ(ρ) rises from 0 at ``rho_low`` to 1 at ``rho_high``.
    rho_low: Annotated[float, Field(ge=0.0, le=1.0)] = 0.6
    rho_high: Annotated[float, Field(ge=0.0, le=1.0)] = 0.9
    #: Damping of the pseudo-inverse near singular ``M W⁻¹ Mᵀ``.
    pinv_damping: NonNegative = 1e-6
    #: Weight of the preload regulator ``½ w_f ‖f_n⁺ − f_d‖²`` [1/N²].
    force_regulation_weight: NonNegative = 0.5
    #: The QP keeps predicted forces this far inside the window, so the first-order
    #: prediction error of one tick cannot carry the true force across it [N].
    force_window_margin_n: NonNegative = 0.25
    #: ... and this much more on a tick whose forces are estimated, not measured (from
    #: the efforts or the contact model), whose error is larger than one tick's
    #: prediction [N]; 0: the same margin either way.
    force_window_margin_estimated_n: NonNegative = 0.0
    #: Rate γ_f of the discrete force barriers [1/s]: each tick may close at most
    #: γ_f·dt of the distance to a window edge. ≥ rate_hz means the plain window.
    force_barrier_rate_per_s: Positive = 50.0
    #: Tikhonov term ε in ``½ε‖q̇‖²``.
    velocity_regularization: NonNegative = 1e-6
    #: Friction safety factor: ``μ_s = (1 − ε_μ) μ``.
    friction_margin: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.2
    #: Bound on the contact deformation/slip rate of rolling contacts [m/s].
    contact_velocity_max_m_s: Positive = 0.05
    #: Object twist bound (vx, vy, ω) [m/s, m/s, rad/s].
    object_twist_max: FiniteList = Field(default_factory=lambda: [0.05, 0.05, 0.5])
    #: Exact-penalty weights of the slacks (force rows in N, Lyapunov row in rad/s).
    force_slack_weight: Positive = 1e3
    lyapunov_slack_weight: Positive = 10.0
    #: A Lyapunov slack above this [rad/s] counts as "no jamming-free progress".
    stall_slack_rad_s: Positive = 0.01
    #: ... when it lasts this long, the goal is aborted.
    stall_time_s: Positive = 1.0
    #: The stall clock restarts only after the slack has stayed at or below
    #: ``stall_slack_rad_s`` this long [s]: an isolated tick of progress inside a stall
    #: (seen on MuJoCo, 13 single ticks in 0.9 s of a blind squeeze) is not progress,
    #: and restarting on it kept that goal from ever ending.
    stall_recover_s: NonNegative = 0.05
    #: Measured progress (:mod:`wamqp.control.stall`): the goal has stalled too when the
    #: measured Lyapunov value ``V`` has not fallen this fraction below its best for
    #: ``stall_progress_window_s`` [s] — a plant that absorbs the motion the QP's model
    #: promises (the slack then stays zero). 0 turns it off.
    stall_progress_fraction: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.05
    stall_progress_window_s: Positive = 3.0
    #: A rank-deficient grasp holds; it counts as lost (goal ``grasp_lost``) only when it
    #: lasts this long [s] — a tick or two of every contact at its friction limit (seen
    #: on MuJoCo, whose sticking friction is rigid) is a transient, not a lost grasp.
    grasp_lost_time_s: NonNegative = 0.05
    #: Object goals must lie within this distance of the initial object pose [m].
    object_goal_radius_m: Positive = 0.10
    #: Forces estimated from efforts (none measured) use the efforts less the arms'
    #: inertial torque ``M(q) q̈ + c`` (``wamqp.model.effort``): right for arms with mass
    #: (a robot, MuJoCo); false for a plant whose efforts are static torques by
    #: construction (the quasi-static simulator).
    effort_inertia: bool = True
    #: Forces estimated from efforts (none measured): the sliding test reads the last
    #: tick's estimate (one tick late), not the compliance model's forces, whose zero
    #: tangential part never slides — while the QP's friction cone rows hold the
    #: estimate's tangential force (docs/method.md, Robustness).
    effort_sliding: bool = True
    #: The QP's forces include the motion already commanded but not yet made by the
    #: servo (lag, ramp, dead time): ``f + F e`` with ``e`` the leaky integral of the
    #: commanded less the measured ``q̇`` over ``pending_leak_s`` [s]; 0: off.
    pending_leak_s: NonNegative = 2.0
    #: With ``pending_leak_s`` > 0 and ``contacts.identify_tangential``: the pending
    #: motion's carry ``exp(−dt/leak)`` is scaled by the identified rigidity ``r`` ∈
    #: [0, 1] (0 at the configured spring, 1 at the rigid limit, mean over the active
    #: contacts): its memory falls from the leak (``r`` = 1) to none (``r`` = 0), so it
    #: acts where the contacts stick rigidly (blind ticks: ``r`` = 0, off).
    pending_when_rigid: bool = True
    #: The servo's command pipeline in the QP's forces (a Smith predictor): a dead time
    #: ``d`` and a first-order ramp ``servo_ramp_s`` between the command and the joint's
    #: reference. The commands still in the line and the ramp's own lag move the joints
    #: by ``e`` [rad] after this tick whatever it commands
    #: (:func:`wamqp.control.stages.servo_lag_function`); the QP's rows see ``f + F e``.
    #: ``d`` is identified online from the commanded against the measured ``q̇`` within
    #: [0, ``servo_delay_max_s``] [s] (0: off), or fixed by ``servo_delay_s`` [s] (None:
    #: identified). docs/method.md, Robustness.
    servo_delay_max_s: NonNegative = 0.0
    servo_delay_s: NonNegative | None = None
    #: Time constant of the servo's velocity ramp in the lag model [s] (0: none).
    servo_ramp_s: NonNegative = 0.02
    #: Memory of the dead-time identification (exponential forgetting) [s].
    servo_delay_window_s: Positive = 0.5
    #: The QP rows that see the command line's forces: ``"low"`` / ``"high"`` the
    #: force window's lower / upper rows, ``"cone"`` the friction cone's, ``"regulation"``
    #: the preload regulation ``½ w_f ‖f_n⁺ − f_d‖²``.
    servo_lag_rows: list[Literal["low", "high", "cone", "regulation"]] = Field(
        default_factory=lambda: ["low", "high"])
    #: The QP's command may move from the last one by at most this much per second,
    #: away from zero (stopping is always allowed) [rad/s²]; 0: unbounded.
    command_accel_max_rad_s2: NonNegative = 0.0
    #: ... except while an active contact's normal force (with the servo's command line)
    #: is at or above this [N], so that the command may reverse at once; 0: always.
    command_accel_release_n: NonNegative = 0.0
    #: The QP may change an active contact's predicted normal force by at most this
    #: much per second, either way (its force-window rows, slacked) [N/s]; 0: unbounded.
    force_rate_max_n_s: NonNegative = 0.0
    #: Within this distance of the goal (the goal error's norm, [m] and [rad] as the
    #: field weighs them) the field's gain grows as this distance over the error, so
    #: the approach keeps its speed instead of slowing exponentially; 0: off.
    gain_boost_distance_m: NonNegative = 0.0
    #: ... up to this multiple of ``gain_per_s`` (≥ 1: the boost never lowers the gain).
    gain_boost_max: Annotated[float, AfterValidator(check_finite), Field(ge=1.0)] = 5.0

    @model_validator(mode="after")
    def _check(self) -> ControllerConfig:
        if self.rho_low >= self.rho_high:
            raise ValueError("need rho_low < rho_high")
        if len(self.object_twist_max) != 3 or min(self.object_twist_max) <= 0:
            raise ValueError("object_twist_max must be 3 positive numbers")
        return self


class SimConfig(_Strict):
    """Quasi-static simulated bridge."""

    rate_hz: Positive = 500.0
    #: First-order actuator lag of the velocity servos [s]; 0 = none.
    actuator_lag_s: NonNegative = 0.0
    #: Standard deviation of joint-position measurement noise [rad].
    joint_noise_rad: NonNegative = 0.0
    #: No fresh command for this long → the bridge stops the joints [s].
    watchdog_s: Positive = 0.2
    #: Publish the object pose / contact forces (a real rig may not measure them).
    publish_object: bool = True
    publish_forces: bool = True
    #: Stiffness scale of the simulated contacts relative to the controller's model.
    stiffness_scale: Positive = 1.0
    seed: int = 0


class MujocoConfig(_Strict):
    """The MuJoCo plant's own parameters: the ``[mujoco]`` table. Units in the names."""

    #: Physics timestep [s]; a bridge tick is split into ``round(dt/timestep)`` steps.
    timestep_s: float = Field(5e-4, gt=0.0)
    #: Servo stiffness [N·m/rad] (one value or one per joint); None: the scene's
    #: ``robot.joint_stiffness_nm_per_rad``.
    servo_kp_nm_per_rad: float | list[float] | None = None
    #: Servo damping [N·m·s/rad]; None: ``2 ζ √(k_p M_jj(q_init))`` per joint.
    servo_kd_nms_per_rad: float | list[float] | None = None
    #: Damping ratio ζ of the default servo damping.
    servo_damping_ratio: float = Field(1.0, gt=0.0)
    #: Torque limits [N·m]; None: the URDF ``effort`` limits.
    torque_limits_nm: list[float] | None = None
    #: Time constant of the first-order ramp of the velocity command [s]; the scene's
    #: ``sim.actuator_lag_s`` is used instead when larger.
    command_ramp_s: float = Field(0.02, gt=0.0)
    #: Viscous damping of the object to the ground [N·s/m] and [N·m·s/rad].
    object_damping_n_s_per_m: float = Field(5.0, ge=0.0)
    object_damping_nm_s_per_rad: float = Field(0.05, ge=0.0)
    #: Constant solver impedance d of the contacts (``solimp = (d, d, …)``), in (0, 1).
    contact_impedance: float = Field(0.9, gt=0.0, lt=1.0)
    #: Damping ratio ζ of the normal contact damping on the object's mass.
    contact_damping_ratio: float = Field(1.0, ge=0.0)
    #: MuJoCo ``impratio``: friction-to-normal constraint stiffness; larger sticks harder.
    impratio: float = Field(200.0, gt=0.0)
    #: Settling time of :meth:`MujocoPlant.reset` [s].
    settle_s: float = Field(0.5, ge=0.0)

    @model_validator(mode="before")
    @classmethod
    def _moved_keys(cls, data: object) -> object:
        # an old scene's key names where its value now lives, not just "unknown key"
        if isinstance(data, dict) and "object_mass_kg" in data:
            raise ValueError("mujoco.object_mass_kg moved to object.mass_kg (one mass for "
                             "every plant)")
        return data

    @classmethod
    def from_toml(cls, path: str | Path) -> MujocoConfig:
        """Read the ``[mujoco]`` table of a TOML file (missing table: all defaults)."""
        try:
            data = tomllib.loads(Path(path).read_text())
        except (FileNotFoundError, tomllib.TOMLDecodeError) as err:
            raise ConfigError(str(err), field=str(path)) from None
        return cls.model_validate(data.get("mujoco", {}))


class ServiceConfig(_Strict):
    """Zenoh endpoints and daemon timings."""

    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    #: No fresh state for this long marks the bridge ``stale``: hold, goal ``bridge_lost``
    #: [s]. The bridge's own watchdog (``sim.watchdog_s``) stops the joints first; this
    #: only has to outlast scheduling hiccups of a loaded host (0.1 s did not, on 2 cores
    #: shared with 4 busy processes).
    state_timeout_s: Positive = 0.25
    status_rate_hz: Positive = 20.0
    goal_timeout_s: Positive = 60.0
    #: Outer wall-time guard of the daemon's planner [s]. The planner's budget is RRT
    #: iterations (the same route on a fast or a loaded host); this only stops a
    #: runaway search, and its worker process is abandoned 60 s after it. A 3-D plan
    #: on a slow host may need more than the default: raise it rather than the budget.
    plan_wall_limit_s: Positive = 60.0
    #: Extra clearance [m] the daemon's planner requires while planning, on top of its
    #: ``d_safe``; None: the planner's own (``PlannerOptions.plan_margin_m``, 1.5 mm).
    #: The planner predicts the run on its quasi-static model; a plant that tracks the
    #: waypoints otherwise needs the difference covered here (``wamqp mujoco`` on
    #: config/scenes/baxter_table_edge: 4.5 mm closer to the edge than predicted,
    #: docs/protocol.md, "Obstacles (version 2)").
    plan_margin_m: NonNegative | None = None
    #: Default goal tolerances: joint [rad], object position [m] and angle [rad].
    goal_tolerance_q_rad: Positive = 0.02
    goal_tolerance_pos_m: Positive = 0.003
    goal_tolerance_theta_rad: Positive = 0.03


class SceneConfig(_Strict):
    """The whole scene file."""

    #: 2: planar rig in the world x–y plane (SE(2), frames (n, t), twist (vx, vy, ω));
    #: 3: spatial rig (SE(3), frames (n, t1, t2), twist (v, ω)). A planar scene whose
    #: URDF moves a link out of the plane is a ConfigError naming this key.
    dimension: Literal[2, 3] = 2
    robot: RobotConfig = Field(default_factory=RobotConfig)
    object: ObjectConfig = Field(default_factory=ObjectConfig)
    contacts: ContactConfig = Field(default_factory=ContactConfig)
    grasp: GraspConfig = Field(default_factory=GraspConfig)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    sim: SimConfig = Field(default_factory=SimConfig)
    service: ServiceConfig = Field(default_factory=ServiceConfig)
    mujoco: MujocoConfig = Field(default_factory=MujocoConfig)
    #: Obstacles in the task plane: the one obstacle schema (wamqp.planner.obstacles).
    obstacles: list[ObstacleSpec] = Field(default_factory=list)
    #: Directory the relative paths are resolved against (set by the loader).
    base_dir: str = "."

    @model_validator(mode="after")
    def _across_sections(self) -> SceneConfig:
        obj = self.object
        planar = self.dimension == 2
        # ConfigError passes through pydantic untouched and names the key itself.
        if planar != (obj.shape == "disc"):
            raise ConfigError(f"a {obj.shape} needs dimension = "
                              f"{2 if obj.shape == 'disc' else 3} (planar scenes hold a disc, "
                              "spatial ones a sphere, cylinder or box)", field="object.shape")
        want = 3 if planar else 7
        if len(obj.pose_init) != want:
            raise ConfigError(f"needs {want} entries with dimension = {self.dimension}",
                              field="object.pose_init")
        if len(obj.wrench_ext) != (3 if planar else 6) and "wrench_ext" in obj.model_fields_set:
            raise ConfigError(f"needs {3 if planar else 6} entries with dimension = "
                              f"{self.dimension}", field="object.wrench_ext")
        g, c = self.grasp, self.controller
        for key, margin in (("force_window_margin_n", c.force_window_margin_n),
                            ("force_window_margin_estimated_n",
                             c.force_window_margin_n + c.force_window_margin_estimated_n)):
            if g.force_min_n + margin >= g.force_max_n - margin:
                raise ConfigError(
                    f"a margin of {margin} N at each edge leaves nothing of the force window "
                    f"[{g.force_min_n}, {g.force_max_n}] N", field=f"controller.{key}")
        return self

    @property
    def urdf_path(self) -> Path:
        """``robot.urdf`` resolved: relative to the scene file, or a ``package://`` URI.

        ``package://<pkg>/<path>`` resolves in :func:`wamqp.model.robot.package_dirs`
        (e.g. ``package://example-robot-data/robots/baxter_description/urdf/baxter.urdf``).
        """
        if self.robot.urdf.startswith("package://"):
            from wamqp.model.robot import package_dirs

            rel = self.robot.urdf[len("package://"):]
            for root in package_dirs():
                if (Path(root) / rel).is_file():
                    return Path(root) / rel
            return Path(rel)
        p = Path(self.robot.urdf)
        return p if p.is_absolute() else Path(self.base_dir) / p

    @property
    def wrench_ext(self) -> list[float]:
        """``object.wrench_ext`` in the scene's dimension (3 or 6 entries; unset: zero)."""
        w = list(self.object.wrench_ext)
        size = 3 if self.dimension == 2 else 6
        return w if len(w) == size else [0.0] * size

    @property
    def dt_s(self) -> float:
        return 1.0 / self.controller.rate_hz


def _format_validation_error(err: ValidationError) -> ConfigError:
    first = err.errors()[0]
    loc = error_path(first["loc"]) or "<root>"  # (drops an obstacle's union tag)
    msg = first["msg"]
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    return ConfigError(msg, field=loc)


def with_section_keys(cfg: SceneConfig, section: str, **values: object) -> SceneConfig:
    """``cfg`` with ``values`` set in its ``section`` table, that section and the
    scene's checks across sections re-validated; a bad value is the
    :class:`ConfigError` a file gives, naming ``section.key``."""
    part = getattr(cfg, section, None)
    if not isinstance(part, BaseModel):
        raise ConfigError("no such section", field=section)
    try:
        new = part.model_validate({**part.model_dump(), **values})
    except ValidationError as err:
        bad = _format_validation_error(err)
        raise ConfigError(bad.message, field=f"{section}.{bad.field}") from None
    out = cfg.model_copy(update={section: new})
    out._across_sections()  # the checks across sections (they raise ConfigError themselves)
    return out


def parse_config(data: dict, base_dir: str | Path = ".", *, check_grasp: bool = True,
                 source: str | Path | None = None) -> SceneConfig:
    """Validate a config mapping (already parsed TOML) and check it against its URDF.

    With ``check_grasp`` (the default) ``grasp.q_init_rad`` must also grasp the object
    (:func:`wamqp.model.grasp_search.check_initial_grasp`: a converged equilibrium, ≥ 2
    touching contacts, a well-conditioned ``H``, forces in the window). Only code that
    inspects a scene's kinematics without holding anything may pass False.
    """
    try:
        cfg = SceneConfig.model_validate({**data, "base_dir": str(base_dir)})
    except ValidationError as err:
        raise _format_validation_error(err) from None
    check_against_urdf(cfg)
    if check_grasp:
        # Imported here: the model layer imports this module.
        from wamqp.model.grasp_search import check_initial_grasp

        check_initial_grasp(cfg, None if source is None else str(source))
    return cfg


def _merged(base: dict, over: dict) -> dict:
    """``over`` on top of ``base``: tables merge key by key, anything else (numbers,
    arrays, arrays of tables such as ``[[obstacles]]``) is replaced whole."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merged(out[key], value)
        else:
            out[key] = value
    return out


def read_toml(path: str | Path, *, missing_field: str | None = None) -> dict[str, Any]:
    """The TOML mapping of one file as written (no ``extends`` resolved); a missing file
    (named by ``missing_field``) or invalid TOML is a :class:`ConfigError`."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"no such file: {path}", field=missing_field) from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"not valid TOML: {err}", field=str(path)) from None


def read_scene_toml(path: str | Path, *, _chain: tuple[Path, ...] = ()) -> dict:
    """The TOML mapping of a scene file, with its ``extends`` resolved.

    ``extends = "other.toml"`` (relative to the file) makes the file a delta over that
    scene: its tables merge key by key over the other's (:func:`_merged`), which may
    extend another in turn. A relative ``robot.urdf`` of the extended scene is made
    absolute, so it still names the file next to that scene.
    """
    path = Path(path)
    data = read_toml(path, missing_field="extends" if _chain else None)
    if "extends" not in data:
        return data
    base_name = data.pop("extends")
    if not isinstance(base_name, str) or not base_name:
        raise ConfigError("must be the path of a scene file (relative to this one)",
                          field="extends")
    base_path = (path.parent / base_name).resolve()
    chain = (*_chain, path.resolve())
    if base_path in chain:
        raise ConfigError(f"{base_path} extends itself through "
                          f"{' -> '.join(p.name for p in chain)}", field="extends")
    base = read_scene_toml(base_path, _chain=chain)
    urdf = base.get("robot", {}).get("urdf") if isinstance(base.get("robot"), dict) else None
    if isinstance(urdf, str) and not urdf.startswith("package://") and not Path(urdf).is_absolute():
        base["robot"] = {**base["robot"], "urdf": str(base_path.parent / urdf)}
    return _merged(base, data)


def load_config(path: str | Path, *, check_grasp: bool = True) -> SceneConfig:
    """Load and validate a TOML scene file; relative paths resolve next to it, and an
    ``extends`` key makes it a delta over another scene (:func:`read_scene_toml`).

    ``check_grasp``: see :func:`parse_config` (``wamqp grasp`` loads a scene whose
    ``q_init_rad`` is still to be found with False).
    """
    path = Path(path)
    data = read_scene_toml(path)
    return parse_config(data, base_dir=path.parent, check_grasp=check_grasp, source=path)


def data_dir() -> Path:
    """The shipped data: default scene + URDF, planner scenes, Zenoh configs.

    The files live once, in the source tree's ``config/``. An installed wheel carries
    them as the data package ``wamqp/data/`` (pyproject.toml maps ``config/`` there);
    a source checkout or an editable install reads ``config/`` itself.
    """
    here = Path(__file__).resolve().parent
    for candidate in (here / "data", here.parent / "config"):
        if (candidate / "default.toml").is_file():
            return candidate
    raise ConfigError(f"no wamqp/data or config/ with default.toml next to {here}",
                      field="default_config_path")


def default_config_path() -> Path:
    """The default scene, ``default.toml`` in :func:`data_dir` (source: ``config/``)."""
    return data_dir() / "default.toml"


def check_against_urdf(cfg: SceneConfig) -> None:
    """Cross-check the config with the URDF: links exist, sizes match, limits agree."""
    # Imported here so that validating a plain mapping does not need Pinocchio.
    import numpy as np
    import pinocchio as pin

    urdf = cfg.urdf_path
    if not urdf.is_file():
        raise ConfigError(f"URDF not found at {urdf}", field="robot.urdf")
    model = pin.buildModelFromUrdf(str(urdf))
    if cfg.robot.locked_joints:
        from wamqp.model.robot import reduce_model

        model, _ = reduce_model(model, pin.GeometryModel(), dict(cfg.robot.locked_joints))
    frame_names = {f.name for f in model.frames}
    for i, link in enumerate(cfg.contacts.links):
        if link not in frame_names:
            raise ConfigError(f"link {link!r} is not in the URDF", field=f"contacts.links.{i}")
    if len(set(cfg.contacts.links)) != len(cfg.contacts.links):
        raise ConfigError("duplicate link names", field="contacts.links")
    if len(cfg.grasp.q_init_rad) != model.nq:
        raise ConfigError(
            f"has {len(cfg.grasp.q_init_rad)} entries, the URDF has {model.nq} joints",
            field="grasp.q_init_rad",
        )
    vmax_urdf = float(np.min(model.velocityLimit))
    if cfg.robot.velocity_max_rad_s > vmax_urdf + 1e-12:
        raise ConfigError(
            f"{cfg.robot.velocity_max_rad_s} exceeds the URDF velocity limit {vmax_urdf}",
            field="robot.velocity_max_rad_s",
        )
    q = np.asarray(cfg.grasp.q_init_rad)
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    bad = np.nonzero((q < lo) | (q > hi))[0]
    if bad.size:
        raise ConfigError(
            f"entry {int(bad[0])} = {q[bad[0]]:.4f} rad is outside the URDF limits "
            f"[{lo[bad[0]]:.4f}, {hi[bad[0]]:.4f}]",
            field="grasp.q_init_rad",
        )
