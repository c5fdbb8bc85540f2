"""``impedance contact``: contact stability of one task axis (SPEC §5, Fig. 7).

The paper (§IV(4), Fig. 7) warns that the compensator U_c closes a loop through the wrist force
sensor, which is not collocated with the actuators, so raising its gains makes contact with a
stiff environment unstable. This sub-command builds the linear model of one task axis in contact
(:mod:`controller.contact`, the library: the model, the root locus, the critical gain scale s*,
the loop zeros), prints s* against the environment stiffness k_e and the loop zeros in the right
half-plane, and with ``--sim`` checks the prediction on the simulated arm against a wall
(:mod:`bench.contact_sim`; ``--plant mujoco``: on MuJoCo's own contact solver). ``--json`` and
``--plot`` write the figures.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from bench.args import int_range, nonnegative_float, output_dir, output_file, positive_float
from controller.contact import (  # re-exported: the library's names, for older imports
    ACCEL_FILTER_HZ,
    ACTUATOR_BANDWIDTH_HZ,
    ENV_DAMPING_RATIO,
    SAMPLE_PERIOD_S,
    SENSOR_BANDWIDTH_HZ,
    ContactAxis,
    Environment,
    FloatArray,
    closed_loop_poles,
    critical_gain_curve,
    critical_gain_scale,
    effective_mass,
    growth_rate,
    identify_modes,
    locus_of,
    loop_zeros,
    root_locus,
    stability_margin,
    state_matrix,
    state_names,
    state_space,
    zeros_of,
)

__all__ = [
    "ACCEL_FILTER_HZ",
    "ContactAxis",
    "Environment",
    "SENSOR_BANDWIDTH_HZ",
    "add_parser",
    "analyse",
    "closed_loop_poles",
    "critical_gain_curve",
    "critical_gain_scale",
    "effective_mass",
    "growth_rate",
    "identify_modes",
    "loop_zeros",
    "plot",
    "root_locus",
    "run",
    "stability_margin",
    "state_matrix",
    "state_space",
]

# --- the `impedance contact` sub-command -----------------------------------------------------


def analyse(
    axis: ContactAxis,
    stiffnesses: FloatArray,
    locus_stiffnesses: Sequence[float],
    gain_scales: FloatArray,
    damping_ratio: float = ENV_DAMPING_RATIO,
) -> dict[str, Any]:
    """Everything the sub-command reports, as JSON-ready data.

    Returns:
        ``{"axis": {...}, "env_damping_ratio", "critical": {"stiffness", "gain_scale"},
        "root_locus": [{"stiffness", "damping", "gain_scale_star", "gain_scales", "poles_real",
        "poles_imag", "zeros_real", "zeros_imag", "states"}...]}``.
    """
    s_star = critical_gain_curve(stiffnesses, axis, damping_ratio=damping_ratio)
    loci = []
    for k in locus_stiffnesses:
        env = Environment.with_damping_ratio(k, damping_ratio, axis.mass)
        system = state_space(axis, env)  # one assembly for the locus and the zeros
        poles = locus_of(system, gain_scales)
        zeros = zeros_of(system)
        loci.append({
            "stiffness": float(k),
            "damping": env.damping,
            "gain_scale_star": critical_gain_scale(k, axis, damping_ratio=damping_ratio),
            "gain_scales": gain_scales.tolist(),
            "poles_real": poles.real.tolist(),
            "poles_imag": poles.imag.tolist(),
            "zeros_real": zeros.real.tolist(),
            "zeros_imag": zeros.imag.tolist(),
            "states": list(state_names(axis)),
        })
    return {
        "axis": asdict(axis),
        "env_damping_ratio": damping_ratio,
        "critical": {
            "stiffness": stiffnesses.tolist(),
            "gain_scale": [None if not math.isfinite(v) else float(v) for v in s_star],
        },
        "root_locus": loci,
    }


def plot(result: dict[str, Any], out_dir: Path) -> list[Path]:
    """Write ``contact_root_locus.png`` and ``contact_critical_gain.png`` into ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import colors

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    loci = result["root_locus"]
    fig, axes = plt.subplots(1, len(loci), figsize=(5.0 * len(loci), 4.5), squeeze=False)
    for ax, loc in zip(axes[0], loci, strict=True):
        scales = np.asarray(loc["gain_scales"])
        pr, pi = np.asarray(loc["poles_real"]), np.asarray(loc["poles_imag"])
        norm = colors.LogNorm(vmin=scales.min(), vmax=scales.max())
        for j in range(pr.shape[1]):
            sc = ax.scatter(pr[:, j], pi[:, j], c=scales, norm=norm, s=4, cmap="viridis")
        ax.plot(pr[0], pi[0], "kx", ms=6, label=f"s = {scales[0]:.3g}")
        ax.plot(loc["zeros_real"], loc["zeros_imag"], "o", mfc="none", mec="r", label="loop zeros")
        ax.axvline(0.0, color="k", lw=0.8)
        s_star = loc["gain_scale_star"]
        title = f"k_e = {loc['stiffness']:.3g} N/m, s* = " + (
            f"{s_star:.3g}" if s_star is not None and math.isfinite(s_star) else "∞"
        )
        ax.set_title(title)
        ax.set_xlabel("Re λ [1/s]")
        ax.set_ylabel("Im λ [rad/s]")
        lim = max(60.0, 1.5 * float(np.abs(pi).max(initial=0.0)))
        ax.set_ylim(-lim, lim)
        ax.set_xlim(max(float(pr.min()), -4.0 * 2 * math.pi * result["axis"]["actuator_bandwidth_hz"]),
                    max(10.0, 1.2 * float(pr.max())))
        ax.legend(loc="lower left", fontsize=8)
        fig.colorbar(sc, ax=ax, label="gain scale s")
    fig.suptitle("Closed-loop poles of one contact axis as the compensator gains are scaled")
    fig.tight_layout()
    p = out_dir / "contact_root_locus.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    paths.append(p)

    crit = result["critical"]
    k = np.asarray(crit["stiffness"])
    s = np.array([np.nan if v is None else v for v in crit["gain_scale"]], dtype=float)
    fig, ax = plt.subplots(figsize=(6.0, 4.5))
    ax.loglog(k, s, "o-", ms=3)
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="design gains (s = 1)")
    ax.set_xlabel("environment stiffness k_e [N/m]")
    ax.set_ylabel("critical gain scale s*")
    ax.set_title("Compensator gain scale at the contact-stability limit")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    p = out_dir / "contact_critical_gain.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    paths.append(p)
    return paths


def _axis_from_args(args: argparse.Namespace) -> tuple[ContactAxis, dict[str, Any]]:
    info: dict[str, Any] = {}
    if args.effective_mass is not None:
        mass = args.effective_mass
        model_mass = args.model_mass
        info["mass_source"] = "--effective-mass"
    else:
        from controller.robots import load_robot

        robot = load_robot(args.robot)
        model = robot.model
        direction = {"x": [1.0, 0.0, 0.0], "y": [0.0, 1.0, 0.0], "z": [0.0, 0.0, 1.0]}[args.axis]
        q = robot.q_home
        model_mass = effective_mass(model, model.createData(), q, robot.frame_id, direction)
        plant = robot.copy_model()
        plant.armature[:] = args.armature
        mass = effective_mass(plant, plant.createData(), q, robot.frame_id, direction)
        if args.model_mass is not None:
            model_mass = args.model_mass
        info.update(mass_source=f"{robot.name} at q_home, axis {args.axis}",
                    q=q.tolist(), armature=args.armature)
    axis = ContactAxis.from_design(
        mass,
        inertia=args.inertia, frequency_hz=args.frequency, damping_ratio=args.damping_ratio,
        comp_frequency_hz=args.comp_frequency, comp_damping_ratio=args.comp_damping_ratio,
        mode=args.mode,
        model_mass=model_mass,
        actuator_bandwidth_hz=args.actuator_hz,
        sensor_bandwidth_hz=None if args.sensor_hz is None or args.sensor_hz <= 0 else args.sensor_hz,
        accel_filter_hz=None if args.accel_filter_hz <= 0 else args.accel_filter_hz,
        delay_s=args.delay,
        sample_period_s=None if args.sample_period <= 0 else args.sample_period,
    )
    return axis, info


def run(args: argparse.Namespace) -> int:
    """Entry point of ``impedance contact``: print the table, write JSON and plots if asked."""
    axis, info = _axis_from_args(args)
    stiff = np.geomspace(args.k_min, args.k_max, args.points)
    scales = np.geomspace(args.s_min, args.s_max, args.locus_points)
    result = analyse(axis, stiff, args.locus_stiffness, scales, damping_ratio=args.env_damping_ratio)
    result["setup"] = info
    print(repr(axis))
    print(f"environment damping ratio ζ_e = {args.env_damping_ratio:g} (b_e = 2 ζ_e √(k_e m))")
    print(f"{'k_e [N/m]':>12}  {'s*':>10}  {'K_p* [N/m]':>11}  {'K_v* [N·s/m]':>12}")
    for k, s in zip(result["critical"]["stiffness"], result["critical"]["gain_scale"], strict=True):
        if s is None:
            print(f"{k:12.4g}  {'> s_max':>10}")
        else:
            print(f"{k:12.4g}  {s:10.4g}  {s * axis.kp:11.4g}  {s * axis.kv:12.4g}")
    for loc in result["root_locus"]:
        z = np.asarray(loc["zeros_real"]) + 1j * np.asarray(loc["zeros_imag"])
        rhp = z[z.real > 0]
        print(f"k_e = {loc['stiffness']:.4g} N/m: loop zeros in the right half-plane: "
              + (", ".join(f"{v:.4g}" for v in rhp) if rhp.size else "none"))
    if args.sim:
        from bench.contact_sim import run_sim

        run_sim(args, result)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
        print(f"wrote {args.json}")
    if args.plot is not None:
        for p in plot(result, args.plot):
            print(f"wrote {p}")
        if args.sim:
            from bench.contact_sim import plot_sim

            print(f"wrote {plot_sim(result, args.plot)}")
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``contact`` on an ``argparse`` sub-parsers object; sets ``func=run``.

    Every number is checked at parse time (:mod:`bench.args`): finite, and within bounds that
    are physical limits or far beyond them (a typo, not a design, e.g. 1e9 Hz), so that a bad
    value is one line of error and exit code 2, not a traceback.
    """
    from controller.robots import robot_names

    hz = positive_float(1e5, unit="Hz")
    ratio = nonnegative_float(100.0)
    stiffness = positive_float(1e10, unit="N/m")
    scale = positive_float(1e6)
    p = subparsers.add_parser(
        "contact",
        help="contact-stability analysis: root locus and critical compensator gain vs k_e",
        description=(__doc__ or "").split("\n\n")[0],
    )
    src = p.add_argument_group("arm")
    src.add_argument("--robot", default="artra2", choices=robot_names(), metavar="NAME",
                     help=f"arm short name (default: artra2): {', '.join(robot_names())}")
    src.add_argument("--axis", choices=("x", "y", "z"), default="z", help="world axis in contact")
    src.add_argument("--armature", type=nonnegative_float(1e3, unit="kg·m²"), default=0.04,
                     help="plant reflected rotor inertia per joint [kg·m²] (default 0.04)")
    src.add_argument("--effective-mass", type=positive_float(1e4, unit="kg"), default=None,
                     help="plant effective mass [kg]; overrides --robot")
    src.add_argument("--model-mass", type=positive_float(1e4, unit="kg"), default=None,
                     help="controller's effective mass m̂ [kg] (default: from the nominal model)")
    law = p.add_argument_group("law (SPEC §3; defaults: the paper's vertical axis)")
    law.add_argument("--inertia", type=positive_float(1e4, unit="kg"), default=2.0, help="M_o [kg]")
    law.add_argument("--frequency", type=positive_float(1e3, unit="Hz"), default=1.0,
                     help="target frequency [Hz]")
    law.add_argument("--damping-ratio", type=ratio, default=0.4, help="target damping ratio")
    law.add_argument("--comp-frequency", type=positive_float(1e3, unit="Hz"), default=2.0,
                     help="error dynamics [Hz]")
    law.add_argument("--comp-damping-ratio", type=positive_float(100.0), default=0.7)
    law.add_argument("--mode", choices=("pd", "pid"), default="pd", help="Fig. 7 is PD")
    dyn = p.add_argument_group("loop dynamics")
    dyn.add_argument("--actuator-hz", type=hz, default=ACTUATOR_BANDWIDTH_HZ)
    dyn.add_argument("--sensor-hz", type=nonnegative_float(1e5, unit="Hz"),
                     default=SENSOR_BANDWIDTH_HZ,
                     help="force-sensor bandwidth [Hz] (default: ideal); 0: ideal")
    dyn.add_argument("--accel-filter-hz", type=nonnegative_float(1e5, unit="Hz"),
                     default=ACCEL_FILTER_HZ, help="0: ideal")
    dyn.add_argument("--delay", type=nonnegative_float(1.0, unit="s"), default=0.0,
                     help="extra delay [s] (continuous model only, Padé)")
    dyn.add_argument("--sample-period", type=nonnegative_float(1.0, unit="s"),
                     default=SAMPLE_PERIOD_S,
                     help="control period [s] (default 1e-3); 0: continuous-time model")
    env = p.add_argument_group("environment and sweep")
    env.add_argument("--env-damping-ratio", type=ratio, default=ENV_DAMPING_RATIO)
    env.add_argument("--k-min", type=stiffness, default=1e3, help="[N/m]")
    env.add_argument("--k-max", type=stiffness, default=1e5, help="[N/m]")
    env.add_argument("--points", type=int_range(1, 10_000), default=21)
    env.add_argument("--locus-stiffness", type=stiffness, nargs="+", default=[1e3, 1e4, 1e5])
    env.add_argument("--s-min", type=scale, default=1e-2)
    env.add_argument("--s-max", type=scale, default=300.0)
    env.add_argument("--locus-points", type=int_range(1, 100_000), default=300)
    sim = p.add_argument_group("nonlinear check (simulated arm against a wall)")
    sim.add_argument("--sim", action="store_true",
                     help="also simulate: boundary vs prediction, scheduling, QP vs clip")
    sim.add_argument("--sim-stiffness", type=stiffness, nargs="+",
                     default=[1e3, 3e3, 1e4, 3e4, 1e5],
                     help="[N/m]; the last one is the rigid wall of the scheduling comparison")
    sim.add_argument("--sim-refinements", type=int_range(0, 20), default=1,
                     help="runs refining the simulated boundary after the ±20 %% bracket")
    sim.add_argument("--high-scale", type=scale, default=30.0,
                     help="fixed high gain scale of the scheduling comparison")
    sim.add_argument("--plant", choices=("pinocchio", "mujoco"), default="pinocchio",
                     help="the simulated arm: the project's (a spring-damper wall in Python) or "
                          "MuJoCo's (a sphere on a plane, MuJoCo's contact solver)")
    out = p.add_argument_group("output")
    out.add_argument("--json", type=output_file(), default=None, metavar="PATH")
    out.add_argument("--plot", type=output_dir(), default=None, metavar="DIR")
    p.set_defaults(func=run)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry (``python -m bench.contact``), the same as ``impedance contact``."""
    parser = argparse.ArgumentParser(prog="impedance")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parser(sub)
    args = parser.parse_args(["contact", *(sys.argv[1:] if argv is None else argv)])
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
