"""A synthetic spatial rig for the 3-D tests: six 2-joint fingers around the origin.

Finger *c* approaches along ``−u_c`` (``u_c`` = ±x, ±y, ±z): a revolute joint at
``0.4 u_c`` swings it about ``w_c``, a prismatic joint slides it in along ``−u_c``, and
its link is a capsule (radius 0.02 m, length 0.10 m) along ``u_c × w_c``. With the
prismatic joint at ``s`` the capsule's axis is ``0.4 − s`` from the origin.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wamqp.model.robot import RobotModel

FINGERS = [  # (u, w, rpy turning the cylinder's z onto u × w)
    ((1, 0, 0), (0, 1, 0), (0, 0, 0)),
    ((-1, 0, 0), (0, 1, 0), (0, 0, 0)),
    ((0, 1, 0), (0, 0, 1), (0, 1.5707963267948966, 0)),
    ((0, -1, 0), (0, 0, 1), (0, 1.5707963267948966, 0)),
    ((0, 0, 1), (1, 0, 0), (-1.5707963267948966, 0, 0)),
    ((0, 0, -1), (1, 0, 0), (-1.5707963267948966, 0, 0)),
]
CAPSULE_RADIUS_M = 0.02
LINKS = [f"f{c}_tip" for c in range(len(FINGERS))]


def _v(x) -> str:
    return " ".join(f"{float(a):.16g}" for a in x)


def write_rig(path: Path) -> Path:
    parts = ['<robot name="fingers"><link name="world"/>']
    for c, (u, w, rpy) in enumerate(FINGERS):
        base = 0.4 * np.asarray(u, dtype=float)
        parts.append(f"""
 <link name="f{c}_swing"/>
 <joint name="f{c}_rev" type="revolute"><parent link="world"/><child link="f{c}_swing"/>
  <origin xyz="{_v(base)}"/><axis xyz="{_v(w)}"/>
  <limit lower="-1" upper="1" effort="10" velocity="1"/></joint>
 <link name="f{c}_tip"><collision><origin rpy="{_v(rpy)}"/>
  <geometry><cylinder radius="{CAPSULE_RADIUS_M}" length="0.1"/></geometry></collision></link>
 <joint name="f{c}_slide" type="prismatic"><parent link="f{c}_swing"/>
  <child link="f{c}_tip"/><axis xyz="{_v(-np.asarray(u))}"/>
  <limit lower="0" upper="0.35" effort="10" velocity="1"/></joint>""")
    parts.append("</robot>")
    path.write_text("".join(parts))
    return path


def finger_rig(tmp_dir: Path) -> RobotModel:
    return RobotModel(write_rig(tmp_dir / "fingers.urdf"), LINKS, dimension=3)


def closing_q(gap_m: float, rng: np.random.Generator | None = None,
              swing_rad: float = 0.0) -> np.ndarray:
    """Joint vector putting every capsule axis ``gap_m`` from the origin (swing 0), or
    small random swings when ``rng`` is given."""
    q = np.zeros(2 * len(FINGERS))
    q[1::2] = 0.4 - gap_m
    if rng is not None:
        q[0::2] = rng.uniform(-swing_rad, swing_rad, len(FINGERS))
    return q
