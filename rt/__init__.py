"""Real-time loop, motor-driver link, watchdog and the simulated torque-controlled arm.

Modules (imported explicitly; this package imports nothing on its own):

- :mod:`rt.clock` — monotonic clock, ``clock_nanosleep(TIMER_ABSTIME)`` with a busy-wait tail,
  and :class:`rt.clock.FakeClock` for exact schedule tests.
- :mod:`rt.loop` — :class:`rt.loop.ControlLoop` (``run(callback)`` and ``read_once`` /
  ``write_once``), :class:`rt.loop.Torques`, the overrun policies.
- :mod:`rt.timing` — preallocated per-cycle timing records, summary, JSON / ``.npz`` export.
- :mod:`rt.realtime` — ``SCHED_FIFO``, affinity, ``mlockall``, timer slack, gc freeze; each
  reports whether it took effect.
- :mod:`rt.driver` — the driver interface, :class:`rt.driver.RobotState` and the in-process
  :class:`rt.driver.LockstepDriver`.
- :mod:`rt.shm` / :mod:`rt.shm_driver` — the seqlock shared-memory channel and
  :class:`rt.shm_driver.ShmDriver`, the simulated arm in its own process.
- :mod:`rt.watchdog` — fault detection and the declared stop (IEC 60204-1 categories).
- :mod:`rt.sim` — the simulated geared arm; :mod:`rt.testing` — test doubles.
"""
