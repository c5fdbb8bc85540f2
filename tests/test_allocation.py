"""Tests of controller/allocation.py: torque allocation under torque and torque-rate limits."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from controller.allocation import AllocationConfig, TorqueAllocator, compute_minverse
from controller.errors import ConfigError, ImpedanceError, InvalidStateError
from controller.robots import Robot, load_robot


@pytest.fixture(scope="module")
def artra3() -> Robot:
    return load_robot("artra3")


def _case(robot: Robot, q: np.ndarray, rows: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(J, Minv, g) at q, from Pinocchio."""
    model = robot.model
    data = model.createData()
    minv = np.empty((model.nv, model.nv))
    compute_minverse(model, data, q, minv)
    j6 = pin.computeFrameJacobian(model, data, q, robot.frame_id, pin.LOCAL_WORLD_ALIGNED)
    g = pin.computeGeneralizedGravity(model, data, q).copy()
    return np.ascontiguousarray(j6[rows]), minv, g


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _saturating_commands(robot: Robot, rows: list[int], n: int, seed: int):
    """Seeded random configurations and endpoint forces whose torque exceeds the limits."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        q = robot.q_home + rng.uniform(-0.5, 0.5, robot.nv)
        J, minv, g = _case(robot, q, rows)
        u = rng.normal(size=len(rows))
        force = u / np.linalg.norm(u) * rng.uniform(300.0, 1500.0)  # [N]
        tau_cmd = g + J.T @ force
        if np.all(np.abs(tau_cmd) <= robot.torque_limit):
            continue
        out.append((J, minv, g, tau_cmd))
    return out


# --- configuration ----------------------------------------------------------------------------


def test_config_rejects_bad_values_naming_them() -> None:
    with pytest.raises(ConfigError, match=r"torque_limit\[1\]"):
        AllocationConfig(torque_limit=[120.0, -1.0, 120.0])
    with pytest.raises(ConfigError, match="policy"):
        AllocationConfig(torque_limit=120.0, policy="scale")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="torque_rate_limit"):
        AllocationConfig(torque_limit=120.0, torque_rate_limit=float("nan"))
    with pytest.raises(ConfigError, match="direction_weight"):
        AllocationConfig(torque_limit=120.0, direction_weight=0.0)
    with pytest.raises(ConfigError, match="regularization"):
        AllocationConfig(torque_limit=120.0, regularization=-1e-3)
    with pytest.raises(ConfigError, match="torque_limit"):
        TorqueAllocator(AllocationConfig(torque_limit=[1.0, 2.0]), nv=3, task_dim=2)
    with pytest.raises(ConfigError, match="task_weight"):
        TorqueAllocator(AllocationConfig(torque_limit=1.0, task_weight=[1, 2, 3]), nv=3, task_dim=2)
    assert issubclass(ConfigError, ImpedanceError)


def test_config_is_frozen_and_repr_shows_units() -> None:
    cfg = AllocationConfig(torque_limit=120.0, torque_rate_limit=2000.0)
    with pytest.raises(AttributeError):
        cfg.policy = "clip"  # type: ignore[misc]
    assert "N·m" in repr(cfg) and "N·m/s" in repr(cfg)


# --- feasibility --------------------------------------------------------------------------------


@pytest.mark.parametrize("policy", ["clip", "qp"])
def test_feasible_command_is_returned_unchanged(artra3: Robot, policy: str) -> None:
    J, minv, g = _case(artra3, artra3.q_home, [0, 1, 2])
    alloc = TorqueAllocator(AllocationConfig(artra3.torque_limit, policy), artra3.nv, 3)  # type: ignore[arg-type]
    tau_cmd = g + J.T @ np.array([5.0, -3.0, 10.0])
    assert np.all(np.abs(tau_cmd) < artra3.torque_limit)
    tau = alloc.allocate(tau_cmd, J, minv, None, 1e-3)
    np.testing.assert_array_equal(tau, tau_cmd)
    assert not alloc.status.saturated and not alloc.status.used_qp
    assert not tau.flags.writeable  # a read-only view of the internal buffer


@pytest.mark.parametrize("policy", ["clip", "qp"])
def test_allocated_torque_respects_box_and_rate_limits(artra3: Robot, policy: str) -> None:
    limit, rate, dt = artra3.torque_limit, 5000.0, 1e-3  # [N·m], [N·m/s], [s]
    cfg = AllocationConfig(limit, policy, torque_rate_limit=rate)  # type: ignore[arg-type]
    alloc = TorqueAllocator(cfg, artra3.nv, 3)
    rng = np.random.default_rng(1)
    out = np.empty(artra3.nv)
    for J, minv, _g, tau_cmd in _saturating_commands(artra3, [0, 1, 2], 40, seed=2):
        tau_prev = rng.uniform(-1.0, 1.0, artra3.nv) * limit
        alloc.allocate(tau_cmd, J, minv, tau_prev, dt, out=out)
        assert np.all(np.abs(out) <= limit + 1e-12)
        assert np.all(np.abs(out - tau_prev) <= rate * dt + 1e-9)
        assert alloc.status.solver_ok
    # A command inside the torque box but beyond the rate window is still changed.
    tau_prev = np.zeros(artra3.nv)
    alloc.allocate(np.full(artra3.nv, 50.0), J, minv, tau_prev, dt, out=out)
    assert alloc.status.saturated and alloc.status.rate_limited
    assert np.all(np.abs(out) <= rate * dt + 1e-9)


def test_rate_limit_is_skipped_on_first_cycle_and_torque_limit_wins(artra3: Robot) -> None:
    limit = artra3.torque_limit
    alloc = TorqueAllocator(AllocationConfig(limit, "clip", torque_rate_limit=1000.0), artra3.nv, 3)
    J, minv, _g = _case(artra3, artra3.q_home, [0, 1, 2])
    tau_cmd = np.array([100.0, -100.0, 50.0])
    np.testing.assert_array_equal(alloc.allocate(tau_cmd, J, minv, np.zeros(3), 0.0), tau_cmd)
    np.testing.assert_array_equal(alloc.allocate(tau_cmd, J, minv, None, 1e-3), tau_cmd)
    # A previous torque beyond the limit is brought back to the limit (box never empty).
    tau = alloc.allocate(np.full(3, 200.0), J, minv, np.full(3, 300.0), 1e-3)
    np.testing.assert_allclose(tau, limit)


def test_invalid_inputs_raise_invalid_state(artra3: Robot) -> None:
    alloc = TorqueAllocator(AllocationConfig(artra3.torque_limit, "qp"), artra3.nv, 3)
    J, minv, _g = _case(artra3, artra3.q_home, [0, 1, 2])
    with pytest.raises(InvalidStateError, match="tau_cmd"):
        alloc.allocate(np.array([np.nan, 0.0, 0.0]), J, minv, None, 1e-3)
    with pytest.raises(InvalidStateError, match="tau_cmd"):
        alloc.allocate(np.zeros(2), J, minv, None, 1e-3)
    with pytest.raises(InvalidStateError, match="dt"):
        alloc.allocate(np.zeros(3), J, minv, None, -1e-3)
    with pytest.raises(InvalidStateError, match="J"):
        alloc.allocate(np.full(3, 500.0), J[:2], minv, None, 1e-3)


def test_compute_minverse_matches_inverse_of_crba_with_armature(artra3: Robot) -> None:
    model = artra3.copy_model()
    model.armature[:] = 0.04  # reflected rotor inertia [kg·m²]
    data = model.createData()
    rng = np.random.default_rng(3)
    out = np.empty((model.nv, model.nv))
    for _ in range(5):
        q = artra3.q_home + rng.uniform(-1.0, 1.0, model.nv)
        compute_minverse(model, data, q, out)
        m = pin.crba(model, model.createData(), q)
        m = np.triu(m) + np.triu(m, 1).T
        np.testing.assert_allclose(out @ m, np.eye(model.nv), atol=1e-10)
        np.testing.assert_array_equal(out, out.T)


# --- the QP -------------------------------------------------------------------------------------


def test_qp_distortion_is_no_larger_than_clipping(artra3: Robot) -> None:
    """The QP optimum (plain least distortion) beats the feasible clipped torque on its cost."""
    cfg = AllocationConfig(artra3.torque_limit, "qp", direction_weight=1.0)
    qp = TorqueAllocator(cfg, artra3.nv, 3)
    clip = TorqueAllocator(AllocationConfig(artra3.torque_limit, "clip"), artra3.nv, 3)
    for J, minv, _g, tau_cmd in _saturating_commands(artra3, [0, 1, 2], 30, seed=4):
        a = J @ minv
        h = a.T @ a
        h += cfg.regularization * np.trace(h) / artra3.nv * np.eye(artra3.nv)

        def cost(tau: np.ndarray) -> float:
            d = tau - tau_cmd  # noqa: B023 (used in this iteration)
            return float(d @ h @ d)  # noqa: B023

        t_qp = qp.allocate(tau_cmd, J, minv, None, 1e-3).copy()
        t_clip = clip.allocate(tau_cmd, J, minv, None, 1e-3).copy()
        assert qp.status.solver_ok and qp.status.saturated
        assert cost(t_qp) <= cost(t_clip) * (1.0 + 1e-6) + 1e-9


@pytest.mark.parametrize(("name", "rows"), [("artra3", [0, 1, 2]), ("artra2", [0, 2]), ("artra3", [0, 2])])
def test_qp_keeps_endpoint_acceleration_direction_closer_than_clipping(name: str, rows: list[int]) -> None:
    """Measured figure: angle between achieved and commanded endpoint acceleration (at v = 0).

    ẍ = J M⁻¹ (τ − g); commanded ẍ_cmd = J M⁻¹ (τ_cmd − g). 60 seeded saturating commands.
    """
    robot = load_robot(name)
    k = len(rows)
    qp = TorqueAllocator(AllocationConfig(robot.torque_limit, "qp"), robot.nv, k)
    clip = TorqueAllocator(AllocationConfig(robot.torque_limit, "clip"), robot.nv, k)
    ang_qp, ang_clip = [], []
    for J, minv, g, tau_cmd in _saturating_commands(robot, rows, 60, seed=5):
        a = J @ minv
        xdd_cmd = a @ (tau_cmd - g)
        t_qp = qp.allocate(tau_cmd, J, minv, None, 1e-3, xdd_cmd=xdd_cmd).copy()
        assert qp.status.solver_ok
        t_clip = clip.allocate(tau_cmd, J, minv, None, 1e-3).copy()
        ang_qp.append(_angle_deg(a @ (t_qp - g), xdd_cmd))
        ang_clip.append(_angle_deg(a @ (t_clip - g), xdd_cmd))
    med_qp, med_clip = float(np.median(ang_qp)), float(np.median(ang_clip))
    print(f"\n{name} {rows}: median angle QP {med_qp:.2f}°, clip {med_clip:.2f}°; "
          f"mean QP {np.mean(ang_qp):.2f}°, clip {np.mean(ang_clip):.2f}°")
    assert med_qp < 0.5 * med_clip
    assert np.mean(ang_qp) < 0.5 * np.mean(ang_clip)
    assert np.mean(np.array(ang_qp) <= np.array(ang_clip) + 1e-6) >= 0.9


def test_warm_start_cuts_iterations_and_gives_the_same_torque(artra3: Robot) -> None:
    """A slowly varying saturated sequence (2 s at 1 kHz), warm vs cold, same solutions."""
    model, data = artra3.model, artra3.model.createData()
    runs = {}
    for warm in (True, False):
        cfg = AllocationConfig(artra3.torque_limit, "qp", warm_start=warm)
        alloc = TorqueAllocator(cfg, artra3.nv, 3)
        minv = np.empty((3, 3))
        iters, taus = [], []
        for k in range(2000):
            t = k * 1e-3  # [s]
            q = artra3.q_home + 0.3 * np.sin([t, 1.3 * t, 0.7 * t])
            compute_minverse(model, data, q, minv)
            J = pin.computeFrameJacobian(model, data, q, artra3.frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
            g = pin.computeGeneralizedGravity(model, data, q)
            tau_cmd = g + J.T @ (800.0 * np.array([np.cos(t), np.sin(t), 0.5]))  # [N·m]
            tau = alloc.allocate(tau_cmd, J, minv, None, 1e-3, xdd_cmd=J @ minv @ (tau_cmd - g))
            assert alloc.status.used_qp and alloc.status.solver_ok
            iters.append(alloc.status.iterations)
            taus.append(tau.copy())
        runs[warm] = (np.array(iters), np.array(taus))
    it_warm, tau_warm = runs[True]
    it_cold, tau_cold = runs[False]
    print(f"\nmean QP iterations: warm {it_warm.mean():.2f}, cold {it_cold.mean():.2f}")
    assert it_warm.mean() < 0.8 * it_cold.mean()
    np.testing.assert_allclose(tau_warm, tau_cold, atol=1e-4)


def test_reset_forgets_warm_start_and_status(artra3: Robot) -> None:
    alloc = TorqueAllocator(AllocationConfig(artra3.torque_limit, "qp"), artra3.nv, 3)
    J, minv, g, tau_cmd = _saturating_commands(artra3, [0, 1, 2], 1, seed=6)[0]
    first = alloc.allocate(tau_cmd, J, minv, None, 1e-3).copy()
    alloc.reset()
    assert not alloc.status.saturated and alloc.status.iterations == 0
    np.testing.assert_allclose(alloc.allocate(tau_cmd, J, minv, None, 1e-3), first, atol=1e-6)


# --- inside the law: anti-windup and the rate limit in closed loop ---------------------------


def _closed_loop(policy: str, disturbance: float, rate: float | None = None, n: int = 1500,
                 push: tuple[int, int] = (100, 700), step: float = 0.0, limit: float = 120.0):
    """artra2 under the PID law with ``allocation=``; an unsensed endpoint force in −x while
    ``push[0] <= i < push[1]``; X_d stepped by ``step`` [m] in x at i = 0. Per cycle: τ, ∫e,
    saturated, X."""
    from controller import ImpedanceController, TargetImpedance, TaskSpace
    from rt.sim import PlantConfig, SimulatedArm

    robot = load_robot("artra2")
    imp = TargetImpedance.from_frequency([1.2, 2.0], [1.2, 1.0], [0.2, 0.4])
    cfg = AllocationConfig(limit, policy, torque_rate_limit=rate)  # type: ignore[arg-type]
    ctrl = ImpedanceController(robot, TaskSpace.position("xz"), imp, mode="pid", allocation=cfg)
    arm = SimulatedArm(robot, PlantConfig.ideal())
    arm.reset()
    r = arm.read()
    ctrl.reset(r.q, r.v)
    x_d = ctrl.x_d
    if step:
        ctrl.set_target(x_d + np.array([step, 0.0]))
    dt = 1e-3  # [s]
    taus, ints, sats, xs = np.empty((n, 2)), np.empty((n, 2)), np.empty(n, bool), np.empty((n, 2))
    for i in range(n):
        arm.disturbance_force[0] = -disturbance if push[0] <= i < push[1] else 0.0
        r = arm.read()
        taus[i] = ctrl.update(r.q, r.v, r.wrench, dt if i else 0.0)
        ints[i], sats[i], xs[i] = ctrl.integral, ctrl.saturated, ctrl.x
        arm.step(taus[i], dt)
    return taus, ints, sats, xs, x_d


@pytest.mark.parametrize("policy", ["clip", "qp"])
def test_integral_freezes_while_saturated_and_does_not_wind_up(policy: str) -> None:
    # A 0.1 m step in x with the actuators limited to 30 N·m (gravity takes 20): saturated at
    # first; the same step with limits never reached is the reference.
    step, n = 0.1, 2000
    taus, ints, sats, xs, x_d = _closed_loop(policy, 0.0, n=n, step=step, limit=30.0)
    _t, ints_free, sats_free, xs_free, _x = _closed_loop(policy, 0.0, n=n, step=step, limit=1e4)
    assert sats.sum() > 100 and not sats_free.any()
    assert np.all(np.abs(taus) <= 30.0 + 1e-12)
    # The law integrates in cycle i only if cycle i−1 was free: frozen exactly while saturated.
    frozen = np.flatnonzero(sats[:-1]) + 1
    np.testing.assert_array_equal(ints[frozen], ints[frozen - 1])
    # No windup: the integral never exceeds the unsaturated run's, nor does the overshoot much.
    assert np.abs(ints).max() <= 1.05 * np.abs(ints_free).max()
    over = float(np.max(xs[:, 0] - x_d[0] - step))
    over_free = float(np.max(xs_free[:, 0] - x_d[0] - step))
    assert over < 1.5 * over_free
    assert abs(xs[-1, 0] - x_d[0] - step) < 1e-3  # [m]


@pytest.mark.parametrize("policy", ["clip", "qp"])
def test_torque_rate_limit_holds_in_closed_loop(policy: str) -> None:
    rate, dt = 2000.0, 1e-3  # [N·m/s], [s]
    taus, _ints, sats, xs, x_d = _closed_loop(policy, disturbance=0.0, rate=rate, n=600,
                                              step=0.15)
    dtau = np.abs(np.diff(taus, axis=0))
    assert sats.any()  # the step asks for more than the rate allows
    assert np.all(dtau <= rate * dt + 1e-9)
    assert np.all(np.abs(taus) <= 120.0 + 1e-12)
    assert abs(xs[-1, 0] - (x_d[0] + 0.15)) < 0.03  # and it still gets there [m]
