"""Tests of controller/schedule.py and its integration in the law (bumpless, opt-in)."""

from __future__ import annotations

import numpy as np
import pytest

from controller import CompensatorGains, ImpedanceController, TargetImpedance, TaskSpace, load_robot
from controller.errors import InvalidGainError
from controller.schedule import GainSchedule

DT = 1e-3


def _feed(s: GainSchedule, forces: np.ndarray) -> np.ndarray:
    return np.array([s.update(float(f), DT) for f in forces])


def test_contact_transient_drops_then_rises_gradually_and_returns_in_free_motion() -> None:
    s = GainSchedule(free_scale=4.0, transient_scale=0.5, contact_scale=2.0, rise_time=0.5,
                     drop_time=0.02, steady_time=0.2, oscillation_backoff=None)
    free = _feed(s, np.zeros(100))
    assert np.all(free == 4.0) and s.phase == "free"
    # contact: force ramps to 10 N within 10 ms, then stays
    f = np.concatenate([np.linspace(0, 10, 10), np.full(2000, 10.0)])
    sc = _feed(s, f)
    k_min = int(np.argmin(sc))
    assert sc[k_min] == pytest.approx(0.5)
    assert k_min < 60  # dropped within the transient
    assert sc[-1] == pytest.approx(2.0) and s.phase == "steady"
    assert np.max(np.abs(np.diff(sc))) <= (4.0 - 0.5) / 0.02 * DT + 1e-12  # never a step
    rise = np.diff(sc[k_min:])
    assert np.max(rise) <= (2.0 - 0.5) / 0.5 * DT + 1e-12  # gradual rise
    # leaving contact: back to the free-space value
    out = _feed(s, np.concatenate([np.linspace(10, 0, 10), np.zeros(2000)]))
    assert out[-1] == pytest.approx(4.0) and s.phase == "free"


def test_oscillation_in_steady_contact_caps_the_contact_level() -> None:
    s = GainSchedule(1.0, 0.5, 10.0, rise_time=0.2, steady_time=0.1, oscillation_backoff=0.5)
    _feed(s, np.full(1000, 10.0))
    assert s.phase == "steady" and s.scale == pytest.approx(10.0)
    t = np.arange(200) * DT
    _feed(s, 10.0 + 3.0 * np.sin(2 * np.pi * 40 * t))  # a growing contact oscillation
    assert s.phase == "transient"
    _feed(s, np.full(2000, 10.0))
    assert s.phase == "steady" and s.scale == pytest.approx(5.0)


def test_invalid_parameters_are_named() -> None:
    with pytest.raises(InvalidGainError, match="transient_scale"):
        GainSchedule(transient_scale=0.0)
    with pytest.raises(InvalidGainError, match="steady_rate"):
        GainSchedule(rate_threshold=10.0, steady_rate=20.0)


@pytest.fixture(scope="module")
def artra2():
    return load_robot("artra2")


def _ctrl(robot, schedule=None):
    imp = TargetImpedance.from_frequency([1.2, 2.0], [1.2, 1.0], [0.2, 0.4])
    return ImpedanceController(robot, TaskSpace.position("xz"), imp,
                               CompensatorGains.design(imp), mode="pid", schedule=schedule)


def test_schedule_none_is_bit_identical_and_constant_schedule_of_one_too(artra2, rng) -> None:
    a, b = _ctrl(artra2), _ctrl(artra2, GainSchedule(1.0, 1.0, 1.0))
    q0 = artra2.q_home
    a.reset(q0)
    b.reset(q0)
    for k in range(200):
        q = q0 + 0.01 * np.sin(0.01 * k + np.arange(2))
        v = 0.1 * np.cos(0.01 * k + np.arange(2))
        w = np.array([0.0, 0.0, 5.0 * np.sin(0.02 * k), 0.0, 0.0, 0.0])
        np.testing.assert_allclose(a.update(q, v, w, DT if k else 0.0),
                                   b.update(q, v, w, DT if k else 0.0), rtol=0, atol=1e-12)


def test_scale_drop_keeps_the_integral_torque_continuous(artra2) -> None:
    sched = GainSchedule(5.0, 0.2, 1.0, drop_time=0.02, oscillation_backoff=None)
    c = _ctrl(artra2, sched)
    q = artra2.q_home.copy()
    c.reset(q)
    v = np.zeros(2)
    c.set_target(c.x_d + np.array([0.0, -0.01]))  # a position error: the integral winds up
    w0 = np.zeros(6)
    for _ in range(300):
        c.update(q, v, w0, DT)
    i_force = (c.compensator_gains[2] * c.integral).copy()
    w = np.array([0.0, 0.0, 20.0, 0.0, 0.0, 0.0])  # contact starts
    taus = [c.update(q, v, w0, DT).copy()] + [c.update(q, v, w, DT).copy() for _ in range(60)]
    assert c.gain_scale == pytest.approx(0.2)
    np.testing.assert_allclose(c.compensator_gains[2] * c.integral, i_force, atol=1.0)  # not 0.2×
    # per-cycle torque change bounded: the drop is spread over drop_time (no step)
    assert np.max(np.abs(np.diff(taus, axis=0))) < 0.2 * np.max(np.abs(taus[0] - taus[-1]))
