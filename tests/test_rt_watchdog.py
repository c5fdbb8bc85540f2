"""Fault injection: every fault gives the declared stop, a record, and never a NaN."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rt.clock import FakeClock
from rt.driver import DriverStatus, RobotState
from rt.errors import RtConfigError
from rt.loop import ControlLoop
from rt.monitors import MonitoredWatchdog, MonitorReason
from rt.realtime import RealtimeConfig
from rt.testing import FakeDriver
from rt.watchdog import FaultReason, StopPhase, Watchdog, WatchdogConfig

G = np.array([3.0, -1.5])  # [N·m] a fake gravity torque
LIMIT = np.array([20.0, 10.0])  # [N·m]
DAMPING = 0.5  # [N·m·s/rad]


class FakeStop:
    """A stop law with a visible torque: G − D v at a trusted sample, G without one."""

    def __init__(self, gravity=G):
        self.gravity = np.asarray(gravity, dtype=float)
        self.starts = []
        self.elapsed = 0.0

    @property
    def stopped(self):
        return self.elapsed >= 0.005  # reference at rest 5 ms after the latch

    def start(self, q, v, tau_static=None):
        self.starts.append((np.array(q), np.array(v)))
        self.elapsed = 0.0

    def torque(self, q, v, dt, out):
        self.elapsed += dt
        out[:] = self.gravity - DAMPING * v
        return out

    def hold_torque(self, dt, out):
        self.elapsed += dt
        out[:] = self.gravity
        return out


def make(category=1, stop=None, **kw):
    cfg = WatchdogConfig(torque_limit=LIMIT, stop_category=category, **kw)
    return Watchdog(2, 2, cfg, stop=FakeStop() if stop is None else stop)


def run_with(driver, wd, cb, cycles=20, **kw):
    loop = ControlLoop(driver, 1e-3, watchdog=wd, clock=FakeClock(),
                       realtime=RealtimeConfig(freeze_gc=False), record_capacity=1000, **kw)
    return loop.run(cb, max_cycles=cycles)


def const_cb(value):
    tau = np.full(2, value)
    return lambda state, period: tau


@pytest.mark.parametrize("field", ["q", "v", "wrench"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_input_without_brakes_holds_at_the_last_trusted_sample_and_records(field, bad):
    driver = FakeDriver()
    driver.v[:] = [1.0, -2.0]
    wd = make()
    calls = []

    def cb(state, period):
        calls.append(state.seq)
        if state.seq == 4:
            getattr(driver, field)[1] = bad  # next sample is poisoned
        return np.ones(2)

    res = run_with(driver, wd, cb)
    assert calls == [1, 2, 3, 4]
    assert res.faults[0].reason is FaultReason.NONFINITE_STATE
    assert f"{field}[1]" in res.faults[0].detail and res.faults[0].cycle == 4
    written = np.array(driver.written)
    assert np.all(np.isfinite(written))
    np.testing.assert_array_equal(written[:4], np.ones((4, 2)))
    # Category 0 (nothing can be computed from the state) on an arm without brakes: the hold
    # about the last trusted sample, with no feedback on the untrusted one.
    np.testing.assert_allclose(written[4:], np.tile(G, (16, 1)))
    assert wd.category == 0 and wd.phase is StopPhase.HOLDING
    np.testing.assert_array_equal(wd.stop.starts[0][1], [1.0, -2.0])  # v of the last good sample


def test_stale_sequence_number_faults_after_the_declared_number_of_cycles():
    driver = FakeDriver()
    driver.v[:] = [1.0, 1.0]
    wd = make(stale_cycles=3)

    def cb(state, period):
        if state.seq == 5:
            driver.freeze_seq = True
        return np.ones(2)

    res = run_with(driver, wd, cb)
    f = res.faults[0]
    assert f.reason is FaultReason.STALE_STATE and "stuck at 5 for 3 cycles" in f.detail
    assert f.cycle == 7  # samples of cycles 5, 6, 7 repeat seq 5
    written = np.array(driver.written)
    np.testing.assert_array_equal(written[:7], np.ones((7, 2)))  # 2 repeats tolerated
    np.testing.assert_allclose(written[7:], np.tile(G, (13, 1)))  # stale: no damping


def test_over_limit_torque_faults_into_the_controlled_stop():
    driver = FakeDriver()
    driver.v[:] = [2.0, -4.0]
    wd = make()

    def cb(state, period):
        return np.array([5.0, 10.5 if state.seq >= 3 else 1.0])

    res = run_with(driver, wd, cb)
    f = res.faults[0]
    assert f.reason is FaultReason.TORQUE_LIMIT
    assert "tau[1] = 10.5 N·m" in f.detail and "±10 N·m" in f.detail
    written = np.array(driver.written)
    assert np.all(np.abs(written) <= LIMIT)
    np.testing.assert_allclose(written[2:], np.tile(G - DAMPING * driver.v, (18, 1)))
    assert wd.category == 1 and len(wd.stop.starts) == 1


def test_nonfinite_torque_never_reaches_the_driver_category_0_without_a_stop_law():
    driver = FakeDriver()
    wd = Watchdog(2, 2, WatchdogConfig(torque_limit=LIMIT, stop_category=0))
    res = run_with(driver, wd, lambda s, p: np.array([np.nan, 1.0]) if s.seq > 2 else np.ones(2))
    assert res.faults[0].reason is FaultReason.NONFINITE_TORQUE
    assert "tau[0]" in res.faults[0].detail
    written = np.array(driver.written)
    assert np.all(np.isfinite(written))
    np.testing.assert_array_equal(written[2:], 0.0)


def test_arm_side_fault_is_a_fault():
    driver = FakeDriver()
    wd = make()

    def cb(state, period):
        if state.seq == 2:
            driver.status = int(DriverStatus.COMMAND_TIMEOUT)
        return np.ones(2)

    res = run_with(driver, wd, cb)
    assert res.faults[0].reason is FaultReason.DRIVER_FAULT
    assert "COMMAND_TIMEOUT" in res.faults[0].detail


def test_broken_stop_model_falls_back_to_zero_never_nan():
    wd = make(stop=FakeStop(gravity=[np.nan, 1.0]))
    s = RobotState(2, 2)
    s.seq = 1
    wd.check_state(s, 0)
    out = wd.filter_torque(np.full(2, 1e9), s, 0)
    np.testing.assert_array_equal(out, 0.0)
    assert not out.flags.writeable


def test_fault_latches_until_reset_and_history_is_kept():
    wd = make()
    s = RobotState(2, 2)
    s.seq = 1
    assert wd.check_state(s, 0)
    wd.filter_torque(np.full(2, 100.0), s, 0)
    s.seq = 2
    assert not wd.check_state(s, 1)
    np.testing.assert_allclose(wd.filter_torque(np.ones(2), s, 1), G)  # still safe
    wd.reset()
    s.seq = 3
    assert wd.check_state(s, 2)
    np.testing.assert_array_equal(wd.filter_torque(np.ones(2), s, 2), 1.0)
    assert len(wd.faults) == 1


def test_a_repeat_while_latched_is_not_recorded_and_its_lazy_detail_never_built():
    wd = make()
    built = []

    def detail():
        built.append(1)
        return f"stale #{len(built)}"

    for k in range(5):
        wd.fault(FaultReason.STALE_STATE, k, 0.0, detail)
    wd.fault(FaultReason.DRIVER_FAULT, 5, 0.0, "arm side reports PEER_DEAD")
    assert [(f.reason, f.cycle, f.detail) for f in wd.faults] == [
        (FaultReason.STALE_STATE, 0, "stale #1"),
        (FaultReason.DRIVER_FAULT, 5, "arm side reports PEER_DEAD")]
    assert len(built) == 1
    wd.reset()  # unlatched: the next fault is recorded whatever its reason
    wd.fault(FaultReason.STALE_STATE, 6, 0.0, detail)
    assert wd.faults[-1].detail == "stale #2" and len(wd.faults) == 3


@settings(max_examples=200, deadline=None)
@given(q=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=2, max_size=2),
       v=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=2, max_size=2),
       tau=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=2, max_size=2),
       category=st.sampled_from([0, 1, 2]))
def test_output_is_always_finite_and_within_limits(q, v, tau, category):
    wd = make(category=category)
    s = RobotState(2, 2)
    s.seq = 1
    s.q[:] = q
    s.v[:] = v
    wd.check_state(s, 0)
    out = wd.filter_torque(np.array(tau), s, 0)
    assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= LIMIT)


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_monitored_watchdog_takes_huge_finite_q_without_an_overflow_warning():
    # A sum of q overflows (with a RuntimeWarning); the all-finite check must not.
    wd = MonitoredWatchdog(2, 2, WatchdogConfig(torque_limit=LIMIT), stop=FakeStop())
    s = RobotState(2, 2)
    s.q[:] = [1e308, 1e308]
    for k in range(3):
        s.seq = k + 1
        s.t = k * 1e-3
        assert wd.check_state(s, k)
    assert not wd.faults
    np.testing.assert_array_equal(wd._q_good, [1e308, 1e308])


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_monitors_flag_huge_finite_jumps_without_an_overflow_warning():
    # q jumping between ±1e308 and a wrench of 1e308 N: the differences overflow to inf.
    wd = MonitoredWatchdog(2, 2, WatchdogConfig(torque_limit=LIMIT), stop=FakeStop())
    s = RobotState(2, 2)
    for k in range(4):
        s.seq = k + 1
        s.t = k * 1e-3
        s.q[:] = 1e308 * (-1) ** k
        s.wrench[:3] = -1e308 * (-1) ** k
        wd.check_state(s, k)
    reasons = {e.reason for e in wd.faults} | {e.reason for e in wd.events}
    assert MonitorReason.ENCODER_GLITCH in reasons, reasons


def test_invalid_config_names_the_value():
    with pytest.raises(RtConfigError, match="torque_limit"):
        Watchdog(2, 2, WatchdogConfig(torque_limit=[1.0, -1.0]), stop=FakeStop())
    with pytest.raises(RtConfigError, match="stale_cycles = 0"):
        WatchdogConfig(torque_limit=1.0, stale_cycles=0)
    with pytest.raises(RtConfigError, match="stop_category = 3"):
        WatchdogConfig(torque_limit=1.0, stop_category=3)
    with pytest.raises(RtConfigError, match="stop_category = 'brake'"):
        WatchdogConfig(torque_limit=1.0, stop_category="brake")
    with pytest.raises(RtConfigError, match="JointStop"):
        Watchdog(2, 2, WatchdogConfig(torque_limit=1.0))  # category 1 needs a stop law
    Watchdog(2, 2, WatchdogConfig(torque_limit=1.0, stop_category=0))  # category 0 does not


def test_watchdog_limits_cannot_be_changed_in_place():
    wd = make()
    with pytest.raises(ValueError):
        wd.torque_limit[:] = 1.0


def run_braked(category, cycles=300, **kw):
    driver = FakeDriver(brakes=True, brake_delay=3)
    wd = make(category=category, rest_time_s=0.05, **kw)

    def cb(state, period):
        return np.array([5.0, 10.5 if state.seq >= 10 else 1.0])  # over the limit from seq 10

    run_with(driver, wd, cb, cycles=cycles)
    return driver, wd


def test_category_1_stops_holds_then_brakes_and_removes_the_torque():
    driver, wd = run_braked(1)
    assert wd.category == 1 and wd.phase is StopPhase.BRAKED
    assert driver.brake_requests == [True]  # sent once, when requested
    whats = [what for _, what in wd.stop_events]
    assert whats[0].startswith("category 1: controlled stop")
    assert whats[1:] == ["at the stop configuration: holding", "at rest: brakes requested",
                         "brakes engaged: torque removed"]
    t_req, t_on = wd.stop_events[2][0], wd.stop_events[3][0]
    assert t_on - t_req == pytest.approx(4e-3)  # the brakes' delay, holding with power meanwhile
    written = np.array(driver.written)
    k_on = round(t_on / 1e-3) - 1  # the cycle of the sample that reported them engaged
    np.testing.assert_allclose(written[9:k_on], np.tile(G, (k_on - 9, 1)))
    np.testing.assert_array_equal(written[k_on:], 0.0)


def test_category_2_holds_with_power_and_never_brakes():
    driver, wd = run_braked(2)
    assert wd.phase is StopPhase.HOLDING and driver.brake_requests == []
    np.testing.assert_allclose(np.array(driver.written)[9:], np.tile(G, (291, 1)))


def test_category_0_brakes_at_once_with_zero_torque():
    driver, wd = run_braked(0)
    assert driver.brake_requests == [True] and wd.phase is StopPhase.BRAKED
    np.testing.assert_array_equal(np.array(driver.written)[9:], 0.0)


def test_uncontrolled_faults_take_category_0_whatever_the_configured_one():
    driver = FakeDriver(brakes=True)
    wd = make(category=2)

    def cb(state, period):
        if state.seq == 4:
            driver.q[0] = np.nan
        return np.ones(2)

    run_with(driver, wd, cb)
    assert wd.first_fault.reason is FaultReason.NONFINITE_STATE
    assert wd.category == 0 and driver.brake_requests == [True]
    np.testing.assert_array_equal(np.array(driver.written)[4:], 0.0)


def test_category_1_without_brakes_holds_with_power_and_says_so():
    driver = FakeDriver(brakes=False)
    wd = make(category=1, rest_time_s=0.05)
    run_with(driver, wd, lambda s, p: np.full(2, 50.0), cycles=200)
    assert wd.phase is StopPhase.HOLDING and not wd.brake_request
    assert any("no brakes: holding with power (category 2)" in w for _, w in wd.stop_events)


def test_brakes_that_never_engage_end_in_a_hold_with_power():
    driver = FakeDriver(brakes=True, brake_delay=10_000)
    wd = make(category=1, rest_time_s=0.05, brake_timeout_s=0.05)
    run_with(driver, wd, lambda s, p: np.full(2, 50.0), cycles=400)
    assert wd.phase is StopPhase.HOLDING and driver.brake_requests == [True, False]
    assert any("brakes not engaged within 0.05 s" in w for _, w in wd.stop_events)
    np.testing.assert_allclose(np.array(driver.written)[-1], G)


def test_reset_releases_the_brakes_and_returns_to_running():
    driver = FakeDriver(brakes=True, brake_delay=1)
    wd = make(category=0)
    loop = ControlLoop(driver, 1e-3, watchdog=wd, clock=FakeClock(),
                       realtime=RealtimeConfig(freeze_gc=False), record_capacity=100)
    loop.run(lambda s, p: np.full(2, 50.0), max_cycles=5)
    assert wd.brake_request and driver.brake_requests == [True]
    wd.reset()
    loop.run(lambda s, p: np.ones(2), max_cycles=3)
    assert wd.phase is StopPhase.RUNNING and driver.brake_requests == [True, False]
    np.testing.assert_array_equal(driver.last, 1.0)


def test_a_stale_link_during_a_controlled_stop_escalates_to_the_brakes():
    driver = FakeDriver(brakes=True, brake_delay=2)
    wd = make(category=2, stale_cycles=3)

    def cb(state, period):
        return np.full(2, 50.0)  # over the limit at once: category 2, the hold

    loop = ControlLoop(driver, 1e-3, watchdog=wd, clock=FakeClock(),
                       realtime=RealtimeConfig(freeze_gc=False), record_capacity=100)
    loop.run(cb, max_cycles=20)
    assert wd.category == 2 and wd.phase is StopPhase.HOLDING and driver.brake_requests == []
    driver.freeze_seq = True  # the samples stop coming while the arm is held
    loop.run(cb, max_cycles=20)
    assert [f.reason for f in wd.faults] == [FaultReason.TORQUE_LIMIT, FaultReason.STALE_STATE]
    assert wd.category == 0 and driver.brake_requests == [True]
    assert any("escalated to category 0 (stale_state)" in w for _, w in wd.stop_events)
    np.testing.assert_array_equal(driver.last, 0.0)


def test_the_stop_gains_use_the_inertia_diagonal_once_with_the_armature():
    """K = M̂_jj ω² with M̂ Pinocchio's crba, which holds the rotor inertia (armature) already:
    added again it made the stop stiffer and slower than declared on arms with armature."""
    import math

    import pinocchio as pin

    from controller import load_robot
    from controller.stop import JointStop, StopGains

    robot = load_robot("artra2")
    robot.model.armature[:] = [0.3, 0.1]  # [kg·m²]
    stop = JointStop(robot, StopGains(frequency_hz=5.0))
    q = robot.q_home
    stop.start(q, np.zeros(robot.nv))
    m = np.diag(pin.crba(robot.model, robot.model.createData(), q))  # the armature included
    np.testing.assert_allclose(stop.kp, m * (2 * math.pi * 5.0) ** 2, rtol=1e-12)
