"""The control law (SPEC §2–§3) against independent computations and the analytic behaviour."""

import math
import tracemalloc

import numpy as np
import pinocchio as pin
import pytest

from controller import (
    CompensatorGains,
    ImpedanceController,
    InvalidStateError,
    TargetImpedance,
    TaskSpace,
    load_robot,
)
from rt.sim import PlantConfig, SimulatedArm

DT = 1e-3


def make(robot, imp, mode="pid", task="xz", **kw):
    ctrl = ImpedanceController(robot, TaskSpace.parse(task), imp, mode=mode, **kw)
    return ctrl


def closed_loop(ctrl, arm, seconds, before_step=None):
    """Run the controller against the simulated arm at 1 kHz; returns endpoint positions."""
    s = arm.read()
    ctrl.reset(s.q, s.v)
    n = int(round(seconds / DT))
    out = np.empty((n, 3))
    taus = np.empty((n, arm.model.nv))
    for k in range(n):
        if before_step is not None:
            before_step(k, ctrl, arm)
        s = arm.read()
        taus[k] = ctrl.update(s.q, s.v, s.wrench, DT if k else 0.0)
        arm.step(taus[k], DT)
        out[k] = arm.endpoint_position()
    return out, taus


# --- derived quantities against independent computations ---------------------------------------

@pytest.mark.parametrize("name", ["artra3", "ur5", "panda"])
def test_task_jacobian_matches_finite_differences(name, rng):
    robot = load_robot(name)
    m = robot.model
    imp = TargetImpedance.from_frequency(2.0, 1.0, 0.7)
    ctrl = make(robot, imp, task="xyz")
    d = m.createData()
    for _ in range(5):
        q = pin.randomConfiguration(m, -np.ones(m.nq) * 2, np.ones(m.nq) * 2) if m.nq == m.nv else pin.randomConfiguration(m)
        ctrl.reset(q)
        ctrl.update(q, np.zeros(m.nv), np.zeros(6), 0.0)
        J_fd = np.zeros((3, m.nv))
        eps = 1e-7
        for i in range(m.nv):
            dq = np.zeros(m.nv)
            dq[i] = eps
            p_plus = _pos(m, d, pin.integrate(m, q, dq), robot.frame_id)
            p_minus = _pos(m, d, pin.integrate(m, q, -dq), robot.frame_id)
            J_fd[:, i] = (p_plus - p_minus) / (2 * eps)
        np.testing.assert_allclose(ctrl._J, J_fd, atol=1e-6)


def _pos(m, d, q, fid):
    pin.framesForwardKinematics(m, d, q)
    return d.oMf[fid].translation.copy()


def test_feedforward_is_mass_matrix_times_estimate_plus_bias(artra3, rng):
    """τ − JᵀF = M(q) â + h(q, v), with M from CRBA and h from the RNEA identity h = rnea(q, v, 0)."""
    m = artra3.model
    imp = TargetImpedance.from_frequency(2.0, 1.0, 0.7)
    ctrl = make(artra3, imp, mode="conventional", task="xyz", torque_limit=1e6)
    d = m.createData()
    q = artra3.q_home.copy()
    ctrl.reset(q)
    v0 = np.zeros(3)
    ctrl.update(q, v0, np.zeros(6), 0.0)
    for _ in range(3):
        v = rng.normal(size=3)
        ctrl.update(q, v, np.zeros(6), DT)
        a_hat = ctrl.acceleration_estimate
        M = pin.crba(m, d, q)
        M = np.triu(M) + np.triu(M, 1).T
        h = pin.rnea(m, d, q, v, np.zeros(3))
        # M symmetric positive definite, and its columns are RNEA differences (gravity off)
        m0 = pin.Model(m)
        m0.gravity.linear[:] = 0.0
        d0 = m0.createData()
        cols = np.column_stack([pin.rnea(m0, d0, q, np.zeros(3), e) for e in np.eye(3)])
        np.testing.assert_allclose(M, cols, atol=1e-10)
        tau = ctrl.update(q, v, np.zeros(6), 0.0)  # dt = 0: same â, no integration
        JtF = ctrl._J.T @ ctrl.task_force
        np.testing.assert_allclose(tau - JtF, M @ a_hat + h, atol=1e-9)


def test_classical_acceleration_matches_differentiated_velocity(artra3):
    """Ẍ = J â + J̇ v (Pinocchio's classical acceleration) against finite differences of J v."""
    m = artra3.model
    d = m.createData()
    q = artra3.q_home.copy()
    v = np.array([0.3, -0.5, 0.8])
    a = np.array([1.0, 0.5, -2.0])
    pin.forwardKinematics(m, d, q, v, a)
    acc = pin.getFrameClassicalAcceleration(m, d, artra3.frame_id, pin.LOCAL_WORLD_ALIGNED).linear

    def xdot(t):
        qt = pin.integrate(m, q, v * t + 0.5 * a * t * t)
        vt = v + a * t
        J = pin.computeFrameJacobian(m, d, qt, artra3.frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
        return J @ vt

    eps = 1e-6
    np.testing.assert_allclose(acc, (xdot(eps) - xdot(-eps)) / (2 * eps), atol=1e-6)


# --- closed-loop behaviour ---------------------------------------------------------------------

def test_conventional_law_with_exact_model_reproduces_target_impedance(artra2, paper_impedance):
    """Eq. 7: with an exact model (no friction, lag or noise) the endpoint follows the ideal
    response of the target impedance carrying the 0.5 kg load, within 1.5 mm (2.4 % of the step)."""
    from bench.paper import Experiment, ideal_response

    exp = Experiment()
    ctrl = make(artra2, paper_impedance, mode="conventional")
    arm = SimulatedArm(artra2, PlantConfig.ideal())
    arm.reset()

    def load(k, c, a):
        if k == 1000:
            a.attach_payload(0.5)

    pos, _ = closed_loop(ctrl, arm, 5.0, load)
    t = np.arange(len(pos)) * DT
    ideal = ideal_response(exp, 0.4, t)
    err = (pos[:, 2] - pos[0, 2]) - ideal
    assert np.max(np.abs(err)) < 1.5e-3
    assert abs(ideal[-1]) > 0.06  # the step itself is 62 mm


@pytest.mark.parametrize("mode, ratio", [("conventional", 1.0), ("pd", 0.25), ("pid", 0.0)])
def test_steady_state_error_under_constant_disturbance_matches_analysis(
    artra2, paper_impedance, mode, ratio
):
    """e_ss = d/K_o (conventional), d/(K_o+K_p) (PD: 25 %), 0 (PID) for an unsensed force d."""
    d = -3.0  # [N], vertical, not seen by the force sensor
    ctrl = make(artra2, paper_impedance, mode=mode)
    arm = SimulatedArm(artra2, PlantConfig.ideal())
    arm.reset()
    arm.disturbance_force[:] = (0.0, 0.0, d)
    pos, _ = closed_loop(ctrl, arm, 8.0)
    e_ss = pos[-1, 2] - pos[0, 2]
    expected = ratio * d / paper_impedance.stiffness[1]
    assert e_ss == pytest.approx(expected, abs=0.03 * abs(d / paper_impedance.stiffness[1]))


def test_pd_error_dynamics_have_the_designed_frequency_and_damping(artra2, paper_impedance):
    """Fit a second-order model to the PD error response: 2.0 Hz, ζ 0.7 within 10 %."""
    ctrl = make(artra2, paper_impedance, mode="pd")
    arm = SimulatedArm(artra2, PlantConfig.ideal())
    arm.reset()
    errors = []

    def record(k, c, a):
        if k == 200:
            a.disturbance_force[:] = (0.0, 0.0, -5.0)
        if k > 0:
            errors.append(c.error[1])

    closed_loop(ctrl, arm, 2.5, record)
    e = np.array(errors[200:])
    # ARX(2) with a constant input: e[k] = a1 e[k-1] + a2 e[k-2] + c
    A = np.column_stack([e[1:-1], e[:-2], np.ones(len(e) - 2)])
    a1, a2, _ = np.linalg.lstsq(A, e[2:], rcond=None)[0]
    z = np.roots([1.0, -a1, -a2])
    s = np.log(z.astype(complex)) / DT
    wn = np.abs(s[0])
    zeta = -s[0].real / wn
    assert wn / (2 * math.pi) == pytest.approx(2.0, rel=0.10)
    assert zeta == pytest.approx(0.7, rel=0.10)


def test_switching_modes_mid_run_has_no_torque_jump(artra2, paper_impedance):
    ctrl = make(artra2, paper_impedance, mode="conventional")
    arm = SimulatedArm(artra2, PlantConfig())
    arm.reset()
    switches = {1500: "pid", 3000: "pd", 4000: "conventional", 5000: "pid"}

    def events(k, c, a):
        if k == 500:
            a.attach_payload(0.5)
        if k in switches:
            c.set_mode(switches[k])

    _, taus = closed_loop(ctrl, arm, 6.0, events)
    jumps = np.max(np.abs(np.diff(taus, axis=0)), axis=1)
    typical = np.percentile(jumps[600:], 99)
    for k in switches:
        assert np.max(jumps[k - 1 : k + 5]) < max(3 * typical, 0.2)


def test_integral_is_bounded_and_frozen_while_saturated(artra2, paper_impedance):
    comp = CompensatorGains.design(paper_impedance, integral_limit=5.0)
    ctrl = ImpedanceController(artra2, TaskSpace.position("xz"), paper_impedance, comp, "pid",
                               torque_limit=[40.0, 40.0])
    arm = SimulatedArm(artra2, PlantConfig.ideal())
    arm.reset()
    arm.disturbance_force[:] = (0.0, 0.0, -200.0)  # far beyond what 40 N·m can hold
    integral, saturated = [], []  # after each cycle

    def record(k, c, a):
        if k > 0:
            integral.append(c.integral)
            saturated.append(c.saturated)

    pos, taus = closed_loop(ctrl, arm, 1.0, record)
    assert np.all(np.abs(taus) <= 40.0 + 1e-9)
    kp, kv, ki = ctrl.compensator.for_mode("pid")
    assert np.all(np.abs(ki * np.array(integral)) <= 5.0 + 1e-9)
    # Frozen: a cycle that follows a saturated one leaves ∫e exactly as it was (anti-windup),
    # and the run is mostly saturated, so the freeze is what holds it.
    integral, saturated = np.array(integral), np.array(saturated)
    held = saturated[:-1]
    assert held.sum() > 500
    np.testing.assert_array_equal(integral[1:][held], integral[:-1][held])
    # ... while a free cycle does integrate (the frozen values are not just zeros).
    free = ~held
    assert np.any(integral[1:][free] != integral[:-1][free])
    assert np.any(integral != 0.0)


def test_update_allocates_nothing_across_many_cycles(artra2, paper_impedance):
    ctrl = make(artra2, paper_impedance)
    q = artra2.q_home.copy()
    v = np.zeros(2)
    w = np.array([0.0, 0.0, -4.9, 0.0, 0.0, 0.0])
    ctrl.reset(q, v)
    for _ in range(200):
        ctrl.update(q, v, w, DT)
    tracemalloc.start()
    try:
        for _ in range(1000):
            ctrl.update(q, v, w, DT)
        base, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        for _ in range(20000):
            ctrl.update(q, v, w, DT)
        now, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert now - base <= 0  # nothing retained by 20 000 cycles
    assert peak - base < 4096  # transient binding wrappers only, not growing with the cycles


def test_update_returns_a_read_only_view_of_one_buffer(artra2, paper_impedance):
    ctrl = make(artra2, paper_impedance)
    ctrl.reset(artra2.q_home)
    t1 = ctrl.update(artra2.q_home, np.zeros(2), np.zeros(6), 0.0)
    t2 = ctrl.update(artra2.q_home, np.zeros(2), np.zeros(6), DT)
    assert np.shares_memory(t1, t2)
    with pytest.raises(ValueError):
        t1[0] = 1.0


@pytest.mark.parametrize(
    "field, bad, match",
    [
        ("q", np.array([np.nan, 0.0]), "q: non-finite value nan at index 0"),
        ("v", np.array([0.0, np.inf]), "v: non-finite value inf at index 1"),
        ("wrench", np.zeros(5), r"wrench: expected shape \(6,\)"),
        ("q", [0.0, 0.0], "q: expected a numpy float64 array"),
        ("v", np.zeros(2, dtype=np.float32), "v: expected dtype float64"),
    ],
)
def test_bad_state_in_update_is_refused_clearly(artra2, paper_impedance, field, bad, match):
    ctrl = make(artra2, paper_impedance)
    ctrl.reset(artra2.q_home)
    args = {"q": artra2.q_home.copy(), "v": np.zeros(2), "wrench": np.zeros(6)}
    args[field] = bad
    with pytest.raises(InvalidStateError, match=match):
        ctrl.update(args["q"], args["v"], args["wrench"], DT)
    # the controller is untouched and keeps working
    tau = ctrl.update(artra2.q_home, np.zeros(2), np.zeros(6), DT)
    assert np.all(np.isfinite(tau))


def test_negative_or_nan_period_is_refused(artra2, paper_impedance):
    ctrl = make(artra2, paper_impedance)
    ctrl.reset(artra2.q_home)
    for dt in (-1e-3, float("nan")):
        with pytest.raises(InvalidStateError, match="dt"):
            ctrl.update(artra2.q_home, np.zeros(2), np.zeros(6), dt)


def test_update_before_reset_is_refused(artra2, paper_impedance):
    with pytest.raises(InvalidStateError, match="reset"):
        make(artra2, paper_impedance).update(artra2.q_home, np.zeros(2), np.zeros(6), 0.0)


def test_pose_task_holds_a_ur5_pose_under_a_wrist_force():
    robot = load_robot("ur5")
    imp = TargetImpedance.from_frequency([2.0] * 3 + [0.05] * 3, 1.0, 0.7)
    ctrl = ImpedanceController(robot, TaskSpace.pose(), imp, mode="pid")
    arm = SimulatedArm(robot, PlantConfig.ideal())
    arm.reset()
    arm.disturbance_force[:] = (0.0, 5.0, 0.0)
    pos, taus = closed_loop(ctrl, arm, 3.0)
    assert np.all(np.isfinite(taus))
    assert np.linalg.norm(pos[-1] - pos[0]) < 2e-3  # PID removes the unsensed disturbance


# --- the virtual reference X_m under a sensed force (eq. 6) ------------------------------------

def _step_response(m, b, k, f, t):
    """Closed form of m x'' + b x' + k x = f (constant), x(0) = x'(0) = 0, per axis
    (underdamped: ζ < 1). Returns x(t) and x'(t), shape (len(t), n)."""
    t = np.asarray(t, dtype=float)[:, None]
    wn = np.sqrt(k / m)
    zeta = b / (2.0 * np.sqrt(k * m))
    assert np.all(zeta < 1.0)
    wd = wn * np.sqrt(1.0 - zeta**2)
    decay = np.exp(-zeta * wn * t)
    x = f / k * (1.0 - decay * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t)))
    xdot = f / k * decay * (wn**2 / wd) * np.sin(wd * t)
    return x, xdot


def _semi_implicit_euler(m, b, k, f, h, n_steps):
    """The project's integrator of eq. 6 (controller/law.py): δ̇ += h δ̈, then δ += h δ̇."""
    x, v = np.zeros_like(f), np.zeros_like(f)
    out = np.empty((n_steps, len(f)))
    for i in range(n_steps):
        v = v + h * (f - b * v - k * x) / m
        x = x + h * v
        out[i] = x
    return out


def _sensor_world_wrench(robot, q, wrench):
    """The sensed wrench (sensor frame, acting on the arm) in world axes about the control
    point, by Pinocchio's SE3 action on a Force: oMs.act gives it about the world origin,
    then it is moved to the control point (world-aligned axes)."""
    d = robot.model.createData()
    pin.framesForwardKinematics(robot.model, d, q)
    oMs = d.oMf[robot.sensor_frame_id]
    at_endpoint = pin.SE3(np.eye(3), d.oMf[robot.frame_id].translation.copy())
    f_world = at_endpoint.actInv(oMs.act(pin.Force(wrench[:3], wrench[3:])))
    return f_world.vector.copy(), oMs.rotation.copy()


# (arm, task, offset from q_home [rad]) chosen so that the sensor frame is rotated relative to
# world about more than one axis (R_s ≠ R_sᵀ on the task axes); the three wrench branches of
# update: 2-D position, 3-D position, 6-D pose.
SENSED = [
    ("artra2", "xz", (0.3, -0.4)),
    ("artra3", "xyz", (0.5, 0.2, -0.3)),
    ("ur5", "pose", (0.0, 0.3, -0.5, 0.8, 1.0, -0.7)),
]


@pytest.mark.parametrize("mode", ["pd", "pid"])
@pytest.mark.parametrize("name, task, dq", SENSED)
def test_virtual_reference_is_the_step_response_of_eq6_to_the_sensed_force(name, task, dq, mode):
    """Eq. 6 driven by a constant wrench the sensor measures in its own (rotated) frame: per task
    axis δ = X_m − X_d is the step response of M_o δ̈ + B_o δ̇ + K_o δ = F_e with F_e = R_s f
    (and R_s m for a pose), against the closed form within the integrator's O(h) error, and
    against semi-implicit Euler (the law's integrator) to round-off — explicit Euler differs
    from it by about h·|δ̇| (1e-3 of the step here), far outside that tolerance."""
    robot = load_robot(name)
    tspace = TaskSpace.parse(task)
    n = tspace.dim
    q = robot.q_home + np.array(dq)
    inertia = np.linspace(1.0, 3.0, n)  # [kg], one per axis
    if tspace.orientation:
        inertia[3:] = np.linspace(0.05, 0.1, 3)  # [kg·m²]
    imp = TargetImpedance.from_frequency(inertia, np.linspace(0.8, 1.6, n), np.linspace(0.2, 0.6, n))
    ctrl = ImpedanceController(robot, tspace, imp, mode=mode, torque_limit=1e6)
    wrench = np.array([4.0, -3.0, 6.0, 0.3, -0.5, 0.2])  # sensor frame [N, N·m]
    f_world, R_s = _sensor_world_wrench(robot, q, wrench)
    F = f_world[tspace.rows]  # F_e on the task axes
    # The test has power against R_sᵀ for R_s: the two differ a lot on the task axes (forces
    # and, for the pose, moments).
    wrong = np.concatenate([R_s.T @ wrench[:3], R_s.T @ wrench[3:]])[tspace.rows]
    n_p = tspace.n_position
    assert np.linalg.norm(wrong[:n_p] - F[:n_p]) > 0.3 * np.linalg.norm(F[:n_p])
    assert np.linalg.norm(wrong[n_p:] - F[n_p:]) >= 0.3 * np.linalg.norm(F[n_p:])

    m, b, k = ctrl.impedance.inertia, ctrl.impedance.damping, ctrl.impedance.stiffness
    n_steps = 2000  # 2 s at 1 kHz: the transient and most of the settling
    v0 = np.zeros(robot.nv)
    ctrl.reset(q, v0)
    ctrl.update(q, v0, wrench, 0.0)  # first cycle: dt = 0, nothing integrated
    np.testing.assert_allclose(ctrl.error, 0.0, rtol=0, atol=1e-15)  # log3(R Rᵀ) round-off
    delta = np.empty((n_steps, n))
    for i in range(n_steps):
        ctrl.update(q, v0, wrench, DT)
        # q is held at the reset configuration, so X = X_d and e = X_m − X is δ itself (on
        # rotational axes log(exp(δ) R_d R_dᵀ) = δ).
        delta[i] = ctrl.error
    np.testing.assert_allclose(ctrl.x_m - ctrl.x_d, delta[-1, : tspace.n_position], rtol=0, atol=1e-15)

    t = DT * np.arange(1, n_steps + 1)
    exact, exact_rate = _step_response(m, b, k, F, t)
    scale = np.abs(F / k)  # static deflection per axis
    assert np.all(np.max(np.abs(exact), axis=0) > 0.5 * scale)  # a real response on every axis
    # The closed form, within the first-order integrator's error (here up to 0.77 h max|δ̇|;
    # explicit Euler reaches 1.2 h max|δ̇| on the least damped axis).
    tol = DT * np.max(np.abs(exact_rate), axis=0)
    assert np.all(np.max(np.abs(delta - exact), axis=0) <= tol), (np.max(np.abs(delta - exact), axis=0), tol)
    # The discrete solution of the law's integrator, to round-off.
    np.testing.assert_allclose(delta, _semi_implicit_euler(m, b, k, F, DT, n_steps),
                               rtol=0, atol=1e-9 * float(np.max(scale)))


def test_first_step_under_a_sensed_force_is_h_squared_force_over_inertia(artra2, paper_impedance):
    """One semi-implicit Euler step from rest: δ̇ = h F/M_o, δ = h² F/M_o (explicit Euler:
    δ = 0), F = R_s f on the x-z axes."""
    ctrl = make(artra2, paper_impedance, mode="pd")
    q = artra2.q_home.copy()
    wrench = np.array([5.0, 1.0, -8.0, 0.0, 0.0, 0.0])
    F = _sensor_world_wrench(artra2, q, wrench)[0][[0, 2]]
    ctrl.reset(q)
    ctrl.update(q, np.zeros(2), wrench, 0.0)
    ctrl.update(q, np.zeros(2), wrench, DT)
    np.testing.assert_allclose(ctrl.error, DT**2 * F / paper_impedance.inertia, rtol=1e-9)


def test_a_stalled_cycle_integrates_no_more_than_max_dt():
    """A measured period of 5 s (a stall) advances X_m and ∫e by exactly max_dt's worth; a
    period under max_dt by itself."""
    robot = load_robot("artra2")
    imp = TargetImpedance.from_frequency([1.2, 2.0], [1.2, 1.0], [0.2, 0.4])
    max_dt = 0.02  # [s]
    ctrl = make(robot, imp, mode="pid", max_dt=max_dt)
    q, v = robot.q_home.copy(), np.zeros(2)
    wrench = np.array([3.0, 0.0, -5.0, 0.0, 0.0, 0.0])
    F = _sensor_world_wrench(robot, q, wrench)[0][[0, 2]]
    ctrl.reset(q, v)
    offset = np.array([1e-3, -2e-3])  # [m] X_d − X
    ctrl.set_target(ctrl.x_d + offset)
    ctrl.update(q, v, wrench, 0.0)
    assert not ctrl.saturated and np.all(ctrl.integral == 0.0)
    ctrl.update(q, v, wrench, 5.0)  # the stall
    delta = max_dt**2 * F / imp.inertia  # one semi-implicit Euler step of h = max_dt
    np.testing.assert_allclose(ctrl.x_m - ctrl.x_d, delta, rtol=1e-12)
    # ∫e += h e with e = X_d + δ − X = offset + δ, computed after δ's step
    np.testing.assert_allclose(ctrl.integral, max_dt * (offset + delta), rtol=1e-12)
    before = ctrl.integral
    assert not ctrl.saturated
    ctrl.update(q, v, wrench, 0.005)  # an ordinary long period: integrated as measured
    e = ctrl.error
    np.testing.assert_allclose(ctrl.integral - before, 0.005 * e, rtol=1e-12)


def test_pose_task_moves_the_sensed_moment_to_the_control_point_by_the_lever_arm(rng):
    """UR5 with the force sensor on wrist_2_link, the control point at tool0 (another link, a
    lever of about 0.18 m): the wrench eq. 6 is driven by is m_e = R_s m + (p_s − p_e) × R_s f
    about the control point — Pinocchio's SE3 action on the Force, moved to the endpoint. After
    one step from rest δ = h² M_o⁻¹ F_e on every axis, which gives F_e back exactly."""
    from controller import load_urdf

    ur5 = load_robot("ur5")
    robot = load_urdf(ur5.urdf_path, "tool0", sensor_frame="wrist_2_link", q_home=ur5.q_home,
                      name="ur5_sensor_at_wrist_2")
    assert robot.sensor_frame_id != robot.frame_id
    assert robot.model.frames[robot.sensor_frame_id].parentJoint != robot.model.frames[robot.frame_id].parentJoint
    imp = TargetImpedance.from_frequency([2.0, 2.5, 3.0, 0.05, 0.07, 0.09], 1.0, 0.7)
    ctrl = ImpedanceController(robot, TaskSpace.pose(), imp, mode="pid", torque_limit=1e6)
    d = robot.model.createData()
    v0 = np.zeros(robot.nv)
    for _ in range(5):
        q = robot.q_home + rng.uniform(-0.8, 0.8, robot.nv)
        wrench = np.concatenate([rng.uniform(-20.0, 20.0, 3), rng.uniform(-2.0, 2.0, 3)])
        expected, R_s = _sensor_world_wrench(robot, q, wrench)
        pin.framesForwardKinematics(robot.model, d, q)
        lever = d.oMf[robot.sensor_frame_id].translation - d.oMf[robot.frame_id].translation
        assert np.linalg.norm(lever) > 0.05
        # the lever's share of the moment is large against the tolerance below
        assert np.linalg.norm(np.cross(lever, R_s @ wrench[:3])) > 0.2 * np.linalg.norm(expected[3:])
        np.testing.assert_allclose(expected[:3], R_s @ wrench[:3], rtol=1e-12)
        ctrl.reset(q, v0)
        ctrl.update(q, v0, wrench, 0.0)
        ctrl.update(q, v0, wrench, DT)
        # δ = e at the held configuration (X = X_d; on rotations log(exp(δ)) = δ)
        np.testing.assert_allclose(ctrl.error * imp.inertia / DT**2, expected, rtol=1e-9,
                                   atol=1e-9 * np.linalg.norm(expected))
