"""Property-based tests of the controller's API boundary (issue 7, part 1).

Two families of properties, over every registered arm:

* **valid inputs** — random configurations (inside the joint limits, exactly at them, and exactly
  singular ones: stretched elbows, aligned wrists), random velocities, wrenches, periods (with
  stalls longer than ``max_dt``) and gains drawn from their validated ranges: every torque is
  finite and within the torque limit, and the integral term stays within its anti-windup bound
  ``|K_i ∫e| ≤ integral_limit``;
* **garbage** — NaN, ±inf, huge values, wrong shapes, wrong dtypes, lists, None, strings... in
  every input of ``update``, ``reset``, ``set_target`` and the constructors: an
  :class:`controller.errors.ImpedanceError` subclass at the boundary, never a NaN torque, and a
  rejected ``update`` leaves the controller exactly as it was (a twin controller that never saw
  the garbage produces the same next torque).

Hypothesis runs derandomised (a fixed seed) with bounded example counts, so that CI is
reproducible and the file stays well under a minute.

Open gaps go in :data:`KNOWN_GAPS` (the random tests skip those (input, kind) pairs); gaps the
campaign found and that were fixed are in :data:`FIXED_GAPS`, each kept as a regression test.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from controller import (
    CompensatorGains,
    ImpedanceController,
    TargetImpedance,
    TaskSpace,
    load_robot,
    robot_names,
)
from controller.errors import ImpedanceError

SETTINGS = settings(derandomize=True, max_examples=60, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow])
SETTINGS_FEW = settings(derandomize=True, max_examples=25, deadline=None, database=None,
                        suppress_health_check=[HealthCheck.too_slow])

ARMS = robot_names()
_ROBOTS: dict[str, Any] = {}


def robot(name: str) -> Any:
    """Each URDF is loaded once per module."""
    if name not in _ROBOTS:
        _ROBOTS[name] = load_robot(name)
    return _ROBOTS[name]


def task_for(r: Any) -> TaskSpace:
    """The task of ``bench.common.make_controller``: pose for ≥ 6 joints, xz for 2, else xyz."""
    return TaskSpace.parse("pose" if r.nv >= 6 else ("xz" if r.nv == 2 else "xyz"))


def _task_sigma_min(r: Any, task: TaskSpace, q: np.ndarray) -> float:
    m = r.model
    d = m.createData()
    pin.computeJointJacobians(m, d, q)
    pin.updateFramePlacements(m, d)
    J = pin.getFrameJacobian(m, d, r.frame_id, pin.LOCAL_WORLD_ALIGNED)[task.rows]
    s = np.linalg.svd(J, compute_uv=False)
    return float(s[min(J.shape) - 1])


def singular_configurations(name: str) -> list[np.ndarray]:
    """Exactly singular configurations of an arm (σ_min of the task Jacobian < 1e-9).

    Candidates: the neutral configuration (every joint at zero: stretched arm, aligned wrist for
    the UR, Panda, xArm and ARTRA arms) and the home configuration with one joint zeroed (the
    elbow: workspace boundary; the UR's wrist 2: wrist singularity).
    """
    r = robot(name)
    m = r.model
    task = task_for(r)
    neutral = pin.neutral(m)
    cands = [neutral]
    dq_home = pin.difference(m, neutral, r.q_home)
    for j in range(m.nv):
        dq = dq_home.copy()
        dq[j] = 0.0
        cands.append(pin.integrate(m, neutral, dq))
    return [q for q in cands if _task_sigma_min(r, task, q) < 1e-9]


def joint_box(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Tangent-space box of joint angles [rad] from the URDF limits (±π where none)."""
    m = robot(name).model
    lo = np.full(m.nv, -math.pi)
    hi = np.full(m.nv, math.pi)
    for j in range(1, m.njoints):
        iq, iv = m.idx_qs[j], m.idx_vs[j]
        if m.nqs[j] == m.nvs[j] == 1:  # revolute/prismatic with a position in q
            a, b = m.lowerPositionLimit[iq], m.upperPositionLimit[iq]
            if math.isfinite(a) and math.isfinite(b) and b > a:
                lo[iv], hi[iv] = a, b
    return lo, hi


@st.composite
def configurations(draw: st.DrawFn, name: str) -> np.ndarray:
    """Random q: inside the limits, exactly at a limit, or exactly singular."""
    r = robot(name)
    m = r.model
    kind = draw(st.sampled_from(["inside", "at_limits", "singular", "home"]))
    lo, hi = joint_box(name)
    if kind == "singular":
        sing = singular_configurations(name)
        if sing:
            return sing[draw(st.integers(0, len(sing) - 1))].copy()
        kind = "inside"
    if kind == "home":
        return r.q_home.copy()
    u = np.array(draw(st.lists(st.floats(0.0, 1.0), min_size=m.nv, max_size=m.nv)))
    if kind == "at_limits":
        u = np.round(u)  # every joint at its lower or upper limit
    return pin.integrate(m, pin.neutral(m), lo + u * (hi - lo))


def vectors(n: int, bound: float) -> st.SearchStrategy[np.ndarray]:
    return st.lists(st.floats(-bound, bound), min_size=n, max_size=n).map(np.array)


@st.composite
def gains(draw: st.DrawFn, n: int) -> tuple[TargetImpedance, CompensatorGains]:
    """Target impedance and compensator gains from inside their validated ranges."""
    per_axis = draw(st.booleans())
    size = n if per_axis else 1
    pos = st.lists(st.floats(0.05, 20.0), min_size=size, max_size=size)  # [kg]
    freq = st.lists(st.floats(0.1, 5.0), min_size=size, max_size=size)  # [Hz]
    zeta = st.lists(st.floats(0.0, 2.0), min_size=size, max_size=size)
    f = np.array(draw(freq))
    z = np.array(draw(zeta))
    imp = TargetImpedance.from_frequency(draw(pos), f, z)
    # Error dynamics faster than the target (the only valid designs, SPEC §3).
    ratio = draw(st.floats(1.05, 5.0))
    zc = draw(st.floats(0.3, 1.5))
    zc = max(zc, float(np.max(z)) / ratio + 0.05)  # K_v = 2 ζ_c ω_c M_o − B_o ≥ 0
    comp = CompensatorGains.design(imp, frequency_hz=f * ratio, damping_ratio=zc,
                                   integral_ratio=draw(st.floats(0.05, 0.9)),
                                   integral_limit=draw(st.floats(0.5, 200.0)))  # [N]
    return imp, comp


def make(name: str, imp: TargetImpedance | None = None, comp: CompensatorGains | None = None,
         mode: str = "pid", **kw: Any) -> ImpedanceController:
    r = robot(name)
    task = task_for(r)
    if imp is None:
        inertia = [2.0] * task.n_position + [0.05] * (3 * task.orientation)
        imp = TargetImpedance.from_frequency(inertia, 1.0, 0.4)
    return ImpedanceController(r, task, imp, comp, mode=mode, **kw)


def assert_torque_ok(ctrl: ImpedanceController, tau: np.ndarray) -> None:
    assert tau.shape == (ctrl.model.nv,)
    assert np.all(np.isfinite(tau)), tau
    assert np.all(np.abs(tau) <= ctrl.torque_limit * (1 + 1e-12)), (tau, ctrl.torque_limit)


def assert_integral_bounded(ctrl: ImpedanceController) -> None:
    ki = ctrl.compensator_gains[2]
    limit = np.broadcast_to(np.asarray(ctrl.compensator.integral_limit, dtype=float), ki.shape)
    assert np.all(np.isfinite(ctrl.integral[ki > 0]))
    assert np.all(np.abs(ki * ctrl.integral) <= limit * (1 + 1e-9) + 1e-12)


# ---------------------------------------------------------------------------------------------
# valid inputs
# ---------------------------------------------------------------------------------------------
def test_every_arm_with_a_singular_candidate_is_exercised_at_an_exact_singularity():
    """The singular cases really are singular, on every arm whose neutral/zeroed-joint
    configurations reach one (all but so100, so101 and z1, whose zero angles are not aligned)."""
    with_singular = [n for n in ARMS if singular_configurations(n)]
    assert {"artra2", "artra3", "ur3", "ur5", "ur10", "panda", "xarm7", "kinova"} <= set(
        with_singular)


@pytest.mark.parametrize("name", ARMS)
@SETTINGS_FEW
@given(data=st.data())
def test_torque_finite_and_within_limit_and_integral_bounded(name, data):
    r = robot(name)
    task = task_for(r)
    imp, comp = data.draw(gains(task.dim), label="gains")
    mode = data.draw(st.sampled_from(["conventional", "pd", "pid"]), label="mode")
    damping = data.draw(st.floats(0.0, 5.0), label="joint_damping")  # [N·m·s/rad]
    ctrl = make(name, imp, comp, mode, joint_damping=damping)
    q0 = data.draw(configurations(name), label="q0")
    ctrl.reset(q0, np.zeros(r.nv))
    # A target somewhere else makes the errors large (saturation, anti-windup at work).
    if data.draw(st.booleans(), label="offset target"):
        ctrl.set_target(ctrl.x_d + data.draw(vectors(task.n_position, 0.5), label="dx_d"))
    n_cycles = data.draw(st.integers(1, 12), label="cycles")
    for k in range(n_cycles):
        q = data.draw(configurations(name), label=f"q{k}")
        v = data.draw(vectors(r.nv, 10.0), label=f"v{k}")  # [rad/s]
        f = data.draw(vectors(3, 500.0), label=f"f{k}")  # [N]
        m = data.draw(vectors(3, 50.0), label=f"m{k}")  # [N·m]
        dt = data.draw(st.sampled_from([0.0, 1e-4, 1e-3, 2e-3, 0.05, 0.5]), label=f"dt{k}")
        if k == 3 and mode != "pid":
            ctrl.set_mode("pid")  # a bumpless switch in the middle
        tau = ctrl.update(q, v, np.concatenate([f, m]), dt)
        assert_torque_ok(ctrl, tau)
        assert_integral_bounded(ctrl)


@pytest.mark.parametrize("name", ["artra2", "ur5", "panda"])
def test_integral_stays_bounded_while_held_against_a_wall_for_seconds(name):
    """A large constant force for 5 s at 1 kHz: |K_i ∫e| never exceeds the anti-windup bound."""
    r = robot(name)
    ctrl = make(name)
    ctrl.reset(r.q_home, np.zeros(r.nv))
    wrench = np.array([300.0, -200.0, 400.0, 0.0, 0.0, 0.0])  # [N]
    v = np.zeros(r.nv)
    for _ in range(5000):
        tau = ctrl.update(r.q_home, v, wrench, 1e-3)
        assert_integral_bounded(ctrl)
    assert_torque_ok(ctrl, tau)


def test_integral_term_bounded_after_switching_to_pid_while_saturated():
    r = robot("artra2")
    imp = TargetImpedance.from_frequency([1.2, 2.0], [1.2, 1.0], [0.2, 0.4])
    comp = CompensatorGains.design(imp, 2.0, 0.7, integral_limit=1.0)  # [N]
    ctrl = ImpedanceController(r, TaskSpace.position("xz"), imp, comp, mode="pd")
    z2, w = np.zeros(2), np.zeros(6)
    ctrl.reset(r.q_home, z2)
    ctrl.set_target(ctrl.x_d + np.array([0.0, 0.05]))  # 5 cm held error for 2 s in PD
    for _ in range(2000):
        ctrl.update(r.q_home, z2, w, 1e-3)
    ctrl.set_target(ctrl.x_d + np.array([0.0, 2.0]))  # saturate the output
    ctrl.update(r.q_home, z2, w, 1e-3)
    assert ctrl.saturated
    ctrl.set_mode("pid")
    for _ in range(300):  # the bumpless ramp completes (switch_time 0.2 s)
        ctrl.update(r.q_home, z2, w, 1e-3)
    assert_integral_bounded(ctrl)  # observed: |K_i ∫e| = 101 N against a 1 N bound


# ---------------------------------------------------------------------------------------------
# garbage
# ---------------------------------------------------------------------------------------------
#: Kinds of garbage, each a function of the valid value it corrupts.
GARBAGE: dict[str, Callable[[np.ndarray, Any], Any]] = {
    "nan": lambda x, d: _poke(x, d, math.nan),
    "inf": lambda x, d: _poke(x, d, math.inf),
    "-inf": lambda x, d: _poke(x, d, -math.inf),
    "overflow": lambda x, d: np.full(x.shape, 1e300),  # finite, but its square overflows
    "huge": lambda x, d: _poke(x, d, 1e30),  # finite, absurd, squares fine
    "longer": lambda x, d: np.append(x, 0.0),
    "shorter": lambda x, d: x[:-1].copy(),
    "two_d": lambda x, d: x.reshape(1, -1).copy(),
    "empty": lambda x, d: np.zeros(0),
    "scalar": lambda x, d: 1.0,
    "float32": lambda x, d: x.astype(np.float32),
    "int64": lambda x, d: np.round(x).astype(np.int64),
    "complex": lambda x, d: x.astype(complex),
    "bool": lambda x, d: x > 0,
    "object": lambda x, d: x.astype(object),
    "list": lambda x, d: x.tolist(),
    "list_nan": lambda x, d: [math.nan] + x.tolist()[1:],
    "none": lambda x, d: None,
    "string": lambda x, d: "1.0",
    "dict": lambda x, d: {"x": 1.0},
    "ragged": lambda x, d: [x.tolist(), [1.0]],
}


def _poke(x: np.ndarray, draw: Any, value: float) -> np.ndarray:
    y = np.array(x, dtype=float).copy()
    i = draw(st.integers(0, max(0, y.size - 1)))
    y.flat[i] = value
    return y


#: Kinds a method may accept (converting them) instead of raising; any other kind must raise.
#: ``update`` is the real-time path and takes float64 arrays only; ``reset`` and
#: ``set_target`` run outside it and accept array-likes.
MAY_ACCEPT = {
    "update": {"huge"},
    "reset": {"huge", "overflow", "float32", "int64", "bool", "object", "list"},
    "set_target": {"huge", "overflow", "float32", "int64", "bool", "object", "list"},
}

#: (where, kind) pairs that currently raise a bare TypeError/ValueError/AttributeError, or
#: accept nonsense, in code this file's author does not own (reported in issue 7's note).
KNOWN_GAPS: dict[tuple[str, str], str] = {
    # (where, kind): reason. Empty: every gap found by the campaign has been fixed.
}

_STRING_LIKE = {"string", "dict", "ragged"}


def _gap(where: str, kind: str) -> bool:
    return (where, kind) in KNOWN_GAPS


def _valid_inputs(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r = robot(name)
    return r.q_home.copy(), np.full(r.nv, 0.1), np.array([1.0, -2.0, 3.0, 0.1, 0.2, -0.1])


@pytest.mark.parametrize("name", ARMS)
@SETTINGS
@given(data=st.data())
def test_garbage_in_update_is_refused_and_leaves_the_controller_untouched(name, data):
    ctrl, twin = make(name), make(name)
    q, v, w = _valid_inputs(name)
    for c in (ctrl, twin):
        c.reset(q, v)
        c.update(q, v, w, 1e-3)
    field = data.draw(st.sampled_from(["q", "v", "wrench", "dt"]), label="field")
    if field == "dt":
        kind = data.draw(st.sampled_from(
            ["nan", "inf", "-inf", "negative", "huge", "none", "string", "list", "array1",
             "float32", "int"]), label="kind")
        assume(not _gap("update.dt", kind))
        bad: Any = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf, "negative": -1e-3,
                    "huge": 1e30, "none": None, "string": "0.001", "list": [1e-3],
                    "array1": np.array([1e-3]), "float32": np.float32(1e-3), "int": 0}[kind]
        args: list[Any] = [q, v, w, bad]
        accept = kind in ("huge", "float32", "int")
    else:
        kind = data.draw(st.sampled_from(sorted(GARBAGE)), label="kind")
        i = ["q", "v", "wrench"].index(field)
        args = [q, v, w, 1e-3]
        args[i] = GARBAGE[kind](args[i], data.draw)
        accept = kind in MAY_ACCEPT["update"]
    try:
        tau = ctrl.update(*args)
    except ImpedanceError as exc:
        assert field in str(exc) or field == "dt" or "q, v, wrench" in str(exc), str(exc)
        # Nothing was updated: the next valid cycle equals the twin's.
        np.testing.assert_array_equal(ctrl.update(q, v, w, 1e-3), twin.update(q, v, w, 1e-3))
        return
    assert accept, f"{field} = {kind} garbage was accepted"
    assert_torque_ok(ctrl, tau)


@pytest.mark.parametrize("name", ["artra2", "artra3", "ur5", "panda", "kinova"])
@SETTINGS_FEW
@given(data=st.data())
def test_garbage_in_reset_is_refused_before_anything_changes(name, data):
    ctrl = make(name)
    q, v, w = _valid_inputs(name)
    ctrl.reset(q, v)
    tau_before = ctrl.update(q, v, w, 1e-3).copy()
    field = data.draw(st.sampled_from(["q", "v"]), label="field")
    kind = data.draw(st.sampled_from(sorted(GARBAGE)), label="kind")
    assume(not _gap("reset", kind))
    assume(not (field == "v" and kind == "none"))  # v=None means "at rest": valid
    args: list[Any] = [q, v]
    i = ["q", "v"].index(field)
    args[i] = GARBAGE[kind](args[i], data.draw)
    try:
        ctrl.reset(*args)
    except ImpedanceError as exc:
        assert field in str(exc)
        ctrl2 = make(name)
        ctrl2.reset(q, v)
        ctrl2.update(q, v, w, 1e-3)
        np.testing.assert_array_equal(ctrl.update(q, v, w, 1e-3), ctrl2.update(q, v, w, 1e-3))
        return
    assert kind in MAY_ACCEPT["reset"], f"reset accepted {field} = {kind}"
    assert_torque_ok(ctrl, ctrl.update(q, v, w, 1e-3))
    del tau_before


@pytest.mark.parametrize("name", ["artra2", "artra3", "ur5", "panda"])
@SETTINGS_FEW
@given(data=st.data())
def test_garbage_in_set_target_is_refused(name, data):
    r = robot(name)
    ctrl = make(name)
    q, v, w = _valid_inputs(name)
    ctrl.reset(q, v)
    n, npos = ctrl.task.dim, ctrl.task.n_position
    field = data.draw(st.sampled_from(["x_d", "xd_d", "xdd_d"] + (["R_d"] * ctrl.task.orientation)),
                      label="field")
    kind = data.draw(st.sampled_from(sorted(GARBAGE)), label="kind")
    assume(not _gap("set_target", kind))
    assume(not (field != "x_d" and kind == "none"))  # None means zero velocity/acceleration
    valid: dict[str, Any] = {"x_d": ctrl.x_d, "xd_d": np.zeros(n), "xdd_d": np.zeros(n)}
    if field == "R_d":
        assume(not _gap("set_target.R_d", kind))
        valid["R_d"] = GARBAGE[kind](np.eye(3), data.draw)
    else:
        valid[field] = GARBAGE[kind](valid[field], data.draw)
    try:
        ctrl.set_target(**valid)
    except ImpedanceError as exc:
        assert field in str(exc)
        return
    assert kind in MAY_ACCEPT["set_target"], f"set_target accepted {field} = {kind}"
    assert_torque_ok(ctrl, ctrl.update(q, v, w, 1e-3))
    del r, npos


_NUMERIC_BAD = ["nan", "inf", "-inf", "longer", "two_d", "negative", "none",
                "string", "dict", "ragged", "empty", "complex"]


def _bad_gain(kind: str, n: int = 2) -> Any:
    base = np.full(n, 1.5)
    if kind == "negative":
        return -base
    if kind == "complex":
        return base + 1j
    return GARBAGE[kind](base, lambda s: 0)


@SETTINGS
@given(kind=st.sampled_from(_NUMERIC_BAD), which=st.integers(0, 2),
       how=st.sampled_from(["direct", "from_frequency"]))
def test_garbage_in_target_impedance_is_refused(kind, which, how):
    assume(not _gap("TargetImpedance", kind))
    args: list[Any] = [np.array([1.2, 2.0]), np.array([1.0, 1.0]), np.array([0.4, 0.4])]
    args[which] = _bad_gain(kind)
    ctor = TargetImpedance if how == "direct" else TargetImpedance.from_frequency
    with pytest.raises(ImpedanceError):
        ctor(*args)


@SETTINGS
@given(kind=st.sampled_from(_NUMERIC_BAD), which=st.sampled_from(
    ["kp", "kv", "ki", "kp_pid", "kv_pid", "integral_limit"]))
def test_garbage_in_compensator_gains_is_refused(kind, which):
    assume(not _gap("CompensatorGains", kind))
    assume(not (kind == "none" and which in ("kp_pid", "kv_pid")))  # None: same as kp / kv
    kw: dict[str, Any] = {"kp": [200.0, 200.0], "kv": [20.0, 20.0], "ki": [100.0, 100.0]}
    kw[which] = _bad_gain(kind)
    with pytest.raises(ImpedanceError):
        CompensatorGains(**kw)


@SETTINGS
@given(kind=st.sampled_from(_NUMERIC_BAD + ["slow"]),
       which=st.sampled_from(["frequency_hz", "damping_ratio", "integral_ratio",
                              "integral_limit"]))
def test_garbage_in_compensator_design_is_refused(kind, which):
    imp = TargetImpedance.from_frequency([1.2, 2.0], [1.2, 1.0], [0.2, 0.4])
    if which == "integral_ratio":
        assume(not _gap("design.integral_ratio", kind))
        bad: Any = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf, "negative": -0.1,
                    "none": None, "string": "0.2", "slow": 1.5}.get(kind, [0.2])
        if bad == [0.2]:
            assume(not _gap("design.integral_ratio", "list"))
    elif kind == "slow":
        bad = 0.5 if which == "frequency_hz" else 0.0  # slower than the target / zero ζ_c
    else:
        assume(not _gap("CompensatorGains", kind))
        bad = _bad_gain(kind)
    if which == "integral_limit" and kind == "slow":
        bad = 0.0
    with pytest.raises(ImpedanceError):
        CompensatorGains.design(imp, **{which: bad})


@pytest.mark.parametrize("name", ["artra2", "ur5"])
@SETTINGS
@given(kind=st.sampled_from(["nan", "inf", "-inf", "negative", "zero", "none", "string", "list",
                             "longer", "ragged", "dict"]),
       which=st.sampled_from(["acceleration_filter_hz", "switch_time", "max_dt",
                              "joint_damping", "torque_limit", "mode"]))
def test_garbage_in_controller_constructor_is_refused(name, kind, which):
    nv = robot(name).nv
    scalar = which in ("acceleration_filter_hz", "switch_time", "max_dt")
    if which == "mode":
        bad: Any = {"none": None, "string": "PID!", "list": ["pid"], "dict": {"pid": 1}}.get(
            kind, "stiff")
    elif scalar:
        assume(not _gap("ImpedanceController.scalar", kind))
        bad = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf, "negative": -1.0,
               "zero": 0.0, "none": None, "string": "1", "list": [1.0]}.get(kind, math.nan)
    else:
        assume(not _gap("ImpedanceController.vector", kind))
        base = np.full(nv, 10.0)
        if (kind == "zero" and which == "joint_damping") or (kind == "none"
                                                              and which == "torque_limit"):
            return  # valid: zero joint damping is the paper's law; None is the URDF's limit
        if kind in ("negative", "zero", "list"):
            bad = {"negative": -base, "zero": 0.0 * base, "list": [math.nan] * nv}[kind]
        else:
            bad = GARBAGE[kind](base, lambda s: 0)
    kw = {"mode": bad} if which == "mode" else {which: bad}
    with pytest.raises(ImpedanceError):
        make(name, **kw)


@SETTINGS_FEW
@given(spec=st.one_of(st.text(max_size=5), st.sampled_from(["xx", "xyzw", "", "q", "pose7"])))
def test_task_space_refuses_unknown_axes(spec):
    s = spec.lower()
    if s in ("pose", "6d", "6") or (s and len(set(s)) == len(s) and set(s) <= set("xyz")):
        return  # a valid task
    with pytest.raises(ImpedanceError):
        TaskSpace.parse(spec)


@pytest.mark.parametrize("field", ["v", "wrench"])
def test_one_absurd_finite_sample_does_not_poison_the_next_cycles(field):
    name = "ur5"
    q, v, w = _valid_inputs(name)
    ctrl, twin = make(name), make(name)
    for c in (ctrl, twin):
        c.reset(q, v)
        c.update(q, v, w, 1e-3)
    bad = [q, v, w]
    i = ["q", "v", "wrench"].index(field)
    bad[i] = np.full_like(bad[i], 1e30)  # [rad/s] or [N]: finite, accepted today
    try:
        ctrl.update(bad[0], bad[1], bad[2], 1e-3)
    except ImpedanceError:
        return  # refusing it at the boundary is the other acceptable answer
    for _ in range(100):  # 0.1 s of sane samples
        tau, tau_twin = ctrl.update(q, v, w, 1e-3), twin.update(q, v, w, 1e-3)
    np.testing.assert_allclose(tau, tau_twin, atol=1.0)  # [N·m]


# ---------------------------------------------------------------------------------------------
# gaps this campaign found and that were fixed: one regression test each
# ---------------------------------------------------------------------------------------------
FIXED_GAPS: dict[tuple[str, str], str] = {
    # Found by this campaign and fixed; each stays as a regression test (what it used to do).
    ("update.dt", "none"): "math.isfinite(None) raises TypeError in ImpedanceController._check",
    ("update.dt", "string"): "TypeError from math.isfinite in ImpedanceController._check",
    ("update.dt", "list"): "TypeError from math.isfinite in ImpedanceController._check",
    ("update.dt", "array1"): "TypeError from math.isfinite on a 1-element array",
    ("set_target.R_d", "complex"): "imaginary part silently discarded (ComplexWarning)",
    ("set_target", "complex"): "imaginary part silently discarded by _coerce (ComplexWarning)",
    ("reset", "complex"): "imaginary part silently discarded by _coerce (ComplexWarning)",
    ("set_target.R_d", "ragged"): "np.asarray(R_d, float) raises ValueError in set_target",
    ("set_target.R_d", "list_nan"): "a ragged nested list: ValueError in set_target",
    ("set_target.R_d", "dict"): "np.asarray(R_d, float) raises TypeError in set_target",
    ("set_target.atomic", "xd_d"): "set_target writes x_d before validating xd_d/xdd_d",
    ("TargetImpedance", "string"): "np.asarray('1.0x', float) ValueError in gains._axes",
    ("TargetImpedance", "ragged"): "inhomogeneous-shape ValueError in gains._broadcast",
    ("TargetImpedance", "dict"): "float() TypeError in gains._broadcast",
    ("TargetImpedance", "empty"): "an impedance with 0 axes is accepted",
    ("TargetImpedance", "complex"): "imaginary part silently discarded in gains._axes",
    ("CompensatorGains", "string"): "ValueError in gains._broadcast",
    ("CompensatorGains", "ragged"): "ValueError in gains._broadcast",
    ("CompensatorGains", "dict"): "TypeError in gains._broadcast",
    ("CompensatorGains", "empty"): "gains with 0 axes are accepted",
    ("CompensatorGains", "complex"): "imaginary part silently discarded in gains._axes",
    ("design.integral_ratio", "none"): "TypeError: '<' between float and NoneType",
    ("design.integral_ratio", "string"): "TypeError: '<' between float and str",
    ("design.integral_ratio", "list"): "TypeError: '<' between float and list",
    ("ImpedanceController.scalar", "none"): "math.isfinite(None) TypeError in __init__",
    ("ImpedanceController.scalar", "string"): "math.isfinite(str) TypeError in __init__",
    ("ImpedanceController.scalar", "list"): "math.isfinite(list) TypeError in __init__",
    ("ImpedanceController.vector", "string"): "np.asarray(str, float) ValueError in __init__",
    ("ImpedanceController.vector", "ragged"): "ValueError in __init__",
    ("ImpedanceController.vector", "dict"): "TypeError in __init__",
    ("ImpedanceController.vector", "longer"): "np.broadcast_to ValueError in __init__",
    ("TaskSpace.position", "none"): "AttributeError: None.lower()",
    ("TaskSpace.position", "number"): "AttributeError: float.lower()",
}


@pytest.mark.parametrize(("where", "kind"), sorted(FIXED_GAPS))
def test_former_gap_is_refused_clearly(where, kind):
    with pytest.raises(ImpedanceError):
        _exercise_gap(where, kind)


def _exercise_gap(where: str, kind: str) -> None:
    """Run the input of a former gap; raises an ImpedanceError now that it is fixed."""
    name = "ur5"
    q, v, w = _valid_inputs(name)
    if where in ("reset", "set_target"):
        ctrl = make(name)
        ctrl.reset(q, v)
        if where == "reset":
            ctrl.reset(q.astype(complex) + 1j, v)
        else:
            ctrl.set_target(ctrl.x_d + 1j)
    elif where == "update.dt":
        ctrl = make(name)
        ctrl.reset(q, v)
        bad = {"none": None, "string": "0.001", "list": [1e-3], "array1": np.array([1e-3])}[kind]
        ctrl.update(q, v, w, bad)
    elif where == "set_target.R_d":
        ctrl = make(name)
        ctrl.reset(q, v)
        ctrl.set_target(ctrl.x_d, R_d=GARBAGE[kind](np.eye(3), lambda s: 0))
    elif where == "set_target.atomic":
        ctrl = make(name)
        ctrl.reset(q, v)
        x0 = ctrl.x_d
        with pytest.raises(ImpedanceError):
            ctrl.set_target(x0 + 0.1, xd_d=np.full(6, math.nan))
        np.testing.assert_array_equal(ctrl.x_d, x0)  # nothing half-applied
        raise ImpedanceError("ok")  # reached only once the gap is fixed
    elif where in ("TargetImpedance", "CompensatorGains"):
        bad = _bad_gain(kind)
        if where == "TargetImpedance":
            TargetImpedance(bad, bad if kind == "empty" else 1.0, 1.0)
        else:
            CompensatorGains(bad, bad if kind == "empty" else 1.0, bad if kind == "empty" else 1.0)
    elif where == "design.integral_ratio":
        imp = TargetImpedance.from_frequency([1.2, 2.0], [1.2, 1.0], [0.2, 0.4])
        CompensatorGains.design(imp, integral_ratio={"none": None, "string": "0.2",
                                                     "list": [0.2]}[kind])
    elif where == "ImpedanceController.scalar":
        make(name, max_dt={"none": None, "string": "0.02", "list": [0.02]}[kind])
    elif where == "ImpedanceController.vector":
        make(name, torque_limit=GARBAGE[kind](np.full(robot(name).nv, 10.0), lambda s: 0))
    elif where == "TaskSpace.position":
        TaskSpace.position(None if kind == "none" else 1.0)  # type: ignore[arg-type]
    else:  # pragma: no cover
        raise AssertionError(where)
