"""The lock-step driver with the simulated arm, and the loop's hot path allocating nothing."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from controller.stop import JointStop
from rt.clock import FakeClock, MonotonicClock
from rt.driver import LockstepDriver, RobotState
from rt.errors import DriverError, RtConfigError
from rt.loop import ControlLoop
from rt.realtime import RealtimeConfig
from rt.testing import FakeDriver, JointArm
from rt.watchdog import Watchdog, WatchdogConfig

controller = pytest.importorskip("controller")
sim = pytest.importorskip("rt.sim")

NO_RT = RealtimeConfig(freeze_gc=False)
DT = 1e-3  # [s]


@pytest.fixture(scope="module")
def robot():
    return controller.load_robot("artra2")


def paper_controller(robot):
    imp = controller.TargetImpedance.from_frequency(inertia=[1.2, 2.0], frequency_hz=[1.2, 1.0],
                                                    damping_ratio=[0.2, 0.4])
    comp = controller.CompensatorGains.design(imp, frequency_hz=2.0, damping_ratio=0.7)
    return controller.ImpedanceController(robot, controller.TaskSpace.position("xz"), imp, comp,
                                          mode="pid")


def lockstep_run(robot, n=1500, load_at=500):
    ctrl = paper_controller(robot)
    arm = sim.SimulatedArm(robot, sim.PlantConfig(mass_scale=1.1), seed=3)
    arm.reset()
    drv = LockstepDriver(arm, robot.model.nq, robot.model.nv, DT)
    wd = Watchdog(drv.nq, drv.nv, WatchdogConfig(torque_limit=robot.torque_limit, stale_cycles=1),
                  stop=JointStop(robot))
    loop = ControlLoop(drv, DT, watchdog=wd, clock=FakeClock(), realtime=NO_RT,
                       record_capacity=n)
    st = loop.read_once()
    ctrl.reset(st.q, st.v)
    taus = np.zeros((n, drv.nv))
    z = np.zeros(n)
    k = [0]

    def cb(state, period):
        if k[0] == load_at:
            arm.attach_payload(0.5)
        tau = ctrl.update(state.q, state.v, state.wrench, period)
        taus[k[0]] = tau
        z[k[0]] = arm.endpoint_position()[2]
        k[0] += 1
        return tau

    res = loop.run(cb, max_cycles=n)
    return res, taus, z, arm


def test_lockstep_run_with_simulated_arm_is_deterministic_and_stable(robot):
    res1, taus1, z1, arm = lockstep_run(robot)
    _res2, taus2, _z2, _ = lockstep_run(robot)
    assert res1.faults == [] and res1.cycles == 1500
    np.testing.assert_array_equal(taus1, taus2)  # bit-for-bit: no real time involved
    assert arm.read().seq == 1500  # one arm step per cycle, seq never stale (stale_cycles=1)
    sag = z1[-1] - z1[499]
    assert -0.08 < sag < -0.04  # about m g / K_o = 62 mm under the 0.5 kg load


def test_lockstep_driver_rejects_wrong_shapes_and_bad_step():
    arm = JointArm(2)
    drv = LockstepDriver(arm, 2, 2, DT)
    with pytest.raises(DriverError, match=r"shape \(3,\)"):
        drv.write(np.zeros(3))
    with pytest.raises(RtConfigError, match="step_s"):
        LockstepDriver(arm, 2, 2, 0.0)
    st = RobotState(2, 2)
    assert drv.read(st) and st.seq == 0


def test_loop_hot_path_does_not_grow_memory_with_cycles():
    driver = FakeDriver(keep=False)
    wd = Watchdog(2, 2, WatchdogConfig(torque_limit=10.0, stop_category=0))
    clock = FakeClock()
    loop = ControlLoop(driver, DT, watchdog=wd, clock=clock, realtime=NO_RT,
                       record_capacity=200_000)
    tau = np.ones(2)
    loop.run(lambda s, p: tau, max_cycles=1000)  # warm up
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    loop.run(lambda s, p: tau, max_cycles=100_000)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename")
                if "/rt/" in str(s.traceback))
    assert grown < 4096, after.compare_to(before, "lineno")[:5]


def test_fallback_sleep_and_busy_wait_run_on_the_real_clock():
    for clock in (MonotonicClock(use_clock_nanosleep=False), MonotonicClock(busy_wait_s=1e-4)):
        loop = ControlLoop(FakeDriver(), DT, clock=clock, realtime=NO_RT, record_capacity=100)
        assert loop.run(lambda s, p: np.zeros(2), max_cycles=20).cycles == 20
        assert np.all(loop.recorder.arrays()["wake_latency_ns"] >= 0)
    assert MonotonicClock().backend == "clock_nanosleep"
    assert MonotonicClock(use_clock_nanosleep=False).backend == "time.sleep"
