"""Shared pieces of the benchmarks: law parameters, input sequences, timing statistics.

Every implementation timed by ``impedance bench`` (ours, the C++ floor, the lean Pinocchio-Python
and MuJoCo baselines and their first attempts, :mod:`bench.baselines`) runs the same per-cycle
law (SPEC §2, eqs. 2-6) with the same parameters (:class:`LawParams`) on the same input sequence
(:class:`InputSequence`), so that their times can be compared and their torques cross-checked.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

#: Default control period [s] (1 kHz).
DEFAULT_DT = 1e-3
#: Target impedance used by the benchmarks: translational inertia [kg], rotational [kg·m²].
BENCH_INERTIA_KG = 2.0
BENCH_INERTIA_ROT = 0.05
BENCH_FREQUENCY_HZ = 1.0
BENCH_DAMPING_RATIO = 0.4


@dataclass
class LawParams:
    """Everything the per-cycle law needs besides the model, as plain arrays.

    Read from an :class:`controller.ImpedanceController` by :func:`params_from_controller`, so
    that every baseline runs the controller's exact gains.

    Attributes:
        rows: Task rows in the 6-D ``LOCAL_WORLD_ALIGNED`` spatial vector (0-2 linear x, y, z;
            3-5 angular), shape (m,).
        pose: True when the task includes orientation (rows 3-5, error by the SO(3) log map).
        frame_id: Control-point frame id.
        sensor_frame_id: Force-sensor frame id (the wrench is expressed in this frame).
        inertia: M_o per task row [kg] (or [kg·m²]).
        damping: B_o per task row [N·s/m].
        stiffness: K_o per task row [N/m].
        kp: K_p per task row [N/m].
        kv: K_v per task row [N·s/m].
        ki: K_i per task row [N/(m·s)].
        integral_clamp: Anti-windup bound on each component of ∫e dt [m·s] (inf: none).
        tau_limit: Torque limit per joint [N·m], shape (nv,).
        dt: Control period [s].
        acc_cutoff_hz: Cut-off of the low-pass filter on the velocity difference [Hz]:
            ``a ← a + α (Δv/dt − a)``, ``α = 1 − exp(−2π f dt)``.
        max_dt: Longest period integrated in one step [s].
    """

    rows: np.ndarray
    pose: bool
    frame_id: int
    sensor_frame_id: int
    inertia: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray
    kp: np.ndarray
    kv: np.ndarray
    ki: np.ndarray
    integral_clamp: np.ndarray
    tau_limit: np.ndarray
    dt: float = DEFAULT_DT
    acc_cutoff_hz: float = 40.0
    max_dt: float = 0.02

    @property
    def m(self) -> int:
        """Task dimension."""
        return int(len(self.rows))


def make_controller(robot: Any, task_spec: str = "auto", mode: str = "pid", **kwargs: Any) -> Any:
    """Our controller on ``robot`` with the benchmarks' target impedance (SPEC §3 design).

    Args:
        robot: A :class:`controller.Robot`.
        task_spec: ``"xyz"``, ``"xz"``, ``"pose"`` ..., or ``"auto"``: pose for arms with 6 or
            more joints, ``xz`` for 2 joints, ``xyz`` otherwise.
        mode: Compensator mode.
        **kwargs: Passed on to :class:`controller.ImpedanceController` (e.g. ``torque_limit``).

    Returns:
        An :class:`controller.ImpedanceController` (not reset).
    """
    from controller import CompensatorGains, ImpedanceController, TargetImpedance, TaskSpace

    if task_spec == "auto":
        task_spec = "pose" if robot.nv >= 6 else ("xz" if robot.nv == 2 else "xyz")
    task = TaskSpace.parse(task_spec)
    inertia = [BENCH_INERTIA_KG] * task.n_position + [BENCH_INERTIA_ROT] * (3 * task.orientation)
    imp = TargetImpedance.from_frequency(
        inertia=inertia, frequency_hz=BENCH_FREQUENCY_HZ, damping_ratio=BENCH_DAMPING_RATIO
    )
    comp = CompensatorGains.design(imp, frequency_hz=2.0, damping_ratio=0.7)
    return ImpedanceController(robot, task, imp, comp, mode=mode, **kwargs)


def params_from_controller(ctrl: Any, dt: float = DEFAULT_DT) -> LawParams:
    """The law parameters an :class:`controller.ImpedanceController` runs with.

    Args:
        ctrl: The controller.
        dt: Control period [s].

    Returns:
        The parameters.
    """
    kp, kv, ki = (np.asarray(g, dtype=float).copy() for g in ctrl.compensator.for_mode(ctrl.mode))
    clamp = ctrl.compensator.integral_bound(ctrl.mode)
    imp = ctrl.impedance
    return LawParams(
        rows=np.asarray(ctrl.task.rows, dtype=int),
        pose=bool(ctrl.task.orientation),
        frame_id=int(ctrl.frame_id),
        sensor_frame_id=int(ctrl.sensor_frame_id),
        inertia=np.asarray(imp.inertia, dtype=float).copy(),
        damping=np.asarray(imp.damping, dtype=float).copy(),
        stiffness=np.asarray(imp.stiffness, dtype=float).copy(),
        kp=kp, kv=kv, ki=ki, integral_clamp=clamp,
        tau_limit=np.asarray(ctrl.torque_limit, dtype=float).copy(),
        dt=dt,
        acc_cutoff_hz=float(ctrl.acceleration_filter_hz),
        max_dt=float(ctrl.max_dt),
    )


@dataclass
class InputSequence:
    """A periodic, smooth sequence of measurements fed to every implementation.

    Attributes:
        q: Joint positions, shape (n, nq) [rad].
        v: Joint velocities, shape (n, nv) [rad/s].
        wrench: Wrench acting on the arm in the sensor frame, shape (n, 6) [N, N·m].
        dt: Sample period [s].
    """

    q: np.ndarray
    v: np.ndarray
    wrench: np.ndarray
    dt: float

    def __len__(self) -> int:
        return int(self.q.shape[0])


def make_inputs(
    model: pin.Model,
    q_home: np.ndarray,
    n: int = 2000,
    dt: float = DEFAULT_DT,
    amplitude_rad: float = 0.05,
    force_n: float = 5.0,
    seed: int = 0,
) -> InputSequence:
    """Build one period of a smooth joint motion about ``q_home`` with a varying wrench.

    The motion is ``q(t) = q_home ⊕ A sin(2π t / T + φ_j)`` with ``T = n dt``, so cycling through
    the samples is continuous at the wrap-around. A small seeded noise is added to v, as a
    measured velocity would have.

    Args:
        model: The robot model.
        q_home: Centre configuration (nq,).
        n: Number of samples (one period).
        dt: Sample period [s].
        amplitude_rad: Joint amplitude [rad].
        force_n: Force amplitude [N] (moment amplitude is a tenth of it [N·m]).
        seed: Seed for the phases and the velocity noise.

    Returns:
        The sequence.
    """
    rng = np.random.default_rng(seed)
    period = n * dt
    w = 2.0 * math.pi / period
    t = np.arange(n) * dt
    phase = rng.uniform(0.0, 2.0 * math.pi, model.nv)
    dq = amplitude_rad * np.sin(w * t[:, None] + phase[None, :])
    v = amplitude_rad * w * np.cos(w * t[:, None] + phase[None, :])
    v = v + rng.normal(0.0, 1e-3, v.shape)  # [rad/s] measurement noise
    q = np.stack([pin.integrate(model, q_home, dq[k]) for k in range(n)])
    wph = rng.uniform(0.0, 2.0 * math.pi, 6)
    amp = np.array([force_n] * 3 + [0.1 * force_n] * 3)
    wrench = amp[None, :] * np.sin(w * t[:, None] + wph[None, :])
    return InputSequence(q=q, v=v, wrench=wrench, dt=dt)


def percentiles_us(samples_ns: np.ndarray) -> dict[str, float]:
    """Summarise per-cycle durations.

    Args:
        samples_ns: Durations [ns].

    Returns:
        ``{"n", "p50", "p99", "p99_9", "max", "mean"}`` in µs (n is a count).
    """
    s = np.asarray(samples_ns, dtype=float) * 1e-3
    p50, p99, p999 = np.percentile(s, [50.0, 99.0, 99.9])
    return {
        "n": int(s.size),
        "p50": float(p50),
        "p99": float(p99),
        "p99_9": float(p999),
        "max": float(s.max()),
        "mean": float(s.mean()),
    }


def stepper(law: Any, inputs: InputSequence) -> Callable[[int], Any]:
    """One control cycle of ``law`` on input sample ``k``, as a function of ``k``.

    Args:
        law: Anything with ``update(q, v, wrench, dt)`` (our controller or a baseline).
        inputs: The input sequence.

    Returns:
        ``step(k)``: ``law.update`` on sample ``k`` with the sequence's period.
    """
    q, v, w, dt = inputs.q, inputs.v, inputs.wrench, inputs.dt
    update = law.update

    def step(k: int) -> Any:
        return update(q[k], v[k], w[k], dt)

    return step


@contextmanager
def gc_paused() -> Iterator[None]:
    """Disable the garbage collector in the block (as the rt loop runs), then restore its state.

    Yields:
        Nothing; on exit the collector is re-enabled only if it was enabled on entry.
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


#: The least time every timed block warms up for [s], whatever its warm-up count: a core that
#: has idled (a sleep, a wait on a subprocess such as the C++ floor's) runs the next few
#: milliseconds of work up to 40 % slower on this VM (measured on artra3's native cycle: 1.6-1.8
#: against 1.2 µs p50 in the first 1-4 ms after a 30 ms sleep or a /bin/true; the same after a
#: 20 ms busy warm-up), so a fixed count of cycles warmed the fast implementations (200 of ours:
#: 0.25 ms) far less than the slow ones (200 of a Python baseline: 6 ms).
WARMUP_S = 0.025


def _warm(call: Callable[[int], Any], warmup: int, warmup_s: float) -> int:
    """Run ``call(k)`` for ``k = 0, 1, ...`` until at least ``warmup`` calls and ``warmup_s``
    seconds are done; return the calls made."""
    end = time.perf_counter_ns() + round(warmup_s * 1e9)
    k = 0
    while k < warmup or time.perf_counter_ns() < end:
        call(k)
        k += 1
    return k


def time_cycles(
    step: Callable[[int], Any], n_samples: int, warmup: int, cycles: int,
    warmup_s: float = WARMUP_S,
) -> np.ndarray:
    """Time ``step(k)`` for ``cycles`` calls after ``warmup`` untimed calls.

    Args:
        step: One control cycle on input sample ``k % n_samples``.
        n_samples: Length of the input sequence.
        warmup: Untimed calls first (at least; they go on until ``warmup_s`` has passed).
        cycles: Timed calls.
        warmup_s: The least warm-up time [s].

    Returns:
        Per-call durations [ns], shape (cycles,).
    """
    clock = time.perf_counter_ns
    k = _warm(lambda k: step(k % n_samples), warmup, warmup_s)
    out = np.empty(cycles, dtype=np.int64)
    for i in range(cycles):
        s = k % n_samples
        t0 = clock()
        step(s)
        out[i] = clock() - t0
        k += 1
    return out


def time_rows(law: Any, inputs: InputSequence, warmup: int, cycles: int,
              warmup_s: float = WARMUP_S) -> np.ndarray:
    """Time ``law.update`` alone on the pre-split rows: ``cycles`` calls after ``warmup``
    (at least; the warm-up goes on until ``warmup_s`` [s] has passed).

    The arguments are fetched before the first clock read, so the interval holds the call and
    one ``perf_counter_ns`` (as the C++ floor's holds ``law.update`` and one
    ``steady_clock::now``): no closure frame, no indexing.

    Returns:
        Per-call durations [ns], shape (cycles,).
    """
    q, v, w, dt = list(inputs.q), list(inputs.v), list(inputs.wrench), inputs.dt
    n = len(q)
    update = law.update
    clock = time.perf_counter_ns
    k = _warm(lambda k: update(q[k % n], v[k % n], w[k % n], dt), warmup, warmup_s)
    out = np.empty(cycles, dtype=np.int64)
    for i in range(cycles):
        s = k % n
        a, b, c = q[s], v[s], w[s]
        t0 = clock()
        update(a, b, c, dt)
        out[i] = clock() - t0
        k += 1
    return out



def clock_overhead_ns(samples: int = 10000) -> float:
    """The median of empty ``perf_counter_ns`` intervals [ns]: what every interval timed from
    Python holds beyond the call (the C++ floor reports its own ``steady_clock``'s)."""
    clock = time.perf_counter_ns
    out = np.empty(samples, dtype=np.int64)
    for i in range(samples):
        t0 = clock()
        out[i] = clock() - t0
    return float(np.median(out))


@dataclass
class Skipped:
    """A benchmark part that could not run, with the reason and how to fix it."""

    reason: str
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """JSON form: ``{"skipped": reason, ...}``."""
        return {"skipped": self.reason, **self.extra}
