"""Singularity robustness: our Jᵀ law against laws that invert the Jacobian, in closed loop.

Scenes (SPEC §6, paper §IV(2)):

- ``artra3_elbow_stretched``: the paper's arm, 3-D position task; the target moves radially out
  from the shoulder to 110 % of the reach, so the elbow is pulled straight (workspace boundary).
- ``artra3_first_axis``: the target is brought onto the first (yaw) joint's axis, where that
  joint's column of J vanishes, then sways across it.
- ``ur5_wrist``: UR5, 6-D pose task; the target follows the poses of a joint path on which q5
  crosses 0 (wrist axes 4 and 6 aligned).

``ours_JT_unclamped`` is our controller with its output bound lifted, so that the Jᵀ law's own
demand can be compared with the (never clamped) demands of the baselines; ``ours_JT_jdamp`` adds
the controller's opt-in joint damping (:data:`JOINT_DAMPING`). The plant does not
enforce joint limits: cycles spent outside the URDF's range are counted (an elbow that flips
through the straight pose shows there).

Each law is run against the same simulated arm (``rt.sim.SimulatedArm`` with an ideal plant when
available, else :class:`AbaPlant`), actuators saturating at the torque limit. Reported per law:
peak commanded |τ| (and as a fraction of the limit), peak |q̇|, tracking error ‖X − X_d‖,
σ_min(J) along the path, and the count of non-finite values in the commands (a non-finite
command is replaced by zero torque before it reaches the plant).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from bench.baselines import ResolvedAccelerationLaw
from bench.common import make_controller, params_from_controller

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
LAWS = ("ours_JT", "ours_JT_unclamped", "ours_JT_jdamp", "J_pinv", "dls_0.01", "dls_0.2")
#: Joint damping of the ``ours_JT_jdamp`` variant [N·m·s/rad].
JOINT_DAMPING = 2.0
SERIES_POINTS = 200


class AbaPlant:
    """A plain forward-dynamics plant (semi-implicit Euler on ``pin.aba``), torque-saturating.

    Used when ``rt.sim`` is not importable. Same read/step interface as ``SimulatedArm``.

    Args:
        robot: The arm.
        physics_dt: Integration step [s].
    """

    @dataclass
    class Reading:
        q: np.ndarray
        v: np.ndarray
        wrench: np.ndarray

    def __init__(self, robot: Any, physics_dt: float) -> None:
        self.model = pin.Model(robot.model)
        self.data = self.model.createData()
        self.limit = np.asarray(robot.torque_limit, dtype=float)
        self.h = physics_dt
        self.q = robot.q_home.copy()
        self.v = np.zeros(self.model.nv)

    def reset(self, q0: np.ndarray) -> None:
        """Start at rest at ``q0``."""
        self.q = np.array(q0, dtype=float)
        self.v = np.zeros(self.model.nv)

    def read(self) -> AbaPlant.Reading:
        """Exact state and a zero wrench (no contact)."""
        return AbaPlant.Reading(self.q.copy(), self.v.copy(), np.zeros(6))

    def step(self, tau: np.ndarray, duration: float) -> None:
        """Hold ``tau`` (clipped to the limits) for ``duration`` [s]."""
        tau = np.clip(tau, -self.limit, self.limit)
        n = max(1, int(round(duration / self.h)))
        h = duration / n
        for _ in range(n):
            a = pin.aba(self.model, self.data, self.q, self.v, tau)
            self.v = self.v + h * a
            self.q = pin.integrate(self.model, self.q, h * self.v)


def _make_plant(robot: Any, physics_dt: float) -> tuple[Any, str]:
    try:
        from rt.sim import PlantConfig, SimulatedArm
    except ImportError:
        return AbaPlant(robot, physics_dt), "bench.singularity.AbaPlant (pin.aba, ideal)"
    return SimulatedArm(robot, PlantConfig.ideal(physics_dt=physics_dt)), "rt.sim.SimulatedArm (ideal)"


def _min_jerk(s: float) -> tuple[float, float, float]:
    """Minimum-jerk profile and its first two derivatives on s ∈ [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return (10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 - 60 * s**3 + 30 * s**4,
            60 * s - 180 * s**2 + 120 * s**3)


@dataclass
class Scene:
    """One singular scenario.

    Attributes:
        key: Name in the report.
        robot: Robot short name.
        task: Task spec (``xyz``, ``pose``).
        q0: Start configuration.
        target: ``target(t) -> (x_d, xd_d, xdd_d, R_d | None)``.
        duration: Simulated time [s].
        description: What the scene does.
    """

    key: str
    robot: Any
    task: str
    q0: np.ndarray
    target: Any
    duration: float
    description: str


def _cartesian_line(p0: np.ndarray, p1: np.ndarray, move: float) -> Any:
    def target(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, None]:
        s, sd, sdd = _min_jerk(t / move)
        d = p1 - p0
        return p0 + s * d, sd / move * d, sdd / move**2 * d, None

    return target


def scenes(quick: bool) -> list[Scene]:
    """The three scenes (shorter moves in quick mode)."""
    from controller import load_robot

    move = 1.5 if quick else 3.0
    hold = 0.5 if quick else 1.0
    out: list[Scene] = []

    artra = load_robot("artra3")
    model, data = artra.model, artra.model.createData()
    q0 = artra.q_home.copy()
    pin.framesForwardKinematics(model, data, q0)
    x0 = data.oMf[artra.frame_id].translation.copy()
    shoulder = data.oMi[2].translation.copy()
    q_straight = q0.copy()
    q_straight[2] = 0.0
    pin.framesForwardKinematics(model, data, q_straight)
    reach = float(np.linalg.norm(data.oMf[artra.frame_id].translation - shoulder))
    direction = (x0 - shoulder) / np.linalg.norm(x0 - shoulder)
    boundary = shoulder + reach * direction
    beyond = shoulder + 1.1 * reach * direction
    to_boundary = _cartesian_line(x0, boundary, move)
    past_boundary = _cartesian_line(boundary, beyond, hold)

    def stretch(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, None]:
        # Min-jerk to the boundary (at rest there), then on to 110 % of the reach.
        return to_boundary(t) if t < move else past_boundary(t - move)

    out.append(Scene(
        "artra3_elbow_stretched", artra, "xyz", q0, stretch, move + 1.5 * hold,
        f"target to the workspace boundary (reach {reach:.3f} m), then on to 110 % of it: "
        "elbow pulled straight",
    ))
    # The yaw axis is vertical through the first joint's origin. The target goes onto it below
    # the shoulder, as far from the shoulder as the start point (inside the joint ranges), then
    # sways across it sideways (±2 cm at 1 Hz): each crossing asks J⁺ for a yaw half-turn.
    # (Passing the target through the axis to the far side would need a yaw half-turn beyond
    # the joint's ±2.9 rad range.)
    pin.framesForwardKinematics(model, data, q0)
    axis_point = np.array([*data.oMi[1].translation[:2],
                           shoulder[2] - float(np.linalg.norm(x0 - shoulder))])
    to_axis = _cartesian_line(x0, axis_point, move)
    sway_m, sway_hz = 0.02, 1.0  # [m], [Hz]

    def onto_axis(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, None]:
        if t < move:
            return to_axis(t)
        w = 2.0 * np.pi * sway_hz
        tt = t - move
        lateral = np.array([0.0, 1.0, 0.0])
        return (axis_point + sway_m * np.sin(w * tt) * lateral,
                sway_m * w * np.cos(w * tt) * lateral,
                -sway_m * w * w * np.sin(w * tt) * lateral, None)

    out.append(Scene(
        "artra3_first_axis", artra, "xyz", q0, onto_axis, move + 2.0 * hold,
        "target onto the first joint's axis, then swaying across it (yaw column of J vanishes)",
    ))

    ur5 = load_robot("ur5")
    qa = ur5.q_home.copy()
    qa[4] = -0.35
    qb = ur5.q_home.copy()
    qb[4] = 0.35
    # The UR5 home has q5 = -π/2; the wrist is singular at q5 = 0: move q5 through it.
    m5, d5 = ur5.model, ur5.model.createData()

    def ur5_target(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        s, sd, sdd = _min_jerk(t / move)
        q = qa + s * (qb - qa)
        v = sd / move * (qb - qa)
        a = sdd / move**2 * (qb - qa)
        pin.forwardKinematics(m5, d5, q, v, a)
        oMf = pin.updateFramePlacement(m5, d5, ur5.frame_id)
        vel = pin.getFrameVelocity(m5, d5, ur5.frame_id, LWA).vector
        acc = pin.getFrameClassicalAcceleration(m5, d5, ur5.frame_id, LWA).vector
        return oMf.translation.copy(), vel.copy(), acc.copy(), oMf.rotation.copy()

    out.append(Scene(
        "ur5_wrist", ur5, "pose", qa, ur5_target, move + hold,
        "pose target along a joint path where q5 crosses 0 (wrist axes 4 and 6 aligned)",
    ))
    return out


def _law(name: str, robot: Any, task: str) -> tuple[Any, np.ndarray]:
    """The law and the torque limit its demand is measured against (the robot's own: the
    default bound of :func:`make_controller`)."""
    if name == "ours_JT":
        ctrl = make_controller(robot, task)
        return ctrl, ctrl.torque_limit
    if name == "ours_JT_jdamp":
        # The same controller with its opt-in joint damping −D v: at a singular pose the lost
        # task direction behaves like a null-space direction, which task-space damping misses.
        return make_controller(robot, task, joint_damping=JOINT_DAMPING), robot.torque_limit
    if name == "ours_JT_unclamped":
        # The same controller with its output bound lifted: shows the Jᵀ law's own demand.
        return make_controller(robot, task, torque_limit=1e9 * np.ones(robot.nv)), robot.torque_limit
    params = params_from_controller(make_controller(robot, task))
    lam = {"J_pinv": None, "dls_0.01": 0.01, "dls_0.2": 0.2}[name]
    return ResolvedAccelerationLaw(robot.model, params, damping=lam), params.tau_limit


def _downsample(x: np.ndarray, n: int = SERIES_POINTS) -> list[float | None]:
    """At most ``n`` evenly spaced points; non-finite ones (not computed) become None."""
    idx = np.arange(x.size) if x.size <= n else np.linspace(0, x.size - 1, n).astype(int)
    return [float(v) if np.isfinite(v) else None for v in x[idx]]


def run_scene(scene: Scene, law_name: str, dt: float, physics_dt: float) -> dict[str, Any]:
    """Run one law through one scene in closed loop.

    Args:
        scene: The scene.
        law_name: One of :data:`LAWS`.
        dt: Control period [s].
        physics_dt: Plant integration step [s].

    Returns:
        Figures and down-sampled series (σ_min, |τ|_max per cycle, ‖X − X_d‖).
    """
    robot = scene.robot
    law, limit = _law(law_name, robot, scene.task)
    plant, plant_name = _make_plant(robot, physics_dt)
    plant.reset(scene.q0)
    model, data = robot.model, robot.model.createData()
    rows = law.task.rows if law_name.startswith("ours") else law.p.rows
    lower, upper = model.lowerPositionLimit, model.upperPositionLimit
    bounded = np.isfinite(lower) & np.isfinite(upper) & (upper > lower) & (upper < 1e3)
    bounded &= model.nq == model.nv
    outside = 0
    r = plant.read()
    law.reset(r.q.copy(), r.v.copy())
    n = int(round(scene.duration / dt))
    sigma = np.full(n, np.nan)
    tau_abs = np.full(n, np.nan)
    tau_frac = np.full(n, np.nan)
    err = np.full(n, np.nan)
    qd_peak = 0.0
    nonfinite = 0
    diverged_at = None
    zero = np.zeros(model.nv)
    for k in range(n):
        t = k * dt
        x_d, xd_d, xdd_d, R_d = scene.target(t)
        law.set_target(x_d, xd_d, xdd_d, R_d)
        r = plant.read()
        q, v = r.q.copy(), r.v.copy()
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            diverged_at = t
            break
        J = pin.computeFrameJacobian(model, data, q, robot.frame_id, LWA)[rows]
        sigma[k] = float(np.linalg.svd(J, compute_uv=False)[-1])
        err[k] = float(np.linalg.norm(_position(model, data, robot.frame_id) - x_d))
        qd_peak = max(qd_peak, float(np.abs(v).max()))
        outside += int(np.any(((q < lower) | (q > upper)) & bounded))
        tau = np.array(law.update(q, v, r.wrench.copy(), dt if k else 0.0), dtype=float)
        bad = int(np.count_nonzero(~np.isfinite(tau)))
        nonfinite += bad
        if bad:
            tau_cmd = zero
        else:
            tau_abs[k] = float(np.abs(tau).max())
            tau_frac[k] = float(np.max(np.abs(tau) / limit))
            tau_cmd = np.clip(tau, -limit, limit)
        try:
            plant.step(tau_cmd, dt)
        except Exception:  # noqa: BLE001 - a plant that fails has diverged
            diverged_at = t
            break
    ok = np.isfinite(tau_abs)
    moving = err[np.isfinite(err)]
    return {
        "plant": plant_name,
        "cycles": n,
        "peak_tau_Nm": float(np.nanmax(tau_abs)) if ok.any() else None,
        "peak_tau_fraction_of_limit": float(np.nanmax(tau_frac)) if ok.any() else None,
        "saturated_cycles": int(np.count_nonzero(tau_frac[ok] >= 1.0 - 1e-9)),
        "cycles_outside_joint_limits": outside,
        "peak_qdot_rad_s": qd_peak,
        "tracking_error_rms_m": float(np.sqrt(np.mean(moving**2))) if moving.size else None,
        "tracking_error_max_m": float(moving.max()) if moving.size else None,
        "sigma_min_min": float(np.nanmin(sigma)) if np.isfinite(sigma).any() else None,
        "nonfinite_count": nonfinite,
        "diverged_at_s": diverged_at,
        "series": {
            "t_s": _downsample(np.arange(n) * dt),
            "sigma_min": _downsample(sigma),
            "tau_abs_max_Nm": _downsample(tau_abs),
            "tracking_error_m": _downsample(err),
        },
    }


def _position(model: pin.Model, data: pin.Data, frame_id: int) -> np.ndarray:
    # computeFrameJacobian ran forward kinematics at q; the frame placement still needs updating.
    return pin.updateFramePlacement(model, data, frame_id).translation.copy()


def run(quick: bool = False) -> dict[str, Any]:
    """The singularity benchmark.

    Args:
        quick: Shorter moves and a coarser plant step.

    Returns:
        The ``singularity`` section: per scene, per law.
    """
    dt = 1e-3
    physics_dt = 5e-4 if quick else 1e-4
    out: dict[str, Any] = {"config": {"dt_s": dt, "physics_dt_s": physics_dt, "quick": quick,
                                      "laws": list(LAWS)}, "scenes": {}}
    for scene in scenes(quick):
        res = {name: run_scene(scene, name, dt, physics_dt) for name in LAWS}
        ours = res["ours_JT_unclamped"]["peak_tau_Nm"]
        for r in res.values():
            r["peak_tau_ratio_to_ours"] = (
                r["peak_tau_Nm"] / ours if (r["peak_tau_Nm"] is not None and ours) else None)
        out["scenes"][scene.key] = {"robot": scene.robot.name, "task": scene.task,
                                    "description": scene.description, "laws": res}
    return out


def format_report(section: dict[str, Any]) -> str:
    """Human-readable table of a singularity section."""
    lines = ["singularity: closed loop through singular poses "
             "(peak |τ| = commanded, before the plant's saturation; sat = cycles at/over the limit)"]
    for key, sc in section["scenes"].items():
        lines.append(f"  {key} ({sc['robot']}, {sc['task']}): {sc['description']}")
        lines.append(f"    {'law':<18}{'peak|τ| N·m':>13}{'/limit':>9}{'×ours':>9}{'sat':>6}"
                     f"{'peak|q̇|':>9}{'err rms m':>10}{'err max m':>10}{'σmin':>9}{'nonfin':>7}")
        for name, r in sc["laws"].items():
            def f(x: Any, fmt: str) -> str:
                return format(x, fmt) if x is not None else "—"
            div = f"  diverged at {r['diverged_at_s']:.3f} s" if r["diverged_at_s"] is not None else ""
            lines.append(
                f"    {name:<18}{f(r['peak_tau_Nm'], '13.4g')}"
                f"{f(r['peak_tau_fraction_of_limit'], '9.3g')}{f(r['peak_tau_ratio_to_ours'], '9.3g')}"
                f"{r['saturated_cycles']:>6}{r['peak_qdot_rad_s']:9.2f}"
                f"{f(r['tracking_error_rms_m'], '10.4f')}{f(r['tracking_error_max_m'], '10.4f')}"
                f"{f(r['sigma_min_min'], '9.1e')}{r['nonfinite_count']:>7}"
                f"{r['cycles_outside_joint_limits']:>13}{div}"
            )
    return "\n".join(lines)


