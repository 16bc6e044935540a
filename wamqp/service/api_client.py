"""A Python client of a running daemon: what ``wamqp goal | cancel | status`` do, as a class.

It opens one Zenoh ``client`` session (multicast scouting off, as every wamqp session)
to the daemon's endpoint and speaks the protocol of docs/protocol.md through the
helpers of :mod:`wamqp.service.client`, so the command line and this class cannot
drift apart::

    with DaemonClient(endpoint="tcp/127.0.0.1:7447", robot="wam") as daemon:  # planar
        goal_id = daemon.send_goal(Goal(object_pose=np.array([0.02, 0.30, -0.14])))
        final = daemon.wait(goal_id, timeout_s=60.0)
        print(final.state, final.error_code, final.goal_max_normal_force_n)

Errors: a goal the daemon rejects raises
:class:`~wamqp.service.client.RequestError` (its ``reply`` holds ``error_code`` and
``field``); no daemon answering raises :class:`~wamqp.service.client.NoAnswerError`;
a malformed goal raises :class:`~wamqp.exceptions.InvalidMessageError` naming the
field before anything is sent.
"""

from __future__ import annotations

from collections.abc import Sequence
from types import TracebackType
from typing import Any

import numpy as np
import zenoh
from pydantic import ValidationError

from wamqp.config import SceneConfig, default_config_path, load_config
from wamqp.control.types import Goal
from wamqp.exceptions import InvalidMessageError
from wamqp.service import protocol as wire
from wamqp.service import zenoh_session as zs
from wamqp.service.client import NoAnswerError, request, wait_bridge_alive, wait_for_goal


class DaemonClient:
    """One session to the daemon of robot ``robot`` listening at ``endpoint``.

    ``endpoint`` (a Zenoh endpoint such as ``tcp/127.0.0.1:7447``) and ``robot`` (the
    ``robot.name`` of the daemon's scene, the ``wamqp/<robot>/…`` key prefix) default
    to ``service.listen[0]`` and ``robot.name`` of ``config`` (default: the shipped
    default scene). ``zenoh_config`` is a Zenoh JSON5 file (TLS, routers) applied
    first. ``query_timeout_s`` [s] bounds each query; ``connect_timeout_s`` [s] how
    long to keep trying to reach the endpoint.
    """

    def __init__(self, *, endpoint: str | None = None, robot: str | None = None,
                 config: SceneConfig | None = None, zenoh_config: str | None = None,
                 query_timeout_s: float = 5.0, connect_timeout_s: float = 10.0,
                 dimension: int | None = None) -> None:
        if endpoint is None or robot is None:
            config = config or load_config(default_config_path())
            endpoint = endpoint or (config.service.listen[0] if config.service.listen else None)
            robot = robot or config.robot.name
        #: the daemon's scene dimension (``dimension``, else ``config``'s, else 2): the
        #: protocol version goals are sent in
        self.msgs = wire.messages(dimension if dimension is not None else
                                  config.dimension if config is not None else 2)
        self.endpoint = endpoint
        self.robot = robot
        self.keys = wire.Keys(robot)
        self.query_timeout_s = float(query_timeout_s)
        opts = zs.SessionOptions(mode="client", connect=[endpoint] if endpoint else [],
                                 config_file=zenoh_config, connect_timeout_s=connect_timeout_s)
        try:
            self.session: zenoh.Session | None = zs.open_session(opts)
        except zenoh.ZError as err:
            raise NoAnswerError(f"no daemon reachable at {endpoint}: {err}") from None

    # -- queries ---------------------------------------------------------------
    def send_goal(self, goal: Goal | None = None, *, q_rad: Sequence[float] | None = None,
                  object_pose: Sequence[float] | None = None, goal_id: str | None = None,
                  obstacles: Sequence[dict[str, Any]] | None = None,
                  timeout_s: float | None = None) -> str:
        """Send a goal; return the id the daemon gave it (it runs until it ends).

        Either a :class:`~wamqp.control.types.Goal` (its tolerances are sent) or
        ``q_rad`` [rad] and/or ``object_pose`` (the daemon's default tolerances), in
        wamqp's order: ``(x_m, y_m, theta_rad)``, or on a spatial scene ``(x, y, z, qx,
        qy, qz, qw)`` (sent as protocol version 2, quaternion scalar first).
        ``obstacles`` (docs/protocol.md) make the daemon plan first; ``timeout_s`` [s]
        ends the goal as ``aborted`` after that long.
        """
        msgs = self.msgs
        data: dict[str, Any] = {"version": msgs.version}
        if goal is not None:
            if q_rad is not None or object_pose is not None:
                raise InvalidMessageError("give a Goal or q_rad/object_pose, not both",
                                          field="goal")
            q_rad, object_pose = goal.q_rad, goal.object_pose
            data.update({"tolerance_q_rad": goal.tolerance_q_rad,
                         "tolerance_pos_m": goal.tolerance_pos_m,
                         msgs.angle_tolerance: goal.tolerance_theta_rad})
        if q_rad is not None:
            data["q"] = [float(v) for v in np.asarray(q_rad, dtype=float).ravel()]
        if object_pose is not None:
            pose = np.asarray(object_pose, dtype=float).ravel()
            # a pose of the wrong size goes through as it is: the model names `object`
            data["object"] = (msgs.pose_to_wire(pose) if pose.size == msgs.pose_size
                              else [float(v) for v in pose])
        for key, value in (("id", goal_id), ("timeout_s", timeout_s)):
            if value is not None:
                data[key] = value
        if obstacles is not None:
            data["obstacles"] = list(obstacles)
        try:
            msg = msgs.goal.model_validate(data)
        except ValidationError as err:
            raise wire.validation_error(err, msgs.goal) from None
        reply = wire.decode(wire.GoalReply, self._query(self.keys.goal, wire.encode(msg)))
        return reply.goal_id

    def status(self, goal_id: str | None = None) -> wire.StatusMsg:
        """The daemon's status now: of goal ``goal_id``, or of the current/last goal."""
        payload = wire.encode(wire.StatusRequest(id=goal_id)) if goal_id else None
        return wire.decode_status(self._query(self.keys.status, payload))

    def cancel(self, goal_id: str | None = None) -> wire.CancelReply:
        """Cancel goal ``goal_id`` (default: the running one); the reply has its state."""
        payload = wire.encode(wire.CancelRequest(id=goal_id))
        return wire.decode(wire.CancelReply, self._query(self.keys.cancel, payload))

    def wait(self, goal_id: str, *, timeout_s: float | None = None,
             progress: bool = False) -> wire.StatusMsg:
        """Block until goal ``goal_id`` ends (or ``timeout_s`` [s]: NoAnswerError)."""
        return wait_for_goal(self._open(), self.keys, goal_id, progress=progress,
                             timeout_s=timeout_s)

    def wait_bridge_alive(self, *, timeout_s: float = 30.0) -> wire.StatusMsg:
        """Block until the daemon reports its bridge alive (NoAnswerError after ``timeout_s``)."""
        return wait_bridge_alive(self._open(), self.keys, timeout_s)

    # -- life cycle ------------------------------------------------------------
    def close(self) -> None:
        """Close the session (idempotent)."""
        zs.close_session(self.session)
        self.session = None

    def __enter__(self) -> DaemonClient:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def _open(self) -> zenoh.Session:
        if self.session is None:
            raise NoAnswerError("the client is closed")
        return self.session

    def _query(self, key: str, payload: bytes | None) -> bytes:
        return request(self._open(), key, payload, self.query_timeout_s)
