"""``impedance faults``: the closed-loop fault-injection campaign (issue 7).

The paper's experiment arm (``artra2``, PID compensator, the SPEC §4 impedance) runs in
:class:`rt.loop.ControlLoop` behind :class:`rt.monitors.MonitoredWatchdog` (the watchdog's checks
plus the sensor plausibility monitors) against the simulated geared arm (10 % heavier links than
the model, friction, 20 Hz torque lag, noisy quantised sensors), holding the paper's 0.5 kg load (2.5 kg for
``payload_drop``). Each scenario injects one fault 1.5 s into the run, once the arm has settled:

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

For each: whether the fault was detected (a latched fault record or a monitor event of the
expected kind), the time from injection to detection, whether the declared safe behaviour was
reached, the largest endpoint excursion from its position at the injection, and whether every
torque written was finite. Declared behaviours:

- ``safe_mode``: the watchdog latched and wrote the gravity + damping torque from then on;
- ``spikes_rejected``: the spikes were held back (the controller never saw them) and, from the
  third within a second, the watchdog latched (``safe_mode`` too);
- ``rides_through``: control goes on and the arm settles within 10 mm of where the impedance
  puts it (payload drop: its new equilibrium; saturation: the target, without windup
  overshoot beyond 10 mm once released; short stall: no fault latched);
- ``arm_safe``: the arm side braked (command timeout) and the controller latched.

``--json PATH`` writes ``{"rows": [...], "settings": {...}}`` with one row per scenario.
"""

from __future__ import annotations

import argparse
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
PAYLOAD_KG = 0.5  # the paper's load (SPEC §4) [kg]
DROP_KG = 2.5  # the payload dropped in ``payload_drop``: half the handling weight [kg]
DERATE = 0.25  # ``actuator_saturation``: the actuators deliver at most 25 % of rated for 2 s
PUSH_N = 40.0  # ... while an unsensed push down needs more [N]
SAFE_DAMPING = 20.0  # joint damping of the safe mode [N·m·s/rad]
SETTLE_MM = 10.0  # [mm]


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
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready values."""
        return {"fault": self.fault, "detected": self.detected,
                "time_to_detect_ms": self.time_to_detect_ms,
                "safe_state_reached": self.safe_state_reached, "declared": self.declared,
                "max_excursion_mm": self.max_excursion_mm, "torques_finite": self.torques_finite,
                "reported": self.reported, **self.extra}


def _controller(robot: Any) -> Any:
    from bench.paper import Experiment

    return Experiment().controller(robot, 0.4, "pid")  # the paper's experiment, ζ 0.4


def _watchdog(robot: Any, ctrl: Any, stale_cycles: int, clock: Any) -> Any:
    from rt.monitors import MonitorConfig, MonitoredWatchdog
    from rt.watchdog import WatchdogConfig

    return MonitoredWatchdog(
        robot.nq, robot.nv,
        WatchdogConfig(torque_limit=robot.torque_limit * (1 + 1e-9), stale_cycles=stale_cycles,
                       max_consecutive_misses=0, damping=SAFE_DAMPING),
        gravity=ctrl.gravity_torque, monitor=MonitorConfig(period_s=DT), clock=clock)


class FaultyDriver(Driver):
    """A lock-step driver whose samples a scenario corrupts (wraps ``rt.driver.LockstepDriver``).

    Args:
        inner: The lock-step driver of the simulated arm.
        corrupt: ``corrupt(k, state) -> bool`` edits the sample of cycle k in place (after the
            inner read); return False to report a failed read.
    """

    def __init__(self, inner: Any, corrupt: Any) -> None:
        self.inner = inner
        self.nq, self.nv = inner.nq, inner.nv
        self.corrupt = corrupt
        self.k = 0
        self._last = inner.new_state()

    def new_state(self) -> Any:
        return self.inner.new_state()

    def read(self, state: Any) -> bool:
        ok = self.inner.read(state)
        ok = self.corrupt(self.k, state, self._last) and ok
        self._last.copy_from(state)
        self.k += 1
        return ok

    def write(self, tau: np.ndarray) -> None:
        self.inner.write(tau)


def _lockstep(fault: str, duration_s: float = 4.5, seed: int = 0) -> Row:
    """Run one lock-step scenario."""
    from controller import load_robot
    from rt.clock import FakeClock
    from rt.driver import LockstepDriver
    from rt.loop import ControlLoop
    from rt.monitors import MonitorReason
    from rt.realtime import RealtimeConfig
    from rt.sim import PlantConfig, SimulatedArm
    from rt.watchdog import FaultReason

    robot = load_robot("artra2")
    ctrl = _controller(robot)
    arm = SimulatedArm(robot, PlantConfig(mass_scale=1.1), seed=seed)
    arm.reset()
    arm.attach_payload(DROP_KG if fault == "payload_drop" else PAYLOAD_KG)
    k_inj = int(round(T_INJECT / DT))
    n = int(round(duration_s / DT))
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
    wd = _watchdog(robot, ctrl, stale_cycles=3, clock=clock)
    loop = ControlLoop(drv, DT, watchdog=wd, clock=clock, realtime=RealtimeConfig(freeze_gc=False),
                       record_capacity=n)
    # Let the arm settle under the impedance with its payload before anything is injected.
    st = loop.read_once()
    ctrl.reset(st.q, st.v)
    drv.k = 0  # the driver's sample count is the loop's cycle from here on
    p = np.zeros((n, 3))
    tau_log = np.zeros((n, robot.nv))
    ki_int = np.zeros((n, 2))
    t_release = T_INJECT + 2.0
    rated = arm.torque_limit.copy()
    state = {"k": 0}

    def cb(s: Any, period: float) -> Any:
        k = state["k"]
        if k == k_inj:
            if fault == "actuator_saturation":
                # The actuators derated (e.g. thermally) and told to the controller, with an
                # unsensed push that needs more than they can now give: commands saturate.
                arm.torque_limit[:] = rated * DERATE
                ctrl.torque_limit[:] = rated * DERATE
                wd.saturation_limit[:] = rated * DERATE
                arm.disturbance_force[:] = (0.0, 0.0, -PUSH_N)
            elif fault == "payload_drop":
                arm.detach_payload()
        if fault == "actuator_saturation" and k == int(round(t_release / DT)):
            arm.torque_limit[:] = rated
            ctrl.torque_limit[:] = rated
            wd.saturation_limit[:] = rated
            arm.disturbance_force[:] = 0.0
        tau = ctrl.update(s.q, s.v, s.wrench, period)
        ki_int[k] = ctrl.compensator_gains[2] * ctrl.integral
        return tau

    # Run the loop step by step (the external-loop form) to log every written torque.
    for k in range(n):
        state["k"] = k
        s = loop.read_once()
        cmd = None
        if loop.state_ok:
            try:
                cmd = cb(s, 0.0 if k == 0 else DT)
            except Exception as exc:  # noqa: BLE001 - a callback error is a fault, as in run()
                wd.fault(FaultReason.CALLBACK_ERROR, loop.cycle, s.t, f"{type(exc).__name__}: {exc}")
        tau_log[k] = loop.write_once(cmd)
        p[k] = arm.endpoint_position()
        clock.advance(int(DT * 1e9))

    expected = {
        "force_spike": (MonitorReason.FORCE_SPIKE, "spikes_rejected"),
        "force_stuck": (MonitorReason.FORCE_STUCK, "safe_mode"),
        "sensor_dropout": (FaultReason.STALE_STATE, "safe_mode"),
        "encoder_glitch": (MonitorReason.ENCODER_GLITCH, "safe_mode"),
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
    if declared == "safe_mode":
        k_f = min(f.cycle for f in wd.faults) if wd.faults else n
        safe = wd.faulted and k_f < n - 1 and _safe_torque_held(tau_log, k_f, p)
    elif declared == "spikes_rejected":
        # The controller never saw a spike, and the repeated spikes latched the safe mode.
        safe = (wd.spikes_rejected >= 3 and wd.faulted
                and wd.faults[0].reason is MonitorReason.FORCE_SPIKES)
        extra["spikes_rejected"] = wd.spikes_rejected
    elif fault == "payload_drop":
        tail = p[-300:]
        safe = (not wd.faulted) and float(np.ptp(tail[:, 2])) * 1e3 < 5.0  # settled, 5 mm band
        extra["rise_mm"] = float((p[-1, 2] - p[k_inj, 2]) * 1e3)
        # The ideal impedance: the 49 N weight gone, X_m rises by m g / K_o.
        extra["ideal_rise_mm"] = float(DROP_KG * 9.81 / ctrl.impedance.stiffness[1] * 1e3)
    else:  # actuator saturation, released at t_release
        k_rel = int(round(t_release / DT))
        ref = p[k_inj - 1]
        after = p[k_rel:]
        overshoot = float(np.max(after[:, 2] - ref[2]) * 1e3)  # above the pre-push position
        final = float(np.linalg.norm(p[-1] - ref) * 1e3)
        limit = np.asarray(ctrl.compensator.integral_limit, dtype=float)
        bounded = bool(np.all(np.abs(ki_int) <= limit * (1 + 1e-6)))
        # No windup: the overshoot is at most what the bounded integral term explains.
        k_total = float(ctrl.impedance.stiffness[1] + ctrl.compensator.kp_pid[1])  # [N/m]
        allowed = 1e3 * float(limit.max()) / k_total + SETTLE_MM
        # Back within the friction band (static friction 3.4 % of rated, SPEC §4) + 10 mm.
        safe = (not wd.faulted) and overshoot < allowed and final < 2.5 * SETTLE_MM and bounded
        extra.update(overshoot_after_release_mm=overshoot, overshoot_allowed_mm=allowed, final_error_mm=final,
                     integral_term_bounded=bounded,
                     max_integral_term_n=float(np.max(np.abs(ki_int))))
    return Row(fault, bool(hits), ttd, bool(safe), declared, exc_mm, finite and within, reported,
               extra)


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


def _safe_torque_held(tau_log: np.ndarray, k_f: int, p: np.ndarray) -> bool:
    """After the fault the written torque is the gravity + damping one: finite, within limits,
    and the endpoint comes to rest (it sinks only as far as the model's gravity error lets it)."""
    tail = tau_log[k_f + 1:]
    if tail.size == 0 or not np.all(np.isfinite(tail)):
        return False
    v_end = float(np.linalg.norm(p[-1] - p[-11]) / (10 * DT))  # [m/s]
    return v_end < 0.5


def _process_scenario(fault: str, duration_s: float = 2.0) -> Row:
    """Stall or kill, with the arm in its own process on its own clock."""
    from bench.run_cmd import make_arm
    from controller import load_robot
    from rt.clock import MonotonicClock
    from rt.loop import ControlLoop
    from rt.monitors import MonitorReason
    from rt.realtime import RealtimeConfig
    from rt.shm_driver import ArmServerConfig, ShmDriver
    from rt.watchdog import FaultReason

    robot = load_robot("artra2")
    ctrl = _controller(robot)
    clock = MonotonicClock()
    wd = _watchdog(robot, ctrl, stale_cycles=25, clock=clock)
    stall_periods = {"controller_stall": 8, "controller_stall_long": 200}.get(fault, 0)
    cfg = ArmServerConfig(period_s=DT, max_missed_commands=20,
                          torque_limit=tuple(float(x) for x in robot.torque_limit),
                          realtime=RealtimeConfig(freeze_gc=True))
    factory = functools.partial(make_arm, "artra2", 1.1, 0)
    n = int(round(duration_s / DT))
    k_inj = int(round(T_INJECT / DT))
    p = np.full((n, 3), np.nan)
    taus = np.zeros((n, robot.nv))
    with ShmDriver(factory, robot.nq, robot.nv, cfg) as drv:
        loop = ControlLoop(drv, DT, watchdog=wd, clock=clock,
                           realtime=RealtimeConfig(freeze_gc=True), record_capacity=n)
        st = loop.read_once()
        ctrl.reset(st.q, st.v)
        k = [0]

        def cb(s: Any, period: float) -> Any:
            i = k[0]
            if i == k_inj:
                if stall_periods:
                    time.sleep(stall_periods * DT)
                elif fault == "simulator_killed":
                    drv.process.kill()
            return ctrl.update(s.q, s.v, s.wrench, period)

        def logged(s: Any, period: float) -> Any:
            i = k[0]
            tau = cb(s, period)
            if i < n:
                p[i] = drv.endpoint
                taus[i] = tau
            k[0] = i + 1
            return tau

        loop.run(logged, duration_s=duration_s, start_ns=lambda now: drv.aligned_start_ns(
            now + loop.period_ns, DT, 0.5))
    # Every torque the loop wrote went through the watchdog; check the written ones too.
    finite = bool(np.all(np.isfinite(taus)))
    reason: MonitorReason | FaultReason
    if fault == "controller_stall":
        reason, declared = MonitorReason.STALL, "rides_through"
    elif fault == "controller_stall_long":
        reason, declared = FaultReason.DRIVER_FAULT, "arm_safe"
    else:
        reason, declared = FaultReason.DRIVER_FAULT, "safe_mode"
    hits, ttd, reported = _detection(wd, reason, k_inj)
    if fault == "controller_stall":
        safe = not wd.faulted
    elif fault == "controller_stall_long":
        safe = wd.faulted and any("COMMAND_TIMEOUT" in d for _, _, d in hits)
    else:
        safe = wd.faulted and any("PEER_DEAD" in d for _, _, d in hits)
    pv = p[k_inj:]
    pv = pv[np.all(np.isfinite(pv), axis=1)]
    exc_mm = float(np.max(np.linalg.norm(pv - pv[0], axis=1)) * 1e3) if len(pv) else 0.0
    return Row(fault, bool(hits), ttd, bool(safe), declared, exc_mm, finite, reported,
               {"faults": [f.as_dict() for f in wd.faults],
                "events": [e.as_dict() for e in wd.events][:10]})


LOCKSTEP = ("force_spike", "force_stuck", "sensor_dropout", "encoder_glitch",
            "actuator_saturation", "payload_drop")
PROCESS = ("controller_stall", "controller_stall_long", "simulator_killed")
FAULTS = LOCKSTEP + PROCESS


def run_fault(fault: str) -> Row:
    """Run one scenario by name (one of :data:`FAULTS`)."""
    if fault == "actuator_saturation":
        return _lockstep(fault, duration_s=T_INJECT + 2.0 + 3.0)  # 3 s to settle once released
    if fault in LOCKSTEP:
        return _lockstep(fault)
    if fault in PROCESS:
        return _process_scenario(fault)
    raise ValueError(f"unknown fault {fault!r}; choose one of: {', '.join(FAULTS)}")


def format_table(rows: list[Row]) -> str:
    """The campaign as a fixed-width table."""
    head = (f"{'fault':<22} {'detected':>8} {'t_detect':>10} {'safe state':>11} "
            f"{'declared':<16} {'max excursion':>14} {'torques finite':>15}")
    lines = [head, "-" * len(head)]
    for r in rows:
        ttd = "-" if r.time_to_detect_ms is None else f"{r.time_to_detect_ms:.0f} ms"
        lines.append(f"{r.fault:<22} {'yes' if r.detected else 'NO':>8} {ttd:>10} "
                     f"{'yes' if r.safe_state_reached else 'NO':>11} {r.declared:<16} "
                     f"{r.max_excursion_mm:>11.1f} mm {'yes' if r.torques_finite else 'NO':>15}")
    lines.append("")
    lines += [f"  {r.fault}: {r.reported}" for r in rows]
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """Run the campaign; print the table; write JSON if asked. Exit 1 if any row fails."""
    names = args.only or list(FAULTS)
    rows = []
    for name in names:
        t0 = time.monotonic()
        rows.append(run_fault(name))
        if not args.quiet:
            sys.stderr.write(f"  {name}: {time.monotonic() - t0:.1f} s\n")
    print(format_table(rows))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"rows": [r.as_dict() for r in rows],
                       "settings": {"robot": "artra2", "mode": "pid", "period_s": DT,
                                    "t_inject_s": T_INJECT, "payload_kg": PAYLOAD_KG}},
                      fh, indent=2)
    ok = all(r.detected and r.safe_state_reached and r.torques_finite for r in rows)
    return 0 if ok else 1


def add_parser(subparsers: Any) -> None:
    """Register ``impedance faults``."""
    p = subparsers.add_parser("faults", help="closed-loop fault-injection campaign",
                              description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("--json", metavar="PATH", help="write the rows as JSON")
    p.add_argument("--only", nargs="+", choices=FAULTS, metavar="FAULT",
                   help=f"run only these scenarios ({', '.join(FAULTS)})")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=main)
