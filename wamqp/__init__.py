"""wamqp — jamming-aware whole-arm manipulation control.

Layers, each a subpackage:

- :mod:`wamqp.model`    robot (Pinocchio), object, contacts, grasp maps (G, J, K, M, F)
- :mod:`wamqp.field`    Lyapunov function and the naive / perturbed velocity fields
- :mod:`wamqp.control`  the per-tick QP and the :class:`~wamqp.control.controller.Controller`
- :mod:`wamqp.sim`      quasi-static integrator (and the MuJoCo scene)
- :mod:`wamqp.planner`  closed-loop sampling-based waypoint generator
- :mod:`wamqp.service`  Zenoh daemon, bridges and wire protocol
"""

from wamqp.exceptions import WamqpError

__all__ = ["WamqpError"]
__version__ = "0.1.0"
