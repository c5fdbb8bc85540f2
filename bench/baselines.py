"""Baseline implementations of the per-cycle law, for the benchmarks only.

- :class:`NaivePinocchioLaw`: what a user would first write with Pinocchio's Python bindings:
  ``computeAllTerms``, dense ``M @ a + nle``, gain matrices built with ``np.diag``, fresh arrays
  every cycle. The same law as the controller (Jᵀ only).
- :class:`MujocoLaw`: the same law with M, h, J and J̇ from MuJoCo (``mj_fullM``, ``qfrc_bias``,
  ``mj_jacSite``, ``mj_jacDot``) on a MuJoCo model built from the same Pinocchio model.
- :class:`ResolvedAccelerationLaw`: resolved-acceleration control through J⁺ or damped least
  squares, the singularity benchmark's baselines. It inverts the Jacobian; this lives here, never in
  ``controller/``, which uses Jᵀ only (paper §IV(2)).

The per-cycle algorithm shared by every implementation is spelled out in ``bench/cpp/law.cpp``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pinocchio as pin

from bench.common import LawParams

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class TaskState:
    """Task-space state and maths shared by the Python baselines (plain numpy, fresh arrays).

    Holds the target (X_d, R_d, Ẋ_d, Ẍ_d), the virtual reference deviation δ = X_m − X_d
    (eq. 6), the integral of e and the acceleration estimate, and computes the task force

        F = M_o(Ẍ_d − Ẍ) + B_o(Ẋ_d − Ẋ) + K_o(X_d − X) + K_p e + K_v ė + K_i ∫e,  e = X_m − X.

    Args:
        params: Law parameters.
        nv: Number of joint velocities.
    """

    def __init__(self, params: LawParams, nv: int) -> None:
        self.p = params
        m = params.m
        self.v_prev = np.zeros(nv)
        self.a_hat = np.zeros(nv)
        self.delta = np.zeros(m)
        self.delta_dot = np.zeros(m)
        self.delta_ddot = np.zeros(m)
        self.integral = np.zeros(m)
        self.x_d = np.zeros(m)
        self.R_d = np.eye(3)
        self.xd_d = np.zeros(m)
        self.xdd_d = np.zeros(m)
        self.e = np.zeros(m)
        self.saturated = False

    def reset(self, position: np.ndarray, rotation: np.ndarray, v: np.ndarray) -> None:
        """Target at the current pose, X_m := X_d, ∫e := 0, â := 0.

        Args:
            position: Control-point position (3,) [m].
            rotation: Control-point orientation (3, 3).
            v: Joint velocities (nv,) [rad/s].
        """
        self.x_d = np.array([position[r] if r < 3 else 0.0 for r in self.p.rows])
        self.R_d = np.array(rotation, dtype=float)
        self.xd_d = np.zeros(self.p.m)
        self.xdd_d = np.zeros(self.p.m)
        self.delta = np.zeros(self.p.m)
        self.delta_dot = np.zeros(self.p.m)
        self.integral = np.zeros(self.p.m)
        self.a_hat = np.zeros_like(self.a_hat)
        self.v_prev = np.array(v, dtype=float)
        self.saturated = False

    def estimate_acceleration(self, v: np.ndarray, dt: float) -> float:
        """Low-pass finite difference of v into ``a_hat``; returns the step h = min(dt, max_dt)."""
        h = 0.0
        if dt > 0.0:
            h = min(dt, self.p.max_dt)
            alpha = 1.0 - math.exp(-2.0 * math.pi * self.p.acc_cutoff_hz * dt)
            self.a_hat = self.a_hat + alpha * ((v - self.v_prev) / dt - self.a_hat)
        self.v_prev = v.copy()
        return h

    def world_wrench(self, wrench: np.ndarray, R_s: np.ndarray, p_s: np.ndarray,
                     p_e: np.ndarray) -> np.ndarray:
        """Task rows of the sensed wrench in world axes (moment about the control point)."""
        f = R_s @ wrench[:3]
        mom = R_s @ wrench[3:]
        if self.p.pose and self.p.sensor_frame_id != self.p.frame_id:
            mom = mom + np.cross(p_s - p_e, f)
        return np.concatenate([f, mom])[self.p.rows]

    def errors(self, position: np.ndarray, rotation: np.ndarray, f_e: np.ndarray,
               h: float) -> tuple[np.ndarray, np.ndarray]:
        """Integrate eq. 6 by h and return (X_d − X, X_m − X)."""
        p = self.p
        if h > 0.0:
            self.delta_ddot = (f_e - p.damping * self.delta_dot - p.stiffness * self.delta) / p.inertia
            self.delta_dot = self.delta_dot + h * self.delta_ddot
            self.delta = self.delta + h * self.delta_dot
        e_d = np.array([self.x_d[i] - position[r] if r < 3 else 0.0 for i, r in enumerate(p.rows)])
        e = e_d + self.delta
        if p.pose:
            RdRt = self.R_d @ rotation.T
            e_d[3:] = pin.log3(RdRt)
            e[3:] = pin.log3(pin.exp3(self.delta[3:]) @ RdRt)
        return e_d, e

    def force(self, e_d: np.ndarray, e: np.ndarray, x_dot: np.ndarray, x_ddot: np.ndarray,
              h: float) -> np.ndarray:
        """Task force F of eqs. 4-5 (integrating ∫e unless the last output saturated)."""
        p = self.p
        Mo, Bo, Ko = np.diag(p.inertia), np.diag(p.damping), np.diag(p.stiffness)
        Kp, Kv, Ki = np.diag(p.kp), np.diag(p.kv), np.diag(p.ki)
        e_dot = self.xd_d + self.delta_dot - x_dot
        if h > 0.0 and not self.saturated:
            self.integral = np.clip(self.integral + h * e, -p.integral_clamp, p.integral_clamp)
        self.e = e
        return (Mo @ (self.xdd_d - x_ddot) + Bo @ (self.xd_d - x_dot) + Ko @ e_d
                + Kp @ e + Kv @ e_dot + Ki @ self.integral)

    def clamp(self, tau: np.ndarray) -> np.ndarray:
        """Clamp to the torque limits, remembering saturation for the anti-windup."""
        self.saturated = bool(np.any(np.abs(tau) > self.p.tau_limit))
        return np.clip(tau, -self.p.tau_limit, self.p.tau_limit)


class NaivePinocchioLaw:
    """Straightforward Pinocchio-Python implementation of SPEC §2 (eqs. 2-6), Jᵀ only.

    ``tau = M(q) a_hat + h(q, v) + Jᵀ F``, clamped to the torque limits; M, h and the joint
    Jacobians from ``computeAllTerms``, a second kinematics pass at ``(q, v, a_hat)`` for Ẍ,
    gain matrices from ``np.diag``, fresh arrays every cycle.

    Args:
        model: Pinocchio model.
        params: Law parameters.
    """

    def __init__(self, model: pin.Model, params: LawParams) -> None:
        self.model = model
        self.data = model.createData()
        self.p = params
        self.s = TaskState(params, model.nv)

    def reset(self, q: np.ndarray, v: np.ndarray) -> None:
        """Activate at (q, v): target at the current pose.

        Args:
            q: Joint positions (nq,) [rad].
            v: Joint velocities (nv,) [rad/s].
        """
        pin.forwardKinematics(self.model, self.data, q)
        oMf = pin.updateFramePlacement(self.model, self.data, self.p.frame_id)
        self.s.reset(oMf.translation, oMf.rotation, v)

    def update(self, q: np.ndarray, v: np.ndarray, wrench: np.ndarray, dt: float) -> np.ndarray:
        """One control cycle.

        Args:
            q: Joint positions (nq,) [rad].
            v: Joint velocities (nv,) [rad/s].
            wrench: Wrench acting on the arm, sensor frame (6,) [N, N·m].
            dt: Period [s] (0 on the first call).

        Returns:
            Joint torques (nv,) [N·m], a fresh array.
        """
        p, model, data, s = self.p, self.model, self.data, self.s
        h = s.estimate_acceleration(v, dt)
        pin.computeAllTerms(model, data, q, v)  # M (upper triangle), nle, joint Jacobians
        M = np.triu(data.M) + np.triu(data.M, 1).T
        nle = data.nle.copy()
        pin.forwardKinematics(model, data, q, v, s.a_hat)
        pin.updateFramePlacements(model, data)
        oMf = data.oMf[p.frame_id]
        oMs = data.oMf[p.sensor_frame_id]
        J = pin.getFrameJacobian(model, data, p.frame_id, LWA)[p.rows, :]
        x_dot = J @ v
        x_ddot = pin.getFrameClassicalAcceleration(model, data, p.frame_id, LWA).vector[p.rows]
        f_e = s.world_wrench(wrench, oMs.rotation, oMs.translation, oMf.translation)
        e_d, e = s.errors(oMf.translation, oMf.rotation, f_e, h)
        F = s.force(e_d, e, x_dot, x_ddot, h)
        return s.clamp(M @ s.a_hat + nle + J.T @ F)


def _joint_axis(joint: Any) -> tuple[str, np.ndarray]:
    """MuJoCo joint type and axis of a 1-DOF Pinocchio joint.

    Args:
        joint: A ``pin.JointModel``.

    Returns:
        ``("hinge" | "slide", axis (3,))``.

    Raises:
        ValueError: For joints with more than one degree of freedom.
    """
    name = joint.shortname()
    if joint.nv != 1:
        raise ValueError(f"MuJoCo baseline supports 1-DOF joints only, got {name}")
    kind = "slide" if name.startswith("JointModelP") else "hinge"
    for suffix, axis in (("X", (1.0, 0.0, 0.0)), ("Y", (0.0, 1.0, 0.0)), ("Z", (0.0, 0.0, 1.0))):
        if name.endswith(suffix) and "Unaligned" not in name:
            return kind, np.array(axis)
    if hasattr(joint, "axis"):
        return kind, np.asarray(joint.axis, dtype=float).ravel()
    # JointModelComposite / Mimic etc. are not expected on these arms.
    raise ValueError(f"cannot read the axis of {name}")


def mujoco_available() -> str | None:
    """None when MuJoCo's bindings import, else the reason (with the install command)."""
    try:
        import mujoco  # noqa: F401
    except ImportError as exc:  # pragma: no cover - depends on the machine
        return f"mujoco not importable ({exc}): pip install mujoco"
    return None


def build_mujoco_model(model: pin.Model, frame_ids: list[int]) -> tuple[Any, list[int]]:
    """Build a MuJoCo model with the same kinematic tree, inertias and armature.

    Meshes, visuals and collisions are left out (there are no geoms: only the inertial
    properties matter for M, h and J). Building from the Pinocchio model rather than re-reading the
    URDF gives MuJoCo exactly the controller's model, joints locked by ``load_robot`` included.

    Args:
        model: Pinocchio model with 1-DOF joints.
        frame_ids: Pinocchio frames to expose as MuJoCo sites (control point, sensor).

    Returns:
        ``(mjModel, site_ids)`` with one site per requested frame.
    """
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = model.name or "arm"
    spec.option.gravity = np.asarray(model.gravity.linear, dtype=float)
    spec.option.timestep = 1e-3
    bodies: list[Any] = [spec.worldbody]
    for j in range(1, model.njoints):
        parent = bodies[model.parents[j]]
        placement = model.jointPlacements[j]
        quat = pin.Quaternion(placement.rotation)
        body = parent.add_body()
        body.name = f"body_{model.names[j]}"
        body.pos = placement.translation.copy()
        body.quat = np.array([quat.w, quat.x, quat.y, quat.z])
        inertia = model.inertias[j]
        mass = max(float(inertia.mass), 1e-6)  # [kg] MuJoCo needs positive mass on moving bodies
        body.mass = mass
        body.ipos = np.asarray(inertia.lever, dtype=float).copy()
        rot = np.asarray(inertia.inertia, dtype=float) + 1e-9 * np.eye(3)  # [kg·m²] keep it PD
        body.fullinertia = np.array([rot[0, 0], rot[1, 1], rot[2, 2], rot[0, 1], rot[0, 2], rot[1, 2]])
        body.explicitinertial = True
        kind, axis = _joint_axis(model.joints[j])
        jnt = body.add_joint()
        jnt.name = model.names[j]
        jnt.type = mujoco.mjtJoint.mjJNT_HINGE if kind == "hinge" else mujoco.mjtJoint.mjJNT_SLIDE
        jnt.axis = axis
        jnt.armature = float(model.armature[model.joints[j].idx_v])
        bodies.append(body)
    sites = []
    for n, fid in enumerate(frame_ids):
        frame = model.frames[fid]
        parent = bodies[frame.parentJoint]
        quat = pin.Quaternion(frame.placement.rotation)
        site = parent.add_site()
        site.name = f"site_{n}_{frame.name}"
        site.pos = frame.placement.translation.copy()
        site.quat = np.array([quat.w, quat.x, quat.y, quat.z])
        sites.append(site.name)
    mj_model = spec.compile()
    site_ids = [mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, s) for s in sites]
    return mj_model, site_ids


class MujocoLaw:
    """The same law with the dynamics and kinematics computed by MuJoCo.

    Per cycle: ``mj_fwdPosition``, ``mj_fwdVelocity`` (``qfrc_bias`` = h), ``mj_fullM``,
    ``mj_jacSite`` and ``mj_jacDot`` at the control point, then the same task-space maths as
    :class:`NaivePinocchioLaw`; ``tau = M a_hat + h + Jᵀ F``.

    Args:
        model: Pinocchio model (1-DOF joints; continuous joints map onto hinges).
        params: Law parameters.
    """

    def __init__(self, model: pin.Model, params: LawParams) -> None:
        import mujoco

        self.mj = mujoco
        self.pmodel = model
        self.p = params
        fids = [params.frame_id, params.sensor_frame_id]
        self.m, (self.site, self.sensor_site) = build_mujoco_model(model, fids)
        self.d = mujoco.MjData(self.m)
        self.body = int(self.m.site_bodyid[self.site])
        nv = model.nv
        self.M = np.zeros((nv, nv))
        self.jacp = np.zeros((3, nv))
        self.jacr = np.zeros((3, nv))
        self.jdp = np.zeros((3, nv))
        self.jdr = np.zeros((3, nv))
        # qpos layout: Pinocchio joint j -> MuJoCo qpos address; nq = 2 joints are (cos, sin).
        self._qmap = []
        for j in range(1, model.njoints):
            jid = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_JOINT, model.names[j])
            self._qmap.append((model.joints[j].idx_q, model.joints[j].nq,
                               int(self.m.jnt_qposadr[jid])))
        self.s = TaskState(params, model.nv)

    def to_mujoco_qpos(self, q: np.ndarray) -> np.ndarray:
        """Convert a Pinocchio configuration (nq,) into MuJoCo's qpos (angles)."""
        out = np.zeros(self.m.nq)
        for iq, nq, adr in self._qmap:
            out[adr] = math.atan2(q[iq + 1], q[iq]) if nq == 2 else q[iq]
        return out

    def dynamics(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """M(q) and h(q, v) from MuJoCo (for cross-checks).

        Args:
            q: Pinocchio configuration (nq,).
            v: Velocities (nv,).

        Returns:
            ``(M, h)``.
        """
        self.d.qpos[:] = self.to_mujoco_qpos(q)
        self.d.qvel[:] = v
        self.mj.mj_fwdPosition(self.m, self.d)
        self.mj.mj_fwdVelocity(self.m, self.d)
        self.mj.mj_fullM(self.m, self.d, self.M)
        return self.M.copy(), self.d.qfrc_bias.copy()

    def reset(self, q: np.ndarray, v: np.ndarray) -> None:
        """See :meth:`NaivePinocchioLaw.reset` (the target pose is read from MuJoCo)."""
        self.d.qpos[:] = self.to_mujoco_qpos(q)
        self.mj.mj_kinematics(self.m, self.d)
        self.s.reset(self.d.site_xpos[self.site].copy(),
                     self.d.site_xmat[self.site].reshape(3, 3).copy(), v)

    def update(self, q: np.ndarray, v: np.ndarray, wrench: np.ndarray, dt: float) -> np.ndarray:
        """One control cycle (arguments as :meth:`NaivePinocchioLaw.update`)."""
        mj, m, d, p, s = self.mj, self.m, self.d, self.p, self.s
        h = s.estimate_acceleration(v, dt)
        d.qpos[:] = self.to_mujoco_qpos(q)
        d.qvel[:] = v
        mj.mj_fwdPosition(m, d)
        mj.mj_fwdVelocity(m, d)
        mj.mj_fullM(m, d, self.M)
        mj.mj_jacSite(m, d, self.jacp, self.jacr, self.site)
        pos = d.site_xpos[self.site]
        mj.mj_jacDot(m, d, self.jdp, self.jdr, pos, self.body)
        J = np.vstack([self.jacp, self.jacr])[p.rows]
        Jdot = np.vstack([self.jdp, self.jdr])[p.rows]
        x_dot = J @ v
        x_ddot = J @ s.a_hat + Jdot @ v
        R = d.site_xmat[self.site].reshape(3, 3)
        R_s = d.site_xmat[self.sensor_site].reshape(3, 3)
        f_e = s.world_wrench(wrench, R_s, d.site_xpos[self.sensor_site], pos)
        e_d, e = s.errors(pos, R, f_e, h)
        F = s.force(e_d, e, x_dot, x_ddot, h)
        return s.clamp(self.M @ s.a_hat + d.qfrc_bias + J.T @ F)


class ResolvedAccelerationLaw:
    """Resolved-acceleration impedance control through J⁺ or damped least squares (baseline).

    The commanded task acceleration gives the same error dynamics as SPEC eq. 8 about the
    virtual reference X_m (eq. 6):

        Ẍ* = Ẍ_m + M_o⁻¹ [ (B_o + K_v)(Ẋ_m − Ẋ) + (K_o + K_p)(X_m − X) + K_i ∫(X_m − X) ]
        a*  = J# (Ẍ* − J̇ v),   J# = J⁺ (SVD pseudo-inverse) or Jᵀ (J Jᵀ + λ² I)⁻¹
        τ   = M(q) a* + h(q, v)        (one rnea; not clamped here, so the demand is visible)

    Args:
        model: Pinocchio model.
        params: Law parameters (same target impedance and compensator as ours).
        damping: λ of damped least squares [m]; None for the plain pseudo-inverse.
    """

    def __init__(self, model: pin.Model, params: LawParams, damping: float | None = None) -> None:
        self.model = model
        self.data = model.createData()
        self.p = params
        self.lam = damping
        self.s = TaskState(params, model.nv)

    def reset(self, q: np.ndarray, v: np.ndarray) -> None:
        """See :meth:`NaivePinocchioLaw.reset`."""
        pin.forwardKinematics(self.model, self.data, q)
        oMf = pin.updateFramePlacement(self.model, self.data, self.p.frame_id)
        self.s.reset(oMf.translation, oMf.rotation, v)

    def set_target(self, x_d: np.ndarray, xd_d: np.ndarray | None = None,
                   xdd_d: np.ndarray | None = None, R_d: np.ndarray | None = None) -> None:
        """Move the target (position rows; ``R_d`` for a pose task), as the controller's."""
        s, m = self.s, self.p.m
        npos = int(np.sum(self.p.rows < 3))
        s.x_d[:npos] = np.asarray(x_d, dtype=float)
        s.xd_d = np.zeros(m) if xd_d is None else np.asarray(xd_d, dtype=float).copy()
        s.xdd_d = np.zeros(m) if xdd_d is None else np.asarray(xdd_d, dtype=float).copy()
        if R_d is not None:
            s.R_d = np.asarray(R_d, dtype=float).copy()

    def update(self, q: np.ndarray, v: np.ndarray, wrench: np.ndarray, dt: float) -> np.ndarray:
        """One control cycle (arguments as :meth:`NaivePinocchioLaw.update`)."""
        p, model, data, s = self.p, self.model, self.data, self.s
        h = s.estimate_acceleration(v, dt)
        pin.forwardKinematics(model, data, q, v, np.zeros(model.nv))
        pin.computeJointJacobians(model, data)
        pin.updateFramePlacements(model, data)
        oMf, oMs = data.oMf[p.frame_id], data.oMf[p.sensor_frame_id]
        J = pin.getFrameJacobian(model, data, p.frame_id, LWA)[p.rows]
        x_dot = J @ v
        jdot_v = pin.getFrameClassicalAcceleration(model, data, p.frame_id, LWA).vector[p.rows]
        f_e = s.world_wrench(wrench, oMs.rotation, oMs.translation, oMf.translation)
        e_d, e = s.errors(oMf.translation, oMf.rotation, f_e, h)
        e_dot = s.xd_d + s.delta_dot - x_dot
        if h > 0.0:
            s.integral = np.clip(s.integral + h * e, -p.integral_clamp, p.integral_clamp)
        xdd_star = s.xdd_d + s.delta_ddot + (
            (p.damping + p.kv) * e_dot + (p.stiffness + p.kp) * e + p.ki * s.integral
        ) / p.inertia
        rhs = xdd_star - jdot_v
        if self.lam is None:
            a_star = np.linalg.pinv(J) @ rhs
        else:
            a_star = J.T @ np.linalg.solve(J @ J.T + self.lam**2 * np.eye(p.m), rhs)
        s.e = e
        return pin.rnea(model, data, q, v, a_star).copy()
