"""The validation battery: the controller against an arm built differently from its model.

For each arm, the controller runs on the arm's nominal model while the simulated plant
(:func:`controller.validation.design.plant_for`) is a different arm: link masses +10 %,
unmodelled reflected rotor inertia (armature), joint friction, the 20 Hz actuator torque lag,
torque non-linearity and noisy, quantised sensors — plus, with a plant variant, one of the
perturbations of :mod:`controller.variants`. The fixed battery, each run in the three modes
(conventional, PD, PID):

1. **hold** a pose for ``HOLD_S`` under the model error plus an unsensed constant endpoint
   force d of two friction bands (:func:`~controller.validation.design.battery_band`): the
   steady-state error ``‖X − X_d‖`` (mean over the last 0.5 s);
2. **force step**: a constant *sensed* force ``F`` at the endpoint along world ±z (or the task's
   last position axis), the way d pushes, at least two friction bands; the realised stiffness
   ``|F| / |Δx|`` along the force (quasi-static: after ``FORCE_S``) is compared with ``K_o``
   on that axis;
3. **track** a slow trajectory (a raised-cosine stroke of a few cm at 0.25 Hz, then a rest at
   its end point): RMS ``‖X − X_d‖`` over the stroke;
4. **approach a singular pose**: the target follows the forward kinematics of a joint path from
   home to the most singular configuration one joint can reach (elbow stretched, wrist axes
   aligned...), found by a scan of ``σ_min(J)``: the command stays finite and bounded (Jᵀ only).

"Stable" means bounded, finite and not diverging (:func:`_stable`), not "settled". A check that
cannot move the arm (friction holding the joints) is reported as a failure of the battery
(:func:`summarise`). The durations and thresholds are module constants read at call time.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from controller import ImpedanceController, Robot
from controller.analysis import _jacobian
from controller.errors import ImpedanceError
from controller.home import _dof_names
from controller.task import task_fit
from controller.validation.arms import ArmJob
from controller.validation.design import (
    CONTROL_DT,
    FRICTION_MARGIN,
    STEP_LOAD_MAX,
    Setup,
    controller_for,
    design,
    design_hash,
    plant_for,
    plant_robot,
)
from controller.validation.plant import ranged_joints, static_load
from controller.validation.posture import null_basis
from controller.validation.verdict import (  # noqa: F401 (re-exported: the battery's old names)
    CAUSES,
    HOME_COND_MIN,
    MODES,
    MOVE_FRACTION,
    NULL_DRIFT_MAX_RAD,
    SATURATION_MAX,
    SSE_FLOOR_M,
    SSE_RATIO,
    STIFFNESS_TOL_PCT,
    TORQUE_FEASIBLE_MAX,
    _failed_record,
    _identity,
    _reason,
    _record,
    _run_cause,
    _validity_failures,
    summarise,
)
from rt.sim import PlantConfig, SimulatedArm

_controller = controller_for

#: Durations of the battery [s]. The hold and the force step are long enough for the PID
#: integral to work through the plant's friction (stick-slip: the integral's rate falls with the
#: error) and for the slowest arm to become quasi-static: the xArm7, whose URDF viscous friction
#: (10 N·m·s/rad at the shoulder, 2 at the wrist) is many times its 0.5 kg / 0.0125 kg·m² target
#: damping, rings at ~0.2 Hz through its wrist friction: PID stiffness error 11.6 / 6.0 / 9.8 /
#: 6.3 / 1.4 / 0.7 % at 4 / 6 / 7 / 8 / 10 / 12 s after the step (docs/VALIDATION.md). TRACK_S is one period of the 0.25 Hz stroke, followed by
#: TRACK_REST_S holding its end point (the part the stability check looks at).
HOLD_S = 4.0
FORCE_S = 10.0
TRACK_S = 4.0
TRACK_REST_S = 1.5
SINGULAR_S = 3.0
#: A singular approach whose envelope still grows when its 1 s hold ends is run again with the
#: hold this much longer **[choice: 3× the hold]**, and judged on that: growth over one second
#: does not tell a divergence from a transient (UR10's conventional run snaps its wrist over to
#: another equilibrium of the posture springs in 2.5 s, then rests).
SINGULAR_SETTLE_S = 3.0
#: A track whose rest still shows growth is run again with the rest this much longer **[choice:
#: 3× the rest]**, and judged on that: a lightly damped mode slower than the rest rises through
#: all of its three windows (ANYmal's leg under the conventional law: 0.56 Hz, ζ 0.2, its error
#: rising 27 → 43 mm over the 1.5 s rest, then settling at 32 mm within 2 s more).
TRACK_SETTLE_S = 4.5
#: A hold whose envelope still grows when the force step comes is run again alone, this much
#: longer **[choice: 2× the hold]**, and its stability judged on that (its figures stay those
#: of the 4 s hold): the conventional law's sag under the unsensed disturbance can be slower
#: than the hold (PR2's stereo camera: 2.0–2.1 mm a window through the 4 s, rises ρ ≈ 1; the
#: rises shrink to 1.56 mm by 12 s).
HOLD_SETTLE_S = 8.0
#: The longer rest and hold are for a slow mode, not for a saturated loop: they are run only
#: where the torque saturated on at most this fraction of the phase's cycles (the PID's own
#: saturation limit, verdict.SATURATION_MAX).
SLOW_SATURATION_MAX = 0.01
#: The singular approach's pace, slowed by the first of these factors the law on its own model
#: follows within its torque budget (:func:`singular_pace`).
SINGULAR_SLOWDOWNS = (1.0, 1.5, 2.0, 3.0, 4.0)
#: Steady-state windows [s].
WINDOW_S = 0.5

#: Stability ("bounded, finite, not diverging", docs/VALIDATION.md): joint speeds below
#: SPEED_MAX_RAD_S; no sustained growth of the error envelope or of the joint-speed envelope
#: over the last three WINDOW_S windows of a phase (growth that does not slow down and whose
#: last step exceeds the floor).
SPEED_MAX_RAD_S = 20.0
GROWTH_FLOOR_M = 1e-3
GROWTH_FLOOR_RAD_S = 0.05

@dataclasses.dataclass
class Trace:
    """Per-cycle records of one closed-loop run (measured X, true X, commands)."""

    x: np.ndarray  # controller's measured X (position axes, world) [m]
    x_true: np.ndarray  # plant's true endpoint [m]
    x_d: np.ndarray  # target [m]
    x_m: np.ndarray  # virtual reference X_m, the ideal impedance response to the sensed force [m]
    rot_err: np.ndarray  # ‖log(R_d Rᵀ)‖ [rad] (pose tasks)
    tau_ratio: np.ndarray  # max_i |τ_i| / limit_i
    saturated: np.ndarray
    v_max: np.ndarray  # max |v_true| [rad/s]
    q: np.ndarray
    finite: bool
    #: Per cycle and task axis: the PID integral at its anti-windup bound (``integral_bound``).
    at_bound: np.ndarray | None = None


def closed_loop(
    ctrl: ImpedanceController,
    arm: SimulatedArm,
    seconds: float,
    hook: Callable[[int, ImpedanceController, SimulatedArm], None] | None = None,
) -> Trace:
    """Run ``ctrl`` against ``arm`` at :data:`CONTROL_DT` from its current state."""
    s = arm.read()
    ctrl.reset(s.q, s.v)
    n = int(round(seconds / CONTROL_DT))
    npos = ctrl.task.n_position
    x = np.empty((n, npos))
    xt = np.empty((n, 3))
    xd = np.empty((n, npos))
    xm = np.empty((n, npos))
    rot = np.zeros(n)
    ratio = np.empty(n)
    sat = np.zeros(n, dtype=bool)
    vmax = np.empty(n)
    qs = np.empty((n, arm.model.nq))
    at_bound = np.zeros((n, ctrl.task.dim), dtype=bool)
    limit = ctrl.torque_limit
    finite = True
    for k in range(n):
        if hook is not None:
            hook(k, ctrl, arm)
        s = arm.read()
        tau = ctrl.update(s.q, s.v, s.wrench, CONTROL_DT if k else 0.0)
        finite &= bool(np.all(np.isfinite(tau)))
        ratio[k] = float(np.max(np.abs(tau) / limit))
        sat[k] = ctrl.saturated
        arm.step(tau, CONTROL_DT)
        x[k] = ctrl.x
        xd[k] = ctrl.x_d
        xm[k] = ctrl.x_m
        xt[k] = arm.endpoint_position()
        if ctrl.task.orientation:
            rot[k] = float(np.linalg.norm(ctrl.target_error[3:]))
        vmax[k] = float(np.max(np.abs(arm.v)))
        qs[k] = arm.q
        bound = ctrl.integral_bound
        at_bound[k] = (bound > 0.0) & (np.abs(ctrl.integral) >= bound * (1.0 - 1e-9))
        if not (np.all(np.isfinite(arm.q)) and vmax[k] < 1e3):
            finite = False
            break
    if not finite:
        k += 1
        x, xt, xd, xm, rot, ratio, sat, vmax, qs, at_bound = (
            a[:k] for a in (x, xt, xd, xm, rot, ratio, sat, vmax, qs, at_bound))
    return Trace(x, xt, xd, xm, rot, ratio, sat, vmax, qs, finite, at_bound)


def range_excess(robot: Robot, qs: np.ndarray) -> dict[str, Any]:
    """How far a run's joints went beyond their URDF range: ``range_excess`` [rad or m], the
    largest over the run and the one-coordinate joints that have a range, and
    ``range_excess_joint``. The simulated arms have no joint stops, so a run can do what the
    real arm could not (UR10 joint-limited's conventional singular approach turns wrist 2 to
    4.15 rad, past its ±π)."""
    model = robot.model
    ranged = ranged_joints(model)
    if ranged.iq.size == 0 or len(qs) == 0:
        return {"range_excess": 0.0, "range_excess_joint": ""}
    q = np.asarray(qs)[:, ranged.iq]
    worst = np.max(np.maximum(q - ranged.upper, ranged.lower - q), axis=0)
    k = int(np.argmax(worst))
    if worst[k] <= 0.0:
        return {"range_excess": 0.0, "range_excess_joint": ""}
    return {"range_excess": float(worst[k]), "range_excess_joint": model.names[int(ranged.ids[k])]}


#: :func:`_growing` fits the trend of the rises over up to this many windows of the phase.
GROWTH_TREND_WINDOWS = 6


def _growing(envelope: np.ndarray, window: int, floor: float) -> bool:
    """Sustained growth of a non-negative signal at the end of a phase, in ``window``-cycle windows.

    With E1, E2, E3 the maxima over the last three windows: E1 < E2 < E3, the last rise above
    ``floor`` and no smaller than the one before (growth that does not slow down: exponential
    divergence, or a drift at constant speed). Then, so that noise on a slow response is not
    read as growth, one more condition:

    - where the last GROWTH_TREND_WINDOWS (6) windows rise every time, the rises fitted as
      ``r0 ρᵏ`` must not shrink (ρ ≥ 1): one noisy rise no smaller than the one before no
      longer turns a converging sag into a divergence (TIAGo pro's conventional force step,
      time constant ~12 s: rises 1.48, 1.03, 1.32, 0.95, 1.15 mm, ρ 0.94);
    - otherwise (a rise ≤ 0 among them) E3 must lie above everything before the last three
      windows (the phase's first window, its transient, left out) by more than ``floor``: a
      bounded oscillation slower than three windows rises for a while without leaving its
      envelope (TIAGo pro's PID hold: 1.4 → 2.4 → 3.6 mm in a hold that had reached 3.5 mm).

    A converging response (a slow sag towards d / K_o, a decaying oscillation) rises less and
    less and is not growing; a bounded limit cycle does not rise at all. A steady divergence
    rises every window and is judged on its trend, whatever overshoot came before it. A drift
    at constant speed under noise is called either way (ρ about 1), as it was by the last two
    rises alone.
    """
    n = len(envelope)
    if window < 1 or n < 3 * window:
        return False
    k = min(n // window, GROWTH_TREND_WINDOWS)
    peaks = np.array([float(np.max(envelope[n - (k - i) * window: n - (k - i - 1) * window]))
                      for i in range(k)])
    e1, e2, e3 = peaks[-3:]
    if not (e3 - e2 > floor and e2 - e1 > 0.0 and e3 - e2 >= (e2 - e1) * (1.0 - 1e-9)):
        return False
    rises = np.diff(peaks)
    if k == GROWTH_TREND_WINDOWS and np.all(rises > 0.0):
        rho = math.exp(float(np.polyfit(np.arange(len(rises)), np.log(rises), 1)[0]))
        return rho >= 1.0 - 1e-9
    earlier = envelope[window: n - 3 * window]
    return not earlier.size or e3 > float(np.max(earlier)) + floor


def _stable(tr: Trace, start: int = 0, stop: int | None = None,
            growth_start: int | None = None) -> tuple[bool, str]:
    """"Stable" = bounded, finite and not diverging over the cycles ``start:stop`` of a run.

    ``growth_start``: judge growth over ``growth_start:stop`` only (where the reference no longer
    moves: a tracking error that follows the stroke's phase is not a divergence); speeds are
    bounded over ``start:stop`` anyway.

    Finite positions and torques (``tr.finite``); joint speeds below :data:`SPEED_MAX_RAD_S`;
    neither the error envelope ``‖X − X_m‖`` (against the ideal impedance response: under the
    force step the endpoint is meant to move to X_m) nor the joint-speed envelope growing
    (:func:`_growing` over the last three windows of WINDOW_S, or of a third of a shorter
    phase). Whether the arm has *settled* is not asked: a large slow sag of the conventional
    law under an unsensed payload is the d / K_o behaviour the compensator exists to remove
    (docs/VALIDATION.md).

    Returns:
        ``(stable, reason)``; the reason is empty when stable.
    """
    if not tr.finite:
        return False, "non-finite state or torque"
    stop = len(tr.x) if stop is None else stop
    v = tr.v_max[start:stop]
    if len(v) == 0:
        return False, "no cycles"
    if float(np.max(v)) >= SPEED_MAX_RAD_S:
        return False, f"joint speed {float(np.max(v)):.1f} rad/s >= {SPEED_MAX_RAD_S:g}"
    if growth_start is not None:
        start = growth_start
        v = tr.v_max[start:stop]
    window = min(int(round(WINDOW_S / CONTROL_DT)), len(v) // 3)
    err = np.linalg.norm(tr.x[start:stop] - tr.x_m[start:stop], axis=1)
    if _growing(err, window, GROWTH_FLOOR_M):
        return False, "error envelope growing"
    if _growing(v, window, GROWTH_FLOOR_RAD_S):
        return False, "joint-speed envelope growing"
    return True, ""


def _fresh_plant(robot: Robot, setup: Setup, job: ArmJob, held: bool = False) -> SimulatedArm:
    """The job's plant (variant, seed, engine) at home; ``held``: with the hold's unsensed
    disturbance on for the whole run. Every run and every longer re-run starts from one."""
    arm = plant_for(robot, setup, job.variant, job.seed, plant=job.plant)
    arm.reset(robot.q_home)
    if held:
        arm.disturbance_force = setup.hold_disturbance.copy()
    return arm


def hold_and_force_step(robot: Robot, setup: Setup, job: ArmJob, mode: str) -> dict[str, Any]:
    """Battery items 1 and 2 in one run: hold for HOLD_S, then the sensed force for FORCE_S.

    A hold still growing at the step is judged on the hold alone, HOLD_SETTLE_S longer (the
    rule of the track's rest and of the singular approach's hold)."""
    arm = _fresh_plant(robot, setup, job, held=True)  # unsensed, the whole run
    ctrl = _controller(robot, setup, mode)
    k_step = int(round(HOLD_S / CONTROL_DT))
    force = setup.force.copy()

    def hook(k: int, c: ImpedanceController, a: SimulatedArm) -> None:
        if k == k_step:
            a.environment = lambda p, v: force

    tr = closed_loop(ctrl, arm, HOLD_S + FORCE_S, hook)
    w = int(round(WINDOW_S / CONTROL_DT))
    out: dict[str, Any] = {"finite": tr.finite}
    if not tr.finite or len(tr.x) < k_step + w:
        out.update(stable=False, unstable_reason="non-finite state or torque", sse_m=math.inf,
                   stiffness_error_pct=math.inf, displacement_m=0.0,
                   peak_tau_ratio=float(np.max(tr.tau_ratio, initial=0.0)), saturation=1.0,
                   null_drift_rad=math.inf, rot_sse_rad=math.inf)
        return out
    hold = slice(k_step - w, k_step)
    end = slice(len(tr.x) - w, len(tr.x))
    sse = float(np.linalg.norm(np.mean(tr.x[hold] - tr.x_d[hold], axis=0)))
    fa = setup.force_axis
    f = float(np.linalg.norm(force))
    dx = float(np.mean(tr.x[end, fa]) - np.mean(tr.x[hold, fa]))
    dx_true_vec = np.mean(tr.x_true[end], axis=0) - np.mean(tr.x_true[hold], axis=0)
    unit = force / f
    dx_true = float(dx_true_vec @ unit)
    k_o = float(setup.impedance.stiffness[fa])
    k_meas = f / abs(dx) if dx != 0.0 else math.inf
    k_true = f / abs(dx_true) if dx_true != 0.0 else math.inf
    excursion, drift = _hold_excursion(robot, setup, tr.q[:k_step])
    ok_hold, why_hold = _stable(tr, 0, k_step)
    settled: dict[str, Any] = {}
    if (not ok_hold and why_hold.endswith("envelope growing")
            and float(np.mean(tr.saturated[:k_step])) <= SLOW_SATURATION_MAX):
        # The hold alone (same plant, same noise, same disturbance), HOLD_SETTLE_S longer.
        # Not where the torque saturates: a saturated divergence settles into a bounded limit
        # cycle (a 400 × target inertia on the double pendulum: 100 % of cycles), not a rest.
        longer = closed_loop(_controller(robot, setup, mode),
                             _fresh_plant(robot, setup, job, held=True), HOLD_S + HOLD_SETTLE_S)
        settled = {"hold_settle_s": HOLD_SETTLE_S, "hold_growing_at_end": why_hold}
        ok_hold, why_hold = _stable(longer)
        if not ok_hold:
            why_hold += f" (after a {HOLD_SETTLE_S:g} s longer hold)"
    ok_force, why_force = _stable(tr, k_step)
    out.update(
        stable=ok_hold and ok_force,
        unstable_reason="; ".join(f"{phase}: {why}" for phase, why in
                                  (("hold", why_hold), ("force step", why_force)) if why),
        sse_m=sse,
        displacement_m=abs(dx),
        rot_sse_rad=float(np.mean(tr.rot_err[hold])),
        stiffness_target=k_o,
        stiffness_realised=k_meas,
        stiffness_error_pct=100.0 * abs(k_meas / k_o - 1.0),
        stiffness_realised_true=k_true,
        stiffness_error_true_pct=100.0 * abs(k_true / k_o - 1.0),
        peak_tau_ratio=float(np.max(tr.tau_ratio)),
        saturation=float(np.mean(tr.saturated)),
        null_drift_rad=drift,
        joint_excursion_rad=excursion,
        integral_at_bound={"hold": _bound_axes(setup, tr, hold),
                           "force step": _bound_axes(setup, tr, end)},
        **range_excess(robot, tr.q),
        **settled,
    )
    return out


def _bound_axes(setup: Setup, tr: Trace, window: slice) -> list[str]:
    """The task axes whose PID integral sat at its anti-windup bound for most of ``window``
    (the window a steady-state figure is read over): there the compensator could add no more
    force, and that figure is the bound's, not the law's."""
    if tr.at_bound is None or not len(tr.at_bound[window]):
        return []
    share = np.mean(tr.at_bound[window], axis=0)
    return [setup.task.labels[i] for i in np.flatnonzero(share > 0.5)]


def _hold_excursion(robot: Robot, setup: Setup, qs: np.ndarray) -> tuple[float, float]:
    """The hold's largest joint excursion from its start, all of it and its null-space part
    [rad]: ``max |Δq|`` and ``max |N Nᵀ Δq|`` (N an orthonormal basis of null(J_task) at home,
    Δq = q ⊖ q₀). The null-space check judges the second: the first also holds the task's own
    transient (alex's right arm: 0.121 rad 0.55 s into the hold while the PID takes out the
    unsensed disturbance, 0.067 rad of it in the null space). Analysis only: the SVD is the
    battery's, not the law's."""
    model = robot.model
    dq = np.array([pin.difference(model, qs[0], q) for q in qs])
    N = null_basis(robot, setup.task)
    null = dq @ N @ N.T if N.shape[1] else np.zeros_like(dq)
    return float(np.max(np.abs(dq))), float(np.max(np.abs(null)))


def track(robot: Robot, setup: Setup, job: ArmJob, mode: str) -> dict[str, Any]:
    """Battery item 3: X_d = X_0 + stroke (1 − cos ω t)/2, ω = 2π·0.25 Hz, for TRACK_S, then
    its end point held for TRACK_REST_S; a rest whose envelope still grows is run again
    TRACK_SETTLE_S longer and judged on that (the SINGULAR_SETTLE_S rule of the singular
    approach)."""
    arm = _fresh_plant(robot, setup, job)
    ctrl = _controller(robot, setup, mode)
    w = 2.0 * math.pi * 0.25
    axes = list(setup.task.position_axes)
    stroke = setup.stroke[axes]
    n = setup.task.dim
    x0 = np.zeros(len(axes))
    R0 = np.eye(3)
    xd = np.zeros(n)
    xdd = np.zeros(n)

    k_rest = int(round(TRACK_S / CONTROL_DT))

    def hook(k: int, c: ImpedanceController, a: SimulatedArm) -> None:
        if k == 0 or k > k_rest:
            return
        if k == 1:
            x0[:] = c.x_d
            R0[:] = c.R_d
        t = k * CONTROL_DT
        if k == k_rest:  # the rest: hold the stroke's end point
            xd.fill(0.0)
            xdd.fill(0.0)
        else:
            xd[: len(axes)] = stroke * 0.5 * w * math.sin(w * t)
            xdd[: len(axes)] = stroke * 0.5 * w * w * math.cos(w * t)
        c.set_target(x0 + stroke * 0.5 * (1.0 - math.cos(w * t)), xd, xdd,
                     R0 if c.task.orientation else None)

    tr = closed_loop(ctrl, arm, TRACK_S + TRACK_REST_S, hook)
    out = _track_figures(tr, k_rest, robot)
    if (not out["stable"] and out["unstable_reason"].endswith("envelope growing")
            and out["saturation"] <= SLOW_SATURATION_MAX):
        # The same run (same plant, same noise, same stroke) with a longer rest: its verdict.
        longer = closed_loop(_controller(robot, setup, mode), _fresh_plant(robot, setup, job),
                             TRACK_S + TRACK_REST_S + TRACK_SETTLE_S, hook)
        growing = out["unstable_reason"]
        out = _track_figures(longer, k_rest, robot)
        out.update(settle_s=TRACK_SETTLE_S, growing_at_rest_end=growing)
        if not out["stable"]:
            out["unstable_reason"] += f" (after a {TRACK_SETTLE_S:g} s longer rest)"
    return out


def _track_figures(tr: Trace, k_rest: int, robot: Robot) -> dict[str, Any]:
    """A track's figures: tracking RMS over the stroke, stability over the rest (speeds bounded
    over the whole run, growth judged over the rest: a tracking error that follows the stroke's
    phase is not a divergence)."""
    if not tr.finite:
        return {"finite": False, "stable": False, "unstable_reason": "non-finite state or torque",
                "rms_m": math.inf, "peak_tau_ratio": float(np.max(tr.tau_ratio, initial=0.0)),
                "saturation": 1.0}
    e = np.linalg.norm(tr.x[1:k_rest] - tr.x_d[1:k_rest], axis=1)
    ok, why = _stable(tr, 1, growth_start=k_rest)
    return {
        "finite": True,
        "stable": ok,
        "unstable_reason": why,
        "rms_m": float(np.sqrt(np.mean(e**2))),
        "peak_tau_ratio": float(np.max(tr.tau_ratio)),
        "saturation": float(np.mean(tr.saturated)),
        **range_excess(robot, tr.q),
    }


def _approach_target(robot: Robot, setup: Setup, t_move: float,
                     ) -> Callable[[int, ImpedanceController, SimulatedArm], None]:
    """The singular approach's target as a :func:`closed_loop` hook: FK(q(s)), q(s) from home
    to ``q_singular`` along a smoothstep over ``t_move``; the twist from the nominal J·q̇
    (exact), the acceleration left at 0."""
    model = robot.model
    data = model.createData()
    delta = pin.difference(model, robot.q_home, setup.q_singular)
    axes = list(setup.task.position_axes)
    rows = setup.task.rows

    def hook(k: int, c: ImpedanceController, a: SimulatedArm) -> None:
        if k == 0:
            return
        t = min(k * CONTROL_DT, t_move) / t_move
        s = t * t * (3.0 - 2.0 * t)
        ds = (6.0 * t * (1.0 - t)) / t_move if k * CONTROL_DT < t_move else 0.0
        q = pin.integrate(model, robot.q_home, s * delta)
        J = _jacobian(model, data, q, robot.frame_id)  # also updates data.oMf
        oMf = data.oMf[robot.frame_id]
        twist = (J @ (ds * delta))[rows]
        c.set_target(oMf.translation[axes], twist, None,
                     oMf.rotation.copy() if c.task.orientation else None)

    return hook


def singular_pace(robot: Robot, setup: Setup) -> float:
    """The first of SINGULAR_SLOWDOWNS at which the PID law on its own model (the plant
    :meth:`rt.sim.PlantConfig.ideal` with the design's armature and the 20 Hz lag it was
    designed for: no friction, noise or model error) follows the singular approach with every
    torque within STEP_LOAD_MAX of its rating and nothing refused; the last where none does.

    The approach is a test of the law at a singularity, not of the arm's speed: a chain that
    cannot swing through it at the nominal pace is moved slower (simple_humanoid's arm: its
    waist joints, 22 kg·m² of joint inertia against a 30 N·m rating, saturated on 73 % of the
    approach at the nominal pace, from its joint damping alone at 0.13 rad/s, and on none at
    three times its duration). The pace follows from the design: one per arm, all modes."""
    for factor in SINGULAR_SLOWDOWNS:
        t_move = SINGULAR_S * 2.0 / 3.0 * factor
        arm = SimulatedArm(robot, dataclasses.replace(
            PlantConfig.ideal(physics_dt=5e-4), torque_lag_hz=20.0, armature=setup.armature))
        arm.reset(robot.q_home)
        try:
            tr = closed_loop(_controller(robot, setup, "pid"), arm, t_move,
                             _approach_target(robot, setup, t_move))
        except ImpedanceError:  # a target or a state the law refuses: slower, then
            continue
        if tr.finite and float(np.max(tr.tau_ratio, initial=0.0)) <= STEP_LOAD_MAX:
            return factor
    return SINGULAR_SLOWDOWNS[-1]


def _paced(robot: Robot, setup: Setup) -> Setup:
    """``setup`` with the singular approach's pace (:func:`singular_pace`) where the battery
    runs it."""
    if "singular" not in RUNS:
        return setup
    return dataclasses.replace(setup, singular_slowdown=singular_pace(robot, setup))


def approach_singular(robot: Robot, setup: Setup, job: ArmJob, mode: str) -> dict[str, Any]:
    """Battery item 4: the target follows FK(q(s)), q(s) from home to ``q_singular``.

    ``s`` is a smoothstep over the first 2/3 of SINGULAR_S (× ``setup.singular_slowdown``,
    :func:`singular_pace`), then the target holds the singular pose for SINGULAR_S / 3. Twist
    targets come from the nominal J·q̇ (exact), accelerations are left at 0.
    """
    model = robot.model
    arm = _fresh_plant(robot, setup, job)
    ctrl = _controller(robot, setup, mode)
    t_move = SINGULAR_S * 2.0 / 3.0 * setup.singular_slowdown
    seconds = t_move + SINGULAR_S / 3.0
    sv_end = np.linalg.svd(
        _jacobian(model, model.createData(), setup.q_singular, robot.frame_id)[setup.task.rows],
        compute_uv=False)
    hook = _approach_target(robot, setup, t_move)
    k_hold = int(round(t_move / CONTROL_DT))
    tr = closed_loop(ctrl, arm, seconds, hook)
    out = _singular_figures(robot, tr, k_hold, sv_end)
    if not out["stable"] and out["unstable_reason"].endswith("envelope growing"):
        # The same run (same plant, same noise) with a longer hold: its figures and verdict.
        longer = closed_loop(_controller(robot, setup, mode), _fresh_plant(robot, setup, job),
                             seconds + SINGULAR_SETTLE_S, hook)
        growing = out["unstable_reason"]
        out = _singular_figures(robot, longer, k_hold, sv_end)
        out.update(settle_s=SINGULAR_SETTLE_S, growing_at_hold_end=growing)
        if not out["stable"]:
            out["unstable_reason"] += f" (after a {SINGULAR_SETTLE_S:g} s longer hold)"
    out["slowdown"] = setup.singular_slowdown
    return out


def _singular_figures(robot: Robot, tr: Trace, k_hold: int, sv_end: np.ndarray) -> dict[str, Any]:
    """The record of one singular approach (:func:`approach_singular`) from its trace."""
    out: dict[str, Any] = {
        "finite": tr.finite,
        "sigma_min_end": float(sv_end[-1]),
        "cond_end": float(sv_end[-1] / sv_end[0]),
        "peak_tau_ratio": float(np.max(tr.tau_ratio, initial=0.0)),
        "settle_s": 0.0,
        "growing_at_hold_end": "",
        **range_excess(robot, tr.q),
    }
    if not tr.finite:
        out.update(stable=False, unstable_reason="non-finite state or torque",
                   final_error_m=math.inf, saturation=1.0)
        return out
    ok, why = _stable(tr, 1, growth_start=k_hold)  # growth: while the target holds the pose
    out.update(stable=ok, unstable_reason=why,
               final_error_m=float(np.linalg.norm(tr.x[-1] - tr.x_d[-1])),
               saturation=float(np.mean(tr.saturated)))
    return out


#: The battery's runs, in order.
RUNS: dict[str, Callable[[Robot, Setup, ArmJob, str], dict[str, Any]]] = {}


def _run_defaults(test: str) -> dict[str, Any]:
    """The figures of a run that produced none (it raised): infinite errors, no motion."""
    if test == "hold_force":
        return {"sse_m": math.inf, "stiffness_error_pct": math.inf, "displacement_m": 0.0,
                "peak_tau_ratio": 0.0, "saturation": 0.0, "null_drift_rad": math.inf,
                "rot_sse_rad": math.inf}
    if test == "track":
        return {"rms_m": math.inf, "peak_tau_ratio": 0.0, "saturation": 0.0}
    return {"final_error_m": math.inf, "peak_tau_ratio": 0.0, "saturation": 0.0,
            "cond_end": math.nan}


def run_safely(test: str, robot: Robot, setup: Setup, job: ArmJob, mode: str) -> dict[str, Any]:
    """One run of the battery; an exception inside it is a recorded failure with its message."""
    try:
        return RUNS[test](robot, setup, job, mode)
    except Exception as exc:  # the battery goes on: the run failed, with this message
        msg = " ".join(f"{type(exc).__name__}: {exc}".split())
        return {**_run_defaults(test), "finite": False, "stable": False, "error": msg,
                "unstable_reason": f"raised {msg}"}


def torque_feasibility(robot: Robot, setup: Setup, variant: str = "nominal") -> dict[str, Any]:
    """The static torque the plant needs at home, against the ratings, before any run.

    ``gravity``: the plant's gravity torque (masses × PLANT_MASS_SCALE, the variant) as a fraction
    of each joint's rating; ``loaded``: with the battery's endpoint forces (the unsensed hold
    disturbance and the force step, ``g − Jᵀ (d + F)``). Returns the largest ratio of each, the
    joint that sets it and the sentence of the report.
    """
    g, jt = static_load(robot, plant_robot(robot, variant))
    loaded = g - jt @ (setup.hold_disturbance + setup.force)
    limit = np.asarray(robot.torque_limit, dtype=float)
    names = _dof_names(robot.model)
    out: dict[str, Any] = {}
    for key, tau in (("gravity", g), ("loaded", loaded)):
        ratio = np.abs(tau) / limit
        i = int(np.argmax(ratio))
        out[key] = float(ratio[i])
        out[f"{key}_joint"] = names[i]
        out[f"{key}_n_m"] = float(abs(tau[i]))
        out[f"{key}_limit_n_m"] = float(limit[i])
    out["gravity_text"] = (f"gravity at home needs {100 * out['gravity']:.0f} % of "
                           f"{out['gravity_joint']}'s rating ({out['gravity_n_m']:.3g} of "
                           f"{out['gravity_limit_n_m']:.3g} N·m)")
    out["loaded_text"] = (f"gravity and the battery's forces at home need {100 * out['loaded']:.0f} "
                          f"% of {out['loaded_joint']}'s rating ({out['loaded_n_m']:.3g} of "
                          f"{out['loaded_limit_n_m']:.3g} N·m)")
    return out


def plant_alone(robot: Robot, setup: Setup, job: ArmJob, seconds: float) -> str:
    """Whether the plant diverges with zero torque, no controller (``""`` if it stays bounded).

    Run when a closed-loop run went non-finite: a plant that blows up on its own is
    ``plant_unstable``, not the law's divergence.
    """
    arm = _fresh_plant(robot, setup, job)
    zero = np.zeros(robot.nv)
    n = int(round(seconds / CONTROL_DT))
    try:
        for k in range(n):
            arm.step(zero, CONTROL_DT)
            if not (np.all(np.isfinite(arm.q)) and float(np.max(np.abs(arm.v))) < 1e3):
                return (f"the plant diverges with zero torque, no controller, within "
                        f"{1e3 * (k + 1) * CONTROL_DT:.0f} ms")
    except Exception as exc:
        return f"the plant raised with zero torque: {type(exc).__name__}: {exc}"
    return ""


def _mujoco_builds(robot: Robot, setup: Setup, seed: int) -> bool:
    try:
        plant_for(robot, setup, "nominal", seed, plant="mujoco")
    except Exception:
        return False
    return True


def validate_arm(job: ArmJob, robot: Robot | None = None) -> dict[str, Any]:
    """The full battery on one arm, in the three modes; the checks and the verdict.

    ``robot``: ``job.load()`` where the caller has loaded it already (:func:`_safe_validate`);
    the record's ``wall_s`` then leaves the load out.

    Never raises for what a run does: an exception inside a run is that run's failure
    (:func:`run_safely`), a plant that diverges with no controller is ``plant_unstable``
    (:func:`plant_alone`), and an arm whose gravity at home exceeds a joint's rating is
    ``refused`` (cause ``torque_infeasible``) without running (:func:`torque_feasibility`).
    The loader's refusal and an exception of the design are :func:`_safe_validate`'s.
    """
    t0 = time.perf_counter()
    if robot is None:
        robot = job.load()
    setup = design(robot, job.variant)
    feasible = torque_feasibility(robot, setup, job.variant)
    if feasible["gravity"] > TORQUE_FEASIBLE_MAX:
        # Not run, like any refusal: the arm cannot hold itself at its best home.
        rec = _failed_record(job, None, "torque_infeasible", feasible["gravity_text"],
                             robot=robot, status="refused")
        rec["torque"] = {k: v for k, v in feasible.items() if not k.endswith("_text")}
        rec["wall_s"] = time.perf_counter() - t0
        return rec
    if setup.stability is not None and not setup.stability.stable:
        st = setup.stability
        return _failed_record(
            job, None, "refused", f"no stable gains: every candidate's linearised closed loop "
            f"is unstable on the design plant (best: {setup.gain_rule}, ρ = {st.radius:.5f} at "
            f"{st.frequency_hz:.1f} Hz; controller.analysis.stability)", robot=robot,
            status="refused")
    push = float(np.linalg.norm(setup.force))
    k_step = float(setup.impedance.stiffness[setup.force_axis])
    step = push / k_step
    if step > setup.reach:
        # The force step must exceed the plant's friction; at the stiffest stable gains it then
        # moves the endpoint further than the chain reaches: nothing the battery could measure.
        return _failed_record(
            job, None, "friction_stuck", f"friction beyond any stable stiffness: the force step "
            f"({push:.3g} N, {FRICTION_MARGIN:g} × the joints' friction "
            f"at the endpoint) would move it {step:.3g} m at the stiffest stable K_o "
            f"({k_step:.3g} N/m), beyond its "
            f"{setup.reach:.3g} m reach", robot=robot, status="refused")
    if job.plant == "mujoco":  # refused by the MuJoCo plant before any run (its model check)
        try:
            plant_for(robot, setup, job.variant, job.seed, plant="mujoco")
        except Exception as exc:
            if job.variant != "nominal" and _mujoco_builds(robot, setup, job.seed):
                # The arm builds and the variant does not: the variant's mapping onto MuJoCo's
                # model is at fault (rt.mujoco_model.apply_steps), not the arm. Never a refusal.
                return _failed_record(job, exc, "error", f"mujoco plant, variant "
                                      f"{job.variant}: {exc}", robot=robot)
            return _failed_record(job, None, "refused", f"mujoco plant: {exc}", robot=robot,
                                  status="refused")
    setup = _paced(robot, setup)
    runs: dict[str, dict[str, Any]] = {}
    for mode in MODES:
        runs[mode] = {test: run_safely(test, robot, setup, job, mode) for test in RUNS}
    blowup = ""
    if any(not m.get("finite", True) and "error" not in m for r in runs.values()
           for m in r.values()):
        blowup = plant_alone(robot, setup, job, HOLD_S + FORCE_S)
    return summarise(job, robot, setup, runs, time.perf_counter() - t0, plant_unstable=blowup,
                     torque=feasible)


def design_record(job: ArmJob, robot: Robot) -> dict[str, Any]:
    """The design of one arm without its battery (``impedance validate --design-only``):
    status ``designed``, :func:`~controller.validation.design.design_hash`, the task, the gain
    rule, the design plant's closed-loop radius and the force step."""
    setup = _paced(robot, design(robot, job.variant))  # as validate_arm: the same hash
    return {**_identity(job, robot), "status": "designed", "passed": True, "failures": [],
            "nv": robot.nv, "task": str(setup.task), "task_reason": setup.task_reason,
            "design_hash": design_hash(robot, setup), "gain_rule": setup.gain_rule,
            "closed_loop_radius": None if setup.stability is None else setup.stability.radius,
            "force_n": float(np.linalg.norm(setup.force)),
            "acceleration_filter_hz": setup.acceleration_filter_hz,
            "singular_slowdown": setup.singular_slowdown}


def _safe_validate(job: ArmJob, design_only: bool = False) -> dict[str, Any]:
    """:func:`validate_arm` (``design_only``: :func:`design_record`), never raising: a URDF,
    frame or home the loader refuses (or a ``job.refused`` found before) is ``refused`` with
    its one-line reason; an exception of the design or of the battery's plumbing is a ``fail``
    of cause ``error`` naming the arm."""
    if job.refused is not None:
        return _failed_record(job, None, "refused", job.refused, status="refused")
    try:
        robot = job.load()
        task_fit(robot)  # a frame the chain cannot move (a wheel, a rotor) is refused too
    except (ImpedanceError, ValueError, KeyError, OSError) as exc:
        text = str(exc)
        for known in (job.urdf, job.label):  # the record names the file and the arm already
            if known and text.startswith(f"{known}: "):
                text = text[len(known) + 2:]
        return _failed_record(job, None, "refused", text, status="refused")
    try:
        return design_record(job, robot) if design_only else validate_arm(job, robot)
    except Exception as exc:  # a failure names the arm; the sweep goes on
        return _failed_record(job, exc)


RUNS.update(hold_force=hold_and_force_step, track=track, singular=approach_singular)
