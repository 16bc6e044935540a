"""Capsule–primitive contact geometry: closed forms against coal, accuracy and time.

    PYTHONPATH=$PWD python tools/bench_primitives.py [--capsules 8] [--repeats 2000]

For each primitive (sphere, box, cylinder) draws random capsule poses near the object
(segment axis outside it, so the penetration is the capsule's true one), computes the
geometry of all capsules with :func:`capsule_primitive_geometry` (closed forms,
vectorised) and with :class:`CoalGeometry` (one coal distance query per capsule), and
prints the worst disagreement in penetration [m] and normal, the error of each against
a dense sampling of the segment (20 001 points), and the time per call of all
capsules [µs] (median of ``--repeats``). Times depend on the machine: docs/scenes.md
names the one that gave its figures.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pinocchio as pin

from wamqp.model.primitives import (
    CoalGeometry,
    Primitive,
    capsule_primitive_geometry,
    signed_distance,
)

PRIMITIVES = (
    Primitive("sphere", radius_m=0.15),
    Primitive("box", half_extents_m=(0.20, 0.15, 0.15)),
    Primitive("cylinder", radius_m=0.12, half_length_m=0.20),
)


def _poses(prim: Primitive, count: int, rng: np.random.Generator):
    """``count`` capsule sets whose axes stay outside the object."""
    while True:
        a = rng.uniform(-0.4, 0.4, (count, 3))
        b = a + rng.normal(size=(count, 3)) * 0.2
        R, p = pin.exp3(rng.normal(size=3)), rng.normal(size=3) * 0.1
        geo = capsule_primitive_geometry(a + p, b + p, np.full(count, 0.06), prim, p, R)
        if np.all(geo.penetration_m < 0.06):
            return a + p, b + p, p, R


def _median_us(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e6 * float(np.median(times))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--capsules", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    k = args.capsules
    radius = np.full(k, 0.06)
    print(f"{k} capsules, median of {args.repeats} calls")
    print(f"{'shape':9s} {'closed µs':>10s} {'coal µs':>8s} {'|Δδ| m':>9s} "
          f"{'closed err m':>12s} {'coal err m':>10s} {'|Δn|':>8s}")
    for prim in PRIMITIVES:
        worst = np.zeros(4)
        for _ in range(20):
            a, b, p, R = _poses(prim, k, rng)
            coal_geo = CoalGeometry(prim, radius, np.linalg.norm(b - a, axis=1))
            mine = capsule_primitive_geometry(a, b, radius, prim, p, R)
            theirs = coal_geo(a, b, p, R)
            t = np.linspace(0.0, 1.0, 20001)
            al, bl = (a - p) @ R, (b - p) @ R
            dense = radius - signed_distance(
                prim, al[:, None, :] + t[None, :, None] * (bl - al)[:, None, :])[0].min(1)
            worst = np.maximum(worst, [
                np.abs(mine.penetration_m - theirs.penetration_m).max(),
                np.abs(mine.penetration_m - dense).max(),
                np.abs(theirs.penetration_m - dense).max(),
                np.abs(mine.normal - theirs.normal).max()])
        t_mine = _median_us(lambda: capsule_primitive_geometry(a, b, radius, prim, p, R),  # noqa: B023
                            args.repeats)
        t_coal = _median_us(lambda: coal_geo(a, b, p, R), args.repeats)  # noqa: B023
        print(f"{prim.shape:9s} {t_mine:10.1f} {t_coal:8.1f} {worst[0]:9.1e} "
              f"{worst[1]:12.1e} {worst[2]:10.1e} {worst[3]:8.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
