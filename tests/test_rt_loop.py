"""The fixed-period loop, checked exactly with fake clocks (no real-time assertions)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rt.clock import FakeClock, MonotonicClock
from rt.errors import LoopAbortedError, RtConfigError
from rt.loop import ControlLoop, OverrunPolicy, PeriodicSchedule, Torques
from rt.realtime import RealtimeConfig
from rt.testing import FakeDriver, JitterClock
from rt.timing import TimingRecorder
from rt.watchdog import FaultReason, Watchdog, WatchdogConfig

PERIOD_NS = 1_000_000  # [ns] 1 kHz
NO_RT = RealtimeConfig(freeze_gc=False)


def make_loop(clock, *, policy="skip", capacity=10_000, watchdog=None, driver=None, **kw):
    driver = driver or FakeDriver(keep=False)
    return ControlLoop(driver, PERIOD_NS / 1e9, clock=clock, overrun_policy=policy,
                       realtime=NO_RT, record_capacity=capacity, watchdog=watchdog, **kw)


def test_deadline_k_is_exactly_t0_plus_k_periods_over_a_million_cycles_with_jitter():
    n = 1_000_000
    rng = np.random.default_rng(0)
    # Wake-up latencies up to 300 µs and work up to 400 µs: never a miss, always late wake-ups,
    # so a loop that scheduled from its wake-up time would drift by their sum (~hundreds of s).
    lat = rng.integers(0, 300_000, size=4096)
    work = rng.integers(0, 400_000, size=4096)
    clock = JitterClock(lat, start_ns=123_456_789)
    loop = make_loop(clock, capacity=n)
    k = [0]

    def cb(state, period):
        clock.advance(int(work[k[0] % 4096]))
        k[0] += 1
        return np.zeros(2)

    res = loop.run(cb, max_cycles=n)
    assert res.cycles == n and res.stop_reason == "max_cycles"
    t0 = 123_456_789
    deadlines = loop.recorder.arrays()["deadline_ns"]
    np.testing.assert_array_equal(deadlines, t0 + PERIOD_NS * np.arange(n, dtype=np.int64))
    assert loop.recorder.misses == 0 and loop.recorder.skipped_periods == 0
    # The recorded latency is exactly the injected one.
    lat_rec = loop.recorder.arrays()["wake_latency_ns"]
    np.testing.assert_array_equal(lat_rec[1:4097], lat[np.arange(1, 4097) % 4096])


def test_measured_period_is_time_between_wake_ups_and_zero_on_first_cycle():
    lat = np.array([0, 50_000, 10_000, 300_000, 0, 0, 120_000])
    clock = JitterClock(lat)
    loop = make_loop(clock)
    periods: list[float] = []
    wakes: list[int] = []

    def cb(state, period):
        periods.append(period)
        wakes.append(clock.t_ns)
        return np.zeros(2)

    loop.run(cb, max_cycles=30)
    assert periods[0] == 0.0
    expected = np.diff(np.array(wakes)) / 1e9
    np.testing.assert_allclose(periods[1:], expected, rtol=0, atol=1e-15)
    # With latency l_k the measured period is T + l_k - l_(k-1).
    lk = lat[np.arange(30) % len(lat)]
    np.testing.assert_allclose(periods[1:], (PERIOD_NS + lk[1:] - lk[:-1]) / 1e9, atol=1e-15)


def test_skip_policy_jumps_to_next_whole_period_and_counts_skips():
    clock = FakeClock(0)
    loop = make_loop(clock, policy="skip")
    starts: list[int] = []

    def cb(state, period):
        starts.append(clock.t_ns)
        if len(starts) == 3:
            clock.advance(2_500_000)  # overrun: ends at 2 ms + 2.5 ms = 4.5 ms
        return np.zeros(2)

    loop.run(cb, max_cycles=6)
    # Cycles at 0, 1, 2 ms; the third ends at 4.5 ms; deadlines 3 and 4 ms are skipped;
    # the next cycle starts at 5 ms, on the grid.
    assert starts == [0, 1_000_000, 2_000_000, 5_000_000, 6_000_000, 7_000_000]
    assert loop.recorder.misses == 1
    assert loop.recorder.skipped_periods == 2
    assert loop.recorder.arrays()["slack_ns"][2] == 3_000_000 - 4_500_000


def test_catch_up_policy_keeps_every_deadline_and_runs_late_cycles_back_to_back():
    clock = FakeClock(0)
    loop = make_loop(clock, policy="catch_up")
    starts: list[int] = []
    periods: list[float] = []

    def cb(state, period):
        starts.append(clock.t_ns)
        periods.append(period)
        if len(starts) == 3:
            clock.advance(2_500_000)
        return np.zeros(2)

    loop.run(cb, max_cycles=7)
    # Deadlines 3 and 4 ms have passed at 4.5 ms: those cycles run at once, then on time.
    assert starts == [0, 1_000_000, 2_000_000, 4_500_000, 4_500_000, 5_000_000, 6_000_000]
    np.testing.assert_array_equal(loop.recorder.arrays()["deadline_ns"],
                                  PERIOD_NS * np.arange(7))
    assert loop.recorder.skipped_periods == 0
    assert loop.recorder.misses == 2  # cycle 2 (ended 4.5 > 3 ms) and cycle 3 (4.5 > 4 ms)
    assert periods[3] == pytest.approx(2.5e-3) and periods[4] == 0.0


def test_cycle_ending_exactly_on_next_deadline_is_not_a_miss():
    clock = FakeClock(0)
    loop = make_loop(clock)

    def cb(state, period):
        clock.advance(PERIOD_NS)
        return np.zeros(2)

    loop.run(cb, max_cycles=10)
    assert loop.recorder.misses == 0 and loop.recorder.skipped_periods == 0


@settings(max_examples=60, deadline=None)
@given(work=st.lists(st.integers(0, 5_000_000), min_size=1, max_size=40),
       policy=st.sampled_from(["skip", "catch_up"]))
def test_every_deadline_is_on_the_grid_and_never_earlier_than_work_allows(work, policy):
    clock = FakeClock(7)
    loop = make_loop(clock, policy=policy)
    it = iter(work)

    def cb(state, period):
        clock.advance(next(it))
        return np.zeros(2)

    loop.run(cb, max_cycles=len(work))
    arr = loop.recorder.arrays()
    d = arr["deadline_ns"] - 7
    assert np.all(d % PERIOD_NS == 0)
    assert np.all(np.diff(d) >= PERIOD_NS)
    if policy == "catch_up":
        np.testing.assert_array_equal(d, PERIOD_NS * np.arange(len(work)))
    else:
        # SKIP never starts a cycle late by a whole period: latency < period.
        assert np.all(arr["wake_latency_ns"] < PERIOD_NS)
    assert loop.recorder.misses == int(np.sum(np.array(work) > PERIOD_NS)) or policy == "catch_up"


def test_schedule_advance_alone_matches_grid():
    s = PeriodicSchedule(3, "skip")
    s.start(10)
    assert s.deadline_ns == 10 and s.next_deadline_ns == 13
    assert s.advance(13) == 0 and s.deadline_ns == 13
    assert s.advance(17) == 1 and s.deadline_ns == 19  # 16 < 17 -> 19
    assert s.advance(22) == 0 and s.deadline_ns == 22


def test_motion_finished_ends_the_loop_after_writing_that_command():
    driver = FakeDriver()
    loop = make_loop(FakeClock(), driver=driver)
    cmd = Torques(2)

    def cb(state, period):
        cmd.tau[:] = state.seq
        cmd.motion_finished = state.seq == 5
        return cmd

    res = loop.run(cb, max_cycles=100)
    assert res.stop_reason == "motion_finished" and res.cycles == 5
    np.testing.assert_array_equal(driver.written[-1], [5.0, 5.0])


def test_stop_from_callback_and_duration_limit():
    loop = make_loop(FakeClock())
    res = loop.run(lambda s, p: (loop.stop() if s.seq == 3 else None) or np.zeros(2),
                   max_cycles=100)
    assert res.stop_reason == "stopped" and res.cycles == 3
    loop2 = make_loop(FakeClock())
    assert loop2.run(lambda s, p: np.zeros(2), duration_s=0.25).cycles == 250


def test_callback_exception_becomes_fault_and_safe_torque():
    driver = FakeDriver()
    wd = Watchdog(2, 2, WatchdogConfig(torque_limit=10.0, stop_category=0))
    loop = make_loop(FakeClock(), driver=driver, watchdog=wd, fault_hold_cycles=3)
    calls = [0]

    def cb(state, period):
        calls[0] += 1
        if state.seq == 4:
            raise ValueError("boom")
        return np.full(2, 1.0)

    res = loop.run(cb, max_cycles=100)
    assert res.stop_reason == "fault"
    assert res.faults[0].reason is FaultReason.CALLBACK_ERROR and "boom" in res.faults[0].detail
    assert calls[0] == 4  # never called again after the fault
    np.testing.assert_array_equal(driver.written[3:], np.zeros((len(driver.written) - 3, 2)))
    assert res.cycles == 4 + 3


def test_raise_on_fault_carries_faults_and_timing():
    driver = FakeDriver()
    wd = Watchdog(2, 2, WatchdogConfig(torque_limit=1.0, stop_category=0))
    loop = make_loop(FakeClock(), driver=driver, watchdog=wd, raise_on_fault=True,
                     fault_hold_cycles=0)
    with pytest.raises(LoopAbortedError) as ei:
        loop.run(lambda s, p: np.full(2, 5.0), max_cycles=10)
    assert ei.value.faults[0].reason is FaultReason.TORQUE_LIMIT
    assert ei.value.timing["cycles"] == 1


def test_repeated_deadline_misses_fault():
    clock = FakeClock()
    wd = Watchdog(2, 2, WatchdogConfig(torque_limit=10.0, stop_category=0,
                                       max_consecutive_misses=3))
    loop = make_loop(clock, watchdog=wd)

    def cb(state, period):
        clock.advance(int(1.5 * PERIOD_NS) if state.seq >= 5 else 0)
        return np.zeros(2)

    res = loop.run(cb, max_cycles=20)
    assert [f.reason for f in res.faults] == [FaultReason.DEADLINE_MISSES]
    assert res.faults[0].cycle == 6  # misses at cycles 4, 5, 6 (0-based), fault on the third


def test_external_loop_read_once_write_once_counts_cycles():
    driver = FakeDriver()
    loop = make_loop(FakeClock(), driver=driver)
    for k in range(5):
        st_ = loop.read_once()
        assert loop.state_ok and st_.seq == k + 1
        out = loop.write_once(np.full(2, float(k)))
        np.testing.assert_array_equal(out, [k, k])
    assert loop.cycle == 5 and driver.writes == 5


def test_invalid_parameters_name_the_value():
    with pytest.raises(RtConfigError, match="period_s"):
        ControlLoop(FakeDriver(), -1.0)
    with pytest.raises(RtConfigError, match="overrun_policy.*'sometimes'"):
        ControlLoop(FakeDriver(), 1e-3, overrun_policy="sometimes")
    with pytest.raises(RtConfigError, match="busy_wait_s"):
        MonotonicClock(busy_wait_s=-1)
    loop = make_loop(FakeClock())
    with pytest.raises(RtConfigError, match="max_cycles"):
        loop.run(lambda s, p: np.zeros(2), max_cycles=0)
    assert OverrunPolicy("catch_up") is OverrunPolicy.CATCH_UP


class _FakeOsTime:
    """Stands in for the ``time`` module inside :mod:`rt.clock`: a monotonic clock that moves
    ``read_cost_ns`` per read, and sleeps (``time.sleep`` and a ``clock_nanosleep`` lookalike)
    that wake ``wake_ns`` after the time asked for. With a wake-up error smaller than the
    busy-wait tail, only the spin can bring the return time onto the deadline."""

    def __init__(self, start_ns: int, read_cost_ns: int, wake_ns: int) -> None:
        self.t_ns, self.read_cost_ns, self.wake_ns = start_ns, read_cost_ns, wake_ns
        self.sleep_targets: list[int] = []
        self.reads = 0

    def monotonic_ns(self) -> int:
        t = self.t_ns
        self.t_ns += self.read_cost_ns
        self.reads += 1
        return t

    def sleep(self, seconds: float) -> None:
        target = self.t_ns + round(seconds * 1e9)
        self.sleep_targets.append(target)
        self.t_ns = max(self.t_ns, target + self.wake_ns)

    def clock_nanosleep(self, clock_id, flags, ts_ptr, remain) -> int:
        assert flags == 1  # TIMER_ABSTIME
        ts = ts_ptr.contents
        target = ts.tv_sec * 1_000_000_000 + ts.tv_nsec
        self.sleep_targets.append(target)
        self.t_ns = max(self.t_ns, target + self.wake_ns)
        return 0


BUSY_NS = 50_000  # [ns] the busy-wait tail
READ_NS = 300  # [ns] cost of one clock read


def _monotonic_clock_on_fake_time(monkeypatch, backend: str, wake_ns: int):
    import rt.clock

    fake = _FakeOsTime(7_000_000_123, READ_NS, wake_ns)
    monkeypatch.setattr(rt.clock, "time", fake)
    clock = MonotonicClock(busy_wait_s=BUSY_NS / 1e9, use_clock_nanosleep=backend == "nanosleep")
    if backend == "nanosleep":
        clock._fn = fake.clock_nanosleep
    return clock, fake


@pytest.mark.parametrize("backend", ["nanosleep", "time.sleep"])
@pytest.mark.parametrize("wake_ns", [-20_000, 0, 5_000, 30_000])  # early, exact, late [ns]
def test_busy_wait_tail_spins_from_an_inexact_wake_up_onto_the_deadline(monkeypatch, backend,
                                                                        wake_ns):
    """The OS sleep is asked for deadline − tail and wakes ``wake_ns`` off it (inside the tail);
    the spin then returns within one clock read after the deadline, never before it. Without
    the spin it would return 20 to 70 µs early."""
    clock, fake = _monotonic_clock_on_fake_time(monkeypatch, backend, wake_ns)
    for k in range(1, 6):
        deadline = 7_000_000_000 + k * 1_000_000
        reads = fake.reads
        clock.sleep_until_ns(deadline)
        reads = fake.reads - reads
        # the OS is asked for deadline − tail (time.sleep: computed one clock read earlier)
        assert 0 <= fake.sleep_targets[-1] - (deadline - BUSY_NS) <= READ_NS
        woke = clock.now_ns()  # what a loop reads as its wake-up, one read after the spin's last
        assert deadline <= woke <= deadline + 2 * READ_NS
        spins = (deadline - (deadline - BUSY_NS + wake_ns)) // READ_NS
        assert reads >= spins  # it did spin: 60 to 230 clock reads


def test_busy_wait_puts_every_recorded_wake_up_of_the_loop_on_its_deadline(monkeypatch):
    """Through the loop: the OS sleep wakes 30 µs before the deadline (20 µs after the start of
    the 50 µs tail); the recorded wake latency is nevertheless within two clock reads after the
    deadline (the spin's last read, then the loop's), never before it, every cycle."""
    clock, _ = _monotonic_clock_on_fake_time(monkeypatch, "nanosleep", 20_000)
    loop = ControlLoop(FakeDriver(keep=False), PERIOD_NS / 1e9, clock=clock, realtime=NO_RT,
                       record_capacity=100)
    loop.run(lambda s, p: np.zeros(2), max_cycles=50)
    lat = loop.recorder.arrays()["wake_latency_ns"]
    assert len(lat) == 50 and np.all(lat >= 0)
    # (cycle 0's deadline is the start time itself, already a few reads in the past)
    assert np.all(lat[1:] <= 2 * READ_NS), lat


def test_real_clock_loop_runs_and_records_without_timing_assertions():
    driver = FakeDriver()
    loop = ControlLoop(driver, 1e-3, clock=MonotonicClock(busy_wait_s=50e-6), realtime=NO_RT,
                       recorder=TimingRecorder(100, 1e-3))
    res = loop.run(lambda s, p: np.zeros(2), max_cycles=50)
    assert res.cycles == 50 and driver.writes == 50
    arr = loop.recorder.arrays()
    assert np.all(arr["wake_latency_ns"] >= 0)
    assert np.all(np.diff(arr["deadline_ns"]) % 1_000_000 == 0)


def test_start_ns_puts_deadline_zero_there_and_accepts_a_function_of_now():
    clock = FakeClock(1_000)
    loop = make_loop(clock)
    loop.run(lambda s, p: np.zeros(2), max_cycles=3, start_ns=5_500_000)
    np.testing.assert_array_equal(loop.recorder.arrays()["deadline_ns"],
                                  5_500_000 + PERIOD_NS * np.arange(3))
    loop2 = make_loop(clock)
    loop2.run(lambda s, p: np.zeros(2), max_cycles=2, start_ns=lambda now: now + 250)
    d = loop2.recorder.arrays()["deadline_ns"]
    assert d[1] - d[0] == PERIOD_NS and d[0] == 7_500_000 + 250
