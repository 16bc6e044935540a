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

from dataclasses import dataclass, field
from enum import StrEnum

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


@dataclass(slots=True)  # built every tick: slots make that a third cheaper
class Diagnostics:
    """Everything a status message or a plot wants from one tick."""

    status: TickStatus = TickStatus.NO_GOAL
    reason: str = ""
    active: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    forces_n: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    predicted_forces_n: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    object_pose: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rho: float = 0.0
    chi: float = 0.0
    lyapunov: float = 0.0
    lyapunov_rate: float = 0.0
    lyapunov_slack: float = 0.0
    force_slack_max_n: float = 0.0
    stalled_for_s: float = 0.0
    distance_to_goal: float = 0.0
    solve_status: str = ""
    solve_iterations: int = 0
    tick_time_s: float = 0.0

    @property
    def max_normal_force_n(self) -> float:
        return float(self.forces_n[:, 0].max()) if self.forces_n.size else 0.0


@dataclass(slots=True)
class Command:
    """Joint velocity command. Always finite; ``HOLD`` means all zeros."""

    dq_rad_s: np.ndarray
    mode: Mode
    diagnostics: Diagnostics
    state_seq: int = 0
