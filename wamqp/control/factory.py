"""The configured controller: compiled tick when it can be had, the numpy tick otherwise.

``controller.backend`` picks the implementation — ``casadi`` (the compiled model map of
:mod:`wamqp.control.fast_tick`, needs a C compiler), ``numpy`` (:class:`Controller`),
or ``auto`` (compiled if a compiler is found, else numpy, with a log line saying so) —
and ``controller.qp_solver`` the QP solver tried first. Both give the same commands
(``tests/test_compiled.py``); docs/performance.md measures them.
"""

from __future__ import annotations

import logging

from wamqp.config import SceneConfig
from wamqp.control.controller import Controller
from wamqp.exceptions import ConfigError
from wamqp.model.robot import RobotModel

log = logging.getLogger("wamqp.controller")

BACKENDS = ("auto", "numpy", "casadi")


def make_controller(cfg: SceneConfig, robot: RobotModel | None = None,
                    field: str | None = None, backend: str | None = None,
                    qp_solver: str | None = None) -> Controller:
    """A controller for ``cfg``; ``field``/``backend``/``qp_solver`` override the config.

    A name that is not one of the known ones is a :class:`ConfigError` naming the
    config key (``controller.field``, ``controller.backend``, ``controller.qp_solver``).
    """
    backend = backend or cfg.controller.backend
    if backend not in BACKENDS:
        raise ConfigError(f"must be one of {BACKENDS}, got {backend!r}",
                          field="controller.backend")
    if backend == "numpy":
        ctrl = Controller(cfg, robot=robot, field=field, qp_solver=qp_solver)
    else:
        from wamqp.control.fast_tick import FastController

        ctrl = FastController(cfg, robot=robot, field=field, qp_solver=qp_solver)
        if not ctrl.compiled:
            if backend == "casadi":
                raise ConfigError(f"compiled tick unavailable: {ctrl.compile_error}",
                                  field="controller.backend")
            log.warning("compiled tick unavailable (%s); using the numpy tick",
                        ctrl.compile_error)
    return ctrl
