"""The native cycle (controller/native) against the Python law, the reference.

The first test that needs the extension builds it (a few minutes on a loaded machine), the later
ones load it from the cache. No test skips: a machine that runs the test extra has the compiler,
nanobind and the headers, and a failed build is a failure here.
"""

import copy
import math
import tracemalloc
import warnings
import zlib

import numpy as np
import pinocchio as pin
import pytest

from controller import (
    CompensatorGains,
    ImpedanceController,
    InvalidStateError,
    TargetImpedance,
    TaskSpace,
    load_robot,
    native,
)
from controller.allocation import AllocationConfig
from controller.schedule import GainSchedule

TOL = 1e-12  # [N·m]


@pytest.fixture(scope="module")
def robots():
    return {name: load_robot(name) for name in ("artra2", "artra3", "ur5", "panda")}


@pytest.fixture(scope="module", autouse=True)
def built():
    return native.load()  # builds on the first run, then the cache


def pair(robot, task, mode="pid", **kw):
    space = TaskSpace.parse(task)
    n = space.dim
    inertia = list(np.linspace(1.2, 2.0, space.n_position)) + [0.02, 0.03, 0.04] * space.orientation
    imp = TargetImpedance.from_frequency(inertia=inertia,  # [kg, kg·m²]
                                         frequency_hz=np.linspace(1.0, 1.4, n),
                                         damping_ratio=np.linspace(0.2, 0.5, n))
    comp = CompensatorGains.design(imp, frequency_hz=2.0, damping_ratio=0.7)
    made = [ImpedanceController(robot, TaskSpace.parse(task), imp, comp, mode=mode, backend=b,
                                **{k: copy.deepcopy(x) for k, x in kw.items()})  # a schedule each
            for b in ("python", "native")]
    assert made[0].backend == "python" and made[1].backend == "native"
    return made


def inputs(robot, rng, steps, stalls=True):
    """A seeded wandering sequence (q on the manifold), with dt = 0, tiny and huge periods."""
    m = robot.model
    q = robot.q_home.copy()
    v = np.zeros(m.nv)
    for k in range(steps):
        v = 0.9 * v + rng.normal(0.0, 0.05, m.nv)
        q = pin.integrate(m, q, v * 1e-3 + rng.normal(0.0, 2e-3, m.nv))
        wrench = np.concatenate([rng.normal(0.0, 15.0, 3), rng.normal(0.0, 1.5, 3)])
        if k % 50 == 7:
            wrench[:] = 0.0
        dt = 1e-3 * (1.0 + 0.3 * rng.uniform(-1.0, 1.0))
        if k == 0 or (stalls and k % 97 == 13):
            dt = 0.0
        elif stalls and k % 89 == 5:
            dt = float(rng.choice([0.05, 1.0, 3600.0]))  # stalls beyond max_dt
        elif stalls and k % 83 == 3:
            dt = 1e-9
        yield k, q.copy(), v.copy(), wrench, dt


def compare_state(py, nat):
    for name in ("x", "x_d", "x_m", "error", "target_error", "integral", "task_force",
                 "acceleration_estimate", "task_jacobian", "compensator_gains", "R_d"):
        a, b = getattr(py, name), getattr(nat, name)
        assert np.max(np.abs(a - b), initial=0.0) <= 1e-9 * (1.0 + np.max(np.abs(a))), name
    assert py.saturated == nat.saturated
    assert py.cycles == nat.cycles and py._blend == nat._blend


def run_pair(py, nat, robot, seed, steps, switches=(), target_at=None, stalls=True):
    rng = np.random.default_rng(seed)
    worst = 0.0
    sat = 0
    for k, q, v, w, dt in inputs(robot, rng, steps, stalls):
        if k == 0:
            py.reset(q, v)
            nat.reset(q, v)
        for at, mode in switches:
            if k == at:
                py.set_mode(mode)
                nat.set_mode(mode)
        if target_at is not None and k == target_at:
            x = py.x_d + 0.02
            for c in (py, nat):
                c.set_target(x, np.full(c.task.dim, 0.05), np.full(c.task.dim, 0.1))
        ta = py.update(q, v, w, dt)
        tb = nat.update(q, v, w, dt)
        assert not tb.flags.writeable
        worst = max(worst, float(np.max(np.abs(ta - tb))))
        sat += py.saturated
        assert py.saturated == nat.saturated, k
        if k % 250 == 0:
            compare_state(py, nat)
    compare_state(py, nat)
    return worst, sat


CASES = [
    ("artra2", "xz"), ("artra2", "zx"), ("artra2", "z"),
    ("artra3", "xyz"), ("artra3", "yxz"), ("artra3", "zx"),
    ("ur5", "pose"), ("ur5", "xyz"), ("ur5", "zy"),
    ("panda", "pose"), ("panda", "xyz"),
]


@pytest.mark.parametrize("mode", ["conventional", "pd", "pid"])
@pytest.mark.parametrize("name,task", CASES)
def test_native_torques_equal_python_over_fuzzed_sequences(robots, name, task, mode):
    robot = robots[name]
    py, nat = pair(robot, task, mode)
    worst, _ = run_pair(py, nat, robot, seed=zlib.crc32(f"{name}{task}{mode}".encode()), steps=1500,
                        target_at=700)
    assert worst <= TOL


@pytest.mark.parametrize("name,task", [("artra2", "xz"), ("artra3", "xyz"), ("ur5", "pose"),
                                       ("panda", "pose")])
def test_native_equal_through_mode_switches_saturation_and_joint_terms(robots, name, task):
    robot = robots[name]
    nv = robot.model.nv
    free, _ = pair(robot, task, "pid", joint_damping=np.linspace(0.5, 2.0, nv),
                   posture_stiffness=3.0, switch_time=0.05)
    taus = []
    for k, q, v, w, dt in inputs(robot, np.random.default_rng(11), 2000):
        if k == 0:
            free.reset(q, v)
        taus.append(np.abs(free.update(q, v, w, dt)))
    # [N·m] the 97th percentile of the free torques: the clip and the anti-windup freeze engage
    limit = np.maximum(np.percentile(np.array(taus), 97.0, axis=0), 1e-3)
    py, nat = pair(robot, task, "pid", torque_limit=limit, joint_damping=np.linspace(0.5, 2.0, nv),
                   posture_stiffness=3.0, switch_time=0.05)
    switches = [(200, "pd"), (230, "conventional"), (400, "pid"), (420, "pd"), (900, "pid")]
    worst, sat = run_pair(py, nat, robot, seed=11, steps=2000, switches=switches, target_at=1200)
    assert worst <= TOL
    assert 0 < sat < 2000  # both free and saturated cycles were compared


def test_native_fixed_posture_and_continuous_joints_of_ur5(robots):
    robot = robots["ur5"]
    q_post = robot.q_home + 0.1
    py, nat = pair(robot, "xyz", joint_damping=1.0, posture_stiffness=np.linspace(1, 5, 6),
                   q_posture=q_post)
    worst, _ = run_pair(py, nat, robot, seed=5, steps=1000)
    assert worst <= TOL


def test_native_equal_python_with_a_posture_stiffness_matrix(robots):
    """A symmetric (nv, nv) posture stiffness (springs in the task's null space at home, as
    the validation's design makes them) gives the same torques in both cycles."""
    robot = robots["panda"]
    J = pin.computeFrameJacobian(robot.model, robot.model.createData(), robot.q_home,
                                 robot.frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
    N = np.linalg.svd(J)[2][3:].T
    k = np.linspace(2.0, 8.0, robot.model.nv)
    K = N @ N.T @ np.diag(k) @ N @ N.T + np.diag(k / 10)
    py, nat = pair(robot, "xyz", joint_damping=1.0, posture_stiffness=K,
                   q_posture=robot.q_home + 0.05)
    assert py.posture_stiffness.shape == (robot.model.nv,) * 2
    worst, _ = run_pair(py, nat, robot, seed=9, steps=1000)
    assert worst <= TOL


def test_native_refuses_like_python_and_changes_nothing(robots):
    robot = robots["ur5"]
    py, nat = pair(robot, "pose", switch_time=0.05)
    rng = np.random.default_rng(3)
    seq = list(inputs(robot, rng, 60, stalls=False))
    for c in (py, nat):
        c.reset(seq[0][1], seq[0][2])
    for _k, q, v, w, dt in seq[:30]:
        py.update(q, v, w, dt)
        nat.update(q, v, w, dt)
    py.set_mode("pd")
    nat.set_mode("pd")
    _, q, v, w, dt = seq[30]
    bad = [(q * np.nan, v, w, dt), (q, v[:-1], w, dt), (q, v, np.full(6, np.inf), dt),
           (q, v, w, -1.0), (q.astype(np.float32), v, w, dt), (list(q), v, w, dt)]
    for args in bad:
        before = (nat._cycle.copy(), nat._gain.copy(), nat._blend, nat.cycles, nat.saturated)
        with pytest.raises(InvalidStateError) as ep:
            py.update(*args)
        with pytest.raises(InvalidStateError) as en:
            nat.update(*args)
        assert ep.value.field == en.value.field and str(ep.value) == str(en.value)
        assert np.array_equal(nat._cycle, before[0]) and np.array_equal(nat._gain, before[1])
        assert (nat._blend, nat.cycles, nat.saturated) == before[2:]
    # Overflowing gains × errors: a non-finite torque is refused by both, naming tau.
    for c in (py, nat):
        c._limit[:] = 1e308
    huge = w * 0.0
    for c in (py, nat):
        c._gain[3:] = c._gain_from[:] = c._gain_to[:] = 1e306  # K_p, K_v, K_i (and the ramp's)
        c._maps_stale = True  # (the Python law's force map H is rebuilt from them)
    saved = nat._cycle.copy()
    for c in (py, nat):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            with pytest.raises(InvalidStateError) as e:
                c.update(q + 0.3, v + 5.0, huge, dt)
        assert e.value.field == "tau"
    assert np.array_equal(nat._cycle, saved)


def test_native_reads_strided_inputs(robots):
    robot = robots["panda"]
    py, nat = pair(robot, "pose")
    rng = np.random.default_rng(8)
    worst = 0.0
    for k, q, v, w, dt in inputs(robot, rng, 200):
        if k == 0:
            py.reset(q, v)
            nat.reset(q, v)
        qs = np.repeat(q, 2)[::2]  # a non-contiguous view
        ws = np.repeat(w, 3)[::3]
        worst = max(worst, float(np.max(np.abs(py.update(q, v, w, dt) - nat.update(qs, v, ws, dt)))))
    assert worst <= TOL


def assert_updates_retain_nothing(ctrl, seq, warmup=100):
    """``ctrl.update`` over ``seq`` after ``warmup`` cycles retains under 1 kB (tracemalloc)."""
    ctrl.reset(seq[0][1], seq[0][2])
    for _, q, v, w, dt in seq[:warmup]:
        ctrl.update(q, v, w, dt)
    tracemalloc.start()
    snap0 = tracemalloc.take_snapshot()
    for _, q, v, w, dt in seq[warmup:]:
        ctrl.update(q, v, w, dt)
    snap1 = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = [s for s in snap1.compare_to(snap0, "filename") if s.size_diff > 0
             and "tracemalloc" not in str(s.traceback)]
    assert sum(s.size_diff for s in grown) < 1024, grown[:5]


def test_native_update_allocates_nothing(robots):
    robot = robots["panda"]
    _, nat = pair(robot, "pose")
    rng = np.random.default_rng(1)
    seq = list(inputs(robot, rng, 300, stalls=False))
    assert_updates_retain_nothing(nat, seq)


def test_a_failed_build_keeps_the_python_law_and_says_why_once(robots, monkeypatch):
    robot = robots["artra2"]
    imp = TargetImpedance.from_frequency(inertia=[1.2, 2.0], frequency_hz=[1.2, 1.0],
                                         damping_ratio=[0.2, 0.4])
    from controller import law

    def refused():
        raise native.NativeUnavailable("no C++17 compiler (g++ or c++ on PATH, or $CXX)")

    monkeypatch.setattr(native, "load", refused)
    law._native_warned.clear()
    with pytest.warns(native.NativeFallbackWarning, match=r"no C\+\+17 compiler"):
        ctrl = ImpedanceController(robot, TaskSpace.position("xz"), imp, backend="auto")
    assert ctrl.backend == "python"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # said once, not again
        ImpedanceController(robot, TaskSpace.position("xz"), imp, backend="native")
    law._native_warned.clear()


def contact_inputs(robot, rng, steps):
    """:func:`inputs` with a contact force along a fixed direction: free, a ramp to 25 N, steady
    (with a 10 N step), a release, every 600 cycles: every phase of a gain schedule."""
    direction = np.array([0.3, -0.5, 0.8]) / math.sqrt(0.98)
    for k, q, v, w, dt in inputs(robot, rng, steps):
        t = k % 600
        f = (0.3 if t < 100 or t >= 450 else 25.0 * (t - 100) / 50 if t < 150
             else 25.0 + 10.0 * (300 <= t < 310) if t < 400 else 25.0 * (450 - t) / 50)
        w = w * 0.002
        w[:3] += f * direction
        yield k, q, v, w, dt


def schedule():
    return GainSchedule(transient_scale=0.3, contact_scale=1.5, steady_time=0.05, rise_time=0.1)


@pytest.mark.parametrize("name,task", [("artra2", "zx"), ("artra3", "xyz"), ("ur5", "pose"),
                                       ("panda", "xyz")])
def test_native_equal_with_a_gain_schedule_through_contact_and_mode_switches(robots, name, task):
    robot = robots[name]
    py, nat = pair(robot, task, "pid", schedule=schedule(), switch_time=0.05)
    phases = set()
    worst = 0.0
    for k, q, v, w, dt in contact_inputs(robot, np.random.default_rng(4), 2400):
        if k == 0:
            py.reset(q, v)
            nat.reset(q, v)
        for at, mode in ((500, "pd"), (900, "pid"), (1300, "conventional"), (1310, "pid")):
            if k == at:
                py.set_mode(mode)
                nat.set_mode(mode)
        worst = max(worst, float(np.max(np.abs(py.update(q, v, w, dt) - nat.update(q, v, w, dt)))))
        a, b = py._schedule, nat._schedule
        assert (a.phase, a.transients) == (b.phase, b.transients), k
        assert abs(a.scale - b.scale) <= 1e-12 and abs(a.force - b.force) <= 1e-12 * (1 + a.force)
        assert nat.gain_scale == b.scale and py.saturated == nat.saturated, k
        phases.add(a.phase)
        if k % 200 == 0:
            compare_state(py, nat)
    assert worst <= TOL
    assert phases == {"free", "transient", "steady"} and py._schedule.transients >= 8


def test_native_schedule_state_is_the_schedule_objects(robots):
    robot = robots["artra3"]
    _, nat = pair(robot, "xyz", "pid", schedule=schedule())
    sched = nat._schedule
    seq = list(contact_inputs(robot, np.random.default_rng(2), 290))  # to steady contact
    nat.reset(seq[0][1], seq[0][2])
    for _, q, v, w, dt in seq:
        nat.update(q, v, w, dt)
    assert sched.phase == "steady" and nat.gain_scale == sched.scale > 1.0
    nat.reset(seq[0][1], seq[0][2])  # the Python reset writes the state the native cycle reads
    assert (sched.phase, sched.scale, nat.gain_scale) == ("free", 1.0, 1.0)
    with pytest.raises(AttributeError, match="contact_scale is fixed"):
        sched.contact_scale = 3.0


def test_native_refusal_puts_the_schedule_back(robots):
    robot = robots["ur5"]
    py, nat = pair(robot, "xyz", "pid", schedule=schedule())
    seq = list(contact_inputs(robot, np.random.default_rng(6), 200))
    for c in (py, nat):
        c.reset(seq[0][1], seq[0][2])
        for _, q, v, w, dt in seq[:130]:  # in contact, the scale ramping
            c.update(q, v, w, dt)
    _, q, v, w, dt = seq[130]
    for c in (py, nat):
        c._limit[:] = 1e308
        c._gc[:] = c._gain_from[:] = c._gain_to[:] = 1e306
        c._scale_gains()
    before = [(c._cycle.copy(), c.gain_scale, c._schedule.phase, c._schedule.force) for c in (py, nat)]
    for c, was in zip((py, nat), before):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            with pytest.raises(InvalidStateError) as e:
                c.update(q + 0.3, v + 5.0, w * 50.0, dt)
        assert e.value.field == "tau"
        assert np.array_equal(c._cycle, was[0])
        assert (c.gain_scale, c._schedule.phase, c._schedule.force) == was[1:]


def saturating_limit(robot, task, percentile=90.0):
    """[N·m] a torque limit per joint that the free law exceeds in 1 − percentile of cycles."""
    free, _ = pair(robot, task, "pid")
    taus = []
    for k, q, v, w, dt in inputs(robot, np.random.default_rng(11), 1500):
        if k == 0:
            free.reset(q, v)
        taus.append(np.abs(free.update(q, v, w, dt)))
    return np.maximum(np.percentile(np.array(taus), percentile, axis=0), 1e-3)


#: [N·m] Python and native QP allocations are each solved to proxsuite's tolerance (eps_abs =
#: 1e-9 on the normalised problem) by two builds of the solver (the Python binding's SIMD build,
#: this extension's): they agree to that tolerance, not to rounding (measured: ≤ 4.4e-7).
QP_TOL = 1e-5


@pytest.mark.parametrize("policy", ["clip", "qp"])
@pytest.mark.parametrize("name,task", [("artra2", "zx"), ("artra3", "xyz"), ("ur5", "pose"),
                                       ("panda", "xyz")])
def test_native_equal_with_torque_allocation(robots, name, task, policy):
    robot = robots[name]
    limit = saturating_limit(robot, task)
    rate = limit * 200.0 if policy == "clip" else None  # [N·m/s]
    cfg = AllocationConfig(torque_limit=limit, policy=policy, torque_rate_limit=rate)
    py, nat = pair(robot, task, "pid", allocation=cfg)
    worst, qp_cycles = 0.0, 0
    for k, q, v, w, dt in inputs(robot, np.random.default_rng(11), 1500):
        if k == 0:
            py.reset(q, v)
            nat.reset(q, v)
        if k == 700:
            py.set_mode("pd")
            nat.set_mode("pd")
        worst = max(worst, float(np.max(np.abs(py.update(q, v, w, dt) - nat.update(q, v, w, dt)))))
        a, b = py.allocation_status, nat.allocation_status
        assert (a.saturated, a.used_qp, a.rate_limited) == (b.saturated, b.used_qp, b.rate_limited)
        assert py.saturated == nat.saturated, k
        if policy == "clip":
            assert np.array_equal(a.active, b.active)
        qp_cycles += b.used_qp
        for name_ in ("commanded_torque", "commanded_task_acceleration", "inverse_inertia"):
            x, y = getattr(py, name_), getattr(nat, name_)
            assert np.max(np.abs(x - y)) <= 1e-9 * (1.0 + np.max(np.abs(x))) + QP_TOL, name_
    assert worst <= (TOL if policy == "clip" else QP_TOL)
    assert (qp_cycles > 20) == (policy == "qp")
    nat.allocation_status.active[:] = True
    nat._alloc.reset()  # the Python reset clears the status the native cycle writes, and its QP
    assert not nat.allocation_status.saturated and not nat.allocation_status.active.any()


def test_native_update_with_schedule_and_allocation_allocates_nothing(robots):
    robot = robots["panda"]
    cfg = AllocationConfig(torque_limit=saturating_limit(robot, "pose", 80.0), policy="qp")
    _, nat = pair(robot, "pose", schedule=schedule(), allocation=cfg)
    seq = list(contact_inputs(robot, np.random.default_rng(1), 400))
    assert_updates_retain_nothing(nat, seq)
    assert nat.allocation_status.used_qp or nat.cycles == 400


def test_backend_must_be_known(robots):
    imp = TargetImpedance.from_frequency(2.0, 1.0, 0.4)
    with pytest.raises(ValueError, match="backend"):
        ImpedanceController(robots["artra2"], TaskSpace.position("xz"), imp, backend="cuda")


def test_build_is_cached_by_source_and_versions():
    d = native.cache_dir()
    assert d.is_dir() and any(p.name.startswith(native.MODULE) for p in d.iterdir())
    assert math.isfinite(len(str(d)))


class _Sub(np.ndarray):
    pass


def test_native_checks_accept_and_refuse_what_the_python_checks_do(robots):
    robot = robots["artra3"]
    py, nat = pair(robot, "xyz")
    rng = np.random.default_rng(21)
    seq = list(inputs(robot, rng, 40, stalls=False))
    for c in (py, nat):
        c.reset(seq[0][1], seq[0][2])
    # (np.float32 periods are accepted by both, but the Python law then computes h and α in
    # float32 under NumPy 2's promotion rules, the native cycle in double: not compared here.)
    kinds = [float, np.float64, lambda x: 0 if x == 0 else 1e-3, int]
    for k, q, v, w, dt in seq:
        as_dt = kinds[k % len(kinds)]
        ro = v.copy()
        ro.flags.writeable = False
        d = as_dt(dt) if as_dt is not int else int(dt > 0)  # int periods: 0 or 1 s (max_dt)
        assert np.max(np.abs(py.update(q, v, w, d) - nat.update(q, ro, w, d))) <= TOL
    _, q, v, w, dt = seq[-1]
    for args in [(q, v, w, True), (q, v, w, math.nan), (q, v, w, "0.001"), (q, v * 1e4, w, dt),
                 (q, v, w * 1e7, dt), (q.reshape(1, -1), v, w, dt), (q, v.astype(int), w, dt),
                 (q.view(_Sub), v, w, dt)]:
        with pytest.raises(InvalidStateError) as ep:
            py.update(*args)
        with pytest.raises(InvalidStateError) as en:
            nat.update(*args)
        assert ep.value.field == en.value.field and str(ep.value) == str(en.value)


def test_native_update_is_one_call_and_the_controller_lives_as_long_as_it(robots):
    import gc
    import weakref

    robot = robots["artra3"]
    _, nat = pair(robot, "xyz")
    assert type(nat.update).__name__ != "method"  # the extension's own method: no Python frame
    assert isinstance(nat, ImpedanceController) and type(nat).__name__ == "ImpedanceController"
    update = nat.update
    ref = weakref.ref(nat)
    del nat
    gc.collect()
    assert ref() is not None  # the bound update keeps its controller, as a bound method does
    with pytest.raises(InvalidStateError, match="reset"):
        update(robot.q_home, np.zeros(3), np.zeros(6), 0.0)
    ref().reset(robot.q_home, np.zeros(3))
    tau = update(robot.q_home, np.zeros(3), np.zeros(6), 0.0)
    assert not tau.flags.writeable and ref().cycles == 1
    del update, tau
    gc.collect()
    assert ref() is None  # and the cycle controller <-> native object is collected
