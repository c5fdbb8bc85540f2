"""``impedance run --loop native``: the run of ``bench.run_cmd`` on the native loop runner.

The same arm server, controller and load step as ``impedance run``; the loop is
:class:`rt.native_loop.NativeLoop` (a native thread, no GIL per cycle: the native cycle, the
native watchdog checks, stop category 0 after a fault) instead of :class:`rt.loop.ControlLoop`.
The report has ``impedance run``'s keys, ``"loop": "native"`` and the native loop's notes
(``native_loop``: what its watchdog covers, dropped records, failed reads). The Python loop's
plausibility monitors and stop categories 1/2 do not run here (``rt/native_loop.py``): a
``--stop-category`` other than 0 is reported as category 0 in ``native_loop.stop_category``.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from typing import Any

import numpy as np


def _response(args: argparse.Namespace, imp: Any, t: np.ndarray, x: np.ndarray,
              z: np.ndarray, faults: list[Any]) -> tuple[bool, dict[str, Any]]:
    """Whether the run held the target impedance, and the load response (as run_cmd's)."""
    from bench.paper import load_step_response

    finite = bool(t.size and np.all(np.isfinite(z)) and np.all(np.isfinite(x)))
    stable = finite and not faults
    if not finite:
        return False, {}
    before = t < args.load_at
    z_ref = float(z[before][-1]) if np.any(before) else float(z[0])
    x_ref = float(x[before][-1]) if np.any(before) else float(x[0])
    dz = z - z_ref
    out: dict[str, Any] = {"sim_time_s": float(t[-1]),
                           "final_dz_mm": 1e3 * float(np.mean(dz[t >= t[-1] - 0.5])),
                           "max_abs_dx_mm": 1e3 * float(np.max(np.abs(x - x_ref)))}
    ideal = load_step_response(imp, args.load, args.load_at, t) if args.load > 0 else None
    if ideal is not None:
        after = t >= args.load_at
        err = dz - ideal
        out["ideal_final_dz_mm"] = 1e3 * float(ideal[-1])
        out["peak_error_mm"] = 1e3 * float(np.max(np.abs(err[after]))) if np.any(after) else 0.0
        out["steady_state_error_mm"] = 1e3 * float(abs(np.mean(err[t >= t[-1] - 1.0])))
        out["peak_error_allowed_mm"] = 0.5e3 * abs(float(ideal[-1]))
        stable = stable and out["peak_error_mm"] <= out["peak_error_allowed_mm"]
    tail_v = np.abs(np.diff(z[-101:])) * args.rate if z.size > 101 else np.array([0.0])
    out["final_speed_mm_s"] = 1e3 * float(np.max(tail_v))
    return stable, out


def run_native(args: argparse.Namespace) -> dict[str, Any]:
    """``impedance run`` on the native loop runner; the report (``--json`` content)."""
    from bench.run_cmd import _build_controller, apply_rt_defaults, loop_report, make_arm
    from rt.monitors import MonitorConfig
    from rt.native_loop import NativeLoop
    from rt.realtime import RealtimeConfig
    from rt.shm_driver import ArmServerConfig, ShmDriver

    period = 1.0 / args.rate
    apply_rt_defaults(args)
    robot, ctrl, imp = _build_controller(args)
    if ctrl.backend != "native":
        raise SystemExit("impedance run --loop native: the native cycle is not available here "
                         "(see the warning above); run without --loop native")
    nq, nv = robot.model.nq, robot.model.nv
    events = ((args.load_at, args.load),) if args.load > 0 else ()
    server_rt = RealtimeConfig(fifo_priority=args.fifo, cpus=(args.server_cpu,)
                               if args.server_cpu is not None else None,
                               lock_memory=args.mlockall, freeze_gc=True,
                               timer_slack_ns=args.timer_slack_ns)
    server_cfg = ArmServerConfig(period_s=period, max_missed_commands=args.max_missed_commands,
                                 torque_limit=tuple(float(x) for x in robot.torque_limit),
                                 payload_events=events, realtime=server_rt)
    factory = functools.partial(make_arm, args.robot, args.mass_scale, args.seed,
                                getattr(args, "plant", "pinocchio"))
    loop_rt = RealtimeConfig(fifo_priority=args.fifo,
                             cpus=(args.cpu,) if args.cpu is not None else None,
                             lock_memory=args.mlockall, freeze_gc=True,
                             timer_slack_ns=args.timer_slack_ns)
    with ShmDriver(factory, nq, nv, server_cfg) as drv:
        st = drv.new_state()
        if not drv.read(st) or st.seq < 0 or not np.all(np.isfinite(st.data)):
            raise SystemExit(f"impedance run: no valid first sample from the arm: {st!r}")
        ctrl.reset(st.q, st.v)
        loop = NativeLoop(ctrl, period, drv, overrun_policy=args.overrun,
                          busy_wait_s=args.busy_wait_us * 1e-6,
                          stale_cycles=args.stale_cycles, max_consecutive_misses=args.max_misses,
                          torque_limit=robot.torque_limit, realtime=loop_rt,
                          monitor=MonitorConfig(period_s=period))  # as the Python loop's
        if not args.quiet:
            sys.stderr.write(f"impedance run --loop native: {args.robot}, mode {args.mode}, "
                             f"{args.rate:g} Hz, {args.duration:g} s, load {args.load:g} kg at "
                             f"{args.load_at:g} s, arm server pid {drv.process.pid}\n")
        now = time.monotonic_ns()
        result = loop.run(duration_s=args.duration,
                          start_ns=drv.aligned_start_ns(now + 2 * loop.period_ns, period, 0.5))
        server_misses, server_pid = drv.server_misses, drv.process.pid
    t, ep = loop.state_t, loop.extra
    stable, response = _response(args, imp, t, ep[:, 0], ep[:, 2], result.faults)
    return {
        "rate_hz": int(args.rate) if float(args.rate).is_integer() else args.rate,
        **loop_report(result),
        "stable": bool(stable),
        "response": response,
        "server": {"pid": server_pid, "missed_deadlines": server_misses,
                   "max_missed_commands": args.max_missed_commands},
        "loop": "native",
        "native_loop": {"stop_category": 0, "dropped_records": result.timing["dropped_records"],
                        "read_failures": result.timing["read_failures"],
                        "watchdog": "non-finite/stale state, arm-side status, command echo, "
                                    "controller refusal, torque finite and within limit, "
                                    "consecutive deadline misses; stop category 0"},
        "settings": {"robot": args.robot, "plant": getattr(args, "plant", "pinocchio"),
                     "mode": args.mode, "zeta": args.zeta, "duration_s": args.duration,
                     "load_kg": args.load, "load_at_s": args.load_at,
                     "overrun_policy": args.overrun, "mass_scale": args.mass_scale,
                     "busy_wait_us": args.busy_wait_us, "fifo_priority": args.fifo,
                     "timer_slack_ns": args.timer_slack_ns,
                     "cpu": args.cpu, "server_cpu": args.server_cpu, "seed": args.seed,
                     "stop_category_requested": args.stop_category},
    }
