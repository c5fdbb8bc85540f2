"""Per-cycle time against the number of joints and the task dimension.

Every arm of ``load_robot`` (2 to 9 DOF), with a 3-D position task and, for arms with six or more
joints, a 6-D pose task (2-DOF arms: the 2-D ``xz`` task). Ours and the C++ floor are timed in
the same run (in alternating blocks per configuration; ours is ``update`` on its default backend,
timed as the latency benchmark times it: the call alone, the arguments fetched before the clock);
the table shows how the cost grows with nv.
The lines fitted to it are per task kind (position: 2-D/3-D, pose: 6-D), since the pose rows
exist only from six joints on and a single line over both would read the task's size as a cost
per joint.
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
    time_rows,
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
    blocks = 2 if quick else 5
    per_block = cycles // blocks
    exe = cpp_floor.ensure_built(allow_build=not quick)
    rows: list[dict[str, Any]] = []
    for name in robot_names():
        robot = load_robot(name)
        inputs = make_inputs(robot.model, robot.q_home, n=1000)
        for task in _tasks_for(robot.nv):
            ctrl = make_controller(robot, task)
            ctrl.reset(inputs.q[0], inputs.v[0])
            ours, floor = [], []
            with cpp_floor.Prepared(robot.model, params_from_controller(ctrl), inputs) as cpp:
                # ours and the floor in alternating blocks: a load change falls on both
                with gc_paused():
                    for _ in range(blocks):
                        ours.append(time_rows(ctrl, inputs, warmup, per_block))
                        if not isinstance(exe, Skipped):
                            floor.append(cpp.run(exe, "time", warmup, per_block)["ns"])
            row: dict[str, Any] = {
                "robot": name, "nq": robot.nq, "nv": robot.nv, "task": task,
                "task_dim": int(ctrl.task.dim), "backend": ctrl.backend,
                "ours": percentiles_us(np.concatenate(ours)),
            }
            if isinstance(exe, Skipped):
                row["cpp_floor"] = exe.to_json()
            else:
                row["cpp_floor"] = percentiles_us(np.concatenate(floor))
                row["ratio_ours_to_cpp_p50"] = row["ours"]["p50"] / row["cpp_floor"]["p50"]
            rows.append(row)
    rows.sort(key=lambda r: (r["nv"], r["task_dim"], r["robot"]))
    return {"config": {"cycles": cycles, "warmup": warmup, "blocks": blocks, "quick": quick},
            "rows": rows,
            "fit_p50_us_vs_nv_per_task_kind": _fit(rows)}


def task_kind(row: dict[str, Any]) -> str:
    """``"pose"`` (6-D task) or ``"position"`` (2-D / 3-D): the fits are per kind."""
    return "pose" if row["task_dim"] == 6 else "position"


def _fit(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Least-squares line p50 = a + b·nv per implementation and per task kind.

    One line over every row would mix the two kinds: the pose rows (6-D task, only on arms with
    six or more joints) cost more because the task is larger, and a single fit turns that step
    into a slope over nv. Within a kind the line says how the cost grows with the joints alone;
    ``mean_p50_us`` per kind (and its ratio, pose over position) how it grows with the task.
    """
    out: dict[str, Any] = {}
    for key in ("ours", "cpp_floor"):
        per_kind: dict[str, Any] = {}
        for kind in ("position", "pose"):
            pts = [(r["nv"], r[key]["p50"]) for r in rows
                   if task_kind(r) == kind and "p50" in r.get(key, {})]
            if not pts:
                continue
            x, y = np.array(pts, dtype=float).T
            fit: dict[str, Any] = {"rows": len(pts), "nv": [int(x.min()), int(x.max())],
                                   "mean_p50_us": float(y.mean())}
            if len(set(x)) >= 2:
                b, a = np.polyfit(x, y, 1)
                fit.update(intercept_us=float(a), slope_us_per_joint=float(b))
            per_kind[kind] = fit
        if "position" in per_kind and "pose" in per_kind:
            per_kind["pose_over_position_mean"] = (per_kind["pose"]["mean_p50_us"]
                                                   / per_kind["position"]["mean_p50_us"])
        if per_kind:
            out[key] = per_kind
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
    for key, per_kind in section["fit_p50_us_vs_nv_per_task_kind"].items():
        for kind in ("position", "pose"):
            f = per_kind.get(kind)
            if f is None:
                continue
            line = (f"  fit {key}, {kind} tasks (nv {f['nv'][0]}–{f['nv'][1]}, {f['rows']} rows): "
                    f"mean p50 {f['mean_p50_us']:.2f} µs")
            if "slope_us_per_joint" in f:
                line += (f"; p50 ≈ {f['intercept_us']:.2f} µs + "
                         f"{f['slope_us_per_joint']:.3f} µs × nv")
            lines.append(line)
        if "pose_over_position_mean" in per_kind:
            lines.append(f"  {key}: pose / position tasks, mean p50: "
                         f"{per_kind['pose_over_position_mean']:.2f}x")
    if any("skipped" in r["cpp_floor"] for r in section["rows"]):
        lines.append("  C++ floor skipped: " + section["rows"][0]["cpp_floor"].get("skipped", ""))
    return "\n".join(lines)
