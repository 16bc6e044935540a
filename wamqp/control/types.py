"""State, goal and command records exchanged with the controller.

These small dataclasses are the controller's whole interface: a bridge (simulated
or real) produces a :class:`RobotState`, the operator a :class:`Goal`, and
:meth:`wamqp.control.controller.Controller.step` returns a :class:`Command`. The
service layer converts them to and from wire messages; nothing here knows about
the network.

Conventions: SI units, radians; object pose ``(x_m, y_m, theta_rad)``; contact forces
are per *candidate* contact link, in the order of ``contacts.links`` in the config,
as ``(f_n, f_t)`` [N] — force of the link on the object, compressive positive, zero
for a link not touching. A spatial scene (``dimension = 3``): object pose ``(x_m, y_m,
z_m, qx, qy, qz, qw)`` (unit quaternion, scalar last; the wire's protocol version 2
sends it scalar first, converted in :mod:`wamqp.planner.obstacles`), forces
``(f_n, f_t1, f_t2)`` in the contact frame ``(n, t1, t2)`` of
:mod:`wamqp.model.primitives`, and ``tolerance_theta_rad`` bounds the rotation angle.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

import numpy as np


@dataclass(frozen=True)
class RobotState:
    """One measurement from the bridge. Only ``q_rad`` is required."""

    stamp_s: float
    q_rad: np.ndarray
    dq_rad_s: np.ndarray | None = None
    effort_nm: np.ndarray | None = None
    object_pose: np.ndarray | None = None
    contact_forces_n: np.ndarray | None = None  # shape (n_candidates, 2), spatial (…, 3)
    seq: int = 0


@dataclass(frozen=True)
class Goal:
    """Target joint configuration and/or object pose, with tolerances."""

    q_rad: np.ndarray | None = None
    object_pose: np.ndarray | None = None
    tolerance_q_rad: float = 0.02
    tolerance_pos_m: float = 0.003
    tolerance_theta_rad: float = 0.03


class Mode(StrEnum):
    MOVE = "move"
    HOLD = "hold"


class TickStatus(StrEnum):
    """Why the controller produced the command it did."""

    OK = "ok"  # moving toward the goal
    AT_GOAL = "at_goal"  # inside tolerance: holding
    NO_GOAL = "no_goal"  # idle: holding
    STALLED = "stalled"  # no jamming-free progress for stall_time_s: holding
    GRASP_UNSETTLED = "grasp_unsettled"  # G K Gᵀ rank-deficient for < grasp_lost_time_s
    GRASP_RANK = "grasp_rank_deficient"  # ... for longer: the grasp is lost; holding
    BAD_INPUT = "bad_input"  # non-finite / wrong-size state: holding
    SOLVER_FAILURE = "solver_failure"  # QP failed or gave non-finite data: holding


class ReportLayout(NamedTuple):
    """Where a tick's diagnostic arrays lie in its report vector (the controller's)."""

    active: slice
    forces: slice
    predicted: slice
    pose: slice
    #: the forces' shape ``(candidates, d)``
    force_shape: tuple[int, int]


class _FromReport:
    """A :class:`Diagnostics` array held in the slot ``_<name>``: the value given, or,
    when that is ``None``, ``derive(report, layout)`` on first read (then kept)."""

    def __init__(self, derive: Callable[[np.ndarray, ReportLayout], np.ndarray]) -> None:
        self._derive = derive
        self._slot = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self._slot = "_" + name

    def __get__(self, obj: Diagnostics | None, owner: type | None = None) -> np.ndarray:
        if obj is None:
            return self  # type: ignore[return-value]  # the class attribute itself
        value = getattr(obj, self._slot)
        if value is None:
            value = self._derive(obj._report, obj._layout)
            setattr(obj, self._slot, value)
        return value

    def __set__(self, obj: Diagnostics, value: np.ndarray) -> None:
        setattr(obj, self._slot, value)


class Diagnostics:
    """Everything a status message or a plot wants from one tick.

    Scalars: ``lyapunov`` the field's ``V`` and ``lyapunov_rate`` its predicted rate
    ``aᵀ q̇`` (docs/method.md), ``lyapunov_slack`` the convergence row's slack [rad/s]
    (the row is normalised by ``‖a‖``), ``rho`` the redundancy ratio and ``chi`` the
    incompatibility [1], forces [N], times [s], ``distance_to_goal`` the goal error the
    tolerance is tested on. Arrays: ``active`` (bool per candidate), ``forces_n`` and
    ``predicted_forces_n`` ``(candidates, d)`` [N], ``object_pose`` (the module's
    conventions). The arrays of a tick that ran the graph are views of that tick's own
    report copy, taken the first time they are read (:meth:`of_report`): a daemon that
    reads a few scalars per tick does not pay for building them.
    """

    __slots__ = (
        "_active",
        "_forces_n",
        "_layout",
        "_object_pose",
        "_predicted_forces_n",
        "_report",
        "chi",
        "distance_to_goal",
        "force_slack_max_n",
        "lyapunov",
        "lyapunov_rate",
        "lyapunov_slack",
        "reason",
        "rho",
        "solve_iterations",
        "solve_status",
        "stalled_for_s",
        "status",
        "tick_time_s",
    )

    def __init__(self, *, status: TickStatus = TickStatus.NO_GOAL, reason: str = "",
                 active: np.ndarray | None = None, forces_n: np.ndarray | None = None,
                 predicted_forces_n: np.ndarray | None = None,
                 object_pose: np.ndarray | None = None, rho: float = 0.0, chi: float = 0.0,
                 lyapunov: float = 0.0, lyapunov_rate: float = 0.0,
                 lyapunov_slack: float = 0.0, force_slack_max_n: float = 0.0,
                 stalled_for_s: float = 0.0, distance_to_goal: float = 0.0,
                 solve_status: str = "", solve_iterations: int = 0,
                 tick_time_s: float = 0.0) -> None:
        self.status, self.reason = status, reason
        self._active = np.zeros(0, bool) if active is None else active
        self._forces_n = np.zeros((0, 2)) if forces_n is None else forces_n
        self._predicted_forces_n = (np.zeros((0, 2)) if predicted_forces_n is None
                                    else predicted_forces_n)
        self._object_pose = np.zeros(3) if object_pose is None else object_pose
        self.rho, self.chi, self.lyapunov = rho, chi, lyapunov
        self.lyapunov_rate, self.lyapunov_slack = lyapunov_rate, lyapunov_slack
        self.force_slack_max_n, self.stalled_for_s = force_slack_max_n, stalled_for_s
        self.distance_to_goal = distance_to_goal
        self.solve_status, self.solve_iterations = solve_status, solve_iterations
        self.tick_time_s = tick_time_s
        self._report, self._layout = None, None

    @classmethod
    def of_report(cls, report: np.ndarray, layout: ReportLayout, *, status: TickStatus,
                  rho: float, chi: float, lyapunov: float, lyapunov_rate: float,
                  lyapunov_slack: float, force_slack_max_n: float, stalled_for_s: float,
                  distance_to_goal: float, solve_status: str,
                  solve_iterations: int) -> Diagnostics:
        """A tick's diagnostics whose arrays are read from ``report`` (which the caller
        hands over: nothing may write it afterwards) where ``layout`` says."""
        d = object.__new__(cls)
        d.status, d.reason = status, ""
        d.rho, d.chi, d.lyapunov = rho, chi, lyapunov
        d.lyapunov_rate, d.lyapunov_slack = lyapunov_rate, lyapunov_slack
        d.force_slack_max_n, d.stalled_for_s = force_slack_max_n, stalled_for_s
        d.distance_to_goal = distance_to_goal
        d.solve_status, d.solve_iterations, d.tick_time_s = solve_status, solve_iterations, 0.0
        d._active = d._forces_n = d._predicted_forces_n = d._object_pose = None
        d._report, d._layout = report, layout
        return d

    #: The arrays: as set, else read from the tick's report when first asked for.
    active = _FromReport(lambda rep, lay: rep[lay.active].astype(bool))  # the graph's 0/1
    forces_n = _FromReport(lambda rep, lay: rep[lay.forces].reshape(lay.force_shape))
    predicted_forces_n = _FromReport(
        lambda rep, lay: rep[lay.predicted].reshape(lay.force_shape))
    object_pose = _FromReport(lambda rep, lay: rep[lay.pose])

    @property
    def max_normal_force_n(self) -> float:
        forces = self.forces_n
        return float(forces[:, 0].max()) if forces.size else 0.0

    def __repr__(self) -> str:
        fields = ", ".join(f"{name}={getattr(self, name)!r}" for name in _DIAGNOSTIC_FIELDS)
        return f"Diagnostics({fields})"


#: The public fields of :class:`Diagnostics`, in the order its repr lists them.
_DIAGNOSTIC_FIELDS = ("status", "reason", "active", "forces_n", "predicted_forces_n",
                      "object_pose", "rho", "chi", "lyapunov", "lyapunov_rate",
                      "lyapunov_slack", "force_slack_max_n", "stalled_for_s",
                      "distance_to_goal", "solve_status", "solve_iterations", "tick_time_s")


@dataclass(slots=True)
class Command:
    """Joint velocity command. Always finite; ``HOLD`` means all zeros."""

    dq_rad_s: np.ndarray
    mode: Mode
    diagnostics: Diagnostics
    state_seq: int = 0
