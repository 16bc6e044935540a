"""MuJoCo scene (MJCF) generated from the URDF and the scene config — no second model.

The kinematic chain, the inertias and the link capsules are read from the URDF through
Pinocchio (``pin.buildModelFromUrdf`` and ``pin.buildGeomFromUrdf(..., COLLISION)``), so
the MuJoCo plant and the controller's model cannot drift apart:

- every Pinocchio joint ``j`` becomes a MuJoCo body whose frame *is* the joint frame:
  ``pos/quat = model.jointPlacements[j]`` (relative to the parent joint frame), one hinge
  (revolute) or slide (prismatic) joint along the joint's local axis, with the URDF
  position range, and the body's inertial from ``model.inertias[j]``;
- every collision cylinder (radius ``r``, half length ``h``, placement ``oMg`` relative to
  its parent joint) becomes a capsule of the same radius whose segment is the cylinder
  axis: ``fromto = oMg·(0, 0, −h), oMg·(0, 0, +h)`` (the URDF's convention: capsules are
  written as cylinders, see ``config/default.urdf``); spheres and capsules pass through;
- the object is a disc: a cylinder geom (radius ``cfg.object.radius_m``, axis z, half
  height ``≥ 1.5 ×`` the largest link radius so that the capsules touch its side wall,
  never its rim) on three joints ``slide x, slide y, hinge z``, so ``qpos = (x, y, θ)``;
- gravity is off in a planar scene (the task plane is horizontal), and the only
  contacts are explicit
  ``<pair>`` elements between each candidate link's capsules and the disc (every geom has
  ``contype = conaffinity = 0``): arms do not collide with each other;
- every joint is driven by an affine (``general``) actuator that is a PD servo,
  ``τ = clamp(k_p (u − q) − k_d q̇, ±τ_max)`` with ``u = q_ref + (k_d/k_p) q̇_ref``, i.e.
  ``τ = k_p (q_ref − q) + k_d (q̇_ref − q̇)``; MuJoCo's ``implicitfast`` integrator
  treats the ``−k_d q̇`` term implicitly, so stiff servos stay stable at the timestep.

Spatial scenes (``dimension = 3``, e.g. Baxter hugging a box) differ in four places:

- the chain is the controller's *reduced* model (:func:`spatial_robot`:
  ``robot.locked_joints`` removed by ``pinocchio.buildReducedModel``, their placements
  and inertias merged into the neighbours), and the only geoms are the candidate
  capsules of that model (:func:`robot_capsules`: the controller's segments and radii,
  so no collision mesh is ever read);
- the object is its primitive (box, sphere, cylinder) with ``object.mass_kg`` and the
  inertia of :func:`~wamqp.model.primitives.object_inertia`, on world slides x, y, z and
  a ball joint about its centre of mass (:data:`SPATIAL_OBJECT_JOINTS`): a free body;
- gravity is ``object.gravity_m_s2``, on the arms too, and every arm body has
  ``gravcomp = 1`` with ``actuatorgravcomp``: the servos carry the arms' weight (as
  Baxter's own controller does, and as the controller's compliance model and the
  quasi-static plant assume), and that torque is part of the actuator force;
- the contact damping's mass is ``object.mass_kg`` (:func:`object_mass_kg`).

Soft contacts (``solref``/``solimp``). With constant impedance ``d`` (``solimp = (d, d,
…)``) and the *direct* form ``solref = (−s, −b)``, MuJoCo uses ``K = s/d²``, ``B = b/d``,
``a_ref = −B v − K d r`` and regularisation ``R = (1 − d)/d · A_approx``, where
``A_approx`` is its diagonal approximation of the inverse contact mass,
``A_approx = invweight0(link body) + invweight0(object body)`` (a *model constant*, fixed
at compile time). At rest the normal force is ``f = a_ref/R``, hence

    f_n = s / ((1 − d) A_approx) · δ  + b / ((1 − d) A_approx) · δ̇,

so for a wanted stiffness ``k_n`` [N/m] and damping ``c_n`` [N·s/m]:

    s = k_n (1 − d) A_approx,    b = c_n (1 − d) A_approx.

``A_approx`` differs per link (its effective mass), so each pair gets its own solref; it
is read from a first compile of the same model (:func:`build_model`). ``c_n`` defaults to
critical damping of the object's mass on that spring, ``c_n = 2 ζ √(k_n m_o)``. Friction
is MuJoCo's elliptic cone (``condim = 3``, ``μ = cfg.contacts.friction_mu``); MuJoCo has no
tangential *spring*: sticking is a stiff viscous creep whose stiffness grows with
``impratio`` (see ``docs/mujoco.md``).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any

import numpy as np

from wamqp.config import MujocoConfig, SceneConfig
from wamqp.exceptions import ConfigError

OBJECT_BODY = "object"
OBJECT_GEOM = "object_disc"
OBJECT_JOINTS = ("object_x", "object_y", "object_theta")
#: A spatial object's joints: world slides x, y, z and a ball joint about its centre.
SPATIAL_OBJECT_JOINTS = ("object_x", "object_y", "object_z", "object_rotation")


@dataclass(frozen=True)
class JointInfo:
    """One actuated joint of the URDF, in Pinocchio's (= URDF) order."""

    name: str
    link: str  #: the child link (first BODY frame on this joint); the MuJoCo body name
    parent: str | None  #: parent *joint* name; None: attached to the world
    pos: np.ndarray  #: joint frame origin in the parent joint frame [m]
    quat: np.ndarray  #: its orientation, (w, x, y, z)
    axis: np.ndarray  #: unit axis in the joint frame
    kind: str  #: "hinge" or "slide"
    lower: float
    upper: float
    effort: float  #: URDF effort limit [N·m] or [N]
    velocity: float  #: URDF velocity limit [rad/s] or [m/s]
    mass: float
    com: np.ndarray  #: centre of mass in the joint frame [m]
    inertia: np.ndarray  #: 3×3 rotational inertia at the COM, joint-frame axes [kg·m²]


@dataclass(frozen=True)
class Capsule:
    """A link capsule in its parent joint's frame: segment ``a → b`` and radius [m]."""

    link: str
    joint: str
    a: np.ndarray
    b: np.ndarray
    radius: float


@dataclass(frozen=True)
class Scene:
    """The generated MJCF and the names the plant needs to read it back."""

    xml: str
    joint_names: list[str]  #: actuated joints in Pinocchio order
    link_names: list[str]  #: candidate contact links (cfg.contacts.links)
    link_geoms: dict[str, list[str]]  #: MuJoCo geom names of each candidate link
    actuator_names: list[str]  #: one servo per joint, same order
    pair_names: list[str]
    object_geom: str = OBJECT_GEOM  #: the object's geom
    #: the object's joints: planar (x, y, θ), spatial :data:`SPATIAL_OBJECT_JOINTS`
    object_joints: tuple[str, ...] | list[str] = OBJECT_JOINTS


def _pin() -> Any:
    import pinocchio as pin

    return pin


def read_chain(cfg: SceneConfig, model: Any | None = None) -> list[JointInfo]:
    """The URDF's actuated joints in Pinocchio order, with placements, axes and limits.

    ``model``: the Pinocchio model to read (a spatial scene's reduced model, locked
    joints removed, :func:`spatial_robot`); None: the URDF's full model.
    The axis is read from the joint's motion subspace at the neutral configuration,
    ``S = J_local[:, idx_v]``: angular part ≠ 0 → hinge about it, else slide along the
    linear part. Joints with ``nq ≠ 1`` (continuous, floating, planar) are rejected.
    """
    pin = _pin()
    if model is None:
        model = pin.buildModelFromUrdf(str(cfg.urdf_path))
    data = model.createData()
    q0 = pin.neutral(model)
    pin.computeJointJacobians(model, data, q0)
    joints: list[JointInfo] = []
    for j in range(1, model.njoints):
        name = model.names[j]
        if model.nqs[j] != 1 or model.nvs[j] != 1:
            raise ConfigError(f"joint {name!r} has nq={model.nqs[j]}: only 1-DOF joints")
        iv, iq = model.idx_vs[j], model.idx_qs[j]
        S = pin.getJointJacobian(model, data, j, pin.ReferenceFrame.LOCAL)[:, iv]
        if np.linalg.norm(S[3:]) > 1e-9:
            kind, axis = "hinge", S[3:] / np.linalg.norm(S[3:])
        else:
            kind, axis = "slide", S[:3] / np.linalg.norm(S[:3])
        placement = model.jointPlacements[j]
        quat = quat_xyzw_to_wxyz(pin.Quaternion(placement.rotation).coeffs())
        inertia = model.inertias[j]
        parent = int(model.parents[j])
        links = [f.name for f in model.frames if f.parentJoint == j and f.type == pin.BODY]
        joints.append(
            JointInfo(
                name=name,
                link=links[0] if links else f"{name}_body",
                parent=model.names[parent] if parent > 0 else None,
                pos=np.array(placement.translation),
                quat=quat,
                axis=np.array(axis),
                kind=kind,
                lower=float(model.lowerPositionLimit[iq]),
                upper=float(model.upperPositionLimit[iq]),
                effort=float(model.effortLimit[iv]),
                velocity=float(model.velocityLimit[iv]),
                mass=float(inertia.mass),
                com=np.array(inertia.lever),
                inertia=np.array(inertia.inertia),
            )
        )
    return joints


def read_capsules(cfg: SceneConfig) -> list[Capsule]:
    """Every collision cylinder/capsule/sphere of the URDF as a capsule segment.

    For a cylinder or capsule of half length ``h`` placed at ``oMg`` in its parent
    joint frame the segment is ``a = oMg·(0, 0, −h)``, ``b = oMg·(0, 0, h)``; a sphere is
    a zero-length segment. Other shapes raise :class:`ConfigError` on a candidate link
    and are skipped elsewhere (no contact is ever generated for non-candidates).
    """
    pin = _pin()
    import coal

    model = pin.buildModelFromUrdf(str(cfg.urdf_path))
    geom = pin.buildGeomFromUrdf(model, str(cfg.urdf_path), pin.GeometryType.COLLISION)
    out: list[Capsule] = []
    for obj in geom.geometryObjects:
        link = model.frames[obj.parentFrame].name
        shape = obj.geometry
        if isinstance(shape, coal.Cylinder | coal.Capsule):
            h, r = float(shape.halfLength), float(shape.radius)
        elif isinstance(shape, coal.Sphere):
            h, r = 0.0, float(shape.radius)
        else:
            if link in cfg.contacts.links:
                raise ConfigError(
                    f"collision shape {type(shape).__name__} of {link!r} is not supported "
                    "(cylinder, capsule, sphere)",
                    field="contacts.links",
                )
            continue
        M = obj.placement
        out.append(
            Capsule(
                link=link,
                joint=model.names[obj.parentJoint],
                a=np.array(M.act(np.array([0.0, 0.0, -h]))),
                b=np.array(M.act(np.array([0.0, 0.0, h]))),
                radius=r,
            )
        )
    for i, link in enumerate(cfg.contacts.links):
        if not any(c.link == link for c in out):
            raise ConfigError(
                f"link {link!r} has no collision geometry", field=f"contacts.links.{i}"
            )
    return out


def quat_xyzw_to_wxyz(quat_xyzw: Any) -> np.ndarray:
    """Pinocchio's / the wire's quaternion ``(qx, qy, qz, qw)`` in MuJoCo's ``(w, x, y, z)``."""
    x, y, z, w = (float(v) for v in quat_xyzw)
    return np.array([w, x, y, z])


def quat_wxyz_to_xyzw(quat_wxyz: Any) -> np.ndarray:
    """MuJoCo's ``(w, x, y, z)`` in Pinocchio's / the wire's ``(qx, qy, qz, qw)``."""
    w, x, y, z = (float(v) for v in quat_wxyz)
    return np.array([x, y, z, w])


def is_spatial(cfg: SceneConfig) -> bool:
    """A spatial scene (``dimension = 3``): box, sphere or cylinder under gravity."""
    return int(getattr(cfg, "dimension", 2)) == 3


def spatial_robot(cfg: SceneConfig) -> Any:
    """The controller's robot model of a spatial scene (:func:`wamqp.model.robot.load_robot`):
    locked joints removed (``pinocchio.buildReducedModel``), candidate capsules from the
    URDF's collision cylinders — the one source of the MuJoCo chain and capsules."""
    from wamqp.model.robot import load_robot

    return load_robot(cfg, spatial=True)


def robot_capsules(robot: Any) -> list[Capsule]:
    """The candidate capsules of a :class:`~wamqp.model.robot.RobotModel` (segment in the
    parent joint frame, radius): exactly the controller's segments and radii."""
    return [
        Capsule(link=c.link, joint=robot.model.names[c.joint_id],
                a=np.array(c.p0_local_m), b=np.array(c.p1_local_m), radius=float(c.radius_m))
        for c in robot.capsules
    ]


def object_mass_kg(cfg: SceneConfig) -> float:
    """The object's mass [kg]: ``object.mass_kg``, planar or spatial."""
    return float(cfg.object.mass_kg)


def _fmt(values: Any) -> str:
    return " ".join(f"{float(v):.12g}" for v in np.ravel(values))


def default_servo_gains(
    cfg: SceneConfig, params: MujocoConfig, model: Any | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Servo gains ``(k_p, k_d)`` per joint.

    ``k_p`` defaults to ``robot.joint_stiffness_nm_per_rad`` (the servo stiffness the
    controller's compliance model assumes); ``k_d = 2 ζ √(k_p M_jj)`` with ``M_jj`` the
    diagonal of the joint-space inertia at ``q_init`` (critical damping of each joint
    alone). ``model``: the Pinocchio model (a spatial scene's reduced one); None: the
    URDF's.
    """
    pin = _pin()
    if model is None:
        model = pin.buildModelFromUrdf(str(cfg.urdf_path))
    n = model.nv
    kp_src = params.servo_kp_nm_per_rad
    kp = np.broadcast_to(
        np.asarray(cfg.robot.joint_stiffness_nm_per_rad if kp_src is None else kp_src, float),
        (n,),
    ).copy()
    if params.servo_kd_nms_per_rad is not None:
        kd = np.broadcast_to(np.asarray(params.servo_kd_nms_per_rad, float), (n,)).copy()
    else:
        data = model.createData()
        M = pin.crba(model, data, np.asarray(cfg.grasp.q_init_rad, float))
        kd = 2.0 * params.servo_damping_ratio * np.sqrt(kp * np.diag(M))
    if np.any(kp <= 0) or np.any(kd < 0) or not np.all(np.isfinite(kp) & np.isfinite(kd)):
        raise ConfigError("servo gains must be finite, kp > 0, kd ≥ 0", field="mujoco")
    return kp, kd


def generate_mjcf(
    cfg: SceneConfig,
    params: MujocoConfig,
    *,
    kp: np.ndarray,
    kd: np.ndarray,
    torque_limits: np.ndarray,
    pair_solref: dict[str, tuple[float, float]] | None = None,
    skin_stiffness_n_per_m: float | None = None,
    robot: Any | None = None,
) -> Scene:
    """Write the MJCF of the scene (pure: same inputs, same XML).

    ``pair_solref`` maps a candidate link to its direct ``(−s, −b)`` solref; missing
    links get a placeholder (used by the first, calibrating compile of
    :func:`build_model`).

    ``skin_stiffness_n_per_m``: when given, every candidate link capsule sits on a light
    "skin" body (:data:`SKIN_MASS_KG`) that slides along the capsule's own axis on a
    spring of this stiffness [N/m] (critically damped). MuJoCo's friction has no
    tangential spring (a sticking contact is rigid tangentially, soft only in
    velocity); the skin gives a side contact the tangential compliance ``k_t`` of the
    controller's contact law, in series with MuJoCo's sticking friction and its slip
    at ``μ f_n``. In a spatial scene the skin also turns about the capsule axis on a
    torsional spring ``k_t r²``: a tangential force ``f`` at the surface twists it by
    ``f r / (k_t r²)``, moving the contact point ``f / k_t`` round the circumference, so
    both tangent directions get the compliance ``k_t`` and the normal stays rigid.
    None (default): the capsules are fixed to the links.

    ``robot``: a spatial scene's :func:`spatial_robot` (built when None). A spatial
    scene (module docstring, "Spatial scenes") takes its chain from the reduced model
    and only the candidate capsules, puts the object on three slides and a ball joint,
    turns gravity on and compensates the arms' weight in the servos.
    """
    spatial = is_spatial(cfg)
    if spatial:
        robot = spatial_robot(cfg) if robot is None else robot
        joints, capsules = read_chain(cfg, robot.model), robot_capsules(robot)
        gravity = np.asarray(cfg.object.gravity_m_s2, float)
    else:
        joints, capsules = read_chain(cfg), read_capsules(cfg)
        gravity = np.zeros(3)
    names = [j.name for j in joints]
    root = ET.Element("mujoco", model=f"wamqp_{cfg.robot.name}")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(
        root,
        "option",
        timestep=f"{params.timestep_s:.12g}",
        gravity=_fmt(gravity),
        integrator="implicitfast",
        cone="elliptic",
        impratio=f"{params.impratio:.12g}",
    )
    world = ET.SubElement(root, "worldbody")
    bodies: dict[str | None, ET.Element] = {None: world}
    link_geoms: dict[str, list[str]] = {link: [] for link in cfg.contacts.links}
    for j in joints:
        body = ET.SubElement(
            bodies[j.parent], "body", name=j.link, pos=_fmt(j.pos), quat=_fmt(j.quat)
        )
        if spatial:
            # the servos hold the arms' weight (Baxter's controller compensates gravity),
            # as the controller's compliance model and the quasi-static plant assume
            body.set("gravcomp", "1")
        bodies[j.name] = body
        inertia = j.inertia
        ET.SubElement(
            body,
            "inertial",
            pos=_fmt(j.com),
            mass=f"{max(j.mass, 1e-6):.12g}",
            fullinertia=_fmt(
                [inertia[i, k] for i, k in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))]
            ),
        )
        joint = ET.SubElement(
            body,
            "joint",
            name=j.name,
            type=j.kind,
            axis=_fmt(j.axis),
            range=_fmt([j.lower, j.upper]),
            limited="true",
        )
        if spatial:
            joint.set("actuatorgravcomp", "true")  # the compensation is a motor torque
        for k, cap in enumerate(c for c in capsules if c.joint == j.name):
            gname = f"{cap.link}_capsule{k}"
            length = float(np.linalg.norm(cap.b - cap.a))
            if length < 1e-12:
                ET.SubElement(body, "geom", name=gname, type="sphere", pos=_fmt(cap.a),
                              size=f"{cap.radius:.12g}", contype="0", conaffinity="0",
                              mass="0")
            else:
                parent = body
                if skin_stiffness_n_per_m is not None and cap.link in link_geoms:
                    parent = _skin_body(body, gname, cap, skin_stiffness_n_per_m,
                                        twist=spatial)
                ET.SubElement(parent, "geom", name=gname, type="capsule",
                              fromto=_fmt(np.concatenate([cap.a, cap.b])),
                              size=f"{cap.radius:.12g}", contype="0", conaffinity="0",
                              mass="0")
            if cap.link in link_geoms:
                link_geoms[cap.link].append(gname)
    if spatial:
        object_geom, object_joints = _spatial_object(world, cfg, params)
    else:
        r_max = max(c.radius for c in capsules)
        object_geom, object_joints = _disc_object(world, cfg, params, r_max)
    # Contacts: only candidate links against the object.
    contact = ET.SubElement(root, "contact")
    d = params.contact_impedance
    mu = cfg.contacts.friction_mu
    pair_names: list[str] = []
    for link in cfg.contacts.links:
        s, b = (pair_solref or {}).get(link, (-1.0, -1.0))
        for gname in link_geoms[link]:
            pname = f"{gname}__object"
            pair_names.append(pname)
            ET.SubElement(
                contact, "pair", name=pname, geom1=gname, geom2=object_geom, condim="3",
                friction=_fmt([mu, mu, 0.005, 0.0001, 0.0001]),
                solref=_fmt([s, b]), solimp=_fmt([d, d, 0.001, 0.5, 2.0]),
            )
    actuator = ET.SubElement(root, "actuator")
    actuator_names: list[str] = []
    for i, j in enumerate(joints):
        aname = f"{j.name}_servo"
        actuator_names.append(aname)
        ET.SubElement(
            actuator, "general", name=aname, joint=j.name, gaintype="fixed",
            biastype="affine", gainprm=f"{kp[i]:.12g}",
            biasprm=_fmt([0.0, -kp[i], -kd[i]]),
            forcerange=_fmt([-torque_limits[i], torque_limits[i]]), forcelimited="true",
        )
    ET.indent(root)
    return Scene(
        xml=ET.tostring(root, encoding="unicode"),
        joint_names=names,
        link_names=list(cfg.contacts.links),
        link_geoms=link_geoms,
        actuator_names=actuator_names,
        pair_names=pair_names,
        object_geom=object_geom,
        object_joints=object_joints,
    )


def _disc_object(world: ET.Element, cfg: SceneConfig, params: MujocoConfig,
                 r_max: float) -> tuple[str, list[str]]:
    """The planar disc: a cylinder on ``slide x, slide y, hinge z`` (``qpos = (x, y, θ)``);
    half height ``max(1.5 r_max, 0.01)`` so the capsules hit its side wall."""
    R = cfg.object.radius_m
    half_height = max(1.5 * r_max, 0.01)
    m_o = object_mass_kg(cfg)
    i_zz = 0.5 * m_o * R**2
    i_xx = m_o * (3 * R**2 + (2 * half_height) ** 2) / 12.0
    obj = ET.SubElement(world, "body", name=OBJECT_BODY, pos="0 0 0")
    ET.SubElement(obj, "inertial", pos="0 0 0", mass=f"{m_o:.12g}",
                  diaginertia=_fmt([i_xx, i_xx, i_zz]))
    c_lin, c_rot = params.object_damping_n_s_per_m, params.object_damping_nm_s_per_rad
    ET.SubElement(obj, "joint", name=OBJECT_JOINTS[0], type="slide", axis="1 0 0",
                  damping=f"{c_lin:.12g}")
    ET.SubElement(obj, "joint", name=OBJECT_JOINTS[1], type="slide", axis="0 1 0",
                  damping=f"{c_lin:.12g}")
    ET.SubElement(obj, "joint", name=OBJECT_JOINTS[2], type="hinge", axis="0 0 1",
                  damping=f"{c_rot:.12g}")
    ET.SubElement(obj, "geom", name=OBJECT_GEOM, type="cylinder",
                  size=_fmt([R, half_height]), contype="0", conaffinity="0", mass="0")
    return OBJECT_GEOM, list(OBJECT_JOINTS)


def _spatial_object(world: ET.Element, cfg: SceneConfig,
                    params: MujocoConfig) -> tuple[str, list[str]]:
    """The spatial object: its primitive (box half extents, sphere radius, cylinder radius
    and half length along its z) at the body origin = centre of mass, ``object.mass_kg``
    and the principal inertia :func:`~wamqp.model.primitives.object_inertia`, on three
    world slides and a ball joint (``qpos = (x, y, z, w, qx, qy, qz)``, the ball about
    the centre of mass): a free body whose translation and rotation can be damped
    separately (``mujoco.object_damping_*``, drag of the air standing in for the
    planar table's)."""
    from wamqp.model.primitives import object_inertia, primitive_from_config

    prim = primitive_from_config(cfg.object)
    if prim.shape == "box":
        gtype, size = "box", list(prim.half_extents_m)
    elif prim.shape == "sphere":
        gtype, size = "sphere", [prim.radius_m]
    else:
        gtype, size = "cylinder", [prim.radius_m, prim.half_length_m]
    obj = ET.SubElement(world, "body", name=OBJECT_BODY, pos="0 0 0")
    ET.SubElement(obj, "inertial", pos="0 0 0", mass=f"{float(cfg.object.mass_kg):.12g}",
                  diaginertia=_fmt(object_inertia(cfg.object)))
    c_lin, c_rot = params.object_damping_n_s_per_m, params.object_damping_nm_s_per_rad
    for name, axis in zip(SPATIAL_OBJECT_JOINTS[:3], ("1 0 0", "0 1 0", "0 0 1"),
                          strict=True):
        ET.SubElement(obj, "joint", name=name, type="slide", axis=axis,
                      damping=f"{c_lin:.12g}")
    ET.SubElement(obj, "joint", name=SPATIAL_OBJECT_JOINTS[3], type="ball",
                  damping=f"{c_rot:.12g}")
    name = f"object_{prim.shape}"
    ET.SubElement(obj, "geom", name=name, type=gtype, size=_fmt(size), contype="0",
                  conaffinity="0", mass="0")
    return name, list(SPATIAL_OBJECT_JOINTS)


#: Mass of a link's skin body [kg] (see ``skin_stiffness_n_per_m``).
SKIN_MASS_KG = 0.02


def _skin_body(body: ET.Element, gname: str, cap: Capsule, k_t: float, *,
               twist: bool = False) -> ET.Element:
    """A light body on ``body`` sliding along the capsule's axis (link frame) on a spring
    ``k_t`` [N/m]; with ``twist`` also turning about that axis on ``k_t r²`` [N·m/rad].

    Its mass is :data:`SKIN_MASS_KG`, both springs critically damped. A twisting skin is
    a thin shell of the capsule's radius ``r`` and length ``ℓ``: inertia ``m r²`` about
    the axis, ``m (r²/2 + ℓ²/12)`` across, so twisting and sliding share the natural
    frequency ``√(k_t/m)``; a sliding-only skin (planar) is a point mass.
    """
    if not (k_t > 0 and math.isfinite(k_t)):
        raise ConfigError("must be a positive stiffness", field="skin_stiffness_n_per_m")
    length = float(np.linalg.norm(cap.b - cap.a))
    axis = (cap.b - cap.a) / length
    m, r = SKIN_MASS_KG, cap.radius
    damping = 2.0 * math.sqrt(k_t * m)
    skin = ET.SubElement(body, "body", name=f"{gname}_skin", pos="0 0 0")
    if twist:
        skin.set("gravcomp", "1")  # part of the arm: its weight is the servos', not the spring's
        along = np.outer(axis, axis)
        inertia = m * r**2 * along + m * (r**2 / 2 + length**2 / 12) * (np.eye(3) - along)
        ET.SubElement(skin, "inertial", pos=_fmt(0.5 * (cap.a + cap.b)), mass=f"{m:.12g}",
                      fullinertia=_fmt([inertia[i, k] for i, k in
                                        ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))]))
    else:
        ET.SubElement(skin, "inertial", pos="0 0 0", mass=f"{m:.12g}",
                      diaginertia=_fmt([1e-7, 1e-7, 1e-7]))
    ET.SubElement(skin, "joint", name=f"{gname}_skin_slide", type="slide", axis=_fmt(axis),
                  stiffness=f"{k_t:.12g}", damping=f"{damping:.12g}")
    if twist:
        ET.SubElement(skin, "joint", name=f"{gname}_skin_twist", type="hinge",
                      pos=_fmt(cap.a), axis=_fmt(axis), stiffness=f"{k_t * r**2:.12g}",
                      damping=f"{damping * r**2:.12g}")
    return skin


def contact_solref(
    k_n: float, c_n: float, impedance: float, inv_mass_approx: float
) -> tuple[float, float]:
    """Direct solref ``(−s, −b)`` giving normal stiffness ``k_n`` [N/m], damping ``c_n``.

    ``s = k_n (1 − d) A``, ``b = c_n (1 − d) A`` with ``A`` MuJoCo's approximate inverse
    contact mass [1/kg] and ``d`` the constant impedance (module docstring).
    """
    scale = (1.0 - impedance) * inv_mass_approx
    return (-k_n * scale, -c_n * scale)

def build_model(
    cfg: SceneConfig,
    params: MujocoConfig,
    *,
    kp: np.ndarray,
    kd: np.ndarray,
    torque_limits: np.ndarray,
    skin_stiffness_n_per_m: float | None = None,
    robot: Any | None = None,
) -> tuple[Any, Scene]:
    """Compile the scene twice: once to read ``invweight0``, then with calibrated solref.

    Returns ``(mujoco.MjModel, Scene)``. The normal stiffness is
    ``cfg.contacts.normal_stiffness_n_per_m × cfg.sim.stiffness_scale``; ``robot`` as in
    :func:`generate_mjcf`.
    """
    import mujoco

    if is_spatial(cfg) and robot is None:
        robot = spatial_robot(cfg)
    first = generate_mjcf(cfg, params, kp=kp, kd=kd, torque_limits=torque_limits,
                          skin_stiffness_n_per_m=skin_stiffness_n_per_m, robot=robot)
    m0 = mujoco.MjModel.from_xml_string(first.xml)
    obj_body = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    k_n = cfg.contacts.normal_stiffness_n_per_m * cfg.sim.stiffness_scale
    c_n = 2.0 * params.contact_damping_ratio * math.sqrt(k_n * object_mass_kg(cfg))
    solref: dict[str, tuple[float, float]] = {}
    for link in cfg.contacts.links:
        gid = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_GEOM, first.link_geoms[link][0])
        link_body = int(m0.geom_bodyid[gid])
        inv_mass = float(m0.body_invweight0[link_body, 0] + m0.body_invweight0[obj_body, 0])
        solref[link] = contact_solref(k_n, c_n, params.contact_impedance, inv_mass)
    scene = generate_mjcf(
        cfg, params, kp=kp, kd=kd, torque_limits=torque_limits, pair_solref=solref,
        skin_stiffness_n_per_m=skin_stiffness_n_per_m, robot=robot,
    )
    return mujoco.MjModel.from_xml_string(scene.xml), scene
