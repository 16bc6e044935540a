"""Names kept for callers of the former compiled-map module (daemon factories, scripts).

The compiled tick is now the only tick: :class:`wamqp.control.controller.Controller`
(see :mod:`wamqp.control.stages` for the math and :mod:`wamqp.control.native` for the
C build). ``FastController`` is that class.
"""

from __future__ import annotations

from wamqp.config import SceneConfig
from wamqp.control.controller import Controller
from wamqp.control.native import build_library, default_cache_dir, find_compiler
from wamqp.control.stages import CompileError

FastController = Controller

__all__ = ["CompileError", "FastController", "build_library", "default_cache_dir",
           "fast_daqp_controller", "fast_proxqp_controller", "find_compiler"]


def fast_daqp_controller(cfg: SceneConfig) -> Controller:
    """``wamqp daemon --controller-factory wamqp.control.fast_tick:fast_daqp_controller``.

    The generated tick with its in-graph DAQP solve first.
    """
    return Controller(cfg, qp_solver="daqp")


def fast_proxqp_controller(cfg: SceneConfig) -> Controller:
    """The generated tick with the ProxSuite binding as its QP solver (DAQP as fallback)."""
    return Controller(cfg, qp_solver="proxqp")
