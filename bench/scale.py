"""Per-cycle time against the number of joints and the task dimension.

Every arm of ``load_robot`` (2 to 9 DOF), with a 3-D position task and, for arms with six or more
joints, a 6-D pose task (2-DOF arms: the 2-D ``xz`` task). Ours and the C++ floor are timed in
the same run (interleaved per configuration); the table shows how the cost grows with nv.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bench import cpp_floor
from bench.common import (
    Skipped,
    gc_paused,
    make_controller,
    make_inputs,
    params_from_controller,
    percentiles_us,
    stepper,
    time_cycles,
)


def _tasks_for(nv: int) -> list[str]:
    if nv == 2:
        return ["xz"]
    return ["xyz", "pose"] if nv >= 6 else ["xyz"]


def run(quick: bool = False) -> dict[str, Any]:
    """The scaling benchmark.

    Args:
        quick: Short mode (1 000 cycles per configuration; C++ floor only if already built).

    Returns:
        The ``scale`` section: one row per (robot, task).
    """
    from controller import load_robot, robot_names

    cycles = 1000 if quick else 10000
    warmup = 200 if quick else 1000
    exe = cpp_floor.ensure_built(allow_build=not quick)
    rows: list[dict[str, Any]] = []
    for name in robot_names():
        robot = load_robot(name)
        inputs = make_inputs(robot.model, robot.q_home, n=1000)
        for task in _tasks_for(robot.nv):
            ctrl = make_controller(robot, task)
            ctrl.reset(inputs.q[0], inputs.v[0])
            step = stepper(ctrl, inputs)
            with gc_paused():
                ns = time_cycles(step, len(inputs), warmup, cycles)
            row: dict[str, Any] = {
                "robot": name, "nq": robot.nq, "nv": robot.nv, "task": task,
                "task_dim": int(ctrl.task.dim), "ours": percentiles_us(ns),
            }
            if isinstance(exe, Skipped):
                row["cpp_floor"] = exe.to_json()
            else:
                params = params_from_controller(ctrl)
                out = cpp_floor.run(exe, robot.model, params, inputs, "time", warmup, cycles)
                row["cpp_floor"] = percentiles_us(out["ns"])
                row["ratio_ours_to_cpp_p50"] = row["ours"]["p50"] / row["cpp_floor"]["p50"]
            rows.append(row)
    rows.sort(key=lambda r: (r["nv"], r["task_dim"], r["robot"]))
    fit = _fit(rows)
    return {"config": {"cycles": cycles, "warmup": warmup, "quick": quick}, "rows": rows,
            "fit_p50_us_vs_nv": fit}


def _fit(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Least-squares line p50 = a + b·nv, per implementation (over every row)."""
    out: dict[str, Any] = {}
    for key in ("ours", "cpp_floor"):
        pts = [(r["nv"], r[key]["p50"]) for r in rows if "p50" in r.get(key, {})]
        if len(pts) >= 2:
            x, y = np.array(pts, dtype=float).T
            b, a = np.polyfit(x, y, 1)
            out[key] = {"intercept_us": float(a), "slope_us_per_joint": float(b)}
    return out


def format_report(section: dict[str, Any]) -> str:
    """Human-readable table of a scale section."""
    lines = ["scale: per-cycle time vs joints [µs, p50 / p99]"]
    lines.append(f"  {'robot':<16}{'nv':>3} {'task':>5} {'ours p50':>9} {'p99':>8}"
                 f" {'C++ p50':>8} {'p99':>7} {'ours/C++':>9}")
    for r in section["rows"]:
        c = r["cpp_floor"]
        ctxt = (f"{c['p50']:8.2f} {c['p99']:7.2f} {r['ratio_ours_to_cpp_p50']:8.1f}x"
                if "p50" in c else "  C++ skipped")
        lines.append(f"  {r['robot']:<16}{r['nv']:>3} {r['task']:>5} {r['ours']['p50']:9.2f}"
                     f" {r['ours']['p99']:8.2f} {ctxt}")
    for key, f in section["fit_p50_us_vs_nv"].items():
        lines.append(f"  fit {key}: p50 ≈ {f['intercept_us']:.2f} µs + "
                     f"{f['slope_us_per_joint']:.3f} µs × nv")
    if any("skipped" in r["cpp_floor"] for r in section["rows"]):
        lines.append("  C++ floor skipped: " + section["rows"][0]["cpp_floor"].get("skipped", ""))
    return "\n".join(lines)
