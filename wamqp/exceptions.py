"""One exception hierarchy for the whole package.

Every error a user can trigger (bad config, bad message, bad goal) is a
:class:`WamqpError`; ``field`` names the offending key so that error replies and
CLI messages can point at it.
"""

from __future__ import annotations


class WamqpError(Exception):
    """Base class of every error raised on purpose by wamqp."""

    code: str = "error"

    def __init__(self, message: str, field: str | None = None) -> None:
        self.field = field
        super().__init__(f"{field}: {message}" if field else message)


class ConfigError(WamqpError):
    """The scene/robot configuration is invalid or contradicts the URDF."""

    code = "invalid_config"


class ModelError(WamqpError):
    """The kinematic/contact model cannot be evaluated (e.g. wrong state size)."""

    code = "model_error"


class GraspRankError(ModelError):
    """``H = G K Gᵀ`` is rank-deficient: the object's motion is indeterminate."""

    code = "grasp_rank_deficient"


class SolverError(WamqpError):
    """The QP solver failed or returned non-finite data."""

    code = "solver_failure"


class InvalidGoalError(WamqpError):
    """A goal is malformed, non-finite, or out of the workspace."""

    code = "invalid_goal"


class InvalidMessageError(WamqpError):
    """A wire message cannot be parsed or fails validation."""

    code = "invalid_message"


class PlanningError(WamqpError):
    """The planner found no jamming-free, collision-free path within its budget."""

    code = "planning_failed"


class EquilibriumError(ModelError):
    """The static equilibrium did not converge; ``result`` holds the best iterate."""

    code = "equilibrium_not_converged"

    def __init__(self, message: str, field: str | None = None, result: object = None) -> None:
        super().__init__(message, field)
        self.result = result
