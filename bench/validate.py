"""``impedance validate``: the controller against arms built differently from its model.

The sub-command: its arguments, the pool (a local process pool with progress on stderr, or a
Dask distributed cluster with ``--scheduler tcp://HOST:PORT``, ``pip install
'impedance-pid[dask]'``), the printed table and the JSON. The design rules and the battery are
library code, :mod:`controller.validation` (:mod:`~controller.validation.design`,
:mod:`~controller.validation.battery`); their names stay importable from here.
"""

from __future__ import annotations

import argparse
import dataclasses
import fnmatch
import functools
import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bench.args import (
    UsageError,
    float_list,
    input_file,
    int_range,
    joint_lock,
    output_file,
    scheduler_address,
)
from bench.pool import PoolInterrupted, run_pool
from controller import robot_names
from controller.analysis import _jacobian  # noqa: F401  (re-exported: tests use val._jacobian)
from controller.errors import ConfigError
from controller.transmissions import POLICIES
from controller.validation.arms import ALL_ARMS, VARIANT_ARMS, ArmJob, all_jobs  # noqa: F401
from controller.validation.battery import (  # noqa: F401  (the old names of bench.validate)
    FORCE_S,
    GROWTH_FLOOR_M,
    GROWTH_FLOOR_RAD_S,
    HOLD_S,
    MODES,
    MOVE_FRACTION,
    NULL_DRIFT_MAX_RAD,
    SATURATION_MAX,
    SINGULAR_S,
    SPEED_MAX_RAD_S,
    SSE_FLOOR_M,
    SSE_RATIO,
    STIFFNESS_TOL_PCT,
    TRACK_REST_S,
    TRACK_S,
    WINDOW_S,
    Trace,
    _failed_record,
    _growing,
    _safe_validate,
    _stable,
    approach_singular,
    closed_loop,
    hold_and_force_step,
    summarise,
    track,
    validate_arm,
)
from controller.validation.design import (  # noqa: F401  (the old names of bench.validate)
    ARMATURE_FRACTION,
    CONTROL_DT,
    FRICTION_GRAVITY_FRACTION,
    FRICTION_MARGIN,
    PHYSICS_DT,
    PLANT_MASS_SCALE,
    PLANTS,
    URDF_FRICTION_SCALE,
    Setup,
    _controller,
    controller_for,
    design,
    design_plant_model,
    friction_band,
    hold_direction,
    plant_for,
    plant_friction,
    plant_robot,
    singular_configuration,
    task_for,
)
from controller.validation.discover import example_robot_data_jobs, urdf_dir_jobs
from controller.variants import VARIANTS


def input_dir() -> Any:
    """argparse type: a directory that exists (``--urdf-dir``)."""

    def parse(text: str) -> Path:
        path = Path(text).expanduser()
        if not path.is_dir():
            raise argparse.ArgumentTypeError(f"{text!r}: no such directory")
        return path

    parse.__name__ = "input directory"
    return parse


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


# ----------------------------------------------------------------------------------------------
# executors
# ----------------------------------------------------------------------------------------------
def _progress(done: int, total: int, label: str, start: float, stream: Any) -> None:
    width = 24
    fill = int(round(width * done / total))
    stream.write(f"\r[{'#' * fill}{'.' * (width - fill)}] {done}/{total} "
                 f"{time.perf_counter() - start:6.1f} s  {label:<28}")
    if done == total:
        stream.write("\n")
    stream.flush()


def run_local(jobs: Sequence[ArmJob], workers: int | None = None, progress: bool = True,
              design_only: bool = False) -> list[dict[str, Any]]:
    """Every job on a local process pool (``workers=1``: in this process); ``design_only``:
    each arm's design (``design_record``), no battery.

    Raises:
        bench.pool.PoolInterrupted: Ctrl-C: the workers are terminated; it carries the records
            that were complete.
    """
    start = time.perf_counter()

    def report(i: int, record: dict[str, Any], n_done: int) -> None:
        if progress:
            _progress(n_done, len(jobs), jobs[i].label, start, sys.stderr)

    fn = functools.partial(_safe_validate, design_only=True) if design_only else _safe_validate
    return run_pool(fn, jobs, workers, on_done=report)


def run_dask(jobs: Sequence[ArmJob], scheduler: Any, progress: bool = True) -> list[dict[str, Any]]:
    """Every job on a Dask distributed cluster.

    Args:
        jobs: The sweep.
        scheduler: ``tcp://HOST:PORT`` of a running scheduler, or a ``distributed.Client`` /
            ``LocalCluster`` object.
        progress: Progress on stderr.

    Raises:
        ImportError: Dask distributed is not installed (``pip install 'impedance-pid[dask]'``).
    """
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError as exc:
        raise ImportError(
            "--scheduler needs Dask distributed: pip install 'impedance-pid[dask]'"
        ) from exc
    own = not isinstance(scheduler, Client)
    client = Client(scheduler) if own else scheduler
    start = time.perf_counter()
    futures: list[Any] = []
    results: dict[int, dict[str, Any]] = {}
    try:
        futures = client.map(_safe_validate, list(jobs), pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in dask_completed(futures):
            i = index[fut.key]
            results[i] = fut.result()
            if progress:
                _progress(len(results), len(jobs), jobs[i].label, start, sys.stderr)
        return [results[i] for i in range(len(jobs))]
    except KeyboardInterrupt:
        # Keep what finished, cancel the rest on the cluster (tasks already running in a
        # worker's thread finish there: Dask cannot interrupt them).
        for i, fut in enumerate(futures):
            if i not in results and fut.status == "finished":
                results[i] = fut.result()
        if futures:
            client.cancel(futures)
        raise PoolInterrupted(results, len(jobs)) from None
    finally:
        if own:
            client.close(timeout=5)


# ----------------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------------
def _mm(value: float | None) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{1e3 * value:.3f}"


def _num(value: float | None, digits: int) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _status(r: dict[str, Any]) -> str:
    """``pass``, ``fail`` or ``refused`` (records without ``status`` predate it)."""
    return r.get("status") or ("pass" if r["passed"] else "fail")


def format_table(results: Iterable[dict[str, Any]]) -> str:
    """Arm, DOF, stable, stiffness error, steady-state error per mode, peak τ/limit, status."""
    head = (f"{'arm':<28}{'DOF':>4}{'task':>6}{'stable':>8}{'K err %':>9}"
            f"{'sse conv mm':>13}{'sse PD mm':>11}{'sse PID mm':>12}{'τ/limit':>9}{'pass':>6}")
    lines = [head, "-" * len(head)]
    for r in results:
        sse = r["sse_m"]
        k = r["stiffness_error_pct"]
        status = _status(r)
        lines.append(
            f"{r['name']:<28}{r['nv'] if r['nv'] is not None else '?':>4}"
            f"{r.get('task', '?'):>6}{str(r['stable']):>8}"
            f"{_num(k, 2):>9}"
            f"{_mm(sse['conventional']):>13}{_mm(sse['pd']):>11}{_mm(sse['pid']):>12}"
            f"{_num(r['peak_tau_ratio'], 2):>9}"
            f"{'yes' if r['passed'] else 'NO' if status == 'fail' else 'refused':>6}"
        )
    return "\n".join(lines)


def format_markdown(results: Iterable[dict[str, Any]]) -> str:
    """The results as a Markdown table (docs/VALIDATION.md): passes first, then failures, then
    refusals, each by name; the counts above it. Takes the records of a run or of its JSON."""
    kinds = ("pass", "fail", "refused")
    rows = sorted(results, key=lambda r: (kinds.index(_status(r)), r["name"]))
    counts = {k: sum(_status(r) == k for r in rows) for k in kinds}
    out = [f"{len(rows)} arms: {counts['pass']} pass, {counts['fail']} fail, "
           f"{counts['refused']} refused", "",
           "| arm | DOF | locked | task | status | K err % | PID/conv SSE | τ/limit | reason |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        status = _status(r)
        ratio = (r.get("sse_ratio") or {}).get("pid")
        reason = (r.get("reason") or "").replace("|", "\\|")
        out.append(f"| {r['name']} | {r['nv'] if r.get('nv') is not None else '—'} "
                   f"| {len(r.get('locked') or ())} | {r.get('task') or '—'} | {status} "
                   f"| {_num(r.get('stiffness_error_pct'), 2)} | {_num(ratio, 3)} "
                   f"| {_num(r.get('peak_tau_ratio'), 2)} | {reason} |")
    return "\n".join(out)


def format_reasons(results: Iterable[dict[str, Any]]) -> str:
    """One line per arm that did not pass: ``STATUS name: reason``."""
    return "\n".join(f"{r.get('status', 'fail').upper():<8} {r['name']}: {r.get('reason')}"
                     for r in results if not r["passed"])


def to_json(results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The ``--json`` document: ``{"arms": [...], "passed": bool, "counts": {...},
    "settings": {...}, "machine": {...}}`` (``machine``: where it ran, with the versions of the
    packages the figures depend on, :func:`bench.bench_cmd.machine_info`)."""
    from bench.bench_cmd import machine_info

    return {
        "arms": [_jsonable(r) for r in results],
        "passed": all(r["passed"] for r in results),
        "counts": {k: sum(r.get("status") == k for r in results)
                   for k in ("pass", "fail", "refused")},
        "settings": {"control_dt_s": CONTROL_DT, "physics_dt_s": PHYSICS_DT,
                     "stiffness_tol_pct": STIFFNESS_TOL_PCT, "sse_ratio": SSE_RATIO},
        "machine": machine_info(),
    }


def jobs_from_args(args: argparse.Namespace) -> list[ArmJob]:
    """The sweep asked for on the command line.

    Raises:
        bench.args.UsageError: ``--urdf`` without ``--frame``, or ``--frame`` without ``--urdf``;
            ``--example-robot-data`` without the package.
    """
    jobs = _jobs(args)
    plant = getattr(args, "plant", "pinocchio")
    jobs = [dataclasses.replace(j, plant=plant) for j in jobs]
    if getattr(args, "match", None):
        jobs = [j for j in jobs if any(fnmatch.fnmatchcase(j.label, p) for p in args.match)]
        if not jobs:
            raise UsageError(f"--match {' '.join(args.match)} selects no arm")
    return jobs


def _jobs(args: argparse.Namespace) -> list[ArmJob]:
    variants = args.plant_variant or ["nominal"]
    if args.frame and not args.urdf:
        raise UsageError("--frame is the control frame of --urdf PATH, which is missing")
    given = [f for f, v in (("--base", args.base), ("--lock", args.lock), ("--home", args.home),
                            ("--torque-limit", args.torque_limit),
                            ("--transmissions", args.transmissions)) if v]
    if given and not args.urdf:
        raise UsageError(f"{', '.join(given)} set the arm of --urdf PATH, which is missing "
                         "(for --urdf-dir, put them in a <stem>.toml next to the URDF)")
    if args.all:
        return all_jobs(seed=args.seed)
    if getattr(args, "urdf_dir", None):
        return urdf_dir_jobs(args.urdf_dir, seed=args.seed)
    if getattr(args, "example_robot_data", False):
        try:
            return example_robot_data_jobs(seed=args.seed)
        except ConfigError as exc:
            raise UsageError(f"--example-robot-data: {exc}") from None
    if args.urdf:
        if not args.frame:
            raise UsageError("--urdf needs --frame FRAME")
        return [ArmJob(urdf=str(args.urdf), frame=args.frame, variant=v, seed=args.seed,
                       base=args.base, home=args.home, lock=tuple(args.lock or ()),
                       torque_limit=args.torque_limit,
                       transmissions=args.transmissions or "lock") for v in variants]
    names = args.robot or ["artra2"]
    return [ArmJob(robot=n, variant=v, seed=args.seed) for n in names for v in variants]


def format_designs(results: Iterable[dict[str, Any]]) -> str:
    """One line per arm of a ``--design-only`` run: name, status, task, design hash, gain rule
    (or the refusal)."""
    lines = [f"{'arm':<48} {'status':<9} {'task':<5} {'design hash':<16}  gain rule / reason"]
    for r in results:
        what = r.get("gain_rule") if r.get("status") == "designed" else r.get("reason")
        lines.append(f"{r['name']:<48} {r.get('status', ''):<9} {r.get('task') or '—':<5} "
                     f"{r.get('design_hash') or '—':<16}  {what}")
    return "\n".join(lines)


def _design_only(args: argparse.Namespace, jobs: list[ArmJob]) -> int:
    """``--design-only``: every arm's design and hash, no battery (seconds for all 240)."""
    if args.scheduler or args.markdown:
        raise UsageError("--design-only runs here and writes --json only (no --scheduler, "
                         "no --markdown)")
    try:
        results = run_local(jobs, workers=args.jobs, progress=not args.quiet, design_only=True)
    except PoolInterrupted as stop:
        print(f"\nInterrupted: {len(stop.done)} of {len(jobs)} arms designed (no JSON written)")
        return 130
    if not args.quiet:
        sys.stderr.write("\n")
    print(format_designs(results))
    _write(args.json, lambda: json.dumps({"arms": [_jsonable(r) for r in results]}, indent=2))
    return 0 if all(r.get("status") in ("designed", "refused") for r in results) else 1


def _write(target: str | None, text: Callable[[], str]) -> None:
    """Write ``text()`` to ``target`` (its folders made) and say so; nothing without one."""
    if target:
        path = Path(target)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text())
        print(f"wrote {path}")


def main(args: argparse.Namespace) -> int:
    jobs = jobs_from_args(args)
    if args.design_only:
        return _design_only(args, jobs)
    if args.urdf:  # one file the user named: a bad URDF or frame is refused here (exit 2)
        for job in {j.urdf: j for j in jobs if j.urdf}.values():
            job.load()  # (--urdf-dir and --example-robot-data record each refusal instead)
    try:
        if args.scheduler:
            results = run_dask(jobs, args.scheduler, progress=not args.quiet)
        else:
            results = run_local(jobs, workers=args.jobs, progress=not args.quiet)
    except PoolInterrupted as stop:
        results = [stop.done[i] for i in sorted(stop.done)]
        if not args.quiet:
            sys.stderr.write("\n")
        print(f"Interrupted: {len(results)} of {len(jobs)} arms finished, {stop.cancelled} "
              "cancelled" + (" (no JSON written)" if args.json else ""))
        if results:
            print(format_table(results))
            for f in (f for r in results for f in r["failures"]):
                print(f"FAIL {f}")
        return 130
    print(f"Validation battery (hold, force step, slow trajectory, singular approach) x "
          f"(conventional, PD, PID); plant != model; control {1e3 * CONTROL_DT:g} ms, "
          f"physics {1e3 * PHYSICS_DT:g} ms; plant {jobs[0].plant if jobs else '?'}")
    print(format_table(results))
    failures = [f for r in results for f in r["failures"]]
    for f in failures:
        print(f"FAIL {f}")
    if not all(r["passed"] for r in results):
        print(format_reasons(results))
    n_pass = sum(r["passed"] for r in results)
    n_ref = sum(r.get("status") == "refused" for r in results)
    print(f"{n_pass}/{len(results)} arms passed" + (f", {n_ref} refused" if n_ref else ""))
    _write(args.json, lambda: json.dumps(to_json(results), indent=2))
    _write(args.markdown, lambda: format_markdown(results) + "\n")
    return 0 if not failures else 1


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``impedance validate``."""
    p = subparsers.add_parser(
        "validate", help="validate the law against arms built differently from its model",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("--robot", action="append", metavar="NAME", choices=robot_names(),
                   help=f"arm by short name (repeatable): {', '.join(robot_names())}")
    p.add_argument("--urdf", metavar="PATH", type=input_file(), help="any arm's URDF (with --frame)")
    p.add_argument("--frame", metavar="FRAME", help="control frame of --urdf")
    p.add_argument("--base", metavar="LINK",
                   help="--urdf: the link the arm starts from (default: the root)")
    p.add_argument("--lock", action="append", metavar="NAME[=VALUE]", type=joint_lock(),
                   help="--urdf: also lock this joint, at VALUE [rad or m] or its neutral value "
                   "(repeatable; the joints off the chain are always locked)")
    p.add_argument("--home", metavar="Q1,Q2,...", type=float_list(unit="rad or m"),
                   help="--urdf: the home, one value per joint of the arm (default: automatic)")
    p.add_argument("--torque-limit", metavar="T[,T2,...]", type=float_list(unit="N·m"),
                   help="--urdf: torque limits, one or one per joint (default: the URDF's; "
                   "where it has none, 2 × each joint's largest gravity torque, noted)")
    p.add_argument("--transmissions", choices=POLICIES, default=None,
                   help="--urdf: 'lock' (default) the chain joints the URDF's ros_control "
                   "elements declare without an effort interface, where they declare one "
                   "for other joints (position-controlled or passive on the robot); 'ignore' "
                   "takes every chain joint as torque-controlled")
    p.add_argument("--urdf-dir", metavar="DIR", type=input_dir(),
                   help="every URDF under DIR: one arm per chain ending in a moving leaf link, "
                   "or as named in <stem>.toml next to it (frame, base, home)")
    p.add_argument("--example-robot-data", action="store_true",
                   help="every robot the example-robot-data package ships (as --urdf-dir)")
    p.add_argument("--plant", choices=PLANTS, default="pinocchio",
                   help="the simulated plant: the project's (pinocchio, default) or MuJoCo's")
    p.add_argument("--match", action="append", metavar="GLOB",
                   help="only the arms whose name matches GLOB (repeatable; fnmatch)")
    p.add_argument("--plant-variant", action="append", metavar="NAME", choices=list(VARIANTS),
                   help=f"plant variant (repeatable): {', '.join(VARIANTS)}")
    p.add_argument("--all", action="store_true",
                   help="every arm plus every variant of the paper's arm (artra3, artra2)")
    p.add_argument("--json", metavar="PATH", type=output_file(), help="write the results as JSON")
    p.add_argument("--markdown", metavar="PATH", type=output_file(),
                   help="write the results as a Markdown table (docs/VALIDATION.md's)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", type=scheduler_address(),
                   help="run on a Dask distributed cluster instead of the local process pool")
    p.add_argument("--jobs", type=int_range(1, 256), default=None,
                   help="local worker processes (default: cores)")
    p.add_argument("--seed", type=int_range(0, 2**32 - 1), default=0)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--design-only", action="store_true",
                   help="each arm's design and its hash, no battery (with the same battery, "
                        "an arm whose hash did not change between two versions validates the "
                        "same: re-run the others with --match)")
    p.set_defaults(func=main)
