"""Torque-based impedance control stabilised by a PID endpoint-motion compensator (SPEC §2).

Per control cycle, with ``â`` the joint acceleration estimated from measured velocities::

    τ = M̂(q) â + ĥ(q, v)                                             (2)  one ``rnea(q, v, â)``
      + Jᵀ [M_o (Ẍ_d − Ẍ) + B_o (Ẋ_d − Ẋ) + K_o (X_d − X)]            (4)  U_o
      + Jᵀ [K_p (X_m − X) + K_v (Ẋ_m − Ẋ) + K_i ∫(X_m − X) dt]        (5)  U_c
    M_o (Ẍ_m − Ẍ_d) + B_o (Ẋ_m − Ẋ_d) + K_o (X_m − X_d) = F_e          (6)  virtual reference

with ``Ẍ = J â + J̇ v`` the classical acceleration of the control frame. Only the transposed
Jacobian is used: no inverse kinematics, no J⁻¹, no pseudo-inverse.

The virtual reference is kept as its deviation ``δ = X_m − X_d`` from the target, so eq. 6
becomes ``M_o δ̈ + B_o δ̇ + K_o δ = F_e``, integrated each cycle (semi-implicit Euler). On
rotational axes (6-D task) δ is a rotation vector: ``R_m = exp(δ) R_d`` and the position-like
errors are ``log(R_d Rᵀ)`` and ``log(R_m Rᵀ)``, in world axes.

The controller is real-time safe: every buffer is allocated in ``__init__``; ``update`` works in
place and returns a read-only view of its torque buffer.

Implementation: the task-space part of a cycle is three small matrix–vector products over one
stacked vector ``z`` (blocks of n = task dimension), so that a cycle costs few numpy calls::

    z = [Ẍ, Ẋ, X, F_e, δ, δ̇, ∫e, Ẍ_d, Ẋ_d, X_d, c]
    δ̈ = D z          (eq. 6)      then  δ̇ += h δ̈,  δ += h δ̇     (semi-implicit Euler)
    e = E z = X_d + δ − X + c     then  ∫e += h e  (clamped: anti-windup)
    F = H z = M_o(Ẍ_d − Ẍ) + B_o(Ẋ_d − Ẋ) + K_o(X_d − X) + K_p e + K_v ė + K_i ∫e

On rotational axes X holds −log(R_d Rᵀ) (X_d stays 0) and ``c = log(exp(δ) R_d Rᵀ) − δ −
log(R_d Rᵀ)`` corrects the first-order composition, so both errors are the exact log maps.
"""

from __future__ import annotations

import math
import os
import typing

import numpy as np
import pinocchio as pin

from controller.allocation import AllocationConfig, TorqueAllocator, compute_minverse
from controller.checks import (  # noqa: F401  (the bounds are re-exported: controller.law.MAX_*)
    MAX_JOINT_POSITION,
    MAX_JOINT_VELOCITY,
    MAX_WRENCH,
    UNIT_NORM_TOLERANCE,
    StateCheck,
    all_finite,
    as_vector,
    chain_reach,
    check_target,
    coerce,
    is_number,
    joint_stiffness,
    joint_vector,
    nonfinite_block,
    nonnegative_joint_vector,
    selector,
    torque_limit_vector,
)
from controller.errors import ConfigError, InvalidGainError, InvalidStateError
from controller.gains import (
    ACCELERATION_FILTER_HZ,
    ArrayLike,
    CompensatorGains,
    TargetImpedance,
    check_mode,
)
from controller.robots import Robot
from controller.schedule import GainSchedule
from controller.task import TaskSpace

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_F64 = np.dtype(np.float64)
_max_reduce = np.maximum.reduce

# Rows of the gain matrix ``_gain``: [M_o, B_o, K_o, K_p, K_v, K_i].
_ACC, _VEL, _POS, _EPOS, _EVEL, _EINT = range(6)
# Blocks of the stacked cycle vector ``z`` (module docstring).
_Z_ACC, _Z_VEL, _Z_POS, _Z_FEXT, _Z_DEL, _Z_DELV, _Z_INT, _Z_ACCD, _Z_VELD, _Z_POSD, _Z_CORR = range(11)
_NZ = 11
_BACKENDS = ("python", "native", "auto")
_native_warned: set[str] = set()
_Z_NAMES = ("Ẍ (measured task acceleration)", "Ẋ (measured task velocity)", "X (measured task "
            "position)", "F_e (wrench in world axes)", "δ = X_m − X_d", "δ̇", "∫e dt",
            "Ẍ_d (xdd_d)", "Ẋ_d (xd_d)", "X_d (x_d)", "log-map correction")


class ImpedanceController:
    """The control law of the paper, one instance per arm and task.

    Args:
        robot: The controller's nominal model, control frame and sensor frame.
        task: The task coordinates controlled: a :class:`TaskSpace` or its spec ("xz", "pose").
        impedance: Target impedance (one value, or one per task axis).
        compensator: PD/PID gains; defaults to the paper's 2.0 Hz / ζ 0.7 design.
        mode: ``"conventional"`` (U_c = 0), ``"pd"`` or ``"pid"``.
        acceleration_filter_hz: Cut-off of the first-order low-pass filter on the finite
            difference of measured velocities that estimates ``â`` [Hz].
        joint_damping: Joint-space damping ``−D v`` added to τ [N·m·s/rad] (scalar or (nv,));
            damps the null space of redundant arms. 0 gives the paper's law exactly.
        posture_stiffness: Opt-in joint-space posture term ``K_q (q_posture − q)`` added to τ
            [N·m/rad]: a scalar, one spring per joint (nv,), or a symmetric positive
            semi-definite (nv, nv) matrix (a constant chosen at design time, e.g. springs that
            act in the null space of the task at home: ``P diag(k) P``); with
            ``joint_damping`` it holds the null space of a redundant arm without inverting J
            (docs/VALIDATION.md). 0 (default): no term.
            The posture error is the tangent vector ``pin.difference(q, q_posture)`` (nv,), so
            continuous joints (nq = 2, nv = 1) take the shortest angle; it is computed without
            allocating for revolute, prismatic and continuous joints, and with one transient
            ``pin.difference`` vector per cycle for any other joint type (none after
            :func:`~controller.robots.load_urdf` has fixed floating roots).
        q_posture: Posture of that term (nq,) [rad]; ``None``: the configuration at ``reset``.
        switch_time: Duration of the bumpless ramp between compensator modes [s].
        max_dt: Longest period integrated in one step [s]; a longer measured period (a stall)
            is integrated as ``max_dt``.
        torque_limit: Output torque bound per joint [N·m]; defaults to ``robot.torque_limit``.
            Read back as a read-only array; change it with :meth:`set_torque_limit`.
        schedule: Opt-in contact gain schedule (paper §IV(4), :class:`GainSchedule`): each cycle
            it turns the measured task force magnitude into a scale s and the compensator gains
            are ``s · (K_p, K_v, K_i)`` (on top of the mode ramp). When s changes, the integral
            state is rescaled by s_old/s_new so that K_i ∫e — and the torque — stays continuous,
            and its anti-windup bound becomes ``integral_limit / (s K_i)``. None: fixed gains.
        allocation: Opt-in torque allocation under actuator limits
            (:class:`~controller.allocation.AllocationConfig`: ``"clip"`` or the proxsuite QP
            of least endpoint-acceleration distortion, with optional rate limit), M⁻¹ from
            Pinocchio; ``saturated`` (anti-windup) follows the allocator's status. The QP is
            told the commanded endpoint acceleration
            ``Ẍ_cmd = Ẍ + J M̂⁻¹ (τ_cmd − rnea(q, v, â) + Jᵀ F_e)`` so it keeps its direction.
            None (default): per-joint clipping to ``torque_limit``, allocation-free.
        backend: ``"auto"`` (default; ``$IMPEDANCE_PID_BACKEND`` overrides it) or ``"native"``:
            the C++ cycle of :mod:`controller.native` (built on first use, cached) where it is
            built; ``"python"``: this module's law, the reference. The native cycle has every
            option (the schedule and the allocation too), the same checks, errors, state and
            read-only torque view, torques equal to the Python law's within 1e-12 N·m, and
            with the QP allocation to the solver's tolerance (tests/test_native.py). Where it
            cannot run (no compiler, a failed build) the Python law runs and a warning says
            why, once per reason. :attr:`backend` tells which one runs.
    """

    def __init__(
        self,
        robot: Robot,
        task: TaskSpace | str,
        impedance: TargetImpedance,
        compensator: CompensatorGains | None = None,
        mode: str = "pid",
        *,
        acceleration_filter_hz: float = ACCELERATION_FILTER_HZ,
        joint_damping: ArrayLike = 0.0,
        posture_stiffness: ArrayLike = 0.0,
        q_posture: ArrayLike | None = None,
        switch_time: float = 0.2,
        max_dt: float = 0.02,
        torque_limit: ArrayLike | None = None,
        schedule: GainSchedule | None = None,
        allocation: AllocationConfig | None = None,
        backend: str | None = None,
    ) -> None:
        if backend is None:
            backend = os.environ.get("IMPEDANCE_PID_BACKEND", "auto")
        if backend not in _BACKENDS:
            raise InvalidGainError("backend", backend, f"must be one of {', '.join(_BACKENDS)}")
        if isinstance(task, str):
            task = TaskSpace.parse(task)
        for name, value, kind in (("robot", robot, Robot), ("task", task, TaskSpace),
                                  ("impedance", impedance, TargetImpedance),
                                  ("compensator", compensator, (CompensatorGains, type(None))),
                                  ("schedule", schedule, (GainSchedule, type(None))),
                                  ("allocation", allocation, (AllocationConfig, type(None)))):
            if not isinstance(value, kind):
                want = " or ".join(k.__name__ for k in (kind if isinstance(kind, tuple) else (kind,)))
                raise ConfigError(name, f"must be a {want.replace('NoneType', 'None')}, got "
                                        f"{type(value).__name__} {value!r:.80}")
        model = robot.model
        self.robot = robot
        self.model = model
        self.data = model.createData()
        self._data_gravity = model.createData()
        self.task = task
        n, nv = task.dim, model.nv
        if task.orientation and nv < 3:
            raise ConfigError(robot.name, f"a 6-D pose task needs at least 3 joints, arm has {nv}")
        self.impedance = impedance.broadcast(n)
        self.compensator = (
            compensator if compensator is not None else CompensatorGains.design(self.impedance)
        ).broadcast(n)
        check_mode(mode)
        for name, value in (
            ("acceleration_filter_hz", acceleration_filter_hz),
            ("switch_time", switch_time),
            ("max_dt", max_dt),
        ):
            if not (is_number(value) and math.isfinite(value) and value > 0.0):
                raise InvalidGainError(name, value, "must be a finite number > 0")
        self.acceleration_filter_hz = float(acceleration_filter_hz)
        self.switch_time = float(switch_time)
        self.max_dt = float(max_dt)
        self.joint_damping = nonnegative_joint_vector("joint_damping", joint_damping, nv)
        k_q = joint_stiffness("posture_stiffness", posture_stiffness, nv)
        self.posture_stiffness = k_q
        self._posture_on = bool(k_q.any())
        self._posture_matrix = k_q.ndim == 2
        self._posture_tau = np.zeros(nv)
        self._posture_map = _PostureMap(model)
        self._q_posture_fixed = q_posture is not None
        self._q_posture = np.zeros(model.nq)
        if q_posture is not None:
            qp = coerce(q_posture)
            if not isinstance(qp, np.ndarray) or qp.dtype != _F64 or qp.shape != (model.nq,) or not np.all(np.isfinite(qp)):
                raise InvalidGainError("q_posture", q_posture, f"must be {model.nq} finite values")
            self._q_posture[:] = qp
        limit = robot.torque_limit if torque_limit is None else torque_limit
        self._limit = torque_limit_vector(limit, nv)  # the one writable copy: set_torque_limit
        self._limit_view = self._limit.view()
        self._limit_view.flags.writeable = False
        self._neg_limit = -self._limit
        self._state_check = StateCheck(model)
        self._reach_centre, self.reach = chain_reach(model, robot.frame_id)

        self.frame_id = robot.frame_id
        self.sensor_frame_id = robot.sensor_frame_id
        self._np = task.n_position
        # Axes in the user's order; an evenly spaced selection is a basic slice (x, xz = 0:3:2,
        # zx = 2::-2, xyz, 0:6 ...): a view. Any other order (yxz) is gathered with np.take.
        self._pos_sl = selector(task.position_axes)
        self._row_sl = selector(tuple(int(r) for r in task.rows))
        self._gather = type(self._pos_sl) is not slice
        self._xyz = task.position_axes == (0, 1, 2)

        # --- preallocated state -------------------------------------------------------------
        # What a cycle changes lives in one block, saved at the start of update() and put back
        # if the cycle is refused: a refused cycle changes nothing (one copy per cycle).
        sizes = (nv, nv, nv, n * nv, _NZ * n, n)
        self._cycle = np.zeros(sum(sizes))
        self._cycle_saved = np.zeros(sum(sizes))
        self._cycle_ok = np.zeros(sum(sizes), dtype=bool)  # all_finite's scratch
        a_hat, v_prev, tau, J, zf, force = np.split(self._cycle, np.cumsum(sizes)[:-1])
        self._a_hat = a_hat  # estimated joint acceleration [rad/s²]
        self._v_prev = v_prev
        self._tau = tau
        self._tau_view = self._tau.view()
        self._tau_view.flags.writeable = False
        self._J = J.reshape(n, nv)  # task Jacobian (selected LWA rows)
        self._zf = zf  # the stacked cycle vector (module docstring), flat
        self._z = zf.reshape(_NZ, n)
        self._z_ok = self._cycle_ok[: _NZ * n]
        self._force = force  # task-space force of U_o + U_c [N]
        self._tmp_nv = np.zeros(nv)
        z = self._z
        self._z_acc, self._z_vel, self._z_pos, self._f_ext = z[_Z_ACC], z[_Z_VEL], z[_Z_POS], z[_Z_FEXT]
        self._delta, self._delta_v, self._int = z[_Z_DEL], z[_Z_DELV], z[_Z_INT]
        self._z_accd, self._z_veld, self._z_posd = z[_Z_ACCD], z[_Z_VELD], z[_Z_POSD]
        self._z_corr = z[_Z_CORR]
        self._gain = np.zeros((6, n))  # [M_o, B_o, K_o, K_p, K_v, K_i]
        self._wrench_world = np.zeros(6)
        self._delta_a = np.zeros(n)
        self._tmp_n = np.zeros(n)
        self._integral_max = np.zeros(n)
        self._integral_min = np.zeros(n)
        self._q_shape, self._v_shape = (model.nq,), (nv,)
        self._gain_from = np.zeros((3, n))
        self._gain_to = np.zeros((3, n))
        self._R_d = np.eye(3)
        self._R_err = np.eye(3)  # R_d Rᵀ
        self._R_tmp = np.eye(3)
        self._lever = np.zeros(3)  # p_s − p_e [m]
        self._damping_on = bool(self.joint_damping.any())
        m_o = self.impedance
        self._gain[_ACC] = m_o.inertia
        self._gain[_VEL] = m_o.damping
        self._gain[_POS] = m_o.stiffness
        self._build_maps()
        # Compensator rows before the schedule's scale: the gain matrix itself without a schedule.
        self._schedule = schedule
        self._schedule_saved = np.zeros(GainSchedule.STATE_SIZE)
        self._gc = self._gain[_EPOS:] if schedule is None else np.zeros((3, n))
        self._imax_base = self._integral_max if schedule is None else np.zeros(n)
        self._scale_now = 1.0 if schedule is None else schedule.scale
        self._f_lin = self._f_ext[: self._np]
        self._alloc: TorqueAllocator | None = None
        if allocation is not None:
            self._alloc = TorqueAllocator(allocation, nv, n)
            self._limit[:] = self._alloc.torque_limit  # the allocation's limit wins
            np.negative(self._limit, out=self._neg_limit)
            self._data_minv = model.createData()
            self._Minv = np.zeros((nv, nv))
            self._tau_cmd = np.zeros(nv)
            self._tau_prev = np.zeros(nv)
            self._xdd_cmd = np.zeros(n)
            self._tmp_nv2 = np.zeros(nv)

        # Views into Pinocchio's data (stable storage, refreshed in place by each algorithm).
        self._p = self.data.oMf[self.frame_id].translation
        self._R = self.data.oMf[self.frame_id].rotation
        self._R_s = self.data.oMf[self.sensor_frame_id].rotation
        self._p_s = self.data.oMf[self.sensor_frame_id].translation
        self._rnea_tau = self.data.tau

        self.mode = mode
        self._blend = 1.0
        self.saturated = False
        self.cycles = 0
        self._ready = False
        self._apply_mode_gains(mode, immediate=True)
        self.backend = "python"
        self._native: typing.Any = None
        if backend != "python":
            self._attach_native()

    # ------------------------------------------------------------------------------------------
    # lifecycle
    # ------------------------------------------------------------------------------------------
    def reset(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        """Activate at the current state: the target X_d := X(q), X_m := X_d, ∫e := 0, â := 0.

        Raises:
            InvalidStateError: malformed, non-finite or implausible ``q`` / ``v`` (the bounds of
                ``update``, and a continuous joint's (cos, sin) off the unit circle, naming the
                joint); nothing changes then.
        """
        q, v_in = self._state_check.check_configuration(q, v)
        v = np.zeros(self.model.nv) if v_in is None else v_in
        pin.framesForwardKinematics(self.model, self.data, q)
        self._z.fill(0.0)
        self._select(self._p, self._pos_sl, self._z_posd[: self._np])
        self._R_d[:] = self._R
        self._a_hat.fill(0.0)
        self._v_prev[:] = v
        if not self._q_posture_fixed:
            self._q_posture[:] = q
        if self._schedule is not None:
            self._schedule.reset()
            self._scale_now = self._schedule.scale
        if self._alloc is not None:
            self._alloc.status.saturated = False
            self._tau_prev[:] = pin.computeGeneralizedGravity(self.model, self._data_gravity, q)
        self._apply_mode_gains(self.mode, immediate=True)
        self.saturated = False
        self.cycles = 0
        self._ready = True

    def set_mode(self, mode: str) -> None:
        """Switch compensator mode without a torque jump (gains ramp over ``switch_time``)."""
        check_mode(mode)
        if mode != self.mode:
            self.mode = mode
            self._apply_mode_gains(mode, immediate=not self._ready)

    def set_target(
        self,
        x_d: np.ndarray,
        xd_d: np.ndarray | None = None,
        xdd_d: np.ndarray | None = None,
        R_d: np.ndarray | None = None,
    ) -> None:
        """Set the target trajectory point X_d, Ẋ_d, Ẍ_d (task coordinates, world axes).

        For a pose task, ``x_d`` holds the position (3,), ``R_d`` the orientation (3×3) and
        ``xd_d``/``xdd_d`` the full twist and its derivative (6,) [m/s, rad/s].

        Raises:
            InvalidStateError: malformed or non-finite values, or implausible ones
                (:mod:`controller.checks`): ``x_d`` beyond ``target_bound`` of the arm's reach
                from its first joint, ``‖xd_d‖ > MAX_TARGET_VELOCITY``,
                ``‖xdd_d‖ > MAX_TARGET_ACCELERATION``, or a term of the law that would not be
                finite with the controller's gains. Nothing changes then.
        """
        n, npos = self.task.dim, self._np
        # Validate everything first: a refused call changes nothing.
        pos = as_vector("x_d", coerce(x_d), npos)
        vel = None if xd_d is None else as_vector("xd_d", coerce(xd_d), n)
        acc = None if xdd_d is None else as_vector("xdd_d", coerce(xdd_d), n)
        c = np.empty(npos)
        self._select(self._reach_centre, self._pos_sl, c)
        check_target(pos, vel, acc, centre=c, reach=self.reach, gains=self._gain[:3],
                     task=str(self.task))
        R = None
        if R_d is not None:
            R = coerce(R_d)
            if (
                not isinstance(R, np.ndarray) or R.dtype != _F64 or R.shape != (3, 3)
                or not np.all(np.isfinite(R)) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6)
                or np.linalg.det(R) <= 0.0
            ):
                raise InvalidStateError("R_d", "must be a finite 3×3 rotation matrix (float64)")
        self._z_posd[:npos] = pos
        self._z_veld[:] = 0.0 if vel is None else vel
        self._z_accd[:] = 0.0 if acc is None else acc
        if R is not None:
            self._R_d[:] = typing.cast(np.ndarray, R)

    @property
    def torque_limit(self) -> np.ndarray:
        """Output torque bound per joint [N·m]: a read-only view; :meth:`set_torque_limit`."""
        return self._limit_view

    def set_torque_limit(self, limit: ArrayLike) -> None:
        """Change the output torque bound, one per joint or one for all [N·m] (e.g. derated
        actuators). Not real-time: call it between cycles.

        Validated first (shape, finite, > 0), then written into every copy the cycle uses: the
        clip bounds ±limit and the allocator's box. Arrays read from :attr:`torque_limit`
        before see the new values (it is a view of the one buffer).

        Raises:
            InvalidGainError: a limit that is not one or nv finite values > 0; nothing changes.
        """
        new = torque_limit_vector(limit, self.model.nv)
        if self._alloc is not None:
            self._alloc.set_torque_limit(new)
        self._limit[:] = new
        np.negative(new, out=self._neg_limit)

    # ------------------------------------------------------------------------------------------
    # the cycle
    # ------------------------------------------------------------------------------------------
    def update(self, q: np.ndarray, v: np.ndarray, wrench: np.ndarray, dt: float) -> np.ndarray:
        """One control cycle. Allocates nothing of its own.

        Args:
            q: Measured joint positions (nq,) [rad, m].
            v: Measured joint velocities (nv,) [rad/s, m/s].
            wrench: Wrench acting on the arm, measured by the wrist sensor in its own frame:
                (f_x, f_y, f_z, m_x, m_y, m_z) [N, N·m].
            dt: Measured period since the previous cycle [s]; 0 on the first cycle.

        Returns:
            A read-only view (nv,) of the joint torque command [N·m], within ``torque_limit``.

        Raises:
            InvalidStateError: malformed, non-finite or implausible input
                (:mod:`controller.checks`), or a non-finite intermediate (the stacked vector z
                or the torque: gains × errors beyond float range); nothing is updated then.
        """
        if not self._ready:
            raise InvalidStateError("controller", "call reset(q, v) before update()")
        self._state_check.check(q, v, wrench, dt)
        np.copyto(self._cycle_saved, self._cycle)  # put back if this cycle is refused
        blend0, scale0 = self._blend, self._scale_now
        if self._schedule is not None:
            self._schedule.save_state(self._schedule_saved)
        try:
            self._step(q, v, wrench, dt, blend0, scale0)
        except (RuntimeWarning, FloatingPointError) as exc:  # warnings or np.seterr as errors
            raise self._refuse(blend0, scale0, InvalidStateError(
                "update", f"floating-point overflow in the cycle ({exc}): the gains times the "
                "errors are beyond float range; nothing changed")) from None
        self.cycles += 1
        return self._tau_view

    def _step(self, q: np.ndarray, v: np.ndarray, wrench: np.ndarray, dt: float, blend0: float,
              scale0: float) -> None:
        """The cycle on checked inputs, into the cycle block (update() saved it first)."""
        model, data = self.model, self.data
        a_hat, tmp = self._a_hat, self._tmp_nv
        if dt > 0.0:
            h = dt if dt < self.max_dt else self.max_dt
            # â ← (1 − α) â + (α/dt)(v − v_prev): first-order low-pass of the velocity difference.
            alpha = 1.0 - math.exp(self._filter_rate * dt)
            np.subtract(v, self._v_prev, out=tmp)
            tmp *= alpha / dt
            a_hat *= 1.0 - alpha
            a_hat += tmp
        else:
            h = 0.0
        self._v_prev[:] = v

        # Kinematics at (q, v, â): placements, velocities, accelerations; J (and oMf) at once.
        pin.forwardKinematics(model, data, q, v, a_hat)
        # A view of shape (6, nv): the bindings return a 6-vector for a one-joint arm.
        J6 = pin.computeFrameJacobian(model, data, q, self.frame_id, _LWA).reshape(6, model.nv)
        if self.sensor_frame_id != self.frame_id:
            pin.updateFramePlacement(model, data, self.sensor_frame_id)
        J = self._J
        acc = pin.getFrameClassicalAcceleration(model, data, self.frame_id, _LWA)
        orientation = self.task.orientation
        if self._gather:  # axes in an order no slice gives (yxz ...)
            np.take(J6, self._row_sl, axis=0, out=J, mode="clip")
            np.take(acc.linear, self._pos_sl, out=self._z_acc, mode="clip")
            np.take(self._p, self._pos_sl, out=self._z_pos, mode="clip")
        else:
            J[:] = J6[self._row_sl]
            if orientation:
                self._z_acc[:3] = acc.linear
                self._z_acc[3:] = acc.angular
                self._z_pos[:3] = self._p
            else:
                self._z_acc[:] = acc.linear[self._pos_sl]
                self._z_pos[:] = self._p[self._pos_sl]
        np.dot(J, v, out=self._z_vel)  # Ẋ = J v

        # Measured external force in world axes, at the control point.
        w = self._wrench_world
        if orientation:
            np.dot(self._R_s, wrench[:3], out=w[:3])
            np.dot(self._R_s, wrench[3:], out=w[3:])
            if self.sensor_frame_id != self.frame_id:
                # moment about the control point: m_e = m_s + (p_s − p_e) × f (np.cross costs
                # tens of µs on 3-vectors; the three components by hand cost one)
                r = self._lever
                np.subtract(self._p_s, self._p, out=r)
                rx, ry, rz = r
                fx, fy, fz = w[:3]
                w[3] += ry * fz - rz * fy
                w[4] += rz * fx - rx * fz
                w[5] += rx * fy - ry * fx
            self._f_ext[:] = w
            R_err = np.matmul(self._R_d, self._R.T, out=self._R_err)
            eps = pin.log3(R_err)
            self._z_pos[3:] = -eps  # X_d − X on rotational axes is log(R_d Rᵀ)
        elif self._xyz:
            np.dot(self._R_s, wrench[:3], out=self._f_ext)
        else:
            np.dot(self._R_s, wrench[:3], out=w[:3])
            self._select(w, self._pos_sl, self._f_ext)

        # z holds every input of the task-space maps (measured, target, state): one finite
        # check before the state moves. NaN here would otherwise reach the torque.
        zf = self._zf
        if not all_finite(zf, self._z_ok):
            raise self._refuse(blend0, scale0, nonfinite_block("update", zf, _Z_NAMES))

        # Virtual reference (eq. 6): δ̈ = M_o⁻¹ (F_e − B_o δ̇ − K_o δ), semi-implicit Euler.
        if h > 0.0:
            da = self._delta_a
            np.dot(self._D, zf, out=da)
            da *= h
            self._delta_v += da
            np.multiply(self._delta_v, h, out=da)
            self._delta += da
        if orientation:
            d_rot = self._delta[3:]
            self._z_corr[3:] = pin.log3(np.matmul(pin.exp3(d_rot), R_err, out=self._R_tmp))
            self._z_corr[3:] -= d_rot
            self._z_corr[3:] -= eps

        if h > 0.0:
            if self._blend < 1.0:
                self._advance_blend(h)
            if self._schedule is not None:
                self._apply_schedule(h)
            if self._ki_on and not self.saturated:
                # ∫e += h e, only while the output is free (anti-windup), within ±limit/K_i.
                e = self._tmp_n
                np.dot(self._E, zf, out=e)
                e *= h
                self._int += e
                np.minimum(self._int, self._integral_max, out=self._int)
                np.maximum(self._int, self._integral_min, out=self._int)
        if self._maps_stale:
            self._build_force_map()

        # F = H z ; τ = rnea(q, v, â) + Jᵀ F − D v (+ posture).
        np.dot(self._H, zf, out=self._force)
        pin.rnea(model, data, q, v, a_hat)
        tau = self._tau
        np.dot(self._force, J, out=tau)
        tau += self._rnea_tau
        if self._damping_on:
            np.multiply(self.joint_damping, v, out=tmp)
            tau -= tmp
        if self._posture_on:  # K_q (q_posture ⊖ q), the tangent-space difference
            self._posture_map.difference(q, self._q_posture, out=tmp)
            if self._posture_matrix:
                np.dot(self.posture_stiffness, tmp, out=self._posture_tau)
                tau += self._posture_tau
            else:
                tmp *= self.posture_stiffness
                tau += tmp

        # A non-finite torque from finite z is an overflow (gains × errors): refused, never zeroed.
        if not math.isfinite(np.vdot(tau, tau)):
            raise self._refuse(blend0, scale0, InvalidStateError(
                "tau", f"non-finite torque {tau} from the task force F = {self._force} [N] and "
                f"rnea = {self._rnea_tau} [N·m]: the gains times the errors overflow; check the "
                "impedance and compensator gains"))

        # Output bounds.
        if self._alloc is not None:
            saturated0 = self.saturated
            try:
                self._allocate(q, dt)
            except InvalidStateError as exc:
                self.saturated = saturated0
                raise self._refuse(blend0, scale0, exc) from None
            self._tau_prev[:] = tau
        else:
            np.abs(tau, out=tmp)
            tmp -= self._limit
            self.saturated = bool(_max_reduce(tmp) > 0.0)
            if self.saturated:
                np.minimum(tau, self._limit, out=tau)
                np.maximum(tau, self._neg_limit, out=tau)

    # ------------------------------------------------------------------------------------------
    # helpers for safe modes and inspection
    # ------------------------------------------------------------------------------------------
    def gravity_torque(self, q: np.ndarray, out: np.ndarray) -> np.ndarray:
        """ĝ(q) of the controller's model into ``out`` (nv,) [N·m] (for safe modes)."""
        out[:] = pin.computeGeneralizedGravity(self.model, self._data_gravity, q)
        return out

    @property
    def x(self) -> np.ndarray:
        """Measured task position X of the last cycle (position axes) [m]."""
        return self._z_pos[: self._np].copy()

    @property
    def x_d(self) -> np.ndarray:
        """Target X_d (position axes) [m]."""
        return self._z_posd[: self._np].copy()

    @property
    def R_d(self) -> np.ndarray:
        """Target orientation R_d (world) of a pose task; set at reset or by set_target."""
        return self._R_d.copy()

    @property
    def x_m(self) -> np.ndarray:
        """Virtual reference X_m (position axes) [m]."""
        return (self._z_posd[: self._np] + self._delta[: self._np]).copy()

    @property
    def error(self) -> np.ndarray:
        """e = X_m − X of the last cycle, every task axis [m, rad]."""
        return self._E @ self._zf

    @property
    def target_error(self) -> np.ndarray:
        """X_d − X of the last cycle, every task axis (log(R_d Rᵀ) on rotations) [m, rad]."""
        return self._z_posd - self._z_pos

    @property
    def integral(self) -> np.ndarray:
        """∫e dt of the compensator [m·s]."""
        return self._int.copy()

    @property
    def integral_bound(self) -> np.ndarray:
        """The anti-windup bound on |∫e| in effect now, per task axis [m·s]: integral_limit /
        K_i (over the schedule's scale), inf where K_i = 0. Where ``|integral|`` reaches it,
        the integral force is at its limit and the compensator can add no more."""
        return self._integral_max.copy()

    @property
    def task_force(self) -> np.ndarray:
        """Task-space force of U_o + U_c of the last cycle [N, N·m]."""
        return self._force.copy()

    @property
    def acceleration_estimate(self) -> np.ndarray:
        return self._a_hat.copy()

    @property
    def gain_scale(self) -> float:
        """Scale of the compensator gains applied by the schedule now (1.0 without one)."""
        return self._scale_now

    @property
    def allocation_status(self) -> object | None:
        """The allocator's :class:`~controller.allocation.AllocationStatus` (None: clipping)."""
        return None if self._alloc is None else self._alloc.status

    @property
    def commanded_torque(self) -> np.ndarray | None:
        """τ_cmd of the last cycle, before allocation (nv,) [N·m]; a copy. None without ``allocation=``."""
        return None if self._alloc is None else self._tau_cmd.copy()

    @property
    def commanded_task_acceleration(self) -> np.ndarray | None:
        """Ẍ_cmd of the last cycle (n,) [m/s², rad/s²]; a copy. None without ``allocation=``.

        The endpoint acceleration that τ_cmd asks for, given to the QP:
        ``Ẍ_cmd = Ẍ + J M̂⁻¹ (τ_cmd − rnea(q, v, â) + Jᵀ F_e)``. The allocated torque τ gives
        ``Ẍ_cmd + J M̂⁻¹ (τ − τ_cmd)`` by the same model.
        """
        return None if self._alloc is None else self._xdd_cmd.copy()

    @property
    def inverse_inertia(self) -> np.ndarray | None:
        """M̂(q)⁻¹ of the last cycle (nv, nv) [1/(kg·m²)], Pinocchio's; a copy. None without ``allocation=``."""
        return None if self._alloc is None else self._Minv.copy()

    @property
    def task_jacobian(self) -> np.ndarray:
        """Task Jacobian J of the last cycle (n, nv), world-aligned task rows; a copy."""
        return self._J.copy()

    @property
    def compensator_gains(self) -> np.ndarray:
        """(K_p, K_v, K_i) in effect now, shape (3, n) (ramping during a mode switch)."""
        return self._gain[_EPOS:].copy()

    def __repr__(self) -> str:
        return (
            f"ImpedanceController({self.robot.name!r}, task={self.task}, mode={self.mode!r}, "
            f"{self.impedance}, {self.compensator})"
        )

    # ------------------------------------------------------------------------------------------
    # the native cycle (controller/native/glue.py): same buffers, same checks, same errors
    # ------------------------------------------------------------------------------------------
    def _attach_native(self) -> None:
        """Run ``update`` on the C++ cycle, on this object's own buffers; else say why once."""
        from controller.native import glue

        glue.attach(self, _native_warned)

    # ------------------------------------------------------------------------------------------
    # internals
    # ------------------------------------------------------------------------------------------
    def _apply_mode_gains(self, mode: str, immediate: bool) -> None:
        kp, kv, ki = self.compensator.for_mode(mode)
        self._gain_from[:] = self._gc
        self._gain_to[0], self._gain_to[1], self._gain_to[2] = kp, kv, ki
        self._imax_base[:] = self.compensator.integral_bound(mode)
        np.negative(self._integral_max, out=self._integral_min)
        if immediate:
            self._blend = 1.0
            self._gc[:] = self._gain_to
            if np.all(ki <= 0):
                self._int.fill(0.0)
        else:
            self._blend = 0.0
        self._rows_changed()

    def _rows_changed(self) -> None:
        """The base compensator rows ``_gc`` changed: rescale them if scheduled, refresh H."""
        if self._schedule is not None:
            self._scale_gains()
        else:
            self._gains_changed()

    def _scale_gains(self) -> None:
        """Effective compensator rows s · base and the integral bound limit / (s K_i)."""
        s = self._scale_now
        np.multiply(self._gc, s, out=self._gain[_EPOS:])
        np.multiply(self._imax_base, 1.0 / s, out=self._integral_max)
        np.negative(self._integral_max, out=self._integral_min)
        self._gains_changed()

    def _apply_schedule(self, h: float) -> None:
        """Advance the gain schedule on the measured force; bumpless in the integral term."""
        assert self._schedule is not None
        f = self._f_lin
        s_new = self._schedule.update(math.sqrt(f.dot(f)), h)
        if s_new != self._scale_now:
            self._int *= self._scale_now / s_new  # s_old K_i ∫e_old = s_new K_i ∫e_new
            self._scale_now = s_new
            self._scale_gains()

    def _allocate(self, q: np.ndarray, dt: float) -> None:
        """Feasible torque from the allocator; ``saturated`` from its status (anti-windup)."""
        alloc = self._alloc
        assert alloc is not None
        tau, cmd, J = self._tau, self._tau_cmd, self._J
        cmd[:] = tau
        compute_minverse(self.model, self._data_minv, q, self._Minv)
        # Ẍ_cmd = Ẍ + J M̂⁻¹ (τ_cmd − rnea(q, v, â) + Jᵀ F_e): the endpoint acceleration τ_cmd asks for.
        tmp = self._tmp_nv
        np.subtract(cmd, self._rnea_tau, out=tmp)
        t2 = self._tmp_nv2
        np.dot(self._f_ext, J, out=t2)
        tmp += t2
        np.dot(self._Minv, tmp, out=t2)
        xdd = self._xdd_cmd
        np.dot(J, t2, out=xdd)
        xdd += self._z_acc
        alloc.allocate(cmd, J, self._Minv, self._tau_prev, dt, out=tau, xdd_cmd=xdd)
        if not math.isfinite(np.vdot(tau, tau)):
            raise InvalidStateError("tau", f"the allocator returned a non-finite torque {tau}")
        self.saturated = alloc.status.saturated

    def _advance_blend(self, h: float) -> None:
        s = min(1.0, self._blend + h / self.switch_time)
        self._blend = s
        self._blend_gains(s)
        if s >= 1.0 and not np.any(self._gain_to[2] > 0):
            self._int.fill(0.0)  # integral fully faded out: forget it
        self._rows_changed()

    def _blend_gains(self, s: float) -> None:
        """Base compensator rows of the mode ramp at s ∈ [0, 1]: from + s (to − from)."""
        g = self._gc
        np.subtract(self._gain_to, self._gain_from, out=g)
        g *= s
        g += self._gain_from

    def _gains_changed(self) -> None:
        """The compensator rows of ``_gain`` changed: refresh H before the next force."""
        self._maps_stale = True
        self._ki_on = bool(self._gain[_EINT].any())

    def _build_maps(self) -> None:
        """The constant maps D, E and the parts of H (module docstring), from the impedance."""
        n = self.task.dim
        nz = _NZ * n
        eye = np.eye(n)

        def block(i: int, diag: np.ndarray) -> np.ndarray:
            out = np.zeros((n, nz))
            out[:, i * n : (i + 1) * n] = eye * diag
            return out

        m, b, k = self.impedance.inertia, self.impedance.damping, self.impedance.stiffness
        one = np.ones(n)
        self._D = block(_Z_FEXT, 1.0 / m) + block(_Z_DELV, -b / m) + block(_Z_DEL, -k / m)
        self._E = block(_Z_POSD, one) + block(_Z_DEL, one) + block(_Z_POS, -one) + block(_Z_CORR, one)
        self._H0 = (block(_Z_ACCD, m) + block(_Z_ACC, -m) + block(_Z_VELD, b) + block(_Z_VEL, -b)
                    + block(_Z_POSD, k) + block(_Z_POS, -k))
        self._P_kp = self._E.copy()  # K_p multiplies e = E z
        self._P_kv = block(_Z_VELD, one) + block(_Z_DELV, one) + block(_Z_VEL, -one)  # ė
        self._P_ki = block(_Z_INT, one)
        self._H = self._H0.copy()
        self._H_tmp = np.zeros((n, nz))
        self._k_cols = [self._gain[r].reshape(n, 1) for r in (_EPOS, _EVEL, _EINT)]
        self._filter_rate = -2.0 * math.pi * self.acceleration_filter_hz
        self._maps_stale = True
        self._ki_on = False

    def _build_force_map(self) -> None:
        """H = H0 + P_kp K_p + P_kv K_v + P_ki K_i for the compensator gains in effect."""
        H, T = self._H, self._H_tmp
        H[:] = self._H0
        for pattern, col in zip((self._P_kp, self._P_kv, self._P_ki), self._k_cols):
            np.multiply(pattern, col, out=T)
            H += T
        self._maps_stale = False

    def _select(self, src: np.ndarray, sel: slice | np.ndarray, out: np.ndarray) -> None:
        """out := src on the task's position axes, in the task's order."""
        if type(sel) is slice:
            out[:] = src[sel]
        else:
            np.take(src, sel, out=out, mode="clip")

    def _refuse(self, blend0: float, scale0: float, exc: InvalidStateError) -> InvalidStateError:
        """Put back what this cycle changed (the cycle block, the mode ramp, the schedule)."""
        np.copyto(self._cycle, self._cycle_saved)
        if self._schedule is not None:
            self._schedule.restore_state(self._schedule_saved)
            self._scale_now = scale0
        if self._blend != blend0:
            self._blend = blend0
            self._blend_gains(blend0)
        self._rows_changed()
        return exc


class _PostureMap:
    """``pin.difference(model, q, q_target)`` (nv,) into a buffer, without allocating.

    Vector-space joints (revolute, prismatic: nq = nv) are a subtraction on their slice;
    continuous joints (``JointModelRUB*``: q = (cos θ, sin θ), one velocity) the wrapped angle
    ``atan2(sin(θ_t − θ), cos(θ_t − θ))`` from the products of the two (cos, sin) pairs. An arm
    with any other joint type (free-flyer, spherical, planar ...) falls back on
    ``pin.difference`` itself, one transient (nv,) vector per call.
    """

    def __init__(self, model: pin.Model) -> None:
        self.model = model
        self._plain = model.nq == model.nv
        vec_q: list[int] = []
        vec_v: list[int] = []
        cos_q: list[int] = []
        cont_v: list[int] = []
        self._generic = False
        for j in range(1, model.njoints):
            joint = model.joints[j]
            kind = joint.shortname()
            if joint.nq == joint.nv:
                if kind.startswith(("JointModelR", "JointModelP")):  # RX..PZ, *Unaligned
                    vec_q += range(joint.idx_q, joint.idx_q + joint.nq)
                    vec_v += range(joint.idx_v, joint.idx_v + joint.nv)
                    continue
            elif joint.nq == 2 and joint.nv == 1 and kind.startswith(
                    ("JointModelRUB", "JointModelRevoluteUnbounded")):
                cos_q.append(joint.idx_q)
                cont_v.append(joint.idx_v)
                continue
            self._generic = True
        self._vec_q = np.array(vec_q, dtype=np.intp)
        self._vec_v = np.array(vec_v, dtype=np.intp)
        self._cos_q = np.array(cos_q, dtype=np.intp)
        self._sin_q = self._cos_q + 1
        self._cont_v = np.array(cont_v, dtype=np.intp)
        nc, nvec = len(cos_q), len(vec_q)
        self._vec_a, self._vec_b = np.zeros(nvec), np.zeros(nvec)
        self._c, self._s, self._ct, self._st = (np.zeros(nc) for _ in range(4))
        self._x, self._y, self._w = np.zeros(nc), np.zeros(nc), np.zeros(nc)

    def difference(self, q: np.ndarray, q_target: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``out[:] = pin.difference(model, q, q_target)`` (the tangent vector from q)."""
        if self._plain:
            return np.subtract(q_target, q, out=out)
        if self._generic:
            out[:] = pin.difference(self.model, q, q_target)
            return out
        if self._vec_q.size:
            np.take(q_target, self._vec_q, out=self._vec_a)
            np.take(q, self._vec_q, out=self._vec_b)
            self._vec_a -= self._vec_b
            out.put(self._vec_v, self._vec_a)
        if self._cos_q.size:
            c, s, ct, st, x, y, w = self._c, self._s, self._ct, self._st, self._x, self._y, self._w
            np.take(q, self._cos_q, out=c)
            np.take(q, self._sin_q, out=s)
            np.take(q_target, self._cos_q, out=ct)
            np.take(q_target, self._sin_q, out=st)
            # cos(θ_t − θ) = c_t c + s_t s ;  sin(θ_t − θ) = s_t c − c_t s
            np.multiply(ct, c, out=x)
            np.multiply(st, s, out=w)
            x += w
            np.multiply(st, c, out=y)
            np.multiply(ct, s, out=w)
            y -= w
            np.arctan2(y, x, out=w)
            out.put(self._cont_v, w)
        return out
