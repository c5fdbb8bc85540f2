"""Fault injection: every fault gives the declared safe torque, a record, and never a NaN."""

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
from rt.watchdog import FaultReason, SafeMode, Watchdog, WatchdogConfig

G = np.array([3.0, -1.5])  # [N·m] a fake gravity torque
LIMIT = np.array([20.0, 10.0])  # [N·m]
DAMPING = 0.5  # [N·m·s/rad]


def gravity(q, out):
    out[:] = G + 0.0 * q  # NaN in q would show up here: the watchdog must not pass NaN q


def make(mode=SafeMode.GRAVITY_DAMPING, **kw):
    cfg = WatchdogConfig(torque_limit=LIMIT, safe_mode=mode, damping=DAMPING, **kw)
    return Watchdog(2, 2, cfg, gravity=gravity)


def run_with(driver, wd, cb, cycles=20, **kw):
    loop = ControlLoop(driver, 1e-3, watchdog=wd, clock=FakeClock(),
                       realtime=RealtimeConfig(freeze_gc=False), record_capacity=1000, **kw)
    return loop.run(cb, max_cycles=cycles)


def const_cb(value):
    tau = np.full(2, value)
    return lambda state, period: tau


@pytest.mark.parametrize("field", ["q", "v", "wrench"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_input_gives_gravity_torque_from_last_good_q_and_a_record(field, bad):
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
    # Untrusted sample: gravity at the last finite q, no damping of an untrusted velocity.
    np.testing.assert_allclose(written[4:], np.tile(G, (16, 1)))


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


def test_over_limit_torque_faults_and_safe_mode_is_gravity_plus_damping():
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


def test_nonfinite_torque_never_reaches_the_driver_zero_torque_mode():
    driver = FakeDriver()
    wd = make(mode=SafeMode.ZERO_TORQUE)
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


def test_broken_gravity_model_falls_back_to_zero_never_nan():
    def bad_gravity(q, out):
        out[:] = np.nan

    wd = Watchdog(2, 2, WatchdogConfig(torque_limit=LIMIT), gravity=bad_gravity)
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
       mode=st.sampled_from(list(SafeMode)))
def test_output_is_always_finite_and_within_limits(q, v, tau, mode):
    wd = make(mode=mode)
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
    wd = MonitoredWatchdog(2, 2, WatchdogConfig(torque_limit=LIMIT, damping=DAMPING),
                           gravity=gravity)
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
    wd = MonitoredWatchdog(2, 2, WatchdogConfig(torque_limit=LIMIT, damping=DAMPING),
                           gravity=gravity)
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
        Watchdog(2, 2, WatchdogConfig(torque_limit=[1.0, -1.0]), gravity=gravity)
    with pytest.raises(RtConfigError, match="stale_cycles = 0"):
        WatchdogConfig(torque_limit=1.0, stale_cycles=0)
    with pytest.raises(RtConfigError, match="safe_mode = 'brake'"):
        WatchdogConfig(torque_limit=1.0, safe_mode="brake")
    with pytest.raises(RtConfigError, match="gravity"):
        Watchdog(2, 2, WatchdogConfig(torque_limit=1.0))
