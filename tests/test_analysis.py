"""Design-time analysis of the acceleration loop (SPEC §2) against its closed form."""

import numpy as np
import pytest

from controller import TaskSpace, load_robot
from controller.analysis import (
    acceleration_loop_matrix,
    acceleration_loop_radius_at,
    mass_matrix,
    stable_target_inertia,
    task_inertia,
)


def test_unfiltered_loop_has_eigenvalues_one_minus_mu_and_one_in_the_null_space():
    """I − M⁻¹ Jᵀ M_o J: 1 − μ for μ = eig(Λ⁻¹ M_o), and exactly 1 outside the task."""
    panda = load_robot("panda")
    m, q = panda.model, panda.q_home
    task = TaskSpace.position("xyz")
    d = m.createData()
    M = mass_matrix(m, d, q)
    import pinocchio as pin

    J = pin.computeFrameJacobian(m, d, q, panda.frame_id, pin.LOCAL_WORLD_ALIGNED)[task.rows]
    m_o = np.array([2.0, 2.0, 2.0])
    A = acceleration_loop_matrix(M, M, J, m_o, 1e-3, filter_hz=None, lag_hz=None)
    eig = np.sort(np.linalg.eigvals(A).real)
    mu = np.linalg.eigvals(np.linalg.solve(task_inertia(m, q, panda.frame_id, task.rows), np.diag(m_o))).real
    np.testing.assert_allclose(eig[:3], np.sort(1.0 - mu), atol=1e-9)
    np.testing.assert_allclose(eig[3:], 1.0, atol=1e-9)  # 7 joints − 3 task axes


@pytest.mark.parametrize("name", ["artra3", "so101"])
def test_stable_target_inertia_is_stable_and_never_larger_than_asked(name):
    robot = load_robot(name)
    task = TaskSpace.position("xyz")
    m_o = stable_target_inertia(robot, task, [2.0, 2.0, 2.0])
    assert np.all(m_o <= 2.0)
    assert acceleration_loop_radius_at(robot, task, m_o) <= 1.0 + 1e-9


def test_an_oversized_target_inertia_is_unstable_and_gets_halved():
    robot = load_robot("so101")  # 0.6 kg arm: a 50 kg target inertia is far past 2 Λ
    task = TaskSpace.position("xyz")
    assert acceleration_loop_radius_at(robot, task, 50.0) > 1.0
    assert np.all(stable_target_inertia(robot, task, 50.0) < 50.0)


# ------------------------------------------------------------------------------------------
# The whole closed loop (controller.analysis.stability) against closed-loop simulation
# ------------------------------------------------------------------------------------------
import importlib  # noqa: E402
import math  # noqa: E402

import pinocchio as pin  # noqa: E402

from controller import CompensatorGains, ImpedanceController, TargetImpedance  # noqa: E402
from controller.analysis import closed_loop_matrix, stability  # noqa: E402
from controller.validation.discover import example_robot_data_jobs  # noqa: E402
from rt.sim import PlantConfig, SimulatedArm  # noqa: E402

_design = importlib.import_module("controller.validation.design")

def _lagged_plant(robot, seed=0, armature=0.0):
    """The analysis's plant: the controller's model exactly plus the 20 Hz torque lag (and
    ``armature``); no friction, no noise (a linear plant whose growth rate can be read off)."""
    cfg = PlantConfig(physics_dt=1e-4, torque_lag_hz=20.0, armature=armature, friction_scale=0.0,
                      viscous_scale=0.0, linearity_error=0.0, encoder_resolution=0.0,
                      velocity_noise=0.0, force_noise=0.0, force_resolution=0.0)
    return SimulatedArm(robot, cfg, seed=seed)


def _simulated_radius(ctrl, robot, seconds):
    """Per-cycle growth of the deviation from home after a small kick, from simulation: the
    slope of log(envelope) over the second half (or until it has grown a millionfold)."""
    arm = _lagged_plant(robot)
    arm.v[:] = 1e-6 * np.random.default_rng(1).standard_normal(robot.nv)
    # the lag's state starts at the torque that holds the arm (else it falls for 8 ms first)
    arm.tau_actuator[:] = pin.computeGeneralizedGravity(robot.model, robot.model.createData(),
                                                        arm.q)
    ctrl.reset(arm.q, np.zeros(robot.nv))
    n = int(round(seconds / 1e-3))
    dev = []
    for k in range(n):
        s = arm.read()
        arm.step(ctrl.update(s.q, s.v, s.wrench, 1e-3 if k else 0.0), 1e-3)
        d = float(np.linalg.norm(pin.difference(robot.model, robot.q_home, arm.q))
                  + 1e-3 * np.linalg.norm(arm.v))
        dev.append(d)
        if d > 1e-4:  # grown 1e4-fold: enough to read the rate, far from non-linear
            break
    dev = np.array(dev)
    w = max(5, len(dev) // 20)
    env = np.array([dev[i * w:(i + 1) * w].max() for i in range(len(dev) // w)])
    t = (np.arange(len(env)) + 0.5) * w * 1e-3
    half = len(env) // 2
    slope = np.polyfit(t[half:], np.log(env[half:]), 1)[0]
    return math.exp(slope * 1e-3)


def _erd_robot(name):
    job = next(j for j in example_robot_data_jobs() if j.name == name)
    return job.load()


def _paper_gains(robot, task, m_o, mode):
    imp = TargetImpedance.from_frequency(m_o, 1.0, 0.4)
    comp = CompensatorGains.design(imp, frequency_hz=2.0, damping_ratio=0.7)
    return ImpedanceController(robot, task, imp, comp, mode=mode, backend="python")


@pytest.mark.parametrize("arm, m_o, mode, seconds", [
    ("finger_edu", 2.0, "pid", 0.3),     # the case: ρ 1.36 at 220 Hz, diverges in ms
    ("finger_edu", 2.0, "conventional", 0.3),
    ("finger_edu", 0.5, "pd", 1.5),      # the design's choice: stable
    ("artra2", 2.0, "pd", 1.5),          # the paper's arm: stable, 2.4 Hz
    ("ur5", 2.0, "pid", 3.0),            # exact model + lag: slowly unstable at 2 Hz (ρ 1.0008)
])
def test_closed_loop_analysis_predicts_the_simulated_growth_rate(arm, m_o, mode, seconds):
    """The acceleration loop alone called finger_edu's 2 kg stable (ρ 0.83); the closed loop
    says 1.33–1.36, and the simulation grows at that rate. Agreement: the per-cycle rate
    ln ρ within 15 % (+2e-5), so the verdict (stable or not) agrees too."""
    robot = _erd_robot(arm) if arm == "finger_edu" else load_robot(arm)
    task = _design.task_for(robot)
    n_pos = task.n_position
    inertia = np.array([m_o] * n_pos + [0.05 * m_o / 2.0] * (task.dim - n_pos))
    ctrl = _paper_gains(robot, task, inertia, mode)
    predicted = stability(ctrl)
    simulated = _simulated_radius(ctrl, robot, seconds)
    assert abs(math.log(simulated) - math.log(predicted.radius)) <= (
        0.15 * abs(math.log(predicted.radius)) + 2e-5), (predicted, simulated)
    if arm == "finger_edu" and m_o == 2.0:
        assert predicted.acceleration_radius < 1.0 < predicted.radius  # what the old check missed


def test_closed_loop_matrix_reduces_to_the_acceleration_loop():
    """No impedance, no compensator, no lag, ideal estimator: SPEC §2's I − M⁻¹ Jᵀ M_o J on â
    (the other blocks: q integrates v, v integrates the acceleration, eigenvalues 1)."""
    panda = load_robot("panda")
    m, q = panda.model, panda.q_home
    d = m.createData()
    M = mass_matrix(m, d, q)
    task = TaskSpace.position("xyz")
    J = pin.computeFrameJacobian(m, d, q, panda.frame_id, pin.LOCAL_WORLD_ALIGNED)[task.rows]
    zero = np.zeros(3)
    m_o = np.full(3, 0.5)
    A = closed_loop_matrix(M, J, (m_o, zero, zero), (zero, zero, zero), 1e-3,
                           filter_hz=None, lag_hz=None)
    acc = np.linalg.eigvals(acceleration_loop_matrix(M, M, J, m_o, 1e-3, filter_hz=None,
                                                     lag_hz=None))
    lam = np.linalg.eigvals(A)
    for mu in acc:  # every eigenvalue of the acceleration loop is one of the whole loop's
        assert np.min(np.abs(lam - mu)) < 1e-6


@pytest.mark.parametrize("name", ["finger_edu", "ur3", "kinova", "xarm7", "so100", "artra2"])
def test_the_design_picks_gains_whose_closed_loop_is_stable(name):
    robot = _erd_robot(name) if name == "finger_edu" else load_robot(name)
    setup = _design.design(robot)
    assert setup.stability is not None and setup.stability.stable, setup.gain_rule
    # and it is the controller as built that is stable, on the battery's plant (no friction)
    plant = _design.design_plant_model(robot, setup.armature)
    for mode in ("conventional", "pd", "pid"):
        st = stability(_design.controller_for(robot, setup, mode), plant_model=plant)
        assert st.radius < 1.0, (mode, st)


# ------------------------------------------------------------------------------------------
# The static stiffness of the law without compensator (controller.analysis.static_stiffness)
# ------------------------------------------------------------------------------------------
from controller.analysis import static_stiffness  # noqa: E402


def test_static_stiffness_is_the_target_without_a_posture_term():
    robot = load_robot("xarm7")  # redundant: the posture-free law leaves the null space free
    task = TaskSpace.position("xyz")
    K = static_stiffness(robot, task, [100.0, 200.0, 300.0])
    np.testing.assert_allclose(K, np.diag([100.0, 200.0, 300.0]), rtol=1e-9, atol=1e-6)


@pytest.mark.parametrize("name", ["xarm7", "panda"])
def test_static_stiffness_predicts_the_conventional_force_step(name):
    """The unprojected posture springs stiffen the task: the conventional law's displacement
    under a sensed 2 N step is the static compliance's, not F/K_o (xArm7: 12.5 mm, not 25 mm)."""
    robot = load_robot(name)
    setup = _design.design(robot)
    ctrl = _design.controller_for(robot, setup, "conventional")
    predicted = np.linalg.inv(static_stiffness(robot, setup.task, setup.impedance.stiffness,
                                               setup.posture_stiffness))
    # The analysis's plant with the armature the gains were designed for (a 7-DOF wrist
    # without its rotor inertia is not what the design checked).
    arm = _lagged_plant(robot, armature=setup.armature)
    arm.tau_actuator[:] = pin.computeGeneralizedGravity(robot.model, robot.model.createData(),
                                                        arm.q)
    ctrl.reset(arm.q, np.zeros(robot.nv))
    force = np.array([0.0, 0.0, -2.0])
    x0 = None
    for k in range(int(8.0 / 1e-3)):
        if k == 500:
            x0 = ctrl.x.copy()
            arm.environment = lambda p, v: force
        s = arm.read()
        arm.step(ctrl.update(s.q, s.v, s.wrench, 1e-3 if k else 0.0), 1e-3)
    moved = float(ctrl.x[2] - x0[2])
    f_task = np.zeros(setup.task.dim)
    f_task[2] = force[2]
    expected = float((predicted @ f_task)[2])
    assert abs(moved - expected) <= 0.05 * abs(expected), (moved, expected)
    assert abs(expected) < 0.9 * 2.0 / setup.impedance.stiffness[2]  # stiffer than K_o alone
