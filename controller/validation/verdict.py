"""The battery's verdict: the checks on an arm's runs and its JSON record.

:func:`summarise` judges the runs of :mod:`controller.validation.battery` (the pass thresholds,
the battery's validity, the classification of each failure into :data:`CAUSES`) and builds the
record ``impedance validate --json`` writes; :func:`_failed_record` is the record of an arm
that was not run. The thresholds are module constants read at call time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from controller import Robot
from controller.analysis import _jacobian, stability_of, static_stiffness
from controller.validation.arms import ArmJob
from controller.validation.design import STABLE_RADIUS, Setup, design_hash, design_plant_model
from controller.validation.plant import CONTROL_DT

MODES = ("conventional", "pd", "pid")

#: Pass thresholds.
STIFFNESS_TOL_PCT = 5.0  # PID realised stiffness within 5 % of K_o
SSE_RATIO = 0.1  # PID steady-state error below 10 % of conventional's ...
SSE_FLOOR_M = 2e-4  # ... or below 0.2 mm (when conventional's is itself tiny)
SATURATION_MAX = 0.01  # PID runs saturate the torque on < 1 % of cycles
NULL_DRIFT_MAX_RAD = 0.1  # redundant arms: joint drift while holding (PID)

#: Battery validity: a check that cannot move the arm is a failure of the battery. Conventional
#: must move the endpoint by at least MOVE_FRACTION of the impedance's prediction (|d| / K_o
#: while holding, |F| / K_o in every mode under the force step).
MOVE_FRACTION = 0.25

#: Failure causes, most fundamental first: the one-line ``reason`` of a failing arm is the
#: first failure of the first cause present (docs/VALIDATION.md, "Diagnoses").
CAUSES = ("torque_infeasible", "plant_unstable", "error", "diverged", "singular", "saturated",
          "friction_stuck", "performance")

#: Home conditioning below which a stiffness or steady-state failure is blamed on a near-singular
#: home: σ_min / σ_max of the task Jacobian (the stiffness seen along the weak direction is then
#: that of the arm's kinematics, not of the law).
HOME_COND_MIN = 0.02  # as controller.task.POSITION_COND_MIN, which a position task leaves out

#: A run's excursion beyond a joint's URDF range [rad or m] noted in the record (not judged).
RANGE_NOTE_MIN = 1e-3

#: Static torque at home, as a fraction of the rating, above which the arm is not run (gravity of
#: the plant alone) or a saturation is blamed on the load (gravity and the battery's forces).
TORQUE_FEASIBLE_MAX = 1.0


def _run_cause(test: str, m: dict[str, Any], plant_unstable: str) -> str:
    if "error" in m:
        return "error"
    if not m.get("finite", True) and plant_unstable:
        return "plant_unstable"
    if test == "singular":
        return "singular"
    return "diverged"

def summarise(job: ArmJob, robot: Robot, setup: Setup, runs: dict[str, dict[str, Any]],
              wall_s: float, plant_unstable: str = "", torque: dict[str, Any] | None = None
              ) -> dict[str, Any]:
    """Checks (each failure names the arm and the check) and the JSON record of one arm.

    Each failure is classified (``diagnoses``: ``cause`` in :data:`CAUSES`, ``text``); the
    figures of a run that was not stable are not judged (an infinite error after a divergence
    is the divergence, not a friction or stiffness failure).
    """
    label = job.label
    diagnoses: list[dict[str, str]] = []

    def fail(cause: str, text: str) -> None:
        diagnoses.append({"cause": cause, "text": f"{label}: {text}"})

    stable = True
    for mode, r in runs.items():
        for test, m in r.items():
            if not m["stable"]:
                stable = False
                why = m.get("unstable_reason")
                cause = _run_cause(test, m, plant_unstable)
                text = f"{test} ({mode}) not stable" + (f": {why}" if why else "")
                sat = m.get("saturation", 0.0)
                if m.get("finite", True) and sat > SATURATION_MAX:
                    # Cause or consequence, the reader is told (PR2's laser tilt: 67 %).
                    text += f"; torque saturated on {100 * sat:.0f} % of its cycles"
                if cause == "plant_unstable":
                    text += f" ({plant_unstable})"
                fail(cause, text)
    ok = {mode: {test: bool(m["stable"]) for test, m in r.items()} for mode, r in runs.items()}
    pid, conv = runs["pid"], runs["conventional"]
    J = _jacobian(robot.model, robot.model.createData(), robot.q_home, robot.frame_id)
    sv = np.linalg.svd(J[setup.task.rows], compute_uv=False)
    home_cond = float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0
    near_singular = home_cond < HOME_COND_MIN
    loaded = torque is not None and torque["loaded"] > TORQUE_FEASIBLE_MAX
    _validity_failures(robot, setup, runs, ok, fail)
    # Saturation over the PID runs that stayed stable (a diverged run records 1.0: that is the
    # divergence, already reported).
    sat = max((pid[t]["saturation"] for t in pid if ok["pid"][t]), default=0.0)
    saturated = sat > SATURATION_MAX
    figure_cause = ("singular" if near_singular else
                    "torque_infeasible" if loaded and saturated else
                    "saturated" if saturated else "performance")
    singular_note = (f" (home near-singular: σ_min/σ_max {home_cond:.3g} of the task Jacobian)"
                     if near_singular else "")
    bound = pid["hold_force"].get("integral_at_bound", {})
    decay = decay_with_plant_damping(robot, setup)
    slow = _slow_note(decay)
    stiff = pid["hold_force"]["stiffness_error_pct"]
    if ok["pid"]["hold_force"] and not stiff <= STIFFNESS_TOL_PCT:
        fail(figure_cause, f"stiffness (pid) realised {stiff:.2f} % off K_o "
                           f"(limit {STIFFNESS_TOL_PCT} %)" + singular_note
             + _bound_note(bound.get("force step", [])) + slow)
    sse = {m: runs[m]["hold_force"]["sse_m"] for m in MODES}
    if (ok["pid"]["hold_force"] and ok["conventional"]["hold_force"]
            and not (sse["pid"] <= SSE_RATIO * sse["conventional"] or sse["pid"] <= SSE_FLOOR_M)):
        fail(figure_cause, f"steady-state error (pid) {1e3 * sse['pid']:.3f} mm not far "
                           f"below conventional's {1e3 * sse['conventional']:.3f} mm" + singular_note
             + _bound_note(bound.get("hold", [])) + slow)
    if saturated:
        fail("torque_infeasible" if loaded else "saturated",
             f"torque (pid) saturated on {100 * sat:.1f} % of cycles"
             + (f": {torque['loaded_text']}" if loaded and torque else ""))
    if (ok["pid"]["track"] and ok["conventional"]["track"]
            and not pid["track"]["rms_m"] <= max(conv["track"]["rms_m"], SSE_FLOOR_M) * 1.05):
        fail(figure_cause, f"tracking (pid) rms {1e3 * pid['track']['rms_m']:.2f} mm worse "
                           f"than conventional's {1e3 * conv['track']['rms_m']:.2f} mm")
    redundant = robot.nv > setup.task.dim
    drift = pid["hold_force"]["null_drift_rad"]
    if ok["pid"]["hold_force"] and redundant and not drift <= NULL_DRIFT_MAX_RAD:
        fail("saturated" if saturated else "performance",
             f"null space (pid) drifted {drift:.3f} rad while holding "
             f"(limit {NULL_DRIFT_MAX_RAD})" + slow)
    peak = max(m["peak_tau_ratio"] for r in runs.values() for m in r.values())
    rec = _record(job, robot, setup, runs, diagnoses, stable, home_cond, peak, torque, wall_s)
    rec["design"]["pid_decay_s"] = decay
    rec["notes"] += range_notes(runs)
    return rec


def _bound_note(axes: list[str]) -> str:
    """" (the PID integral at its anti-windup bound on z, rx)" where a figure was read with
    the integral there (:func:`~controller.validation.battery._bound_axes`), else ""."""
    if not axes:
        return ""
    return (f" (the PID integral at its anti-windup bound on {', '.join(axes)}: "
            f"design.integral_limits)")


#: The design's decay target [s]: the time constant of its STABLE_RADIUS (2 s, half the hold).
DECAY_TARGET_S = CONTROL_DT / -math.log(STABLE_RADIUS)


def decay_with_plant_damping(robot: Robot, setup: Setup, mode: str = "pid") -> dict[str, float]:
    """The slowest decay time [s] of ``mode``'s linearised loop on the design plant, as the
    design judged it (``design_plant``: no friction, no damping) and with the URDF's viscous
    joint damping the battery's plants have (``with_urdf_damping``).

    The design leaves the damping out because a loop that is only stable with it is not
    stable; but a heavy damping also slows the loop: TIAGo's and PR2's torso lifts (1000 and
    20 000 N·s/m) make PID modes of 3 to 41 s where the design saw 0.8 to 4.3 s, and their
    force steps and holds do not settle in the battery's phases (docs/VALIDATION.md).
    """
    plant = design_plant_model(robot, setup.armature)
    out = {}
    for key, damping in (("design_plant", None), ("with_urdf_damping", robot.model.damping)):
        st = stability_of(robot, setup.task, setup.impedance, setup.compensator, mode,
                          joint_damping=setup.joint_damping,
                          posture_stiffness=setup.posture_stiffness, plant_model=plant,
                          plant_damping=None if damping is None else np.asarray(damping, float),
                          filter_hz=setup.acceleration_filter_hz, dt=CONTROL_DT)
        out[key] = st.time_constant_s
    return out


def _slow_note(decay: dict[str, float]) -> str:
    """" (the PID loop's slowest mode decays in 41.5 s with the URDF's joint damping, 4.34 s
    without)" where the damping makes it slower than DECAY_TARGET_S, else ""."""
    damped, bare = decay["with_urdf_damping"], decay["design_plant"]
    if not damped > max(DECAY_TARGET_S, bare * 1.5):
        return ""
    if not math.isfinite(damped):
        return " (the PID loop has a mode that does not decay with the URDF's joint damping)"
    return (f" (the PID loop's slowest mode decays in {damped:.3g} s with the URDF's joint "
            f"damping, {bare:.3g} s without)")


def range_notes(runs: dict[str, dict[str, Any]]) -> list[str]:
    """One note per run that left a joint's URDF range by more than RANGE_NOTE_MIN (a figure
    of the record, not a failure: the simulated arm has no joint stops)."""
    return [f"{test} ({mode}) took {m['range_excess_joint']} {m['range_excess']:.3g} "
            "(rad, or m if prismatic) beyond its URDF range (the simulated arm has no joint "
            "stops)"
            for mode, r in runs.items() for test, m in r.items()
            if m.get("range_excess", 0.0) > RANGE_NOTE_MIN]

def _record(job: ArmJob, robot: Robot, setup: Setup, runs: dict[str, dict[str, Any]],
            diagnoses: list[dict[str, str]], stable: bool, home_cond: float, peak: float,
            torque: dict[str, Any] | None, wall_s: float) -> dict[str, Any]:
    """The JSON record of one validated arm (:func:`summarise`)."""
    failures = [dg["text"] for dg in diagnoses]
    cause, reason = _reason(diagnoses)
    pid = runs["pid"]
    sse = {m: runs[m]["hold_force"]["sse_m"] for m in MODES}
    return {
        **_identity(job, robot),
        "status": "pass" if not failures else "fail",
        "cause": cause,
        "reason": reason,
        "nv": robot.nv,
        "task_dim": setup.task.dim,
        "task": str(setup.task),
        "task_reason": setup.task_reason,
        "stable": stable,
        "stiffness_error_pct": pid["hold_force"]["stiffness_error_pct"],
        "stiffness_error_true_pct": pid["hold_force"].get("stiffness_error_true_pct"),
        "sse_m": sse,
        "sse_ratio": {m: (sse[m] / sse["conventional"] if sse["conventional"] > 0 else None)
                      for m in ("pd", "pid")},
        "tracking_rms_m": {m: runs[m]["track"]["rms_m"] for m in MODES},
        "peak_tau_ratio": peak,
        "passed": not failures,
        "failures": failures,
        "diagnoses": diagnoses,
        "home_cond": home_cond,
        "torque": {k: v for k, v in (torque or {}).items() if not k.endswith("_text")},
        "design_hash": design_hash(robot, setup),
        "design": {
            "inertia": setup.impedance.inertia.tolist(),
            "stiffness": setup.impedance.stiffness.tolist(),
            "damping": setup.impedance.damping.tolist(),
            "mu_max": setup.mu_max,
            "gain_rule": setup.gain_rule,
            "closed_loop_radius": None if setup.stability is None else setup.stability.radius,
            "closed_loop_frequency_hz": (None if setup.stability is None
                                         else setup.stability.frequency_hz),
            "joint_damping": setup.joint_damping.tolist(),
            "posture_stiffness": setup.posture_stiffness.tolist(),
            "force_n": setup.force.tolist(),
            "hold_disturbance_n": setup.hold_disturbance.tolist(),
            "friction_band_n": setup.friction_band,
            "armature": setup.armature.tolist(),
            "singular_cond": runs["pid"]["singular"]["cond_end"],
            "singular_slowdown": setup.singular_slowdown,
            "acceleration_filter_hz": setup.acceleration_filter_hz,
        },
        "runs": runs,
        "wall_s": wall_s,
    }

def _validity_failures(robot: Robot, setup: Setup, runs: dict[str, dict[str, Any]],
                       ok: dict[str, dict[str, bool]], fail: Callable[[str, str], None]) -> None:
    """Battery validity: a check that cannot move the arm measures nothing (friction holds the
    joints); that is a failure of the battery, never a 0.000 mm pass. Judged on stable runs
    only: a run that diverged did not measure friction.

    Without the compensator the posture springs (unprojected) stiffen the task: the expected
    displacements are the static compliance's (:func:`controller.analysis.static_stiffness`);
    PID realises K_o; PD lies between (softer than conventional).
    """
    conv = runs["conventional"]
    k_o = float(setup.impedance.stiffness[setup.force_axis])
    compliance = np.linalg.pinv(static_stiffness(robot, setup.task, setup.impedance.stiffness,
                                                 setup.posture_stiffness))
    rows = setup.task.position_axes
    n_pos = len(rows)
    d_vec = np.zeros(setup.task.dim)
    d_vec[:n_pos] = setup.hold_disturbance[list(rows)]
    d = float(np.linalg.norm(setup.hold_disturbance))
    # The endpoint's displacement [m]: the position rows only (a pose task's rotation under d
    # is in rad; counted as metres it made iCub's right gripper expect 105 mm instead of 29).
    d_expected = float(np.linalg.norm((compliance @ d_vec)[:n_pos]))
    sse_conv = conv["hold_force"]["sse_m"]
    if ok["conventional"]["hold_force"] and not sse_conv >= MOVE_FRACTION * d_expected:
        fail("friction_stuck",
             f"battery: hold (conventional) moved the endpoint {1e3 * sse_conv:.3f} mm "
             f"under the unsensed {d:.3g} N (its static stiffness predicts "
             f"{1e3 * d_expected:.2f} mm): friction holds the joints, the hold check measures "
             "nothing")
    f = float(np.linalg.norm(setup.force))
    f_conv = f * float(compliance[setup.force_axis, setup.force_axis])
    for mode in MODES:
        moved = runs[mode]["hold_force"].get("displacement_m", 0.0)
        expected, what = ((f / k_o, "|F|/K_o") if mode == "pid"
                          else (f_conv, "its static stiffness predicts"))
        if ok[mode]["hold_force"] and not moved >= MOVE_FRACTION * expected:
            fail("friction_stuck",
                 f"battery: force step ({mode}) moved the endpoint {1e3 * moved:.3f} mm "
                 f"under {f:.3g} N ({what} {1e3 * expected:.2f} mm): friction holds the joints, "
                 "the stiffness check measures nothing")

def _reason(diagnoses: list[dict[str, str]]) -> tuple[str | None, str | None]:
    """The most fundamental failure: ``(cause, "cause: text")``, or ``(None, None)``."""
    for cause in CAUSES:
        for dg in diagnoses:
            if dg["cause"] == cause:
                return cause, f"{cause}: {dg['text'].split(': ', 1)[1]}"
    return None, None

def _identity(job: ArmJob, robot: Robot | None) -> dict[str, Any]:
    """The arm as the JSON names it: name, urdf, frame, locked joints, home, plant, variant."""
    return {
        "name": job.label,
        "urdf": str(robot.urdf_path) if robot is not None else job.urdf,
        "frame": robot.frame if robot is not None else job.frame,
        "locked": list(getattr(robot, "locked", ())) if robot is not None else [],
        "notes": list(getattr(robot, "notes", ())) if robot is not None else [],
        "home": robot.q_home.tolist() if robot is not None else
        (list(job.home) if job.home is not None else None),
        "base": job.base,
        "plant": job.plant,
        "variant": job.variant,
    }

def _failed_record(job: ArmJob, exc: BaseException | None, cause: str = "error",
                   text: str | None = None, robot: Robot | None = None,
                   status: str = "fail") -> dict[str, Any]:
    """The record of an arm the battery did not run (refused, infeasible, or it raised)."""
    if text is None:
        text = f"battery raised {type(exc).__name__}: {exc}"
    text = " ".join(text.split())
    line = f"{job.label}: {text}"
    return {**_identity(job, robot), "status": status, "cause": cause,
            "reason": text if status == "refused" else f"{cause}: {text}",
            "nv": robot.nv if robot is not None else None, "task_dim": None, "stable": False,
            "stiffness_error_pct": None, "sse_m": {m: None for m in MODES},
            "sse_ratio": {m: None for m in ("pd", "pid")}, "peak_tau_ratio": None,
            "passed": False, "failures": [line], "diagnoses": [{"cause": cause, "text": line}]}
