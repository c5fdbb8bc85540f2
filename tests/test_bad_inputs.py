"""Bad files and configurations (issue 7, part 3): every case gets one clear error.

Each URDF case starts from the paper's arm (``urdf/artra3.urdf``) and breaks one thing; each
configuration case breaks one key of a valid TOML file. The error must be a
:class:`controller.errors.ImpedanceError` naming the file and what is wrong.
"""

from __future__ import annotations

import re

import pytest

from controller import ImpedanceController, load_urdf
from controller.config import ControllerConfig, load_config
from controller.errors import ConfigError, ImpedanceError, UrdfError
from controller.robots import MAX_URDF_BYTES, URDF_DIR

ARTRA = (URDF_DIR / "artra3.urdf").read_text()


def _first_inertial_removed(text: str) -> str:
    return re.sub(r"<inertial>.*?</inertial>", "", text, count=1, flags=re.S)


def _all_inertials_removed(text: str) -> str:
    return re.sub(r"<inertial>.*?</inertial>", "", text, flags=re.S)


def _last_moving_link_inertial_removed(text: str) -> str:
    """Remove the <inertial> of every link (forearm, tool) beyond the elbow."""
    head, sep, tail = text.partition('<joint name="elbow"')
    return head + sep + re.sub(r"<inertial>.*?</inertial>", "", tail, flags=re.S)


def _mass(text: str, value: str) -> str:
    return text.replace('<mass value="1.4"/>', f'<mass value="{value}"/>', 1)


def _inertia_non_pd(text: str) -> str:
    head, sep, tail = text.partition('<joint name="elbow"')
    return head + sep + re.sub(r'ixx="[^"]*"', 'ixx="-0.5"', tail, count=1)


#: (case, transform of the URDF text, error class, text the message must contain)
URDF_CASES = [
    ("truncated", lambda t: t[: t.index("<robot") + (len(t) - t.index("<robot")) // 2],
     UrdfError, "not well-formed XML"),
    ("not xml", lambda t: "robot: {name: x}", UrdfError, "no <robot>"),
    ("no robot element", lambda t: "<?xml version='1.0'?><model/>", UrdfError, "no <robot>"),
    ("entity expansion", lambda t: t.replace(
        "<robot", '<!DOCTYPE r [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;">]>\n<robot', 1),
     UrdfError, "ENTITY"),
    ("external entity", lambda t: t.replace(
        "<robot", '<!DOCTYPE r [<!ENTITY x SYSTEM "file:///etc/passwd">]>\n<robot', 1),
     UrdfError, "ENTITY"),
    ("negative mass", lambda t: _mass(t, "-1.4"), UrdfError, "mass"),
    ("nan mass", lambda t: _mass(t, "nan"), UrdfError, "mass"),
    ("non-positive-definite inertia", _inertia_non_pd, UrdfError, "positive semi-definite"),
    ("no inertial anywhere", _all_inertials_removed, UrdfError, "no mass"),
    ("forearm without inertial (a joint moving no mass)", _last_moving_link_inertial_removed,
     UrdfError, "moves no mass"),
    ("unknown joint type", lambda t: t.replace('type="revolute"', 'type="banana"', 1),
     UrdfError, "Pinocchio cannot parse"),
    ("no movable joint", lambda t: t.replace('type="revolute"', 'type="fixed"'), UrdfError,
     "no movable joint"),
    ("zero effort limit", lambda t: t.replace('effort="120"', 'effort="0"'), ConfigError,
     "torque_limit"),
    ("not utf-8", None, UrdfError, "UTF-8"),
    ("empty", lambda t: "", UrdfError, "empty"),
    ("huge", None, UrdfError, "refusing"),
]


@pytest.mark.parametrize(("case", "transform", "error", "needle"), URDF_CASES,
                         ids=[c[0] for c in URDF_CASES])
def test_bad_urdf_gives_one_clear_error_naming_the_file(tmp_path, case, transform, error,
                                                        needle):
    path = tmp_path / "bad.urdf"
    if case == "not utf-8":
        path.write_bytes(ARTRA.encode("utf-8").replace(b"<robot", b"<robot \xff\xfe", 1))
    elif case == "huge":
        with path.open("wb") as fh:  # sparse: no 16 MiB actually written to disk
            fh.write(ARTRA.encode())
            fh.truncate(MAX_URDF_BYTES + 1)
    else:
        path.write_text(transform(ARTRA))
    with pytest.raises(error) as info:
        load_urdf(path, frame="tool")
    msg = str(info.value)
    assert "bad.urdf" in msg and needle in msg, msg


def test_the_first_link_without_inertial_is_refused_or_loads_a_usable_model(tmp_path):
    """The shoulder base link carries no joint's mass: removing it leaves a valid arm."""
    path = tmp_path / "ok.urdf"
    path.write_text(_first_inertial_removed(ARTRA))
    try:
        robot = load_urdf(path, frame="tool")
    except UrdfError as exc:
        assert "ok.urdf" in str(exc)
    else:
        assert robot.model.nv == 3


# ---------------------------------------------------------------------------------------------
# configuration files
# ---------------------------------------------------------------------------------------------
VALID = """
[robot]
name = "artra2"

[task]
axes = "xz"

[impedance]
inertia_kg = [1.2, 2.0]
frequency_hz = [1.2, 1.0]
damping_ratio = [0.2, 0.4]

[compensator]
frequency_hz = 2.0
damping_ratio = 0.7
integral_ratio = 0.25
integral_limit_n = 50.0

[controller]
mode = "pid"
"""


def test_valid_config_builds_the_paper_controller(tmp_path):
    path = tmp_path / "ok.toml"
    path.write_text(VALID)
    cfg = load_config(path)
    assert isinstance(cfg, ControllerConfig)
    assert cfg.robot.name == "artra2" and str(cfg.task) == "xz" and cfg.mode == "pid"
    assert cfg.impedance.stiffness[1] == pytest.approx(78.96, abs=0.01)  # SPEC §3 [N/m]
    assert isinstance(cfg.build(), ImpedanceController)


def test_config_with_a_urdf_path_relative_to_the_file(tmp_path):
    (tmp_path / "arm.urdf").write_text(ARTRA)
    text = VALID.replace('name = "artra2"', 'urdf = "arm.urdf"\nframe = "tool"').replace(
        'axes = "xz"', 'axes = "xyz"').replace("[1.2, 2.0]", "2.0").replace(
        "[1.2, 1.0]", "1.0").replace("[0.2, 0.4]", "0.4")
    path = tmp_path / "urdf.toml"
    path.write_text(text)
    assert load_config(path).robot.nv == 3


def _edit(old: str, new: str):
    return lambda t: t.replace(old, new, 1)


#: (case, transform of the valid TOML, text the message must contain)
CONFIG_CASES = [
    ("syntax error", _edit("[task]", "[task"), "not valid TOML"),
    ("missing section", _edit("[impedance]", "[impedance_x]"), "unknown section"),
    ("missing required section", lambda t: t.split("[impedance]")[0], "[impedance]: missing"),
    ("missing key", _edit("damping_ratio = [0.2, 0.4]\n", ""), "[impedance].damping_ratio: "
     "missing key"),
    ("wrong unit suffix", _edit("inertia_kg", "inertia_g"), "unknown key (check its unit"),
    ("unit in the value", _edit("frequency_hz = 2.0", 'frequency_hz = "2 Hz"'),
     "[compensator].frequency_hz: got '2 Hz'"),
    ("string for a number", _edit("inertia_kg = [1.2, 2.0]", 'inertia_kg = "heavy"'),
     "[impedance].inertia_kg"),
    ("bool for a number", _edit("integral_ratio = 0.25", "integral_ratio = true"),
     "[compensator].integral_ratio"),
    ("nan", _edit("[1.2, 1.0]", "[nan, 1.0]"), "[impedance].frequency_hz"),
    ("mixed list", _edit("[0.2, 0.4]", '[0.2, "x"]'), "[impedance].damping_ratio"),
    ("negative inertia", _edit("[1.2, 2.0]", "[-1.2, 2.0]"), "[impedance]: invalid inertia"),
    ("per-axis size mismatch", _edit("[1.2, 2.0]", "[1.2, 2.0, 3.0]"), "[impedance]"),
    ("compensator slower than target", _edit("frequency_hz = 2.0", "frequency_hz = 0.5"),
     "[compensator]"),
    ("unknown mode", _edit('mode = "pid"', 'mode = "PID!"'), "choose one of: conventional"),
    ("unknown robot", _edit('name = "artra2"', 'name = "ur42"'), "[robot].name"),
    ("unknown frame", _edit('name = "artra2"', 'name = "artra2"\nframe = "gripper"'),
     "[robot].name"),
    ("name and urdf", _edit('name = "artra2"', 'name = "artra2"\nurdf = "x.urdf"'),
     "exactly one of"),
    ("missing urdf file", _edit('name = "artra2"', 'urdf = "nope.urdf"\nframe = "tool"'),
     "[robot].urdf"),
    ("task too big for the arm", _edit('axes = "xz"', 'axes = "pose"'),
     "has 2 axes, the task has 6"),
    ("bad task axes", _edit('axes = "xz"', 'axes = "xw"'), "[task].axes"),
    ("negative torque limit", _edit('name = "artra2"', 'name = "artra2"\ntorque_limit_nm = -1.0'),
     "[robot].torque_limit_nm"),
    ("section is a value", lambda t: "controller = 3\n" + t.replace("[controller]\nmode = \"pid\"",
                                                                     ""), "must be a table"),
]


@pytest.mark.parametrize(("case", "transform", "needle"), CONFIG_CASES,
                         ids=[c[0] for c in CONFIG_CASES])
def test_bad_config_gives_one_clear_error_naming_file_and_key(tmp_path, case, transform, needle):
    path = tmp_path / "bad.toml"
    path.write_text(transform(VALID))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    msg = str(info.value)
    assert "bad.toml" in msg and needle in msg, msg


def test_missing_and_huge_config_files(tmp_path):
    with pytest.raises(ConfigError, match="nope.toml: file not found"):
        load_config(tmp_path / "nope.toml")
    big = tmp_path / "big.toml"
    with big.open("wb") as fh:
        fh.truncate(2 * 1024 * 1024)
    with pytest.raises(ConfigError, match="refusing"):
        load_config(big)


def test_every_error_is_an_impedance_error():
    assert issubclass(ConfigError, ImpedanceError) and issubclass(UrdfError, ImpedanceError)


# ---------------------------------------------------------------------------------------------
# controller inputs (issue 10, section 2): targets, torque limits, axis order, continuous joints
# ---------------------------------------------------------------------------------------------
import math  # noqa: E402
import tracemalloc  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

from controller import (  # noqa: E402
    InvalidGainError,
    InvalidStateError,
    TargetImpedance,
    TaskSpace,
    load_robot,
)
from controller.allocation import AllocationConfig  # noqa: E402

DT = 1e-3  # [s]
PAPER = TargetImpedance.from_frequency([1.2, 2.0], [1.2, 1.0], [0.2, 0.4])


def _pair(**kw):
    """Two identical paper controllers (artra2, xz) reset at home, one cycle run."""
    robot = load_robot("artra2")
    ctrls = [ImpedanceController(robot, TaskSpace.position("xz"), PAPER, **kw) for _ in range(2)]
    q, v, w = robot.q_home.copy(), np.zeros(2), np.array([1.0, 0.0, -3.0, 0.0, 0.0, 0.0])
    for c in ctrls:
        c.reset(q, v)
        c.update(q, v, w, 0.0)
    return robot, ctrls, (q, v, w)


def _assert_twins(ctrl, twin, q, v, w, cycles=5):
    for _ in range(cycles):
        np.testing.assert_array_equal(ctrl.update(q, v, w, DT), twin.update(q, v, w, DT))


def test_target_at_1e308_is_refused_instead_of_a_silent_zero_torque():
    """Before: inf·0 = NaN inside, update returned [0, 0] with saturated=False (the arm falls)."""
    _, (ctrl, twin), (q, v, w) = _pair()
    with pytest.raises(InvalidStateError) as info:
        ctrl.set_target(np.array([1e308, -1e308]))
    msg = str(info.value)
    assert msg.startswith("x_d:") and "from the arm's first joint" in msg and "valid: within" in msg
    _assert_twins(ctrl, twin, q, v, w)


@pytest.mark.parametrize("offset", [[0.0, 10.0], [-4.0, 0.0], [1e30, 0.0]])
def test_target_beyond_the_reach_bound_is_refused(offset):
    _, (ctrl, twin), (q, v, w) = _pair()
    # artra2: first joint (shoulder pitch) at 0.6 m, chain 0.45 + 0.6 m: 2 × 1.05 + 1 = 3.1 m
    assert ctrl.reach == pytest.approx(1.05)
    with pytest.raises(InvalidStateError, match=r"x_d: .* valid: within 3\.1 m"):
        ctrl.set_target(ctrl.x_d + np.array(offset))
    _assert_twins(ctrl, twin, q, v, w)


def test_targets_near_and_beyond_the_workspace_are_accepted():
    """110 % of the reach (the singularity benchmark) and 2 m above home (test_properties)."""
    _, (ctrl, _), (q, v, w) = _pair()
    shoulder = np.array([0.0, 0.6])
    ctrl.set_target(shoulder + 1.1 * 1.05 * np.array([1.0, 0.0]))
    ctrl.set_target(ctrl.x_d + np.array([0.0, 2.0]))
    assert np.all(np.isfinite(ctrl.update(q, v, w, DT)))


@pytest.mark.parametrize(("field", "value", "needle"), [
    ("xd_d", [1e3, 0.0], "beyond the plausible 100"),
    ("xdd_d", [0.0, 1e6], "beyond the plausible 10000"),
    ("xd_d", [1e300, 1e300], "beyond the plausible"),
])
def test_implausible_target_velocity_or_acceleration_is_refused(field, value, needle):
    _, (ctrl, twin), (q, v, w) = _pair()
    x0 = ctrl.x_d
    with pytest.raises(InvalidStateError, match=rf"{field}: .*{needle}"):
        ctrl.set_target(x0 + 0.01, **{field: np.array(value)})
    np.testing.assert_array_equal(ctrl.x_d, x0)
    _assert_twins(ctrl, twin, q, v, w)


def test_chain_reach_bounds_the_frame_on_every_arm(rng):
    """No configuration puts the control frame beyond the reach R of its first joint."""
    from controller.checks import chain_reach
    from controller.robots import robot_names

    for name in robot_names():
        robot = load_robot(name)
        m, d = robot.model, robot.model.createData()
        centre, reach = chain_reach(m, robot.frame_id)
        assert 0.0 < reach < 10.0, (name, reach)
        for _ in range(50):
            q = pin.randomConfiguration(m, -np.pi * np.ones(m.nq), np.pi * np.ones(m.nq)) \
                if m.nq == m.nv else pin.integrate(m, pin.neutral(m), rng.uniform(-3, 3, m.nv))
            q = np.clip(q, m.lowerPositionLimit, m.upperPositionLimit) if m.nq == m.nv else q
            pin.framesForwardKinematics(m, d, q)
            dist = np.linalg.norm(d.oMf[robot.frame_id].translation - centre)
            assert dist <= reach + 1e-9, (name, dist, reach)


def test_overflowing_torque_is_refused_not_zeroed_and_changes_nothing():
    """Absurd but finite gains (joint damping 1e308 N·m·s/rad at 10 rad/s): τ overflows. Before,
    a NaN torque was zeroed and an infinite one clipped to the limit, silently."""
    robot, (ctrl, twin), (q, v, w) = _pair(joint_damping=1e308)
    fast = np.array([10.0, 0.0])  # [rad/s]
    before = ctrl.update(q, v, w, DT).copy()
    twin.update(q, v, w, DT)
    with pytest.raises(InvalidStateError, match=r"overflow"):  # warnings are errors here
        ctrl.update(q, fast, w, DT)
    with np.errstate(over="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # as in production: τ = ±inf is refused by the check
        with pytest.raises(InvalidStateError, match=r"tau: non-finite torque .* overflow"):
            ctrl.update(q, fast, w, DT)
    np.testing.assert_array_equal(ctrl.update(q, v, w, DT), twin.update(q, v, w, DT))
    del robot, before


def test_non_finite_state_is_refused_naming_the_block_and_restored():
    """A NaN inside the controller's state (poked here: nothing valid puts one there) makes
    update raise, naming the block of the stacked vector, instead of a zero torque."""
    _, (ctrl, _), (q, v, w) = _pair()
    ctrl._delta[1] = math.nan
    a_hat, x = ctrl.acceleration_estimate, ctrl.x
    with pytest.raises(InvalidStateError, match=r"update: non-finite intermediate δ = X_m − X_d"):
        ctrl.update(q, v + 0.1, w, DT)
    np.testing.assert_array_equal(ctrl.acceleration_estimate, a_hat)
    np.testing.assert_array_equal(ctrl.x, x)
    assert math.isnan(ctrl._delta[1])


@pytest.mark.parametrize("allocation", [None, "clip", "qp"])
def test_torque_limit_is_read_only_and_set_torque_limit_bounds_both_signs(allocation):
    """Before: ``ctrl.torque_limit[:] = 30`` lowered only +limit; the output was −120 N·m."""
    robot = load_robot("artra2")
    kw = {} if allocation is None else {
        "allocation": AllocationConfig(torque_limit=robot.torque_limit, policy=allocation)}
    ctrl = ImpedanceController(robot, TaskSpace.position("xz"), PAPER, **kw)
    q, v, w = robot.q_home.copy(), np.zeros(2), np.zeros(6)
    ctrl.reset(q, v)
    limit_view = ctrl.torque_limit
    with pytest.raises(ValueError, match="read-only"):
        ctrl.torque_limit[:] = 30.0
    ctrl.set_torque_limit(30.0)
    np.testing.assert_array_equal(limit_view, [30.0, 30.0])  # the view sees the new limit
    for dx in ([0.0, 1.0], [0.0, -1.0], [1.0, 0.0], [-1.0, 0.5]):
        ctrl.reset(q, v)
        ctrl.set_target(ctrl.x_d + np.array(dx))
        for k in range(3):
            tau = ctrl.update(q, v, w, DT if k else 0.0)
            assert np.all(np.abs(tau) <= 30.0 + 1e-9), (dx, tau)
        assert ctrl.saturated
    if allocation is not None:
        np.testing.assert_array_equal(ctrl._alloc.torque_limit, [30.0, 30.0])
        np.testing.assert_array_equal(ctrl._alloc.config.torque_limit, [30.0, 30.0])
    ctrl.set_torque_limit([120.0, 120.0])
    ctrl.reset(q, v)
    ctrl.set_target(ctrl.x_d + np.array([0.0, 1.0]))
    assert np.max(np.abs(ctrl.update(q, v, w, 0.0))) > 30.0  # the old bound is gone


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, [30.0], [1.0, 2.0, 3.0], "30"])
def test_set_torque_limit_refuses_bad_limits_and_changes_nothing(bad):
    robot = load_robot("artra2")
    ctrl = ImpedanceController(robot, TaskSpace.position("xz"), PAPER)
    if bad == [30.0]:  # one value for all joints is valid
        ctrl.set_torque_limit(bad)
        np.testing.assert_array_equal(ctrl.torque_limit, [30.0, 30.0])
        return
    with pytest.raises(InvalidGainError, match="torque_limit"):
        ctrl.set_torque_limit(bad)
    np.testing.assert_array_equal(ctrl.torque_limit, robot.torque_limit)


@pytest.mark.parametrize(("given", "perm"), [("zx", [1, 0]), ("yxz", [1, 0, 2]),
                                             ("zyx", [2, 1, 0]), ("yx", [1, 0])])
def test_axes_keep_the_order_given_and_per_axis_values_land_on_the_named_axis(given, perm):
    """Before: TaskSpace.position("zx") was silently sorted to xz, so the first inertia (meant
    for z) went to x."""
    robot = load_robot("artra3")
    ref = "".join(sorted(given))
    n = len(ref)
    m, f, z = (np.array(a[:n]) for a in ([1.2, 2.0, 1.5], [1.2, 1.0, 0.8], [0.2, 0.4, 0.3]))
    a = ImpedanceController(robot, TaskSpace.position(ref), TargetImpedance.from_frequency(m, f, z))
    task = TaskSpace.position(given)
    assert str(task) == given and task.labels == list(given)
    b = ImpedanceController(robot, task, TargetImpedance.from_frequency(m[perm], f[perm], z[perm]))
    np.testing.assert_array_equal(b.impedance.inertia, m[perm])
    q, v, w = robot.q_home.copy(), np.array([0.1, -0.2, 0.3]), np.array([1.0, 2.0, -3.0, 0, 0, 0])
    off = np.array([0.01, -0.02, 0.03][:n])
    for c, o in ((a, off), (b, off[perm])):
        c.reset(q, v)
        c.set_target(c.x_d + o)
    for k in range(30):
        ta, tb = a.update(q, v, w, DT if k else 0.0), b.update(q, v, w, DT if k else 0.0)
        np.testing.assert_allclose(tb, ta, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(b.x, a.x[perm])  # b's first value is the axis named first
    np.testing.assert_allclose(b.error, a.error[perm], rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(b.task_jacobian, a.task_jacobian[perm])


def test_toml_axes_order_is_kept(tmp_path):
    path = tmp_path / "zx.toml"
    path.write_text(VALID.replace('axes = "xz"', 'axes = "zx"'))
    cfg = load_config(path)
    assert cfg.task.position_axes == (2, 0)
    np.testing.assert_array_equal(cfg.impedance.inertia, [1.2, 2.0])  # z: 1.2 kg, x: 2.0 kg


@pytest.mark.parametrize("axes", ["xx", "zxz", "xyzx"])
def test_duplicate_axes_are_refused(axes):
    with pytest.raises(ConfigError, match="at most once"):
        TaskSpace.position(axes)


def _kinova():
    robot = load_robot("kinova")
    imp = TargetImpedance.from_frequency([2.0] * 3 + [0.05] * 3, 1.0, 0.4)
    return robot, ImpedanceController(robot, TaskSpace.pose(), imp)


@pytest.mark.parametrize(("how", "joint"), [
    ("times 10", "j2s6s200_joint_1"), ("off the circle by 1e-3", "j2s6s200_joint_4"),
    ("zero pair", "j2s6s200_joint_6")])
def test_continuous_joint_off_the_unit_circle_is_refused_naming_the_joint(how, joint):
    """Before: kinova q × 10 was accepted by reset and update (X_d 22 m away)."""
    robot, ctrl = _kinova()
    _, twin = _kinova()
    q, v, w = robot.q_home.copy(), np.zeros(6), np.zeros(6)
    bad = {"times 10": q * 10.0, "off the circle by 1e-3": q.copy(), "zero pair": q.copy()}[how]
    if how == "off the circle by 1e-3":
        bad[4:6] *= 1.001
    elif how == "zero pair":
        bad[7:9] = 0.0
    for c in (ctrl, twin):
        c.reset(q, v)
        c.update(q, v, w, 0.0)
    x_d = ctrl.x_d
    with pytest.raises(InvalidStateError, match=rf"q: joint '{joint}': \(cos θ, sin θ\) .* valid: "
                                                r"within 1e-06 of 1"):
        ctrl.reset(bad, v)
    np.testing.assert_array_equal(ctrl.x_d, x_d)
    with pytest.raises(InvalidStateError, match=rf"joint '{joint}'"):
        ctrl.update(bad, v, w, DT)
    _assert_twins(ctrl, twin, q, v, w)


def test_continuous_joint_pairs_with_float_noise_are_accepted(rng):
    robot, ctrl = _kinova()
    m = robot.model
    ctrl.reset(robot.q_home, np.zeros(6))
    for _ in range(20):
        q = pin.integrate(m, robot.q_home, rng.uniform(-0.5, 0.5, 6))
        ctrl.update(q, np.zeros(6), np.zeros(6), DT)
        ctrl.update(q.astype(np.float32).astype(np.float64), np.zeros(6), np.zeros(6), DT)
        theta = rng.uniform(-math.pi, math.pi)
        q2 = q.copy()
        q2[0:2] = math.cos(theta), math.sin(theta)  # an encoder's angle, as (cos, sin)
        ctrl.update(q2, np.zeros(6), np.zeros(6), DT)


@pytest.mark.parametrize("name", ["kinova", "artra3"])
def test_update_with_the_new_checks_retains_nothing(name):
    """The unit-circle check (kinova) and the gathered axes (artra3, "yxz") allocate nothing."""
    if name == "kinova":
        robot, ctrl = _kinova()
    else:
        robot = load_robot("artra3")
        imp = TargetImpedance.from_frequency([1.2, 2.0, 1.5], 1.0, 0.4)
        ctrl = ImpedanceController(robot, TaskSpace.position("yxz"), imp)
    q, v = robot.q_home.copy(), np.zeros(robot.nv)
    w = np.array([0.0, 0.0, -4.9, 0.0, 0.0, 0.0])
    ctrl.reset(q, v)
    for _ in range(500):
        ctrl.update(q, v, w, DT)
    tracemalloc.start()
    try:
        for _ in range(500):
            ctrl.update(q, v, w, DT)
        base, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        for _ in range(5000):
            ctrl.update(q, v, w, DT)
        now, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert now - base <= 0
    assert peak - base < 4096


@pytest.mark.parametrize("field,kw", [
    ("robot", {"robot": "artra2"}),
    ("task", {"task": ("x", "z")}),
    ("task", {"task": "xw"}),
    ("impedance", {"impedance": 2.0}),
    ("compensator", {"compensator": {"kp": 1.0}}),
    ("schedule", {"schedule": 1.0}),
    ("allocation", {"allocation": {"torque_limit": 10.0}}),
])
def test_a_wrong_type_of_argument_is_refused_naming_it(field, kw):
    args = {"robot": load_robot("artra2"), "task": "xz", "impedance": PAPER, **kw}
    with pytest.raises(ConfigError) as e:
        ImpedanceController(args.pop("robot"), args.pop("task"), args.pop("impedance"), **args)
    assert field in str(e.value)


def test_a_task_spec_string_is_the_task_space_it_names():
    robot = load_robot("artra2")
    ctrl = ImpedanceController(robot, "xz", PAPER)
    assert ctrl.task == TaskSpace.position("xz")


@pytest.mark.parametrize(("bad", "needle"), [
    (-1.0, ">= 0"), ([1.0, math.nan, 1.0], "finite"), ([1.0, 2.0], "one per joint"),
    (np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "symmetric"),
    (np.diag([1.0, -0.5, 1.0]), "positive semi-definite"),
    (np.full((3, 3), math.inf), "finite"), (np.eye(2), "(3, 3) matrix"),
])
def test_posture_stiffness_is_springs_or_a_symmetric_psd_matrix(bad, needle):
    """A (nv, nv) posture stiffness is accepted only symmetric and positive semi-definite (a
    negative spring pushes the arm away from its posture); the message names what is wrong."""
    robot = load_robot("artra3")
    with pytest.raises(InvalidGainError, match="posture_stiffness") as err:
        ImpedanceController(robot, TaskSpace.position("xz"), PAPER, posture_stiffness=bad)
    assert needle in str(err.value)
    ok = np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 0.0]])  # PSD, singular
    ctrl = ImpedanceController(robot, TaskSpace.position("xz"), PAPER, posture_stiffness=ok)
    np.testing.assert_array_equal(ctrl.posture_stiffness, ok)
