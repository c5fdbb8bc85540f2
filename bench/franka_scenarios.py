"""Scenarios of the control law on a Franka (or franka-sim), one per process, with JSON out.

``python -m bench.franka_scenarios SCENARIO --host HOST [--mode MODE] [--json PATH|-]`` runs one
scenario through :class:`rt.franka.FrankaDriver`, the project's :class:`rt.loop.ControlLoop` and
its watchdog, and writes a report (JSON). pylibfranka allows one session (``Robot``) per process:
a second one in the same process aborts, so every scenario is its own process
(:func:`run_in_subprocess` starts one and reads its report).

Scenarios (``SCENARIO``):

- ``hold``: hold the start pose ``--seconds``; the endpoint's excursion (the gravity test: with
  ``--gravity kept`` the driver sends ``τ`` with ĝ still in it, with ``doubled`` ``τ − 2ĝ``, test
  injections of a wrong gravity removal; the right one is ``removed``).
- ``push``: a constant push ``--push`` [N] along world ``--axis``, fed as libfranka's wrench
  estimate (the robot's wrench on the environment, ``−push``) through the driver's mapping; the
  endpoint moves F/K_o along the push (the wrench-sign test). franka-sim has no force input.
- ``step``: hold ``--step-at`` seconds, then step the target position by ``--step`` [m] along
  world ``--axis``; the endpoint's response against the target impedance's own (M_o, B_o, K_o,
  the controller's design), :func:`step_metrics`. The steady-state error (mean over the last
  0.5 s) is what friction leaves: the paper's comparison of the three modes.

The driver's settings come from ``--config`` (a TOML ``[franka]`` table, :class:`FrankaConfig`).
On a real robot, stand clear: the step moves the endpoint by ``--step``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
AXES = {"x": 0, "y": 1, "z": 2}
GRAVITY = ("removed", "kept", "doubled")
SETTLED_S = 0.5  # [s] the steady state is the mean over the run's last SETTLED_S


def ideal_step(t: np.ndarray, mass: float, damping: float, stiffness: float) -> np.ndarray:
    """Unit step response of ``M ë + B ė + K e = K u`` (e from rest at 0, u = 1 from t = 0)."""
    from scipy import signal

    tt = np.clip(np.asarray(t, dtype=float), 0.0, None)
    grid = np.arange(0.0, float(np.max(tt, initial=0.0)) + 2e-4, 1e-4)  # lsim wants even steps
    _, y = signal.step(signal.lti([stiffness], [mass, damping, stiffness]), T=grid)
    return np.interp(tt, grid, y)


def _metrics(t: np.ndarray, y: np.ndarray) -> dict[str, float]:
    """Rise time (10-90 %), overshoot (%), time of the peak, of a unit-step response y(t)."""
    def first(level: float) -> float:
        idx = np.nonzero(y >= level)[0]
        return float(t[idx[0]]) if len(idx) else math.nan

    i_pk = int(np.argmax(y))
    return {"rise_time_s": first(0.9) - first(0.1),
            "overshoot_pct": max(0.0, float(y[i_pk]) - 1.0) * 100.0,
            "peak_time_s": float(t[i_pk])}


def step_metrics(t: np.ndarray, x: np.ndarray, step: float, mass: float, damping: float,
                 stiffness: float) -> dict[str, Any]:
    """The measured step response against the target impedance's.

    Args:
        t: Time since the step [s] (n,).
        x: Endpoint position along the step's axis minus its value at the step [m] (n,).
        step: The target's step [m].
        mass, damping, stiffness: M_o, B_o, K_o along that axis.

    Returns:
        ``measured`` and ``ideal`` (rise time, overshoot, peak time), ``rms_deviation_pct``
        (RMS of measured − ideal over the run, % of the step), ``final_error_mm`` (target minus
        the mean over the last 0.5 s) and the ideal's own final error.
    """
    y = np.asarray(x, dtype=float) / step
    yi = ideal_step(t, mass, damping, stiffness)
    last = t >= t[-1] - SETTLED_S
    return {
        "step_mm": step * 1e3,
        "duration_s": float(t[-1]),
        "measured": _metrics(t, y),
        "ideal": _metrics(t, yi),
        "rms_deviation_pct": float(np.sqrt(np.mean((y - yi) ** 2))) * 100.0,
        "max_deviation_pct": float(np.max(np.abs(y - yi))) * 100.0,
        "final_error_mm": float(step - np.mean(x[last])) * 1e3,
        "ideal_final_error_mm": float(step * (1.0 - np.mean(yi[last]))) * 1e3,
    }


class _WrongGravity:
    """Test injection: subtract ``(scale − 1)·ĝ`` more (``doubled``: scale 2) before the driver's
    own ``τ − ĝ``."""

    def __init__(self, drv: Any, scale: float) -> None:
        import pinocchio as pin

        self._pin, self._drv, self._scale = pin, drv, scale
        self._write = drv.write
        self._data = drv.model.createData()
        self._out = np.zeros(7)

    def __call__(self, tau: np.ndarray) -> None:
        g = self._pin.computeGeneralizedGravity(self._drv.model, self._data, self._drv._q)
        np.subtract(tau, (self._scale - 1.0) * g, out=self._out)
        self._write(self._out)


class _LoadOnArm:
    """Stand-in for a load franka-sim cannot apply: from :attr:`on`, the joint torques
    ``Jᵀ f`` of a force ``f`` (world axes) on the control point, added to every command (the
    physical load, at the same rate limit as the law's torque)."""

    def __init__(self, drv: Any, frame: str, force_world: np.ndarray) -> None:
        import pinocchio as pin

        self._pin, self._drv = pin, drv
        self._write = drv.write
        self._data = drv.model.createData()
        self._fid = drv.model.getFrameId(frame)
        self.force = np.asarray(force_world, dtype=float)
        self.on = False
        self._out = np.zeros(7)

    def __call__(self, tau: np.ndarray) -> None:
        self._out[:] = tau
        if self.on:
            pin, model = self._pin, self._drv.model
            J = pin.computeFrameJacobian(model, self._data, self._drv._q, self._fid,
                                         pin.LOCAL_WORLD_ALIGNED)
            self._out += J[:3].T @ self.force
        self._write(self._out)


class _PushAsEstimate:
    """libfranka's control handle with ``K_F_ext_hat_K`` replaced by a constant push (world axes,
    the force on the arm) as the robot would estimate it: the wrench on the environment, in K."""

    def __init__(self, driver: Any, robot: Any, frame: str, push_world: np.ndarray) -> None:
        import pinocchio as pin

        # The handle is borrowed from the driver per call, never kept: it must go before the
        # Robot when the driver closes (rt.franka.FrankaDriver.handle).
        self._pin, self.driver, self.robot = pin, driver, robot
        self.data = robot.model.createData()
        self.fid = robot.model.getFrameId(frame)
        self.on_env = -np.asarray(push_world, dtype=float)
        self.on = True

    def readOnce(self) -> Any:  # noqa: N802 - pylibfranka's name
        s, d = self.driver.handle.readOnce()
        if self.on:
            self._pin.framesForwardKinematics(self.robot.model, self.data, np.asarray(s.q))
            R = self.data.oMf[self.fid].rotation
            s.K_F_ext_hat_K = list(np.r_[R.T @ self.on_env, 0.0, 0.0, 0.0])
        return s, d

    def writeOnce(self, cmd: Any) -> None:  # noqa: N802
        self.driver.handle.writeOnce(cmd)


def run_scenario(args: argparse.Namespace) -> dict[str, Any]:
    """Run one scenario (in this process: one per process); return its report."""
    import pinocchio as pin

    from bench.franka_run import build
    from controller.stop import JointStop
    from rt.franka import FrankaConfig, FrankaDriver, PacedClock
    from rt.loop import ControlLoop, Torques
    from rt.watchdog import Watchdog, WatchdogConfig

    config = (FrankaConfig.from_toml(args.config, host=args.host) if args.config
              else FrankaConfig(host=args.host))
    if args.gravity == "kept":
        from dataclasses import replace

        config = replace(config, remove_gravity=False)
    robot, ctrl = build(config, args.mode)
    wd = Watchdog(7, 7, WatchdogConfig(torque_limit=robot.torque_limit,
                                       max_consecutive_misses=0), stop=JointStop(robot))
    data = robot.model.createData()
    fid = robot.model.getFrameId(config.frame)
    axis = AXES[args.axis]
    n = max(1, round(args.seconds * 1000.0)) + 2000
    t_log = np.full(n, np.nan)
    x_log = np.full((n, 3), np.nan)
    k = [0]
    stepped = [False]
    with FrankaDriver(config, robot.model) as drv:
        if args.gravity == "doubled":
            drv.write = _WrongGravity(drv, 2.0)  # type: ignore[method-assign]
        load = estimate = None
        if args.scenario == "push":
            push = np.zeros(3)
            push[axis] = args.push
            drv.control = _PushAsEstimate(drv, robot, config.frame, push)
        elif args.scenario == "load":
            force = np.zeros(3)
            force[axis] = float(np.asarray(ctrl.impedance.stiffness)[axis]) * args.step
            load = _LoadOnArm(drv, config.frame, force)
            drv.write = load  # type: ignore[method-assign]
            estimate = _PushAsEstimate(drv, robot, config.frame, force)
            estimate.on = False
            drv.control = estimate
        loop = ControlLoop(drv, 1e-3, watchdog=wd, clock=PacedClock(), record_capacity=n)
        st = loop.read_once()
        if not loop.state_ok:
            raise SystemExit(f"no valid first sample: {st!r} {drv.stats.errors}")
        ctrl.reset(st.q, st.v)
        x_d0 = ctrl.x_d[:3].copy()
        R_d0 = ctrl.R_d.copy()
        step_at = args.step_at if args.scenario in ("step", "load") else math.inf

        def callback(state: Any, period: float) -> Any:
            i = k[0]
            if state.t >= step_at and not stepped[0]:
                if load is not None and estimate is not None:
                    load.on = estimate.on = True  # from the next command and sample on
                else:
                    target = x_d0.copy()
                    target[axis] += args.step
                    ctrl.set_target(target, R_d=R_d0)
                stepped[0] = True
            pin.framesForwardKinematics(robot.model, data, state.q)
            if i < n:
                t_log[i] = state.t
                x_log[i] = data.oMf[fid].translation
            k[0] = i + 1
            cmd.tau[:] = ctrl.update(state.q, state.v, state.wrench, period)
            cmd.motion_finished = state.t >= args.seconds or k[0] >= n
            return cmd

        # The run lasts --seconds of the driver's time (wall clock against franka-sim, whose
        # states arrive slower than 1 kHz on a loaded host), not a number of 1 ms cycles.
        cmd = Torques(7)
        result = loop.run(callback, duration_s=10.0 * args.seconds + 10.0)
        stats = drv.stats.as_dict()
        final = {"error": ctrl.error.tolist(), "task_force": ctrl.task_force.tolist(),
                 "tau_sent": drv._tau_last.tolist(), "x_m": ctrl.x_m.tolist(),
                 "x_d": ctrl.x_d.tolist()}
    m = min(k[0], n)
    t, x = t_log[:m], x_log[:m]
    imp = ctrl.impedance
    M, B, K = (float(np.asarray(a)[axis]) for a in (imp.inertia, imp.damping, imp.stiffness))
    rep: dict[str, Any] = {
        "scenario": args.scenario, "mode": args.mode, "gravity": args.gravity,
        "axis": args.axis, "seconds": args.seconds, "cycles": result.timing["cycles"],
        "faults": [f.as_dict() for f in result.faults], "franka": stats,
        "impedance": {"mass": M, "damping": B, "stiffness": K},
        "ok": not result.faults and stats["reflexes"] == 0, "final": final,
    }
    if len(x) == 0:
        return rep
    dev = x - x[0]
    norm = np.linalg.norm(dev, axis=1)
    rep["max_excursion_mm"] = float(np.max(norm)) * 1e3
    rep["peak_offset_mm"] = [float(v) * 1e3 for v in dev[int(np.argmax(norm))]]
    last = t >= t[-1] - SETTLED_S
    rep["final_offset_mm"] = [float(v) * 1e3 for v in np.mean(dev[last], axis=0)]
    if args.scenario == "push":
        rep["push_n"] = args.push
        rep["expected_mm"] = args.push / K * 1e3
    if args.scenario in ("step", "load"):
        after = t >= step_at
        if np.any(after):
            ts = t[after] - t[after][0]
            xs = x[after, axis] - x[after][0, axis]
            rep["step"] = step_metrics(ts, xs, args.step, M, B, K)
            rep["step"]["other_axes_max_mm"] = float(np.max(np.abs(
                np.delete(x[after] - x[after][0], axis, axis=1)))) * 1e3
            rep["step"]["steady_state_error_mm"] = abs(rep["step"]["final_error_mm"])
    if args.trace:
        rep["trace"] = {"t": t.tolist(), "x": x.tolist()}
    return rep


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bench.franka_scenarios",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", choices=("hold", "push", "step", "load"))
    p.add_argument("--host", default="127.0.0.1", help="the Franka's (or franka-sim's) address")
    p.add_argument("--config", default=None, help="a TOML file's [franka] table")
    p.add_argument("--mode", default="pid", choices=("conventional", "pd", "pid"))
    p.add_argument("--seconds", type=float, default=4.0, help="run time [s]")
    p.add_argument("--axis", default="z", choices=tuple(AXES), help="world axis of step/push")
    p.add_argument("--step", type=float, default=0.03, help="the target's step [m]")
    p.add_argument("--step-at", type=float, default=0.5, help="when the target steps [s]")
    p.add_argument("--push", type=float, default=5.0, help="the push [N]")
    p.add_argument("--gravity", default="removed", choices=GRAVITY,
                   help="test injection: 'kept' / 'doubled' send a wrong gravity removal")
    p.add_argument("--trace", action="store_true", help="include the time and endpoint trace")
    p.add_argument("--json", default="-", help="where the report goes ('-': stdout)")
    return p


def run_in_subprocess(*argv: str, timeout: float = 120.0) -> dict[str, Any]:
    """Run ``python -m bench.franka_scenarios ARGV...`` in its own process; return its report.

    Raises:
        RuntimeError: If the process fails (its output is quoted).
    """
    r = subprocess.run([sys.executable, "-m", "bench.franka_scenarios", *argv, "--json", "-"],
                       cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"franka scenario {argv} exited {r.returncode}:\n{r.stdout}\n"
                           f"{r.stderr[-4000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    rep = run_scenario(args)
    text = json.dumps(rep)
    if args.json == "-":
        print(text)
    else:
        Path(args.json).write_text(text + "\n")
    # pylibfranka's threads sometimes crash the interpreter's teardown (SIGSEGV after the
    # report was written, seen 1 in 3 runs on a loaded host): the run is over, leave at once.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
