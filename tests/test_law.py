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
    pos, taus = closed_loop(ctrl, arm, 1.0)
    assert np.all(np.abs(taus) <= 40.0 + 1e-9)
    kp, kv, ki = ctrl.compensator.for_mode("pid")
    assert np.all(np.abs(ki * ctrl.integral) <= 5.0 + 1e-9)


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
