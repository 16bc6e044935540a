"""The configured controller (what the daemon runs).

``controller.backend`` picks how the one tick graph is evaluated — ``casadi``
(generated C, needs a C compiler; a build failure is a :class:`ConfigError`),
``numpy`` (CasADi's own evaluation of the same graph, no compiler), or ``auto``
(generated C when a compiler works, else CasADi's evaluation, with a log line saying
so) — and ``controller.qp_solver`` the QP solver tried first. docs/performance.md
measures them.
"""

from __future__ import annotations

from wamqp.config import SceneConfig
from wamqp.control.controller import BACKENDS, Controller
from wamqp.model.robot import RobotModel

__all__ = ["BACKENDS", "make_controller"]


def make_controller(cfg: SceneConfig, robot: RobotModel | None = None,
                    field: str | None = None, backend: str | None = None,
                    qp_solver: str | None = None) -> Controller:
    """A controller for ``cfg``; ``field``/``backend``/``qp_solver`` override the config.

    A name that is not one of the known ones is a :class:`ConfigError` naming the
    config key (``controller.field``, ``controller.backend``, ``controller.qp_solver``).
    """
    return Controller(cfg, robot=robot, field=field, qp_solver=qp_solver, backend=backend)
