"""The graph's parameter vector: the scene's numbers every tick-graph stage takes.

Each stage of the tick (:mod:`wamqp.control.stages`) has an input ``params``, one flat
vector of the scene's numbers — stiffnesses [N/m, N·m/rad], friction, ``dt`` [s], the
force window [N], weights, gains, limits [rad, rad/s] — whose named pieces
:func:`parameter_layout` lays out; :func:`wamqp.control.stages.parameter_values` fills it
from a :class:`~wamqp.config.SceneConfig`. Since the numbers are inputs, not constants,
the generated C depends only on the robot and the field: another stiffness, rate or
window of the same robot needs no new build.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Layout:
    """Offsets of the named pieces of one flat vector (numpy order, matrices row-major)."""

    slices: dict[str, slice]
    shapes: dict[str, tuple[int, ...]]
    size: int

    @classmethod
    def of(cls, pieces: list[tuple[str, tuple[int, ...]]]) -> Layout:
        slices, shapes, off = {}, {}, 0
        for name, shape in pieces:
            size = int(np.prod(shape)) if shape else 1
            slices[name] = slice(off, off + size)
            shapes[name] = shape
            off += size
        return cls(slices, shapes, off)

    def view(self, buf: np.ndarray, name: str) -> np.ndarray:
        """The piece ``name`` of ``buf`` as a numpy view of its shape."""
        return buf[self.slices[name]].reshape(self.shapes[name] or (1,))


def parameter_layout(n: int, dimension: int = 2) -> Layout:
    """The scene's numbers, an input of every stage (so one build serves every scene of
    the same robot and field: another stiffness, rate or window needs no new C).

    ``R_obj`` is the disc's radius in the plane and the object's characteristic length
    ``ℓ`` in 3-D; ``w_ext`` and ``twist_max`` have the twist's size (3 or 6); in 3-D
    ``w_ext`` includes the object's weight."""
    w = 3 if dimension == 2 else 6
    return Layout.of([
        ("kn", ()), ("kt", ()), ("mu", ()), ("kth", (n,)), ("R_obj", ()), ("w_ext", (w,)),
        ("hysteresis", ()), ("dt", ()), ("force_min", ()), ("force_max", ()),
        ("force_desired", ()), ("mu_safe", ()), ("vc", ()), ("twist_max", (w,)),
        ("decay", ()), ("beta", ()), ("wf", ()), ("eps_v", ()), ("slack_f", ()),
        ("slack_V", ()), ("squeeze_w", ()), ("gain", ()), ("pinv_damping", ()),
        ("rho_low", ()), ("rho_high", ()), ("v_max", (n,)), ("q_min", (n,)),
        ("q_max", (n,)), ("effort_inertia", ()), ("slip_min", ()), ("id_on", ()),
        ("id_forgetting", ()), ("id_weight", ()), ("id_bounds", (2,)), ("id_pooled", ()),
        ("pending_decay", ()), ("effort_sliding", ()),
        ("id_blind", ()), ("idt_on", ()), ("idt_hi", ()), ("pending_rigid", ()),
        ("lag_on", ()), ("lag_ticks", ()), ("lag_fixed", ()), ("lag_alpha", ()),
        ("lag_ramp", ()), ("lag_forget", ()), ("lag_low", ()),
        ("lag_high", ()), ("lag_cone", ()), ("lag_reg", ()),
        ("accel_max", ()), ("accel_release", ()), ("force_rate", ()), ("keep_n", ()),
        ("boost_dist", ()), ("boost_max", ()), ("margin_est", ())])
