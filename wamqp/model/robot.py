"""The arms: Pinocchio kinematics of the URDF and the candidate contact capsules.

Everything is planar in the task plane (world x–y): each configured contact link is
a capsule whose segment is the axis of the link's URDF collision cylinder (URDF has
no capsule primitive; the cylinder's radius is the capsule's). Joint count, number of
arms and link names all come from the URDF and the config — nothing here assumes
six joints or two arms.

Per configuration ``q`` [rad] :meth:`RobotModel.kinematics` returns the capsule
segments in the world and the data to build the translational Jacobian of any point
``c`` rigidly attached to capsule *i*. Pinocchio's WORLD-frame joint Jacobian
``data.J = [v_O; ω]`` gives, per joint column, the spatial velocity at the world
origin, so::

    J_p(c) = S_i ⊙ (v_O,xy + [−c_y; c_x] ω_z)

with ``S_i`` the support mask of capsule *i* (1 for the joints that move it). This is
the same as the LOCAL_WORLD_ALIGNED Jacobian of the point, computed with one
Pinocchio call for all capsules. Units: m, rad, m/rad.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from wamqp.exceptions import ConfigError, ModelError


@dataclass(frozen=True)
class Capsule:
    """A candidate contact link: segment ``p0→p1`` in its parent joint frame [m]."""

    link: str
    joint_id: int
    p0_local_m: np.ndarray
    p1_local_m: np.ndarray
    radius_m: float


@dataclass
class Kinematics:
    """Capsule geometry and Jacobian data at one configuration.

    Shapes for ``k`` capsules and ``n`` joints: ``seg_a_m``, ``seg_b_m`` (k, 2);
    ``jac_lin`` (2, n) world-origin linear rows, ``jac_ang`` (n,) angular-z row of
    ``data.J``; ``support`` (k, n) mask of the joints that move each capsule.
    """

    q_rad: np.ndarray
    seg_a_m: np.ndarray
    seg_b_m: np.ndarray
    jac_lin: np.ndarray
    jac_ang: np.ndarray
    support: np.ndarray

    def point_jacobian(self, capsule_index: np.ndarray, points_m: np.ndarray) -> np.ndarray:
        """Translational Jacobians (m, 2, n) of world points on the given capsules."""
        p = np.asarray(points_m)
        w = self.jac_ang
        jac = np.empty((p.shape[0], 2, w.shape[0]))
        jac[:, 0, :] = self.jac_lin[0] - p[:, 1:2] * w
        jac[:, 1, :] = self.jac_lin[1] + p[:, 0:1] * w
        jac *= self.support[np.asarray(capsule_index)][:, None, :]
        return jac


class RobotModel:
    """Pinocchio model of the URDF plus the candidate contact capsules."""

    def __init__(self, urdf_path: str | Path, contact_links: list[str]) -> None:
        urdf_path = str(urdf_path)
        self.model = pin.buildModelFromUrdf(urdf_path)
        self.data = self.model.createData()
        if self.model.nq != self.model.nv:
            raise ConfigError("only revolute/prismatic joints are supported (nq != nv)",
                              field="robot.urdf")
        geom = pin.buildGeomFromUrdf(self.model, urdf_path, pin.GeometryType.COLLISION)
        frame_of = {f.name: i for i, f in enumerate(self.model.frames)}
        by_frame: dict[int, pin.GeometryObject] = {}
        for obj in geom.geometryObjects:
            by_frame.setdefault(obj.parentFrame, obj)
        capsules = []
        for i, link in enumerate(contact_links):
            if link not in frame_of:
                raise ConfigError(f"link {link!r} is not in the URDF", field=f"contacts.links.{i}")
            obj = by_frame.get(frame_of[link])
            if obj is None or not hasattr(obj.geometry, "halfLength"):
                raise ConfigError(
                    f"link {link!r} has no collision cylinder to use as a capsule",
                    field=f"contacts.links.{i}",
                )
            half = float(obj.geometry.halfLength)
            place = obj.placement  # relative to the parent joint frame
            p0 = place.act(np.array([0.0, 0.0, -half]))
            p1 = place.act(np.array([0.0, 0.0, half]))
            capsules.append(Capsule(link, int(obj.parentJoint), p0, p1, float(obj.geometry.radius)))
        self.capsules: tuple[Capsule, ...] = tuple(capsules)
        self.link_names = [c.link for c in capsules]
        self._joint_ids = np.array([c.joint_id for c in capsules])
        self._unique_joints = sorted(set(self._joint_ids.tolist()))
        self._capsule_slot = np.array([self._unique_joints.index(j) for j in self._joint_ids])
        self._p0 = np.array([c.p0_local_m for c in capsules])
        self._p1 = np.array([c.p1_local_m for c in capsules])
        support = np.zeros((len(capsules), self.model.nv))
        for i, jid in enumerate(self._joint_ids.tolist()):
            for sj in self.model.supports[jid]:
                if sj > 0:
                    j = self.model.joints[sj]
                    support[i, j.idx_v : j.idx_v + j.nv] = 1.0
        self._support = support
        # Homogeneous joint placements, filled per call; endpoints in homogeneous form.
        self._homog = np.empty((len(self._unique_joints), 4, 4))
        self._p0h = np.hstack([self._p0, np.ones((len(capsules), 1))])
        self._p1h = np.hstack([self._p1, np.ones((len(capsules), 1))])
        self.radius_m = np.array([c.radius_m for c in capsules])
        self.joint_names = [self.model.names[j] for j in range(1, self.model.njoints)]
        self.q_min_rad = np.array(self.model.lowerPositionLimit, dtype=float)
        self.q_max_rad = np.array(self.model.upperPositionLimit, dtype=float)
        self.velocity_max_rad_s = np.array(self.model.velocityLimit, dtype=float)
        self.effort_max_nm = np.array(self.model.effortLimit, dtype=float)

    @property
    def n_joints(self) -> int:
        return int(self.model.nq)

    @property
    def n_capsules(self) -> int:
        return len(self.capsules)

    def check_planar(self, q_rad: np.ndarray) -> None:
        """Raise unless every joint moves its links in the world x–y plane only."""
        self.kinematics(q_rad)
        jac = np.asarray(self.data.J).reshape(6, self.model.nv)  # 1-D when nv == 1
        off_plane = np.abs(jac[2:5]).max(axis=0)
        bad = np.nonzero(off_plane > 1e-9)[0]
        if bad.size:
            raise ConfigError(
                f"joint {self.joint_names[bad[0]]!r} moves out of the task plane "
                "(joints must be revolute about z or prismatic in x–y)",
                field="robot.urdf",
            )

    def kinematics(self, q_rad: np.ndarray) -> Kinematics:
        """Forward kinematics and joint Jacobians of the capsules' parent joints."""
        q = np.asarray(q_rad, dtype=float)
        if q.shape != (self.model.nq,):
            raise ModelError(f"expected {self.model.nq} joint positions, got {q.shape}",
                             field="q")
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        oMi = data.oMi
        homog = self._homog
        for u, jid in enumerate(self._unique_joints):
            homog[u] = oMi[jid].homogeneous
        h = homog[self._capsule_slot]
        seg_a = np.matmul(h[:, :2, :], self._p0h[:, :, None])[:, :, 0]
        seg_b = np.matmul(h[:, :2, :], self._p1h[:, :, None])[:, :, 0]
        jac = np.asarray(data.J).reshape(6, model.nv)
        return Kinematics(q.copy(), seg_a, seg_b, jac[0:2].copy(), jac[5].copy(), self._support)


def load_robot(cfg) -> RobotModel:
    """Build the robot model of a scene config and check it is planar."""
    robot = RobotModel(cfg.urdf_path, list(cfg.contacts.links))
    robot.check_planar(np.asarray(cfg.grasp.q_init_rad))
    return robot
