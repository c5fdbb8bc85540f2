"""Figures (PNG) and the side-by-side comparison of two benchmark JSON files."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

#: Leaf names compared by ``--compare`` (timings, tails, torques, errors, allocations).
COMPARED = ("p50", "p99", "p99_9", "max", "peak_tau_Nm", "peak_qdot_rad_s",
            "tracking_error_max_m", "missed_deadlines", "retained_bytes_per_cycle",
            "peak_transient_bytes")


def flatten(obj: Any, prefix: str = "") -> dict[str, float]:
    """Numeric leaves of a report as ``{"a.b.c": value}`` (time series left out).

    Args:
        obj: A report (or part of one).
        prefix: Path so far.

    Returns:
        The leaves whose name is in :data:`COMPARED`.
    """
    out: dict[str, float] = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k in ("series", "config"):
                continue
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            key = v.get("robot", str(i)) + "/" + v.get("task", "") if isinstance(v, dict) else str(i)
            out.update(flatten(v, f"{prefix}[{key}]"))
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        if prefix.rsplit(".", 1)[-1] in COMPARED:
            out[prefix] = float(obj)
    return out


def compare(path_a: str | Path, path_b: str | Path) -> str:
    """Two runs side by side: every compared figure present in both, with B / A.

    Args:
        path_a: First JSON report.
        path_b: Second JSON report.

    Returns:
        The table as text.
    """
    a = flatten(json.loads(Path(path_a).read_text()))
    b = flatten(json.loads(Path(path_b).read_text()))
    keys = [k for k in a if k in b]
    width = max((len(k) for k in keys), default=10)
    lines = [f"A = {path_a}", f"B = {path_b}",
             f"{'figure':<{width}}  {'A':>12}  {'B':>12}  {'B/A':>7}"]
    for k in keys:
        ra = a[k]
        rb = b[k]
        ratio = f"{rb / ra:7.2f}" if ra not in (0.0,) and math.isfinite(ra) else "      —"
        lines.append(f"{k:<{width}}  {ra:12.4g}  {rb:12.4g}  {ratio}")
    only = sorted(set(a) ^ set(b))
    if only:
        lines.append(f"({len(only)} figures present in only one of the files)")
    return "\n".join(lines)


def _bars(ax: Any, groups: int, series: dict[str, list[float] | None], width: float) -> None:
    """Grouped bars: in each of ``groups`` groups, one bar per series, side by side about the group.

    A series that is None keeps its slot in the groups empty (and has no legend entry).
    """
    n = len(series)
    for j, (label, values) in enumerate(series.items()):
        if values is not None:
            ax.bar([i + width * (j - (n - 1) / 2) for i in range(groups)], values, width,
                   label=label)


def _save(fig: Any, path: Path, written: list[Path]) -> None:
    """Lay out, write (110 dpi) and close ``fig``; append ``path`` to ``written``."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    written.append(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_all(report: dict[str, Any], out_dir: str | Path) -> list[Path]:
    """Write one PNG per benchmark section present in ``report``.

    Args:
        report: The full report (sections ``latency``, ``jitter``, ``singularity``, ``scale``).
        out_dir: Directory for the figures (created).

    Returns:
        The files written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    lat = report.get("latency")
    if lat:
        robots = list(lat["robots"])
        fig, axes = plt.subplots(1, len(robots), figsize=(4.5 * len(robots), 4), squeeze=False)
        for ax, name in zip(axes[0], robots):
            impls = {k: v for k, v in lat["robots"][name]["implementations"].items()
                     if "p50" in v and "same_as" not in v}  # an alias is the same bar again
            keys = list(impls)
            _bars(ax, len(keys), {stat.replace("_", "."): [impls[k][stat] for k in keys]
                                  for stat in ("p50", "p99", "p99_9")}, 0.27)
            ax.set_xticks(list(range(len(keys))), keys, rotation=35, ha="right", fontsize=7)
            ax.set_yscale("log")
            ax.set_ylabel("cycle time [µs]")
            ax.set_title(f"{name} (nv={lat['robots'][name]['nv']})")
            ax.legend(fontsize=8)
        _save(fig, out / "latency.png", written)

    jit = report.get("jitter")
    if jit:
        periods = list(jit["periods"])
        fig, axes = plt.subplots(1, len(periods), figsize=(5 * len(periods), 4), squeeze=False)
        for ax, key in zip(axes[0], periods):
            p = jit["periods"][key]
            stats = ("p50", "p99", "p99_9", "max")
            names = [n for n in ("cyclictest", "ours", "native_loop", "native_loop_busy_wait")
                     if n in p]
            _bars(ax, len(stats), {name: [p[name][s] for s in stats] if "p50" in p[name] else None
                                   for name in names}, 0.8 / len(names))
            ax.set_xticks(range(4), [s.replace("_", ".") for s in stats])
            ax.set_yscale("log")
            ax.set_ylabel("wake-up latency [µs]")
            ax.set_title(f"{key}")
            ax.legend(fontsize=8)
        _save(fig, out / "jitter.png", written)

    sing = report.get("singularity")
    if sing:
        scenes = list(sing["scenes"])
        fig, axes = plt.subplots(1, len(scenes), figsize=(5 * len(scenes), 4.2), squeeze=False)
        for ax, key in zip(axes[0], scenes):
            for law, r in sing["scenes"][key]["laws"].items():
                s = r["series"]
                pts = [(a, b) for a, b in zip(s["sigma_min"], s["tau_abs_max_Nm"])
                       if a is not None and b is not None and math.isfinite(a) and math.isfinite(b)
                       and a > 0 and b > 0]
                if pts:
                    ax.scatter(*zip(*pts), s=6, label=law)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("σ_min(J)")
            ax.set_ylabel("max_j |τ_j| commanded [N·m]")
            ax.set_title(key, fontsize=9)
            ax.legend(fontsize=7)
        _save(fig, out / "singularity_tau_vs_sigma.png", written)

    sc = report.get("scale")
    if sc:
        fig, ax = plt.subplots(figsize=(6, 4))
        for impl, marker in (("ours", "o"), ("cpp_floor", "s")):
            for dim in sorted({r["task_dim"] for r in sc["rows"]}):
                pts = [(r["nv"], r[impl]["p50"]) for r in sc["rows"]
                       if r["task_dim"] == dim and "p50" in r.get(impl, {})]
                if pts:
                    ax.plot(*zip(*sorted(pts)), marker=marker, linestyle="none",
                            label=f"{impl}, task dim {dim}")
        ax.set_yscale("log")
        ax.set_xlabel("nv (joints)")
        ax.set_ylabel("p50 cycle time [µs]")
        ax.legend(fontsize=8)
        _save(fig, out / "scale.png", written)
    return written
