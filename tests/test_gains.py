import math

import numpy as np
import pytest

from controller import CompensatorGains, InvalidGainError, TargetImpedance


def test_paper_numbers_of_spec_section_3():
    imp = TargetImpedance.from_frequency(2.0, 1.0, [0.4, 0.1])
    np.testing.assert_allclose(imp.stiffness, [78.96, 78.96], atol=0.01)
    np.testing.assert_allclose(imp.damping, [10.05, 2.513], atol=0.005)
    comp = CompensatorGains.design(imp, frequency_hz=2.0, damping_ratio=0.7)
    np.testing.assert_allclose(imp.stiffness + comp.kp, 315.8, atol=0.05)
    np.testing.assert_allclose(comp.kp, 236.9, atol=0.05)
    np.testing.assert_allclose(comp.kv, [25.13, 32.67], atol=0.01)
    # PD steady-state error ratio K_o / (K_o + K_p) = 25 %
    np.testing.assert_allclose(imp.stiffness / (imp.stiffness + comp.kp), 0.25, atol=1e-3)


def test_pid_design_places_the_third_pole():
    imp = TargetImpedance.from_frequency(2.0, 1.0, 0.4)
    comp = CompensatorGains.design(imp, 2.0, 0.7, integral_ratio=0.25)
    kp, kv, ki = comp.for_mode("pid")
    m, b, k = imp.inertia[0], imp.damping[0], imp.stiffness[0]
    roots = np.roots([m, b + kv[0], k + kp[0], ki[0]])
    wc = 2 * math.pi * 2.0
    expected = np.sort_complex(np.roots(np.polymul([1, 2 * 0.7 * wc, wc**2], [1, 0.25 * wc])))
    np.testing.assert_allclose(np.sort_complex(roots), expected, rtol=1e-9)


def test_conventional_mode_has_no_compensator():
    imp = TargetImpedance.from_frequency(2.0, 1.0, 0.4)
    for gain in CompensatorGains.design(imp).for_mode("conventional"):
        assert np.all(gain == 0.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"inertia": -1.0, "frequency_hz": 1.0, "damping_ratio": 0.4}, "inertia"),
        ({"inertia": 1.0, "frequency_hz": 0.0, "damping_ratio": 0.4}, "frequency"),
        ({"inertia": 1.0, "frequency_hz": 1.0, "damping_ratio": -0.1}, "damping ratio"),
        ({"inertia": [1.0, 2.0], "frequency_hz": [1.0, 2.0, 3.0], "damping_ratio": 0.4}, "sizes"),
        ({"inertia": float("nan"), "frequency_hz": 1.0, "damping_ratio": 0.4}, "finite"),
    ],
)
def test_bad_impedance_is_refused_with_the_value_at_fault(kwargs, match):
    with pytest.raises(InvalidGainError, match=match):
        TargetImpedance.from_frequency(**kwargs)


def test_raw_impedance_rejects_negative_values():
    with pytest.raises(InvalidGainError, match="damping"):
        TargetImpedance(inertia=1.0, damping=-2.0, stiffness=10.0)


def test_compensator_slower_than_target_is_a_configuration_error():
    imp = TargetImpedance.from_frequency(2.0, 1.0, 0.4)
    with pytest.raises(InvalidGainError, match=r"frequency_hz > 1 Hz"):
        CompensatorGains.design(imp, frequency_hz=0.8)
    with pytest.raises(InvalidGainError, match="kv"):
        CompensatorGains.design(TargetImpedance.from_frequency(2.0, 1.0, 2.0), 1.5, 0.7)
    with pytest.raises(InvalidGainError, match="kp"):
        CompensatorGains(kp=-1.0, kv=1.0, ki=0.0)
