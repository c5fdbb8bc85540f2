"""``impedance bench``: latency, jitter, singularity and scale benchmarks, JSON, plots, compare.

Usage::

    impedance bench all --quick --json out.json --plot figs/
    impedance bench latency
    impedance bench --compare A.json B.json

Benchmarks print figures; they never assert timings. Each writes one section of the JSON report.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

from bench.args import UsageError, input_file, int_range, output_dir, output_file, positive_float

BENCHMARKS = ("latency", "jitter", "singularity", "scale")


def _module(name: str) -> Any:
    import importlib

    return importlib.import_module(f"bench.{name}")


def machine_info() -> dict[str, Any]:
    """Where the figures were measured."""
    import numpy as np
    import pinocchio as pin

    info: dict[str, Any] = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "pinocchio": pin.__version__,
        "numpy": np.__version__,
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    try:
        import mujoco

        info["mujoco"] = mujoco.__version__
    except ImportError:
        info["mujoco"] = None
    try:
        import os

        info["cpus"] = os.cpu_count()
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    info["cpu"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info["packages"] = package_versions()
    return info


#: The distributions whose versions a figure can depend on (a validation verdict flipped with
#: the packages once, and the versions before were not on record: docs/VALIDATION.md).
PACKAGES = ("impedance-pid", "pin", "numpy", "scipy", "proxsuite", "example-robot-data",
            "mujoco", "nanobind")


def package_versions() -> dict[str, str | None]:
    """The installed version of each of :data:`PACKAGES` (None where it is not installed)."""
    from importlib import metadata

    out: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def run_benchmarks(which: str, quick: bool, priority: int | None = None,
                   duration: float | None = None, echo: bool = True) -> dict[str, Any]:
    """Run one benchmark or all of them.

    Args:
        which: ``latency``, ``jitter``, ``singularity``, ``scale`` or ``all``.
        quick: Short mode.
        priority: SCHED_FIFO priority for the jitter benchmark.
        duration: Seconds per period and tool for the jitter benchmark.
        echo: Print each section's table as it completes.

    Returns:
        The report: ``{"machine": ..., "<benchmark>": section, "elapsed_s": ...}``.
    """
    names = BENCHMARKS if which == "all" else (which,)
    report: dict[str, Any] = {"machine": machine_info(), "quick": quick}
    elapsed: dict[str, float] = {}
    for name in names:
        mod = _module(name)
        t0 = time.perf_counter()
        if name == "jitter":
            kwargs: dict[str, Any] = {"quick": quick, "duration_s": duration}
            if priority is not None:
                kwargs["priority"] = priority
            section = mod.run(**kwargs)
        else:
            section = mod.run(quick=quick)
        elapsed[name] = time.perf_counter() - t0
        report[name] = section
        if echo:
            print(mod.format_report(section))
            print(f"  ({elapsed[name]:.1f} s)\n", flush=True)
    report["elapsed_s"] = elapsed
    return report


def main(args: argparse.Namespace) -> int:
    """Entry point of ``impedance bench``."""
    from bench import report as rep

    if args.compare:
        for path in args.compare:  # a file that is not a report is the user's, not a bug
            try:
                doc = json.loads(Path(path).read_text())
            except (OSError, ValueError) as exc:
                raise UsageError(f"--compare: {path} is not a JSON report: {exc}") from None
            if not isinstance(doc, dict):
                raise UsageError(f"--compare: {path} is not a JSON report (not an object)")
        print(rep.compare(*args.compare))
        return 0
    result = run_benchmarks(args.which, args.quick, args.priority, args.duration)
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=1, allow_nan=False) + "\n")
        print(f"wrote {path}")
    if args.plot:
        for f in rep.plot_all(result, args.plot):
            print(f"wrote {f}")
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``impedance bench``.

    Args:
        subparsers: The ``add_subparsers()`` object of the ``impedance`` parser.

    Returns:
        The ``bench`` sub-parser.
    """
    p = subparsers.add_parser(
        "bench", help="latency, jitter, singularity and scaling benchmarks",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("which", nargs="?", default="all", choices=(*BENCHMARKS, "all"),
                   help="benchmark to run (default: all)")
    p.add_argument("--json", metavar="PATH", type=output_file(),
                   help="write the report (one section per benchmark)")
    p.add_argument("--plot", metavar="DIR", type=output_dir(), help="write PNG figures into DIR")
    p.add_argument("--quick", action="store_true",
                   help="short mode for CI (all: under about a minute; the C++ floor is only "
                        "timed if already built)")
    p.add_argument("--compare", nargs=2, metavar=("A.json", "B.json"), type=input_file(),
                   help="set two reports side by side instead of running")
    p.add_argument("--priority", type=int_range(1, 99), default=None,
                   help="SCHED_FIFO priority for the jitter benchmark, 1 to 99 (default 80)")
    p.add_argument("--duration", type=positive_float(3600.0, unit="s"), default=None,
                   help="jitter: seconds per period and tool (default 10, quick 2)")
    p.set_defaults(func=main)
    return p


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="impedance")
    sub = parser.add_subparsers(dest="command")
    add_parser(sub)
    ns = parser.parse_args(["bench", *sys.argv[1:]])
    sys.exit(ns.func(ns))
