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
