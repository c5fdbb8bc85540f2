"""Baseline implementations of the per-cycle law, for the benchmarks only.

The latency benchmark's baselines are the lean ones, written as well as a rival would write them
in an afternoon (STYLE: a slow baseline makes a ratio that says nothing):

- :class:`LeanPinocchioLaw`: Pinocchio's Python bindings, the same four calls per cycle as ours
  (``forwardKinematics(q, v, â)``, ``computeFrameJacobian``, ``getFrameClassicalAcceleration``,
  one ``rnea`` for M̂ â + ĥ), preallocated buffers, in-place numpy, no input checks.
- :class:`LeanFloatLaw`: the same with the per-axis task arithmetic in Python floats, faster than
  numpy calls on 3- to 6-vectors.
- :class:`LeanMujocoLaw` / :class:`LeanFloatMujocoLaw`: the same law on MuJoCo's minimal calls
  (``mj_kinematics``, ``mj_comPos``, ``mj_comVel``, ``mj_rne``, ``mj_jacSite``, ``mj_jacDot``).

First attempts, kept to show what the avoidable work costs (``*_first_attempt`` in the report):

- :class:`NaivePinocchioLaw`: ``computeAllTerms`` plus a ``triu`` symmetrisation of M that one
  ``rnea`` makes unnecessary, dense ``M @ a + nle``, six ``np.diag`` gain matrices built every
  cycle, list comprehensions, ``concatenate`` and fancy indexing, fresh arrays every cycle.
- :class:`MujocoLaw`: the same task-space code with M, h, J and J̇ from MuJoCo (``mj_fwdPosition``,
  ``mj_fwdVelocity``, ``mj_fullM``, ``mj_jacSite``, ``mj_jacDot``), ``vstack`` of the Jacobians.

Every one computes the same law as the controller (Jᵀ only); the MuJoCo ones on a MuJoCo model
built from the same Pinocchio model (:func:`build_mujoco_model`).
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
    """First-attempt Pinocchio-Python implementation of SPEC §2 (eqs. 2-6), Jᵀ only.

    Not the benchmark's baseline any more (:class:`LeanPinocchioLaw` is): kept as
    ``naive_first_attempt`` to show what its avoidable work costs.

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
    """The same law with the dynamics and kinematics computed by MuJoCo (first attempt).

    Not the benchmark's baseline any more (:class:`LeanMujocoLaw` is): kept as
    ``mujoco_first_attempt``.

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


# ----------------------------------------------------------------------------------------------
# The lean baselines: what a competent engineer writes in an afternoon (issue 12).
# ----------------------------------------------------------------------------------------------
_max_reduce = np.maximum.reduce


def _selector(index: np.ndarray) -> slice | np.ndarray:
    """A basic slice for consecutive ascending indices (a view, no copy), else the indices."""
    idx = [int(i) for i in index]
    if idx and idx == list(range(idx[0], idx[0] + len(idx))):
        return slice(idx[0], idx[0] + len(idx))
    return np.asarray(idx, dtype=np.intp)


def _pick(src: np.ndarray, sel: slice | np.ndarray, out: np.ndarray) -> np.ndarray:
    """``src[sel]``: a view for a slice, else gathered into ``out`` (no allocation)."""
    if type(sel) is slice:
        return src[sel]
    np.take(src, sel, axis=0, out=out, mode="clip")
    return out


class LeanTask:
    """Task-space half of the law with preallocated buffers and in-place numpy (no checks).

    Per cycle, from the task rows of X (position p, rotation R), Ẋ = J v, Ẍ and F_e::

        δ̈ = M_o⁻¹ (F_e − B_o δ̇ − K_o δ);  δ̇ += h δ̈;  δ += h δ̇           (eq. 6)
        e_d = X_d − X, e = X_m − X   (rotation rows: log3(R_d Rᵀ), log3(exp3(δ) R_d Rᵀ))
        ė = Ẋ_d + δ̇ − Ẋ;  ∫e += h e unless the last output saturated, within ±clamp
        F = M_o(Ẍ_d − Ẍ) + B_o(Ẋ_d − Ẋ) + K_o e_d + K_p e + K_v ė + K_i ∫e   (eqs. 4-5)

    Args:
        params: Law parameters (position rows first, rows 3-5 for a pose task).
    """

    def __init__(self, params: LawParams) -> None:
        p = params
        m = p.m
        self.m = m
        self.pose = p.pose
        self.npos = int(np.sum(p.rows < 3))
        self.pos_sel = _selector(p.rows[: self.npos])
        self.Mo, self.Bo, self.Ko = p.inertia.copy(), p.damping.copy(), p.stiffness.copy()
        self.Kp, self.Kv, self.Ki = p.kp.copy(), p.kv.copy(), p.ki.copy()
        self.inv_Mo = 1.0 / p.inertia
        self.clamp = p.integral_clamp.copy()
        self.neg_clamp = -self.clamp
        z = np.zeros
        self.x_d, self.xd_d, self.xdd_d = z(self.npos), z(m), z(m)
        self.R_d = np.eye(3)
        self.delta, self.delta_dot, self.integral = z(m), z(m), z(m)
        self.e_d, self.e, self.e_dot, self.vel_err = z(m), z(m), z(m), z(m)
        self.dd, self.t, self.F = z(m), z(m), z(m)
        self.p_sel = z(self.npos)
        self.RdRt, self.R_tmp = np.eye(3), np.eye(3)
        self.saturated = False

    def reset(self, position: np.ndarray, rotation: np.ndarray) -> None:
        """Target at the current pose (X_d := X, R_d := R), X_m := X_d, ∫e := 0."""
        self.x_d[:] = _pick(position, self.pos_sel, self.p_sel)
        self.R_d[:] = rotation
        for buf in (self.xd_d, self.xdd_d, self.delta, self.delta_dot, self.integral):
            buf.fill(0.0)
        self.saturated = False

    def force(self, h: float, position: np.ndarray, rotation: np.ndarray, x_dot: np.ndarray,
              x_ddot: np.ndarray, f_e: np.ndarray) -> np.ndarray:
        """Task force F (m,) of one cycle, integrating eq. 6 and ∫e by ``h`` [s] (0: neither)."""
        e_d, e, t, npos = self.e_d, self.e, self.t, self.npos
        np.subtract(self.x_d, _pick(position, self.pos_sel, self.p_sel), out=e_d[:npos])
        if h > 0.0:
            dd = self.dd
            np.multiply(self.Bo, self.delta_dot, out=dd)
            np.subtract(f_e, dd, out=dd)
            np.multiply(self.Ko, self.delta, out=t)
            dd -= t
            dd *= self.inv_Mo
            dd *= h
            self.delta_dot += dd
            np.multiply(self.delta_dot, h, out=t)
            self.delta += t
        np.add(e_d[:npos], self.delta[:npos], out=e[:npos])
        if self.pose:
            RdRt = np.matmul(self.R_d, rotation.T, out=self.RdRt)
            e_d[3:] = pin.log3(RdRt)
            e[3:] = pin.log3(np.matmul(pin.exp3(self.delta[3:]), RdRt, out=self.R_tmp))
        vel_err = np.subtract(self.xd_d, x_dot, out=self.vel_err)  # Ẋ_d − Ẋ
        np.add(vel_err, self.delta_dot, out=self.e_dot)  # ė = Ẋ_m − Ẋ
        integral = self.integral
        if h > 0.0 and not self.saturated:
            np.multiply(e, h, out=t)
            integral += t
            np.minimum(integral, self.clamp, out=integral)
            np.maximum(integral, self.neg_clamp, out=integral)
        F = np.subtract(self.xdd_d, x_ddot, out=self.F)
        F *= self.Mo
        for gain, err in ((self.Bo, vel_err), (self.Ko, e_d), (self.Kp, e), (self.Kv, self.e_dot),
                          (self.Ki, integral)):
            np.multiply(gain, err, out=t)
            F += t
        return F


class FloatTask:
    """:class:`LeanTask` with the per-axis arithmetic in Python floats (lists, one loop).

    For task dimensions of 3 to 6, a Python float operation costs a fraction of a numpy call
    on a small array, so the same maths runs faster as one loop over the axes; only the
    rotation logs (``pin.log3`` / ``exp3``) and the mat-vecs around it stay in numpy.

    Args:
        params: Law parameters (position rows first, rows 3-5 for a pose task).
    """

    def __init__(self, params: LawParams) -> None:
        p = params
        self.m = p.m
        self.pose = p.pose
        self.npos = int(np.sum(p.rows < 3))
        self.pos_axes = [int(r) for r in p.rows[: self.npos]]
        self.inv_mo = (1.0 / p.inertia).tolist()
        self.bo, self.ko = p.damping.tolist(), p.stiffness.tolist()
        # Per axis, for the force loop: (M_o, B_o, K_o, K_p, K_v, K_i, clamp).
        self.gains = list(zip(*(np.asarray(g, dtype=float).tolist() for g in (
            p.inertia, p.damping, p.stiffness, p.kp, p.kv, p.ki, p.integral_clamp))))
        m = self.m
        self.x_d = [0.0] * self.npos
        self.xd_d, self.xdd_d = [0.0] * m, [0.0] * m
        self.delta, self.delta_dot, self.integral = [0.0] * m, [0.0] * m, [0.0] * m
        self.R_d = np.eye(3)
        self.RdRt, self.R_tmp = np.eye(3), np.eye(3)
        self.d_rot = np.zeros(3)
        self.F = np.zeros(m)
        self.saturated = False

    def reset(self, position: np.ndarray, rotation: np.ndarray) -> None:
        """Target at the current pose (X_d := X, R_d := R), X_m := X_d, ∫e := 0."""
        pos = position.tolist()
        self.x_d = [pos[a] for a in self.pos_axes]
        self.R_d[:] = rotation
        m = self.m
        self.xd_d, self.xdd_d = [0.0] * m, [0.0] * m
        self.delta, self.delta_dot, self.integral = [0.0] * m, [0.0] * m, [0.0] * m
        self.saturated = False

    def force(self, h: float, position: np.ndarray, rotation: np.ndarray, x_dot: np.ndarray,
              x_ddot: np.ndarray, f_e: np.ndarray) -> np.ndarray:
        """As :meth:`LeanTask.force`; ``x_dot``, ``x_ddot``, ``f_e`` are the task rows (m,)."""
        delta, delta_dot = self.delta, self.delta_dot
        if h > 0.0:
            for i, (f, inv_m, b, k) in enumerate(zip(f_e.tolist(), self.inv_mo, self.bo, self.ko)):
                dv = delta_dot[i] + h * ((f - b * delta_dot[i] - k * delta[i]) * inv_m)
                delta_dot[i] = dv
                delta[i] += h * dv
        pos = position.tolist()
        e_d = [xd - pos[a] for xd, a in zip(self.x_d, self.pos_axes)]
        e = [ed + d for ed, d in zip(e_d, delta)]
        if self.pose:
            RdRt = np.matmul(self.R_d, rotation.T, out=self.RdRt)
            e_d += pin.log3(RdRt).tolist()
            self.d_rot[:] = delta[3:]
            e += pin.log3(np.matmul(pin.exp3(self.d_rot), RdRt, out=self.R_tmp)).tolist()
        integrate = h > 0.0 and not self.saturated
        integral = self.integral
        F = []
        for i, (xdot, xddot, xd_d, xdd_d, ed, ei, dv, g) in enumerate(zip(
                x_dot.tolist(), x_ddot.tolist(), self.xd_d, self.xdd_d, e_d, e, delta_dot,
                self.gains)):
            mo, bo, ko, kp, kv, ki, clamp = g
            vel_err = xd_d - xdot
            if integrate:
                s = integral[i] + h * ei
                integral[i] = clamp if s > clamp else (-clamp if s < -clamp else s)
            F.append(mo * (xdd_d - xddot) + bo * vel_err + ko * ed + kp * ei
                     + kv * (vel_err + dv) + ki * integral[i])
        self.F[:] = F
        return self.F


class _LeanArm:
    """Joint-space half shared by the lean laws: â, the world wrench, τ = base + Jᵀ F, clipping."""

    def _init_joint(self, nv: int, params: LawParams, float_task: bool) -> None:
        p = self.p = params
        self.task: LeanTask | FloatTask = FloatTask(p) if float_task else LeanTask(p)
        self.rate = -2.0 * math.pi * p.acc_cutoff_hz
        self.max_dt = p.max_dt
        self.a_hat, self.v_prev, self.tmp_nv, self.tau = (np.zeros(nv) for _ in range(4))
        self.limit, self.neg_limit = p.tau_limit.copy(), -p.tau_limit
        self.row_sel = _selector(p.rows)
        self.lever_on = p.pose and p.sensor_frame_id != p.frame_id
        self.fw, self.lever = np.zeros(6), np.zeros(3)
        m = p.m
        self.x_dot, self.x_ddot, self.f_e = np.zeros(m), np.zeros(m), np.zeros(m)

    def _estimate(self, v: np.ndarray, dt: float) -> float:
        """â ← â + α ((v − v_prev)/dt − â), α = 1 − exp(−2π f_c dt); returns h = min(dt, max_dt)."""
        h = 0.0
        if dt > 0.0:
            h = dt if dt < self.max_dt else self.max_dt
            alpha = 1.0 - math.exp(self.rate * dt)
            tmp, a_hat = self.tmp_nv, self.a_hat
            np.subtract(v, self.v_prev, out=tmp)
            tmp *= alpha / dt
            a_hat *= 1.0 - alpha
            a_hat += tmp
        self.v_prev[:] = v
        return h

    def _world_wrench(self, wrench: np.ndarray, R_s: np.ndarray, p_s: np.ndarray,
                      p_e: np.ndarray) -> np.ndarray:
        """Task rows of the sensed wrench in world axes (moment about the control point)."""
        fw = self.fw
        np.dot(R_s, wrench[:3], out=fw[:3])
        if self.p.pose:
            np.dot(R_s, wrench[3:], out=fw[3:])
            if self.lever_on:  # m_e = m_s + (p_s − p_e) × f, by hand (np.cross is slow on 3-vectors)
                rx, ry, rz = (p_s - p_e).tolist()
                fx, fy, fz = fw[:3].tolist()
                fw[3] += ry * fz - rz * fy
                fw[4] += rz * fx - rx * fz
                fw[5] += rx * fy - ry * fx
        return _pick(fw, self.row_sel, self.f_e)

    def _torque(self, base: np.ndarray, J: np.ndarray, F: np.ndarray) -> np.ndarray:
        """τ = base + Jᵀ F clipped to ±limit; remembers saturation for the anti-windup."""
        tau, tmp = self.tau, self.tmp_nv
        np.dot(F, J, out=tau)
        tau += base
        np.abs(tau, out=tmp)
        tmp -= self.limit
        sat = bool(_max_reduce(tmp) > 0.0)
        self.task.saturated = sat
        if sat:
            np.minimum(tau, self.limit, out=tau)
            np.maximum(tau, self.neg_limit, out=tau)
        return tau


class LeanPinocchioLaw(_LeanArm):
    """The law written lean on Pinocchio's Python bindings: the baseline a rival would write.

    Per cycle the same four Pinocchio calls as ours (``forwardKinematics(q, v, â)``,
    ``computeFrameJacobian``, ``getFrameClassicalAcceleration``, ``rnea(q, v, â)`` for
    M̂ â + ĥ; ``updateFramePlacement`` of the sensor frame when it differs), preallocated
    buffers, in-place numpy, task rows as views, no input checks; ``τ = rnea + Jᵀ F`` clipped.

    Args:
        model: Pinocchio model.
        params: Law parameters.
        float_task: Per-axis task arithmetic in Python floats (:class:`FloatTask`) instead of
            in-place numpy (:class:`LeanTask`).
    """

    def __init__(self, model: pin.Model, params: LawParams, float_task: bool = False) -> None:
        self.model = model
        self.data = model.createData()
        self._init_joint(model.nv, params, float_task)
        self.fid, self.sid = params.frame_id, params.sensor_frame_id
        oMf, oMs = self.data.oMf[self.fid], self.data.oMf[self.sid]
        self.p_e, self.R = oMf.translation, oMf.rotation  # views, refreshed in place
        self.p_s, self.R_s = oMs.translation, oMs.rotation
        self.J = np.zeros((params.m, model.nv))

    def reset(self, q: np.ndarray, v: np.ndarray) -> None:
        """Activate at (q, v): target at the current pose, â := 0.

        Args:
            q: Joint positions (nq,) [rad].
            v: Joint velocities (nv,) [rad/s].
        """
        pin.framesForwardKinematics(self.model, self.data, q)
        self.task.reset(self.p_e, self.R)
        self.a_hat.fill(0.0)
        self.v_prev[:] = v

    def update(self, q: np.ndarray, v: np.ndarray, wrench: np.ndarray, dt: float) -> np.ndarray:
        """One control cycle (arguments as :meth:`NaivePinocchioLaw.update`).

        Returns:
            Joint torques (nv,) [N·m]: the law's own buffer, overwritten by the next cycle.
        """
        model, data, a_hat = self.model, self.data, self.a_hat
        h = self._estimate(v, dt)
        pin.forwardKinematics(model, data, q, v, a_hat)
        J = _pick(pin.computeFrameJacobian(model, data, q, self.fid, LWA), self.row_sel, self.J)
        if self.sid != self.fid:
            pin.updateFramePlacement(model, data, self.sid)
        acc = pin.getFrameClassicalAcceleration(model, data, self.fid, LWA).vector
        x_ddot = _pick(acc, self.row_sel, self.x_ddot)
        x_dot = np.dot(J, v, out=self.x_dot)
        f_e = self._world_wrench(wrench, self.R_s, self.p_s, self.p_e)
        F = self.task.force(h, self.p_e, self.R, x_dot, x_ddot, f_e)
        return self._torque(pin.rnea(model, data, q, v, a_hat), J, F)


class LeanMujocoLaw(_LeanArm):
    """The law written lean on MuJoCo: its minimal calls, the same task half as the lean Pinocchio.

    Per cycle: ``mj_kinematics``, ``mj_comPos``, ``mj_comVel`` (what the next three need),
    ``mj_rne(flg_acc=1)`` with ``qacc = â`` for M â + h (plus ``armature · â``, which
    ``mj_rne`` leaves out and ``mj_fullM`` includes), ``mj_jacSite`` and ``mj_jacDot`` at the
    control point (Ẍ = J â + J̇ v); no ``mj_fullM``, no dense M. The MuJoCo model is
    :func:`build_mujoco_model` of the same Pinocchio model.

    Args:
        model: Pinocchio model (1-DOF joints; continuous joints map onto hinges).
        params: Law parameters.
        float_task: As :class:`LeanPinocchioLaw`.
    """

    def __init__(self, model: pin.Model, params: LawParams, float_task: bool = False) -> None:
        import mujoco

        self.mj = mujoco
        nv = model.nv
        self._init_joint(nv, params, float_task)
        fids = [params.frame_id, params.sensor_frame_id]
        self.m, (self.site, self.sensor_site) = build_mujoco_model(model, fids)
        self.d = mujoco.MjData(self.m)
        self.body = int(self.m.site_bodyid[self.site])
        d = self.d
        self.p_e, self.R = d.site_xpos[self.site], d.site_xmat[self.site].reshape(3, 3)
        self.p_s = d.site_xpos[self.sensor_site]
        self.R_s = d.site_xmat[self.sensor_site].reshape(3, 3)
        self.J6, self.Jd6 = np.zeros((6, nv)), np.zeros((6, nv))
        self.J = _pick(self.J6, self.row_sel, np.zeros((params.m, nv)))
        self.Jd = _pick(self.Jd6, self.row_sel, np.zeros((params.m, nv)))
        # Rotation rows of J only for a pose task (mj_jac* skip a None block).
        self.jacr = self.J6[3:] if params.pose else None
        self.jdr = self.Jd6[3:] if params.pose else None
        self.armature = self.m.dof_armature.copy()
        self.armature_on = bool(self.armature.any())
        self.rne = np.zeros(nv)
        self.tmp_m = np.zeros(params.m)
        # Continuous joints (nq = 2: cos, sin) become hinge angles; other joints copy through
        # (one slice copy when Pinocchio's q and MuJoCo's qpos have the same layout).
        self.direct: list[tuple[int, int]] = []
        self.continuous: list[tuple[int, int]] = []
        for j in range(1, model.njoints):
            jid = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_JOINT, model.names[j])
            pair = (model.joints[j].idx_q, int(self.m.jnt_qposadr[jid]))
            (self.continuous if model.joints[j].nq == 2 else self.direct).append(pair)
        self.q_direct = not self.continuous and all(iq == adr for iq, adr in self.direct)

    def _set_qpos(self, q: np.ndarray) -> None:
        if self.q_direct:
            self.d.qpos[:] = q
            return
        qpos = self.d.qpos
        for iq, adr in self.direct:
            qpos[adr] = q[iq]
        for iq, adr in self.continuous:
            qpos[adr] = math.atan2(q[iq + 1], q[iq])

    def reset(self, q: np.ndarray, v: np.ndarray) -> None:
        """See :meth:`LeanPinocchioLaw.reset` (the target pose is read from MuJoCo)."""
        self._set_qpos(q)
        self.mj.mj_kinematics(self.m, self.d)
        self.task.reset(self.p_e, self.R)
        self.a_hat.fill(0.0)
        self.v_prev[:] = v

    def update(self, q: np.ndarray, v: np.ndarray, wrench: np.ndarray, dt: float) -> np.ndarray:
        """One control cycle (arguments and result as :meth:`LeanPinocchioLaw.update`)."""
        mj, m, d, a_hat = self.mj, self.m, self.d, self.a_hat
        h = self._estimate(v, dt)
        self._set_qpos(q)
        d.qvel[:] = v
        d.qacc[:] = a_hat
        mj.mj_kinematics(m, d)
        mj.mj_comPos(m, d)
        mj.mj_comVel(m, d)
        mj.mj_rne(m, d, 1, self.rne)
        mj.mj_jacSite(m, d, self.J6[:3], self.jacr, self.site)
        mj.mj_jacDot(m, d, self.Jd6[:3], self.jdr, self.p_e, self.body)
        J, Jd, sel = self.J, self.Jd, self.row_sel
        if type(sel) is not slice:
            np.take(self.J6, sel, axis=0, out=J)
            np.take(self.Jd6, sel, axis=0, out=Jd)
        x_dot = np.dot(J, v, out=self.x_dot)
        x_ddot = np.dot(J, a_hat, out=self.x_ddot)
        x_ddot += np.dot(Jd, v, out=self.tmp_m)
        f_e = self._world_wrench(wrench, self.R_s, self.p_s, self.p_e)
        F = self.task.force(h, self.p_e, self.R, x_dot, x_ddot, f_e)
        base = self.rne
        if self.armature_on:
            np.multiply(self.armature, a_hat, out=self.tmp_nv)
            base += self.tmp_nv
        return self._torque(base, J, F)


class LeanFloatLaw(LeanPinocchioLaw):
    """:class:`LeanPinocchioLaw` with the per-axis task arithmetic in Python floats (:class:`FloatTask`)."""

    def __init__(self, model: pin.Model, params: LawParams) -> None:
        super().__init__(model, params, float_task=True)


class LeanFloatMujocoLaw(LeanMujocoLaw):
    """:class:`LeanMujocoLaw` with the per-axis task arithmetic in Python floats (:class:`FloatTask`)."""

    def __init__(self, model: pin.Model, params: LawParams) -> None:
        super().__init__(model, params, float_task=True)
