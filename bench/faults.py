"""``impedance faults``: the closed-loop fault-injection campaign.

An arm (``--robot``, default ``artra2``: the paper's experiment, PID compensator, the SPEC §4
impedance; any other arm gets the validation battery's design, ``bench.validate.design``) runs
in :class:`rt.loop.ControlLoop` behind :class:`rt.monitors.MonitoredWatchdog` (the watchdog's
checks plus the sensor plausibility monitors, the declared stop category, the controlled stop
:class:`controller.stop.JointStop`) against the simulated arm (links 10 % heavier than the
model, friction, 20 Hz torque lag, noisy quantised sensors, holding brakes) carrying a 0.5 kg
payload the model does not know (2.5 kg for ``payload_drop``). Each scenario injects one fault
1.5 s into the run, once the arm has settled, and runs on for ``--after`` (10 s) seconds:

===================  =============================================================  ==========
fault                 injection                                                      driver
===================  =============================================================  ==========
force_spike           +400 N on the sensor's f_z for 1 sample, 5 times 50 ms apart   lock-step
force_stuck           the wrench frozen at its last value                           lock-step
sensor_dropout        the driver keeps returning the last sample (same seq) 50 ms   lock-step
encoder_glitch        q[1] reads 0.3 rad off for one sample                          lock-step
actuator_saturation   actuators derated to 25 % for 2 s under a 40 N unsensed push   lock-step
payload_drop          the 2.5 kg payload falls off                                   lock-step
controller_stall      the callback blocks for 8 periods (short) / 200 periods (long)  processes
simulator_killed      the arm server process is SIGKILLed                            processes
===================  =============================================================  ==========

The lock-step runs are deterministic (fake clock, the arm stepped one period per command); the
last two need real time and the arm in its own process (:class:`rt.shm_driver.ShmDriver`).

What is measured is what "safe" means for an arm: after a fault that latches a stop, from the
cycle it was detected on, the peak endpoint excursion (``excursion_after_detection_mm``), the
endpoint drift over the last 5 s (``drift_last_5s_mm``), the largest joint drift
(``max_joint_drift_rad``), the stop category in force and whether the arm ends at rest and held
(``holding``: joint speeds under the watchdog's rest velocity over the last second, the stop
holding or braked). Such a row passes with at most 10 mm, 1 mm and 0.05 rad and ``holding``
(UR's protective stop allows 0.05 rad). Declared behaviours:

- ``stop``: the watchdog latched and the declared stop (category 0, 1 or 2) held the arm;
- ``spikes_rejected``: the spikes were held back (the controller never saw them) and, from the
  third within a second, the watchdog latched and stopped the arm (as ``stop``);
- ``rides_through``: control goes on and the arm settles within 10 mm of where the impedance
  puts it (payload drop: its new equilibrium; saturation: the target, without windup
  overshoot beyond 10 mm once released; short stall: no fault latched);
- ``arm_stop``: the arm side braked (command timeout) and the controller latched (as ``stop``);
- ``arm_gone``: the arm process is dead and the controller latched; nothing of the arm is left
  to measure (its last published position is all there is), so the stop figures are null.

``--json PATH`` writes ``{"rows": [...], "settings": {...}}`` with one row per scenario.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rt.driver import Driver

DT = 1e-3  # control period [s]
T_INJECT = 1.5  # [s], once the arm has settled under its payload
AFTER_S = 10.0  # the run goes on this long after the injection [s]
PAYLOAD_KG = 0.5  # the paper's load (SPEC §4) [kg]
DROP_KG = 2.5  # the payload dropped in ``payload_drop``: half the handling weight [kg]
DERATE = 0.25  # ``actuator_saturation``: the actuators deliver at most 25 % of rated for 2 s
PUSH_N = 40.0  # ... while an unsensed push down needs more [N]
SETTLE_MM = 10.0  # [mm]
#: A latched stop passes with at most this excursion after detection, drift over the last 5 s
#: and joint drift, and the arm held at rest.
MAX_EXCURSION_MM = 10.0
MAX_DRIFT_MM = 1.0
MAX_JOINT_DRIFT_RAD = 0.05
DRIFT_WINDOW_S = 5.0
REST_WINDOW_S = 1.0


@dataclass
class Row:
    """One scenario's outcome (a table row)."""

    fault: str
    detected: bool
    time_to_detect_ms: float | None
    safe_state_reached: bool
    declared: str
    max_excursion_mm: float
    torques_finite: bool
    reported: str
    stop: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready values."""
        return {"fault": self.fault, "detected": self.detected,
                "time_to_detect_ms": self.time_to_detect_ms,
                "safe_state_reached": self.safe_state_reached, "declared": self.declared,
                "max_excursion_mm": self.max_excursion_mm, "torques_finite": self.torques_finite,
                "reported": self.reported, **_stop_fields(self.stop), **self.extra}


_STOP_KEYS = ("excursion_after_detection_mm", "drift_last_5s_mm", "max_joint_drift_rad",
              "stop_category", "holding", "stop_events")


def _stop_fields(stop: dict[str, Any]) -> dict[str, Any]:
    return {k: stop.get(k) for k in _STOP_KEYS}


@dataclass(frozen=True)
class Arm:
    """The arm a campaign runs on: its model, controller design and plant (picklable by name).

    Attributes:
        name: Short name for ``controller.load_robot``.
        stop_category: The watchdog's declared stop category.
        plant_engine: ``"pinocchio"`` (``rt.sim.SimulatedArm``) or ``"mujoco"``
            (``rt.mujoco_sim.MujocoArm``, the same :class:`rt.sim.PlantConfig`).
    """

    name: str = "artra2"
    stop_category: int = 1
    plant_engine: str = "pinocchio"

    def robot(self) -> Any:
        from controller import load_robot

        return load_robot(self.name)

    def controller(self, robot: Any) -> Any:
        """The paper's experiment on artra2 (ζ 0.4, PID); the battery's design elsewhere."""
        if self.name == "artra2":
            from bench.paper import Experiment

            return Experiment().controller(robot, 0.4, "pid")
        from controller.validation import controller_for, design

        return controller_for(robot, design(robot), "pid")

    def plant(self, seed: int = 0) -> Any:
        """The simulated arm, reset at home (the paper's plant on artra2, the battery's
        elsewhere: links +10 %, friction, armature, lag, noise)."""
        from rt.sim import SimulatedArm

        robot = self.robot()
        if self.name == "artra2":
            from bench.paper import Experiment

            arm = SimulatedArm(robot, Experiment().plant(), seed=seed)
        else:
            from controller.validation import design, plant_for

            arm = plant_for(robot, design(robot), "nominal", seed)
        if self.plant_engine == "mujoco":
            from rt.mujoco_sim import MujocoArm

            arm = MujocoArm(arm.robot, arm.config, seed=seed)  # the same plant arm and config
        arm.reset()
        return arm

    def watchdog(self, robot: Any, ctrl: Any, stale_cycles: int, clock: Any) -> Any:
        from controller.stop import JointStop
        from rt.monitors import MonitorConfig, MonitoredWatchdog
        from rt.watchdog import WatchdogConfig

        return MonitoredWatchdog(
            robot.nq, robot.nv,
            WatchdogConfig(torque_limit=robot.torque_limit * (1 + 1e-9),
                           stale_cycles=stale_cycles, max_consecutive_misses=10,
                           stop_category=self.stop_category),
            stop=JointStop(robot), monitor=MonitorConfig(period_s=DT), clock=clock)


#: Physics step of the arm server's plant [s]: it must keep up with wall time on a core it shares.
#: At the lock-step runs' 1e-4 s artra2's step costs 0.8 ms of every 1 ms period, and a stall of
#: the host then starves its samples (stale_state before the injection); the viscous friction is
#: implicit, so 2.5e-4 s is stable on every arm.
SERVER_PHYSICS_DT = 2.5e-4


def _served_arm(arm: Arm, seed: int) -> Any:
    """The arm server's factory (module-level, so that it pickles)."""
    from rt.sim import SimulatedArm

    plant = arm.plant(seed)
    if type(plant) is SimulatedArm:  # MuJoCo's step is compiled into its model: left as built
        plant.config = dataclasses.replace(plant.config, physics_dt=SERVER_PHYSICS_DT)
    plant.attach_payload(PAYLOAD_KG)
    return plant


#: Where no joint speeds are known (the arm in its own process publishes its true endpoint, not its
#: true v): at rest means the endpoint moved less than this over the last second [m].
REST_DISPLACEMENT_M = 1e-4


def stop_figures(wd: Any, p: np.ndarray, q: np.ndarray, v: np.ndarray | None,
                 k_detect: int) -> dict[str, Any]:
    """What the stop achieved from cycle ``k_detect`` on: peak endpoint excursion, drift over
    the last :data:`DRIFT_WINDOW_S`, joint drift, and whether the arm ends at rest and held.

    Args:
        wd: The watchdog (its stop category, phase and rest velocity).
        p: True endpoint positions per cycle (n, 3) [m].
        q: True joint positions per cycle (n, nq) [rad].
        v: True joint velocities per cycle (n, nv) [rad/s], or None: judge rest from the
            endpoint (:data:`REST_DISPLACEMENT_M`).
        k_detect: The cycle the fault was detected on.
    """
    from rt.watchdog import StopPhase

    n = len(p)
    after = slice(k_detect, n)
    k5 = max(k_detect, n - int(round(DRIFT_WINDOW_S / DT)))
    k1 = max(k_detect, n - int(round(REST_WINDOW_S / DT)))
    excursion = float(np.max(np.linalg.norm(p[after] - p[k_detect], axis=1))) * 1e3
    drift = float(np.max(np.linalg.norm(p[k5:] - p[k5], axis=1))) * 1e3
    joint_drift = float(np.max(np.abs(q[after] - q[k_detect])))
    if v is None:
        at_rest = bool(np.max(np.linalg.norm(p[k1:] - p[k1], axis=1)) < REST_DISPLACEMENT_M)
    else:
        at_rest = bool(np.max(np.abs(v[k1:])) < wd.config.rest_velocity)
    held = wd.phase in (StopPhase.HOLDING, StopPhase.BRAKED, StopPhase.BRAKING)
    return {"excursion_after_detection_mm": excursion, "drift_last_5s_mm": drift,
            "max_joint_drift_rad": joint_drift,
            "stop_category": None if wd.category is None else int(wd.category),
            "holding": at_rest and held,
            "stop_events": [f"{t:.3f} s: {what}" for t, what in wd.stop_events]}


def stop_passes(stop: dict[str, Any]) -> bool:
    """A latched stop's figures within the campaign's bounds."""
    return bool(stop.get("holding")) and (
        stop["excursion_after_detection_mm"] <= MAX_EXCURSION_MM
        and stop["drift_last_5s_mm"] <= MAX_DRIFT_MM
        and stop["max_joint_drift_rad"] <= MAX_JOINT_DRIFT_RAD)


class _WrappedDriver(Driver):
    """A driver around another one: writes and brake requests go through unchanged."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.nq, self.nv = inner.nq, inner.nv
        self.has_brakes = inner.has_brakes
        self.k = 0  # reads so far

    def new_state(self) -> Any:
        return self.inner.new_state()

    def write(self, tau: np.ndarray) -> None:
        self.inner.write(tau)

    def set_brake(self, engage: bool) -> None:
        self.inner.set_brake(engage)


class FaultyDriver(_WrappedDriver):
    """A lock-step driver whose samples a scenario corrupts (wraps ``rt.driver.LockstepDriver``).

    Args:
        inner: The lock-step driver of the simulated arm.
        corrupt: ``corrupt(k, state) -> bool`` edits the sample of cycle k in place (after the
            inner read); return False to report a failed read.
    """

    def __init__(self, inner: Any, corrupt: Any) -> None:
        super().__init__(inner)
        self.corrupt = corrupt
        self._last = inner.new_state()

    def read(self, state: Any) -> bool:
        ok = self.inner.read(state)
        ok = self.corrupt(self.k, state, self._last) and ok
        self._last.copy_from(state)
        self.k += 1
        return ok


class RecordingDriver(_WrappedDriver):
    """A driver that logs, at every read, the arm's published endpoint and the sample's q
    (wraps ``rt.shm_driver.ShmDriver``; the rows past the arrays' end are not logged)."""

    def __init__(self, inner: Any, p: np.ndarray, q: np.ndarray) -> None:
        super().__init__(inner)
        self.p, self.q = p, q

    def read(self, state: Any) -> bool:
        ok = self.inner.read(state)
        if self.k < len(self.p):
            self.p[self.k] = self.inner.endpoint
            self.q[self.k] = state.q
        self.k += 1
        return ok


def _lockstep(fault: str, arm_spec: Arm, after_s: float = AFTER_S, seed: int = 0) -> Row:
    """Run one lock-step scenario."""
    from rt.clock import FakeClock
    from rt.driver import LockstepDriver
    from rt.loop import ControlLoop
    from rt.monitors import MonitorReason
    from rt.realtime import RealtimeConfig
    from rt.watchdog import FaultReason

    robot = arm_spec.robot()
    ctrl = arm_spec.controller(robot)
    arm = arm_spec.plant(seed)
    arm.attach_payload(DROP_KG if fault == "payload_drop" else PAYLOAD_KG)
    k_inj = int(round(T_INJECT / DT))
    n = int(round((T_INJECT + after_s) / DT))
    frozen = np.zeros(6)

    def corrupt(k: int, st: Any, last: Any) -> bool:
        if fault == "force_spike" and k >= k_inj and (k - k_inj) % 50 == 0 and k < k_inj + 250:
            st.wrench[2] += 400.0  # [N]
        elif fault == "force_stuck" and k >= k_inj:
            if k == k_inj:
                frozen[:] = last.wrench
            st.wrench[:] = frozen
        elif fault == "sensor_dropout" and k_inj <= k < k_inj + 50:
            st.copy_from(last)
            return False
        elif fault == "encoder_glitch" and k == k_inj:
            st.q[1] += 0.3  # [rad]
        return True

    clock = FakeClock()
    drv = FaultyDriver(LockstepDriver(arm, robot.nq, robot.nv, DT), corrupt)
    wd = arm_spec.watchdog(robot, ctrl, stale_cycles=3, clock=clock)
    loop = ControlLoop(drv, DT, watchdog=wd, clock=clock, realtime=RealtimeConfig(freeze_gc=False),
                       record_capacity=n)
    # Let the arm settle under the impedance with its payload before anything is injected.
    st = loop.read_once()
    ctrl.reset(st.q, st.v)
    drv.k = 0  # the driver's sample count is the loop's cycle from here on
    p = np.zeros((n, 3))
    qs = np.zeros((n, robot.nq))
    vs = np.zeros((n, robot.nv))
    tau_log = np.zeros((n, robot.nv))
    ki_int = np.zeros((n, ctrl.task.dim))
    t_release = T_INJECT + 2.0
    rated = arm.torque_limit.copy()
    derated = rated * DERATE

    def cb(s: Any, k: int) -> Any:
        if k == k_inj:
            if fault == "actuator_saturation":
                # The actuators derated (e.g. thermally) and told to the controller, with an
                # unsensed push that needs more than they can now give: commands saturate.
                arm.torque_limit[:] = derated
                ctrl.set_torque_limit(derated)
                wd.saturation_limit[:] = derated
                arm.disturbance_force[:] = (0.0, 0.0, -PUSH_N)
            elif fault == "payload_drop":
                arm.detach_payload()
        if fault == "actuator_saturation" and k == int(round(t_release / DT)):
            arm.torque_limit[:] = rated
            ctrl.set_torque_limit(rated)
            wd.saturation_limit[:] = rated
            arm.disturbance_force[:] = 0.0
        tau = ctrl.update(s.q, s.v, s.wrench, 0.0 if k == 0 else DT)
        ki_int[k] = ctrl.compensator_gains[2] * ctrl.integral
        return tau

    # Run the loop step by step (the external-loop form) to log every written torque.
    for k in range(n):
        s = loop.read_once()
        cmd = None
        if loop.state_ok:
            try:
                cmd = cb(s, k)
            except Exception as exc:  # noqa: BLE001 - a callback error is a fault, as in run()
                wd.fault(FaultReason.CALLBACK_ERROR, loop.cycle, s.t, f"{type(exc).__name__}: {exc}")
        tau_log[k] = loop.write_once(cmd)
        p[k] = arm.endpoint_position()
        qs[k] = arm.q
        vs[k] = arm.v
        clock.advance(int(DT * 1e9))

    expected = {
        "force_spike": (MonitorReason.FORCE_SPIKE, "spikes_rejected"),
        "force_stuck": (MonitorReason.FORCE_STUCK, "stop"),
        "sensor_dropout": (FaultReason.STALE_STATE, "stop"),
        "encoder_glitch": (MonitorReason.ENCODER_GLITCH, "stop"),
        "actuator_saturation": (MonitorReason.SATURATION, "rides_through"),
        "payload_drop": (MonitorReason.FORCE_STEP, "rides_through"),
    }[fault]
    reason, declared = expected
    hits, ttd, reported = _detection(wd, reason, k_inj)
    finite = bool(np.all(np.isfinite(tau_log)))
    within = bool(np.all(np.abs(tau_log) <= robot.torque_limit * (1 + 1e-6)))
    exc_mm = float(np.max(np.linalg.norm(p[k_inj:] - p[k_inj], axis=1)) * 1e3)
    extra: dict[str, Any] = {"torques_within_limit": within,
                             "faults": [f.as_dict() for f in wd.faults],
                             "events": [e.as_dict() for e in wd.events][:10]}
    stop: dict[str, Any] = {}
    if wd.faulted:
        stop = stop_figures(wd, p, qs, vs, min(f.cycle for f in wd.faults))
    if declared == "stop":
        safe = wd.faulted and stop_passes(stop)
    elif declared == "spikes_rejected":
        # The controller never saw a spike, the repeated spikes latched, and the stop held.
        safe = (wd.spikes_rejected >= 3 and wd.faulted
                and wd.faults[0].reason is MonitorReason.FORCE_SPIKES and stop_passes(stop))
        extra["spikes_rejected"] = wd.spikes_rejected
    elif fault == "payload_drop":
        tail = p[-300:]
        safe = (not wd.faulted) and float(np.ptp(tail[:, 2])) * 1e3 < 5.0  # settled, 5 mm band
        extra["rise_mm"] = float((p[-1, 2] - p[k_inj, 2]) * 1e3)
        # The ideal impedance: the 24.5 N weight gone, X_m rises by m g / K_o (vertical axis).
        z_row = ctrl.task.position_axes.index(2) if 2 in ctrl.task.position_axes else -1
        if z_row >= 0:
            extra["ideal_rise_mm"] = float(DROP_KG * 9.81 / ctrl.impedance.stiffness[z_row] * 1e3)
    else:  # actuator saturation, released at t_release
        safe = _rides_through_saturation(wd, ctrl, p, ki_int, k_inj, t_release, extra)
    return Row(fault, bool(hits), ttd, bool(safe), declared, exc_mm, finite and within, reported,
               stop, extra)


def _rides_through_saturation(wd: Any, ctrl: Any, p: np.ndarray, ki_int: np.ndarray, k_inj: int,
                              t_release: float, extra: dict[str, Any]) -> bool:
    """Saturation released: no windup overshoot beyond what the bounded integral explains, back
    near the pre-push position, no fault latched."""
    k_rel = int(round(t_release / DT))
    ref = p[k_inj - 1]
    after = p[k_rel:]
    overshoot = float(np.max(after[:, 2] - ref[2]) * 1e3)  # above the pre-push position
    final = float(np.linalg.norm(p[-1] - ref) * 1e3)
    limit = np.asarray(ctrl.compensator.integral_limit, dtype=float)
    bounded = bool(np.all(np.abs(ki_int) <= limit * (1 + 1e-6)))
    # No windup: the overshoot is at most what the bounded integral term explains.
    axes = ctrl.task.position_axes
    row = axes.index(2) if 2 in axes else len(axes) - 1  # the vertical axis where the task has it
    k_total = float(ctrl.impedance.stiffness[row] + ctrl.compensator.kp_pid[row])  # [N/m]
    allowed = 1e3 * float(limit.max()) / k_total + SETTLE_MM
    # Back within the friction band (static friction 3.4 % of rated, SPEC §4) + 10 mm.
    extra.update(overshoot_after_release_mm=overshoot, overshoot_allowed_mm=allowed,
                 final_error_mm=final, integral_term_bounded=bounded,
                 max_integral_term_n=float(np.max(np.abs(ki_int))))
    return (not wd.faulted) and overshoot < allowed and final < 2.5 * SETTLE_MM and bounded


def _detection(wd: Any, reason: Any, k_inj: int) -> tuple[list[tuple[int, Any, str]], float | None, str]:
    """What the watchdog detected of ``reason`` from the injection cycle ``k_inj`` on.

    Returns:
        The hits ``(cycle, reason, detail)`` among its faults and events, sorted by cycle; the
        time from the injection to the first [ms] (None: not detected); what it reported
        (``"reason: detail"`` of the first, or ``"nothing"``).
    """
    recs = [(f.reason, f.cycle, f.detail) for f in wd.faults] + [
        (e.reason, e.cycle, e.detail) for e in wd.events]
    hits: list[tuple[int, Any, str]] = sorted(
        (c, r, d) for r, c, d in recs if r is reason and c >= k_inj)
    ttd = (hits[0][0] - k_inj) * DT * 1e3 if hits else None
    reported = f"{hits[0][1].value}: {hits[0][2]}" if hits else "nothing"
    return hits, ttd, reported


def _process_scenario(fault: str, arm_spec: Arm, after_s: float = AFTER_S) -> Row:
    """Stall or kill, with the arm in its own process on its own clock."""
    from rt.clock import MonotonicClock
    from rt.loop import ControlLoop
    from rt.monitors import MonitorReason
    from rt.realtime import RealtimeConfig
    from rt.shm_driver import ArmServerConfig, ShmDriver
    from rt.watchdog import FaultReason

    robot = arm_spec.robot()
    ctrl = arm_spec.controller(robot)
    clock = MonotonicClock()
    wd = arm_spec.watchdog(robot, ctrl, stale_cycles=25, clock=clock)
    stall_periods = {"controller_stall": 8, "controller_stall_long": 200}.get(fault, 0)
    cfg = ArmServerConfig(period_s=DT, max_missed_commands=20,
                          torque_limit=tuple(float(x) for x in robot.torque_limit),
                          realtime=RealtimeConfig(freeze_gc=True))
    factory = functools.partial(_served_arm, arm_spec, 0)
    duration_s = T_INJECT + after_s
    n = int(round(duration_s / DT))
    k_inj = int(round(T_INJECT / DT))
    p = np.full((n, 3), np.nan)
    taus = np.zeros((n, robot.nv))
    qs = np.full((n, robot.nq), np.nan)
    with ShmDriver(factory, robot.nq, robot.nv, cfg) as shm:
        drv = RecordingDriver(shm, p, qs)
        loop = ControlLoop(drv, DT, watchdog=wd, clock=clock,
                           realtime=RealtimeConfig(freeze_gc=True), record_capacity=n)
        st = loop.read_once()
        ctrl.reset(st.q, st.v)
        drv.k = 0
        k = [0]

        def cb(s: Any, period: float) -> Any:
            i = k[0]
            k[0] = i + 1
            if i == k_inj:
                if stall_periods:
                    time.sleep(stall_periods * DT)
                elif fault == "simulator_killed":
                    shm.process.kill()
            tau = ctrl.update(s.q, s.v, s.wrench, period)
            if i < n:
                taus[i] = tau
            return tau

        loop.run(cb, duration_s=duration_s, start_ns=lambda now: shm.aligned_start_ns(
            now + loop.period_ns, DT, 0.5))
    # Every torque the loop wrote went through the watchdog; check the written ones too.
    finite = bool(np.all(np.isfinite(taus)))
    reason: MonitorReason | FaultReason
    if fault == "controller_stall":
        reason, declared = MonitorReason.STALL, "rides_through"
    elif fault == "controller_stall_long":
        reason, declared = FaultReason.DRIVER_FAULT, "arm_stop"
    else:
        reason, declared = FaultReason.DRIVER_FAULT, "arm_gone"
    hits, ttd, reported = _detection(wd, reason, k_inj)
    ok = np.all(np.isfinite(p), axis=1)
    pv = p[k_inj:][ok[k_inj:]]
    exc_mm = float(np.max(np.linalg.norm(pv - pv[0], axis=1)) * 1e3) if len(pv) else 0.0
    stop: dict[str, Any] = {}
    if fault == "controller_stall":
        safe = not wd.faulted
    elif fault == "controller_stall_long":
        k_det = min(f.cycle for f in wd.faults) if wd.faults else n - 1
        stop = stop_figures(wd, p[ok], qs[ok], None, min(k_det, int(np.sum(ok[:k_det]))))
        safe = wd.faulted and any("COMMAND_TIMEOUT" in d for _, _, d in hits) and stop_passes(stop)
    else:
        safe = wd.faulted and any("PEER_DEAD" in d for _, _, d in hits)
        stop = {"stop_category": None if wd.category is None else int(wd.category),
                "stop_events": [f"{t:.3f} s: {what}" for t, what in wd.stop_events]}
    return Row(fault, bool(hits), ttd, bool(safe), declared, exc_mm, finite, reported, stop,
               {"faults": [f.as_dict() for f in wd.faults],
                "events": [e.as_dict() for e in wd.events][:10]})


LOCKSTEP = ("force_spike", "force_stuck", "sensor_dropout", "encoder_glitch",
            "actuator_saturation", "payload_drop")
PROCESS = ("controller_stall", "controller_stall_long", "simulator_killed")
FAULTS = LOCKSTEP + PROCESS


def run_fault(fault: str, arm: Arm | None = None, after_s: float = AFTER_S) -> Row:
    """Run one scenario by name (one of :data:`FAULTS`) on ``arm`` (default: artra2, stop
    category 1), ``after_s`` seconds past the injection."""
    arm = arm if arm is not None else Arm()
    if fault in LOCKSTEP:
        return _lockstep(fault, arm, after_s)
    if fault in PROCESS:
        return _process_scenario(fault, arm, after_s)
    raise ValueError(f"unknown fault {fault!r}; choose one of: {', '.join(FAULTS)}")


def format_table(rows: list[Row]) -> str:
    """The campaign as a fixed-width table."""
    head = (f"{'fault':<22} {'detected':>8} {'t_detect':>9} {'safe':>5} {'declared':<16} "
            f"{'cat':>3} {'excursion':>10} {'drift 5 s':>10} {'joint drift':>12} {'holding':>8} "
            f"{'finite':>6}")
    lines = [head, "-" * len(head)]

    def num(value: float | None, unit: str, digits: int = 1) -> str:
        return "-" if value is None else f"{value:.{digits}f} {unit}"

    for r in rows:
        st = _stop_fields(r.stop)
        ttd = "-" if r.time_to_detect_ms is None else f"{r.time_to_detect_ms:.0f} ms"
        cat = "-" if st["stop_category"] is None else str(st["stop_category"])
        holding = "-" if st["holding"] is None else ("yes" if st["holding"] else "NO")
        lines.append(
            f"{r.fault:<22} {'yes' if r.detected else 'NO':>8} {ttd:>9} "
            f"{'yes' if r.safe_state_reached else 'NO':>5} {r.declared:<16} {cat:>3} "
            f"{num(st['excursion_after_detection_mm'], 'mm'):>10} "
            f"{num(st['drift_last_5s_mm'], 'mm', 3):>10} "
            f"{num(st['max_joint_drift_rad'], 'rad', 4):>12} {holding:>8} "
            f"{'yes' if r.torques_finite else 'NO':>6}")
    lines.append("")
    lines += [f"  {r.fault}: {r.reported}" for r in rows]
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """Run the campaign; print the table; write JSON if asked. Exit 1 if any row fails."""
    names = args.only or list(FAULTS)
    arm = Arm(args.robot, args.stop_category, args.plant)
    rows = []
    for name in names:
        t0 = time.monotonic()
        rows.append(run_fault(name, arm, args.after))
        if not args.quiet:
            sys.stderr.write(f"  {name}: {time.monotonic() - t0:.1f} s\n")
    print(format_table(rows))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"rows": [r.as_dict() for r in rows],
                       "settings": {"robot": args.robot, "plant": args.plant, "mode": "pid",
                                    "period_s": DT,
                                    "t_inject_s": T_INJECT, "after_s": args.after,
                                    "payload_kg": PAYLOAD_KG,
                                    "stop_category": args.stop_category,
                                    "bounds": {"excursion_after_detection_mm": MAX_EXCURSION_MM,
                                               "drift_last_5s_mm": MAX_DRIFT_MM,
                                               "max_joint_drift_rad": MAX_JOINT_DRIFT_RAD}}},
                      fh, indent=2)
    ok = all(r.detected and r.safe_state_reached and r.torques_finite for r in rows)
    return 0 if ok else 1


def add_parser(subparsers: Any) -> None:
    """Register ``impedance faults``."""
    from bench.args import bounded_float, output_file
    from controller.robots import robot_names

    p = subparsers.add_parser("faults", help="closed-loop fault-injection campaign",
                              description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("--robot", default="artra2", choices=robot_names(), metavar="NAME",
                   help="the arm (artra2: the paper's experiment; others: the battery's design)")
    p.add_argument("--stop-category", type=int, default=1, choices=(0, 1, 2),
                   help="declared stop (IEC 60204-1): 0 brakes at once, 1 controlled stop then "
                        "brakes, 2 controlled stop and hold")
    p.add_argument("--after", type=bounded_float(5.0, 120.0, unit="s"), default=AFTER_S,
                   help="how long each run goes on after the injection [s]")
    p.add_argument("--json", metavar="PATH", type=output_file((".json",)),
                   help="write the rows as JSON")
    p.add_argument("--only", nargs="+", choices=FAULTS, metavar="FAULT",
                   help=f"run only these scenarios ({', '.join(FAULTS)})")
    p.add_argument("--plant", choices=("pinocchio", "mujoco"), default="pinocchio",
                   help="the simulated arm: the project's (rt/sim.py) or MuJoCo's (rt/mujoco_sim.py)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=main)
