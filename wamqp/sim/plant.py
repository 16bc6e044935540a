"""The plant interface: what a simulated (or real) plant offers the loops that drive it.

One protocol for the offline loop (:func:`wamqp.sim.rollout.rollout`) and the Zenoh
bridge (:class:`wamqp.service.bridge.BridgeRunner`).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from wamqp.control.types import RobotState


@runtime_checkable
class Plant(Protocol):
    """A plant stepped by joint velocities [rad/s] over ``dt_s`` [s] and measured.

    ``measure`` returns what sensors would report (the controller's input);
    ``stop_joints`` zeroes the joint velocities (a bridge's watchdog); ``reset``
    returns to the initial configuration.
    """

    link_names: list[str]

    @property
    def n_joints(self) -> int: ...
    def reset(self) -> None: ...
    def step(self, dq_cmd_rad_s: np.ndarray, dt_s: float) -> object: ...
    def stop_joints(self) -> None: ...
    def measure(self, stamp_s: float, seq: int = 0) -> RobotState: ...


@runtime_checkable
class TruthPlant(Plant, Protocol):
    """A :class:`Plant` that can also tell its *true* state (a simulator can, a real
    robot cannot): joint angles [rad], object pose ``(x, y, θ)`` [m, m, rad] (spatial:
    ``(x, y, z, qx, qy, qz, qw)``) and the contact forces ``(f_n, f_t)`` (spatial:
    ``(f_n, f_t1, f_t2)``) [N] per link, for logs that must not show estimates."""

    def true_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...
