"""A Franka (FR3, Panda) on pylibfranka behind the project's :class:`rt.driver.Driver`.

The controller, :class:`rt.loop.ControlLoop` and the watchdog run unchanged; this driver maps
libfranka's torque interface onto ``read``/``write``:

- **State.** ``q``, ``v`` from ``q``, ``dq``. The wrench is ``-K_F_ext_hat_K``: libfranka reports
  the wrench the robot exerts *on the environment*, the controller wants the one acting *on the
  arm* (a sign error moves the arm against a push). Its frame K is libfranka's stiffness frame;
  the driver re-expresses it in the flange frame F (``F_T_K = F_T_EE · EE_T_K``, read at start,
  the dual action of SE(3)), which is ``link8`` of the FR3 URDF, the controller's control and
  sensor frame. Without ``set_EE``/``set_K`` and without a hand, K is the flange: the map is the
  negation alone.
- **dt.** :attr:`FrankaDriver.dt`: the wall-clock time between samples (``dt_source="wall"``,
  the default: against franka-sim, whose physics and state stream are separate threads, the
  robot's ``Duration`` says 1 ms while states arrive at 625-845 Hz) or the robot's ``Duration``
  (``"robot"``, for hardware). The loop runs on :class:`PacedClock`: ``readOnce`` blocks until
  the robot's next state, so the robot paces the loop, as in libfranka's ``Robot::control``.
- **Gravity.** The robot compensates gravity itself; ``write(tau)`` sends
  ``tau - ĝ(q)`` with ĝ from the controller's own Pinocchio model (``Model.gravity`` returns
  zeros against the sim, which sends ``O_ddP_O = 0``). Coriolis stays in ``tau``: the robot does
  not add it.
- **Torque rate.** ``writeOnce`` applies no rate limit and the robot aborts above 1000 N·m/s
  (``controller_torque_discontinuity``); :func:`limit_rate` clamps each command's change from the
  previous one to ``max_rate · 1 ms``, as libfranka's ``limitRate`` does.
- **Faults.** A libfranka exception in ``readOnce``/``writeOnce`` (a reflex: ``ControlException``;
  a lost link: ``NetworkException``) ends the motion; the driver records the robot's
  ``last_motion_errors``, counts the reflex and reports ``DriverStatus.ARM_ERROR`` (or
  ``PEER_DEAD``) in every later state, which the watchdog latches as a ``driver_fault`` (stop
  category 0). A Franka that reflexes stops itself and engages its brakes: the state then says
  ``brake_engaged``. No error recovery happens unless asked: ``recover_on_start`` in the
  configuration, or :meth:`FrankaDriver.recover`.
- **Brakes.** ``has_brakes`` is True; ``set_brake(True)`` ends torque control (``Robot.stop``),
  after which the robot stops and holds itself with its own controller and brakes: no torque of
  ours reaches it any more. Releasing needs a new motion: :meth:`FrankaDriver.close` and a new
  driver.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from rt.driver import Driver, DriverStatus, RobotState
from rt.errors import DriverError, RtConfigError

#: The FR3 arm (no hand) the controller models; its control frame is ``link8`` (the flange).
FR3_URDF = Path(__file__).resolve().parents[1] / "urdf" / "fr3.urdf"
FR3_FRAME = "link8"
MAX_TORQUE_RATE = 1000.0  # [N·m/s] per joint, libfranka's kMaxTorqueRate
DELTA_T = 1e-3  # [s] the robot's nominal period, libfranka's kDeltaT

# libfranka's defaults in its examples' setDefaultBehavior: 20 N·m / 20 N, a generous margin.
_TORQUE_THRESHOLDS = (20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0)  # [N·m]
_FORCE_THRESHOLDS = (20.0, 20.0, 20.0, 25.0, 25.0, 25.0)  # [N, N·m]


@dataclass(frozen=True)
class FrankaConfig:
    """The robot's settings (a ``[franka]`` table in TOML: :meth:`from_toml`).

    Attributes:
        host: The robot's (or franka-sim's) address.
        load_mass: Mass of the load on the flange, for ``set_load`` [kg] (0: none set).
        load_com: Its centre of mass in the flange frame [m].
        load_inertia: Its inertia about the centre of mass, row-major 3x3 [kg·m²].
        lower_torque_thresholds, upper_torque_thresholds: ``set_collision_behavior``'s joint
            contact / collision thresholds [N·m].
        lower_force_thresholds, upper_force_thresholds: Its Cartesian ones [N, N·m].
        dt_source: ``"wall"`` (measured between samples) or ``"robot"`` (libfranka's Duration).
        max_torque_rate: The rate limit of every command [N·m/s] (<= 1000).
        remove_gravity: Send ``tau - ĝ(q)`` (the robot compensates gravity itself).
        recover_on_start: Call ``automatic_error_recovery`` before starting (never otherwise).
        realtime: ``"ignore"`` (any kernel) or ``"enforce"`` (libfranka's default, PREEMPT_RT).
        urdf: The controller's model of the arm.
        frame: Its control frame (the flange for libfranka's K frame by default).
    """

    host: str = "127.0.0.1"
    load_mass: float = 0.0  # [kg]
    load_com: tuple[float, ...] = (0.0, 0.0, 0.0)  # [m]
    load_inertia: tuple[float, ...] = (0.0,) * 9  # [kg·m²]
    lower_torque_thresholds: tuple[float, ...] = _TORQUE_THRESHOLDS
    upper_torque_thresholds: tuple[float, ...] = _TORQUE_THRESHOLDS
    lower_force_thresholds: tuple[float, ...] = _FORCE_THRESHOLDS
    upper_force_thresholds: tuple[float, ...] = _FORCE_THRESHOLDS
    dt_source: str = "wall"
    max_torque_rate: float = MAX_TORQUE_RATE  # [N·m/s]
    remove_gravity: bool = True
    recover_on_start: bool = False
    realtime: str = "ignore"
    urdf: str = str(FR3_URDF)
    frame: str = FR3_FRAME

    def __post_init__(self) -> None:
        sizes = {"load_com": 3, "load_inertia": 9, "lower_torque_thresholds": 7,
                 "upper_torque_thresholds": 7, "lower_force_thresholds": 6,
                 "upper_force_thresholds": 6}
        for name, n in sizes.items():
            value = tuple(float(x) for x in getattr(self, name))
            if len(value) != n or not all(math.isfinite(x) for x in value):
                raise RtConfigError(name, getattr(self, name), f"{n} finite numbers")
            object.__setattr__(self, name, value)
        if not (math.isfinite(self.load_mass) and self.load_mass >= 0.0):
            raise RtConfigError("load_mass", self.load_mass, "a finite mass >= 0 [kg]")
        if self.dt_source not in ("wall", "robot"):
            raise RtConfigError("dt_source", self.dt_source, "'wall' or 'robot'")
        if self.realtime not in ("ignore", "enforce"):
            raise RtConfigError("realtime", self.realtime, "'ignore' or 'enforce'")
        if not (0.0 < self.max_torque_rate <= MAX_TORQUE_RATE):
            raise RtConfigError("max_torque_rate", self.max_torque_rate,
                                f"a rate in (0, {MAX_TORQUE_RATE:g}] [N·m/s]")

    @classmethod
    def from_toml(cls, path: str | Path, **overrides: Any) -> FrankaConfig:
        """Read the ``[franka]`` table of a TOML file (unknown keys are refused)."""
        with open(path, "rb") as fh:
            table = tomllib.load(fh).get("franka", {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(table) - known)
        if unknown:
            raise RtConfigError("franka", unknown, f"keys among {sorted(known)}")
        table.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**table)


def _scheduler() -> tuple[int, int] | None:
    """The calling thread's scheduling policy and priority, or None where unknown."""
    try:
        return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    except (AttributeError, OSError):
        return None


def _restore_scheduler(saved: tuple[int, int]) -> None:
    policy, priority = saved
    with contextlib.suppress(AttributeError, OSError):
        if os.sched_getscheduler(0) != policy:
            os.sched_setscheduler(0, policy, os.sched_param(priority))


#: Commands over which libfranka computes ``control_command_success_rate``.
SUCCESS_WINDOW = 100


def limit_rate(tau: np.ndarray, tau_last: np.ndarray, max_rate: float, out: np.ndarray,
               delta_t: float = DELTA_T) -> np.ndarray:
    """libfranka's ``limitRate`` for torques: ``out = tau_last + clip(tau - tau_last, ±max_rate·Δt)``.

    Args:
        tau: The wanted command (nv,) [N·m].
        tau_last: The last command sent (nv,) [N·m].
        max_rate: The largest rate [N·m/s].
        out: Where the limited command goes (may be ``tau``).
        delta_t: The robot's nominal period [s].
    """
    step = max_rate * delta_t
    np.subtract(tau, tau_last, out=out)
    np.clip(out, -step, step, out=out)
    out += tau_last
    return out


class PacedClock:
    """The loop's clock when the robot paces it: ``readOnce`` blocks until the next state, so
    sleeping to a deadline would only add latency. ``now_ns`` is the monotonic clock."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until_ns(self, deadline_ns: int) -> None:
        """Return at once (the driver's ``read`` waits for the robot)."""


def _matrix(col_major16: Any) -> np.ndarray:
    return np.asarray(col_major16, dtype=float).reshape(4, 4, order="F")


@dataclass
class FrankaStats:
    """What the run saw of the robot."""

    success_rate_min: float = 1.0
    reflexes: int = 0
    max_torque_rate_nm_s: float = 0.0  # [N·m/s] largest |Δτ| between commands / 1 ms
    errors: list[str] = field(default_factory=list)
    samples: int = 0

    def as_dict(self) -> dict[str, Any]:
        return {"success_rate_min": self.success_rate_min, "reflexes": self.reflexes,
                "max_torque_rate_nm_s": self.max_torque_rate_nm_s, "errors": list(self.errors),
                "samples": self.samples}


class FrankaDriver(Driver):
    """A Franka in torque control through pylibfranka (see the module docstring).

    Args:
        config: The robot's settings.
        model: The controller's Pinocchio model of the arm (for ĝ(q)); nq = nv = 7.
        robot_factory: Builds the ``pylibfranka.Robot`` (tests); default: pylibfranka's.

    Raises:
        RtConfigError: If the model is not a 7-joint arm.
        DriverError: From :meth:`start`, if pylibfranka is missing or the robot refuses.
    """

    has_brakes = True

    def __init__(self, config: FrankaConfig, model: pin.Model,
                 robot_factory: Any = None) -> None:
        if model.nq != 7 or model.nv != 7:
            raise RtConfigError("model", (model.nq, model.nv), "a 7-joint arm (nq = nv = 7)")
        self.config = config
        self.nq = self.nv = 7
        self.model = model
        self.data = model.createData()
        self._factory = robot_factory
        self.robot: Any = None
        #: What read/write call (``readOnce``/``writeOnce``): libfranka's handle, or a wrapper of
        #: it that borrows :attr:`handle` (never one that keeps the handle itself).
        self.control: Any = None
        self._handle: Any = None
        self.stats = FrankaStats()
        self.dt = 0.0  # [s] the period before the newest sample (0 at the first)
        self.active = False
        self._status = int(DriverStatus.OK)
        self._braked = False
        self._seq = -1
        self._t = 0.0
        self._last_wall = -1
        self._q = np.zeros(7)
        self._tau_last = np.zeros(7)  # the last torque sent [N·m] (gravity removed)
        self._tau_out = np.zeros(7)
        self._raw = np.zeros(6)
        self._X = np.eye(6)  # K wrench -> flange wrench (dual action of F_T_K)
        self._sent = 0  # commands written
        self._sched: tuple[int, int] | None = None  # the policy before libfranka raised it

    def __repr__(self) -> str:
        return (f"FrankaDriver(host={self.config.host!r}, active={self.active}, "
                f"status={DriverStatus(self._status).name}, reflexes={self.stats.reflexes})")

    # -- link ------------------------------------------------------------------------------

    def start(self) -> None:
        """Connect, apply the settings, start torque control. Idempotent."""
        if self.robot is not None:
            return
        try:
            import pylibfranka as pf
        except ImportError as exc:
            raise DriverError("pylibfranka is not installed: pip install -e '.[franka]'") from exc
        c = self.config
        # libfranka raises the calling thread to SCHED_FIFO 99 where it can (root, even with
        # kIgnore); the process's own real-time settings (rt.realtime) are the loop's business,
        # so the policy is put back when the driver closes.
        self._sched = _scheduler()
        try:
            if self._factory is not None:
                self.robot = self._factory(c.host)
            else:
                rt_cfg = (pf.RealtimeConfig.kIgnore if c.realtime == "ignore"
                          else pf.RealtimeConfig.kEnforce)
                self.robot = pf.Robot(c.host, rt_cfg)
            if c.recover_on_start:
                self.robot.automatic_error_recovery()
            self.robot.set_collision_behavior(list(c.lower_torque_thresholds),
                                              list(c.upper_torque_thresholds),
                                              list(c.lower_force_thresholds),
                                              list(c.upper_force_thresholds))
            if c.load_mass > 0.0:
                inertia = np.asarray(c.load_inertia).reshape(3, 3)
                self.robot.set_load(c.load_mass, list(c.load_com),
                                    list(inertia.flatten(order="F")))
            s = self.robot.read_once()
            self.set_wrench_frame(_matrix(s.F_T_EE) @ _matrix(s.EE_T_K))
            self._tau_last[:] = 0.0  # the robot starts torque control from zero torque
            self._handle = self.robot.start_torque_control()
            self.control = self._handle
        except Exception as exc:  # pylibfranka raises RuntimeError subclasses
            self.robot = None
            raise DriverError(f"Franka at {c.host}: {type(exc).__name__}: {exc}") from exc
        self.active = True

    @property
    def handle(self) -> Any:
        """libfranka's active-control handle while torque control runs, else None. Borrow it
        per call; a reference kept past :meth:`close` would outlive the Robot it locks."""
        return self._handle

    def set_wrench_frame(self, F_T_K: np.ndarray) -> None:
        """The map from libfranka's K-frame wrench to the flange frame (at its origin, in its
        axes): ``f_F = R f_K``, ``m_F = R m_K + p × R f_K`` for ``F_T_K = (R, p)``."""
        R, p = F_T_K[:3, :3], F_T_K[:3, 3]
        X = np.zeros((6, 6))
        X[:3, :3] = R
        X[3:, 3:] = R
        X[3:, :3] = pin.skew(p) @ R
        self._X[:] = X

    def recover(self) -> None:
        """Clear the robot's errors (``automatic_error_recovery``) and the driver's fault; the
        caller starts a new motion (:meth:`close` and a new driver, or :meth:`start`)."""
        if self.robot is None:
            raise DriverError("not connected")
        self.robot.automatic_error_recovery()
        self._status = int(DriverStatus.OK)

    def close(self) -> None:
        """End torque control and disconnect. Idempotent."""
        if self.robot is not None and self.active:
            try:
                self.robot.stop()
            except Exception:  # noqa: BLE001 - a robot in reflex refuses stop; nothing to do
                pass
        self.active = False
        # libfranka's active-control handle holds a lock on the Robot's control mutex: it must
        # be destroyed before the Robot (the other order unlocks a freed mutex; glibc aborted
        # on it, `tpp.c: __pthread_tpp_change_priority`, in 1 of 6 runs).
        self.control = None
        self._handle = None
        self.robot = None
        if self._sched is not None:
            _restore_scheduler(self._sched)
            self._sched = None

    # -- cycle -----------------------------------------------------------------------------

    def read(self, state: RobotState) -> bool:
        """Wait for the robot's next state and map it (see the module docstring)."""
        state.status = self._status
        state.brake_engaged = self._braked
        if not self.active:
            return False
        try:
            s, duration = self.control.readOnce()
        except Exception as exc:  # noqa: BLE001 - every libfranka error is a motion error
            self._fail(exc)
            state.status = self._status
            state.brake_engaged = self._braked
            return False
        now = time.monotonic_ns()
        if self.config.dt_source == "robot":
            self.dt = duration.to_sec()
        else:
            self.dt = 0.0 if self._last_wall < 0 else (now - self._last_wall) * 1e-9
        self._last_wall = now
        self._t += self.dt
        state.q[:] = s.q
        state.v[:] = s.dq
        self._raw[:] = s.K_F_ext_hat_K
        np.matmul(self._X, self._raw, out=state.wrench)
        np.negative(state.wrench, out=state.wrench)  # on the environment -> on the arm
        self._q[:] = state.q
        self._seq += 1
        state.seq = self._seq
        state.t = self._t
        st = self.stats
        st.samples += 1
        # libfranka's rate is over the last 100 commands: before 100 have been written its window
        # is not full (the sim reports 0 before the first, a fraction after), so it says nothing.
        if self._sent >= SUCCESS_WINDOW:
            rate = float(s.control_command_success_rate)
            if rate < st.success_rate_min:
                st.success_rate_min = rate
        return True

    def write(self, tau: np.ndarray) -> None:
        """Send ``tau - ĝ(q)``, rate-limited, as a ``Torques`` command."""
        if tau.shape != (7,):
            raise DriverError(f"torque command of shape {tau.shape}, expected (7,)")
        if not self.active:
            return
        out = self._tau_out
        if self.config.remove_gravity:
            g = pin.computeGeneralizedGravity(self.model, self.data, self._q)
            np.subtract(tau, g, out=out)
        else:
            out[:] = tau
        limit_rate(out, self._tau_last, self.config.max_torque_rate, out=out)
        rate = float(np.max(np.abs(out - self._tau_last))) / DELTA_T
        if rate > self.stats.max_torque_rate_nm_s:
            self.stats.max_torque_rate_nm_s = rate
        self._tau_last[:] = out
        try:
            import pylibfranka as pf

            self.control.writeOnce(pf.Torques(out.tolist()))  # pybind copies a list: no view
        except Exception as exc:  # noqa: BLE001
            self._fail(exc)
            return
        self._sent += 1

    def set_brake(self, engage: bool) -> None:
        """True: end torque control, so the robot stops and holds itself (its brakes)."""
        if engage:
            if self.active and self.robot is not None:
                try:
                    self.robot.stop()
                except Exception as exc:  # noqa: BLE001
                    self.stats.errors.append(f"stop: {type(exc).__name__}: {exc}")
            self.active = False
            self._braked = True
        elif self._braked:
            raise DriverError("a stopped Franka is released by a new motion: close this driver "
                              "and start a new one")

    def _fail(self, exc: Exception) -> None:
        """A motion error: record it, latch a driver status, count a reflex."""
        name = type(exc).__name__
        detail = f"{name}: {exc}"
        try:
            errs = str(self.robot.read_once().last_motion_errors)
            if errs:
                detail += f" (last_motion_errors: {errs})"
        except Exception:  # noqa: BLE001 - the link may be gone
            pass
        self.stats.errors.append(detail)
        if name == "NetworkException":
            self._status = int(DriverStatus.PEER_DEAD)
        else:
            self._status = int(DriverStatus.ARM_ERROR)
            self.stats.reflexes += 1
        self.active = False
        self._braked = True  # a Franka that reflexes stops and engages its brakes
