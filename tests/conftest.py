"""Shared fixtures: URDFs are loaded once per session, controllers are fresh per test."""

from __future__ import annotations

import numpy as np
import pytest

from controller import TargetImpedance, load_robot


@pytest.fixture(scope="session")
def artra2():
    return load_robot("artra2")


@pytest.fixture(scope="session")
def artra3():
    return load_robot("artra3")


@pytest.fixture(scope="session")
def paper_impedance():
    """The experiment's target impedance, ζ = 0.4 on the vertical axis (SPEC §4)."""
    return TargetImpedance.from_frequency([1.2, 2.0], [1.2, 1.0], [0.2, 0.4])


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
