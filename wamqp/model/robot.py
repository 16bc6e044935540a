"""The arms: Pinocchio kinematics of the URDF and the candidate contact capsules.

A scene is planar (``dimension = 2``: everything lives in the task plane, world x–y,
and every joint must keep its links there) or spatial (``dimension = 3``: any chain).
Each configured contact link is a capsule whose segment is the axis of the link's URDF
collision cylinder (URDF has no capsule primitive; the cylinder's radius is the
capsule's). Joint count, number of arms and link names all come from the URDF and the
config — nothing here assumes six joints or two arms. Joints the scene locks
(``robot.locked_joints``: name → position) are removed with
``pinocchio.buildReducedModel`` before anything else sees the model.

Per configuration ``q`` [rad] :meth:`RobotModel.kinematics` returns the capsule
segments in the world and the data to build the translational Jacobian of any point
``c`` rigidly attached to capsule *i*. Pinocchio's WORLD-frame joint Jacobian
``data.J = [v_O; ω]`` gives, per joint column, the spatial velocity at the world
origin, so::

    J_p(c) = S_i ⊙ (v_O,xy + [−c_y; c_x] ω_z)

with ``S_i`` the support mask of capsule *i* (1 for the joints that move it); in 3-D
the same rigid-body transport reads ``J_p(c) = S_i ⊙ (v_O + ω × c) = S_i ⊙ (v_O − [c]× ω)``.
This is the LOCAL_WORLD_ALIGNED Jacobian of the point, computed with one Pinocchio call
for all capsules (tests compare it with ``getFrameJacobian`` and finite differences).
Units: m, rad, m/rad.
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

    Shapes for ``k`` capsules, ``n`` joints and dimension ``d`` (2 or 3): ``seg_a_m``,
    ``seg_b_m`` (k, d); ``jac_lin`` (d, n) world-origin linear rows; ``jac_ang`` the
    angular rows of ``data.J``: (n,) the z row in 2-D, (3, n) in 3-D; ``support``
    (k, n) mask of the joints that move each capsule.
    """

    q_rad: np.ndarray
    seg_a_m: np.ndarray
    seg_b_m: np.ndarray
    jac_lin: np.ndarray
    jac_ang: np.ndarray
    support: np.ndarray

    @property
    def dimension(self) -> int:
        return int(self.seg_a_m.shape[1])

    def point_jacobian(self, capsule_index: np.ndarray, points_m: np.ndarray) -> np.ndarray:
        """Translational Jacobians (m, d, n) of world points on the given capsules."""
        p = np.asarray(points_m)
        w = self.jac_ang
        if w.ndim == 1:
            jac = np.empty((p.shape[0], 2, w.shape[0]))
            jac[:, 0, :] = self.jac_lin[0] - p[:, 1:2] * w
            jac[:, 1, :] = self.jac_lin[1] + p[:, 0:1] * w
        else:
            # v_O + ω × c, component-wise
            jac = np.empty((p.shape[0], 3, w.shape[1]))
            jac[:, 0, :] = self.jac_lin[0] + w[1] * p[:, 2:3] - w[2] * p[:, 1:2]
            jac[:, 1, :] = self.jac_lin[1] + w[2] * p[:, 0:1] - w[0] * p[:, 2:3]
            jac[:, 2, :] = self.jac_lin[2] + w[0] * p[:, 1:2] - w[1] * p[:, 0:1]
        jac *= self.support[np.asarray(capsule_index)][:, None, :]
        return jac


class RobotModel:
    """Pinocchio model of the URDF plus the candidate contact capsules."""

    def __init__(self, urdf_path: str | Path, contact_links: list[str], *,
                 dimension: int = 2, locked_joints: dict[str, float] | None = None,
                 package_dirs: list[str] | None = None) -> None:
        urdf_path = str(urdf_path)
        if dimension not in (2, 3):
            raise ConfigError(f"must be 2 or 3, got {dimension!r}", field="dimension")
        self.dimension = dimension
        model = pin.buildModelFromUrdf(urdf_path)
        if model.nq != model.nv:
            raise ConfigError("only revolute/prismatic joints are supported (nq != nv)",
                              field="robot.urdf")
        dirs = _package_dirs() if package_dirs is None else list(package_dirs)
        try:
            geom = pin.buildGeomFromUrdf(model, urdf_path, pin.GeometryType.COLLISION,
                                         package_dirs=dirs)
        except ValueError as err:  # a mesh the package directories do not resolve
            raise ConfigError(f"collision geometry does not load: {err}",
                              field="robot.urdf") from None
        if locked_joints:
            model, geom = reduce_model(model, geom, locked_joints)
        self.model = model
        self.data = self.model.createData()
        self.locked_joints = dict(locked_joints or {})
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
                "(joints must be revolute about z or prismatic in x–y; a spatial rig "
                "sets dimension = 3)",
                field="dimension",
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
        d = self.dimension
        seg_a = np.matmul(h[:, :d, :], self._p0h[:, :, None])[:, :, 0]
        seg_b = np.matmul(h[:, :d, :], self._p1h[:, :, None])[:, :, 0]
        jac = np.asarray(data.J).reshape(6, model.nv)
        if d == 2:
            return Kinematics(q.copy(), seg_a, seg_b, jac[0:2].copy(), jac[5].copy(),
                              self._support)
        return Kinematics(q.copy(), seg_a, seg_b, jac[0:3].copy(), jac[3:6].copy(),
                          self._support)


def reduce_model(model: pin.Model, geom: pin.GeometryModel,
            locked_joints: dict[str, float]) -> tuple[pin.Model, pin.GeometryModel]:
    """The model with ``locked_joints`` (name → position [rad|m]) fixed at their values."""
    q_ref = pin.neutral(model)
    ids = []
    for name, value in locked_joints.items():
        if not model.existJointName(name):
            raise ConfigError(f"joint {name!r} is not in the URDF",
                              field=f"robot.locked_joints.{name}")
        jid = model.getJointId(name)
        joint = model.joints[jid]
        if joint.nq != 1:
            raise ConfigError(f"joint {name!r} has {joint.nq} coordinates, only 1-DOF "
                              "joints can be locked", field=f"robot.locked_joints.{name}")
        lo, hi = model.lowerPositionLimit[joint.idx_q], model.upperPositionLimit[joint.idx_q]
        if not lo - 1e-12 <= value <= hi + 1e-12:
            raise ConfigError(f"{value} is outside the URDF limits [{lo:.6g}, {hi:.6g}]",
                              field=f"robot.locked_joints.{name}")
        q_ref[joint.idx_q] = value
        ids.append(jid)
    return pin.buildReducedModel(model, geom, sorted(ids), q_ref)


def _package_dirs() -> list[str]:  # RobotModel's parameter shadows the name
    return package_dirs()


def package_dirs() -> list[str]:
    """Where ``package://`` URIs of a URDF resolve: cmeel's ``share`` in site-packages.

    ``example-robot-data`` (a dependency) installs its robots there, as
    ``<site-packages>/cmeel.prefix/share/example-robot-data/robots/...``.
    """
    import site
    import sysconfig

    roots = [sysconfig.get_paths()["purelib"], *site.getsitepackages()]
    out = []
    for root in roots:
        share = Path(root) / "cmeel.prefix" / "share"
        if share.is_dir() and str(share) not in out:
            out.append(str(share))
    return out


def require_planar(cfg) -> None:
    """Refuse a spatial scene (``dimension = 3``) with a :class:`ConfigError` naming
    ``dimension``: for the parts that are planar for now (plants, planner, service)."""
    if int(getattr(cfg, "dimension", 2)) == 3:
        raise ConfigError("spatial scenes (dimension = 3) are not supported here yet: "
                          "the model, `wamqp grasp` and the controller take them, the "
                          "plants, planner and service are planar (issue 11)",
                          field="dimension")


def load_robot(cfg, *, spatial: bool = False) -> RobotModel:
    """Build the robot model of a scene config; a planar scene must have a planar URDF.

    A spatial scene (``dimension = 3``) is refused with a :class:`ConfigError` naming
    ``dimension`` unless the caller says it handles one (``spatial=True``): the plants,
    the planner and the service are planar for now (issue 11), and a clear error beats
    a shape mismatch deep inside them.
    """
    dimension = int(getattr(cfg, "dimension", 2))
    if not spatial:
        require_planar(cfg)
    robot = RobotModel(cfg.urdf_path, list(cfg.contacts.links), dimension=dimension,
                       locked_joints=dict(getattr(cfg.robot, "locked_joints", {}) or {}))
    if dimension == 2:
        robot.check_planar(np.asarray(cfg.grasp.q_init_rad))
    return robot
