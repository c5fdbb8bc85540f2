"""The simulated geared arm: what its sensors report and how its imperfections act."""

import numpy as np
import pinocchio as pin
import pytest

from rt.sim import PlantConfig, SimulatedArm


def test_static_payload_reads_its_weight_in_the_sensor_frame(artra2):
    arm = SimulatedArm(artra2, PlantConfig.ideal())
    arm.reset()
    arm.attach_payload(0.5)
    w = arm.read().wrench
    m = artra2.model
    d = m.createData()
    pin.framesForwardKinematics(m, d, arm.q)
    R = d.oMf[artra2.sensor_frame_id].rotation
    f_world = R @ w[:3]
    np.testing.assert_allclose(f_world, [0.0, 0.0, -0.5 * 9.81], atol=1e-9)
    # moment about the sensor: the load hangs 0.05 m further out along the forearm
    r = d.oMf[artra2.frame_id].translation - d.oMf[artra2.sensor_frame_id].translation
    np.testing.assert_allclose(R @ w[3:], np.cross(r, f_world), atol=1e-9)


def test_ideal_plant_with_gravity_compensation_stays_put(artra2):
    arm = SimulatedArm(artra2, PlantConfig.ideal())
    arm.reset()
    for _ in range(200):
        arm.step(arm.gravity_torque(), 1e-3)
    np.testing.assert_allclose(arm.q, artra2.q_home, atol=1e-6)


def test_friction_holds_a_small_torque_and_yields_to_a_large_one(artra2):
    cfg = PlantConfig(torque_lag_hz=None, velocity_noise=0.0, force_noise=0.0)
    arm = SimulatedArm(artra2, cfg)
    arm.reset()
    g = arm.gravity_torque()
    small = g + np.array([0.5 * arm.coulomb[0], 0.0])
    for _ in range(300):
        arm.step(small, 1e-3)
    np.testing.assert_allclose(arm.q, artra2.q_home, atol=1e-5)  # stuck
    large = g + np.array([3.0 * arm.coulomb[0], 0.0])
    for _ in range(300):
        arm.step(large, 1e-3)
    assert abs(arm.q[0] - artra2.q_home[0]) > 1e-2  # broke away


def test_torque_lag_is_first_order_at_20_hz(artra2):
    cfg = PlantConfig(friction_scale=0.0, viscous_scale=0.0, linearity_error=0.0)
    arm = SimulatedArm(artra2, cfg)
    arm.reset()
    start = arm.tau_actuator.copy()
    target = start + 10.0
    tau_c = 1.0 / (2 * np.pi * 20.0)
    arm.step(target, tau_c)
    np.testing.assert_allclose(arm.tau_actuator - start, 10.0 * (1 - np.exp(-1.0)), rtol=1e-2)


def test_non_finite_command_never_reaches_the_plant(artra2):
    arm = SimulatedArm(artra2)
    arm.reset()
    with pytest.raises(ValueError, match="tau_cmd"):
        arm.step(np.array([np.nan, 0.0]), 1e-3)


def test_sensors_are_quantised_and_noisy_but_unbiased(artra2):
    arm = SimulatedArm(artra2, PlantConfig(), seed=3)
    arm.reset()
    vs = np.array([arm.read().v.copy() for _ in range(2000)])
    assert abs(vs.mean()) < 2e-4 and 1e-3 < vs.std() < 3e-3
    q = arm.read().q
    res = PlantConfig().encoder_resolution
    np.testing.assert_allclose(q / res, np.round(q / res), atol=1e-6)


# ----------------------------------------------------------------------------------------------
# Any arm a user brings (issue 11): every example-robot-data URDF the loader accepts stays bounded
# with zero torque. A stiff URDF damper on a light joint (TIAGo: 1 N·m·s/rad on a 4e-6 kg·m²
# wrist, h·D/I = 25 at 1e-4 s) diverged within milliseconds while the viscous term was explicit.
# Simulated: every robot the loaders take; URDFs with the same dynamics as one already simulated
# are simulated once.
# ----------------------------------------------------------------------------------------------
def _erd_urdfs() -> list:
    try:
        from controller.robots import example_robot_data_dir

        return sorted(example_robot_data_dir().rglob("*.urdf"))
    except Exception:  # example-robot-data missing: the test below reports it
        return []


_ERD_URDFS = _erd_urdfs()
_BOUNDED_SECONDS = 0.2  # [s] of zero torque
_SANE_SPEED = 100.0  # [rad/s] (or m/s): a free fall of 0.2 s reaches a few tens at most


def _load_with_last_joint_frame(path):
    """``load_urdf`` with a leaf frame of the last joint (torque limits where the URDF has none),
    or the reason it cannot be loaded."""
    from controller.errors import ConfigError, UrdfError
    from controller.robots import load_urdf

    try:
        full = pin.buildModelFromUrdf(str(path))
    except Exception as exc:  # noqa: BLE001 (Pinocchio raises plain RuntimeError/ValueError)
        return f"Pinocchio cannot load it: {str(exc)[:80]}"
    if full.nv == 0:
        return "no movable joint"
    last = full.njoints - 1
    frame = [f.name for f in full.frames if f.parentJoint == last][-1]
    # The whole tree (the plant's own dynamics, not one chain), mimic joints independent (the
    # plant has no ABA for mimics), at the neutral configuration.
    opts = {"chain": False, "home": "neutral", "mimic": False}
    try:
        return load_urdf(path, frame, **opts)
    except UrdfError as exc:
        return f"load_urdf refuses it: {str(exc)[-80:]}"
    except ConfigError:  # no effort limits in the URDF: the simulator needs a rating
        return load_urdf(path, frame, torque_limit=100.0, **opts)  # [N·m]


def _fingerprint(model: pin.Model) -> bytes:
    parts = [np.array([model.nv], dtype=float), np.asarray(model.damping),
             np.asarray(model.friction)]
    for Y, M in zip(model.inertias, model.jointPlacements, strict=True):
        parts += [np.array([Y.mass]), Y.lever, Y.inertia.ravel(), M.translation, M.rotation.ravel()]
    return np.round(np.concatenate(parts), 9).tobytes()


def test_example_robot_data_is_found():
    assert len(_ERD_URDFS) >= 40, "example-robot-data's URDFs are missing"


def _stays_bounded(robot, name: str) -> None:
    # The stiffest plant: the URDF's own friction, no armature, an ideal noiseless actuator.
    cfg = PlantConfig(torque_lag_hz=None, armature=0.0, linearity_error=0.0,
                      encoder_resolution=0.0, velocity_noise=0.0, force_noise=0.0,
                      force_resolution=0.0)
    assert cfg.physics_dt == PlantConfig().physics_dt
    arm = SimulatedArm(robot, cfg)
    arm.reset()
    zero = np.zeros(robot.nv)
    for k in range(round(_BOUNDED_SECONDS / 1e-3)):
        arm.step(zero, 1e-3)  # [s]
        speed = float(np.max(np.abs(arm.v)))
        assert np.all(np.isfinite(arm.q)) and speed < _SANE_SPEED, (
            f"{name}: |v| = {speed:.3g} at t = {(k + 1) * 1e-3:.3f} s "
            f"(damping up to {np.max(robot.model.damping):g} N·m·s/rad)")


def test_every_example_robot_stays_bounded_with_zero_torque():
    """Every example-robot-data URDF Pinocchio and the loader accept, simulated (URDFs with the
    same dynamics once); the ones that cannot be loaded are counted with their reason."""
    simulated: dict[bytes, str] = {}
    not_loadable: dict[str, str] = {}
    for path in _ERD_URDFS:
        robot = _load_with_last_joint_frame(path)
        if isinstance(robot, str):
            not_loadable[path.name] = robot
            continue
        key = _fingerprint(robot.model)
        if key not in simulated:
            simulated[key] = path.name
            _stays_bounded(robot, path.name)
    # What cannot be simulated is what no loader takes (an empty ur3.urdf, a base without
    # joints, the romeo models refused by load_urdf's checks): a handful, never a silent many.
    assert len(not_loadable) <= 6, not_loadable
    assert len(simulated) >= 45, sorted(simulated.values())
