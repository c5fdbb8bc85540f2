"""The nonlinear contact check: simulated wall vs the linear prediction, scheduling, QP vs clip."""

from __future__ import annotations

import numpy as np
import pytest

from bench.contact_sim import (
    ContactSim,
    allocation_comparison,
    contact_configuration,
    matched_axis,
    schedule_comparison,
    simulated_boundary,
)
from controller.contact import critical_gain_scale, growth_rate, identify_modes
from rt.environment import Wall


def test_wall_pushes_only_when_penetrated() -> None:
    w = Wall([0, 0, 0.0], [0, 0, 2.0], stiffness=1e4, damping=10.0)
    np.testing.assert_array_equal(w(np.array([0, 0, 0.01]), np.zeros(3)), np.zeros(3))
    np.testing.assert_allclose(w(np.array([0, 0, -0.001]), np.zeros(3)), [0, 0, 10.0])
    # leaving fast: the damper would pull, the unilateral wall does not
    np.testing.assert_array_equal(w(np.array([0, 0, -0.001]), np.array([0, 0, 5.0])), np.zeros(3))
    assert w.last_force == 0.0 and not w.contact


def test_contact_configuration_decouples_the_axes() -> None:
    q = contact_configuration()
    ax = matched_axis(ContactSim(), q)
    assert 0.5 < ax.mass < 1.2 and ax.model_mass is not None and ax.model_mass < ax.mass


def test_identify_modes_recovers_the_poles_of_a_synthetic_response() -> None:
    dt = 1e-3  # [s]
    t = np.arange(600) * dt
    y = 10.0 + 2.0 * np.exp(-0.8 * t) * np.cos(62.0 * t + 0.3) + 3.0 * np.exp(-5.0 * t) \
        + 0.05 * np.exp(1.5 * t) * np.sin(560.0 * t)
    modes = {round(m["imag"]): m for m in identify_modes(y, dt) if m["weight"] > 1e-3}
    assert set(modes) == {0, 62, 560}
    np.testing.assert_allclose([modes[62]["real"], modes[0]["real"], modes[560]["real"]],
                               [-0.8, -5.0, 1.5], atol=1e-6)
    assert growth_rate(y, dt) == pytest.approx(1.5, abs=1e-6)


@pytest.fixture(scope="module")
def boundaries() -> dict[float, dict]:
    return {k: simulated_boundary(k, refinements=0) for k in (1e3, 1e4, 1e5)}


@pytest.mark.parametrize("stiffness", [1e3, 1e4, 1e5])
def test_simulated_boundary_within_20_percent_of_prediction(boundaries, stiffness: float) -> None:
    b = boundaries[stiffness]
    assert b["below"]["stable"], b["below"]["growth_rate"]
    assert not b["above"]["stable"], b["above"]["growth_rate"]
    assert not b["below"]["lost_contact"]
    assert 0.8 < b["ratio"] < 1.2


def test_simulated_growth_rate_matches_the_linear_poles_on_the_contact_branch(boundaries) -> None:
    # k_e = 10⁴ N/m: the contact branch crosses at ≈ 10 Hz, flat in s (σ changes by ≈ 0.3 /s per
    # unit of s), so the boundary is only as good as σ; the simulation's σ is the model's.
    for run in (boundaries[1e4]["below"], boundaries[1e4]["above"]):
        assert run["growth_rate"] == pytest.approx(run["sigma_linear"], abs=0.1)
        assert run["frequency_hz"] == pytest.approx(10.0, abs=0.5)


def test_critical_gain_falls_from_soft_to_rigid() -> None:
    ax = matched_axis()
    assert critical_gain_scale(1e5, ax) < 0.5 * critical_gain_scale(1e3, ax)


def test_scheduled_gains_hold_rigid_contact_where_fixed_high_gains_do_not() -> None:
    r = schedule_comparison(1e5, high_scale=30.0, duration_s=3.5)
    fixed, sched = r["fixed"], r["scheduled"]
    assert not fixed["steady_contact"]
    assert sched["steady_contact"] and not sched["lost_contact_last_s"]
    assert sched["force_error"] < 0.02
    assert sched["max_dtau"] < fixed["max_dtau"]
    assert sched["max_dtau_while_scale_rises"] < 0.1  # [N·m] per cycle


def test_qp_keeps_endpoint_acceleration_direction_better_than_clipping() -> None:
    r = allocation_comparison(duration_s=0.3)
    assert r["qp"]["saturated_cycles"] > 50 and r["clip"]["saturated_cycles"] > 50
    assert r["qp"]["median_angle_deg"] < 0.5 * r["clip"]["median_angle_deg"]


# --- the wall on MuJoCo's own contact solver (rt/mujoco_contact.py) --------------------------

MUJOCO = ContactSim(plant_engine="mujoco")


@pytest.mark.parametrize("k_e", [1e3, 1e5])
def test_mujoco_wall_pushes_back_with_k_e_times_the_penetration(k_e: float) -> None:
    """A static push: gravity held by the plant's own gravity torque, 10 N unsensed push into
    the wall (x held by a Cartesian spring that exerts nothing along z). At rest the contact
    force is 10 N and F / penetration is k_e (solref from k_e, ``rt.mujoco_contact``)."""
    import pinocchio as pin

    from controller.robots import load_robot
    from rt.mujoco_contact import ContactWall, MujocoWallArm

    q0 = contact_configuration(MUJOCO)
    robot = load_robot("artra2")
    arm = MujocoWallArm(robot, MUJOCO.plant(), wall=ContactWall(stiffness=k_e))
    arm.reset(q0)
    p0 = arm.endpoint_position()
    arm.set_wall(ContactWall.with_damping_ratio(p0, (0.0, 0.0, 1.0), k_e, 0.7, 0.78))
    arm.disturbance_force[:] = (0.0, 0.0, -10.0)  # [N]
    model, data = robot.model, robot.model.createData()
    for _ in range(2500):
        q, v = arm.q, arm.v
        J = pin.computeFrameJacobian(model, data, q, robot.frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
        fx = 2000.0 * (p0[0] - arm.endpoint_position()[0]) - 50.0 * float((J @ v)[0])
        arm.step(arm.gravity_torque() + J.T @ np.array([fx, 0.0, 0.0]), 1e-3)
    depth = arm.penetration()
    assert np.abs(arm.v).max() < 1e-4  # at rest [rad/s]
    assert arm.last_force == pytest.approx(10.0, rel=1e-4)
    assert arm.last_force / depth == pytest.approx(k_e, rel=1e-3)
    # The wrist sensor reads the contact force (MuJoCo's constraint force on the tool body).
    assert np.linalg.norm(arm.true_wrench()[:3]) == pytest.approx(10.0, rel=1e-3)
    # Off the wall: no force.
    arm.place_wall(p0 - [0.0, 0.0, 0.05])
    arm.disturbance_force[:] = 0.0
    arm.step(arm.gravity_torque(), 1e-3)
    assert arm.last_force == 0.0 and not arm.contact


@pytest.fixture(scope="module")
def mujoco_boundaries() -> dict[float, dict]:
    q0 = contact_configuration(MUJOCO)
    axis = matched_axis(MUJOCO, q0)
    return {k: simulated_boundary(k, MUJOCO, refinements=0, q0=q0, axis=axis) for k in (1e3, 1e5)}


def test_mujoco_contact_boundary_matches_the_prediction_and_falls_to_the_rigid_wall(
        mujoco_boundaries) -> None:
    for b in mujoco_boundaries.values():
        assert b["below"]["stable"] and not b["above"]["stable"], b["runs"]
        assert 0.8 < b["ratio"] < 1.2
    assert mujoco_boundaries[1e5]["simulated"] < 0.5 * mujoco_boundaries[1e3]["simulated"]


def test_mujoco_scheduled_gains_hold_rigid_contact_where_fixed_high_gains_do_not() -> None:
    r = schedule_comparison(1e5, high_scale=30.0, duration_s=3.5, setup=MUJOCO)
    fixed, sched = r["fixed"], r["scheduled"]
    assert not fixed["steady_contact"]
    assert sched["steady_contact"] and not sched["lost_contact_last_s"]
    assert sched["force_error"] < 0.02
