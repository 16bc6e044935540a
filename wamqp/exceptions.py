"""One exception hierarchy for the whole package, and the one list of wire error codes.

Every error a user can trigger (bad config, bad message, bad goal) is a
:class:`WamqpError`; ``field`` names the offending key so that error replies and
CLI messages can point at it, and ``code`` is the :class:`ErrorCode` an error reply
carries on the wire (:mod:`wamqp.service.protocol` re-exports :class:`ErrorCode`; the
daemon replies ``err.code``, it never guesses a code from ``err.field``).
"""

from __future__ import annotations

from enum import StrEnum


class ErrorCode(StrEnum):
    """Error codes of replies and of aborted goals (docs/protocol.md, "Error codes").

    The first group mirrors control_msgs/FollowJointTrajectory's result codes
    (INVALID_GOAL, INVALID_JOINTS, OLD_HEADER_TIMESTAMP, PATH_TOLERANCE_VIOLATED,
    GOAL_TOLERANCE_VIOLATED); the rest are wamqp's own. ``NO_ANSWER`` is the client's
    own: no daemon ever sends it.
    """

    NONE = ""
    INVALID_GOAL = "invalid_goal"
    INVALID_JOINTS = "invalid_joints"
    OLD_HEADER_TIMESTAMP = "old_header_timestamp"
    PATH_TOLERANCE_VIOLATED = "path_tolerance_violated"
    GOAL_TOLERANCE_VIOLATED = "goal_tolerance_violated"
    INVALID_MESSAGE = "invalid_message"
    UNSUPPORTED_VERSION = "unsupported_version"
    UNKNOWN_GOAL = "unknown_goal"
    PREEMPTED = "preempted"
    JAM_AVOIDED_NO_PROGRESS = "jam_avoided_no_progress"
    GRASP_LOST = "grasp_lost"
    BRIDGE_LOST = "bridge_lost"
    SOLVER_FAILURE = "solver_failure"
    PLANNING_UNAVAILABLE = "planning_unavailable"
    PLANNING_FAILED = "planning_failed"
    INVALID_CONFIG = "invalid_config"
    SHUTDOWN = "shutdown"
    INTERNAL_ERROR = "internal_error"
    EQUILIBRIUM_NOT_CONVERGED = "equilibrium_not_converged"
    NO_ANSWER = "no_answer"


class WamqpError(Exception):
    """Base class of every error raised on purpose by wamqp.

    ``message`` is the bare text, ``str(err)`` is ``"<field>: <message>"``; ``code``
    (a class attribute, overridable per instance) is the wire code.
    """

    code: ErrorCode = ErrorCode.INTERNAL_ERROR

    def __init__(self, message: str, field: str | None = None, *,
                 code: ErrorCode | None = None) -> None:
        self.field = field
        self.message = message
        if code is not None:
            self.code = code
        super().__init__(f"{field}: {message}" if field else message)


class ConfigError(WamqpError):
    """The scene/robot configuration is invalid or contradicts the URDF."""

    code = ErrorCode.INVALID_CONFIG


class ModelError(WamqpError):
    """The kinematic/contact model cannot be evaluated (e.g. wrong state size)."""

    code = ErrorCode.INTERNAL_ERROR


class GraspRankError(ModelError):
    """``H = G K Gᵀ`` is rank-deficient: the object's motion is indeterminate."""

    code = ErrorCode.GRASP_LOST


class CompileError(WamqpError):
    """The native tick could not be built (no compiler, unsupported joint, build error).

    The controller catches it and evaluates the same graph with CasADi instead, unless
    ``controller.backend`` asked for the compiled tick (then it is a ConfigError).
    """

    code = ErrorCode.INTERNAL_ERROR


class SolverError(WamqpError):
    """The QP solver failed or returned non-finite data."""

    code = ErrorCode.SOLVER_FAILURE


class InvalidGoalError(WamqpError):
    """A goal is malformed, non-finite, or out of the workspace."""

    code = ErrorCode.INVALID_GOAL


class InvalidJointsError(InvalidGoalError):
    """A joint goal has the wrong size, is non-finite or is outside the joint limits."""

    code = ErrorCode.INVALID_JOINTS


class InvalidMessageError(WamqpError):
    """A wire message cannot be parsed or fails validation."""

    code = ErrorCode.INVALID_MESSAGE


class UnsupportedVersionError(InvalidMessageError):
    """A wire message's ``version`` is not the one this wamqp speaks."""

    code = ErrorCode.UNSUPPORTED_VERSION


class UnknownGoalError(WamqpError):
    """A cancel/status request names a goal the daemon does not know (or none runs)."""

    code = ErrorCode.UNKNOWN_GOAL


class BridgeLostError(WamqpError):
    """No fresh state from the bridge: nothing can be executed or planned from."""

    code = ErrorCode.BRIDGE_LOST


class PlanningUnavailableError(WamqpError):
    """A request needs a planner and the daemon has none."""

    code = ErrorCode.PLANNING_UNAVAILABLE


class ClientError(WamqpError):
    """A client of the daemon (``wamqp goal|cancel|status``, the demo) did not get its way."""


class NoAnswerError(ClientError):
    """Nothing answered in time (a query, a wait for the bridge or for a goal's end)."""

    code = ErrorCode.NO_ANSWER


class DaemonUnreachableError(NoAnswerError):
    """No daemon answered a query, or the daemon went away while a goal was followed."""


class RequestError(ClientError):
    """The daemon answered with an error reply: ``code``, ``message``, ``field`` are the
    reply's (``str(err)`` is ``"<code>: <message>"`` as the reply's message names the field)."""

    def __init__(self, code: ErrorCode, message: str, field: str | None = None) -> None:
        super().__init__(message, code=code)
        self.field = field
        self.args = (f"{code.value}: {message}",)

    def __str__(self) -> str:
        return str(self.args[0])


class GoalRejectedError(RequestError):
    """The daemon refused a goal (the reply's ``code`` says why, ``field`` where)."""


class PlanningError(WamqpError):
    """The planner found no jamming-free, collision-free path within its budget."""

    code = ErrorCode.PLANNING_FAILED


class EquilibriumError(ModelError):
    """The static equilibrium did not converge; ``result`` holds the best iterate."""

    code = ErrorCode.EQUILIBRIUM_NOT_CONVERGED

    def __init__(self, message: str, field: str | None = None, result: object = None) -> None:
        super().__init__(message, field)
        self.result = result
