"""``impedance run``: the controller in the real-time loop against the arm in its own process.

The set-up of the paper's experiment (``impedance demo``, SPEC §4) run the way the hardware runs:
the simulated geared arm (``rt.sim.SimulatedArm``, 10 % heavier links than the controller's model)
is served by a separate process on its own 1 kHz clock, as a motor driver is; the controller runs
in this process in :class:`rt.loop.ControlLoop` with absolute deadlines, behind the watchdog, and
exchanges samples and torque commands with the arm through shared memory
(:class:`rt.shm_driver.ShmDriver`). A 0.5 kg load is put on the end-effector at 1 s.

While it runs, a progress line is printed every half second (to stderr). At the end: the timing
summary (wake-up latency, compute time, misses), the faults, and whether the controller stayed
stable (the vertical endpoint displacement compared with the ideal target-impedance response).

``--json PATH`` writes::

    {"rate_hz": 1000, "cycles": ..., "missed_deadlines": ..., "faults": [...],
     "wake_latency_us": {"p50": ..., "p99": ..., "p999": ..., "max": ...},
     "compute_us": {"p50": ..., "p99": ..., "p999": ..., "max": ...},
     "realtime": {"sched_fifo": true|false, "mlockall": true|false, "affinity": [...]},
     ...}

with further keys (``"server"``, ``"response"``, ``"stable"``, the settings) after those.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import sys
from typing import Any

import numpy as np


def make_arm(robot_name: str, mass_scale: float, seed: int, plant: str = "pinocchio") -> Any:
    """Build and reset the simulated arm (runs in the arm-server process; picklable by name).

    Args:
        robot_name: Short name for ``controller.load_robot``.
        mass_scale: The plant's link masses relative to the controller's model.
        seed: Sensor-noise seed.
        plant: ``"pinocchio"`` (``rt.sim.SimulatedArm``) or ``"mujoco"``
            (``rt.mujoco_sim.MujocoArm``, the same :class:`rt.sim.PlantConfig`).
    """
    from controller import load_robot
    from rt.sim import PlantConfig, SimulatedArm

    if plant == "mujoco":
        from rt.mujoco_sim import MujocoArm

        arm: Any = MujocoArm(load_robot(robot_name), PlantConfig(mass_scale=mass_scale), seed=seed)
    else:
        # The arm server must keep up with wall time on a core it shares: see bench.faults'
        # SERVER_PHYSICS_DT (the viscous friction is implicit, so the coarser step is stable).
        from bench.faults import SERVER_PHYSICS_DT

        arm = SimulatedArm(load_robot(robot_name), PlantConfig(
            mass_scale=mass_scale, physics_dt=SERVER_PHYSICS_DT), seed=seed)
    arm.reset()
    return arm


def _build_controller(args: argparse.Namespace) -> tuple[Any, Any, Any]:
    """The robot, the controller and the target impedance of the run."""
    from controller import load_robot

    robot = load_robot(args.robot)
    if args.robot == "artra2":
        # The paper's experiment (SPEC §4): horizontal 1.2 kg, 1.2 Hz, ζ 0.2; vertical 2.0 kg,
        # 1.0 Hz, ζ (0.4 by default); compensator error dynamics 2.0 Hz, ζ 0.7.
        from bench.paper import Experiment

        exp = Experiment()
        imp = exp.impedance(args.zeta)
        ctrl = exp.controller(robot, args.zeta, args.mode)
    else:
        from bench.common import make_controller

        ctrl = make_controller(robot, "auto", args.mode)
        imp = None  # the ideal response is only worked out for the paper's experiment
    return robot, ctrl, imp


class _Callback:
    """The per-cycle callback: the controller's update plus preallocated logs and progress.

    Everything is allocated in ``__init__``; the hot path writes into arrays in place. The
    progress line (twice a second) is the only I/O.
    """

    def __init__(self, ctrl: Any, driver: Any, loop: Any, n: int, rate_hz: float,
                 progress: bool) -> None:
        self.ctrl = ctrl
        self.driver = driver
        self.loop = loop
        self.t = np.full(n, np.nan)
        self.z = np.full(n, np.nan)
        self.x = np.full(n, np.nan)
        self.tau_abs_max = 0.0
        self.k = 0
        self.every = max(1, round(rate_hz / 2))
        self.progress = progress
        self.z0 = math.nan
        # One line rewritten in place on a terminal; one line per report in a log.
        tty = sys.stderr.isatty()
        self.lead, self.tail = ("\r  ", "   ") if tty else ("  ", "\n")

    def __call__(self, state: Any, period: float) -> Any:
        tau = self.ctrl.update(state.q, state.v, state.wrench, period)
        k = self.k
        if k < self.t.size:
            self.t[k] = state.t
            self.x[k] = self.driver.endpoint[0]
            self.z[k] = self.driver.endpoint[2]
        self.k = k + 1
        if self.progress and k % self.every == 0:
            rec = self.loop.recorder
            if k == 0:
                self.z0 = float(self.driver.endpoint[2])
            sys.stderr.write(
                f"{self.lead}t {state.t:6.2f} s  cycle {k:7d}  endpoint dz "
                f"{1e3 * (self.driver.endpoint[2] - self.z0):+7.2f} mm  misses {rec.misses}  "
                f"faults {len(self.loop.watchdog.faults)}{self.tail}")
            sys.stderr.flush()
        return tau


def apply_rt_defaults(args: argparse.Namespace) -> None:
    """``--rt``: SCHED_FIFO 80, locked memory, 1 ns timer slack, and (on ≥ 2 CPUs, none given)
    one core each for the loop and the arm server, unless the flags say otherwise."""
    if not args.rt:
        return
    args.fifo = 80 if args.fifo is None else args.fifo
    args.mlockall = True
    args.timer_slack_ns = 1 if args.timer_slack_ns is None else args.timer_slack_ns
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if len(cpus) >= 2 and args.cpu is None and args.server_cpu is None:
        args.server_cpu, args.cpu = cpus[0], cpus[-1]  # one core each, no migrations


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run the experiment of ``args``; return the report (the ``--json`` content)."""
    from bench.paper import load_step_response
    from controller.stop import JointStop
    from rt.clock import MonotonicClock
    from rt.loop import ControlLoop
    from rt.monitors import MonitorConfig, MonitoredWatchdog
    from rt.realtime import RealtimeConfig
    from rt.shm_driver import ArmServerConfig, ShmDriver
    from rt.watchdog import WatchdogConfig

    period = 1.0 / args.rate
    apply_rt_defaults(args)
    robot, ctrl, imp = _build_controller(args)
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
    clock = MonotonicClock(busy_wait_s=args.busy_wait_us * 1e-6)
    # The watchdog with the sensor plausibility monitors (force range and rate of change,
    # encoder jumps, a stuck sensor) and the declared stop.
    wd = MonitoredWatchdog(nq, nv, WatchdogConfig(
        torque_limit=robot.torque_limit, stale_cycles=args.stale_cycles,
        max_consecutive_misses=args.max_misses, stop_category=args.stop_category),
        stop=JointStop(robot), monitor=MonitorConfig(period_s=period), clock=clock)
    loop_rt = RealtimeConfig(fifo_priority=args.fifo,
                             cpus=(args.cpu,) if args.cpu is not None else None,
                             lock_memory=args.mlockall, freeze_gc=True,
                             timer_slack_ns=args.timer_slack_ns)
    n = max(1, round(args.duration / period))
    out = sys.stderr
    with ShmDriver(factory, nq, nv, server_cfg) as drv:
        loop = ControlLoop(drv, period, watchdog=wd, clock=clock,
                           overrun_policy=args.overrun, realtime=loop_rt, record_capacity=n)
        st = loop.read_once()
        if not loop.state_ok:
            raise SystemExit(f"impedance run: no valid first sample from the arm: {st!r}")
        ctrl.reset(st.q, st.v)
        cb = _Callback(ctrl, drv, loop, n, args.rate, progress=not args.quiet)
        if not args.quiet:
            out.write(f"impedance run: {args.robot}, mode {args.mode}, {args.rate:g} Hz, "
                      f"{args.duration:g} s, load {args.load:g} kg at {args.load_at:g} s, "
                      f"arm server pid {drv.process.pid}\n")
        # Cycles half a period after the server's: a command is written well before it is read.
        result = loop.run(cb, duration_s=args.duration, start_ns=lambda now: drv.aligned_start_ns(
            now + loop.period_ns, period, 0.5))
        server_misses = drv.server_misses
        server_pid = drv.process.pid
    if not args.quiet and sys.stderr.isatty():
        out.write("\n")

    t, z, x = cb.t[:cb.k], cb.z[:cb.k], cb.x[:cb.k]
    response: dict[str, Any] = {}
    finite = bool(np.all(np.isfinite(z)) and np.all(np.isfinite(x))) and cb.k > 0
    stable = finite and not result.faults
    if finite:
        before = t < args.load_at
        z_ref = float(z[before][-1]) if np.any(before) else float(z[0])
        x_ref = float(x[before][-1]) if np.any(before) else float(x[0])
        dz = z - z_ref
        response = {"sim_time_s": float(t[-1]),
                    "final_dz_mm": 1e3 * float(np.mean(dz[t >= t[-1] - 0.5])),
                    "max_abs_dx_mm": 1e3 * float(np.max(np.abs(x - x_ref)))}
        ideal = load_step_response(imp, args.load, args.load_at, t) if args.load > 0 else None
        if ideal is not None:
            after = t >= args.load_at
            err = dz - ideal
            response["ideal_final_dz_mm"] = 1e3 * float(ideal[-1])
            response["peak_error_mm"] = 1e3 * float(np.max(np.abs(err[after]))) if np.any(
                after) else 0.0
            tail = t >= t[-1] - 1.0
            response["steady_state_error_mm"] = 1e3 * float(abs(np.mean(err[tail])))
            # Stable means following the target impedance: a peak error beyond half the ideal
            # step (31 mm of 62 mm on artra2) is not that, whatever else the run did.
            response["peak_error_allowed_mm"] = 0.5e3 * abs(float(ideal[-1]))
            stable = stable and response["peak_error_mm"] <= response["peak_error_allowed_mm"]
        tail_v = np.abs(np.diff(z[-101:])) * args.rate if z.size > 101 else np.array([0.0])
        response["final_speed_mm_s"] = 1e3 * float(np.max(tail_v))
    report: dict[str, Any] = {
        "rate_hz": int(args.rate) if float(args.rate).is_integer() else args.rate,
        **loop_report(result),
        "stable": bool(stable),
        "response": response,
        "server": {"pid": server_pid, "missed_deadlines": server_misses,
                   "max_missed_commands": args.max_missed_commands},
        "settings": {"robot": args.robot, "plant": getattr(args, "plant", "pinocchio"),
                     "mode": args.mode, "zeta": args.zeta,
                     "duration_s": args.duration, "load_kg": args.load,
                     "load_at_s": args.load_at, "overrun_policy": args.overrun,
                     "mass_scale": args.mass_scale, "busy_wait_us": args.busy_wait_us,
                     "fifo_priority": args.fifo, "timer_slack_ns": args.timer_slack_ns,
                     "cpu": args.cpu, "server_cpu": args.server_cpu,
                     "seed": args.seed},
    }
    if args.npz:
        loop.recorder.save_npz(args.npz)
    return report


def loop_report(result: Any) -> dict[str, Any]:
    """What every ``impedance run`` report says of the loop: cycles, misses, faults, the
    wake-up latency and compute time percentiles [µs], the real-time settings achieved."""
    timing = result.timing
    rt = result.realtime
    pct = ("p50", "p99", "p999", "max")
    return {
        "cycles": timing["cycles"],
        "missed_deadlines": timing["missed_deadlines"],
        "faults": [f.as_dict() for f in result.faults],
        "wake_latency_us": {k: timing["wake_latency_us"][k] for k in pct},
        "compute_us": {k: timing["compute_us"][k] for k in pct},
        "realtime": {"sched_fifo": rt.sched_fifo, "mlockall": rt.mlockall,
                     "affinity": rt.affinity, "gc_frozen": rt.gc_frozen,
                     "timer_slack_ns": rt.timer_slack_ns, "messages": rt.messages},
        "skipped_periods": timing["skipped_periods"],
        "stop_reason": result.stop_reason,
    }


def format_report(report: dict[str, Any]) -> str:
    """The human-readable summary printed at the end of a run."""
    lat, comp = report["wake_latency_us"], report["compute_us"]
    rt = report["realtime"]
    lines = [
        (f"cycles {report['cycles']} at {report['rate_hz']:g} Hz, missed deadlines "
        f"{report['missed_deadlines']}, skipped periods {report['skipped_periods']}, "
        f"arm-server misses {report['server']['missed_deadlines']}"),
        (f"wake-up latency [µs]: p50 {lat['p50']:.1f}  p99 {lat['p99']:.1f}  "
        f"p99.9 {lat['p999']:.1f}  max {lat['max']:.1f}"),
        (f"compute time    [µs]: p50 {comp['p50']:.1f}  p99 {comp['p99']:.1f}  "
        f"p99.9 {comp['p999']:.1f}  max {comp['max']:.1f}"),
        (f"real-time: SCHED_FIFO {rt['sched_fifo']}, mlockall {rt['mlockall']}, "
        f"affinity {rt['affinity']}, gc frozen {rt['gc_frozen']}, "
        f"timer slack {rt['timer_slack_ns']} ns"),
    ]
    for m in rt["messages"]:
        lines.append(f"  ({m})")
    r = report["response"]
    if "peak_error_mm" in r:
        lines.append(f"load response: final dz {r['final_dz_mm']:+.2f} mm (ideal "
                     f"{r['ideal_final_dz_mm']:+.2f} mm), peak error {r['peak_error_mm']:.2f} mm,"
                     f" steady-state error {r['steady_state_error_mm']:.2f} mm")
    elif r:
        lines.append(f"final dz {r['final_dz_mm']:+.2f} mm")
    if report["faults"]:
        lines.append("faults:")
        for f in report["faults"]:
            lines.append(f"  cycle {f['cycle']} (t = {f['t']:.3f} s): {f['reason']}: "
                         f"{f['detail']}")
    else:
        lines.append("faults: none")
    lines.append("controller stable: " + ("yes" if report["stable"] else "NO"))
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """Entry point of ``impedance run``; returns 0 if the run was stable and fault-free (the
    flags were checked at parse time)."""
    if getattr(args, "franka", None):  # a Franka through pylibfranka: bench/franka_run.py
        from bench.franka_run import format_franka, run_franka

        report = run_franka(args)
        print(format_franka(report))
    else:
        if getattr(args, "loop", "python") == "native":
            from bench.run_native import run_native

            report = run_native(args)
        else:
            report = run(args)
        print(format_report(report))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(report, fh, indent=2)
            fh.write("\n")
    return 0 if report["stable"] else 1


def _franka_host(text: str) -> str:
    """A Franka's host name or address (refuses what cannot be one)."""
    if not text or len(text) > 253 or any(c.isspace() or c in "/:@" for c in text):
        raise argparse.ArgumentTypeError(f"not a host name or IPv4 address: {text!r}")
    return text


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``impedance run`` (every valued flag checked at parse time: bench.args)."""
    from bench.args import bounded_float, input_file, int_range, nonnegative_float, output_file
    from controller.robots import robot_names

    p = subparsers.add_parser(
        "run", help="run the controller in the real-time loop against the arm in its own process",
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--robot", default="artra2", choices=robot_names(), metavar="NAME",
                   help="arm short name (artra2: the paper's)")
    p.add_argument("--mode", default="pid", choices=("conventional", "pd", "pid"))
    p.add_argument("--zeta", type=bounded_float(0.0, 10.0, min_open=True), default=0.4,
                   help="vertical damping ratio (artra2)")
    p.add_argument("--rate", type=bounded_float(1.0, 20_000.0, unit="Hz"), default=1000.0,
                   help="control rate [Hz]")
    p.add_argument("--duration", type=bounded_float(1e-3, 3600.0, unit="s"), default=5.0,
                   help="run time [s]")
    p.add_argument("--load", type=nonnegative_float(100.0, unit="kg"), default=0.5,
                   help="load put on the end-effector [kg]")
    p.add_argument("--load-at", type=nonnegative_float(3600.0, unit="s"), default=1.0,
                   help="when the load is put on [s]")
    p.add_argument("--mass-scale", type=bounded_float(0.1, 10.0), default=1.1,
                   help="plant link masses relative to the controller's model")
    p.add_argument("--seed", type=int_range(0, 2**32 - 1), default=1, help="sensor-noise seed")
    p.add_argument("--plant", choices=("pinocchio", "mujoco"), default="pinocchio",
                   help="the arm server's simulated arm: the project's (rt/sim.py) or MuJoCo's")
    p.add_argument("--overrun", default="skip", choices=("skip", "catch_up"),
                   help="overrun policy of the control loop")
    p.add_argument("--loop", default="python", choices=("python", "native"),
                   help="the loop runner: rt.loop.ControlLoop (Python, the full watchdog) or "
                        "rt.native_loop.NativeLoop (a native thread, no GIL per cycle; its "
                        "watchdog's checks and stop category 0 only: rt/native_loop.py)")
    p.add_argument("--busy-wait-us", type=nonnegative_float(10_000.0, unit="µs"), default=0.0,
                   help="busy-wait before each deadline [µs]")
    p.add_argument("--fifo", type=int_range(1, 99), default=None, metavar="PRIO",
                   help="SCHED_FIFO priority of both processes (reported if refused)")
    cpus = os.cpu_count() or 1
    p.add_argument("--cpu", type=int_range(0, cpus - 1), default=None,
                   help="pin the control loop to this CPU")
    p.add_argument("--server-cpu", type=int_range(0, cpus - 1), default=None,
                   help="pin the arm server to this CPU")
    p.add_argument("--mlockall", action="store_true", help="lock both processes' memory")
    p.add_argument("--timer-slack-ns", type=int_range(1, 10**9), default=None,
                   help="timer slack of both processes [ns] (the kernel's default is 50 µs)")
    p.add_argument("--rt", action="store_true",
                   help="shorthand for --fifo 80 --mlockall --timer-slack-ns 1, and the loop and "
                        "the arm server pinned to the last and the first CPU")
    p.add_argument("--max-missed-commands", type=int_range(1, 10**6), default=20,
                   help="arm side: consecutive missed commands before it brakes")
    p.add_argument("--stale-cycles", type=int_range(1, 10**6), default=10,
                   help="watchdog: cycles a sample may repeat before a fault")
    p.add_argument("--max-misses", type=int_range(0, 10**6), default=10,
                   help="watchdog: consecutive deadline misses before a fault (0: off)")
    p.add_argument("--stop-category", type=int, default=1, choices=(0, 1, 2),
                   help="the stop after a fault (IEC 60204-1): 0 brakes at once, 1 controlled "
                        "stop then brakes, 2 controlled stop and hold with power")
    p.add_argument("--json", metavar="PATH", type=output_file((".json",)),
                   help="write the report as JSON")
    p.add_argument("--npz", metavar="PATH", type=output_file((".npz",)),
                   help="write the raw timing records (.npz)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--franka", metavar="HOST", type=_franka_host, default=None,
                   help="run the PID impedance law on the Franka (or franka-sim) at HOST "
                        "through pylibfranka instead of the simulated arm (README: Franka)")
    p.add_argument("--franka-config", metavar="PATH", type=input_file(), default=None,
                   help="the Franka's settings: a TOML file's [franka] table (rt/franka.py)")
    p.set_defaults(func=main)
