"""Torque allocation under actuator limits: clipping, or a task-aware QP (proxsuite).

The control law (SPEC §2) computes a joint torque command ``tau_cmd`` without regard to what the
actuators can deliver. Real actuators have a torque limit (rated 120 N·m for the paper's arm, the
URDF effort limits otherwise) and, through their current loop and gear, a finite torque rate. This
module maps ``tau_cmd`` to a feasible torque ``tau`` with one of two policies:

``"clip"``
    Per-joint saturation, :math:`\\tau_i = \\mathrm{clip}(\\tau_{cmd,i}, l_i, u_i)`. Cheap, but it
    ignores the coupling between joints: clipping one joint changes the direction of the endpoint
    acceleration.

``"qp"``
    The feasible torque that least distorts the endpoint acceleration. With the plant
    :math:`M \\ddot q + h = \\tau + J^T F_e` the endpoint acceleration is
    :math:`\\ddot X = J M^{-1} (\\tau - h + J^T F_e) + \\dot J v`, so replacing ``tau_cmd`` by
    ``tau`` changes it by exactly :math:`A (\\tau - \\tau_{cmd})` with :math:`A = J M^{-1}`
    (independent of h, F_e and v). The QP, in the variable :math:`\\delta = \\tau - \\tau_{cmd}`, is

    .. math::

        \\min_\\delta \\; \\tfrac12 \\delta^T (A^T W A + \\varepsilon s I)\\, \\delta
        \\quad \\text{s.t.} \\quad l - \\tau_{cmd} \\le \\delta \\le u - \\tau_{cmd}

    with W = diag(task_weight) the task weighting, :math:`\\varepsilon` the (dimensionless)
    joint-space regulariser and :math:`s = \\mathrm{tr}(A^T W A) / n_v` its scale, so that
    :math:`\\varepsilon` means the same on every arm. The regulariser makes the problem strictly
    convex (A has rank m < n_v on a redundant arm) and picks, among the torques that give the same
    endpoint acceleration, the one closest to ``tau_cmd`` (null-space motion is not free).

    **Direction first [choice].** The plain least distortion is the nearest point of the
    reachable set to an unreachable target, which can lie in quite another direction: on the
    artra arms it kept the direction *worse* than clipping (median 7–13° vs 4–11° over random
    saturating commands). When the caller passes the commanded endpoint acceleration
    :math:`\\ddot X_{cmd}` (``xdd_cmd``), the distortion is split into the part along
    :math:`\\hat u = W^{1/2}\\ddot X_{cmd} / \\|W^{1/2}\\ddot X_{cmd}\\|` (weight
    :math:`\\rho` = ``direction_weight``) and the part across it (weight 1):

    .. math::

        H = A^T W^{1/2} (I - (1 - \\rho)\\, \\hat u \\hat u^T) W^{1/2} A + \\varepsilon s I

    so the QP gives up magnitude before direction. With :math:`\\rho = 0.01` the median angle
    between achieved and commanded endpoint acceleration fell to 0.6–1.6° (clipping: 4.1–11.4°)
    on the same commands (tests/test_allocation.py measures it).

Box and rate limits combine into one box per joint (SPEC: torque limit :math:`\\bar\\tau`, rate
limit :math:`\\dot{\\bar\\tau}`, previous torque :math:`\\tau_{prev}`, period dt):

.. math::

    l = \\mathrm{clip}(\\tau_{prev} - \\dot{\\bar\\tau}\\, dt, -\\bar\\tau, \\bar\\tau), \\qquad
    u = \\mathrm{clip}(\\tau_{prev} + \\dot{\\bar\\tau}\\, dt, -\\bar\\tau, \\bar\\tau)

so the torque limit always wins (a previous torque beyond the limit is brought back to it at once)
and the box is never empty. The rate limit is skipped when ``tau_prev`` is None or ``dt == 0``
(the first cycle, where the measured period is zero by the loop contract).

:math:`M^{-1}` comes from Pinocchio (``pin.computeMinverse``, an extension of the articulated-body
algorithm); J is never inverted. :func:`compute_minverse` fills a caller-owned buffer.

The allocator reports, after each call, whether the torque was changed (``status.saturated``) so
that the integral term of the compensator can freeze (anti-windup): while the actuators cannot
deliver what the law asks, integrating the error only winds the integrator up.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import proxsuite

from controller.errors import ConfigError, InvalidStateError

__all__ = [
    "AllocationConfig",
    "AllocationStatus",
    "TorqueAllocator",
    "compute_minverse",
    "POLICIES",
]

POLICIES: tuple[str, ...] = ("clip", "qp")

FloatArray = npt.NDArray[np.float64]


def _as_positive_vector(name: str, value: object, allow_none: bool = False) -> FloatArray | None:
    """Convert a scalar or 1-D sequence to a read-only float vector of positive finite entries."""
    if value is None:
        if allow_none:
            return None
        raise ConfigError(name, "is required, got None")
    try:
        arr = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise ConfigError(name, f"must be a number or a 1-D array of numbers, got {value!r}") from exc
    if arr.ndim > 1:
        raise ConfigError(name, f"must be a scalar or a 1-D array, got shape {arr.shape}")
    arr = np.atleast_1d(arr)
    if arr.size == 0:
        raise ConfigError(name, "must not be empty")
    bad = ~np.isfinite(arr) | (arr <= 0.0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ConfigError(f"{name}[{i}]", f"= {arr[i]!r} must be finite and > 0")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class AllocationConfig:
    """Validated, immutable configuration of a :class:`TorqueAllocator`.

    Args:
        torque_limit: Per-joint torque limit :math:`\\bar\\tau` [N·m], scalar or (nv,), > 0.
            The feasible set is :math:`-\\bar\\tau \\le \\tau \\le \\bar\\tau`.
        policy: ``"clip"`` (per-joint saturation) or ``"qp"`` (least endpoint-acceleration
            distortion, solved with proxsuite).
        torque_rate_limit: Optional per-joint torque-rate limit :math:`\\dot{\\bar\\tau}` [N·m/s],
            scalar or (nv,), > 0. None disables it.
        task_weight: Task-axis weights W (dimensionless), scalar or (m,), > 0. Weight the
            distortion of each endpoint-acceleration component; with mixed position/orientation
            tasks they also fix the relative scale of [m/s²] and [rad/s²].
        regularization: Joint-space regulariser :math:`\\varepsilon` (dimensionless, relative to
            :math:`\\mathrm{tr}(A^T W A)/n_v`), > 0.
        direction_weight: :math:`\\rho \\in (0, 1]`, weight of the endpoint-acceleration
            distortion along the commanded acceleration relative to the distortion across it,
            used when :meth:`TorqueAllocator.allocate` is given ``xdd_cmd``. 1 is the plain least
            distortion; small values keep the direction and give up magnitude first.
        max_iter: Cap on the QP solver's outer (proximal) iterations per cycle.
        max_iter_in: Cap on its inner iterations per outer one. proxsuite's default (1500) let
            rare ill-conditioned cycles take ~2 ms; 20 keeps them under ~0.1 ms with no loss of
            convergence on the arms tested (a non-converged solve falls back to clipping).
        eps_abs: Absolute tolerance of the QP solver (on the normalised problem).
        warm_start: Warm-start each solve from the previous result (proxsuite
            ``WARM_START_WITH_PREVIOUS_RESULT``). Disable only to measure its benefit.

    Raises:
        ConfigError: A value is missing, not finite, not positive or of the wrong shape, or the
            policy is unknown (the message names the value and the valid choices).
    """

    torque_limit: FloatArray | float
    policy: Literal["clip", "qp"] = "qp"
    torque_rate_limit: FloatArray | float | None = None
    task_weight: FloatArray | float = 1.0
    regularization: float = 1e-3
    direction_weight: float = 0.01
    max_iter: int = 100
    max_iter_in: int = 20
    eps_abs: float = 1e-9
    warm_start: bool = True

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ConfigError("policy", f"= {self.policy!r} is not one of {POLICIES}")
        object.__setattr__(self, "torque_limit", _as_positive_vector("torque_limit", self.torque_limit))
        object.__setattr__(
            self,
            "torque_rate_limit",
            _as_positive_vector("torque_rate_limit", self.torque_rate_limit, allow_none=True),
        )
        object.__setattr__(self, "task_weight", _as_positive_vector("task_weight", self.task_weight))
        eps = float(self.regularization)
        if not (math.isfinite(eps) and eps > 0.0):
            raise ConfigError("regularization", f"= {self.regularization!r} must be finite and > 0")
        object.__setattr__(self, "regularization", eps)
        rho = float(self.direction_weight)
        if not (math.isfinite(rho) and 0.0 < rho <= 1.0):
            raise ConfigError("direction_weight", f"= {self.direction_weight!r} must be in (0, 1]")
        object.__setattr__(self, "direction_weight", rho)
        if int(self.max_iter) != self.max_iter or int(self.max_iter) < 1:
            raise ConfigError("max_iter", f"= {self.max_iter!r} must be an integer >= 1")
        object.__setattr__(self, "max_iter", int(self.max_iter))
        if int(self.max_iter_in) != self.max_iter_in or int(self.max_iter_in) < 1:
            raise ConfigError("max_iter_in", f"= {self.max_iter_in!r} must be an integer >= 1")
        object.__setattr__(self, "max_iter_in", int(self.max_iter_in))
        tol = float(self.eps_abs)
        if not (math.isfinite(tol) and tol > 0.0):
            raise ConfigError("eps_abs", f"= {self.eps_abs!r} must be finite and > 0")
        object.__setattr__(self, "eps_abs", tol)
        object.__setattr__(self, "warm_start", bool(self.warm_start))

    def __repr__(self) -> str:
        rate = (
            "None"
            if self.torque_rate_limit is None
            else np.array2string(np.asarray(self.torque_rate_limit), precision=4)
        )
        return (
            f"AllocationConfig(policy={self.policy!r}, "
            f"torque_limit={np.array2string(np.asarray(self.torque_limit), precision=4)} [N·m], "
            f"torque_rate_limit={rate} [N·m/s], "
            f"task_weight={np.array2string(np.asarray(self.task_weight), precision=4)}, "
            f"regularization={self.regularization:g}, direction_weight={self.direction_weight:g})"
        )


@dataclass(slots=True)
class AllocationStatus:
    """What the last :meth:`TorqueAllocator.allocate` call did (one object, reused every cycle).

    Attributes:
        saturated: The commanded torque was infeasible and was changed. The compensator's
            integrator should freeze (anti-windup) while this is True.
        rate_limited: The rate limit was enforced this cycle (it narrowed the box of some joint).
        active: (nv,) bool, joints whose allocated torque sits on a bound of the box.
        solver_ok: The QP reached its tolerance (always True for ``"clip"`` and for feasible
            commands). When False the torque is the clipped one (a safe fallback).
        iterations: QP iterations of the last solve (0 when no QP was solved).
        used_qp: A QP was solved this cycle (the ``"qp"`` policy with an infeasible command).
    """

    saturated: bool = False
    rate_limited: bool = False
    active: npt.NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))
    solver_ok: bool = True
    iterations: int = 0
    used_qp: bool = False


def compute_minverse(model: pin.Model, data: pin.Data, q: FloatArray, out: FloatArray) -> FloatArray:
    """Fill ``out`` with the inverse joint-space inertia :math:`M(q)^{-1}` computed by Pinocchio.

    Uses ``pin.computeMinverse`` (articulated-body algorithm; the model's ``armature`` — reflected
    rotor inertia — is included). Some Pinocchio versions fill only the upper triangle of
    ``data.Minv``; the lower triangle is mirrored here so that ``out`` is always the full symmetric
    matrix.

    Args:
        model: Pinocchio model.
        data: A ``pin.Data`` owned by the caller (not shared with another consumer).
        q: Joint configuration (nq,).
        out: (nv, nv) float64 buffer to write into.

    Returns:
        ``out``.

    Raises:
        InvalidStateError: ``out`` or ``q`` has the wrong shape.
    """
    nv = model.nv
    if out.shape != (nv, nv):
        raise InvalidStateError("out", f"has shape {out.shape}, expected ({nv}, {nv})")
    if q.shape != (model.nq,):
        raise InvalidStateError("q", f"has shape {q.shape}, expected ({model.nq},)")
    np.copyto(out, pin.computeMinverse(model, data, q))
    np.copyto(out, out.T, where=_strictly_lower(nv))
    return out


@functools.cache
def _strictly_lower(nv: int) -> npt.NDArray[np.bool_]:
    """The (nv, nv) mask below the diagonal, built once per size (not every cycle)."""
    mask = np.tril(np.ones((nv, nv), dtype=bool), -1)
    mask.setflags(write=False)
    return mask


class TorqueAllocator:
    """Map a commanded joint torque to a feasible one under torque and torque-rate limits.

    Everything is preallocated in ``__init__`` (buffers and, for ``"qp"``, the proxsuite dense QP
    with box constraints); :meth:`allocate` allocates no numpy arrays on the feasible and clip
    paths. (On the QP path the proxsuite binding copies its inputs into its own Eigen storage.)

    Example::

        alloc = TorqueAllocator(AllocationConfig(torque_limit=120.0, policy="qp"), nv=3, task_dim=2)
        compute_minverse(model, data, q, Minv)                 # Minv: (nv, nv) buffer
        tau = alloc.allocate(tau_cmd, J, Minv, tau_prev, dt, out=tau_buf)
        if alloc.status.saturated:
            ...  # freeze the compensator's integrator

    Args:
        config: Validated configuration.
        nv: Number of joint velocities (torque dimension).
        task_dim: Number of task rows m of the Jacobian passed to :meth:`allocate`.

    Raises:
        ConfigError: ``nv`` or ``task_dim`` is not positive, or a per-joint / per-axis value of the
            config has a size other than 1, ``nv`` (limits) or ``task_dim`` (weights).
    """

    def __init__(self, config: AllocationConfig, nv: int, task_dim: int) -> None:
        if int(nv) != nv or nv < 1:
            raise ConfigError("nv", f"= {nv!r} must be a positive integer")
        if int(task_dim) != task_dim or task_dim < 1:
            raise ConfigError("task_dim", f"= {task_dim!r} must be a positive integer")
        self.config = config
        self.nv = nv = int(nv)
        self.task_dim = m = int(task_dim)

        def per(name: str, value: FloatArray, size: int, what: str) -> FloatArray:
            if value.size not in (1, size):
                raise ConfigError(name, f"has {value.size} entries, expected 1 or {size} ({what})")
            arr = np.broadcast_to(value, (size,)).astype(np.float64)
            arr.setflags(write=False)
            return arr

        assert isinstance(config.torque_limit, np.ndarray)
        assert isinstance(config.task_weight, np.ndarray)
        self._limit = per("torque_limit", config.torque_limit, nv, "nv").copy()  # writable
        self.torque_limit = self._limit.view()  # read-only: set_torque_limit changes it
        self.torque_limit.setflags(write=False)
        self._neg_limit = -self._limit
        # A result within this of a bound is on it (the solver's resolution).
        self._active_tol = 1e-9 * (1.0 + float(self._limit.max()))
        self.torque_rate_limit: FloatArray | None = None
        if config.torque_rate_limit is not None:
            assert isinstance(config.torque_rate_limit, np.ndarray)
            self.torque_rate_limit = per("torque_rate_limit", config.torque_rate_limit, nv, "nv")
        weight = per("task_weight", config.task_weight, m, "task_dim")
        self._w_col = weight.reshape(m, 1).copy()
        self._w_sqrt = np.sqrt(weight)
        self._u = np.empty(m)
        self._r = np.empty(nv)
        self._rr = np.empty((nv, nv))

        # Buffers.
        self._lo = np.empty(nv)
        self._hi = np.empty(nv)
        self._lo_view, self._hi_view = self._lo.view(), self._hi.view()
        self._lo_view.setflags(write=False)
        self._hi_view.setflags(write=False)
        self._step = np.empty(nv)
        self._tmp = np.empty(nv)
        self._mask = np.empty(nv, dtype=bool)
        self._mask2 = np.empty(nv, dtype=bool)
        self._out = np.zeros(nv)
        self._out_view = self._out.view()
        self._out_view.setflags(write=False)
        self._A = np.empty((m, nv))
        self._WA = np.empty((m, nv))
        self._H = np.empty((nv, nv))
        self._g = np.zeros(nv)
        self._dlo = np.empty(nv)
        self._dhi = np.empty(nv)
        self._diag = np.einsum("ii->i", self._H)  # writable view of H's diagonal
        self.status = AllocationStatus(active=np.zeros(nv, dtype=bool))

        self._qp: proxsuite.proxqp.dense.QP | None = None
        self._qp_initialised = False
        if config.policy == "qp":
            self._qp = self._make_qp()

    def _make_qp(self) -> proxsuite.proxqp.dense.QP:
        """A proxsuite dense QP with nv variables, box constraints only, configured."""
        cfg = self.config
        qp = proxsuite.proxqp.dense.QP(self.nv, 0, 0, True)  # n, n_eq, n_in, box constraints
        qp.settings.eps_abs = cfg.eps_abs
        qp.settings.eps_rel = 0.0
        qp.settings.max_iter = cfg.max_iter
        qp.settings.max_iter_in = cfg.max_iter_in
        qp.settings.verbose = False
        qp.settings.initial_guess = (
            proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            if cfg.warm_start
            else proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
        )
        return qp

    def __repr__(self) -> str:
        return f"TorqueAllocator(nv={self.nv}, task_dim={self.task_dim}, config={self.config!r})"

    def set_torque_limit(self, limit: FloatArray | float) -> None:
        """Change the torque box ±limit [N·m] (one per joint or one for all), in place.

        Raises:
            ConfigError: not finite and > 0, or neither 1 nor nv values; nothing changes then.
        """
        arr = _as_positive_vector("torque_limit", limit)
        assert arr is not None
        if arr.size not in (1, self.nv):
            raise ConfigError("torque_limit", f"has {arr.size} entries, expected 1 or {self.nv}")
        self.config = dataclasses.replace(self.config, torque_limit=arr)
        self._limit[:] = arr
        np.negative(self._limit, out=self._neg_limit)
        self._active_tol = 1e-9 * (1.0 + float(self._limit.max()))

    def reset(self) -> None:
        """Forget the warm-start state (the next QP solve starts cold) and clear the status."""
        if self._qp is not None and self._qp_initialised:
            self._qp = self._make_qp()  # not real-time: call outside the control loop
            self._qp_initialised = False
        st = self.status
        st.saturated = st.rate_limited = st.used_qp = False
        st.solver_ok = True
        st.iterations = 0
        st.active[:] = False

    def bounds(self, tau_prev: FloatArray | None, dt: float) -> tuple[FloatArray, FloatArray]:
        """Compute the feasible box [l, u] for this cycle (see the module docstring).

        Args:
            tau_prev: Torque allocated in the previous cycle (nv,) [N·m], or None.
            dt: Period since the previous cycle [s], >= 0.

        Returns:
            Read-only views (lower, upper) of internal buffers [N·m], valid until the next call.
        """
        lo, hi = self._lo, self._hi
        rate = self.torque_rate_limit
        self.status.rate_limited = False
        if rate is not None and tau_prev is not None and dt > 0.0:
            np.multiply(rate, dt, out=self._step)
            np.subtract(tau_prev, self._step, out=lo)
            np.clip(lo, self._neg_limit, self.torque_limit, out=lo)
            np.add(tau_prev, self._step, out=hi)
            np.clip(hi, self._neg_limit, self.torque_limit, out=hi)
            # Did the rate window narrow the box anywhere?
            np.greater(lo, self._neg_limit, out=self._mask)
            np.less(hi, self.torque_limit, out=self._mask2)
            self.status.rate_limited = bool(self._mask.any() or self._mask2.any())
        else:
            np.copyto(lo, self._neg_limit)
            np.copyto(hi, self.torque_limit)
        return self._lo_view, self._hi_view

    def allocate(
        self,
        tau_cmd: FloatArray,
        J: FloatArray,
        Minv: FloatArray,
        tau_prev: FloatArray | None,
        dt: float,
        out: FloatArray | None = None,
        xdd_cmd: FloatArray | None = None,
    ) -> FloatArray:
        """Return the feasible torque for this cycle.

        If ``tau_cmd`` is inside the box it is returned unchanged (bit-for-bit) and no QP is
        solved. Otherwise ``"clip"`` saturates each joint and ``"qp"`` solves

        .. math::

            \\min_{l \\le \\tau \\le u} \\|J M^{-1} (\\tau - \\tau_{cmd})\\|_W^2
            + \\varepsilon s \\|\\tau - \\tau_{cmd}\\|^2

        warm-started from the previous solution. The result is clipped to the box afterwards, so
        it is feasible to machine precision whatever the solver tolerance; if the solver does not
        converge within ``max_iter`` the clipped torque is returned and ``status.solver_ok`` is
        False.

        Args:
            tau_cmd: Commanded torque (nv,) [N·m].
            J: Task Jacobian (task_dim, nv), world-aligned, the rows of the task (only used by
                ``"qp"``; ignored by ``"clip"``).
            Minv: Inverse joint-space inertia (nv, nv) [1/(kg·m²)], from Pinocchio
                (:func:`compute_minverse`); only used by ``"qp"``.
            tau_prev: Torque allocated in the previous cycle (nv,) [N·m], or None (no rate limit).
            dt: Measured period [s], >= 0; 0 (first cycle) skips the rate limit.
            out: Optional (nv,) buffer for the result; by default an internal buffer is used and a
                read-only view of it is returned.
            xdd_cmd: Optional commanded endpoint acceleration (task_dim,) [m/s², rad/s²], e.g.
                :math:`J M^{-1}(\\tau_{cmd} - h + J^T F_e) + \\dot J v`. When given (``"qp"``
                only), distortion along it is weighted by ``direction_weight`` and across it by 1,
                so the QP gives up magnitude before direction (see the module docstring).

        Returns:
            The feasible torque (nv,) [N·m]: ``out`` if given, else a read-only view.

        Raises:
            InvalidStateError: Wrong shape, or a non-finite value in ``tau_cmd``, ``tau_prev``,
                ``dt``, ``J`` or ``Minv``.
        """
        nv = self.nv
        if tau_cmd.shape != (nv,):
            raise InvalidStateError("tau_cmd", f"has shape {tau_cmd.shape}, expected ({nv},)")
        if not math.isfinite(np.vdot(tau_cmd, tau_cmd)):
            raise InvalidStateError("tau_cmd", f"is not finite: {tau_cmd}")
        if tau_prev is not None:
            if tau_prev.shape != (nv,):
                raise InvalidStateError("tau_prev", f"has shape {tau_prev.shape}, expected ({nv},)")
            if not math.isfinite(np.vdot(tau_prev, tau_prev)):
                raise InvalidStateError("tau_prev", f"is not finite: {tau_prev}")
        if not (math.isfinite(dt) and dt >= 0.0):
            raise InvalidStateError("dt", f"= {dt!r} must be finite and >= 0 [s]")
        if out is None:
            res, ret = self._out, self._out_view
        else:
            if out.shape != (nv,):
                raise InvalidStateError("out", f"has shape {out.shape}, expected ({nv},)")
            res = ret = out

        st = self.status
        st.used_qp = False
        st.iterations = 0
        st.solver_ok = True
        lo, hi = self.bounds(tau_prev, dt)

        np.less(tau_cmd, lo, out=self._mask)
        np.greater(tau_cmd, hi, out=self._mask2)
        np.logical_or(self._mask, self._mask2, out=st.active)
        if not st.active.any():
            np.copyto(res, tau_cmd)
            st.saturated = False
            return ret
        st.saturated = True

        if self._qp is None:
            np.clip(tau_cmd, lo, hi, out=res)
            return ret

        self._solve_qp(tau_cmd, J, Minv, lo, hi, res, xdd_cmd)
        # Active set of the result (on a bound, to the solver's resolution).
        tol = self._active_tol
        np.subtract(res, lo, out=self._tmp)
        np.less_equal(self._tmp, tol, out=self._mask)
        np.subtract(hi, res, out=self._tmp)
        np.less_equal(self._tmp, tol, out=self._mask2)
        np.logical_or(self._mask, self._mask2, out=st.active)
        return ret

    def _solve_qp(
        self,
        tau_cmd: FloatArray,
        J: FloatArray,
        Minv: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        res: FloatArray,
        xdd_cmd: FloatArray | None,
    ) -> None:
        """Solve the distortion QP in delta = tau - tau_cmd; write the clipped torque into res."""
        nv, m = self.nv, self.task_dim
        if J.shape != (m, nv):
            raise InvalidStateError("J", f"has shape {J.shape}, expected ({m}, {nv})")
        if Minv.shape != (nv, nv):
            raise InvalidStateError("Minv", f"has shape {Minv.shape}, expected ({nv}, {nv})")
        if xdd_cmd is not None and xdd_cmd.shape != (m,):
            raise InvalidStateError("xdd_cmd", f"has shape {xdd_cmd.shape}, expected ({m},)")
        A, WA, H = self._A, self._WA, self._H
        np.matmul(J, Minv, out=A)  # A = J M^-1  [m/s² per N·m]
        np.multiply(A, self._w_col, out=WA)
        np.matmul(A.T, WA, out=H)  # H = Aᵀ W A
        if xdd_cmd is not None:
            # Direction-preserving weighting: distortion along the commanded endpoint
            # acceleration u costs rho, across it 1:  W' = W^½ (I − (1 − rho) û ûᵀ) W^½,
            # û = W^½ u / |W^½ u|.  H' = Aᵀ W A − (1 − rho) (Aᵀ W^½ û)(Aᵀ W^½ û)ᵀ.
            np.multiply(self._w_sqrt, xdd_cmd, out=self._u)
            unorm = math.sqrt(float(np.dot(self._u, self._u)))
            if unorm > 0.0 and math.isfinite(unorm):
                self._u *= 1.0 / unorm
                np.multiply(self._u, self._w_sqrt, out=self._u)  # W^½ û
                np.matmul(self._u, A, out=self._r)  # (Aᵀ W^½ û)ᵀ
                np.outer(self._r, self._r, out=self._rr)
                self._rr *= 1.0 - self.config.direction_weight
                H -= self._rr
        trace = float(self._diag.sum())
        if not math.isfinite(trace):
            raise InvalidStateError("J, Minv", "J M^-1 is not finite")
        scale = trace / nv if trace > 0.0 else 1.0
        self._diag += self.config.regularization * scale
        H *= 1.0 / (scale * (1.0 + self.config.regularization))  # mean diagonal -> 1
        np.subtract(lo, tau_cmd, out=self._dlo)
        np.subtract(hi, tau_cmd, out=self._dhi)

        qp = self._qp
        assert qp is not None
        if not self._qp_initialised:
            qp.init(H, self._g, None, None, None, None, None, self._dlo, self._dhi)
            self._qp_initialised = True
        else:
            qp.update(H=H, l_box=self._dlo, u_box=self._dhi)
        qp.solve()
        info = qp.results.info
        st = self.status
        st.used_qp = True
        st.iterations = int(info.iter)
        st.solver_ok = info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
        if st.solver_ok:
            np.add(tau_cmd, qp.results.x, out=res)
            np.clip(res, lo, hi, out=res)
        else:
            np.clip(tau_cmd, lo, hi, out=res)
