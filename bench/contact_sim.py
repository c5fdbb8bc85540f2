"""The nonlinear contact check behind ``impedance contact --sim``: the simulated arm on a wall.

The linear model of :mod:`controller.contact` predicts the critical compensator gain scale
s*(k_e); here the simulated arm (``rt.sim.SimulatedArm``, or MuJoCo: ``plant="mujoco"``) is
pressed on a wall of that stiffness and the contact force's growth rate is measured either side
of the prediction (:func:`simulated_boundary`); fixed high gains are compared with the gain
schedule on the rigid wall (:func:`schedule_comparison`), and clipping with the QP allocation
for a target beyond the actuators (:func:`allocation_comparison`). docs/CONTACT.md has the
figures.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller.contact import (
    ACTUATOR_BANDWIDTH_HZ,
    ENV_DAMPING_RATIO,
    SAMPLE_PERIOD_S,
    ContactAxis,
    Environment,
    FloatArray,
    critical_gain_scale,
    effective_mass,
    inverse_task_inertia,
    significant_modes,
    stability_margin,
)
from controller.errors import ConfigError

__all__ = [
    "ContactSim",
    "allocation_comparison",
    "contact_configuration",
    "matched_axis",
    "plot_sim",
    "run_sim",
    "schedule_comparison",
    "simulate_contact",
    "simulated_boundary",
]

# --- the nonlinear check: the simulated arm against a wall (rt/sim.py, rt/environment.py) ------
#
# What is matched between the linear model and the simulation (so that both describe one system):
#   * the arm: artra2 in the configuration where the plant's Λ⁻¹ = J M⁻¹ Jᵀ is diagonal in (x, z)
#     (:func:`contact_configuration`), so that the contact axis z does not couple to x; the plant
#     mass m and the model mass m̂ are the mobility masses there (armature 0.04 kg·m² in the plant,
#     none in the controller's model);
#   * the plant: PlantConfig.ideal() + the 20 Hz torque lag + the armature + a 50 Hz force-sensor
#     low-pass (``force_filter_hz``, the linear model's ``sensor_bandwidth_hz``); no friction, no
#     noise, no torque non-linearity, exact link masses (those are not in the linear model);
#   * the law: 1 kHz, 40 Hz acceleration filter, PID, only the contact axis's gains scaled by s;
#   * the wall: k_e, b_e = 2 ζ_e √(k_e m) with ζ_e = 0.05, pre-loaded to the contact equilibrium.
# Not matched, and measured: the plant integrates at physics_dt = 1e-4 s, which adds ≈ 7 s⁻¹ of
# numerical damping to the 88 Hz velocity-loop branch (σ at k_e = 10³, s = 50: −11.6 s⁻¹ at
# 1e-4 s, −8.0 at 5e-5, −5.8 at 2e-5, −5.1 at 1e-5; linear −4.4), so where that branch is the
# one that crosses (k_e below ≈ 6.5·10³ N/m) the simulated boundary lies 5–9 % above s*.


#: The plants the simulated check runs on.
PLANT_ENGINES = ("pinocchio", "mujoco")


@dataclass(frozen=True)
class ContactSim:
    """Parameters of the simulated contact experiment (defaults: see the comment above).

    Attributes:
        robot: Arm short name (a 2-DOF vertical-plane arm, task "xz").
        armature: Plant reflected rotor inertia per joint [kg·m²].
        torque_lag_hz: Actuator torque bandwidth [Hz].
        sensor_hz: Force-sensor low-pass bandwidth [Hz] (plant and linear model).
        env_damping_ratio: ζ_e of the wall.
        force: Pre-load force against the wall [N] (the commanded contact force).
        elbow: Elbow angle of the contact configuration [rad].
        settle_s: Time in conventional mode at the pre-loaded equilibrium before the compensator
            is switched on (0.2 s ramp) [s].
        observe_s: Observation time after the perturbation [s].
        kick: Unsensed force pulse on the endpoint that perturbs the equilibrium [N] (5 ms).
        dt: Control period [s].
        plant_engine: ``"pinocchio"`` (``rt.sim.SimulatedArm`` with the spring-damper
            :class:`rt.environment.Wall` evaluated in Python) or ``"mujoco"``
            (``rt.mujoco_contact.MujocoWallArm``: a sphere at the control frame on a plane, on
            MuJoCo's own contact solver, solref/solimp set from k_e and b_e).
    """

    robot: str = "artra2"
    armature: float = 0.04
    torque_lag_hz: float = ACTUATOR_BANDWIDTH_HZ
    sensor_hz: float = 50.0
    env_damping_ratio: float = ENV_DAMPING_RATIO
    force: float = 10.0
    elbow: float = 1.2
    settle_s: float = 1.5
    observe_s: float = 0.6
    kick: float = 2.0
    dt: float = SAMPLE_PERIOD_S
    plant_engine: str = "pinocchio"

    def __post_init__(self) -> None:
        if self.plant_engine not in PLANT_ENGINES:
            raise ConfigError("plant_engine", f"= {self.plant_engine!r}: choose one of "
                              + ", ".join(PLANT_ENGINES))

    def plant(self) -> Any:
        """The matched simulated plant (rt.sim.PlantConfig)."""
        import dataclasses

        from rt.sim import PlantConfig

        return dataclasses.replace(
            PlantConfig.ideal(), torque_lag_hz=self.torque_lag_hz, armature=self.armature,
            force_filter_hz=self.sensor_hz,
        )


def _arm(robot: Any, plant: Any, setup: ContactSim, seed: int = 0) -> Any:
    """The simulated arm of ``setup.plant_engine`` (not reset)."""
    if setup.plant_engine == "mujoco":
        from rt.mujoco_contact import ContactWall, MujocoWallArm

        return MujocoWallArm(robot, plant, seed, wall=ContactWall())
    from rt.sim import SimulatedArm

    return SimulatedArm(robot, plant, seed=seed)


def _put_wall(arm: Any, point: Any, stiffness: float, setup: ContactSim,
              mass: float) -> Callable[[], float]:
    """A wall (normal +z) of stiffness k_e and b_e = 2 ζ_e √(k_e m) at ``point`` under the arm;
    returns the getter of the normal force of the last physics step [N]."""
    if setup.plant_engine == "mujoco":
        from rt.mujoco_contact import ContactWall

        arm.set_wall(ContactWall.with_damping_ratio(
            [float(x) for x in point], (0.0, 0.0, 1.0), stiffness, setup.env_damping_ratio, mass))
        return lambda: float(arm.last_force)
    from rt.environment import Wall

    wall = Wall.with_damping_ratio(point, [0.0, 0.0, 1.0], stiffness, setup.env_damping_ratio, mass)
    arm.environment = wall
    return lambda: wall.last_force


def _impedance() -> Any:
    from bench.paper import Experiment

    return Experiment().impedance(0.4)  # paper §3.2, ζ 0.4


def contact_configuration(setup: ContactSim = ContactSim()) -> FloatArray:
    """q where the plant's J M⁻¹ Jᵀ is diagonal in (x, z), z its light principal direction.

    Bisection on the shoulder angle at the given elbow angle (the off-diagonal term changes sign
    on the bracket [−1.5, −0.8] rad for artra2, elbow 1.2 rad).
    """
    from controller.robots import load_robot

    robot = load_robot(setup.robot)
    plant = robot.copy_model()
    plant.armature[:] = setup.armature

    def off(q1: float) -> float:
        q = np.array([q1, setup.elbow])
        return float(inverse_task_inertia(plant, plant.createData(), q, robot.frame_id, (0, 2))[0, 1])

    lo, hi = -1.5, -0.8
    if off(lo) * off(hi) > 0.0:
        raise ConfigError("contact configuration", f"no principal-axis pose on [{lo}, {hi}] rad")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if off(lo) * off(mid) <= 0.0:
            hi = mid
        else:
            lo = mid
    return np.array([0.5 * (lo + hi), setup.elbow])


def matched_axis(setup: ContactSim = ContactSim(), q: FloatArray | None = None) -> ContactAxis:
    """The linear model of the simulated contact axis (z at :func:`contact_configuration`)."""
    from controller.robots import load_robot

    robot = load_robot(setup.robot)
    q = contact_configuration(setup) if q is None else q
    plant = robot.copy_model()
    plant.armature[:] = setup.armature
    m = effective_mass(plant, plant.createData(), q, robot.frame_id, [0.0, 1.0], rows=(0, 2))
    m_hat = effective_mass(robot.model, robot.model.createData(), q, robot.frame_id, [0.0, 1.0],
                           rows=(0, 2))
    imp = _impedance()
    return ContactAxis.from_design(
        m, inertia=float(imp.inertia[1]), frequency_hz=1.0, damping_ratio=0.4, mode="pid",
        model_mass=m_hat, actuator_bandwidth_hz=setup.torque_lag_hz,
        sensor_bandwidth_hz=setup.sensor_hz, sample_period_s=setup.dt,
    )


def _scaled_gains(scale_z: float) -> Any:
    from bench.paper import Experiment
    from controller.gains import CompensatorGains

    base = Experiment().compensator(0.4)  # paper §3.2, ζ 0.4
    f = np.array([1.0, scale_z])
    assert base.kp_pid is not None and base.kv_pid is not None
    return CompensatorGains(kp=base.kp * f, kv=base.kv * f, ki=base.ki * f,
                            kp_pid=base.kp_pid * f, kv_pid=base.kv_pid * f)


def _peak_to_peak(x: FloatArray, win: int) -> FloatArray:
    """Peak-to-peak of ``x`` over consecutive whole windows of ``win`` samples (a last partial
    window is left out)."""
    return np.array([np.ptp(x[j:j + win]) for j in range(0, x.size - win + 1, win)])


def simulate_contact(stiffness: float, gain_scale: float, setup: ContactSim = ContactSim(),
                     q0: FloatArray | None = None, mass: float | None = None) -> dict[str, Any]:
    """Simulate the arm on a wall of stiffness k_e with the contact-axis gains scaled by s.

    The wall is placed so that the endpoint at q0 penetrates by F/k_e and X_d lies F/K_o beyond
    it: the conventional law is then at its contact equilibrium, where X_m = X, so switching the
    compensator on (0.2 s ramp) adds nothing; a 5 ms unsensed force pulse then perturbs it.
    The contact force after the pulse is a free response of the (now time-invariant) loop; its
    modes are identified (:func:`identify_modes`) and the growth rate σ is the largest real part
    among them [1/s] (σ > 0: a growing oscillation, unstable). The record is cut where the force
    first leaves ``(0, 2F)`` (contact about to be lost: the wall is no longer linear).

    Returns:
        ``{"stiffness", "gain_scale", "growth_rate", "frequency_hz" (of the mode with the largest
        real part), "modes" (the significant ones), "envelope" (N, peak-to-peak per 50 ms),
        "stable", "lost_contact"}``.
    """
    from controller.law import ImpedanceController
    from controller.robots import load_robot
    from controller.task import TaskSpace
    robot = load_robot(setup.robot)
    q0 = contact_configuration(setup) if q0 is None else q0
    if mass is None:
        mass = matched_axis(setup, q0).mass
    imp = _impedance()
    arm = _arm(robot, setup.plant(), setup)
    arm.reset(q0)
    p0 = arm.endpoint_position()
    F = setup.force
    wall_force = _put_wall(arm, p0 + [0.0, 0.0, F / stiffness], stiffness, setup, mass)
    ctrl = ImpedanceController(robot, TaskSpace.position("xz"), imp, _scaled_gains(gain_scale),
                               mode="conventional")
    r = arm.read()
    ctrl.reset(r.q, r.v)
    ctrl.set_target(np.array([p0[0], p0[2] - F / float(imp.stiffness[1])]))
    dt = setup.dt
    n_on = int(round(setup.settle_s / dt))
    n_kick = n_on + int(round(ctrl.switch_time / dt))
    n_end = n_kick + int(round(setup.observe_s / dt))
    fz = np.empty(n_end)
    for i in range(n_end):
        if i == n_on:
            ctrl.set_mode("pid")
        arm.disturbance_force[2] = -setup.kick if n_kick <= i < n_kick + 5 else 0.0
        r = arm.read()
        tau = ctrl.update(r.q, r.v, r.wrench, dt if i else 0.0)
        arm.step(tau, dt)
        fz[i] = wall_force()
    w = fz[n_kick + 5:]
    out_of_range = np.flatnonzero(np.abs(w - F) >= 0.5 * F)
    rec = w if out_of_range.size == 0 else w[: max(40, int(out_of_range[0]))]
    modes = significant_modes(rec, dt)
    lead = max(modes, key=lambda m: m["real"]) if modes else None
    sigma = lead["real"] if lead is not None else -math.inf
    env = _peak_to_peak(w, int(round(0.05 / dt)))  # per 50 ms
    return {
        "stiffness": float(stiffness), "gain_scale": float(gain_scale), "growth_rate": sigma,
        "frequency_hz": None if lead is None else lead["imag"] / (2.0 * math.pi),
        "modes": modes, "envelope": env.tolist(), "stable": bool(sigma < 0.0),
        "lost_contact": bool(np.any(w <= 0.0)),
    }


def simulated_boundary(stiffness: float, setup: ContactSim = ContactSim(), bracket: float = 0.2,
                       refinements: int = 1, q0: FloatArray | None = None,
                       axis: ContactAxis | None = None) -> dict[str, Any]:
    """Predicted s* against the simulation: runs at (1 ± bracket) s*, then the simulated boundary.

    The real part σ(s) of the branch that crosses is smooth in s, so the boundary σ = 0 is found
    by regula falsi on the bracket: the branch is the mode that is unstable in the run above
    (followed by frequency in the other runs), its σ interpolated linearly between the two
    runs, then ``refinements`` more runs at the interpolated scale, each replacing the bracket
    end of its stability. Each run
    is also compared with the linear model at the same scale: ``sigma_linear`` is the largest
    real part of the sampled model's poles, the figure the simulation's σ estimates.
    ``q0`` and ``axis``: :func:`contact_configuration` and its :func:`matched_axis`, when the
    caller already has them (default: worked out from ``setup``).

    Returns:
        ``{"stiffness", "predicted", "below": run at (1−bracket) s*, "above": run at
        (1+bracket) s*, "agrees": stable below and unstable above, "simulated": the boundary
        (None when the bracket does not hold), "ratio": simulated / predicted, "runs": every run
        as (s, σ_sim, σ_linear)}``.
    """
    q0 = contact_configuration(setup) if q0 is None else q0
    axis = matched_axis(setup, q0) if axis is None else axis
    env = Environment.with_damping_ratio(stiffness, setup.env_damping_ratio, axis.mass)
    s_pred = critical_gain_scale(stiffness, axis, damping_ratio=setup.env_damping_ratio)
    runs: list[dict[str, float]] = []

    def run(s: float) -> dict[str, Any]:
        res = simulate_contact(stiffness, s, setup, q0, axis.mass)
        res["sigma_linear"] = stability_margin(axis, env, s)
        runs.append({"gain_scale": s, "sigma_sim": res["growth_rate"],
                     "sigma_linear": res["sigma_linear"]})
        return res

    lo_run = run((1 - bracket) * s_pred)
    hi_run = run((1 + bracket) * s_pred)
    agrees = lo_run["stable"] and not hi_run["stable"]
    s_sim: float | None = None
    if agrees:
        # Follow the branch that is unstable in the run above: in every run, the mode nearest
        # in frequency to it (below s*, the largest real part may belong to another branch).
        f_u = hi_run["frequency_hz"]

        def branch_sigma(res: dict[str, Any]) -> float:
            near = min(res["modes"], key=lambda m: abs(m["imag"] / (2.0 * math.pi) - f_u))
            return float(near["real"])

        s_lo, g_lo = lo_run["gain_scale"], branch_sigma(lo_run)
        s_hi, g_hi = hi_run["gain_scale"], hi_run["growth_rate"]
        for i in range(refinements + 1):
            s_sim = s_lo - g_lo * (s_hi - s_lo) / (g_hi - g_lo)
            if i == refinements:
                break
            res = run(s_sim)
            if res["stable"]:
                s_lo, g_lo = s_sim, branch_sigma(res)
            else:
                s_hi, g_hi = s_sim, branch_sigma(res)
    return {
        "stiffness": float(stiffness), "predicted": s_pred, "below": lo_run, "above": hi_run,
        "agrees": bool(agrees), "simulated": s_sim,
        "ratio": None if s_sim is None else s_sim / s_pred, "runs": runs,
    }


def schedule_comparison(
    stiffness: float = 1e5,
    high_scale: float = 30.0,
    contact_scale: float | None = None,
    setup: ContactSim = ContactSim(),
    duration_s: float = 4.0,
    force_noise: float = 0.05,
    q0: FloatArray | None = None,
    axis: ContactAxis | None = None,
) -> dict[str, Any]:
    """Approach a wall and press with the commanded force: fixed high gains vs the schedule.

    The endpoint starts 5 mm above the wall; X_d moves down over 1 s (smooth step) to
    ``X_wall − F/k_e − F/K_o``, where the target impedance presses with F (``setup.force``).
    "fixed": the compensator gains scaled by ``high_scale`` all the time; "scheduled": a
    :class:`~controller.schedule.GainSchedule` with ``free_scale = high_scale``,
    ``transient_scale = 1`` and ``contact_scale`` (default: half the predicted s*(k_e)).
    The plant is the matched one plus a noisy (σ = ``force_noise``), quantised force sensor.
    ``q0`` and ``axis``: :func:`contact_configuration` and its :func:`matched_axis`, when the
    caller already has them (default: worked out from ``setup``).

    Returns:
        Per case: mean and peak-to-peak force over the last second, its error against F, the
        largest per-cycle torque change |Δτ| [N·m] (whole run and after contact), stability
        (growth rate of the force oscillation), the traces t, f, s.
    """
    import dataclasses

    from controller.law import ImpedanceController
    from controller.robots import load_robot
    from controller.schedule import GainSchedule
    from controller.task import TaskSpace
    robot = load_robot(setup.robot)
    q0 = contact_configuration(setup) if q0 is None else q0
    axis = matched_axis(setup, q0) if axis is None else axis
    s_star = critical_gain_scale(stiffness, axis, damping_ratio=setup.env_damping_ratio)
    c_scale = 0.5 * s_star if contact_scale is None else contact_scale
    imp = _impedance()
    k_o = float(imp.stiffness[1])
    F = setup.force
    plant = dataclasses.replace(setup.plant(), force_noise=force_noise, force_resolution=0.02)
    schedules = {
        "fixed": GainSchedule(high_scale, high_scale, high_scale),
        "scheduled": GainSchedule(high_scale, 1.0, c_scale),
    }
    dt = setup.dt
    n = int(round(duration_s / dt))
    out: dict[str, Any] = {"stiffness": stiffness, "commanded_force": F, "predicted_s_star": s_star,
                           "high_scale": high_scale, "contact_scale": c_scale}
    for name, sched in schedules.items():
        arm = _arm(robot, plant, setup, seed=3)
        arm.reset(q0)
        p0 = arm.endpoint_position()
        wall_z = p0[2] - 0.005
        wall_force = _put_wall(arm, [p0[0], p0[1], wall_z], stiffness, setup, axis.mass)
        ctrl = ImpedanceController(robot, TaskSpace.position("xz"), imp, _scaled_gains(1.0),
                                   mode="pid", schedule=sched)
        r = arm.read()
        ctrl.reset(r.q, r.v)
        z_end = wall_z - F / stiffness - F / k_o
        f = np.empty(n)
        s = np.empty(n)
        taus = np.empty((n, robot.model.nv))
        xd = np.array([p0[0], p0[2]])
        vd = np.zeros(2)
        for i in range(n):
            t = i * dt
            u = min(1.0, t / 1.0)
            xd[1] = p0[2] + (z_end - p0[2]) * (3 * u * u - 2 * u**3)
            vd[1] = (z_end - p0[2]) * (6 * u - 6 * u * u) / 1.0 if u < 1.0 else 0.0
            ctrl.set_target(xd, vd)
            r = arm.read()
            tau = ctrl.update(r.q, r.v, r.wrench, dt if i else 0.0)
            taus[i] = tau
            s[i] = ctrl.gain_scale
            arm.step(tau, dt)
            f[i] = wall_force()
        last = f[-int(round(1.0 / dt)):]
        win = int(round(0.05 / dt))
        tail = f[int(round(2.0 / dt)):]
        env = _peak_to_peak(tail, win)
        growth = float(np.polyfit(np.arange(env.size) * win * dt, np.log(env + 1e-9), 1)[0])
        dtau = np.abs(np.diff(taus, axis=0)).max(axis=1)
        rising = np.flatnonzero(np.diff(s) > 0.0)
        touch = int(np.argmax(f > 0.0)) if np.any(f > 0.0) else n - 1
        mean = float(last.mean())
        steady = bool(np.ptp(last) < 0.2 * F and abs(mean - F) < 0.05 * F)
        out[name] = {
            "mean_force": mean, "ptp_force": float(np.ptp(last)),
            "force_error": abs(mean - F) / F, "growth_rate": growth, "steady_contact": steady,
            "lost_contact_last_s": bool(np.any(last <= 0.0)),
            "max_dtau": float(dtau.max()), "max_dtau_after_contact": float(dtau[touch:].max()),
            "max_dtau_while_scale_rises": float(dtau[rising].max()) if rising.size else 0.0,
            "final_scale": float(s[-1]), "transients": sched.transients,
            "trace": {"t": (np.arange(n) * dt).tolist(), "f": f.tolist(), "s": s.tolist()},
        }
    return out


def allocation_comparison(duration_s: float = 0.4, step_m: float = 0.2,
                          frequency_hz: float = 5.0) -> dict[str, Any]:
    """A target beyond the actuators: clipping vs the QP, angle of the endpoint acceleration.

    artra2 (rated 120 N·m), a stiff target impedance (2 kg, ``frequency_hz``, ζ 0.7) and a
    diagonal step of X_d by ``step_m`` in x and z: the law commands several hundred N·m. Each
    saturated cycle, the angle between the commanded endpoint acceleration Ẍ_cmd (what τ_cmd
    would give, ``ImpedanceController.commanded_task_acceleration``) and the one the allocated
    torque gives, Ẍ_cmd + J M̂⁻¹ (τ − τ_cmd), is recorded (model-based: the allocator's own criterion).

    Returns:
        Per policy: median / p90 angle [deg] over saturated cycles, their count, the final
        position error [m].
    """
    from controller.allocation import AllocationConfig
    from controller.gains import CompensatorGains, TargetImpedance
    from controller.law import ImpedanceController
    from controller.robots import load_robot
    from controller.task import TaskSpace
    from rt.sim import PlantConfig, SimulatedArm

    robot = load_robot("artra2")
    imp = TargetImpedance.from_frequency(2.0, frequency_hz, 0.7)
    comp = CompensatorGains.design(imp, frequency_hz=2.0 * frequency_hz, damping_ratio=0.7)
    out: dict[str, Any] = {"step_m": step_m, "frequency_hz": frequency_hz}
    for policy in ("clip", "qp"):
        ctrl = ImpedanceController(
            robot, TaskSpace.position("xz"), imp, comp, mode="pid",
            allocation=AllocationConfig(torque_limit=robot.torque_limit, policy=policy),
        )
        arm = SimulatedArm(robot, PlantConfig(friction_scale=0.25), seed=2)
        arm.reset()
        r = arm.read()
        ctrl.reset(r.q, r.v)
        ctrl.set_target(ctrl.x_d + step_m)
        angles = []
        dt = SAMPLE_PERIOD_S
        for i in range(int(round(duration_s / dt))):
            r = arm.read()
            tau = ctrl.update(r.q, r.v, r.wrench, dt if i else 0.0)
            if ctrl.saturated:
                cmd, minv, tau_cmd = (ctrl.commanded_task_acceleration, ctrl.inverse_inertia,
                                      ctrl.commanded_torque)
                assert cmd is not None and minv is not None and tau_cmd is not None
                ach = cmd + ctrl.task_jacobian @ minv @ (tau - tau_cmd)
                c = float(cmd @ ach / (np.linalg.norm(cmd) * np.linalg.norm(ach) + 1e-300))
                angles.append(math.degrees(math.acos(max(-1.0, min(1.0, c)))))
            arm.step(tau, dt)
        a = np.asarray(angles)
        out[policy] = {
            "saturated_cycles": int(a.size),
            "median_angle_deg": float(np.median(a)) if a.size else 0.0,
            "p90_angle_deg": float(np.percentile(a, 90)) if a.size else 0.0,
            "final_error_m": float(np.linalg.norm(ctrl.x - ctrl.x_d)),
        }
    return out


def run_sim(args: argparse.Namespace, result: dict[str, Any]) -> None:
    """The nonlinear check, the scheduling and the allocation comparisons into ``result``."""
    setup = ContactSim(plant_engine=getattr(args, "plant", "pinocchio"))
    q0 = contact_configuration(setup)
    axis = matched_axis(setup, q0)
    print(f"\nsimulated contact on {setup.plant_engine} (matched plant, q = {np.round(q0, 4).tolist()} rad): {axis!r}")
    print(f"{'k_e [N/m]':>12}  {'s* linear':>10}  {'s* sim':>8}  {'sim/lin':>7}  "
          f"{'σ sim|lin at 0.8 s*':>19}  {'σ sim|lin at 1.2 s*':>19}  {'f [Hz]':>6}")
    rows = []
    for k in args.sim_stiffness:
        b = simulated_boundary(k, setup, refinements=args.sim_refinements, q0=q0, axis=axis)
        rows.append(b)
        sim = "—" if b["simulated"] is None else f"{b['simulated']:.3g}"
        ratio = "—" if b["ratio"] is None else f"{b['ratio']:.3f}"
        lo, hi = b["below"], b["above"]
        f_hz = "—" if hi["frequency_hz"] is None else f"{hi['frequency_hz']:.3g}"
        print(f"{k:12.4g}  {b['predicted']:10.4g}  {sim:>8}  {ratio:>7}  "
              f"{lo['growth_rate']:9.3g}|{lo['sigma_linear']:<9.3g}  "
              f"{hi['growth_rate']:9.3g}|{hi['sigma_linear']:<9.3g}  {f_hz:>6}")
    result["simulation"] = {"setup": asdict(setup), "q": q0.tolist(), "boundary": rows}
    sc = schedule_comparison(args.sim_stiffness[-1], high_scale=args.high_scale, setup=setup,
                             q0=q0, axis=axis)
    result["scheduling"] = sc
    print(f"\nrigid wall k_e = {sc['stiffness']:.3g} N/m, commanded force {sc['commanded_force']} N, "
          f"fixed s = {sc['high_scale']:g} vs scheduled (free {sc['high_scale']:g}, transient 1, "
          f"contact {sc['contact_scale']:.3g} = s*/2)")
    for name in ("fixed", "scheduled"):
        c = sc[name]
        print(f"  {name:<10} mean force {c['mean_force']:7.3f} N, p-p {c['ptp_force']:7.3f} N, "
              f"steady {c['steady_contact']}, max |Δτ|/cycle {c['max_dtau']:.3g} N·m "
              f"(while the scale rises {c['max_dtau_while_scale_rises']:.3g} N·m)")
    al = allocation_comparison()
    result["allocation"] = al
    print(f"\ntarget beyond the actuators ({al['step_m']} m step, {al['frequency_hz']} Hz impedance): "
          "angle between commanded and allocated endpoint acceleration, saturated cycles")
    for policy in ("clip", "qp"):
        a = al[policy]
        print(f"  {policy:<5} median {a['median_angle_deg']:.3g}°, p90 {a['p90_angle_deg']:.3g}° "
              f"({a['saturated_cycles']} cycles)")


def plot_sim(result: dict[str, Any], out_dir: Path) -> Path:
    """Write ``contact_simulation.png``: boundary per stiffness and the scheduling comparison."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16.0, 4.5))
    rows = result["simulation"]["boundary"]
    k = [r["stiffness"] for r in rows]
    ax = axes[0]
    ax.loglog(k, [r["predicted"] for r in rows], "o-", label="linear s*")
    ax.loglog(k, [np.nan if r["simulated"] is None else r["simulated"] for r in rows], "s",
              label="simulated boundary")
    ax.fill_between(k, [0.8 * r["predicted"] for r in rows], [1.2 * r["predicted"] for r in rows],
                    alpha=0.2, label="±20 %")
    ax.set_xlabel("k_e [N/m]")
    ax.set_ylabel("critical gain scale")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    sc = result["scheduling"]
    for name, style in (("fixed", "C3"), ("scheduled", "C0")):
        tr = sc[name]["trace"]
        axes[1].plot(tr["t"], tr["f"], style, lw=0.8, label=name)
        axes[2].plot(tr["t"], tr["s"], style, label=name)
    axes[1].axhline(sc["commanded_force"], color="k", ls="--", lw=0.8, label="commanded")
    axes[1].set_xlabel("t [s]")
    axes[1].set_ylabel("contact force [N]")
    axes[1].set_title(f"rigid wall, k_e = {sc['stiffness']:.3g} N/m")
    axes[1].legend()
    axes[2].set_xlabel("t [s]")
    axes[2].set_ylabel("gain scale s")
    axes[2].set_yscale("log")
    axes[2].legend()
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    p = out_dir / "contact_simulation.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p

