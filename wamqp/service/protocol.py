"""The wamqp wire protocol: message models, key expressions, JSON encode/decode.

Every message is a JSON object (Zenoh encoding ``application/json``) carrying its
``"version"``: :data:`PROTOCOL_VERSION` (1) for planar scenes, :data:`SPATIAL_PROTOCOL_VERSION`
(2) for spatial ones (``dimension = 3``). Version 2 changes the messages that carry a pose
or forces (:class:`StateMsgV2`, :class:`GoalRequestV2`, :class:`PlanReplyV2`,
:class:`StatusMsgV2`: pose = position + unit quaternion, forces ``[f_n, f_t1, f_t2]``);
the others are the same in both and accept either version (:func:`messages` gives a
scene's set). SI units and radians throughout; the unit is in the
field name where it is not obvious (``stamp_s``, ``timeout_s``, ``tolerance_pos_m``).
``docs/protocol.md`` is the human-readable specification of the same thing; keep
them in step.

Decoding is strict: unknown keys, wrong types, non-finite numbers and a wrong
``version`` are rejected with :class:`~wamqp.exceptions.InvalidMessageError` whose ``code`` is the
wire code (:func:`error_code`) and whose ``field`` names the offending key
as a dotted path (``q.2``, ``obstacles.0.radius_m``).
Encoding refuses non-finite numbers (``allow_nan=False``): a NaN never reaches the wire.

Speed (the real-time messages run at 1 kHz each way): :func:`decode` first lets
pydantic parse the JSON itself (``model_validate_json``, ≈ 12 µs for a state against
≈ 28 µs for ``json.loads`` + ``model_validate`` on the development machine); a payload
it refuses goes through the ``json.loads`` path, which makes the error, so errors and
the accepted set are unchanged. :func:`encode` dumps :class:`StateMsg` and
:class:`CmdMsg` from their attributes (no ``model_dump``), and :func:`encode_cmd` writes
the daemon's commands without building the model at all.

This module only describes messages; it does no math and no networking.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
from dataclasses import dataclass
from enum import StrEnum
from typing import Annotated, Any, ClassVar, Literal, TypeVar

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from wamqp.exceptions import (
    ErrorCode,
    InvalidMessageError,
    UnsupportedVersionError,
    WamqpError,
)
from wamqp.planner.obstacles import (
    QUATERNION_NORM_TOLERANCE,
    BoxSpec,
    CapsuleSpec,
    DiscSpec,
    Finite,
    ObstacleSpec,
    PolygonSpec,
    PositiveFinite,
    SpatialObstacleSpec,
    SphereSpec,
    WirePose,
    error_path,
    pose_from_wire,
    pose_to_wire,
)

# ``wire.ErrorCode``: the one list of wire codes lives with the exceptions that carry them.

#: Bumped on any incompatible change of a message or a key expression. Version 1 is the
#: planar protocol; :data:`SPATIAL_PROTOCOL_VERSION` the spatial one.
PROTOCOL_VERSION = 1
#: The protocol of spatial scenes (``dimension = 3``).
SPATIAL_PROTOCOL_VERSION = 2
#: Re-exported: a wire quaternion within this of unit norm is renormalised, else refused.
QUATERNION_TOLERANCE = QUATERNION_NORM_TOLERANCE


def version_for(dimension: int) -> int:
    """The protocol version a scene of ``dimension`` (2 or 3) speaks."""
    return SPATIAL_PROTOCOL_VERSION if int(dimension) == 3 else PROTOCOL_VERSION
#: Zenoh encoding of every payload.
ENCODING = "application/json"


# ---------------------------------------------------------------------------
# key expressions


class Keys:
    """Key expressions of one robot, all under ``wamqp/<robot>``."""

    def __init__(self, robot: str) -> None:
        self.prefix = f"wamqp/{robot}"
        self.state = f"{self.prefix}/state"
        self.cmd = f"{self.prefix}/cmd"
        self.goal = f"{self.prefix}/goal"
        self.cancel = f"{self.prefix}/cancel"
        self.plan = f"{self.prefix}/plan"
        self.status = f"{self.prefix}/status"
        self.events = f"{self.prefix}/events"
        self.alive_daemon = f"{self.prefix}/alive/daemon"
        self.alive_bridge = f"{self.prefix}/alive/bridge"


# ---------------------------------------------------------------------------
# enumerations


class GoalState(StrEnum):
    """Life cycle of a goal (``idle`` = no goal ever, or the daemon has just started)."""

    IDLE = "idle"
    ACCEPTED = "accepted"
    PLANNING = "planning"  # a goal with obstacles while the planner runs
    EXECUTING = "executing"
    CANCELING = "canceling"
    SUCCEEDED = "succeeded"
    CANCELED = "canceled"
    ABORTED = "aborted"

    @property
    def terminal(self) -> bool:
        return self in (GoalState.SUCCEEDED, GoalState.CANCELED, GoalState.ABORTED)


class BridgeHealth(StrEnum):
    ALIVE = "alive"
    STALE = "stale"


class Level(StrEnum):
    INFO = "info"
    WARNING = "warning"
    ERROR = "error"


# ---------------------------------------------------------------------------
# field types


# Finite and PositiveFinite: imported with the obstacle schema (one definition).
Vector = list[Finite]
Pose = Annotated[list[Finite], Field(min_length=3, max_length=3)]
GoalId = Annotated[str, Field(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9_.:\-]+$")]
ContactForce = Annotated[list[Finite], Field(min_length=2, max_length=2)]
#: Version 2: ``[f_n, f_t1, f_t2]`` [N] in the contact frame ``(n, t1, t2)``.
ContactForce3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
#: Version 2 status pose ``[x, y, z, qw, qx, qy, qz]``: reported as measured (no
#: renormalisation, no refusal: a report, not a request).
Pose7 = Annotated[list[Finite], Field(min_length=7, max_length=7)]

_SCENES = {PROTOCOL_VERSION: "planar scenes", SPATIAL_PROTOCOL_VERSION: "spatial scenes"}


class _Msg(BaseModel):
    """Base of every message: strict keys, a version field.

    ``VERSIONS`` are the versions a message class accepts (the first is the default);
    the check is a *field* validator, so a message of the wrong version is refused
    naming ``version`` even when its other fields do not fit either.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)
    VERSIONS: ClassVar[tuple[int, ...]] = (PROTOCOL_VERSION, SPATIAL_PROTOCOL_VERSION)

    version: int = PROTOCOL_VERSION

    @field_validator("version")
    @classmethod
    def _check_version(cls, value: int) -> int:
        if value not in cls.VERSIONS:
            want = " or ".join(map(str, cls.VERSIONS))
            scenes = " and ".join(_SCENES[v] for v in cls.VERSIONS)
            raise ValueError(f"unsupported protocol version {value}: expected {want} "
                             f"(the version of {scenes})")
        return value


class _PlanarMsg(_Msg):
    """A message of protocol version 1 only (it carries a planar pose or forces)."""

    VERSIONS: ClassVar[tuple[int, ...]] = (PROTOCOL_VERSION,)


class _SpatialMsg(_Msg):
    """A message of protocol version 2 only; ``version`` is required (a planar sender
    that leaves it out is refused naming ``version``, not some other field)."""

    VERSIONS: ClassVar[tuple[int, ...]] = (SPATIAL_PROTOCOL_VERSION,)

    version: int


class _Part(BaseModel):
    """Nested parts of a message (no version of their own)."""

    model_config = ConfigDict(extra="forbid", frozen=True)


# ---------------------------------------------------------------------------
# bridge <-> daemon


class StateMsg(_PlanarMsg):
    """``…/state``, bridge → daemon: one measurement.

    ``q`` [rad] is required; ``dq`` [rad/s], ``effort`` [N·m], ``object``
    ``[x_m, y_m, theta_rad]`` and ``forces`` (per candidate contact link, in the
    order of the config's ``contacts.links``, ``[f_n, f_t]`` [N], compressive
    positive) are sent when the bridge measures them. ``seq`` increases by one per
    published state; a new bridge starts again from 0.
    """

    seq: Annotated[int, Field(ge=0)]
    stamp_s: Finite
    q: Vector
    dq: Vector | None = None
    effort: Vector | None = None
    object: Pose | None = None
    forces: list[ContactForce] | None = None

    def object_pose(self) -> list[float] | None:
        """``object`` in wamqp's order (version 1: the wire's)."""
        return self.object


class StateMsgV2(_SpatialMsg):
    """``…/state`` of a spatial scene (version 2): as :class:`StateMsg` but ``object`` is
    ``[x_m, y_m, z_m, qw, qx, qy, qz]`` (unit quaternion, renormalised within
    :data:`QUATERNION_TOLERANCE`) and ``forces`` are ``[f_n, f_t1, f_t2]`` [N] per
    candidate link in its contact frame ``(n, t1, t2)``."""

    seq: Annotated[int, Field(ge=0)]
    stamp_s: Finite
    q: Vector
    dq: Vector | None = None
    effort: Vector | None = None
    object: WirePose | None = None
    forces: list[ContactForce3] | None = None

    def object_pose(self) -> np.ndarray | None:
        """``object`` in wamqp's order ``(x, y, z, qx, qy, qz, qw)``."""
        return None if self.object is None else pose_from_wire(self.object)


class CmdMsg(_Msg):
    """``…/cmd``, daemon → bridge: joint velocity command [rad/s].

    ``state_seq`` is the ``seq`` of the state this command answers (the lockstep
    bridge waits for it); ``mode`` ``hold`` always comes with all-zero ``dq``.
    """

    seq: Annotated[int, Field(ge=0)]
    stamp_s: Finite
    state_seq: Annotated[int, Field(ge=0)]
    dq: Vector
    mode: Literal["move", "hold"]


# ---------------------------------------------------------------------------
# goals


#: Obstacles of a goal: the one schema of :mod:`wamqp.planner.obstacles` (also the scene
#: files' and the planner's), under the wire's names.
DiscObstacle = DiscSpec
PolygonObstacle = PolygonSpec
Obstacle = ObstacleSpec
#: Version 2 obstacles: spheres, boxes and capsules with poses.
SphereObstacle = SphereSpec
BoxObstacle = BoxSpec
CapsuleObstacle = CapsuleSpec
SpatialObstacle = SpatialObstacleSpec


class GoalRequest(_PlanarMsg):
    """``…/goal`` query payload. ``q`` [rad] and/or ``object`` ``[x_m, y_m, theta_rad]``.

    Omitted tolerances and ``timeout_s`` take the daemon's configured defaults. With
    ``obstacles``, the daemon plans waypoints first (if it has a planner).
    """

    id: GoalId | None = None
    q: Vector | None = None
    object: Pose | None = None
    obstacles: list[Obstacle] | None = None
    tolerance_q_rad: PositiveFinite | None = None
    tolerance_pos_m: PositiveFinite | None = None
    tolerance_theta_rad: PositiveFinite | None = None
    timeout_s: PositiveFinite | None = None

    @model_validator(mode="after")
    def _target(self) -> GoalRequest:
        if self.q is None and self.object is None:
            raise ValueError("q: a goal needs q and/or object")
        return self

    def object_pose(self) -> list[float] | None:
        """``object`` in wamqp's order (version 1: the wire's)."""
        return self.object

    @property
    def tolerance_angle(self) -> float | None:
        """The angle tolerance [rad] (version 1: ``tolerance_theta_rad``)."""
        return self.tolerance_theta_rad


class GoalRequestV2(_SpatialMsg):
    """``…/goal`` query payload of a spatial scene (version 2): ``q`` [rad] and/or
    ``object`` ``[x_m, y_m, z_m, qw, qx, qy, qz]``; ``tolerance_pos_m`` [m] bounds the
    position error, ``tolerance_angle_rad`` [rad] the angle of the rotation from the
    object's orientation to the goal's; ``obstacles`` are spheres, boxes, capsules."""

    id: GoalId | None = None
    q: Vector | None = None
    object: WirePose | None = None
    obstacles: list[SpatialObstacle] | None = None
    tolerance_q_rad: PositiveFinite | None = None
    tolerance_pos_m: PositiveFinite | None = None
    tolerance_angle_rad: PositiveFinite | None = None
    timeout_s: PositiveFinite | None = None

    @model_validator(mode="after")
    def _target(self) -> GoalRequestV2:
        if self.q is None and self.object is None:
            raise ValueError("q: a goal needs q and/or object")
        return self

    def object_pose(self) -> np.ndarray | None:
        """``object`` in wamqp's order ``(x, y, z, qx, qy, qz, qw)``."""
        return None if self.object is None else pose_from_wire(self.object)

    @property
    def tolerance_angle(self) -> float | None:
        return self.tolerance_angle_rad


class GoalReply(_Msg):
    """Successful reply to a goal query."""

    accepted: bool = True
    goal_id: str
    state: GoalState


class PlanWaypoint(_Part):
    """One waypoint of a plan: a target with the tolerances that end it."""

    q: Vector | None = None
    object: Pose | None = None
    tolerance_q_rad: PositiveFinite
    tolerance_pos_m: PositiveFinite
    tolerance_theta_rad: PositiveFinite


class PlanReply(_PlanarMsg):
    """Reply to a ``…/plan`` query (a :class:`GoalRequest` payload): the waypoints the
    daemon would track for that goal, planned from the current state, not executed."""

    waypoints: Annotated[list[PlanWaypoint], Field(min_length=1)]
    planning_time_s: Finite


class PlanWaypointV2(_Part):
    """One waypoint of a version 2 plan (pose ``[x, y, z, qw, qx, qy, qz]``)."""

    q: Vector | None = None
    object: WirePose | None = None
    tolerance_q_rad: PositiveFinite
    tolerance_pos_m: PositiveFinite
    tolerance_angle_rad: PositiveFinite


class PlanReplyV2(_SpatialMsg):
    """Version 2 reply to a ``…/plan`` query (a :class:`GoalRequestV2` payload)."""

    waypoints: Annotated[list[PlanWaypointV2], Field(min_length=1)]
    planning_time_s: Finite


class CancelRequest(_Msg):
    """``…/cancel`` query payload: cancel goal ``id``, or the running goal if omitted."""

    id: str | None = None


class CancelReply(_Msg):
    """Successful reply to a cancel query: the goal's state after the request."""

    goal_id: str
    state: GoalState


class ErrorReply(_Msg):
    """Error reply (Zenoh ``reply_err``) to any query: the field names the culprit."""

    error_code: ErrorCode
    message: str
    field: str | None = None


# ---------------------------------------------------------------------------
# status and events


class StatusRequest(_Msg):
    """Optional ``…/status`` query payload: ask for goal ``id`` instead of the current."""

    id: str | None = None


class TickStats(_Part):
    """Controller tick time statistics since the daemon started [s]."""

    count: int = 0
    mean_s: float = 0.0
    p99_s: float = 0.0
    max_s: float = 0.0
    overruns: int = 0


class StatusMsg(_PlanarMsg):
    """``…/status``: published at ≥ 10 Hz and returned by the ``…/status`` queryable."""

    stamp_s: float
    seq: int = 0
    state: GoalState = GoalState.IDLE
    goal_id: str = ""
    error_code: ErrorCode = ErrorCode.NONE
    error_message: str = ""
    elapsed_s: float = 0.0
    waypoint: int = 0
    waypoints: int = 0
    distance_to_goal: float = 0.0
    links: list[str] = Field(default_factory=list)
    forces: list[ContactForce] = Field(default_factory=list)
    max_normal_force_n: float = 0.0
    #: Largest normal force [N] measured while this goal executed.
    goal_max_normal_force_n: float = 0.0
    rho: float = 0.0
    chi: float = 0.0
    tick_status: str = ""
    tick: TickStats = Field(default_factory=TickStats)
    bridge: BridgeHealth = BridgeHealth.STALE
    state_seq: int = -1
    state_age_s: float | None = None
    state_gaps: int = 0
    states_skipped: int = 0
    invalid_states: int = 0
    q: Vector | None = None
    object: Pose | None = None


class StatusMsgV2(StatusMsg):
    """``…/status`` of a spatial scene (version 2): ``forces`` are ``[f_n, f_t1, f_t2]``
    [N] per link, ``object`` is ``[x_m, y_m, z_m, qw, qx, qy, qz]``."""

    VERSIONS: ClassVar[tuple[int, ...]] = (SPATIAL_PROTOCOL_VERSION,)

    version: int = SPATIAL_PROTOCOL_VERSION
    forces: list[ContactForce3] = Field(default_factory=list)
    object: Pose7 | None = None


class EventMsg(_Msg):
    """``…/events``: something happened (goal transitions, holds, watchdogs, errors)."""

    stamp_s: float
    source: Literal["daemon", "bridge"] = "daemon"
    level: Level = Level.INFO
    code: str
    message: str
    goal_id: str | None = None


# ---------------------------------------------------------------------------
# a scene's message set


@dataclass(frozen=True)
class Messages:
    """The message classes of one protocol version (the others are shared).

    ``pose_size`` / ``force_size``: entries of an object pose and of one contact force;
    ``angle_tolerance``: the goal's (and waypoint's) key of the angle tolerance [rad].
    """

    version: int
    state: type[StateMsg] | type[StateMsgV2]
    goal: type[GoalRequest] | type[GoalRequestV2]
    plan: type[PlanReply] | type[PlanReplyV2]
    waypoint: type[PlanWaypoint] | type[PlanWaypointV2]
    status: type[StatusMsg]
    pose_size: int
    force_size: int
    angle_tolerance: str

    def pose_to_wire(self, pose: Any) -> list[float]:
        """A wamqp pose (3 or 7 entries) in this version's wire order."""
        return pose_to_wire(pose) if self.version == SPATIAL_PROTOCOL_VERSION else \
            [float(v) for v in pose]


PLANAR = Messages(PROTOCOL_VERSION, StateMsg, GoalRequest, PlanReply, PlanWaypoint,
                  StatusMsg, pose_size=3, force_size=2, angle_tolerance="tolerance_theta_rad")
SPATIAL = Messages(SPATIAL_PROTOCOL_VERSION, StateMsgV2, GoalRequestV2, PlanReplyV2,
                   PlanWaypointV2, StatusMsgV2, pose_size=7, force_size=3,
                   angle_tolerance="tolerance_angle_rad")
_BY_VERSION = {m.version: m for m in (PLANAR, SPATIAL)}


def messages(dimension: int) -> Messages:
    """The message set of a scene of ``dimension`` (2: version 1, 3: version 2)."""
    return _BY_VERSION[version_for(dimension)]


def decode_status(payload: bytes | str) -> StatusMsg:
    """Decode a ``…/status`` message of either version (clients follow any daemon; the
    daemon itself is what refuses the wrong version)."""
    version = PROTOCOL_VERSION
    with contextlib.suppress(ValueError, UnicodeDecodeError, AttributeError):
        version = json.loads(payload).get("version", PROTOCOL_VERSION)
    return decode(_BY_VERSION.get(version, PLANAR).status, payload)


# ---------------------------------------------------------------------------
# encode / decode

M = TypeVar("M", bound=BaseModel)


def _loc(err: dict[str, Any], model: type[BaseModel]) -> str:
    # pydantic puts the union member's tag into the location of discriminated
    # unions (obstacles.0.disc.radius_m); error_path drops it so the path is the wire's.
    return error_path(err["loc"]) or "<message>"


def validation_error(err: ValidationError, model: type[BaseModel]) -> InvalidMessageError:
    """Turn pydantic's first error into an :class:`InvalidMessageError` naming the
    field (its wire code from :func:`error_code`)."""
    first = err.errors()[0]
    field = _loc(first, model)
    msg = str(first["msg"])
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    elif first["type"] == "missing":
        msg = "required key is missing"
    msg = msg.removeprefix("Value error, ")
    # Model-level validators have no location; they prefix their message with it.
    named = re.match(r"^([A-Za-z_][\w.]*): (.*)$", msg)
    if field == "<message>" and named:
        field, msg = named.group(1), named.group(2)
    if field == "version":
        if first["type"] == "missing":
            versions = getattr(model, "VERSIONS", (PROTOCOL_VERSION,))
            msg += f' (this message must say "version": {versions[0]}, the version of ' \
                   f"{_SCENES[versions[0]]})"
        return UnsupportedVersionError(msg, field=field)
    return InvalidMessageError(msg, field=field, code=error_code(model, field))


def error_code(model: type[BaseModel], field: str) -> ErrorCode:
    """The wire code of an invalid ``field`` of a ``model`` message.

    A bad goal request is ``invalid_goal``, ``invalid_joints`` when the joint goal ``q``
    is to blame; any other message ``invalid_message`` (a wrong ``version`` is an
    :class:`~wamqp.exceptions.UnsupportedVersionError` in every message). Decided here,
    where the field path is made, so that the daemon only forwards ``err.code``.
    """
    if model is GoalRequest or model is GoalRequestV2:
        head = field.partition(".")[0]
        return ErrorCode.INVALID_JOINTS if head == "q" else ErrorCode.INVALID_GOAL
    return ErrorCode.INVALID_MESSAGE


def decode(model: type[M], payload: bytes | str | None) -> M:
    """Parse and validate one JSON payload; raise :class:`InvalidMessageError` naming the field.

    ``NaN``/``Infinity`` literals are parsed (Python's JSON dialect) so that the
    validator can name the field they sit in.
    """
    if payload is None or len(payload) == 0:
        payload = b"{}"
    with contextlib.suppress(ValidationError):
        # pydantic's own JSON parser: 2-4× faster; anything it refuses is judged again
        # by decode_loaded, so the errors (and what is accepted) stay the same
        return model.model_validate_json(payload)
    return decode_loaded(model, payload)


def decode_loaded(model: type[M], payload: bytes | str) -> M:
    """:func:`decode` through ``json.loads`` and ``model_validate``: the path that names
    the field of every error (and the reference the fast path is tested against)."""
    try:
        data = json.loads(payload)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise InvalidMessageError(f"not valid JSON: {err}", field="<payload>") from None
    if not isinstance(data, dict):
        raise InvalidMessageError("must be a JSON object", field="<payload>")
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise validation_error(err, model) from None


def encode(msg: BaseModel) -> bytes:
    """Serialise a message to compact JSON; non-finite numbers raise ``ValueError``."""
    if type(msg) in (StateMsg, StateMsgV2, CmdMsg):  # plain values only: fields in order, no None
        return _dumps({k: v for k in type(msg).model_fields
                       if (v := getattr(msg, k)) is not None})
    return json.dumps(
        msg.model_dump(mode="json", exclude_none=True), allow_nan=False, separators=(",", ":")
    ).encode()


def _dumps(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()


def encode_cmd(*, seq: int, stamp_s: float, state_seq: int, dq: list[float],
               mode: str, version: int = PROTOCOL_VERSION) -> bytes:
    """The bytes of ``encode(CmdMsg(...))`` without building the model: for the daemon's
    own commands, whose values it has checked (non-finite still raises ``ValueError``).

    Formatted directly (floats by ``repr``, as ``json`` writes them): a third of
    ``json.dumps``' time for this one fixed shape."""
    if not (math.isfinite(stamp_s) and all(map(math.isfinite, dq))):
        raise ValueError("Out of range float values are not JSON compliant")
    if mode not in ("move", "hold"):
        raise ValueError(f"mode: {mode!r} is not move or hold")
    return (f'{{"version":{int(version)},"seq":{int(seq)},"stamp_s":{float(stamp_s)!r},'
            f'"state_seq":{int(state_seq)},"dq":[{",".join(map(repr, map(float, dq)))}],'
            f'"mode":"{mode}"}}').encode()


def error_reply_for(err: WamqpError, version: int = PROTOCOL_VERSION) -> bytes:
    """Encode the :class:`ErrorReply` of ``err``: its ``code``, ``message`` and ``field``."""
    return error_reply(err.code, err.message, err.field, version=version)


def error_reply(code: ErrorCode | str, message: str, field: str | None = None, *,
                version: int = PROTOCOL_VERSION) -> bytes:
    """Encode an :class:`ErrorReply`; the message is prefixed with the field it names."""
    text = f"{field}: {message}" if field and not message.startswith(f"{field}:") else message
    return encode(ErrorReply(version=version, error_code=ErrorCode(code), message=text,
                             field=field))


def decode_error(payload: bytes | str) -> ErrorReply:
    """Decode an error reply, tolerating a non-wamqp error payload (e.g. from Zenoh itself)."""
    try:
        return decode(ErrorReply, payload)
    except InvalidMessageError:
        text = payload.decode(errors="replace") if isinstance(payload, bytes) else payload
        return ErrorReply(error_code=ErrorCode.INTERNAL_ERROR, message=text)
