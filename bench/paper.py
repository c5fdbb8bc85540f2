"""The paper's experiment (§3.2, Fig. 6) on the simulated geared arm: ``impedance demo``.

The 2-DOF vertical-plane arm (the ARTRA arm with one shoulder joint fixed) holds its endpoint
under the target impedance — horizontal (1.2 kg, 1.2 Hz, ζ 0.2), vertical (2.0 kg, 1.0 Hz, ζ 0.4
or 0.1) — when a 0.5 kg load is put on the end-effector. The vertical endpoint position is
recorded as a step response for the conventional law, the PD and the PID compensator (error
dynamics 2.0 Hz, ζ 0.7), and compared with the ideal target-impedance response to that load.

The ideal response: the target impedance carrying the load, ``(M_o + m) z̈ + B_o ż + K_o z =
−m g`` from rest (the load's weight and inertia are what the wrist sensor feels).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from bench.args import FIGURE_SUFFIXES, bounded_float, int_range, nonnegative_float, output_file
from bench.pool import PoolInterrupted, run_pool
from controller import CompensatorGains, ImpedanceController, TargetImpedance, TaskSpace, load_robot
from rt.sim import PlantConfig, SimulatedArm

MODES = ("conventional", "pd", "pid")
#: The plants the experiment runs on: the project's own (Pinocchio's ABA, ``rt.sim``) or MuJoCo
#: (``rt.mujoco_sim``, built from the same URDF by MuJoCo's importer).
PLANTS = ("pinocchio", "mujoco")
ZETAS = (0.4, 0.1)
G = 9.81  # [m/s²]


@dataclasses.dataclass(frozen=True)
class Experiment:
    """Parameters of the Fig. 6 experiment (SPEC §4); defaults are the paper's."""

    horizontal: tuple[float, float, float] = (1.2, 1.2, 0.2)  # inertia [kg], f [Hz], ζ
    vertical_inertia: float = 2.0  # [kg]
    vertical_frequency_hz: float = 1.0
    compensator_frequency_hz: float = 2.0
    compensator_damping_ratio: float = 0.7
    load_kg: float = 0.5
    control_dt: float = 1e-3  # 1 kHz [s]
    t_load: float = 1.0  # the load is put on at this time [s]
    duration: float = 7.0  # [s]
    settle_band: float = 0.05  # settling: within 5 % of the ideal step
    steady_window: float = 1.0  # steady-state error: mean over the last second [s]
    plant_mass_scale: float = 1.1  # the plant's links are 10 % heavier than the model's
    # Sliding (Coulomb) friction as a fraction of the URDF's 4.08 N·m (3.4 % of rated torque,
    # the paper's *static* specification with joint-torque feedback). [choice] At the full
    # 3.4 % the 0.5 kg load (3.6 N·m at the shoulder) cannot move the arm at all, whereas the
    # paper's Fig. 6 shows it moving: a moving joint under torque feedback sees less. 0.25 gives
    # 1.0 N·m; `impedance demo --friction-scale 1` runs the worst case.
    plant_friction_scale: float = 0.25
    seed: int = 1
    plant_engine: str = "pinocchio"  # one of PLANTS

    def __post_init__(self) -> None:
        if self.plant_engine not in PLANTS:
            raise ValueError(f"plant_engine {self.plant_engine!r}: expected one of {PLANTS}")

    def plant(self) -> PlantConfig:
        """The simulated geared arm of the experiment (SPEC §4): lag, friction, armature, noise."""
        return PlantConfig(mass_scale=self.plant_mass_scale, friction_scale=self.plant_friction_scale)

    def make_arm(self, robot: Any, plant: PlantConfig | None = None) -> Any:
        """The simulated arm on :attr:`plant_engine`, with :meth:`plant` (or ``plant``)."""
        cfg = plant or self.plant()
        if self.plant_engine == "mujoco":
            from rt.mujoco_sim import MujocoArm

            return MujocoArm(robot, cfg, seed=self.seed)
        return SimulatedArm(robot, cfg, seed=self.seed)

    def impedance(self, zeta: float) -> TargetImpedance:
        """The target impedance (x, z), vertical damping ratio ``zeta``."""
        mh, fh, zh = self.horizontal
        return TargetImpedance.from_frequency(
            [mh, self.vertical_inertia], [fh, self.vertical_frequency_hz], [zh, zeta]
        )

    def compensator(self, zeta: float) -> CompensatorGains:
        """The compensator gains designed for :meth:`impedance` ``(zeta)`` (error dynamics)."""
        return CompensatorGains.design(
            self.impedance(zeta), frequency_hz=self.compensator_frequency_hz,
            damping_ratio=self.compensator_damping_ratio,
        )

    def controller(self, robot: Any, zeta: float, mode: str) -> ImpedanceController:
        """The experiment's controller on ``robot``: the ``xz`` task, :meth:`impedance` and
        :meth:`compensator` for ``zeta``, compensator ``mode``."""
        return ImpedanceController(robot, TaskSpace.position("xz"), self.impedance(zeta),
                                   self.compensator(zeta), mode=mode)


def load_step_response(imp: Any, load_kg: float, t_load: float, t: np.ndarray) -> np.ndarray | None:
    """Vertical displacement of a target impedance carrying a load put on at ``t_load``, from rest [m].

    ``(M_o + m) z̈ + B_o ż + K_o z = −m g`` on the impedance's last (vertical) axis (the load's
    weight and inertia are what the wrist sensor feels).

    Returns:
        The response, or None when ``imp`` has no such axis (e.g. None) or the loaded axis is not
        underdamped (the closed form is for 0 ≤ ζ < 1, which is what the paper's experiment uses).
    """
    try:
        m = float(np.asarray(imp.inertia)[-1]) + load_kg
        b = float(np.asarray(imp.damping)[-1])
        k = float(np.asarray(imp.stiffness)[-1])
    except (AttributeError, IndexError, TypeError):
        return None
    wn = math.sqrt(k / m)
    z = b / (2.0 * math.sqrt(k * m))
    if not 0.0 <= z < 1.0:
        return None
    final = -load_kg * G / k
    tau = np.clip(t - t_load, 0.0, None)
    wd = wn * math.sqrt(1.0 - z * z)
    return final * (1.0 - np.exp(-z * wn * tau) * (
        np.cos(wd * tau) + z / math.sqrt(1.0 - z * z) * np.sin(wd * tau)))


def ideal_response(exp: Experiment, zeta: float, t: np.ndarray) -> np.ndarray:
    """Vertical displacement of the ideal target impedance carrying the load, from rest [m].

    Raises:
        ValueError: When the loaded vertical axis is not underdamped (no closed form here).
    """
    resp = load_step_response(exp.impedance(zeta), exp.load_kg, exp.t_load, t)
    if resp is None:
        raise ValueError(f"the loaded vertical axis is not underdamped (zeta {zeta})")
    return resp


def run_case(
    mode: str,
    zeta: float,
    exp: Experiment = Experiment(),
    plant: PlantConfig | None = None,
) -> dict:
    """Simulate one case; returns the metrics and the traces."""
    robot = load_robot("artra2")
    ctrl = exp.controller(robot, zeta, mode)
    arm = exp.make_arm(robot, plant)
    arm.reset()
    dt = exp.control_dt
    n = int(round(exp.duration / dt))
    k_load = int(round(exp.t_load / dt))
    t = np.arange(n) * dt
    z = np.empty(n)
    x = np.empty(n)
    tau_max = 0.0
    finite = True
    s = arm.read()
    ctrl.reset(s.q, s.v)
    for k in range(n):
        if k == k_load:
            arm.attach_payload(exp.load_kg)
        s = arm.read()
        tau = ctrl.update(s.q, s.v, s.wrench, dt if k else 0.0)
        finite &= bool(np.all(np.isfinite(tau)))
        tau_max = max(tau_max, float(np.max(np.abs(tau))))
        arm.step(tau, dt)
        p = arm.endpoint_position()
        x[k], z[k] = p[0], p[2]
    # Displacement from X_d (the target, set where the arm started): sag under the model error
    # before the load counts as error, as it does in the paper's steady-state analysis.
    z_rel = z - z[0]
    ideal = ideal_response(exp, zeta, t)
    return {
        "mode": mode,
        "zeta": zeta,
        **metrics(exp, t, z_rel, ideal, finite),
        "peak_torque_nm": tau_max,
        "trace": {"t": t, "z": z_rel, "z_ideal": ideal, "x": x - x[0]},
    }


def metrics(exp: Experiment, t: np.ndarray, z: np.ndarray, ideal: np.ndarray, finite: bool) -> dict:
    """Peak transient error, steady-state error, settling time, stability (SPEC §4)."""
    after = t >= exp.t_load
    err = z[after] - ideal[after]
    peak = float(np.max(np.abs(err)))
    steady = t >= t[-1] - exp.steady_window
    sse = float(abs(np.mean(z[steady] - ideal[steady])))
    final = float(ideal[-1])
    band = exp.settle_band * abs(final)
    outside = np.flatnonzero(np.abs(z[after] - final) > band)
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == after.sum() - 1:
        settling = None  # never settled within the run
    else:
        settling = float(t[after][outside[-1] + 1] - exp.t_load)
    stable = bool(finite and np.all(np.isfinite(z)) and peak < 10 * abs(final))
    return {
        "peak_error_m": peak,
        "steady_state_error_m": sse,
        "settling_time_s": settling,
        "stable": stable,
    }


def _run(args: tuple[str, float, Experiment]) -> dict:
    return run_case(*args)


def run_all(exp: Experiment = Experiment(), jobs: int | None = None) -> list[dict]:
    """Every (mode, ζ) case, on a local process pool (``jobs=1``: in this process).

    Raises:
        bench.pool.PoolInterrupted: Ctrl-C; the workers are terminated, the finished cases kept.
    """
    cases = [(m, z, exp) for z in ZETAS for m in MODES]
    return run_pool(_run, cases, workers=jobs)


def format_table(results: list[dict]) -> str:
    head = f"{'mode':<13}{'zeta':>5}{'peak err [mm]':>15}{'steady err [mm]':>17}{'settling [s]':>14}{'stable':>8}"
    lines = [head, "-" * len(head)]
    for r in results:
        st = "never" if r["settling_time_s"] is None else f"{r['settling_time_s']:.2f}"
        lines.append(
            f"{r['mode']:<13}{r['zeta']:>5.1f}{1e3 * r['peak_error_m']:>15.2f}"
            f"{1e3 * r['steady_state_error_m']:>17.2f}{st:>14}{str(r['stable']):>8}"
        )
    return "\n".join(lines)


def plot(results: list[dict], path: Path, plant_engine: str = "pinocchio") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(ZETAS), len(MODES), figsize=(12, 6.5), sharex=True, sharey=True)
    titles = {"conventional": "(a) without compensator", "pd": "(b) PD compensator",
              "pid": "(c) PID compensator"}
    for r in results:
        i, j = ZETAS.index(r["zeta"]), MODES.index(r["mode"])
        ax = axes[i][j]
        tr = r["trace"]
        ax.plot(tr["t"], 1e3 * tr["z_ideal"], "k--", lw=1.2, label="ideal response")
        ax.plot(tr["t"], 1e3 * tr["z"], "C0", lw=1.4, label="endpoint (vertical)")
        ax.set_title(f"{titles[r['mode']]}, ζ = {r['zeta']}", fontsize=10)
        ax.grid(alpha=0.3)
        if j == 0:
            ax.set_ylabel("vertical position [mm]")
        if i == len(ZETAS) - 1:
            ax.set_xlabel("time [s]")
        ax.text(0.98, 0.04, f"peak err {1e3 * r['peak_error_m']:.1f} mm\n"
                f"steady err {1e3 * r['steady_state_error_m']:.2f} mm",
                transform=ax.transAxes, ha="right", va="bottom", fontsize=8)
    axes[0][0].legend(loc="upper right", fontsize=8)
    title = "Step response to a 0.5 kg load: simulated geared ARTRA arm, 2 DOF vertical plane"
    if plant_engine != "pinocchio":
        title += f" ({plant_engine} plant)"
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def to_json(results: list[dict]) -> dict:
    return {"cases": [{k: v for k, v in r.items() if k != "trace"} for r in results]}


def main(args: argparse.Namespace) -> int:
    exp = Experiment(duration=args.duration, seed=args.seed,
                     plant_friction_scale=args.friction_scale, plant_engine=args.plant)
    try:
        results = run_all(exp, jobs=args.jobs)
    except PoolInterrupted as stop:
        print(f"Interrupted: {len(stop.done)} of {stop.total} cases finished, {stop.cancelled} "
              "cancelled (no figure or JSON written)")
        if stop.done:
            print(format_table([stop.done[i] for i in sorted(stop.done)]))
        return 130
    print("Paper's experiment (Fig. 6): 0.5 kg load step at t = 1 s, errors against the ideal "
          "target-impedance response" + ("" if args.plant == "pinocchio" else f", {args.plant} plant"))
    print(format_table(results))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(to_json(results), indent=2))
        print(f"wrote {args.json}")
    if args.plot:
        try:
            plot(results, Path(args.plot), exp.plant_engine)
            print(f"wrote {args.plot}")
        except ImportError:
            print("matplotlib is not installed: pip install -e '.[plot]' for the figure",
                  file=sys.stderr)
    return 0 if all(r["stable"] for r in results) else 1


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    # The load goes on at t_load and the steady-state error is the mean over the last
    # steady_window: a shorter run measures neither.
    shortest = Experiment.t_load + Experiment.steady_window
    p = subparsers.add_parser("demo", help="the paper's experiment (Fig. 6) on the simulated arm")
    p.add_argument("--json", metavar="PATH", type=output_file(), help="write the figures as JSON")
    p.add_argument("--plot", metavar="PATH", default="out/fig6.png",
                   type=output_file(FIGURE_SUFFIXES), help="where the figure goes")
    p.add_argument("--duration", type=bounded_float(shortest, 600.0, unit="s"),
                   default=Experiment.duration, help=f"[s] ({shortest:g} to 600)")
    p.add_argument("--seed", type=int_range(0, 2**32 - 1), default=Experiment.seed)
    p.add_argument("--friction-scale", type=nonnegative_float(10.0),
                   default=Experiment.plant_friction_scale,
                   help="plant Coulomb friction as a fraction of the URDF's (3.4%% of rated)")
    p.add_argument("--plant", choices=PLANTS, default="pinocchio",
                   help="the simulated arm: the project's own (Pinocchio) or MuJoCo's")
    p.add_argument("--jobs", type=int_range(1, 256), default=None,
                   help="worker processes (default: all cores)")
    p.set_defaults(func=main)
