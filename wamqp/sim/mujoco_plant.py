"""MuJoCo plant: velocity-commanded servo arms enclosing an object, physics by MuJoCo.

The hardware-bridge stand-in's physics (the Zenoh runner drives it through the same
interface as the quasi-static simulator). The scene comes from
:mod:`wamqp.sim.mujoco_scene` (URDF + scene config, nothing hand-kept).

Servo model, per joint and per physics step ``h``:

- the velocity command is clipped to the URDF velocity limit, optionally delayed by a
  dead time ``command_delay_s`` (a transport delay: bus and servo-loop latency; the
  command of ``round(delay/h)`` physics steps ago acts), and ramped by a first-order
  lag of time constant ``τ = max(command_ramp_s, sim.actuator_lag_s)``,
  ``q̇_ref ← q̇_ref + (1 − e^{−h/τ}) (q̇_cmd − q̇_ref)`` (no step from zero, no chatter);
- the reference integrates it, ``q_ref ← clamp(q_ref + h q̇_ref, q_min, q_max)``, and
  may not lead the joint by more than the saturation error, ``|q_ref − q| ≤ τ_max/k_p``
  (anti-windup: a jammed, torque-limited joint does not store a runaway reference that
  would snap it forward when the jam releases); at either bound ``q̇_ref`` is zeroed;
- MuJoCo applies ``τ = clamp(k_p (q_ref − q) + k_d (q̇_ref − q̇), ±τ_max)`` [N·m]
  (the URDF ``effort`` limits by default); that torque is the published effort. In a
  spatial scene MuJoCo adds the arms' gravity torque ``g(q)`` (``gravcomp``, outside
  the clamp) and the published effort is the sum, ``qfrc_actuator``.

Contact forces on the wire (``cfg.contacts.links`` order, shape ``(n_links, 2)``): for
every MuJoCo contact between a link capsule and the disc, ``mj_contactForce`` gives the
force in the contact frame (rows of ``contact.frame``: normal from geom1 to geom2, two
tangents), i.e. the force geom1 exerts on geom2 is ``F = frameᵀ f``. The pairs put the
link first, so ``F`` is the force of the link on the object and the frame normal points
from the link into the object. Per link the forces are summed, ``F = Σ F_k``, and
projected on the force-weighted mean planar normal ``n``:
``f_n = F·n`` (≥ 0, compressive), ``f_t = F·rot90(n)``, ``rot90(x, y) = (−y, x)``.

Spatial scenes (``dimension = 3``): the object pose is ``(x, y, z, qx, qy, qz, qw)``
(MuJoCo's ``(w, x, y, z)`` converted by :func:`~wamqp.sim.mujoco_scene.quat_wxyz_to_xyzw`
and back, nowhere else), and the forces ``(k, 3)`` are ``f_i = frame_i F_i``: the summed
force of link *i* on the object in the controller's contact frame of that link, rows
``(n, t1, t2)`` from :class:`~wamqp.model.primitives.ObjectGeometry` on the robot
model's capsules at the plant's true state (normal link → object, tangents by
``tangent_basis`` with the tangent-axis hysteresis the quasi-static plant uses); links
with no MuJoCo contact report zeros. The effort includes the arms' gravity compensation.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import mujoco
import numpy as np

from wamqp.config import SceneConfig
from wamqp.control.types import RobotState
from wamqp.exceptions import ConfigError, ModelError
from wamqp.sim.mujoco_scene import (
    OBJECT_BODY,
    MujocoConfig,
    Scene,
    build_model,
    default_servo_gains,
    is_spatial,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_wxyz,
    read_chain,
    spatial_robot,
)

GainLike = float | Sequence[float] | np.ndarray


def rot90(v: np.ndarray) -> np.ndarray:
    """Planar rotation by +90°: ``(x, y) → (−y, x)``."""
    return np.array([-v[1], v[0]])


def _per_joint(value: GainLike, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"needs 1 or {n} finite values", field=name)
    return arr


class MujocoPlant:
    """Two (or more) velocity-servoed arms and a disc (planar) or a box, sphere or
    cylinder under gravity (spatial), simulated by MuJoCo.

    Parameters
    ----------
    cfg:
        The scene (URDF, contacts, object, grasp, sim flags).
    timestep_s:
        Physics timestep [s]; None: ``params.timestep_s`` (0.5 ms).
    kp, kd:
        Servo gains [N·m/rad], [N·m·s/rad], one value or one per joint; None: the
        defaults of :func:`~wamqp.sim.mujoco_scene.default_servo_gains`.
    torque_limits_nm:
        Per-joint torque limits [N·m]; None: the URDF ``effort`` limits.
    seed:
        Seed of the joint-noise RNG; None: ``cfg.sim.seed``.
    params:
        The remaining MuJoCo parameters (:class:`MujocoConfig`); None: ``cfg.mujoco``
        if the scene config has that table, else the defaults.
    tangential_skin:
        Put each candidate link capsule on a "skin" sliding along its axis (and, in a
        spatial scene, twisting about it) on a spring of
        ``contacts.tangential_stiffness_n_per_m × sim.stiffness_scale`` [N/m]
        (:func:`~wamqp.sim.mujoco_scene.generate_mjcf`): the tangential contact
        compliance of the controller's contact law, which MuJoCo's friction lacks.
        False (default): stock MuJoCo friction, tangentially rigid while sticking.
    command_delay_s:
        Dead time of the velocity command [s] (≥ 0, rounded to physics steps), in
        series with the first-order ramp; zero commands fill the line after a reset.
    """

    def __init__(
        self,
        cfg: SceneConfig,
        *,
        timestep_s: float | None = None,
        kp: GainLike | None = None,
        kd: GainLike | None = None,
        torque_limits_nm: GainLike | None = None,
        seed: int | None = None,
        params: MujocoConfig | None = None,
        tangential_skin: bool = False,
        command_delay_s: float = 0.0,
    ) -> None:
        if params is None:
            # a future ``[mujoco]`` table of the scene config, same fields (see docs)
            from_cfg = getattr(cfg, "mujoco", None)
            params = (
                MujocoConfig() if from_cfg is None
                else MujocoConfig.model_validate(from_cfg.model_dump())
            )
        if timestep_s is not None:
            params = params.model_copy(update={"timestep_s": float(timestep_s)})
        self.cfg = cfg
        #: dimension = 3: the object is a free body under gravity (module docstring)
        self.spatial = is_spatial(cfg)
        #: the controller's robot model of a spatial scene (reduced model, capsules): the
        #: scene's chain and capsules and the contact frames of the force readout
        self.robot_model = spatial_robot(cfg) if self.spatial else None
        pin_model = self.robot_model.model if self.robot_model is not None else None
        chain = read_chain(cfg, pin_model)
        self.n_joints: int = len(chain)
        self.joint_names: list[str] = [j.name for j in chain]
        self.link_names: list[str] = list(cfg.contacts.links)
        # explicit gains override params; the default k_d follows the k_p actually used
        if kp is not None:
            gains = _per_joint(kp, self.n_joints, "kp").tolist()
            params = params.model_copy(update={"servo_kp_nm_per_rad": gains})
        if kd is not None:
            gains = _per_joint(kd, self.n_joints, "kd").tolist()
            params = params.model_copy(update={"servo_kd_nms_per_rad": gains})
        self.params = params
        self.kp, self.kd = default_servo_gains(cfg, params, pin_model)
        if torque_limits_nm is None and params.torque_limits_nm is not None:
            torque_limits_nm = params.torque_limits_nm
        self.torque_limits_nm = (
            np.array([j.effort for j in chain])
            if torque_limits_nm is None
            else _per_joint(torque_limits_nm, self.n_joints, "torque_limits_nm")
        )
        if np.any(self.torque_limits_nm <= 0):
            raise ConfigError("torque limits must be > 0", field="torque_limits_nm")
        self.q_min = np.array([j.lower for j in chain])
        self.q_max = np.array([j.upper for j in chain])
        self.dq_max = np.array([j.velocity for j in chain])
        self.tangential_skin = bool(tangential_skin)
        skin_k = (cfg.contacts.tangential_stiffness_n_per_m * cfg.sim.stiffness_scale
                  if self.tangential_skin else None)
        self.model, self.scene = build_model(
            cfg, params, kp=self.kp, kd=self.kd, torque_limits=self.torque_limits_nm,
            skin_stiffness_n_per_m=skin_k, robot=self.robot_model,
        )
        self.data = mujoco.MjData(self.model)
        m = self.model
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in self.joint_names]
        self._qadr = np.array([m.jnt_qposadr[i] for i in jid], dtype=int)
        self._vadr = np.array([m.jnt_dofadr[i] for i in jid], dtype=int)
        self._act = np.array(
            [
                mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n)
                for n in self.scene.actuator_names
            ],
            dtype=int,
        )
        # the object's qpos/qvel entries: planar (x, y, θ); spatial (x, y, z, w, qx, qy,
        # qz) and (vx, vy, vz, ω in the body frame)
        oid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)
               for n in self.scene.object_joints]
        self._obj_qadr = np.concatenate(
            [np.arange(m.jnt_qposadr[i], m.jnt_qposadr[i] + _QPOS_SIZE[int(m.jnt_type[i])])
             for i in oid]).astype(int)
        self._obj_vadr = np.concatenate(
            [np.arange(m.jnt_dofadr[i], m.jnt_dofadr[i] + _DOF_SIZE[int(m.jnt_type[i])])
             for i in oid]).astype(int)
        self._obj_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
        self._obj_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM,
                                           self.scene.object_geom)
        self._geometry = None
        if self.robot_model is not None:
            from wamqp.model.spatial_grasp import object_geometry

            self._geometry = object_geometry(cfg, self.robot_model)
        #: the tangent-axis hysteresis of the spatial readout frames (primitives)
        self._tangent_axis: np.ndarray | None = None
        self._geom_link = np.full(m.ngeom, -1, dtype=int)
        for i, link in enumerate(self.link_names):
            for g in self.scene.link_geoms[link]:
                self._geom_link[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g)] = i
        self._ramp_tau_s = max(params.command_ramp_s, cfg.sim.actuator_lag_s)
        if not (math.isfinite(command_delay_s) and command_delay_s >= 0.0):
            raise ConfigError("must be finite and ≥ 0", field="command_delay_s")
        #: the dead time in physics steps, and the line of commands it holds
        self._delay_steps = round(command_delay_s / m.opt.timestep)
        self._delay_line: deque[np.ndarray] = deque(maxlen=self._delay_steps + 1)
        #: Anti-windup: the reference may lead the joint by at most the error at which
        #: the torque saturates, ``τ_max / k_p`` [rad].
        self._following_error_max = self.torque_limits_nm / self.kp
        self._rng = np.random.default_rng(cfg.sim.seed if seed is None else seed)
        self._q_ref = np.zeros(self.n_joints)
        self._dq_ref = np.zeros(self.n_joints)
        self._dq_cmd = np.zeros(self.n_joints)
        self.reset()

    # ------------------------------------------------------------------ state access
    @property
    def scene_xml(self) -> str:
        """The generated MJCF (for inspection, ``mujoco.viewer``, or saving)."""
        return self.scene.xml

    @property
    def time_s(self) -> float:
        """Simulated time since the end of the last :meth:`reset` [s]."""
        return float(self.data.time)

    @property
    def q(self) -> np.ndarray:
        """True joint positions [rad] in Pinocchio (URDF) order."""
        return self.data.qpos[self._qadr].copy()

    @property
    def dq(self) -> np.ndarray:
        """True joint velocities [rad/s]."""
        return self.data.qvel[self._vadr].copy()

    @property
    def effort_nm(self) -> np.ndarray:
        """Applied joint torques [N·m]: the clamped servo torque, plus in a spatial scene
        the gravity compensation of the arms (MuJoCo's ``qfrc_actuator``)."""
        return self.data.qfrc_actuator[self._vadr].copy()

    @property
    def object_pose(self) -> np.ndarray:
        """True object pose: planar (x_m, y_m, theta_rad); spatial (x, y, z [m], qx, qy,
        qz, qw), the wire's order (MuJoCo's quaternion is (w, x, y, z))."""
        pose = self.data.qpos[self._obj_qadr]
        if self.spatial:
            return np.concatenate([pose[:3], quat_wxyz_to_xyzw(pose[3:])])
        return pose.copy()

    def _set_object_pose(self, pose: np.ndarray) -> None:
        pose = np.asarray(pose, float)
        if self.spatial:
            q = quat_xyzw_to_wxyz(pose[3:])
            pose = np.concatenate([pose[:3], q / np.linalg.norm(q)])
        self.data.qpos[self._obj_qadr] = pose
        self.data.qvel[self._obj_vadr] = 0.0

    @property
    def q_ref(self) -> np.ndarray:
        """Servo reference positions [rad]."""
        return self._q_ref.copy()

    # ------------------------------------------------------------------ interface
    def reset(self) -> None:
        """Arms at ``cfg.grasp.q_init_rad``, object at ``cfg.object.pose_init``, settled.

        The servos hold ``q_init`` while the object settles for ``params.settle_s``
        (contact and ground damping bring it to its equilibrium); the clock restarts at 0.
        A spatial object is first *held* at ``pose_init`` for ``settle_s`` while the arms
        close on it and their servos deflect, then let go for ``settle_s`` more: its
        weight loads the friction as it sags (the quasi-static plant's
        ``initial_equilibrium``, two stages likewise).
        """
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        q0 = np.asarray(self.cfg.grasp.q_init_rad, float)
        d.qpos[self._qadr] = q0
        pose0 = np.asarray(self.cfg.object.pose_init, float)
        self._set_object_pose(pose0)
        self._q_ref = q0.copy()
        self._dq_ref = np.zeros(self.n_joints)
        self._dq_cmd = np.zeros(self.n_joints)
        self._clear_delay_line()
        self._tangent_axis = None
        if self.spatial:
            d.xfrc_applied[self._obj_body] = np.asarray(self.cfg.wrench_ext, float)
        else:
            fx, fy, tz = self.cfg.object.wrench_ext
            d.xfrc_applied[self._obj_body] = [fx, fy, 0.0, 0.0, 0.0, tz]
        self._apply_servo()
        mujoco.mj_forward(m, d)
        n = round(self.params.settle_s / m.opt.timestep)
        if self.spatial:
            for _ in range(n):  # stage 1: the object held where the grasp was planned
                self._substep()
                self._set_object_pose(pose0)
        for _ in range(n):
            self._substep()
        d.time = 0.0
        mujoco.mj_forward(m, d)

    def step(self, dq_cmd_rad_s: np.ndarray, dt_s: float) -> None:
        """Advance ``dt_s`` [s] with the joint-velocity command ``dq_cmd_rad_s`` [rad/s].

        The command is held for the whole interval (zero-order hold), clipped to the URDF
        velocity limits; ``dt_s`` is split into ``max(1, round(dt_s/timestep))`` steps
        (so ``dt_s`` should be a multiple of the timestep; the clock advances by the
        steps taken).
        A non-finite or wrongly sized command is treated as zero (a plant never
        integrates garbage; same as the quasi-static plant); a negative or non-finite
        ``dt_s`` raises :class:`ModelError`.
        """
        cmd = np.asarray(dq_cmd_rad_s, float)
        if cmd.shape != (self.n_joints,) or not np.all(np.isfinite(cmd)):
            cmd = np.zeros(self.n_joints)
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise ModelError("dt_s must be finite and ≥ 0")
        self._dq_cmd = np.clip(cmd, -self.dq_max, self.dq_max)
        n = max(1, round(dt_s / self.model.opt.timestep)) if dt_s > 0 else 0
        for _ in range(n):
            self._substep()
        # mj_step leaves contacts and actuator forces of the pre-step state: recompute
        # them at the new state so that a measurement is self-consistent.
        mujoco.mj_forward(self.model, self.data)

    def stop_joints(self) -> None:
        """Watchdog stop: zero command and zero reference velocity, references frozen
        (at once: the command delay line is cleared too)."""
        self._dq_cmd = np.zeros(self.n_joints)
        self._dq_ref = np.zeros(self.n_joints)
        self._clear_delay_line()
        self._apply_servo()
        mujoco.mj_forward(self.model, self.data)

    def measure(self, stamp_s: float, seq: int = 0) -> RobotState:
        """A measurement: ``q`` (+ Gaussian noise ``sim.joint_noise_rad``), ``dq``, effort;
        the object pose and the contact forces only when ``sim.publish_object`` /
        ``sim.publish_forces`` (else None)."""
        q = self.q
        sigma = self.cfg.sim.joint_noise_rad
        if sigma > 0.0:
            q = q + self._rng.normal(0.0, sigma, self.n_joints)
        return RobotState(
            stamp_s=float(stamp_s),
            q_rad=q,
            dq_rad_s=self.dq,
            effort_nm=self.effort_nm,
            object_pose=self.object_pose if self.cfg.sim.publish_object else None,
            contact_forces_n=self.contact_forces() if self.cfg.sim.publish_forces else None,
            seq=seq,
        )

    def true_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q [rad], object pose, forces [N])``: the true, noise-free state whatever the
        publish flags (for logs and experiments); planar pose (x, y, θ) and forces (k, 2),
        spatial (x, y, z, qx, qy, qz, qw) and (k, 3)."""
        return self.q, self.object_pose, self.contact_forces()

    # ------------------------------------------------------------------ contacts
    def contacts(self) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
        """Every MuJoCo contact between a candidate link and the disc.

        Returns ``(link index, point [m] (3,), normal link→object (3,), force of the link
        on the object in world axes [N] (3,))`` per contact.
        """
        m, d = self.model, self.data
        out: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        buf = np.zeros(6)
        for k in range(d.ncon):
            con = d.contact[k]
            g1, g2 = int(con.geom[0]), int(con.geom[1])
            if g2 == self._obj_geom and self._geom_link[g1] >= 0:
                link, sign = int(self._geom_link[g1]), 1.0
            elif g1 == self._obj_geom and self._geom_link[g2] >= 0:
                link, sign = int(self._geom_link[g2]), -1.0
            else:
                continue
            if con.efc_address < 0:
                continue
            mujoco.mj_contactForce(m, d, k, buf)
            frame = con.frame.reshape(3, 3)
            force_1_on_2 = frame.T @ buf[:3]
            out.append((link, con.pos.copy(), sign * frame[0].copy(), sign * force_1_on_2))
        return out

    def contact_forces(self) -> np.ndarray:
        """Per candidate link ``(f_n, f_t)`` [N] (planar) or ``(f_n, f_t1, f_t2)`` [N]
        (spatial), wire convention (module docstring)."""
        if self.spatial:
            return self._spatial_contact_forces()
        n_links = len(self.link_names)
        total = np.zeros((n_links, 2))
        weighted_n = np.zeros((n_links, 2))
        for link, _, normal, force in self.contacts():
            total[link] += force[:2]
            weighted_n[link] += max(float(force[:2] @ normal[:2]), 1e-12) * normal[:2]
        out = np.zeros((n_links, 2))
        for i in range(n_links):
            norm = float(np.linalg.norm(weighted_n[i]))
            if norm == 0.0:
                continue
            n = weighted_n[i] / norm
            out[i] = (float(total[i] @ n), float(total[i] @ rot90(n)))
        return out

    def contact_frames(self) -> np.ndarray:
        """Spatial scenes: the controller's contact frames (k, 3, 3), rows ``(n, t1, t2)``,
        at the plant's true state (:class:`~wamqp.model.primitives.ObjectGeometry` on the
        robot model's capsules; tangents by :func:`~wamqp.model.primitives.tangent_basis`
        with the tangent-axis hysteresis carried from the previous call)."""
        if self._geometry is None or self.robot_model is None:
            raise ModelError("contact frames are spatial only", field="dimension")
        from wamqp.model.spatial_maps import quaternion_to_rotation

        kin = self.robot_model.kinematics(self.q)
        pose = self.object_pose
        geo = self._geometry(kin.seg_a_m, kin.seg_b_m, pose[:3],
                             quaternion_to_rotation(pose[3:]), self._tangent_axis)
        self._tangent_axis = geo.axis
        return geo.frame

    def _spatial_contact_forces(self) -> np.ndarray:
        """``f_i = frame_i F_i``: the total force of link *i* on the object (world axes,
        summed over its MuJoCo contacts) in the controller's contact frame of that link;
        zero for a link MuJoCo has no contact for."""
        total = np.zeros((len(self.link_names), 3))
        touched = np.zeros(len(self.link_names), dtype=bool)
        for link, _, _, force in self.contacts():
            total[link] += force
            touched[link] = True
        forces = np.einsum("kab,kb->ka", self.contact_frames(), total)
        forces[~touched] = 0.0
        return forces

    # ------------------------------------------------------------------ internals
    def _apply_servo(self) -> None:
        """``ctrl = q_ref + (k_d/k_p) q̇_ref`` so that the affine actuator gives
        ``k_p (q_ref − q) + k_d (q̇_ref − q̇)``."""
        self.data.ctrl[self._act] = self._q_ref + (self.kd / self.kp) * self._dq_ref

    def _clear_delay_line(self) -> None:
        self._delay_line.clear()
        self._delay_line.extend(np.zeros(self.n_joints) for _ in range(self._delay_steps + 1))

    def _substep(self) -> None:
        h = self.model.opt.timestep
        alpha = 1.0 - math.exp(-h / self._ramp_tau_s)
        # the line holds delay_steps + 1 commands: after the append, its head is the
        # command of delay_steps steps ago
        self._delay_line.append(self._dq_cmd)
        self._dq_ref += alpha * (self._delay_line[0] - self._dq_ref)
        q_free = self._q_ref + h * self._dq_ref
        q = self.data.qpos[self._qadr]
        lead = self._following_error_max
        self._q_ref = np.clip(
            np.clip(q_free, q - lead, q + lead), self.q_min, self.q_max
        )
        # at a joint limit or the following-error bound the reference stops, and so does
        # its velocity (anti-windup)
        self._dq_ref = np.where(self._q_ref == q_free, self._dq_ref, 0.0)
        self._apply_servo()
        mujoco.mj_step(self.model, self.data)


#: qpos / qvel sizes of MuJoCo's joint types (free, ball, slide, hinge)
_QPOS_SIZE = {int(mujoco.mjtJoint.mjJNT_FREE): 7, int(mujoco.mjtJoint.mjJNT_BALL): 4,
              int(mujoco.mjtJoint.mjJNT_SLIDE): 1, int(mujoco.mjtJoint.mjJNT_HINGE): 1}
_DOF_SIZE = {int(mujoco.mjtJoint.mjJNT_FREE): 6, int(mujoco.mjtJoint.mjJNT_BALL): 3,
             int(mujoco.mjtJoint.mjJNT_SLIDE): 1, int(mujoco.mjtJoint.mjJNT_HINGE): 1}

__all__ = ["MujocoConfig", "MujocoPlant", "Scene", "rot90"]
