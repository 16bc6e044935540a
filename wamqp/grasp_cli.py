"""``wamqp grasp``: find a balanced ``grasp.q_init_rad`` for a scene and write it.

Examples::

    wamqp grasp --config my_scene.toml                      # links that reach, 6 N
    wamqp grasp --config my_scene.toml --links a_link2 a_link3 b_link3 --preload-n 4
    wamqp grasp --config my_scene.toml --out my_scene.grasped.toml

The math is :mod:`wamqp.model.grasp_search`. The copy written by ``--out`` is the
scene file with only ``grasp.q_init_rad`` replaced (tomlkit keeps every comment and
the layout). Exit status 0 on success, 1 when no grasp was found with valid links, 2 on
bad input (an unknown link name, a preload outside the window, a bad option).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tomllib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import tomlkit

from wamqp.config import default_config_path, load_config
from wamqp.exceptions import ConfigError, WamqpError
from wamqp.model.grasp_search import MAX_H_CONDITION, GraspSearch, find_grasp
from wamqp.model.robot import load_robot
from wamqp.model.spatial_grasp import SpatialGraspSearch, find_spatial_grasp

log = logging.getLogger("wamqp.grasp")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wamqp grasp", description=__doc__.split("\n")[0])
    p.add_argument("--config", default=str(default_config_path()), help="scene TOML")
    p.add_argument("--links", nargs="+", default=None, metavar="LINK",
                   help="links that should touch (default: the contacts.links that reach)")
    p.add_argument("--preload-n", type=float, default=None,
                   help="normal force per touching contact [N] (default grasp.force_desired_n)")
    p.add_argument("--preload-tolerance", type=float, default=0.05,
                   help="accepted relative preload error (default 0.05)")
    p.add_argument("--max-starts", type=int, default=24, help="least-squares starts")
    p.add_argument("--seed", type=int, default=0, help="seed of the random starts")
    p.add_argument("--out", default=None, help="write the scene with the new grasp here")
    return p


def write_scene(source: Path, out: Path, q_init_rad: np.ndarray, urdf_path: Path) -> None:
    """Copy ``source`` to ``out`` with ``grasp.q_init_rad`` replaced (layout kept).

    A relative ``robot.urdf`` is rewritten relative to ``out`` when ``out`` lives in
    another directory, so that the copy still finds its URDF.
    """
    doc = tomlkit.parse(source.read_text())
    uri = str(doc.get("robot", {}).get("urdf", "")).startswith("package://")
    if source.resolve().parent != out.resolve().parent and not uri:
        if "robot" not in doc:
            doc["robot"] = tomlkit.table()
        rel = os.path.relpath(urdf_path.resolve(), out.resolve().parent)
        doc["robot"]["urdf"] = rel  # type: ignore[index]
        log.info("robot.urdf rewritten as %s (relative to %s)", rel, out.parent)
    if "grasp" not in doc:
        doc["grasp"] = tomlkit.table()
    values = tomlkit.array()
    values.extend([round(float(v), 8) for v in q_init_rad])
    doc["grasp"]["q_init_rad"] = values  # type: ignore[index]
    text = tomlkit.dumps(doc)
    back = tomllib.loads(text)  # what was written must read back as written
    if not np.allclose(back["grasp"]["q_init_rad"], q_init_rad, atol=1e-8):
        raise ConfigError("did not read back as written", field=str(out))
    out.write_text(text)


def _print_forces(q_init_rad: np.ndarray, names: list[str], forces_n: np.ndarray) -> None:
    """``q_init_rad`` and the touching links' forces (f_n, f_t) or (f_n, f_t1, f_t2)."""
    print(f"q_init_rad = [{', '.join(f'{v:.8f}' for v in q_init_rad)}]")
    cols = ["f_n"] + (["f_t"] if forces_n.shape[1] == 2 else ["f_t1", "f_t2"])
    width = max(12, *(len(n) for n in names))
    print(f"{'link':>{width}} " + " ".join(f"{c + ' [N]':>9}" for c in cols))
    for name, f in zip(names, forces_n, strict=True):
        if f[0] > 0.0:
            print(f"{name:>{width}} " + " ".join(f"{v:9.4f}" for v in f))


def _print(found: GraspSearch, names: list[str]) -> None:
    rep = found.report
    eq = rep.equilibrium
    assert eq is not None
    _print_forces(found.q_init_rad, names, rep.forces_n)
    print(f"object pose (equilibrium) = [{', '.join(f'{v:.6f}' for v in eq.object_pose)}]")
    print(f"equilibrium residual = {rep.residual_n:.3g} N, |G f + w_ext| = "
          f"{rep.balance_n:.3g} N, cond(S H S) = {rep.h_condition:.3g} "
          f"(limit {MAX_H_CONDITION:.0e}; cond(H) in SI units {rep.h_condition_si:.3g})")
    print(f"preload {found.preload_n} N, largest error {found.preload_error_n:.3g} N; "
          f"{found.starts} start(s), {found.evaluations} residual evaluations")


def _print_spatial(found: SpatialGraspSearch, names: list[str]) -> None:
    rep = found.report
    eq = rep.equilibrium
    assert eq is not None
    _print_forces(found.q_init_rad, names, rep.forces_n)
    print(f"object position (equilibrium, under its weight) = "
          f"[{', '.join(f'{v:.6f}' for v in eq.position_m)}] m")
    print(f"equilibrium residual = {rep.residual_n:.3g} N, cond(S H S) = "
          f"{rep.h_condition:.3g} (limit {MAX_H_CONDITION:.0e}; SI {rep.h_condition_si:.3g}), "
          f"friction pyramid use {rep.friction_use:.2f} (≤ 1)")
    print(f"squeeze-free object directions = {rep.free_directions} of 6 (every touching "
          "link sticking)")
    print(f"preload {found.preload_n} N; {found.starts} start(s), {found.evaluations} "
          "residual evaluations")


def _spatial(args: argparse.Namespace, path: Path, cfg, robot) -> int:
    """``wamqp grasp`` on a spatial scene (:func:`find_spatial_grasp`)."""
    log.info("spatial scene %s: %d joints, %d candidate links, %s at %s", path,
             robot.n_joints, robot.n_capsules, cfg.object.shape, cfg.object.pose_init)
    try:
        found = find_spatial_grasp(cfg, robot, args.links, preload_n=args.preload_n,
                                   max_starts=args.max_starts, seed=args.seed,
                                   links_field="--links" if args.links else "contacts.links")
    except ConfigError as err:
        print(f"wamqp grasp: {err}", file=sys.stderr)
        return 1 if err.field in ("--links", "contacts.links") else 2
    _print_spatial(found, robot.link_names)
    return _write(args, path, found.q_init_rad, cfg.urdf_path)


def _write(args: argparse.Namespace, path: Path, q_init_rad: np.ndarray, urdf: Path) -> int:
    """``--out``: write the scene copy and load it (it must pass the load-time check)."""
    if args.out:
        out = Path(args.out)
        try:
            write_scene(path, out, q_init_rad, urdf)
            load_config(out)  # the copy passes the load-time check
        except (OSError, WamqpError) as err:
            print(f"wamqp grasp: {err}", file=sys.stderr)
            return 2
        log.info("wrote %s (grasp.q_init_rad replaced, the rest kept)", out)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    path = Path(args.config)
    try:
        if args.max_starts < 1:
            raise WamqpError("must be at least 1", field="--max-starts")
        if not (np.isfinite(args.preload_tolerance) and args.preload_tolerance > 0):
            raise WamqpError("must be a positive fraction", field="--preload-tolerance")
        cfg = load_config(path, check_grasp=False)
        robot = load_robot(cfg, spatial=True)
        unknown = [n for n in args.links or [] if n not in robot.link_names]
        if unknown:  # a typo is bad input (2), not a search that found nothing (1)
            raise WamqpError(f"{', '.join(map(repr, unknown))} not in contacts.links "
                             f"({', '.join(robot.link_names)})", field="--links")
        if cfg.dimension == 3:
            return _spatial(args, path, cfg, robot)
        log.info("scene %s: %d joints, %d candidate links, disc R = %g m at %s", path,
                 robot.n_joints, robot.n_capsules, cfg.object.radius_m, cfg.object.pose_init)
        found = find_grasp(cfg, robot, args.links, preload_n=args.preload_n,
                           preload_tolerance=args.preload_tolerance,
                           max_starts=args.max_starts, seed=args.seed,
                           links_field="--links" if args.links else "contacts.links")
    except ConfigError as err:
        print(f"wamqp grasp: {err}", file=sys.stderr)
        return 1 if err.field in ("--links", "contacts.links") else 2
    except WamqpError as err:
        print(f"wamqp grasp: {err}", file=sys.stderr)
        return 2
    _print(found, robot.link_names)
    return _write(args, path, found.q_init_rad, cfg.urdf_path)


if __name__ == "__main__":
    sys.exit(main())
