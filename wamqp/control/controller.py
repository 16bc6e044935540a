"""The controller: one :meth:`Controller.step` per tick, state in → command out.

The tick's math is one CasADi graph (:mod:`wamqp.control.stages`): object pose →
contacts (hysteresis) → forces (measured ▸ from efforts less the arms' inertial torque ▸
compliance model) → maps ``G J K M F`` → Lyapunov function and the field → the
fixed-shape QP → its solve
(CasADi's ``daqp`` conic, in-graph) → post-solve (clip, χ, predicted forces). It is
evaluated as generated C (:mod:`wamqp.control.native`; one native call per tick on
preallocated buffers) or, where no C compiler exists, by CasADi itself — the same
graph either way. Python only fills the input buffers, reads the output buffers and
keeps the clocks that turn a condition into a status (rank loss lasting
``grasp_lost_time_s``, a stall lasting ``stall_time_s``).

Anything the controller cannot trust (non-finite or wrong-size input, rank-deficient
grasp, failed solve) yields a *hold* (zero velocity) with a reason — never an
exception, never a NaN. A failed in-graph solve falls back to the ProxSuite binding,
then DAQP's binding, on the same QP data.

The object pose comes from the bridge when it measures it, else it is integrated
from ``v_o = M q̇`` (with the measured joint motion) starting at the static
equilibrium of the configured initial grasp — planar, with the centre moved to where
the grasp's touching links sit at the measured joints of the state the controller is
reset with (:meth:`Controller.reset`).

``controller.backend``: ``compiled`` — generated C, a build failure is a
:class:`ConfigError`; ``auto`` — generated C when a compiler works, else CasADi's own
evaluation with a log line saying why; ``interpreted`` — CasADi's own evaluation of the
same graph, no C compiler needed.
"""

from __future__ import annotations

import copy
import ctypes
import hashlib
import logging
import math
import numbers
import time
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from types import ModuleType, SimpleNamespace

import casadi as ca
import numpy as np

from wamqp.config import SceneConfig
from wamqp.control.native_entry import LOAD_SLOW, LoadRun, load_entry
from wamqp.control.native_entry import bind as bind_entry
from wamqp.control.qp import INF, QP_SOLVERS, GraspQP, QPParams
from wamqp.control.stages import (
    QP_FEASIBILITY_TOL,
    QP_TRANSPOSED,
    TickFunctions,
    build_stages,
    build_tick,
    parameter_values,
    servo_line_of,
)
from wamqp.control.stall import StallClock
from wamqp.control.types import (
    Command,
    Diagnostics,
    Goal,
    Mode,
    ReportLayout,
    RobotState,
    TickStatus,
)
from wamqp.exceptions import (
    CompileError,
    ConfigError,
    InvalidGoalError,
    InvalidJointsError,
    SolverError,
)
from wamqp.field.fields import FIELDS
from wamqp.field.lyapunov import GoalWeights
from wamqp.model.equilibrium import (
    Equilibrium,
    StaticSolver,
    contact_law,
    initial_equilibrium,
)
from wamqp.model.identification import disc_centre_from_links
from wamqp.model.primitives import primitive_from_config
from wamqp.model.robot import RobotModel, load_robot
from wamqp.model.spatial_maps import pose_weight

log = logging.getLogger("wamqp.controller")

_clock = time.perf_counter
# the members the tick hands out, as module constants: an enum member read off its
# class costs ≈ 80 ns (EnumType attribute lookup), a global ≈ 10
_MOVE, _HOLD = Mode.MOVE, Mode.HOLD
_OK, _STALLED = TickStatus.OK, TickStatus.STALLED


def _stamp_problem(stamp: object) -> str:
    """What is wrong with a state's ``stamp_s`` ("" when it is a finite real number)."""
    if isinstance(stamp, bool) or not isinstance(stamp, numbers.Real):
        return f"stamp_s: not a number ({type(stamp).__name__})"
    return "" if math.isfinite(stamp) else "stamp_s: non-finite"


def _spatial_initial_pose(cfg: SceneConfig, robot: RobotModel) -> np.ndarray:
    """The object's pose ``(x, y, z, qx, qy, qz, qw)`` in the initial grasp's 3-D statics."""
    import pinocchio as pin

    from wamqp.model.spatial_grasp import nominal_pose, object_geometry
    from wamqp.model.spatial_statics import (
        SpatialStaticSolver,
        spatial_contact_law,
    )
    from wamqp.model.spatial_statics import initial_equilibrium as spatial_initial

    solver = SpatialStaticSolver(robot, object_geometry(cfg, robot), spatial_contact_law(cfg))
    eq = spatial_initial(solver, np.asarray(cfg.grasp.q_init_rad), *nominal_pose(cfg))
    return np.concatenate([eq.position_m, pin.Quaternion(eq.rotation).coeffs()])

#: Values of ``controller.backend`` (see the module docstring).
BACKENDS = ("auto", "interpreted", "compiled")
#: A centre fitted to the links farther than this from the grasp's equilibrium [m] is
#: not this grasp (the arms elsewhere): the equilibrium's pose is kept.
CENTRE_FIT_MAX_M = 0.01


@dataclass
class _Built:
    """The tick functions of one scene and, when it could be built, its native library."""

    functions: TickFunctions
    library: ctypes.PyDLL | None
    library_path: Path | None
    error: str
    #: ``(cache_dir, compiler)`` the library was built with (the entry's build too).
    compile_options: tuple[Path | None, str | None] = (None, None)


#: Built tick graphs of this process, keyed by robot, field and compiler: a controller
#: for a robot and field seen before costs no graph build and no compile, whatever the
#: scene's numbers (they are the graph's ``params`` input).
_BUILT: dict[str, _Built] = {}


def _robot_key(robot: RobotModel, field: str, native: bool, cache_dir: Path | None,
               compiler: str | None, spatial: tuple | None = None) -> str:
    model = robot.model
    parts = [field, str(native), str(cache_dir), str(compiler), repr(spatial),
             repr(robot.link_names), repr(robot.radius_m.tolist())]
    parts += [str(model.jointPlacements[j]) + model.joints[j].shortname()
              for j in range(model.njoints)]
    parts += [repr((c.joint_id, c.p0_local_m.tolist(), c.p1_local_m.tolist()))
              for c in robot.capsules]
    # the inertial torque of the efforts' tick has the model's dynamics as constants
    parts += [repr((Y.mass, Y.lever.tolist(), Y.inertia.tolist())) for Y in model.inertias]
    parts += [repr((model.gravity.linear.tolist(), model.armature.tolist()))]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def _build(robot: RobotModel, field: str, native: bool, cache_dir: Path | None,
           compiler: str | None, spatial: tuple | None = None, servo_line: int = 0
           ) -> _Built:
    """``spatial``: ``(primitive, facets)`` of a spatial scene (the graph depends on them);
    ``servo_line``: the servo-lag model's command line (``stages.servo_line_of``; 0: none)."""
    key = _robot_key(robot, field, native, cache_dir, compiler, spatial) + f":{servo_line}"
    built = _BUILT.get(key)
    if built is not None:
        return built
    functions = build_tick(build_stages(robot, field, *(spatial or ())),
                           servo_line=servo_line)
    library, path, error = None, None, ""
    if native:
        from wamqp.control.native import build_library

        try:
            path = build_library([functions.tick, functions.tick_given], cache_dir, compiler)
            library = ctypes.PyDLL(str(path))
        except (CompileError, OSError) as err:
            library, path, error = None, None, str(err)
    built = _Built(functions, library, path, error, (cache_dir, compiler))
    _BUILT[key] = built
    return built


class _CasadiEvaluator:
    """The tick functions evaluated by CasADi (no compiler): same graph, same buffers."""

    def __init__(self, f: TickFunctions, state: np.ndarray, goal: np.ndarray,
                 memory: np.ndarray, params: np.ndarray, x: np.ndarray, report: np.ndarray,
                 memory_next: np.ndarray, qp: np.ndarray) -> None:
        self._f = f
        self._in = (state, goal, memory, params)
        self._x = x
        self._out = (report, memory_next, qp)

    def _store(self, result: list[ca.DM]) -> None:
        for buf, value in zip(self._out, result, strict=True):
            buf[:] = np.asarray(value).ravel()

    def run(self) -> int:
        """Tick with the in-graph solve; 0 on success."""
        try:
            self._store(self._f.tick(*self._in))
        except RuntimeError:
            return 1
        return 0

    def run_given(self) -> int:
        """Tick with the QP solution taken from the ``x`` buffer; 0 on success."""
        try:
            self._store(self._f.tick_given(*self._in, self._x))
        except RuntimeError:
            return 1
        return 0

    @staticmethod
    def load_run(state: RobotState, dt_s: float) -> int:
        """Never loads: the controller loads the state in Python, then calls :meth:`run`."""
        return LOAD_SLOW


class _NativeEvaluator:
    """The generated C of the tick functions, bound to the controller's buffers."""

    def __init__(self, lib: ctypes.PyDLL, f: TickFunctions, state: np.ndarray,
                 goal: np.ndarray, memory: np.ndarray, params: np.ndarray, x: np.ndarray,
                 report: np.ndarray, memory_next: np.ndarray, qp: np.ndarray, *,
                 entry: ModuleType | None = None, dt: np.ndarray | None = None,
                 fields: tuple[tuple[str, np.ndarray, np.ndarray | None], ...] = ()) -> None:
        """``entry``, ``dt``, ``fields``: the state-in entry and where the state goes
        (:func:`wamqp.control.native_entry.bind`); without them :attr:`load_run`
        never loads."""
        from wamqp.control.native import CFunction

        outs = [report, memory_next, qp]
        # the bound functions keep the buffers' ctypes arrays alive; a tick calls their
        # ``call`` (no Python frame of its own)
        self._tick = CFunction(lib, f.tick, [state, goal, memory, params], outs)
        self._tick_given = CFunction(lib, f.tick_given, [state, goal, memory, params, x],
                                     outs)
        self.run, self.run_given = self._tick.call, self._tick_given.call
        #: ``load_run(state, dt_s)``: the state loaded and :attr:`run` called in one
        #: native call (:mod:`wamqp.control.native_entry`), the memory committed when
        #: the report is accepted (:meth:`Controller.step`'s test), or
        #: :data:`LOAD_SLOW` (the tick not run) when the state is not the plain case or
        #: there is no entry.
        self.load_run: LoadRun = _CasadiEvaluator.load_run
        #: True when :attr:`load_run` is the native entry.
        self.entered = entry is not None and dt is not None
        if self.entered:
            rep = f.report.slices
            total, violation = rep["report_sum"].start, rep["qp_violation"].start
            self.load_run = bind_entry(
                entry, self._tick, dt=dt, fields=fields,
                total=report[total : total + 1], violation=report[violation : violation + 1],
                tol=QP_FEASIBILITY_TOL, memory=memory, memory_next=memory_next)


#: Report entries read as Python floats every tick.
_SCALARS = ("full_rank", "cond", "at_goal", "distance", "V", "rho", "chi", "lyapunov_rate",
            "lyapunov_slack", "qp_violation", "x_sum", "memory_sum", "state_sum",
            "force_slack_max", "report_sum")


class Controller:
    """Field + QP controller for one robot/object scene (see module docstring)."""

    def __init__(self, cfg: SceneConfig, robot: RobotModel | None = None,
                 field: str | None = None, qp_solver: str | None = None,
                 backend: str | None = None, cache_dir: Path | None = None,
                 compiler: str | None = None) -> None:
        self.cfg = cfg
        self.field = field or cfg.controller.field
        if self.field not in FIELDS:
            raise ConfigError(f"must be one of {FIELDS}, got {self.field!r}",
                              field="controller.field")
        qp_solver = qp_solver or cfg.controller.qp_solver
        if qp_solver not in QP_SOLVERS:
            raise ConfigError(f"must be one of {QP_SOLVERS}, got {qp_solver!r}",
                              field="controller.qp_solver")
        self.backend = backend or cfg.controller.backend
        if self.backend not in BACKENDS:
            raise ConfigError(f"must be one of {BACKENDS}, got {self.backend!r}",
                              field="controller.backend")
        #: 3: a spatial scene (poses with a quaternion, frames of three axes, twist 6).
        self.dimension = cfg.dimension
        spatial = self.dimension == 3
        self.robot = robot if robot is not None else load_robot(cfg, spatial=spatial)
        self.n_joints = self.robot.n_joints
        self.link_names = list(self.robot.link_names)
        self.k = self.robot.n_capsules
        c, g = cfg.controller, cfg.grasp
        self.dt_s = 1.0 / c.rate_hz
        self.params = QPParams(
            dt_s=self.dt_s,
            force_min_n=g.force_min_n + c.force_window_margin_n,
            force_max_n=g.force_max_n - c.force_window_margin_n,
            force_desired_n=g.force_desired_n,
            friction_mu_safe=(1.0 - c.friction_margin) * cfg.contacts.friction_mu,
            contact_velocity_max_m_s=c.contact_velocity_max_m_s,
            object_twist_max=tuple(c.object_twist_max),
            decay_per_s=c.decay_per_s,
            force_barrier_gain=min(1.0, c.force_barrier_rate_per_s / c.rate_hz),
            force_regulation_weight=c.force_regulation_weight,
            velocity_regularization=c.velocity_regularization,
            force_slack_weight=c.force_slack_weight,
            lyapunov_slack_weight=c.lyapunov_slack_weight,
        )
        vmax = np.minimum(cfg.robot.velocity_max_rad_s, self.robot.velocity_max_rad_s)
        self.velocity_max_rad_s = vmax
        margin = cfg.robot.position_margin_rad
        self.q_min_rad = self.robot.q_min_rad + margin
        self.q_max_rad = self.robot.q_max_rad - margin
        self.wrench_ext = np.asarray(cfg.object.wrench_ext, dtype=float)
        spec = ((primitive_from_config(cfg.object), cfg.contacts.friction_pyramid_facets)
                if spatial else None)
        built = _build(self.robot, self.field, self.backend != "interpreted", cache_dir,
                       compiler, spec, servo_line_of(cfg.controller, self.dt_s))
        self._built = built
        #: The tick graph and its named stages (:mod:`wamqp.control.stages`).
        self.functions = built.functions
        self.stages = built.functions.stages
        #: True when the tick runs as generated C; else CasADi evaluates the graph.
        self.compiled = built.library is not None
        #: Why the generated C is not used ("" when it is, or when not asked for).
        self.compile_error = built.error
        self.library_path = built.library_path
        if self.backend == "compiled" and not self.compiled:
            raise ConfigError(f"compiled tick unavailable: {built.error}",
                              field="controller.backend")
        if self.backend == "auto" and not self.compiled:
            log.warning("compiled tick unavailable (%s); CasADi evaluates the tick graph",
                        built.error)
        f = self.functions
        z = np.zeros
        self._state, self._goal, self._memory = z(f.state.size), z(f.goal.size), z(f.memory.size)
        self._memory_next, self._report = z(f.memory.size), z(f.report.size)
        self._memory_in = z(f.memory.size)  # a tick's memory, kept for its post-solve pass
        self._x, self._qp_buf = z(self.n_joints + self.k + 1), z(f.qp.size)
        #: The scene's numbers, the graph's ``params`` input (stages.parameter_values).
        self._params = parameter_values(cfg, self.params, vmax, self.q_min_rad,
                                        self.q_max_rad)
        self.qp = GraspQP(self.n_joints, self.k, self.params, primary_solver=qp_solver,
                          n_rows=self.stages.ni)
        self._bind()
        self.goal: Goal | None = None
        self._weights: GoalWeights | None = None
        #: ``None``: the in-graph DAQP (``qp_solver = daqp``) or the ProxSuite binding
        #: (``proxqp``), each falling back to the bindings; a qpsolvers name sends every
        #: tick's QP to that backend instead (cross-checks).
        self.qp_backend: str | None = None
        # the report copy of the last tick that reached the field (None: a hold), and
        # its four clock reads (property last_field_u, last_stage_times)
        self._field_report: np.ndarray | None = None
        self._stage_clock: tuple[float, ...] = ()
        self.reset()

    def _bind(self) -> None:
        """QP arrays as views of the tick's output; an evaluator on this copy's buffers."""
        f, qp = self.functions, self.qp
        for name in ("H", "g", "C", "lo", "up", "lb", "ub"):
            view = f.qp.view(self._qp_buf, name)
            setattr(qp, name, view.T if name in QP_TRANSPOSED else view)
        self._loaded_goal: tuple[object, object] = (object(), object())
        rep = f.report.slices
        first = rep[_SCALARS[0]].start
        if [rep[name].start for name in _SCALARS] != list(range(first, first + len(_SCALARS))) \
                or first + len(_SCALARS) != f.report.size:
            raise CompileError("the report's scalars must be its contiguous tail")
        #: The report's scalars (a view: read with one tolist per tick).
        self._report_tail = self._report[first:]
        #: Slices of the report's arrays (views of the copy a tick hands out).
        self._report_slices = SimpleNamespace(**{
            name: rep[name] for name in ("dq", "u", "forces", "predicted", "active",
                                         "sliding", "pose", "force_slack")})
        pose_size, d = (7, 3) if self.dimension == 3 else (3, 2)
        #: Where the diagnostics' arrays lie in a report (read when first asked for).
        self._diag_layout = ReportLayout(active=rep["active"], forces=rep["forces"],
                                         predicted=rep["predicted"], pose=rep["pose"],
                                         force_shape=(self.k, d))
        lay = f.state
        self._i_dt = lay.slices["dt"].start
        # (attribute, view of the state buffer in the attribute's shape, flag index)
        self._state_fields = tuple(
            (attr, self._state[lay.slices[name]].reshape(shape), shape,
             None if flag is None else lay.slices[flag].start)
            for attr, name, shape, flag in (
                ("q_rad", "q", (self.n_joints,), None),
                ("object_pose", "pose", (pose_size,), "has_pose"),
                ("contact_forces_n", "forces", (self.k, d), "has_forces"),
                ("effort_nm", "effort", (self.n_joints,), "has_effort"),
                ("dq_rad_s", "dq", (self.n_joints,), "has_dq")))
        bufs = (self._state, self._goal, self._memory, self._params, self._x, self._report,
                self._memory_next, self._qp_buf)
        lib = self._built.library
        if lib is None:
            self._evaluator: _NativeEvaluator | _CasadiEvaluator = _CasadiEvaluator(f, *bufs)
        else:
            st = self._state
            self._evaluator = _NativeEvaluator(
                lib, f, *bufs, entry=load_entry(*self._built.compile_options),
                dt=st[self._i_dt : self._i_dt + 1],
                fields=tuple((attr, view, None if flag is None else st[flag : flag + 1])
                             for attr, view, _, flag in self._state_fields))

    def __deepcopy__(self, memo: dict[int, object]) -> Controller:
        """A copy with its own buffers and cold solvers (the planner copies controllers).

        The native evaluator holds raw buffer addresses and the CasADi functions are
        immutable, so both are rebound/shared rather than copied.
        """
        new = self.__class__.__new__(self.__class__)
        memo[id(self)] = new
        # (the grasp's equilibrium and pose are only read: reset copies the pose out)
        shared = {"_built", "functions", "stages", "_evaluator", "robot", "cfg",
                  "_grasp_equilibrium", "_spatial_grasp_pose"}
        for key, value in self.__dict__.items():
            setattr(new, key, value if key in shared else copy.deepcopy(value, memo))
        new._bind()
        return new

    @property
    def state_entry(self) -> bool:
        """True when a tick is entered through the native state-in entry
        (:mod:`wamqp.control.native_entry`); False: the state is loaded in Python."""
        return bool(getattr(self._evaluator, "entered", False))

    @property
    def qp_solver(self) -> str:
        """The QP solver tried first (``controller.qp_solver``; the others are fallbacks)."""
        return self.qp.primary_solver

    # -- life cycle -------------------------------------------------------------
    def reset(self, state: RobotState | None = None) -> None:
        """Forget estimates; the object pose restarts from ``state``'s, or, planar, with
        none measured, from the links at ``state``'s joints (:meth:`_centre_from_links`),
        else from the initial grasp's equilibrium (:attr:`initial_pose_source` says which:
        ``"measured"``, ``"links"``, ``"grasp"``)."""
        c = self.cfg.controller
        self._stall = StallClock(slack_threshold_rad_s=c.stall_slack_rad_s,
                                 stall_time_s=c.stall_time_s, recover_s=c.stall_recover_s,
                                 progress_fraction=c.stall_progress_fraction,
                                 progress_window_s=c.stall_progress_window_s)
        self._rank_lost_s = 0.0
        self._last_stamp: float | None = None
        touching: np.ndarray | None = None
        self.initial_pose_source = "grasp"
        if state is not None and state.object_pose is not None:
            pose = np.array(state.object_pose, dtype=float)
            self.initial_pose_source = "measured"
        elif self.dimension == 3:
            pose = self._spatial_grasp_pose.copy()
        else:
            eq = self._grasp_equilibrium
            pose = eq.object_pose.copy()
            if state is not None:
                touching = self._centre_from_links(state, eq, pose)
        self._memory.fill(0.0)  # no active contact, no M to integrate the pose with
        self.functions.memory.view(self._memory, "pose")[:] = pose
        if touching is not None:  # the grasp's contacts, so the hysteresis holds them
            self.functions.memory.view(self._memory, "active")[:] = touching
        if self.dimension == 3:  # every tangent basis starts from world z
            self.functions.memory.view(self._memory, "axis")[:, 2] = 1.0

    @cached_property
    def _grasp_equilibrium(self) -> Equilibrium:
        """The configured initial grasp's static equilibrium (planar): the config is this
        controller's for good, so it is solved once, not at every :meth:`reset`."""
        return initial_equilibrium(StaticSolver(self.robot, contact_law(self.cfg)),
                                   np.asarray(self.cfg.grasp.q_init_rad),
                                   np.asarray(self.cfg.object.pose_init))

    @cached_property
    def _spatial_grasp_pose(self) -> np.ndarray:
        """The object's pose in the initial grasp's 3-D statics, solved once."""
        return _spatial_initial_pose(self.cfg, self.robot)

    def _centre_from_links(self, state: RobotState, eq: Equilibrium, pose: np.ndarray
                           ) -> np.ndarray | None:
        """No pose measured: the disc centre where the initial grasp's touching links sit
        at the model's penetrations at the *measured* joints
        (:func:`~wamqp.model.identification.disc_centre_from_links`), written into
        ``pose``; returns those links (None, ``pose`` unchanged: the joints are not
        usable, the fit is not observable, or it lands more than
        :data:`CENTRE_FIT_MAX_M` from the equilibrium's centre — not this grasp).

        Why: a plant stiffer than configured settles with less penetration and other
        joint angles than the model's equilibrium; the equilibrium's centre then leaves
        a loaded link 0.1–0.5 mm off the disc, and the efforts' estimate hands its
        torque to the others (12 of the matrix's 30 plants started so)."""
        try:
            q = np.asarray(state.q_rad, dtype=float)
        except (TypeError, ValueError):
            return None
        if q.shape != (self.n_joints,) or not np.all(np.isfinite(q)):
            return None  # the tick names the bad field; the equilibrium pose stays
        touching = eq.forces_n[:, 0] > 0.0
        fit = disc_centre_from_links(
            self.robot, q, pose[:2], float(self.cfg.object.radius_m), touching=touching,
            expected_penetration_m=np.maximum(eq.geometry.penetration_m, 0.0))
        if not fit.observable or not np.all(np.isfinite(fit.centre_m)) \
                or float(np.linalg.norm(fit.centre_m - pose[:2])) > CENTRE_FIT_MAX_M:
            return None
        pose[:2] = fit.centre_m
        self.initial_pose_source = "links"
        return touching.astype(float)

    def set_goal(self, goal: Goal) -> None:
        """Validate and adopt a goal; raises :class:`InvalidGoalError` naming the field."""
        self.validate_goal(goal)
        self.goal = goal
        if self.dimension == 3:
            n, w = self.n_joints, self.cfg.controller.object_weight
            ell = primitive_from_config(self.cfg.object).characteristic_length_m
            self._weights = GoalWeights(
                np.eye(n) if goal.q_rad is not None else np.zeros((n, n)),
                w * pose_weight(ell) if goal.object_pose is not None else np.zeros((6, 6)))
        else:
            self._weights = GoalWeights.for_goal(
                self.n_joints, goal.q_rad is not None, goal.object_pose is not None,
                self.cfg.controller.object_weight, self.cfg.object.radius_m)
        self._stall.reset()

    def validate_goal(self, goal: Goal) -> None:
        """Raise :class:`InvalidGoalError` naming the field; changes nothing."""
        n = self.n_joints
        if goal.q_rad is None and goal.object_pose is None:
            raise InvalidGoalError("a goal needs q and/or object", field="goal")
        if goal.q_rad is not None:
            q = np.asarray(goal.q_rad, dtype=float)
            if q.shape != (n,):
                raise InvalidJointsError(f"expected {n} joint positions, got {q.size}",
                                         field="q")
            if not np.all(np.isfinite(q)):
                raise InvalidJointsError("must be finite", field="q")
            bad = np.nonzero((q < self.q_min_rad) | (q > self.q_max_rad))[0]
            if bad.size:
                j = int(bad[0])
                raise InvalidJointsError(
                    f"joint {self.robot.joint_names[j]} = {q[j]:.3f} rad is outside "
                    f"[{self.q_min_rad[j]:.3f}, {self.q_max_rad[j]:.3f}]", field=f"q.{j}")
        if goal.object_pose is not None:
            x = np.asarray(goal.object_pose, dtype=float)
            size, what = ((7, "[x, y, z, qx, qy, qz, qw]") if self.dimension == 3
                          else (3, "[x, y, theta]"))
            if x.shape != (size,):
                raise InvalidGoalError(f"expected {what}, got {x.size} values",
                                       field="object")
            if not np.all(np.isfinite(x)):
                raise InvalidGoalError("must be finite", field="object")
            if size == 7 and abs(float(np.linalg.norm(x[3:])) - 1.0) > 1e-6:
                raise InvalidGoalError("the quaternion must have norm 1", field="object")
            dims = size - 4 if size == 7 else 2  # the position's entries
            home = np.asarray(self.cfg.object.pose_init[:dims])
            dist = float(np.linalg.norm(x[:dims] - home))
            if dist > self.cfg.controller.object_goal_radius_m:
                raise InvalidGoalError(
                    f"{dist:.3f} m from the grasp centre, outside the object workspace "
                    f"(radius {self.cfg.controller.object_goal_radius_m} m)", field="object")
        for name in ("tolerance_q_rad", "tolerance_pos_m", "tolerance_theta_rad"):
            v = getattr(goal, name)
            if not (np.isfinite(v) and v > 0):
                raise InvalidGoalError("must be a positive number", field=name)

    def clear_goal(self) -> None:
        self.goal = None
        self._weights = None
        self._stall.reset()

    # -- the tick ----------------------------------------------------------------
    def step(self, state: RobotState) -> Command:
        """One control tick. Never raises on bad numbers; never returns NaN.

        The Python around the native call is kept to a few fixed costs (it is a third
        of a tick, docs/performance.md): one ``tolist`` of the report's scalar tail (the
        graph sums the whole report into its last entry, so one scalar tells whether
        all of it is finite), one copy of the report whose views the command and
        diagnostics carry, and the diagnostics built once, at the return, from what the
        tick reached (their arrays are views of that copy, taken when first read).
        """
        pc = _clock
        t0 = pc()
        # the time since the last state [s] (the efforts' tick differences q̇ over it):
        # the nominal tick when unknown, at most 0.1 s
        last, stamp = self._last_stamp, state.stamp_s
        try:
            dt_meas = min(stamp - last, 0.1) if last is not None and stamp > last else self.dt_s
        except TypeError:  # a stamp that is no number: the loading below names it
            dt_meas = self.dt_s
        if self._loaded_goal[0] is not self.goal or self._loaded_goal[1] is not self._weights:
            self._load_goal()
        ev = self._evaluator
        in_graph = self.qp_backend is None and self.qp.primary_solver == "daqp"
        t1 = pc()
        code = ev.load_run(state, dt_meas) if in_graph else LOAD_SLOW
        entered = code != LOAD_SLOW
        if not entered:  # not loaded (not the plain case, or not in-graph)
            problem = self._load_state(state)
            if problem:
                return self._hold(TickStatus.BAD_INPUT, problem, state, t0)
            self._state[self._i_dt] = dt_meas
            t1 = pc()
            code = ev.run() if in_graph else 1
        solved = in_graph and code == 0
        rep, tail = self._report, self._report_tail
        (full_rank, cond, at_goal, distance, lyapunov, rho, chi, lyapunov_rate,
         lyapunov_slack, violation, x_sum, _, state_sum, slack_max, total) = tail.tolist()
        solve_note = ""
        if solved and not (math.isfinite(x_sum) and violation <= QP_FEASIBILITY_TOL):
            solved = False
            solve_note = (f"daqp (generated): violation {violation:.2e}, "
                          f"sum(x) {x_sum:.3g}; ")
        elif not solved and in_graph:
            solve_note = "daqp (generated): failed; "
        if not solved:
            self._x.fill(0.0)  # the model and QP data, whatever x; the solve comes later
            if ev.run_given() != 0:
                problem = self._check_state(state)
                return self._hold(TickStatus.BAD_INPUT if problem else TickStatus.SOLVER_FAILURE,
                                  problem or "tick evaluation failed", state, t0)
            (full_rank, cond, at_goal, distance, lyapunov, rho, chi, lyapunov_rate,
             lyapunov_slack, violation, x_sum, _, state_sum, slack_max, total) = tail.tolist()
        # the state's finiteness, tested by the tick (a finite overflow: checked, fine)
        if not math.isfinite(state_sum):
            problem = self._check_state(state)
            if problem:
                return self._hold(TickStatus.BAD_INPUT, problem, state, t0)
        t2 = pc()
        if not math.isfinite(total):  # the sum of the report, x and the memory included
            return self._hold(TickStatus.SOLVER_FAILURE,
                              "numerical failure: non-finite model output", state, t0)
        if not solved:  # the post-solve pass below reads this tick's memory again
            self._memory_in[:] = self._memory
        # remember what the next tick needs (active set, pose, q, M, q̇) and report it;
        # a solved tick that came through the entry has: its test (report sum finite,
        # violation within tolerance) is the one that made this tick solved and reach here
        if not (solved and entered):
            self._memory[:] = self._memory_next
        self._last_stamp = state.stamp_s
        r = self._report_slices
        out = rep.copy()  # the command and diagnostics hold views of this copy
        if full_rank > 0.5:
            self._rank_lost_s = 0.0
        else:
            self._rank_lost_s += dt_meas
            lost = self._rank_lost_s >= self.cfg.controller.grasp_lost_time_s
            n_active = int((out[r.active] > 0.5).sum())
            n_sliding = int((out[r.sliding] > 0.5).sum())
            cond_text = f"{cond:.2e}" if cond < INF else "∞"
            return self._hold_seen(
                TickStatus.GRASP_RANK if lost else TickStatus.GRASP_UNSETTLED,
                f"G K Gᵀ is rank-deficient for {self._rank_lost_s:.3f} s (1-norm cond "
                f"{cond_text}, {n_active} active, {n_sliding} sliding): "
                "object motion indeterminate", state, t0, out)
        if self.goal is None or self._weights is None:
            return self._hold_seen(TickStatus.NO_GOAL, "no goal", state, t0, out)
        if at_goal > 0.5:
            self._stall.reset()
            return self._hold_seen(TickStatus.AT_GOAL, "goal reached", state, t0, out,
                                   lyapunov=lyapunov, distance_to_goal=distance)
        self._field_report = out
        status, iterations = "solved", 0
        if not solved:
            seen = {"lyapunov": lyapunov, "distance_to_goal": distance, "rho": rho}
            try:
                sol = (self.qp.solve_qpsolvers(self.qp_backend) if self.qp_backend
                       else self.qp.solve("proxqp" if solve_note else None))
            except SolverError as err:
                return self._hold_seen(TickStatus.SOLVER_FAILURE, f"{solve_note}{err}",
                                       state, t0, out, **seen)
            self._x[: self.n_joints] = sol.dq_rad_s
            self._x[self.n_joints : -1] = sol.force_slack_n
            self._x[-1] = sol.lyapunov_slack
            # the post-solve pass from this tick's memory, so that the next one carries
            # the command sent (and the identifier and filters update once per tick)
            self._memory[:] = self._memory_in
            if ev.run_given() != 0:
                return self._hold_seen(TickStatus.SOLVER_FAILURE,
                                       "post-solve evaluation failed", state, t0, out, **seen)
            (_, _, _, _, _, _, chi, lyapunov_rate, lyapunov_slack, _, _, _, _, slack_max,
             total) = tail.tolist()
            if not math.isfinite(total):
                return self._hold_seen(TickStatus.SOLVER_FAILURE,
                                       "post-solve evaluation failed", state, t0, out, **seen)
            self._memory[:] = self._memory_next
            out = rep.copy()  # with this solve's post-solve entries
            status = sol.status
            if solve_note:
                status = solve_note + ("proxqp fallback" if status == "solved" else status)
            iterations = sol.iterations
        stalled = self._stall.update(lyapunov_slack_rad_s=lyapunov_slack,
                                     lyapunov=lyapunov, dt_s=dt_meas)
        diag = Diagnostics.of_report(
            out, self._diag_layout, status=_STALLED if stalled else _OK,
            rho=rho, chi=chi, lyapunov=lyapunov, lyapunov_rate=lyapunov_rate,
            lyapunov_slack=lyapunov_slack, force_slack_max_n=slack_max,
            stalled_for_s=self._stall.stalled_s, distance_to_goal=distance,
            solve_status=status, solve_iterations=iterations)
        if stalled:
            diag.reason = self._stall.reason(lyapunov_slack_rad_s=lyapunov_slack,
                                             lyapunov=lyapunov)
            command = Command(np.zeros(self.n_joints), _HOLD, diag, state.seq)
        else:
            command = Command(out[r.dq], _MOVE, diag, state.seq)
        t3 = pc()
        diag.tick_time_s = t3 - t0
        self._stage_clock = (t0, t1, t2, t3)
        return command

    @property
    def last_field_u(self) -> np.ndarray:
        """The field's nominal joint velocity ``u`` [rad/s] of the last tick (zeros
        after a hold; a stall's hold keeps the field's)."""
        if self._field_report is None:
            return np.zeros(self.n_joints)
        return self._field_report[self._report_slices.u]

    @property
    def last_stage_times(self) -> dict[str, float]:
        """Stage durations [s] of the last tick that reached the QP: ``python_in``,
        ``native_tick`` (the native call: state loading and the tick), ``python_out``;
        empty after :meth:`clear_stage_times`. Four clock reads a tick, so always on."""
        if not self._stage_clock:
            return {}
        t0, t1, t2, t3 = self._stage_clock
        return {"python_in": t1 - t0, "native_tick": t2 - t1, "python_out": t3 - t2}

    def clear_stage_times(self) -> None:
        """Forget the last stage times (a hold keeps the ones before it)."""
        self._stage_clock = ()

    def _load_state(self, s: RobotState) -> str:
        """Copy ``s`` into the state buffer; "" when its shapes fit, else why not.

        Finiteness is tested by the tick itself (its report's ``state_sum``, NaN or inf
        if any entry of the state is): only when that fails does :meth:`_check_state`
        run, for its message, before anything of the tick is used.
        """
        buf = self._state
        if s.q_rad is None or _stamp_problem(s.stamp_s):
            return self._check_state(s)
        for attr, view, shape, flag in self._state_fields:
            value = getattr(s, attr)
            if value is None:  # q is never None here
                view.fill(0.0)
                if flag is not None:
                    buf[flag] = 0.0
                continue
            if type(value) is not np.ndarray:
                value = np.asarray(value)
            if value.shape != shape:
                return self._check_state(s)
            view[...] = value
            if flag is not None:
                buf[flag] = 1.0
        return ""

    def _check_state(self, s: RobotState) -> str:
        """The message for an untrustworthy state ("" when it is fine)."""
        n, k = self.n_joints, self.k
        pose_size, d = (7, 3) if self.dimension == 3 else (3, 2)
        checks = [("q", s.q_rad, (n,), True), ("dq", s.dq_rad_s, (n,), False),
                  ("effort", s.effort_nm, (n,), False),
                  ("object", s.object_pose, (pose_size,), False),
                  ("forces", s.contact_forces_n, (k, d), False)]
        for name, value, shape, required in checks:
            if value is None:
                if required:
                    return f"{name}: missing"
                continue
            arr = np.asarray(value)
            if arr.shape != shape:
                return f"{name}: expected shape {shape}, got {arr.shape}"
            if not np.all(np.isfinite(arr)):
                return f"{name}: non-finite values"
        return _stamp_problem(s.stamp_s)

    def _load_goal(self) -> None:
        """Goal inputs of the tick (:meth:`step` calls it when the goal or its weights
        are not the objects it loaded last: it holds references to them, so identity is
        a safe test)."""
        self._loaded_goal = (self.goal, self._weights)
        lay, buf = self.functions.goal, self._goal
        buf.fill(0.0)
        g, w = self.goal, self._weights
        if g is None or w is None:
            return
        lay.view(buf, "tolerances")[:] = (g.tolerance_q_rad, g.tolerance_pos_m,
                                         g.tolerance_theta_rad)
        if g.q_rad is not None:
            lay.view(buf, "q_goal")[:] = g.q_rad
            buf[lay.slices["has_q"]] = 1.0
        if g.object_pose is not None:
            lay.view(buf, "pose_goal")[:] = g.object_pose
            buf[lay.slices["has_o"]] = 1.0
        elif self.dimension == 3:
            # an unused goal pose is still read by the tick (times a zero weight): its
            # quaternion must be unit, the zero one makes the orientation error 0/0
            lay.view(buf, "pose_goal")[6] = 1.0
        lay.view(buf, "wq")[:] = np.diag(w.W_q)
        lay.view(buf, "p")[:] = np.diag(w.P)

    def _hold(self, status: TickStatus, reason: str, state: RobotState,
              t0: float) -> Command:
        """A zero command with ``status`` and ``reason``, before the graph gave anything
        to report (the diagnostics keep their defaults)."""
        self._field_report = None
        diag = Diagnostics(status=status, reason=reason)
        diag.tick_time_s = _clock() - t0
        return Command(np.zeros(self.n_joints), _HOLD, diag, state.seq)

    def _hold_seen(self, status: TickStatus, reason: str, state: RobotState, t0: float,
                   report: np.ndarray, *, lyapunov: float = 0.0,
                   distance_to_goal: float = 0.0, rho: float = 0.0) -> Command:
        """:meth:`_hold` after the graph ran: the diagnostics' arrays (active set, pose,
        forces) read from this tick's ``report`` copy, and the scalars it got to."""
        self._field_report = None
        diag = Diagnostics.of_report(
            report, self._diag_layout, status=status, rho=rho, chi=0.0, lyapunov=lyapunov,
            lyapunov_rate=0.0, lyapunov_slack=0.0, force_slack_max_n=0.0, stalled_for_s=0.0,
            distance_to_goal=distance_to_goal, solve_status="", solve_iterations=0)
        diag.reason = reason
        diag.predicted_forces_n = np.zeros((0, 2))  # nothing is predicted of a hold
        diag.tick_time_s = _clock() - t0
        return Command(np.zeros(self.n_joints), _HOLD, diag, state.seq)
