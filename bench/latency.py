"""Per-cycle latency of one full control cycle: ours against lean baselines and the C++ floor.

Every implementation runs the same law with the controller's own parameters on the same input
sequence (:mod:`bench.common`); their torques are cross-checked against ours before timing
(``agreement``: max |τ − τ_ours| over the sequence [N·m]). The baselines are the lean ones of
:mod:`bench.baselines` (``lean_python``, ``lean_python_float``, ``lean_mujoco``,
``lean_mujoco_float``: what a rival writes in an afternoon), beside the first attempts that
carried avoidable work (``naive_first_attempt``, ``mujoco_first_attempt``). ``ours`` is
``ImpedanceController.update`` with the default backend (``auto``: the native cycle of
:mod:`controller.native` where it is built; ``ours_backend`` says which ran), ``ours_python``
the same controller on the Python law (the reference; where the native cycle is not built it
repeats ours's figures, ``same_as``). Every implementation reads its inputs from the same
pre-split rows (a list of 1-D arrays per input, as the C++ floor reads a vector per sample: no
numpy indexing inside the timed call), and the timed interval holds the call alone (the
arguments fetched before the first clock read: :func:`time_rows`). Python implementations are timed
in interleaved blocks (ours, lean, ..., ours, ...) so that a noisy neighbour slows all of them
alike: 20 blocks of 1 000 cycles, the order rotated by one every block, so that a load that
changes over seconds (a neighbour's test suite) falls on every implementation and no position in
the round is favoured; the C++ floor runs as a subprocess once per block (with its own warm-up
of 1 000 cycles, the process being new). Every block, the floor's too, warms up for at least
``WARMUP_S`` (25 ms): a core that has idled runs the next milliseconds slower, and a warm-up
counted in cycles alone warmed the fast implementations for a fraction of a millisecond. The
garbage collector is disabled while timing, as the rt loop does. Allocations per cycle are measured separately with ``tracemalloc``.
``python_pin_calls`` times only the Pinocchio calls of our cycle from Python (no law): the floor
of any Python implementation built on the same calls. ``ours_qp_allocation`` is our cycle with
the proxsuite QP torque allocation on (issue 6) under limits tight enough that about half the
cycles saturate (``qp_saturated_fraction``), beside ``ours_python_qp_allocation`` (the Python
law with the same QP) and ``ours_clip_tight`` (clipping under the same limits).
"""

from __future__ import annotations

import gc
import tracemalloc
from collections.abc import Callable
from typing import Any

import numpy as np

from bench import cpp_floor
from bench.baselines import (
    LeanFloatLaw,
    LeanFloatMujocoLaw,
    LeanMujocoLaw,
    LeanPinocchioLaw,
    MujocoLaw,
    NaivePinocchioLaw,
    mujoco_available,
)
from bench.common import (
    WARMUP_S,
    InputSequence,
    Skipped,
    clock_overhead_ns,
    gc_paused,
    make_controller,
    make_inputs,
    params_from_controller,
    percentiles_us,
    time_rows,
)

ROBOTS = ("artra3", "ur5", "panda")
STAT_KEYS = ("p50", "p99", "p99_9", "max")
#: What each key of ``implementations`` is (written into the report's ``config``).
LABELS = {
    "ours": "ImpedanceController.update, backend 'auto' (the native cycle where built: input "
            "checks, refusable cycle, read-only torque view, all in one C++ call)",
    "ours_python": "ImpedanceController.update, backend='python' (the reference law)",
    "lean_python": "lean Pinocchio-Python baseline: ours's four Pinocchio calls, in-place numpy, "
                   "no checks (bench.baselines.LeanPinocchioLaw)",
    "lean_python_float": "lean_python with the per-axis task arithmetic in Python floats "
                         "(LeanFloatLaw)",
    "lean_mujoco": "lean MuJoCo baseline: mj_kinematics, mj_comPos, mj_comVel, mj_rne, "
                   "mj_jacSite, mj_jacDot, in-place numpy (LeanMujocoLaw)",
    "lean_mujoco_float": "lean_mujoco with the per-axis task arithmetic in Python floats "
                         "(LeanFloatMujocoLaw)",
    "naive_first_attempt": "first attempt, avoidable work left in: computeAllTerms + triu, np.diag "
                           "gains every cycle, fresh arrays (NaivePinocchioLaw)",
    "mujoco_first_attempt": "first attempt on MuJoCo: mj_fwdPosition/Velocity, mj_fullM, vstack, "
                            "np.diag gains (MujocoLaw)",
    "cpp_floor": "the same law in C++ against Pinocchio (bench/cpp/law.cpp, g++ -O3)",
    "python_pin_calls": "ours's Pinocchio calls alone from Python, no law (not cross-checked)",
    "ours_qp_allocation": "ours with the proxsuite QP torque allocation under tight limits",
    "ours_python_qp_allocation": "ours_python with the same QP allocation",
    "ours_clip_tight": "ours with per-joint clipping under the same tight limits",
}
#: Untimed cycles of the C++ floor before each of its blocks (a new process each time).
CPP_WARMUP = 1000
#: The lean baselines, the reference of every ratio the docs quote.
LEAN_KEYS = ("lean_python", "lean_python_float", "lean_mujoco", "lean_mujoco_float")


class PinocchioCallsFloor:
    """Only the Pinocchio calls of our cycle, from Python, with no task-space maths.

    ``forwardKinematics(q, v, a)``, ``computeFrameJacobian``, ``getFrameClassicalAcceleration``,
    ``rnea`` (the calls ``controller/law.py`` makes): the floor of any Python
    implementation that makes these calls (binding overhead included). Not a control law: its
    output is rnea's torque, so it is timed but not cross-checked.

    Args:
        model: Pinocchio model.
        frame_id: Control-point frame id.
    """

    def __init__(self, model: Any, frame_id: int) -> None:
        import pinocchio as pin

        self.pin = pin
        self.model = model
        self.data = model.createData()
        self.fid = frame_id
        self.a = np.zeros(model.nv)
        self.lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

    def reset(self, q: np.ndarray, v: np.ndarray) -> None:
        """Nothing to reset (stateless)."""

    def update(self, q: np.ndarray, v: np.ndarray, wrench: np.ndarray, dt: float) -> np.ndarray:
        """The calls of one cycle; returns rnea's torque."""
        pin, model, data = self.pin, self.model, self.data
        pin.forwardKinematics(model, data, q, v, self.a)
        pin.computeFrameJacobian(model, data, q, self.fid, self.lwa)
        pin.getFrameClassicalAcceleration(model, data, self.fid, self.lwa)
        return pin.rnea(model, data, q, v, self.a)


def row_stepper(law: Any, inputs: InputSequence) -> Callable[[int], Any]:
    """``law.update`` on sample ``k`` of rows split beforehand (no numpy indexing per call).

    Args:
        law: Anything with ``update(q, v, wrench, dt)``.
        inputs: The input sequence.

    Returns:
        ``step(k)``.
    """
    q, v, w, dt = list(inputs.q), list(inputs.v), list(inputs.wrench), inputs.dt
    update = law.update

    def step(k: int) -> Any:
        return update(q[k], v[k], w[k], dt)

    return step


def _run_sequence(law: Any, inputs: InputSequence) -> np.ndarray:
    law.reset(inputs.q[0], inputs.v[0])
    out = np.empty((len(inputs), inputs.v.shape[1]))
    for k in range(len(inputs)):
        out[k] = law.update(inputs.q[k], inputs.v[k], inputs.wrench[k], 0.0 if k == 0 else inputs.dt)
    return out


def allocations_per_cycle(step: Callable[[int], Any], n_samples: int, cycles: int) -> dict[str, float]:
    """Python-heap allocations of ``step`` measured with ``tracemalloc``.

    Args:
        step: One cycle on sample ``k``.
        n_samples: Length of the input sequence.
        cycles: Cycles measured (after as many warm-up cycles).

    Two windows of ``cycles`` cycles each, under tracing from the first: what the first window
    retains and the second does not grow by is paid once (a cache or a lazily built object,
    e.g. the first call through a binding after tracing starts), not per cycle.

    Returns:
        ``one_time_bytes`` (retained once, whatever the number of cycles),
        ``retained_bytes_per_cycle`` (growth per cycle over the second window: 0 for a leak-free
        cycle, > 0 for a leak), ``peak_transient_bytes`` (largest excursion above the starting
        level: temporaries) and ``blocks_per_cycle`` (allocations still alive per cycle over
        both windows, from the snapshot difference).
    """
    for k in range(cycles):
        step(k % n_samples)
    # The readings go into an array made beforehand: a Python int kept from one reading to the
    # next would itself count as 32 retained bytes.
    marks = np.zeros(4, dtype=np.int64)  # traced bytes at start, after window 1, 2; peak
    was_tracing = tracemalloc.is_tracing()
    if not was_tracing:
        tracemalloc.start()
    try:
        gc.collect()
        snap0 = tracemalloc.take_snapshot()
        tracemalloc.reset_peak()
        marks[0] = tracemalloc.get_traced_memory()[0]
        for k in range(cycles):
            step(k % n_samples)
        marks[1] = tracemalloc.get_traced_memory()[0]
        for k in range(cycles):
            step(k % n_samples)
        marks[2:] = tracemalloc.get_traced_memory()
        snap1 = tracemalloc.take_snapshot()
    finally:
        if not was_tracing:
            tracemalloc.stop()
    diff = snap1.compare_to(snap0, "lineno")
    blocks = sum(max(0, d.count_diff) for d in diff if "tracemalloc" not in str(d.traceback))
    base, mid, cur, peak = (int(m) for m in marks)
    per_cycle = (cur - mid) / cycles
    return {
        "cycles": 2 * cycles,
        "one_time_bytes": float(max(0.0, (mid - base) - per_cycle * cycles)),
        "retained_bytes_per_cycle": per_cycle,
        "peak_transient_bytes": float(max(0, peak - base)),
        "blocks_per_cycle": blocks / (2 * cycles),
    }


def bench_robot(name: str, cycles: int, warmup: int, blocks: int, allow_build: bool,
                alloc_cycles: int, warmup_s: float = WARMUP_S) -> dict[str, Any]:
    """Latency of every implementation on one robot.

    Args:
        name: Robot short name (``load_robot``).
        cycles: Timed cycles per implementation (split over ``blocks``).
        warmup: Untimed cycles before each block of a Python implementation (every law has
            run the whole sequence once for the cross-check before).
        blocks: Interleaved blocks (the order rotated by one each block).
        allow_build: Build the C++ floor if it is not cached.
        alloc_cycles: Cycles for the tracemalloc measurement.
        warmup_s: The least warm-up time of every block [s], the C++ floor's too
            (:data:`bench.common.WARMUP_S`).

    Returns:
        The robot's section of the JSON report.
    """
    from controller import load_robot

    robot = load_robot(name)
    ctrl = make_controller(robot, backend="auto")  # ours: the native cycle where it is built
    py_ctrl = make_controller(robot, backend="python")  # the reference law
    params = params_from_controller(ctrl)
    inputs = make_inputs(robot.model, robot.q_home)
    laws: dict[str, Any] = {"ours": ctrl}
    if ctrl.backend != "python":
        laws["ours_python"] = py_ctrl
    laws["lean_python"] = LeanPinocchioLaw(robot.model, params)
    laws["lean_python_float"] = LeanFloatLaw(robot.model, params)
    skipped: dict[str, Skipped] = {}
    mj_reason = mujoco_available()
    mj_laws = {"lean_mujoco": LeanMujocoLaw, "lean_mujoco_float": LeanFloatMujocoLaw}
    for key, cls in mj_laws.items():
        if mj_reason is None:
            laws[key] = cls(robot.model, params)
        else:
            skipped[key] = Skipped(mj_reason)
    laws["naive_first_attempt"] = NaivePinocchioLaw(robot.model, params)
    if mj_reason is None:
        laws["mujoco_first_attempt"] = MujocoLaw(robot.model, params)
    else:
        skipped["mujoco_first_attempt"] = Skipped(mj_reason)
    exe = cpp_floor.ensure_built(allow_build)
    if isinstance(exe, Skipped):
        skipped["cpp_floor"] = exe
    timed_only = {"python_pin_calls": PinocchioCallsFloor(robot.model, robot.frame_id)}

    # Cross-check: same torques from every implementation on the same sequence.
    ref = _run_sequence(ctrl, inputs)
    agreement: dict[str, float] = {}
    for key, law in laws.items():
        if key != "ours":
            agreement[key] = float(np.abs(_run_sequence(law, inputs) - ref).max())
    if "ours_python" not in laws:
        agreement["ours_python"] = 0.0  # the same object as ours

    # The QP allocation's cost: limits at half the unconstrained peak torque of the sequence.
    from controller.allocation import AllocationConfig

    tight = np.maximum(0.5 * np.abs(ref).max(axis=0), 1e-3)
    qp = AllocationConfig(torque_limit=tight, policy="qp")
    qp_ctrl = make_controller(robot, torque_limit=tight, backend="auto", allocation=qp)
    timed_only["ours_qp_allocation"] = qp_ctrl
    timed_only["ours_python_qp_allocation"] = make_controller(
        robot, torque_limit=tight, backend="python", allocation=qp)
    timed_only["ours_clip_tight"] = make_controller(robot, torque_limit=tight, backend="auto")
    qp_sat = []
    qp_ctrl.reset(inputs.q[0], inputs.v[0])
    for k in range(len(inputs)):
        qp_ctrl.update(inputs.q[k], inputs.v[k], inputs.wrench[k], 0.0 if k == 0 else inputs.dt)
        qp_sat.append(qp_ctrl.saturated)

    laws.update(timed_only)
    per_block = max(1, cycles // blocks)
    # The C++ floor's model and config files: written once, read by its check and every block.
    with cpp_floor.Prepared(robot.model, params, inputs) as cpp:
        # Cross-check of the C++ floor's torques against ours (as of the Python ones above).
        if not isinstance(exe, Skipped):
            try:
                tau = cpp.run(exe, "check")["tau"]
                agreement["cpp_floor"] = float(np.abs(tau - ref).max())
            except RuntimeError as exc:
                skipped["cpp_floor"] = Skipped(str(exc))
                exe = skipped["cpp_floor"]
        samples: dict[str, list[np.ndarray]] = {k: [] for k in laws}
        if not isinstance(exe, Skipped):
            samples["cpp_floor"] = []
        for law in laws.values():
            law.reset(inputs.q[0], inputs.v[0])
        steps = {k: row_stepper(law, inputs) for k, law in laws.items()}
        order = list(steps)
        if not isinstance(exe, Skipped):
            order.append("cpp_floor")
        clocks: dict[str, list[float]] = {"python": [], "cpp": []}
        with gc_paused():
            for b in range(blocks):
                clocks["python"].append(clock_overhead_ns(1000))
                for key in order[b % len(order):] + order[: b % len(order)]:
                    if key == "cpp_floor":
                        out = cpp.run(exe, "time", CPP_WARMUP, per_block, warmup_s)
                        samples["cpp_floor"].append(out["ns"])
                        clocks["cpp"].append(float(out["clock_ns"]))
                    else:
                        samples[key].append(time_rows(laws[key], inputs, warmup, per_block,
                                                      warmup_s))

    stats = {k: percentiles_us(np.concatenate(v)) for k, v in samples.items()}
    ours = stats["ours"]
    impls: dict[str, Any] = {"ours": ours}
    if "ours_python" not in stats:
        impls["ours_python"] = {**ours, "same_as": "ours"}
    impls.update({k: st for k, st in stats.items() if k != "ours"})
    impls.update({k: s.to_json() for k, s in skipped.items()})
    ratio: dict[str, Any] = {}
    for key, st in impls.items():
        if key != "ours" and "p50" in st and "same_as" not in st:
            ratio[key] = {s: st[s] / ours[s] for s in STAT_KEYS}
    clock_ns = {k: float(np.median(v)) for k, v in clocks.items() if v}
    floor: dict[str, float] = {}
    if "p50" in impls.get("cpp_floor", {}):
        fl = impls["cpp_floor"]["p50"]
        floor["ours_to_cpp_floor_p50"] = ours["p50"] / fl
        # Net of each timer's own cost (an empty interval: perf_counter_ns ~0.16 µs here,
        # steady_clock ~0.03 µs), which the call does not spend.
        floor["ours_to_cpp_floor_p50_net_of_clock"] = (
            (ours["p50"] - 1e-3 * clock_ns["python"]) / (fl - 1e-3 * clock_ns["cpp"]))
    allocations = {
        key: allocations_per_cycle(steps[key], len(inputs), alloc_cycles)
        for key in laws if key not in timed_only
    }
    return {
        "nq": robot.nq,
        "nv": robot.nv,
        "task": str(ctrl.task),
        "task_dim": int(ctrl.task.dim),
        "ours_backend": ctrl.backend,
        "mode": ctrl.mode,
        "implementations": impls,
        "ratio_to_ours": ratio,
        "clock_overhead_ns": clock_ns,
        **floor,
        "agreement_max_abs_tau_Nm": agreement,
        "saturated_fraction_ours": float(np.mean(np.abs(ref) >= ctrl.torque_limit - 1e-12, axis=0).max()),
        "qp_saturated_fraction": float(np.mean(qp_sat)),
        "allocations": allocations,
    }


def run(quick: bool = False, robots: tuple[str, ...] = ROBOTS) -> dict[str, Any]:
    """The latency benchmark.

    Args:
        quick: Short mode (2 000 cycles per implementation, C++ floor only if already built).
        robots: Robots to measure.

    Returns:
        The ``latency`` section of the report.
    """
    cycles = 2000 if quick else 20000
    warmup = 200
    blocks = 4 if quick else 20
    alloc_cycles = 200 if quick else 1000
    warmup_s = 0.0 if quick else WARMUP_S
    out: dict[str, Any] = {
        "config": {"cycles": cycles, "warmup_per_block": warmup, "blocks": blocks,
                   "cpp_floor_warmup_per_block": CPP_WARMUP,
                   "warmup_s_per_block": warmup_s,
                   "block_order": "rotated by one each block",
                   "dt_s": 1e-3, "gc": "disabled while timing", "quick": quick,
                   "clock": "time.perf_counter_ns / std::chrono::steady_clock",
                   "implementations": LABELS},
        "robots": {},
    }
    for name in robots:
        out["robots"][name] = bench_robot(name, cycles, warmup, blocks, not quick, alloc_cycles,
                                          warmup_s)
    return out


def format_report(section: dict[str, Any]) -> str:
    """Human-readable table of a latency section."""
    lines = ["latency: one control cycle [µs] (ratio = implementation / ours)"]
    for name, r in section["robots"].items():
        lines.append(f"  {name} (nv={r['nv']}, task {r['task']}, {r['mode']}):")
        for key, st in r["implementations"].items():
            if "skipped" in st:
                lines.append(f"    {key:<20} skipped: {st['skipped']}")
                continue
            if "same_as" in st:
                lines.append(f"    {key:<20} = {st['same_as']}")
                continue
            rat = r["ratio_to_ours"].get(key)
            rtxt = ("  ratio p50 {p50:.2f} p99 {p99:.2f} p99.9 {p99_9:.2f} max {max:.2f}"
                    .format(**rat)) if rat else ""
            lines.append(
                f"    {key:<20} p50 {st['p50']:8.2f}  p99 {st['p99']:8.2f}  p99.9 {st['p99_9']:8.2f}"
                f"  max {st['max']:9.2f}  (n={st['n']}){rtxt}"
            )
        cpp = r["implementations"].get("cpp_floor", {})
        ours_p50 = r["implementations"]["ours"]["p50"]
        lean = [(k, r["implementations"][k]["p50"]) for k in LEAN_KEYS
                if "p50" in r["implementations"].get(k, {})]
        if lean:
            lines.append("    ours / lean baseline at p50 (> 1: ours slower): " + ", ".join(
                f"{k} {ours_p50 / p50:.2f}x" for k, p50 in lean))
        if "p50" in cpp:
            net = r.get("ours_to_cpp_floor_p50_net_of_clock")
            clk = r.get("clock_overhead_ns", {})
            ntxt = (f"; net of each timer's own cost (perf_counter_ns {clk['python']:.0f} ns, "
                    f"steady_clock {clk['cpp']:.0f} ns): {net:.2f}x") if net is not None else ""
            lines.append(f"    ours / C++ floor at p50: {ours_p50 / cpp['p50']:.2f}x{ntxt}")
        calls = r["implementations"].get("python_pin_calls", {})
        if "p50" in calls:
            lines.append(f"    ours / its Pinocchio calls alone (Python binding floor) at p50: "
                         f"{ours_p50 / calls['p50']:.2f}x")
        if "qp_saturated_fraction" in r:
            lines.append(f"    QP allocation active (saturated) on {100 * r['qp_saturated_fraction']:.0f} % "
                         "of the cycles of ours_qp_allocation / ours_clip_tight")
        ag = ", ".join(f"{k} {v:.1e}" for k, v in r["agreement_max_abs_tau_Nm"].items())
        lines.append(f"    torque agreement with ours, max |Δτ| [N·m]: {ag}")
        for key, a in r["allocations"].items():
            lines.append(
                f"    alloc {key:<20} retained {a['retained_bytes_per_cycle']:6.1f} B/cycle "
                f"+ {a['one_time_bytes']:5.0f} B once, "
                f"peak transient {a['peak_transient_bytes']:8.0f} B, "
                f"{a['blocks_per_cycle']:.2f} live blocks/cycle"
            )
    return "\n".join(lines)
