"""Plant variants (controller/variants.py) and the 2-DOF arm's URDF (urdf/artra2.urdf)."""

import numpy as np
import pinocchio as pin
import pytest

from controller import ConfigError, load_robot, load_urdf
from controller.robots import URDF_DIR
from controller.variants import (
    VARIANTS,
    apply_variant,
    forearm_joint,
    lengthen_link,
    scale_friction,
    scale_link_masses,
    variant_names,
)

G = 9.81  # [m/s²]


def _mass(robot):
    return sum(robot.model.inertias[j].mass for j in range(1, robot.model.njoints))


def _tool(robot, q):
    d = robot.model.createData()
    pin.framesForwardKinematics(robot.model, d, q)
    return d.oMf[robot.frame_id].translation.copy()


def test_artra2_urdf_is_artra3_with_the_shoulder_yaw_locked(artra2, rng):
    """load_robot("artra2") reads urdf/artra2.urdf; it must stay the experiment's arm: artra3.urdf
    with shoulder_yaw locked at 0 (the registry's former definition), on M, h, FK and limits."""
    assert artra2.urdf_path == URDF_DIR / "artra2.urdf"
    locked = load_urdf(URDF_DIR / "artra3.urdf", frame="tool", sensor_frame="ft_sensor",
                       lock_joints=("shoulder_yaw",))
    assert locked.nv == artra2.nv == 2
    assert list(locked.model.names) == list(artra2.model.names)
    np.testing.assert_allclose(locked.torque_limit, artra2.torque_limit)
    for attr in ("friction", "damping", "lowerPositionLimit", "upperPositionLimit"):
        np.testing.assert_allclose(getattr(locked.model, attr), getattr(artra2.model, attr))
    np.testing.assert_allclose(artra2.q_home, [-np.pi / 4, np.pi / 2])
    a, b = artra2.model, locked.model
    da, db = a.createData(), b.createData()
    for _ in range(5):
        q, v, acc = rng.uniform(-1.5, 1.5, 2), rng.normal(size=2), rng.normal(size=2)
        np.testing.assert_allclose(pin.crba(a, da, q), pin.crba(b, db, q), atol=1e-12)
        np.testing.assert_allclose(pin.rnea(a, da, q, v, acc), pin.rnea(b, db, q, v, acc),
                                   atol=1e-12)
        np.testing.assert_allclose(_tool(artra2, q), _tool(locked, q), atol=1e-12)
        pin.framesForwardKinematics(a, da, q)
        pin.framesForwardKinematics(b, db, q)
        np.testing.assert_allclose(da.oMf[artra2.sensor_frame_id].homogeneous,
                                   db.oMf[locked.sensor_frame_id].homogeneous, atol=1e-12)


@pytest.mark.parametrize("factor", [1.2, 0.8])
def test_mass_scaling_scales_every_link_and_keeps_the_original(artra3, factor):
    heavy = scale_link_masses(artra3, factor)
    assert _mass(heavy) == pytest.approx(factor * _mass(artra3))
    q = artra3.q_home
    g0 = pin.computeGeneralizedGravity(artra3.model, artra3.model.createData(), q)
    g1 = pin.computeGeneralizedGravity(heavy.model, heavy.model.createData(), q)
    np.testing.assert_allclose(g1, factor * g0, rtol=1e-12, atol=1e-12)
    assert _mass(load_robot("artra3")) == pytest.approx(_mass(artra3))  # original untouched


def test_payload_is_5kg_half_a_metre_from_the_elbow(artra2):
    loaded = apply_variant(artra2, "payload_5kg")
    assert _mass(loaded) == pytest.approx(_mass(artra2) + 5.0)
    # Forearm horizontal (q_elbow = −q_shoulder): the payload adds m g 0.5 m at the elbow and
    # m g (0.45 + 0.5) m at the shoulder pitch.
    q = np.array([-0.3, 0.3])
    g0 = pin.computeGeneralizedGravity(artra2.model, artra2.model.createData(), q)
    g1 = pin.computeGeneralizedGravity(loaded.model, loaded.model.createData(), q)
    upper = 0.45 * np.cos(-0.3)
    np.testing.assert_allclose(np.abs(g1 - g0), [5.0 * G * (upper + 0.5), 5.0 * G * 0.5],
                               rtol=1e-9)


def test_long_forearm_moves_the_tool_ten_percent_further_from_the_elbow(artra3):
    longer = lengthen_link(artra3, 1.1)
    j = forearm_joint(artra3)
    assert artra3.model.names[j] == "elbow"
    for robot, expected in ((artra3, 0.60), (longer, 0.66)):
        d = robot.model.createData()
        pin.framesForwardKinematics(robot.model, d, robot.q_home)
        r = d.oMf[robot.frame_id].translation - d.oMi[j].translation
        assert np.linalg.norm(r) == pytest.approx(expected, rel=1e-9)
    assert _mass(longer) == pytest.approx(_mass(artra3))


def test_friction_scaling_changes_coulomb_and_viscous(artra3):
    rough = scale_friction(artra3, 2.0)
    np.testing.assert_allclose(rough.model.friction, 2.0 * artra3.model.friction)
    np.testing.assert_allclose(rough.model.damping, 2.0 * artra3.model.damping)


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_every_variant_applies_to_an_example_robot_data_arm(name):
    robot = load_robot(name)
    for variant in variant_names():
        plant = apply_variant(robot, variant)
        assert plant.nv == robot.nv and plant.frame_id == robot.frame_id
        assert plant.model is not robot.model
        assert plant.name == (name if variant == "nominal" else f"{name}+{variant}")
        d = plant.model.createData()
        assert np.all(np.isfinite(pin.computeGeneralizedGravity(plant.model, d, robot.q_home)))


def test_registry_has_the_issue_variants_and_refuses_unknown_names_listing_them(artra3):
    assert {"mass_plus20", "mass_minus20", "payload_5kg", "long_forearm", "high_friction"} <= set(
        VARIANTS)
    with pytest.raises(ConfigError, match="payload_5kg"):
        apply_variant(artra3, "heavy")
    with pytest.raises(ConfigError, match="> 0"):
        scale_link_masses(artra3, 0.0)
