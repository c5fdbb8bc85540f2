"""The shared-memory link: seqlock consistency across processes, and the arm server's faults."""

from __future__ import annotations

import multiprocessing as mp
import time

import numpy as np
import pytest

from rt.clock import MonotonicClock
from rt.driver import DriverStatus
from rt.errors import ChannelError, DriverError, RtConfigError
from rt.loop import ControlLoop
from rt.realtime import RealtimeConfig
from rt.shm import SeqlockRegion, SharedBlock, region_nbytes
from rt.shm_driver import ArmServerConfig, ShmDriver
from rt.testing import make_joint_arm
from rt.watchdog import FaultReason, Watchdog, WatchdogConfig

N = 2048  # values per sample: large, so that a copy takes long enough to be torn


def _writer(name: str, n: int, count: int, started) -> None:
    block = SharedBlock(name=name)
    reg = SeqlockRegion(block.buf, 0, n)
    vals = np.zeros(n)
    started.set()
    for k in range(1, count + 1):
        vals[:] = k  # every value of sample k equals k
        reg.write(vals)
    del reg
    block.close()


def test_reader_never_sees_a_torn_sample_from_a_writer_process_in_a_tight_loop():
    """Stress, not evidence: whether an unprotected copy tears here depends on the scheduler
    (it may never tear on a loaded 2-core machine). That the seqlock is what keeps the samples
    whole is shown deterministically by the forced-interleaving tests below."""
    block = SharedBlock(region_nbytes(N))
    reg = SeqlockRegion(block.buf, 0, N)
    ctx = mp.get_context("spawn")
    started = ctx.Event()
    count = 200_000
    proc = ctx.Process(target=_writer, args=(block.name, N, count, started))
    proc.start()
    assert started.wait(60)
    out = np.zeros(N)
    raw = np.zeros(N)
    payload = np.ndarray((N,), dtype=np.float64, buffer=block.buf, offset=8)
    good = torn_raw = 0
    last = 0.0
    try:
        while proc.is_alive() or good == 0:
            if reg.read(out) >= 0:
                assert out.min() == out.max(), "torn sample handed out"
                assert out[0] >= last  # versions only move forward
                last = out[0]
                good += 1
            raw[:] = payload  # an unprotected copy, for comparison only
            torn_raw += int(raw.min() != raw.max())
    finally:
        proc.join(30)
    assert good > 100
    assert reg.read(out) >= 0 and out[0] == count
    print(f"consistent reads {good}, retries {reg.retries}, unprotected torn copies {torn_raw}")
    del reg, payload
    block.close()


class _InterleavedCopy(np.ndarray):
    """A destination array whose copy-in (``out[:] = src``) runs ``between()`` half-way: the
    first half of the copy, then ``between()`` (a writer publishing new samples), then the
    second half — a reader preempted in the middle of its copy, forced deterministically.

    ``between`` runs on the first ``times`` copies only (None: every copy)."""

    def __new__(cls, n, between, times=None):
        obj = np.zeros(n).view(cls)
        obj.between, obj.times, obj.copies = between, times, 0
        return obj

    def __array_finalize__(self, obj):
        self.between = getattr(obj, "between", None)
        self.times = getattr(obj, "times", None)
        self.copies = getattr(obj, "copies", 0)

    def __setitem__(self, key, value):
        base = self.view(np.ndarray)
        if self.between is None or (self.times is not None and self.copies >= self.times):
            base[key] = value
            self.copies += 1
            return
        assert key == slice(None)
        half = len(base) // 2
        base[:half] = value[:half]
        self.between()
        base[half:] = value[half:]
        self.copies += 1


def _torn(a: np.ndarray) -> bool:
    return bool(a.min() != a.max())


def test_forced_interleaving_tears_an_unprotected_copy_and_the_seqlock_retries():
    """One writer and one reader on the same buffer, the writer publishing a whole sample in the
    middle of the reader's copy: the unprotected copy is torn (half sample 1, half sample 2),
    the seqlock notices the version change, retries and hands out sample 2 whole."""
    n = 64
    block = SharedBlock(region_nbytes(n))
    writers = [SeqlockRegion(block.buf, 0, n)]  # a list: emptied before the block is closed
    reader = SeqlockRegion(block.buf, 0, n)
    payload = np.ndarray((n,), dtype=np.float64, buffer=block.buf, offset=8)
    k = [1]
    writers[0].write(np.full(n, 1.0))

    def publish_next():
        k[0] += 1
        writers[0].write(np.full(n, float(k[0])))

    raw = _InterleavedCopy(n, publish_next, times=1)
    raw[:] = payload  # the unprotected copy under the interleaving
    assert _torn(raw) and raw[0] == 1.0 and raw[-1] == 2.0  # the evidence of power

    out = _InterleavedCopy(n, publish_next, times=1)
    version = reader.read(out)
    assert not _torn(out) and out[0] == 3.0  # sample 2 of this read, whole
    assert version == 6 and reader.retries == 1 and out.copies == 2

    # A writer that publishes during every copy: no consistent copy within max_tries -> -1.
    reader = SeqlockRegion(block.buf, 0, n, max_tries=7)
    out = _InterleavedCopy(n, publish_next)
    assert reader.read(out) == -1
    assert reader.failed_reads == 1 and reader.retries == 7 and out.copies == 7
    assert _torn(out)  # what -1 protects the caller from
    writers.clear()
    del reader, payload, out
    block.close()


def _stepped_writer(name: str, n: int, rounds: int, go, done) -> None:
    """Publish one sample (all values k) each time ``go`` is set, then set ``done``."""
    block = SharedBlock(name=name)
    reg = SeqlockRegion(block.buf, 0, n)
    vals = np.zeros(n)
    for k in range(2, rounds + 2):
        if not go.wait(60):
            break
        go.clear()
        vals[:] = k
        reg.write(vals)
        done.set()
    del reg
    block.close()


def test_forced_interleaving_with_a_writer_process_tears_the_raw_copy_never_the_seqlock():
    """Across processes, with the interleaving forced by a handshake (the reader stops half-way
    through its copy until the writer process has published a sample): every unprotected copy
    is torn, and no seqlock read hands out a torn sample. Deterministic: no reliance on the
    scheduler to preempt the reader at the right moment."""
    n, rounds = 512, 10
    block = SharedBlock(region_nbytes(n))
    reg = SeqlockRegion(block.buf, 0, n)
    reg.write(np.full(n, 1.0))
    payload = np.ndarray((n,), dtype=np.float64, buffer=block.buf, offset=8)
    ctx = mp.get_context("spawn")
    go, done = ctx.Event(), ctx.Event()
    proc = ctx.Process(target=_stepped_writer, args=(block.name, n, 2 * rounds, go, done))
    proc.start()

    def writer_publishes():
        done.clear()
        go.set()
        assert done.wait(60), "writer process did not publish"

    torn_raw = 0
    try:
        for r in range(rounds):
            raw = _InterleavedCopy(n, writer_publishes, times=1)
            raw[:] = payload
            torn_raw += _torn(raw)
            out = _InterleavedCopy(n, writer_publishes, times=1)
            retries = reg.retries
            assert reg.read(out) >= 0
            assert not _torn(out), "torn sample handed out"
            assert out[0] == 2 * r + 3 and reg.retries == retries + 1
    finally:
        go.set()
        proc.join(30)
        if proc.is_alive():
            proc.kill()
    assert torn_raw == rounds
    del reg, payload
    block.close()


def test_read_during_a_write_reports_failure_instead_of_a_torn_sample():
    block = SharedBlock(region_nbytes(4))
    reg = SeqlockRegion(block.buf, 0, 4, max_tries=5)
    reg.write(np.arange(4.0))
    payload = reg.begin_write()
    payload[:2] = 99.0  # half-written
    out = np.zeros(4)
    assert reg.read(out) == -1 and reg.failed_reads == 1
    reg.end_write()
    assert reg.read(out) == 4 and list(out) == [99.0, 99.0, 2.0, 3.0]
    del reg, payload
    block.close()


def test_channel_errors_name_the_problem():
    with pytest.raises(ChannelError, match="does not exist"):
        SharedBlock(name="impedance-no-such-block")
    block = SharedBlock(64)
    with pytest.raises(ChannelError, match="too small"):
        SeqlockRegion(block.buf, 0, 100)
    with pytest.raises(RtConfigError, match="offset"):
        SeqlockRegion(block.buf, 3, 1)
    block.close()


# -- the arm server -------------------------------------------------------------------------

def wait_for(pred, timeout=10.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.002)
    return False


@pytest.fixture
def driver():
    drv = ShmDriver(make_joint_arm, 2, 2, ArmServerConfig(period_s=1e-3, max_missed_commands=20))
    drv.start()
    yield drv
    drv.close()


def test_server_waits_for_first_command_then_steps_and_applies_last_torque(driver):
    st = driver.new_state()
    assert driver.read(st) and st.seq == 0 and st.t == 0.0
    time.sleep(0.02)
    assert driver.read(st) and st.seq == 0  # not stepped before control starts
    tau = np.array([1.5, -0.5])
    driver.write(tau)
    assert wait_for(lambda: driver.read(st) and st.seq >= 5)
    np.testing.assert_array_equal(driver.tau_applied, tau)  # held while no new command
    assert driver.last_command_applied == 1
    assert st.status == DriverStatus.OK


def test_stalled_controller_faults_arm_to_brake_after_max_missed_commands(driver):
    st = driver.new_state()
    driver.write(np.zeros(2))  # the arm falls under gravity with zero torque
    assert wait_for(lambda: driver.read(st) and st.status == DriverStatus.COMMAND_TIMEOUT, 5)
    assert driver.missed_commands >= 20
    driver.read(st)
    q_fault = st.q.copy()
    time.sleep(0.2)
    driver.read(st)
    assert st.status == DriverStatus.COMMAND_TIMEOUT
    np.testing.assert_allclose(st.q, q_fault, atol=0.02)  # held by the brake
    assert np.any(driver.tau_applied != 0.0)
    # A recover command clears the fault.
    driver.recover(np.zeros(2))
    assert wait_for(lambda: driver.read(st) and st.status == DriverStatus.OK, 5)


def test_killed_server_is_detected_and_watchdog_stops_the_arm():
    drv = ShmDriver(make_joint_arm, 2, 2, ArmServerConfig(period_s=1e-3))
    # Staleness limit far beyond preemption noise: the kill is what must be detected.
    wd = Watchdog(2, 2, WatchdogConfig(torque_limit=50.0, stale_cycles=1000,
                                       max_consecutive_misses=0,
                                       stop_category=0))
    with drv:
        loop = ControlLoop(drv, 1e-3, watchdog=wd, clock=MonotonicClock(),
                           realtime=RealtimeConfig(freeze_gc=False), record_capacity=5000,
                           fault_hold_cycles=5)
        tau = np.array([5.0, 5.0])
        killed_at = []

        def cb(state, period):
            if loop.cycle == 100:
                drv.process.kill()
                killed_at.append(loop.cycle)
            return tau

        res = loop.run(cb, max_cycles=3000)
        assert res.stop_reason == "fault"
        f = res.faults[0]
        assert f.reason is FaultReason.DRIVER_FAULT and "PEER_DEAD" in f.detail
        assert killed_at == [100] and 100 < f.cycle < 600  # detected within a few checks
        assert not drv.is_alive
        out = loop.write_once(tau)  # the safe torque, not the controller's
        np.testing.assert_array_equal(out, 0.0)


def test_loop_against_server_runs_without_faults_and_never_sends_nan():
    drv = ShmDriver(make_joint_arm, 2, 2, ArmServerConfig(period_s=1e-3,
                                                          max_missed_commands=1000))
    arm = make_joint_arm()
    # Tolerant of a loaded machine (the other core may stall the server for tens of ms):
    # staleness and misses have tests of their own; this one is about the data path.
    wd = Watchdog(2, 2, WatchdogConfig(torque_limit=50.0, stale_cycles=1000,
                                       max_consecutive_misses=0, stop_category=0))
    g = np.zeros(2)
    tau = np.zeros(2)
    with drv:
        loop = ControlLoop(drv, 1e-3, watchdog=wd, realtime=RealtimeConfig(freeze_gc=True))

        def cb(state, period):
            arm.gravity(state.q, g)  # gravity compensation + PD to q = 0.3
            np.subtract(0.3, state.q, out=tau)
            np.multiply(tau, 20.0, out=tau)
            np.add(tau, g, out=tau)
            np.subtract(tau, 2.0 * state.v, out=tau)
            return tau

        res = loop.run(cb, duration_s=0.5)
        st = loop.state
    assert res.cycles == 500
    assert not res.faults, res.faults
    np.testing.assert_allclose(st.q, 0.3, atol=0.05)
    assert st.seq > 300  # the server stepped alongside


def test_failing_factory_is_reported_with_its_reason():
    drv = ShmDriver(make_joint_arm, 3, 3)  # the arm has 2 joints
    with pytest.raises(DriverError, match="nq=3"):
        drv.start()
    drv.close()


def test_server_config_validation_names_the_value():
    with pytest.raises(RtConfigError, match="max_missed_commands = 0"):
        ArmServerConfig(max_missed_commands=0)
    with pytest.raises(RtConfigError, match="safe_state"):
        ArmServerConfig(safe_state="float")


def _pd_callback(arm, tau, g):
    def cb(state, period):
        arm.gravity(state.q, g)
        np.subtract(0.3, state.q, out=tau)
        np.multiply(tau, 20.0, out=tau)
        np.add(tau, g, out=tau)
        return tau
    return cb


def test_nan_sample_from_the_arm_process_gives_safe_torque_and_the_arm_never_sees_nan():
    import functools

    drv = ShmDriver(functools.partial(make_joint_arm, nan_from_seq=200), 2, 2,
                    ArmServerConfig(period_s=1e-3, max_missed_commands=1000))
    arm = make_joint_arm()
    wd = Watchdog(2, 2, WatchdogConfig(torque_limit=50.0, stale_cycles=1000,
                                       max_consecutive_misses=0, stop_category=0))
    applied = []
    with drv:
        loop = ControlLoop(drv, 1e-3, watchdog=wd, realtime=RealtimeConfig(freeze_gc=False))
        inner = _pd_callback(arm, np.zeros(2), np.zeros(2))

        def cb(state, period):
            applied.append(drv.tau_applied.copy())
            return inner(state, period)

        res = loop.run(cb, max_cycles=600)
        time.sleep(0.01)
        drv.read(loop.state)
        applied.append(drv.tau_applied.copy())
    assert res.faults and res.faults[0].reason is FaultReason.NONFINITE_STATE
    assert "q[0]" in res.faults[0].detail
    assert np.all(np.isfinite(np.array(applied)))
    # After the fault the arm receives the stop's torque (category 0, no brakes: zero).
    assert np.all(np.abs(applied[-1]) <= 50.0)


def test_stalled_arm_process_is_detected_as_stale_samples():
    import os
    import signal

    drv = ShmDriver(make_joint_arm, 2, 2, ArmServerConfig(period_s=1e-3))
    arm = make_joint_arm()
    # 100 cycles: well beyond what preemption on a noisy machine gives, so the stop is the cause.
    wd = Watchdog(2, 2, WatchdogConfig(torque_limit=50.0, stale_cycles=100,
                                       max_consecutive_misses=0, stop_category=0))
    with drv:
        loop = ControlLoop(drv, 1e-3, watchdog=wd, realtime=RealtimeConfig(freeze_gc=False),
                           fault_hold_cycles=10)
        inner = _pd_callback(arm, np.zeros(2), np.zeros(2))

        def cb(state, period):
            if loop.cycle == 200:
                os.kill(drv.process.pid, signal.SIGSTOP)
            return inner(state, period)

        try:
            res = loop.run(cb, max_cycles=5000)
        finally:
            os.kill(drv.process.pid, signal.SIGCONT)
    assert res.stop_reason == "fault"
    f = res.faults[0]
    assert f.reason is FaultReason.STALE_STATE and "for 100 cycles" in f.detail, res.faults
    assert f.cycle >= 299


def _inject_command(block_name, nq, nv, seq, tau, flags=0):
    """Another writer on the command block (as another process of the same user could be)."""
    from rt.shm_driver import C_ARRAYS, C_FLAGS, C_SEQ, _Layout

    block = SharedBlock(name=block_name)
    lay = _Layout(block.buf, nq, nv)
    payload = lay.command.begin_write()
    payload[C_SEQ] = seq
    payload[C_FLAGS] = flags
    payload[C_ARRAYS:] = tau
    lay.command.end_write()
    lay.release()
    block.close()


def _applied_command(block_name, nq, nv):
    """The command sequence number the arm server last reported as applied."""
    from rt.shm_driver import S_CMD_SEQ, _Layout, state_size

    block = SharedBlock(name=block_name)
    lay = _Layout(block.buf, nq, nv)
    sample = np.zeros(state_size(nq, nv))
    while lay.state.read(sample) < 0:
        pass
    lay.release()
    block.close()
    return int(sample[S_CMD_SEQ])


@pytest.mark.parametrize("replay", [False, True], ids=["new_seq", "same_seq"])
def test_a_command_this_driver_did_not_write_is_a_latched_fault(replay):
    """A forged command (a newer number, or ours with another torque) that the arm applied is
    seen in the echo of the next sample and latched.

    The arm process is held (SIGSTOP) around the forgery, so that the order is fixed rather than
    left to the scheduler: our write of cycle N is still unread when the forgery replaces it, the
    arm applies the forgery and publishes it, and it is held again until our next read, so that
    our own write of cycle N+1 does not hide it."""
    import os
    import signal

    drv = ShmDriver(make_joint_arm, 2, 2, ArmServerConfig(period_s=1e-3,
                                                          max_missed_commands=1000))
    wd = Watchdog(2, 2, WatchdogConfig(torque_limit=50.0, stale_cycles=1000,
                                       max_consecutive_misses=0, stop_category=0))
    tau = np.zeros(2)
    injected = []
    phase = ["run"]
    with drv:
        pid = drv.process.pid
        loop = ControlLoop(drv, 1e-3, watchdog=wd, realtime=RealtimeConfig(freeze_gc=False))

        def cb(state, period):
            if loop.cycle < 100 or wd.faulted:
                return tau
            if phase[0] == "run":  # hold the arm: our write of this cycle stays unread
                os.kill(pid, signal.SIGSTOP)
                phase[0] = "forge"
            elif phase[0] == "forge":
                seq = drv._cmd_seq if replay else drv._cmd_seq + 1000
                _inject_command(drv._block.name, 2, 2, seq, np.full(2, 40.0))
                injected.append(seq)
                os.kill(pid, signal.SIGCONT)
                t_end = time.monotonic() + 5.0
                while _applied_command(drv._block.name, 2, 2) < seq:
                    assert time.monotonic() < t_end, "the arm did not apply the forgery in 5 s"
                    time.sleep(1e-4)
                os.kill(pid, signal.SIGSTOP)  # until our next read has seen the echo
                phase[0] = "release"
            else:  # the read of this cycle has seen it; if not (a race), try again
                os.kill(pid, signal.SIGCONT)
                phase[0] = "run"
            return tau

        try:
            res = loop.run(cb, max_cycles=600)
        finally:
            os.kill(pid, signal.SIGCONT)
    assert injected, "nothing was injected"
    f = res.faults[0]
    assert f.reason is FaultReason.DRIVER_FAULT and "COMMAND_MISMATCH" in f.detail, res.faults
    assert "another writer on the command block" in drv.mismatch
    assert len(injected) <= 3, f"the echo missed {len(injected) - 1} forgeries"
