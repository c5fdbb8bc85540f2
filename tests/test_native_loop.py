"""The native loop runner (rt/native_loop.py) against the shared-memory arm server.

No timed asserts: the machine is shared; the watchdog limits are loose where the test is about
the data path (a loaded core may stall the server for tens of milliseconds), tight where it is
about the stop.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from controller import native
from rt.errors import RtConfigError
from rt.native_loop import (
    R_CYCLE,
    R_DEADLINE,
    R_DONE,
    R_FLAGS,
    R_SEQ,
    R_SKIPPED,
    R_WAKE,
    RF_BRAKE,
    RF_FAULTED,
    NativeLoop,
)
from rt.realtime import RealtimeConfig
from rt.shm_driver import ArmServerConfig, ShmDriver
from rt.watchdog import FaultReason


@pytest.fixture(scope="module", autouse=True)
def built():
    return native.load()


def _arm():
    from bench.run_cmd import make_arm

    return make_arm("artra2", 1.1, 1)


class _StallingArm:
    """The artra2 arm, whose server stops publishing for 1.5 s at its 50th step."""

    def __init__(self) -> None:
        self._arm = _arm()
        self._steps = 0

    def step(self, tau, duration):
        self._steps += 1
        if self._steps == 50:
            time.sleep(1.5)
        return self._arm.step(tau, duration)

    def __getattr__(self, name):
        return getattr(self._arm, name)


def _stalling_arm():
    return _StallingArm()


def _controller():
    from bench.paper import Experiment
    from controller import load_robot

    robot = load_robot("artra2")
    ctrl = Experiment().controller(robot, 0.4, "pid")
    assert ctrl.backend == "native"
    return robot, ctrl


def _start(drv, ctrl):
    st = drv.new_state()
    for _ in range(200):
        if drv.read(st) and st.seq >= 0:
            break
        time.sleep(0.005)
    ctrl.reset(st.q.copy(), st.v.copy())
    return st


def test_native_loop_holds_the_arm_against_the_server_and_its_records_are_consistent():
    robot, ctrl = _controller()
    cfg = ArmServerConfig(period_s=1e-3, max_missed_commands=1000,
                          torque_limit=tuple(float(x) for x in robot.torque_limit))
    with ShmDriver(_arm, robot.nq, robot.nv, cfg) as drv:
        _start(drv, ctrl)
        seq0 = drv._cmd_seq
        loop = NativeLoop(ctrl, 1e-3, drv, stale_cycles=1000, max_consecutive_misses=0,
                          realtime=RealtimeConfig(fifo_priority=80))
        res = loop.run(duration_s=1.5)
        endpoint = drv.endpoint.copy()
        applied = drv.last_command_applied
        seq1 = drv._cmd_seq
    assert res.cycles == 1500 and res.stop_reason == "max_cycles"
    assert not res.faults, res.faults
    ri = loop.records_i
    assert len(ri) == res.cycles == res.timing["cycles"]
    assert res.timing["dropped_records"] == 0
    np.testing.assert_array_equal(ri[:, R_CYCLE], np.arange(len(ri)))
    # Absolute deadlines on the period grid, the skipped periods accounted for.
    steps = np.diff(ri[:, R_DEADLINE]) // loop.period_ns
    np.testing.assert_array_equal(np.diff(ri[:, R_DEADLINE]) % loop.period_ns, 0)
    np.testing.assert_array_equal(steps, 1 + ri[:-1, R_SKIPPED])
    assert np.all(ri[:, R_WAKE] >= ri[:, R_DEADLINE]) and np.all(ri[:, R_DONE] >= ri[:, R_WAKE])
    assert np.all(np.diff(ri[:, R_SEQ]) >= 0) and ri[-1, R_SEQ] > ri[0, R_SEQ] + 10  # the server stepped alongside
    assert loop.periods[0] == 0.0 and np.all(loop.periods[1:] > 0)
    np.testing.assert_allclose(loop.periods[1:], np.diff(ri[:, R_WAKE]) * 1e-9, rtol=0, atol=1e-9)
    # Every torque finite, within the limits; the driver carries on from the loop's commands.
    assert np.all(np.isfinite(loop.tau)) and np.all(np.abs(loop.tau) <= robot.torque_limit)
    assert seq1 == seq0 + res.cycles and 0 < applied <= seq1
    assert ctrl.cycles == res.cycles and not (ri[:, R_FLAGS] & RF_FAULTED).any()
    # It held the arm: the endpoint stayed within a few mm of where it started (no load).
    z = loop.extra[:, 2]
    assert np.all(np.isfinite(z)) and np.ptp(z) < 0.01, np.ptp(z)
    assert np.all(np.isfinite(endpoint))
    assert isinstance(res.realtime.sched_fifo, bool)
    if not res.realtime.sched_fifo:
        assert any("SCHED_FIFO" in m for m in res.realtime.messages)


def test_a_stale_state_stops_the_arm_with_the_brakes_and_zero_torque():
    robot, ctrl = _controller()
    cfg = ArmServerConfig(period_s=1e-3, max_missed_commands=1000,
                          torque_limit=tuple(float(x) for x in robot.torque_limit))
    with ShmDriver(_stalling_arm, robot.nq, robot.nv, cfg) as drv:
        assert drv.has_brakes
        _start(drv, ctrl)
        loop = NativeLoop(ctrl, 1e-3, drv, stale_cycles=50, max_consecutive_misses=0)
        res = loop.run(duration_s=1.2)
        brake = drv._brake_flag
    stale = [f for f in res.faults if f.reason is FaultReason.STALE_STATE]
    assert stale, res.faults
    f = stale[0]
    assert "stuck" in f.detail
    assert res.faults[0] is f  # the first fault
    ri = loop.records_i
    after = ri[:, R_CYCLE] >= f.cycle
    assert after.any() and np.all(ri[after, R_FLAGS] & RF_FAULTED)
    assert np.all(ri[after, R_FLAGS] & RF_BRAKE)
    np.testing.assert_array_equal(loop.tau[after], 0.0)  # category 0: brakes and no torque
    assert not np.any(ri[~after, R_FLAGS] & RF_FAULTED)
    assert brake != 0  # handed back to the driver: its next commands keep the brakes


def test_the_stop_of_an_arm_without_brakes_is_joint_stop_natively():
    """Replayed samples (no brakes): after the fault the torques are controller.stop.JointStop's
    on the same samples, started from the same state and static load."""
    from controller.stop import JointStop
    from rt.monitors import MonitorConfig
    from rt.watchdog import STATIC_LOAD_TIME_S

    robot, ctrl = _controller()
    q, v, w = _replay_rows(robot, 800, np.random.default_rng(3))
    w[400, 2] = 900.0  # [N] beyond the sensor's range: the fault at cycle 400
    v[450:460] = np.nan  # untrusted samples during the stop: the hold torque, integral frozen
    ctrl.reset(q[0], v[0])
    loop = NativeLoop(ctrl, 1e-3, replay=np.hstack([q, v, w]), max_consecutive_misses=0,
                      monitor=MonitorConfig(period_s=1e-3))
    res = loop.run(max_cycles=800)
    first = res.faults[0].cycle
    assert first == 400
    # The reference: rt.watchdog's low-pass of the written torque, JointStop from cycle 399.
    t = np.arange(800) * 1e-3
    tau_static = loop.tau[0].copy()
    for k in range(1, first):
        dt = t[k] - t[k - 1]
        tau_static += (loop.tau[k] - tau_static) * (dt / (STATIC_LOAD_TIME_S + dt))
    stop = JointStop(robot, torque_limit=loop_limit(ctrl))
    stop.start(q[first - 1], v[first - 1], tau_static)
    want = np.zeros(robot.nv)
    worst = 0.0
    for k in range(first, 800):
        dt = 0.0 if k == first else 1e-3
        if np.all(np.isfinite(v[k])):
            stop.torque(q[k], v[k], dt, want)
        else:
            stop.hold_torque(dt, want)
        worst = max(worst, float(np.max(np.abs(loop.tau[k] - want))))
        assert worst <= 1e-12, (k, loop.tau[k], want)
    assert stop.stopped and np.max(np.abs(loop.tau[first:])) > 0.0


def loop_limit(ctrl):
    """[N·m] the native loop's default watchdog (and stop) torque limit: the controller's."""
    return np.array(ctrl.torque_limit, dtype=float)


class _BrakelessArm(_StallingArm):
    """The stalling artra2 arm without holding brakes (no set_brake, no brake_engaged)."""

    def __getattr__(self, name):
        if name in ("set_brake", "brake_engaged"):
            raise AttributeError(name)
        return getattr(self._arm, name)


def _brakeless_arm():
    return _BrakelessArm()


def test_an_arm_without_brakes_is_held_where_it_was_after_a_fault():
    robot, ctrl = _controller()
    cfg = ArmServerConfig(period_s=1e-3, max_missed_commands=1000,
                          torque_limit=tuple(float(x) for x in robot.torque_limit))
    with ShmDriver(_brakeless_arm, robot.nq, robot.nv, cfg) as drv:
        assert not drv.has_brakes
        _start(drv, ctrl)
        loop = NativeLoop(ctrl, 1e-3, drv, stale_cycles=50, max_consecutive_misses=0)
        res = loop.run(duration_s=3.0)
    assert res.faults and res.faults[0].reason is FaultReason.STALE_STATE
    ri = loop.records_i
    after = ri[:, R_CYCLE] >= res.faults[0].cycle
    assert not np.any(ri[:, R_FLAGS] & RF_BRAKE)
    z = loop.extra[:, 2]  # [m] the endpoint's height, as the arm reports it
    z0 = z[~after][-1]
    moved = np.abs(z[after] - z0)
    # Held: within a millimetre of where the last trusted sample had it, and not sinking
    # (the last 0.5 s within 0.1 mm of each other).
    assert np.all(np.isfinite(z)) and moved.max() < 1e-3, moved.max()
    assert np.ptp(z[-500:]) < 1e-4, np.ptp(z[-500:])


@pytest.mark.parametrize("busy_wait_s", [0.0, 4e-4])
def test_a_replayed_sequence_runs_the_cycle_as_update_does(busy_wait_s):
    """Sleeping to each deadline, or with a busy-wait tail of 0.4 ms of the 1 ms period: every
    recorded wake-up is at or after its deadline (neither the sleep nor the spin returns early)
    and the torques are update's on the measured periods — the tail changes when the cycle
    runs, not what it computes. (How much closer to the deadline it wakes is a figure of
    `impedance bench jitter`, not an assert on a shared machine.)"""
    robot, ctrl = _controller()
    rng = np.random.default_rng(4)
    n = 300
    q = robot.q_home + rng.normal(0.0, 0.01, (n, robot.nq))
    v = rng.normal(0.0, 0.05, (n, robot.nv))
    w = rng.normal(0.0, 2.0, (n, 6))
    ctrl.reset(q[0], v[0])
    loop = NativeLoop(ctrl, 1e-3, replay=np.hstack([q, v, w]), max_consecutive_misses=0,
                      busy_wait_s=busy_wait_s)
    assert loop.busy_wait_s == busy_wait_s
    res = loop.run(max_cycles=n)
    assert res.cycles == n and not res.faults
    rec = loop.records_i[:n]
    assert np.all(rec[:, R_WAKE] >= rec[:, R_DEADLINE])
    # The same sequence through update with the measured periods gives the same torques.
    _, twin = _controller()
    twin.reset(q[0], v[0])
    for k in range(n):
        tau = twin.update(q[k], v[k], w[k], float(loop.periods[k]))
        np.testing.assert_allclose(loop.tau[k], tau, rtol=0, atol=1e-12)


def test_the_loop_runs_the_gain_schedule_and_the_qp_allocation_as_update_does():
    from controller import CompensatorGains, ImpedanceController, TargetImpedance, load_robot
    from controller.allocation import AllocationConfig
    from controller.schedule import GainSchedule

    robot = load_robot("artra2")
    imp = TargetImpedance.from_frequency(inertia=[1.2, 2.0], frequency_hz=[1.2, 1.0],
                                         damping_ratio=[0.3, 0.4])
    comp = CompensatorGains.design(imp, frequency_hz=2.0, damping_ratio=0.7)
    limit = np.array([60.0, 12.0])  # [N·m] the push below saturates both joints at times

    def make(backend):
        return ImpedanceController(
            robot, "xz", imp, comp, mode="pid", backend=backend,
            schedule=GainSchedule(transient_scale=0.3, steady_time=0.05, rise_time=0.1),
            allocation=AllocationConfig(torque_limit=limit, policy="qp"))

    rng = np.random.default_rng(9)
    n = 600
    q = robot.q_home + np.cumsum(rng.normal(0.0, 2e-4, (n, robot.nq)), axis=0)
    v = rng.normal(0.0, 0.05, (n, robot.nv))
    w = np.zeros((n, 6))
    w[100:400, 0] = np.minimum(np.arange(300) * 0.5, 40.0)  # [N] a contact push along x
    ctrl = make("native")
    ctrl.reset(q[0], v[0])
    loop = NativeLoop(ctrl, 1e-3, replay=np.hstack([q, v, w]), max_consecutive_misses=0)
    res = loop.run(max_cycles=n)
    assert res.cycles == n and not res.faults
    assert ctrl._schedule.transients >= 1 and ctrl.allocation_status.iterations >= 0
    twin, reference = make("native"), make("python")
    for c in (twin, reference):
        c.reset(q[0], v[0])
    saturated = 0
    for k in range(n):
        dt = float(loop.periods[k])
        np.testing.assert_allclose(loop.tau[k], twin.update(q[k], v[k], w[k], dt), rtol=0,
                                   atol=1e-12)
        np.testing.assert_allclose(loop.tau[k], reference.update(q[k], v[k], w[k], dt), rtol=0,
                                   atol=1e-5)  # [N·m] two builds of the QP solver: its tolerance
        saturated += reference.saturated
    assert 0 < saturated < n


def _replay_rows(robot, n, rng):
    """A smooth replayed sequence at 1 kHz: q consistent with v, a noisy wrench."""
    v = np.zeros((n, robot.nv))
    v[:, 0] = 0.2 * np.sin(np.arange(n) * 1e-3 * 2 * np.pi)  # [rad/s]
    q = robot.q_home + np.cumsum(v * 1e-3, axis=0)
    w = rng.normal(0.0, 0.5, (n, 6))  # [N, N·m] a live sensor's noise
    return q, v, w


@pytest.mark.parametrize("fault,reason", [
    ("glitch", "encoder_glitch"), ("range", "force_out_of_range"), ("stuck", "force_sensor_stuck")])
def test_the_native_monitors_latch_as_the_python_ones(fault, reason):
    from rt.monitors import MonitorConfig

    robot, ctrl = _controller()
    q, v, w = _replay_rows(robot, 600, np.random.default_rng(5))
    if fault == "glitch":
        q[300:, 1] += 0.05  # [rad] an encoder jump of 50 mrad (limit 20 mrad)
    elif fault == "range":
        w[300, 2] = 900.0  # [N] beyond the 500 N range
    else:
        w[250:] = w[250]  # the wrench frozen from cycle 250 (limit 50 samples)
    ctrl.reset(q[0], v[0])
    loop = NativeLoop(ctrl, 1e-3, replay=np.hstack([q, v, w]), max_consecutive_misses=0,
                      monitor=MonitorConfig(period_s=1e-3))
    res = loop.run(max_cycles=600)
    assert [f.reason.value for f in res.faults] == [reason], res.faults
    first = res.faults[0].cycle
    assert first == {"glitch": 300, "range": 300, "stuck": 250 + 50}[fault]
    flags = loop.records_i[:, R_FLAGS]
    assert not np.any(flags[:first] & RF_FAULTED) and np.all(flags[first:] & RF_FAULTED)
    if fault == "glitch":  # the stop holds about the last q before the glitch, not the glitched
        tau = loop.tau[first + 5]
        pulled = tau - loop.tau[first - 1]
        assert np.isfinite(tau).all() and np.max(np.abs(pulled)) > 1.0
    # The Python MonitoredWatchdog on the same samples: the same fault, the same cycle.
    from rt.driver import RobotState
    from rt.monitors import MonitoredWatchdog
    from rt.watchdog import WatchdogConfig

    wd = MonitoredWatchdog(robot.nq, robot.nv, WatchdogConfig(torque_limit=1e3, stop_category=0),
                           monitor=MonitorConfig(period_s=1e-3, spike_threshold_n=None))
    state = RobotState(robot.nq, robot.nv)
    for k in range(600):
        state.q[:], state.v[:], state.wrench[:] = q[k], v[k], w[k]
        state.t, state.seq = k * 1e-3, k
        if not wd.check_state(state, k):
            break
    assert (wd.faults[0].reason.value, wd.faults[0].cycle) == (reason, first)
    # the same sequence without monitors runs to the end
    ctrl.reset(q[0], v[0])
    res = NativeLoop(ctrl, 1e-3, replay=np.hstack([q, v, w]),
                     max_consecutive_misses=0).run(max_cycles=600)
    assert not res.faults or fault == "glitch" and res.faults[0].reason.value != reason


def test_bad_settings_are_refused():
    robot, ctrl = _controller()
    from controller import ImpedanceController

    py = ImpedanceController(robot, ctrl.task, ctrl.impedance, ctrl.compensator,
                             backend="python")
    with pytest.raises(RtConfigError, match="native"):
        NativeLoop(py, 1e-3, replay=np.zeros((1, 10)))
    with pytest.raises(RtConfigError, match="period"):
        NativeLoop(ctrl, 0.0, replay=np.zeros((1, 10)))
    with pytest.raises(RtConfigError, match="driver"):
        NativeLoop(ctrl, 1e-3)
    for bad in (-1e-6, 1e-3, float("nan")):
        with pytest.raises(RtConfigError, match="busy_wait_s"):
            NativeLoop(ctrl, 1e-3, replay=np.zeros((1, 10)), busy_wait_s=bad)
    from rt.loop import ControlLoop

    loop = ControlLoop.native(ctrl, 1e-3, replay=np.zeros((1, 10)))  # the selection
    assert isinstance(loop, NativeLoop)
    with pytest.raises(RuntimeError, match="reset"):
        loop.run(max_cycles=1)


def test_the_native_loop_allocates_nothing_per_cycle():
    import tracemalloc

    robot, ctrl = _controller()
    rng = np.random.default_rng(5)
    rows = np.hstack([robot.q_home + rng.normal(0.0, 0.01, (500, robot.nq)),
                      rng.normal(0.0, 0.05, (500, robot.nv)), np.zeros((500, 6))])
    ctrl.reset(rows[0, :robot.nq], rows[0, robot.nq:robot.nq + robot.nv])
    loop = NativeLoop(ctrl, 2e-4, replay=rows, max_consecutive_misses=0)
    loop.run(max_cycles=200)  # warm-up (first calls, lazily built objects)
    retained = []
    tracemalloc.start()
    try:
        for n in (1000, 4000):
            loop.records_i = loop.records_d = loop._ri = loop._rd = loop.recorder = None
            before = tracemalloc.get_traced_memory()[0]
            loop.run(max_cycles=n)
            rec = loop.recorder
            # The record arrays (made before the start) and the summary's recorder (after the
            # end) hold n rows by design; nothing else may grow with n.
            by_design = loop._ri.nbytes + loop._rd.nbytes + sum(
                a.nbytes for a in (rec.deadline_ns, rec.wake_latency_ns, rec.compute_ns,
                                   rec.slack_ns, rec.missed))
            retained.append(tracemalloc.get_traced_memory()[0] - before - by_design)
    finally:
        tracemalloc.stop()
    # What one run keeps beyond its record arrays does not grow with its cycles.
    assert (retained[1] - retained[0]) / 3000 < 0.1, retained
