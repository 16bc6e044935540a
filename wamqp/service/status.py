"""Assembly of ``…/status`` messages from the daemon's parts, without Zenoh.

Every number is made finite here (a NaN never reaches the wire): non-finite values
read as 0.
"""

from __future__ import annotations

import math

import numpy as np

from wamqp.control.types import Diagnostics
from wamqp.service import protocol as wire
from wamqp.service.goals import EndedGoal, GoalRecord
from wamqp.service.intake import StateIntake
from wamqp.service.protocol import ErrorCode, GoalState


def _fin(x: float) -> float:
    return float(x) if math.isfinite(x) else 0.0


def status_msg(rec: GoalRecord | EndedGoal | None, *, current: GoalRecord | None,
               diag: Diagnostics | None, intake: StateIntake, tick: wire.TickStats,
               link_names: list[str], now_mono: float, stamp_s: float,
               seq: int, msgs: wire.Messages = wire.PLANAR) -> wire.StatusMsg:
    """Status of ``rec`` (None: the ``current`` goal) with the last tick's ``diag`` and
    the intake's view of the bridge; ``stamp_s`` is wall time [s], ``now_mono`` the
    monotonic time elapsed times are measured with. ``msgs`` is the scene's message set:
    forces of ``msgs.force_size`` entries, the pose in its wire order."""
    nf = msgs.force_size
    explicit = rec is not None
    rec = rec if rec is not None else current
    st = intake.last_state
    forces: list[list[float]] = []
    if diag is not None and np.size(diag.forces_n):
        forces = [[_fin(v) for v in f] for f in np.asarray(diag.forces_n).reshape(-1, nf)]
    elif st is not None and st.contact_forces_n is not None:
        forces = [[_fin(v) for v in f] for f in np.asarray(st.contact_forces_n)]
    # the live distance is the controller's, for the current goal while it runs
    live = (not explicit) or rec is current
    distance = 0.0
    if rec is not None:
        distance = (_fin(diag.distance_to_goal) if (live and diag and rec.active)
                    else rec.distance)
    obj = None
    if st is not None and st.object_pose is not None:
        obj = [_fin(v) for v in msgs.pose_to_wire(st.object_pose)]
    elif diag is not None and np.size(diag.object_pose) == msgs.pose_size:
        obj = [_fin(v) for v in msgs.pose_to_wire(diag.object_pose)]
    return msgs.status(
        version=msgs.version, stamp_s=stamp_s, seq=seq,
        state=rec.state if rec else GoalState.IDLE,
        goal_id=rec.goal_id if rec else "",
        error_code=rec.error_code if rec else ErrorCode.NONE,
        error_message=rec.message if rec else "",
        elapsed_s=rec.elapsed_s(now_mono) if rec else 0.0,
        waypoint=rec.index if rec else 0,
        waypoints=rec.n_waypoints if rec else 0,
        distance_to_goal=distance,
        links=link_names,
        forces=forces,
        max_normal_force_n=max((f[0] for f in forces), default=0.0),
        goal_max_normal_force_n=rec.max_force_n if rec else 0.0,
        rho=_fin(diag.rho) if diag else 0.0,
        chi=_fin(diag.chi) if diag else 0.0,
        tick_status=str(diag.status) if diag else "",
        tick=tick,
        bridge=intake.bridge,
        state_seq=intake.last_seq if intake.last_seq is not None else -1,
        state_age_s=intake.age_s(),
        state_gaps=intake.state_gaps,
        states_skipped=intake.states_skipped,
        invalid_states=intake.invalid_states,
        q=[_fin(v) for v in st.q_rad] if st is not None else None,
        object=obj,
    )
