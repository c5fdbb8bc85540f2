"""Closed-loop fault injection (issue 7, part 2): a quick subset of ``impedance faults``.

The lock-step scenarios are deterministic and run in CI; the process-based ones (a stalled
controller, a killed simulator) need real time and run here in their short form only.
"""

from __future__ import annotations

import numpy as np
import pytest

from bench import faults
from rt.driver import RobotState
from rt.monitors import MonitorConfig, MonitoredWatchdog, MonitorReason
from rt.watchdog import WatchdogConfig


def _wd(**kw):
    return MonitoredWatchdog(2, 2, WatchdogConfig(torque_limit=10.0, stale_cycles=3,
                                                  stop_category=0), monitor=MonitorConfig(**kw))


def _state(k, q=(0.0, 0.0), f=(0.0, 0.0, -5.0), noise=True):
    s = RobotState(2, 2)
    s.q[:] = q
    s.wrench[:3] = f
    if noise:
        s.wrench[0] += 1e-3 * (k % 7)
    s.t = k * 1e-3
    s.seq = k
    return s


AFTER_S = 6.0  # [s] after the injection (the command: 10 s; the last-5-s window starts 1 s in)


def _assert_stop_held(row):
    d = row.as_dict()
    assert d["holding"] is True, d
    assert d["excursion_after_detection_mm"] <= faults.MAX_EXCURSION_MM, d
    assert d["drift_last_5s_mm"] <= faults.MAX_DRIFT_MM, d
    assert d["max_joint_drift_rad"] <= faults.MAX_JOINT_DRIFT_RAD, d


@pytest.mark.parametrize("fault", ["force_spike", "force_stuck", "sensor_dropout",
                                   "encoder_glitch", "payload_drop"])
def test_lockstep_fault_is_detected_and_ends_in_its_declared_safe_behaviour(fault):
    row = faults.run_fault(fault, after_s=AFTER_S)
    assert row.detected, row.reported
    assert row.safe_state_reached, row.as_dict()
    assert row.torques_finite
    assert row.time_to_detect_ms is not None and row.time_to_detect_ms <= 60.0
    if row.declared != "rides_through":
        _assert_stop_held(row)
        # Category 0 for a state that cannot be used (the stale dropout), 1 otherwise.
        assert row.stop["stop_category"] == (0 if fault == "sensor_dropout" else 1)


@pytest.mark.parametrize("robot", ["ur5", "panda"])
def test_stop_holds_any_arm_after_a_fault(robot):
    row = faults.run_fault("encoder_glitch", faults.Arm(robot), after_s=AFTER_S)
    assert row.detected and row.safe_state_reached, row.as_dict()
    _assert_stop_held(row)
    assert any("brakes engaged" in e for e in row.stop["stop_events"]), row.stop


@pytest.mark.parametrize("category", [0, 2])
def test_declared_stop_category_is_the_one_used(category):
    row = faults.run_fault("force_stuck", faults.Arm("artra2", category), after_s=AFTER_S)
    assert row.safe_state_reached and row.stop["stop_category"] == category, row.as_dict()
    _assert_stop_held(row)


def test_gravity_and_damping_would_not_have_held_the_arm():
    """The evidence that the stop test has power: the old safe mode (model gravity plus joint
    damping, no hold) lets the arm sink past every bound in the same scenario."""
    import numpy as np

    from controller.stop import JointStop

    class GravityDamping(JointStop):
        def torque(self, q, v, dt, out):
            out[:] = np.asarray(__import__("pinocchio").computeGeneralizedGravity(
                self.model, self.data, q)) - 20.0 * v
            return self._finish(out)

    class SaggingArm(faults.Arm):
        def watchdog(self, robot, ctrl, stale_cycles, clock):
            wd = super().watchdog(robot, ctrl, stale_cycles, clock)
            wd.stop = GravityDamping(robot)
            return wd

    row = faults.run_fault("force_stuck", SaggingArm("artra2", 2), after_s=AFTER_S)
    assert row.detected and not row.safe_state_reached
    assert row.stop["excursion_after_detection_mm"] > 3 * faults.MAX_EXCURSION_MM, row.stop


def test_saturating_actuator_does_not_wind_up_the_integral():
    row = faults.run_fault("actuator_saturation")
    assert row.detected and row.safe_state_reached and row.torques_finite, row.as_dict()
    assert row.extra["integral_term_bounded"]
    assert row.extra["overshoot_after_release_mm"] < row.extra["overshoot_allowed_mm"]


@pytest.mark.parametrize("fault", ["controller_stall", "controller_stall_long",
                                   "simulator_killed"])
def test_process_fault_is_detected_and_safe(fault):
    row = faults.run_fault(fault, after_s=AFTER_S)
    for _ in range(2):
        if not _host_stalled_the_arm(row):
            break
        # A loaded host stalled the arm server or the loop before the injected fault (latched
        # as stale data, or a stall reported before it): correct behaviour, but not this
        # scenario. Run it again.
        row = faults.run_fault(fault, after_s=AFTER_S)
    assert row.detected and row.safe_state_reached and row.torques_finite, row.as_dict()
    if fault == "controller_stall_long":
        _assert_stop_held(row)


def _host_stalled_the_arm(row) -> bool:
    """Stale data latched, or anything reported before the injection (a loaded host preempted
    the loop or the arm server: the run measured the host, not the scenario)."""
    faults_seen = row.extra.get("faults", [])
    early = [e for e in faults_seen + row.extra.get("events", [])
             if e.get("t") is not None and e["t"] < faults.T_INJECT]
    return bool(early) or any(f["reason"] == "stale_state" for f in faults_seen)


def test_spike_is_held_back_and_the_controller_never_sees_it():
    wd = _wd()
    for k in range(10):
        wd.check_state(_state(k), k)
    s = _state(10, f=(0.0, 0.0, 395.0))
    wd.check_state(s, 10)
    assert s.wrench[2] == pytest.approx(-5.0, abs=1e-2)  # held
    wd.check_state(_state(11), 11)
    assert [e.reason for e in wd.events] == [MonitorReason.FORCE_SPIKE]
    assert not wd.faulted


def test_a_persistent_step_is_accepted_after_confirm_cycles():
    wd = _wd(confirm_cycles=5)
    for k in range(10):
        wd.check_state(_state(k), k)
    seen = []
    for k in range(10, 20):
        s = _state(k, f=(0.0, 0.0, -30.0))
        wd.check_state(s, k)
        seen.append(s.wrench[2])
    assert seen[0] == pytest.approx(-5.0, abs=1e-2) and seen[-1] == pytest.approx(-30.0, abs=1e-2)
    assert [e.reason for e in wd.events] == [MonitorReason.FORCE_STEP] and not wd.faulted


def test_live_sensor_is_not_called_stuck_and_a_frozen_one_is():
    wd = _wd(stuck_cycles=20)
    for k in range(200):
        assert wd.check_state(_state(k), k)
    for k in range(200, 230):
        wd.check_state(_state(k, noise=False), k)
    assert wd.faulted and wd.first_fault.reason is MonitorReason.FORCE_STUCK


def test_glitched_encoder_value_never_becomes_the_stops_q():
    wd = _wd()
    for k in range(5):
        wd.check_state(_state(k, q=(0.1, 0.2)), k)
    wd.check_state(_state(5, q=(0.1, 0.7)), 5)
    assert wd.faulted and wd.first_fault.reason is MonitorReason.ENCODER_GLITCH
    np.testing.assert_allclose(wd._q_good, [0.1, 0.2])


def test_out_of_range_force_latches():
    wd = _wd(force_range_n=100.0)
    wd.check_state(_state(0), 0)
    wd.check_state(_state(1, f=(0.0, 0.0, 150.0)), 1)
    assert wd.faulted and wd.first_fault.reason is MonitorReason.FORCE_RANGE


def test_monitor_config_names_the_bad_value():
    with pytest.raises(Exception, match="stuck_cycles"):
        MonitorConfig(stuck_cycles=0)
    with pytest.raises(Exception, match="force_range_n"):
        MonitorConfig(force_range_n=float("nan"))


def test_faults_command_is_registered():
    from bench.cli import build_parser

    args = build_parser().parse_args(["faults", "--json", "x.json", "--only", "force_spike"])
    assert args.func is faults.main and args.only == ["force_spike"]


@pytest.mark.parametrize("force_n", [1e4, 1e5, 9e5])
def test_a_single_huge_wrench_sample_latches_with_the_default_monitors(force_n):
    # Below the controller's own 1e6 N plausibility bound, one such sample used to push X_m
    # metres away with no fault; the default sensor range (500 N) now latches before the
    # controller runs, and the sample never becomes the controller's input.
    wd = MonitoredWatchdog(2, 2, WatchdogConfig(torque_limit=10.0, stop_category=0))
    assert wd.check_state(_state(0), 0)
    assert not wd.check_state(_state(1, f=(0.0, 0.0, force_n)), 1)
    assert wd.first_fault.reason is MonitorReason.FORCE_RANGE
    assert "beyond the sensor range 500 N" in wd.first_fault.detail


def test_stop_holds_on_the_mujoco_plant():
    """``faults --plant mujoco``: the same lock-step scenario on MuJoCo's physics (its dry
    friction creeps where the project's sticks; the stop's hold and brakes must not)."""
    row = faults.run_fault("encoder_glitch", faults.Arm("artra2", plant_engine="mujoco"),
                           after_s=AFTER_S)
    assert row.detected and row.safe_state_reached and row.torques_finite, row.as_dict()
    _assert_stop_held(row)
    assert row.stop["stop_category"] == 1
    assert any("brakes engaged" in e for e in row.stop["stop_events"]), row.stop


def test_faults_parser_takes_the_plant():
    import argparse

    parser = argparse.ArgumentParser()
    faults.add_parser(parser.add_subparsers())
    assert parser.parse_args(["faults"]).plant == "pinocchio"
    assert parser.parse_args(["faults", "--plant", "mujoco"]).plant == "mujoco"


def test_a_read_before_the_run_is_not_a_stall_but_a_stall_inside_it_is():
    from rt.clock import FakeClock
    from rt.loop import ControlLoop
    from rt.realtime import RealtimeConfig
    from rt.testing import FakeDriver

    clock = FakeClock()
    wd = MonitoredWatchdog(2, 2, WatchdogConfig(torque_limit=10.0, stop_category=0),
                           monitor=MonitorConfig(), clock=clock)
    loop = ControlLoop(FakeDriver(), 1e-3, watchdog=wd, clock=clock,
                       realtime=RealtimeConfig(freeze_gc=False))
    loop.read_once()  # as a user does to reset the controller on the first sample
    clock.advance(50_000_000)  # 50 ms of set-up before the run
    n = [0]

    def cb(state, period):
        n[0] += 1
        if n[0] == 10:
            clock.advance(8_000_000)  # an 8-period stall inside the run
        return np.zeros(2)

    loop.run(cb, max_cycles=20)
    stalls = [e for e in wd.events if e.reason is MonitorReason.STALL]
    assert len(stalls) == 1 and stalls[0].cycle == 10, [e.as_dict() for e in wd.events]
