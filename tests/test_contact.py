"""Tests of controller/contact.py (the linearised contact-stability analysis, SPEC §5, Fig. 7)
and of the ``impedance contact`` sub-command (bench/contact.py)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from bench.contact import add_parser
from controller.contact import (
    ContactAxis,
    Environment,
    closed_loop_poles,
    critical_gain_curve,
    critical_gain_scale,
    effective_mass,
    loop_zeros,
    root_locus,
    stability_margin,
    state_space,
)
from controller.errors import ConfigError, InvalidGainError
from controller.robots import Robot, load_robot

MASS = 1.30  # [kg] plant effective mass (artra2, vertical, with armature)


@pytest.fixture(scope="module")
def artra2() -> Robot:
    return load_robot("artra2")


def test_design_reproduces_the_spec_worked_numbers() -> None:
    ax = ContactAxis.from_design(MASS)  # paper's vertical axis, 2.0 Hz / ζ 0.7 PD compensator
    assert ax.stiffness == pytest.approx(78.96, abs=0.01)
    assert ax.damping == pytest.approx(10.05, abs=0.01)
    assert ax.kp == pytest.approx(236.9, abs=0.1)
    assert ax.kv == pytest.approx(25.13, abs=0.01)
    assert ax.ki == 0.0 and not ax.pid
    assert ContactAxis.from_design(MASS, mode="pid").pid


def test_invalid_values_are_named() -> None:
    with pytest.raises(InvalidGainError, match="environment stiffness"):
        Environment(-1.0)
    with pytest.raises(InvalidGainError, match="mass"):
        ContactAxis(mass=0.0, inertia=2.0, damping=1.0, stiffness=1.0, kp=1.0, kv=1.0)
    with pytest.raises(InvalidGainError, match="gain_scale"):
        stability_margin(ContactAxis.from_design(MASS), Environment(1e4), -1.0)


def test_ideal_loop_has_the_analytic_error_dynamics() -> None:
    """Ideal actuator, estimator and sensor: poles = eq. 8 ∪ (target inertia on the wall).

    With exact acceleration feedback the error e = X_m − X obeys
    M_o ë + (B_o + s K_v) ė + (K_o + s K_p) e = 0 whatever the environment, and X_m obeys
    M_o ẍ_m + (B_o + b_e) ẋ_m + (K_o + k_e) x_m = k_e e + b_e ė.
    """
    s, k_e, b_e = 3.0, 2e4, 15.0
    ax = ContactAxis.from_design(
        MASS, actuator_bandwidth_hz=1e7, sensor_bandwidth_hz=None, accel_filter_hz=None,
        sample_period_s=None,
    )
    poles = closed_loop_poles(ax, Environment(k_e, b_e), s)
    expected = np.concatenate([
        np.roots([ax.inertia, ax.damping + s * ax.kv, ax.stiffness + s * ax.kp]),
        np.roots([ax.inertia, ax.damping + b_e, ax.stiffness + k_e]),
    ])
    slow = poles[np.abs(poles) < 1e4]
    assert slow.size == 4
    for p in expected:
        assert np.min(np.abs(slow - p)) < 1e-3 * abs(p)


def _simulate_sampled_law(ax: ContactAxis, env: Environment, s: float, t_end: float) -> np.ndarray:
    """Independent time-domain run: RK4 plant (fine step) under the law's 1 kHz update (PD)."""
    dt = ax.sample_period_s
    assert dt is not None and ax.accel_filter_hz is not None
    sub = 20
    h = dt / sub
    w_tau = 2 * math.pi * ax.actuator_bandwidth_hz
    alpha = 1 - math.exp(-2 * math.pi * ax.accel_filter_hz * dt)
    m_hat = ax.model_mass if ax.model_mass is not None else ax.mass
    x, xd, fa = 1e-4, 0.0, 0.0  # [m], [m/s], [N]: a small initial push into the wall
    v_prev, a_hat, xm, xmd = 0.0, 0.0, 0.0, 0.0

    def f(y: np.ndarray, u: float) -> np.ndarray:
        fe = -env.stiffness * y[0] - env.damping * y[1]
        return np.array([y[1], (y[2] + fe) / ax.mass, w_tau * (u - y[2])])

    out = []
    y = np.array([x, xd, fa])
    for _ in range(int(round(t_end / dt))):
        x, xd = y[0], y[1]
        fs = -env.stiffness * x - env.damping * xd
        a_hat += alpha * ((xd - v_prev) / dt - a_hat)
        v_prev = xd
        xmd += dt * (fs - ax.damping * xmd - ax.stiffness * xm) / ax.inertia
        xm += dt * xmd
        u = (m_hat - ax.inertia) * a_hat - ax.damping * xd - ax.stiffness * x
        u += s * (ax.kp * (xm - x) + ax.kv * (xmd - xd))
        for _ in range(sub):
            k1 = f(y, u)
            k2 = f(y + h / 2 * k1, u)
            k3 = f(y + h / 2 * k2, u)
            k4 = f(y + h * k3, u)
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(y[0])
    return np.array(out)


@pytest.mark.parametrize("k_e", [1e3, 1e5])
def test_sampled_model_predicts_the_boundary_of_a_time_domain_run(k_e: float) -> None:
    ax = ContactAxis.from_design(MASS, model_mass=1.185)
    env = Environment.with_damping_ratio(k_e, 0.05, ax.mass)
    s_star = critical_gain_scale(k_e, ax)
    assert math.isfinite(s_star) and s_star > 1.0
    t_end = 1.0  # [s]
    for factor, grows in ((0.8, False), (1.25, True)):
        x = _simulate_sampled_law(ax, env, factor * s_star, t_end)
        early = np.abs(x[50:250]).max()
        late = np.abs(x[-200:]).max()
        assert (late > early) == grows, (factor, early, late)
    # Growth rate above the boundary matches the predicted margin.
    s = 1.25 * s_star
    x = _simulate_sampled_law(ax, env, s, t_end)
    rate_pred = stability_margin(ax, env, s)
    env_max = [np.abs(x[i : i + 100]).max() for i in (400, 800)]
    rate_sim = math.log(env_max[1] / env_max[0]) / 0.4
    assert rate_sim == pytest.approx(rate_pred, rel=0.15)


def test_critical_gain_falls_as_the_environment_stiffens() -> None:
    ax = ContactAxis.from_design(MASS, model_mass=1.185)
    k = np.geomspace(1e3, 1e5, 9)
    s_star = critical_gain_curve(k, ax)
    print("\nk_e [N/m]:", np.round(k).tolist(), "\ns*:", np.round(s_star, 2).tolist())
    assert np.all(np.isfinite(s_star))
    # Flat (within 0.1 %) for soft walls, then falling: never rising by more than that.
    assert np.all(np.diff(s_star) <= 1e-3 * s_star[:-1])
    assert s_star[-1] < 0.9 * s_star[0]
    for kk, ss in zip(k[[0, -1]], s_star[[0, -1]], strict=True):
        env = Environment.with_damping_ratio(kk, 0.05, ax.mass)
        assert stability_margin(ax, env, ss * (1 - 1e-4)) < 0 < stability_margin(ax, env, ss * (1 + 1e-4))


def test_sampled_model_converges_to_the_continuous_one() -> None:
    env = Environment.with_damping_ratio(1e4, 0.05, MASS)
    cont = ContactAxis.from_design(MASS, sample_period_s=None)
    samp = ContactAxis.from_design(MASS, sample_period_s=1e-5)
    pc = closed_loop_poles(cont, env, 2.0)
    ps = closed_loop_poles(samp, env, 2.0)
    slow = pc[np.abs(pc) < 2000]
    for p in slow:
        assert np.min(np.abs(ps - p)) < 0.02 * abs(p) + 0.05


def test_poles_tend_to_the_loop_zeros_at_high_gain() -> None:
    """A sensor lag puts a pair of loop zeros in the right half-plane: high gains are unstable."""
    ax = ContactAxis.from_design(MASS, sensor_bandwidth_hz=100.0, sample_period_s=None)
    env = Environment.with_damping_ratio(1e5, 0.05, MASS)
    zeros = loop_zeros(ax, env)
    assert np.any(zeros.real > 0)
    poles = closed_loop_poles(ax, env, 1e7)
    for z in zeros:
        assert np.min(np.abs(poles - z)) < 0.01 * abs(z)
    assert critical_gain_scale(1e5, ax) < math.inf


def test_root_locus_follows_branches_continuously() -> None:
    ax = ContactAxis.from_design(MASS)
    env = Environment.with_damping_ratio(1e4, 0.05, MASS)
    scales = np.geomspace(0.01, 100.0, 400)
    locus = root_locus(ax, env, scales)
    assert locus.shape[0] == scales.size
    n = state_space(ax, env).A.shape[0]
    assert locus.shape[1] <= n
    jumps = np.abs(np.diff(locus, axis=0)).max(axis=0)
    assert np.all(jumps < 0.2 * np.abs(locus).max(axis=0) + 1.0)


def test_effective_mass_matches_an_aba_push(artra2: Robot) -> None:
    """m = 1/(uᵀ J M⁻¹ Jᵀ u): a force F along u accelerates the endpoint by F/m along u."""
    model = artra2.copy_model()
    model.gravity.linear[:] = 0.0
    model.armature[:] = 0.04
    data = model.createData()
    q = artra2.q_home
    u = np.array([0.0, 0.0, 1.0])
    m_mob = effective_mass(model, data, q, artra2.frame_id, u)
    J = pin.computeFrameJacobian(model, data, q, artra2.frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
    force = 10.0 * u  # [N]
    a = pin.aba(model, data, q, np.zeros(model.nv), J.T @ force)
    xdd = J @ a
    assert float(u @ xdd) == pytest.approx(10.0 / m_mob, rel=1e-9)
    # The task-space inertia is at least the mobility mass (Λ_uu ≥ 1/(Λ⁻¹)_uu).
    m_task = effective_mass(model, data, q, artra2.frame_id, [0.0, 1.0], kind="task", rows=(0, 2))
    assert m_task >= m_mob * (1 - 1e-12)
    with pytest.raises(ConfigError, match="axis"):
        effective_mass(model, data, q, artra2.frame_id, [0.0, 0.0, 0.0])
    with pytest.raises(ConfigError, match="singular"):
        effective_mass(model, data, q, artra2.frame_id, u, kind="task")  # y row: no motion


def test_contact_subcommand_prints_writes_json_and_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser(prog="impedance")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args([
        "contact", "--points", "3", "--locus-points", "40", "--locus-stiffness", "1e3", "1e5",
        "--json", str(tmp_path / "contact.json"), "--plot", str(tmp_path / "fig"),
    ])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "k_e [N/m]" in text and "s*" in text
    data = json.loads((tmp_path / "contact.json").read_text())
    assert len(data["critical"]["stiffness"]) == 3
    assert len(data["root_locus"]) == 2
    assert data["setup"]["mass_source"].startswith("artra2")
    assert (tmp_path / "fig" / "contact_root_locus.png").stat().st_size > 0
    assert (tmp_path / "fig" / "contact_critical_gain.png").stat().st_size > 0


#: Figures of the hand-written numerics (Taylor expm, greedy locus, polynomial zeros, bisection)
#: before the switch to scipy, from ``impedance contact --json`` (default axis and
#: ``--mode pid --sensor-hz 50``, artra2 at q_home). Stored, so that the switch is checked.
STORED_S_STAR = {
    "pd": {1e3: 104.11847603461243, 1e4: 103.31115527657454, 1e5: 84.44250364630282},
    "pid": {1e3: 83.41452189153307, 1e4: 10.496916398618657, 1e5: 16.708313862803674},
}
STORED_RHP_ZERO_PID_1E5 = 32.760338227114964 + 199.1649480051118j  # [rad/s]


def _cli_axis(mode: str) -> ContactAxis:
    """The axis ``impedance contact`` builds (artra2 at q_home, z, armature 0.04 kg·m²)."""
    robot = load_robot("artra2")
    plant = robot.copy_model()
    plant.armature[:] = 0.04
    u = [0.0, 0.0, 1.0]
    m = effective_mass(plant, plant.createData(), robot.q_home, robot.frame_id, u)
    m_hat = effective_mass(robot.model, robot.model.createData(), robot.q_home, robot.frame_id, u)
    return ContactAxis.from_design(m, mode=mode, model_mass=m_hat,
                                   sensor_bandwidth_hz=50.0 if mode == "pid" else None)


@pytest.mark.parametrize("mode", ["pd", "pid"])
def test_critical_gain_unchanged_by_the_switch_to_scipy(mode: str) -> None:
    ax = _cli_axis(mode)
    for k_e, s_star in STORED_S_STAR[mode].items():
        assert critical_gain_scale(k_e, ax) == pytest.approx(s_star, rel=2e-6)
    if mode == "pid":
        zeros = loop_zeros(ax, Environment.with_damping_ratio(1e5, 0.05, ax.mass))
        rhp = zeros[zeros.real > 0]
        np.testing.assert_allclose(sorted(rhp, key=lambda z: z.imag),
                                   [STORED_RHP_ZERO_PID_1E5.conjugate(), STORED_RHP_ZERO_PID_1E5],
                                   rtol=1e-6)


@pytest.mark.parametrize("k_e", [1e3, 1e5])
def test_loop_zeros_are_the_closed_form_zero_dynamics(k_e: float) -> None:
    """Continuous PD axis with a 100 Hz sensor: U_c ≡ 0 leaves e = X_m − X decaying at
    −K_p/K_v, the free estimator pole −ω_a, and X = X_m driven by the wall through the sensor,
    (M_o λ² + B_o λ + K_o)(1 + λ/ω_s) + b_e λ + k_e = 0: those five, and only those, are zeros."""
    ax = ContactAxis.from_design(MASS, model_mass=1.185, sensor_bandwidth_hz=100.0,
                                 sample_period_s=None)
    env = Environment.with_damping_ratio(k_e, 0.05, ax.mass)
    w_s = 2 * math.pi * 100.0
    cubic = np.polyadd(np.polymul([ax.inertia, ax.damping, ax.stiffness], [1 / w_s, 1.0]),
                       [env.damping, env.stiffness])
    expected = np.concatenate([np.roots(cubic), [-ax.kp / ax.kv, -2 * math.pi * 40.0]])
    zeros = loop_zeros(ax, env)
    assert zeros.size == expected.size
    for z in expected:
        assert np.min(np.abs(zeros - z)) < 1e-8 * abs(z)


def test_root_locus_rows_are_the_closed_loop_poles() -> None:
    ax = ContactAxis.from_design(MASS, mode="pid", sensor_bandwidth_hz=50.0)
    env = Environment.with_damping_ratio(1e4, 0.05, MASS)
    scales = np.array([0.5, 5.0, 50.0])
    locus = root_locus(ax, env, scales)
    for row, s in zip(locus, scales, strict=True):
        poles = closed_loop_poles(ax, env, float(s))
        assert row.size == poles.size
        for p in poles:
            assert np.min(np.abs(row - p)) < 1e-9 * max(1.0, abs(p))
