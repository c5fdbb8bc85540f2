"""``impedance run --franka HOST``: the paper's PID impedance law on a Franka (rt/franka.py).

The controller models the FR3 (``urdf/fr3.urdf``, control frame ``link8``) with the benchmarks'
target impedance (``bench.common.make_controller``, pose task) and a little joint damping for the
null space of the 7-joint arm; the loop is :class:`rt.loop.ControlLoop` paced by the robot
(:class:`rt.franka.PacedClock`), behind the watchdog and its declared stop. The robot's settings
(load, collision thresholds, frames, dt source) come from a TOML file's ``[franka]`` table
(``--franka-config``, :meth:`rt.franka.FrankaConfig.from_toml`).

The report is that of ``impedance run`` plus ``"franka": {"success_rate_min", "reflexes",
"max_torque_rate_nm_s", ...}``; the hold is judged by the endpoint's largest excursion.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

JOINT_DAMPING = 2.0  # [N·m·s/rad] null-space damping of the redundant joint (README: Options)
HOLD_TOLERANCE_MM = 5.0  # [mm] largest endpoint excursion of a hold that counts as held


def build(config: Any, mode: str = "pid") -> tuple[Any, Any]:
    """The FR3 model and the controller for ``config``."""
    from bench.common import make_controller
    from controller import load_urdf

    robot = load_urdf(config.urdf, frame=config.frame)
    ctrl = make_controller(robot, "auto", mode, joint_damping=JOINT_DAMPING)
    return robot, ctrl


def run_franka(args: argparse.Namespace) -> dict[str, Any]:
    """Run the law on the Franka at ``args.franka`` for ``args.duration``; return the report."""
    import pinocchio as pin

    from bench.run_cmd import loop_report
    from controller.stop import JointStop
    from rt.franka import FrankaConfig, FrankaDriver, PacedClock
    from rt.loop import ControlLoop
    from rt.watchdog import Watchdog, WatchdogConfig

    path = getattr(args, "franka_config", None)
    config = (FrankaConfig.from_toml(path, host=args.franka) if path
              else FrankaConfig(host=args.franka))
    robot, ctrl = build(config, args.mode)
    # The robot paces the loop and judges its own timing (success rate, communication
    # constraints): the loop's deadline-miss fault is off.
    wd = Watchdog(7, 7, WatchdogConfig(torque_limit=robot.torque_limit,
                                       stale_cycles=args.stale_cycles, max_consecutive_misses=0,
                                       stop_category=args.stop_category), stop=JointStop(robot))
    n = max(1, round(args.duration * 1000.0))
    pos = np.full((n, 3), np.nan)
    data = robot.model.createData()
    fid = robot.model.getFrameId(config.frame)
    with FrankaDriver(config, robot.model) as drv:
        loop = ControlLoop(drv, 1e-3, watchdog=wd, clock=PacedClock(), record_capacity=n)
        st = loop.read_once()
        if not loop.state_ok:
            raise SystemExit(f"impedance run --franka: no valid first sample: {st!r} "
                             f"{drv.stats.errors}")
        ctrl.reset(st.q, st.v)
        k = [0]
        use_robot_dt = config.dt_source == "robot"

        def callback(state: Any, period: float) -> Any:
            i = k[0]
            if i < n:
                pin.framesForwardKinematics(robot.model, data, state.q)
                pos[i] = data.oMf[fid].translation
            k[0] = i + 1
            return ctrl.update(state.q, state.v, state.wrench, drv.dt if use_robot_dt else period)

        result = loop.run(callback, duration_s=args.duration)
        stats = drv.stats.as_dict()
    p = pos[:min(k[0], n)]
    excursion = float(np.max(np.linalg.norm(p - p[0], axis=1))) * 1e3 if len(p) else float("nan")
    held = bool(np.isfinite(excursion) and excursion <= HOLD_TOLERANCE_MM)
    stable = held and not result.faults and stats["reflexes"] == 0
    return {
        "rate_hz": 1000,
        **loop_report(result),
        "stable": stable,
        "response": {"max_excursion_mm": excursion, "hold_tolerance_mm": HOLD_TOLERANCE_MM},
        "franka": stats,
        "settings": {"robot": "fr3", "host": config.host, "mode": args.mode,
                     "duration_s": args.duration, "dt_source": config.dt_source,
                     "frame": config.frame, "load_kg": config.load_mass,
                     "config": path},
    }


def format_franka(report: dict[str, Any]) -> str:
    """The human-readable summary of a Franka run."""
    fr, r = report["franka"], report["response"]
    lines = [f"cycles {report['cycles']} (paced by the robot), stop: {report['stop_reason']}",
             f"franka: success rate min {fr['success_rate_min']:.3f}, reflexes {fr['reflexes']}, "
             f"max torque rate {fr['max_torque_rate_nm_s']:.1f} N·m/s",
             f"endpoint excursion {r['max_excursion_mm']:.3f} mm (held if <= "
             f"{r['hold_tolerance_mm']:g} mm)"]
    lines += [f"  robot error: {e}" for e in fr["errors"]]
    lines += [f"fault: {f['reason']}: {f['detail']}" for f in report["faults"]] or ["faults: none"]
    lines.append("controller stable: " + ("yes" if report["stable"] else "NO"))
    return "\n".join(lines)
