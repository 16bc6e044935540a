"""MuJoCo plant: velocity-commanded servo arms enclosing a disc, physics by MuJoCo.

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
  (the URDF ``effort`` limits by default); that torque is the published effort.

Contact forces on the wire (``cfg.contacts.links`` order, shape ``(n_links, 2)``): for
every MuJoCo contact between a link capsule and the disc, ``mj_contactForce`` gives the
force in the contact frame (rows of ``contact.frame``: normal from geom1 to geom2, two
tangents), i.e. the force geom1 exerts on geom2 is ``F = frameᵀ f``. The pairs put the
link first, so ``F`` is the force of the link on the object and the frame normal points
from the link into the object. Per link the forces are summed, ``F = Σ F_k``, and
projected on the force-weighted mean planar normal ``n``:
``f_n = F·n`` (≥ 0, compressive), ``f_t = F·rot90(n)``, ``rot90(x, y) = (−y, x)``.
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
    OBJECT_GEOM,
    OBJECT_JOINTS,
    MujocoConfig,
    Scene,
    build_model,
    default_servo_gains,
    read_chain,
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
    """Two (or more) velocity-servoed arms and a disc, simulated by MuJoCo.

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
        Put each candidate link capsule on a "skin" sliding along its axis on a spring
        of ``contacts.tangential_stiffness_n_per_m × sim.stiffness_scale`` [N/m]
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
        chain = read_chain(cfg)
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
        self.kp, self.kd = default_servo_gains(cfg, params)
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
            skin_stiffness_n_per_m=skin_k,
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
        oid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in OBJECT_JOINTS]
        self._obj_qadr = np.array([m.jnt_qposadr[i] for i in oid], dtype=int)
        self._obj_vadr = np.array([m.jnt_dofadr[i] for i in oid], dtype=int)
        self._obj_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
        self._obj_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, OBJECT_GEOM)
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
        """Applied (clamped) servo torques [N·m]."""
        return self.data.actuator_force[self._act].copy()

    @property
    def object_pose(self) -> np.ndarray:
        """True object pose (x_m, y_m, theta_rad)."""
        return self.data.qpos[self._obj_qadr].copy()

    @property
    def q_ref(self) -> np.ndarray:
        """Servo reference positions [rad]."""
        return self._q_ref.copy()

    # ------------------------------------------------------------------ interface
    def reset(self) -> None:
        """Arms at ``cfg.grasp.q_init_rad``, disc at ``cfg.object.pose_init``, settled.

        The servos hold ``q_init`` while the disc settles for ``params.settle_s``
        (contact and ground damping bring it to its equilibrium); the clock restarts at 0.
        """
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        q0 = np.asarray(self.cfg.grasp.q_init_rad, float)
        d.qpos[self._qadr] = q0
        d.qpos[self._obj_qadr] = np.asarray(self.cfg.object.pose_init, float)
        self._q_ref = q0.copy()
        self._dq_ref = np.zeros(self.n_joints)
        self._dq_cmd = np.zeros(self.n_joints)
        self._clear_delay_line()
        fx, fy, tz = self.cfg.object.wrench_ext
        d.xfrc_applied[self._obj_body] = [fx, fy, 0.0, 0.0, 0.0, tz]
        self._apply_servo()
        mujoco.mj_forward(m, d)
        n = round(self.params.settle_s / m.opt.timestep)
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
        """``(q [rad], object pose (x_m, y_m, theta_rad), forces (k, 2) [N])``: the true,
        noise-free state whatever the publish flags (for logs and experiments)."""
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
        """Per candidate link ``(f_n, f_t)`` [N], wire convention (module docstring)."""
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


__all__ = ["MujocoConfig", "MujocoPlant", "Scene", "rot90"]
