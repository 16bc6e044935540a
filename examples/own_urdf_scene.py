"""Your own robot: write a URDF and a scene TOML, load them, and see what the loader checks.

The URDF here is generated: two planar 3R arms (revolute about z) whose links are
capsules, i.e. URDF collision cylinders along the link (what wamqp reads as contact
candidates). The scene names the contact links, the object and the initial grasp.
``wamqp.load_config`` validates every key and cross-checks the URDF; then the settled
grasp gives the squeeze-free direction and a reachable object goal. Finally, three
broken scenes show the errors, each naming the key at fault.

    python examples/own_urdf_scene.py [--dir DIR]     # DIR: where to write (default: temp)
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

import wamqp

#: per arm: base x [m] and link lengths [m]; capsule radius [m]
ARMS = {"left": -0.25, "right": 0.25}
LENGTHS_M = (0.25, 0.20, 0.15)
CAPSULE_RADIUS_M = 0.02


def arm_urdf(prefix: str, base_x_m: float) -> str:
    """One planar 3R arm: joints about z, each link a capsule along +x."""
    parts, parent, offset_m = [], "world", base_x_m
    for i, length in enumerate(LENGTHS_M, start=1):
        link = f"{prefix}_link{i}"
        parts.append(f"""
  <joint name="{prefix}_joint{i}" type="revolute">
    <parent link="{parent}"/><child link="{link}"/>
    <origin xyz="{offset_m} 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.0" upper="3.0" effort="30.0" velocity="1.0"/>
  </joint>
  <link name="{link}">
    <inertial><origin xyz="{length / 2} 0 0"/><mass value="1"/>
      <inertia ixx="1e-4" iyy="1e-3" izz="1e-3" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="{length / 2} 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="{CAPSULE_RADIUS_M}" length="{length}"/></geometry></collision>
  </link>""")
        parent, offset_m = link, length
    return "".join(parts)


def write_scene(directory: Path, **overrides: str) -> Path:
    """``my_arms.urdf`` + ``my_scene.toml`` in ``directory``; ``overrides`` replace TOML lines."""
    urdf = '<?xml version="1.0"?>\n<robot name="my_arms">\n  <link name="world"/>'
    urdf += "".join(arm_urdf(p, x) for p, x in ARMS.items()) + "\n</robot>\n"
    (directory / "my_arms.urdf").write_text(urdf)
    links = [f"{p}_link{i}" for p in ARMS for i in (1, 2, 3)]
    lines = {
        "robot": '[robot]\nname = "my_arms"\nurdf = "my_arms.urdf"\nvelocity_max_rad_s = 0.5',
        "object": "[object]\nradius_m = 0.12\npose_init = [0.0, 0.30, 0.0]",
        "contacts": f"[contacts]\nlinks = {links!r}".replace("'", '"'),
        "grasp": "[grasp]\nq_init_rad = [0.58241731, 1.72296603, -1.30899694, "
                 "2.55917534, -1.72296603, 1.30899694]",
    }
    lines.update(overrides)
    path = directory / "my_scene.toml"
    path.write_text("\n\n".join(lines.values()) + "\n")
    return path


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dir", type=Path, default=None, help="write the files here")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        directory = args.dir or Path(tmp)
        directory.mkdir(parents=True, exist_ok=True)
        cfg = wamqp.load_config(write_scene(directory))
        print(f"loaded {cfg.urdf_path.name}: robot {cfg.robot.name!r}, "
              f"{len(cfg.grasp.q_init_rad)} joints, contact links {cfg.contacts.links}")
        settled = wamqp.reachable_object_goal(cfg, distance_m=0.0).object_pose
        direction = wamqp.free_direction(cfg)
        goal = wamqp.reachable_object_goal(cfg, distance_m=0.02)
        print(f"settled object pose [m, m, rad]: {np.round(settled, 4).tolist()}")
        print(f"squeeze-free direction (vx, vy, ω): {np.round(direction, 3).tolist()}")
        print(f"object goal 2 cm along it: {np.round(goal.object_pose, 4).tolist()}")

        broken = {
            "a contact link the URDF lacks": {
                "contacts": '[contacts]\nlinks = ["left_link2", "left_link9"]'},
            "a velocity limit above the URDF's": {
                "robot": '[robot]\nname = "my_arms"\nurdf = "my_arms.urdf"\n'
                         "velocity_max_rad_s = 2.0"},
            "a grasp with the wrong number of joints": {
                "grasp": "[grasp]\nq_init_rad = [0.5, 1.7, -1.3]"},
        }
        for what, override in broken.items():
            try:
                wamqp.load_config(write_scene(directory, **override))
            except wamqp.ConfigError as err:
                print(f"check: {what} -> ConfigError at {err.field!r}: {err}")
            else:
                print(f"check: {what} was NOT rejected")
                return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
