"""``wamqp mujoco``: the MuJoCo simulated hardware bridge (a Zenoh client).

Same protocol, options and modes as ``wamqp sim`` (real time at ``sim.rate_hz`` or
``--lockstep``, watchdog, ``--record``), with the plant simulated by MuJoCo
(:class:`wamqp.sim.mujoco_plant.MujocoPlant`, scene generated from the URDF and the
scene config, parameters from its ``[mujoco]`` table). Extra options:
``--no-object`` / ``--no-forces`` (do not publish the object pose / the contact forces,
so the controller integrates and estimates them), ``--stiffness-scale X`` (the
simulated contact stiffness is ``X ×`` the configured one: a model mismatch the
controller does not know of), ``--skin`` (link capsules on tangentially compliant
skins, ``contacts.tangential_stiffness_n_per_m``; stock MuJoCo friction is
tangentially rigid while sticking) and ``--timestep S`` (physics step [s]).

This module only wires the plant into the generic runner
(:func:`wamqp.service.sim_bridge.run_bridge`); it does no maths of its own.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from wamqp.config import SceneConfig, with_section_keys
from wamqp.service.sim_bridge import run_bridge
from wamqp.sim.plant import Plant

PROG = "wamqp mujoco"


def _extra_parser() -> argparse.ArgumentParser:
    """The MuJoCo-only options (parsed before the shared bridge options)."""
    p = argparse.ArgumentParser(prog=PROG, add_help=False)
    p.add_argument("--no-object", action="store_true",
                   help="do not publish the object pose (sim.publish_object = false)")
    p.add_argument("--no-forces", action="store_true",
                   help="do not publish contact forces (sim.publish_forces = false)")
    p.add_argument("--stiffness-scale", type=float, default=None, metavar="X",
                   help="simulated contact stiffness = X × configured (sim.stiffness_scale)")
    p.add_argument("--skin", action="store_true",
                   help="tangentially compliant link skins (contacts.tangential_stiffness_n_per_m)")
    p.add_argument("--timestep", type=float, default=None, metavar="S",
                   help="MuJoCo physics timestep [s] (default: mujoco.timestep_s)")
    return p


def plant_factory(
    no_object: bool = False, no_forces: bool = False, stiffness_scale: float | None = None,
    timestep_s: float | None = None, tangential_skin: bool = False,
) -> Callable[[SceneConfig], Plant]:
    """A ``cfg -> MujocoPlant`` builder with the MuJoCo-only options applied."""

    def make(cfg: SceneConfig) -> Plant:
        from wamqp.sim.mujoco_plant import MujocoPlant

        update: dict[str, object] = {}
        if no_object:
            update["publish_object"] = False
        if no_forces:
            update["publish_forces"] = False
        if stiffness_scale is not None:
            update["stiffness_scale"] = stiffness_scale
        if update:
            cfg = with_section_keys(cfg, "sim", **update)
        return MujocoPlant(cfg, timestep_s=timestep_s, tangential_skin=tangential_skin)

    return make


def main(argv: Sequence[str] | None = None) -> int:
    """``wamqp mujoco``: parse, build the MuJoCo plant, run the bridge until stopped."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in argv):
        _extra_parser().print_help()
        print()
    extra, rest = _extra_parser().parse_known_args(argv)
    for name, v in (("--stiffness-scale", extra.stiffness_scale),
                    ("--timestep", extra.timestep)):
        if v is not None and not (v > 0 and v < float("inf")):
            print(f"{PROG}: {name}: must be a positive number", file=sys.stderr)
            return 2
    make = plant_factory(extra.no_object, extra.no_forces, extra.stiffness_scale,
                         extra.timestep, extra.skin)
    return run_bridge(rest, PROG, __doc__.splitlines()[0], make)


if __name__ == "__main__":
    sys.exit(main())
