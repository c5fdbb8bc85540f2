"""``impedance validate`` (bench/validate.py, controller/validation/): the acceleration-loop analysis,
the battery, the CLI.

The battery's durations are shortened here (module constants, read at call time) so that the
closed-loop tests stay within a few seconds each; the full battery is ``impedance validate --all``.
"""

import dataclasses
import importlib
import json

import numpy as np
import pytest

from bench import validate as val
from controller import analysis, load_robot, load_urdf
from controller.validation import battery

SHORT = {"HOLD_S": 1.5, "FORCE_S": 1.8, "TRACK_S": 1.0, "TRACK_REST_S": 0.6, "SINGULAR_S": 0.9}
#: For the plumbing tests (CLI, Dask): the figures are not asserted there.
TINY = {"HOLD_S": 0.6, "FORCE_S": 0.6, "TRACK_S": 0.3, "TRACK_REST_S": 0.3, "SINGULAR_S": 0.3}


@pytest.fixture
def short_battery(monkeypatch):
    for name, value in SHORT.items():
        monkeypatch.setattr(battery, name, value)


@pytest.fixture
def tiny_battery(monkeypatch):
    for name, value in TINY.items():
        monkeypatch.setattr(battery, name, value)


@pytest.fixture(scope="module")
def panda():
    return load_robot("panda")


# --- SPEC §2: the acceleration feedback's iteration matrix --------------------------------------

def test_unfiltered_loop_is_spec_iteration_matrix_with_null_space_eigenvalues_at_one(panda):
    """I − M⁻¹ Jᵀ M_o J: eigenvalues 1 − μ (μ of Λ⁻¹ M_o) and exactly 1 on the null space."""
    setup = val.design(panda)
    m, d, q = panda.model, panda.model.createData(), panda.q_home
    M = analysis.mass_matrix(m, d, q)
    for task_rows, n_null in ((setup.task.rows, 1), (np.arange(3), 4)):
        J = val._jacobian(m, d, q, panda.frame_id)[task_rows]
        m_o = np.full(len(task_rows), 0.2)
        A = analysis.acceleration_loop_matrix(M, M, J, m_o, 1e-3, filter_hz=None, lag_hz=None)
        np.testing.assert_allclose(A, np.eye(7) - np.linalg.solve(M, J.T @ np.diag(m_o) @ J),
                                   atol=1e-12)
        ev = np.linalg.eigvals(A)
        assert np.sum(np.abs(ev - 1.0) < 1e-9) == n_null
        Lam = analysis.task_inertia(m, q, panda.frame_id, task_rows)
        mu = np.linalg.eigvals(np.linalg.solve(Lam, np.diag(m_o))).real
        task_ev = np.sort(ev[np.abs(ev - 1.0) >= 1e-9].real)
        np.testing.assert_allclose(task_ev, np.sort(1.0 - mu), atol=1e-9)


def test_plant_armature_pulls_the_null_space_eigenvalue_inside_the_unit_circle(panda):
    setup = val.design(panda)
    m, d, q = panda.model, panda.model.createData(), panda.q_home
    M = analysis.mass_matrix(m, d, q)
    J = val._jacobian(m, d, q, panda.frame_id)[setup.task.rows]
    m_o = setup.impedance.inertia
    exact = analysis.acceleration_loop_radius(M, M, J, m_o, 1e-3)
    plant = 1.1 * M + np.diag(setup.armature)
    assert exact == pytest.approx(1.0, abs=1e-9)  # marginal: the null space is not damped
    assert analysis.acceleration_loop_radius(M, plant, J, m_o, 1e-3) < 0.999


@pytest.mark.parametrize("name", val.ALL_ARMS)
def test_designed_gains_keep_the_whole_closed_loop_stable(name):
    """The design judges the linearised closed loop (controller.analysis.stability_of), not the
    acceleration loop alone: the controller as built is stable on the design plant in every
    mode. A pose-capable arm falls back to position only with the reason said."""
    robot = load_robot(name)
    setup = val.design(robot)
    assert setup.stability is not None and setup.stability.stable, setup.gain_rule
    plant = val.design_plant_model(robot, setup.armature)
    for mode in val.MODES:
        st = analysis.stability(val.controller_for(robot, setup, mode), plant_model=plant)
        assert st.radius < 1.0, (mode, st)
    if setup.task.orientation:
        assert robot.nv >= 6 and setup.task.dim == 6
    elif robot.nv >= 6:
        assert "position xyz" in setup.task_reason, setup.task_reason
    redundant = robot.nv > setup.task.dim
    assert bool(setup.posture_stiffness.any()) == redundant
    assert setup.compensator.kp.min() >= 0.0


# --- the battery, short ----------------------------------------------------------------------

def test_pid_realises_the_target_stiffness_and_removes_the_hold_error_on_the_paper_arm(
    short_battery,
):
    robot = load_robot("artra2")
    setup = val.design(robot)
    job = val.ArmJob(robot="artra2")
    pid = val.hold_and_force_step(robot, setup, job, "pid")
    conv = val.hold_and_force_step(robot, setup, job, "conventional")
    assert pid["stable"] and conv["stable"]
    assert pid["stiffness_error_pct"] < 5.0
    assert pid["sse_m"] < 0.1 * conv["sse_m"]


def test_panda_null_space_is_held_by_joint_damping_and_posture_in_a_6d_pose_task(
    short_battery, panda,
):
    setup = val.design(panda)
    assert setup.task.orientation and panda.nv == 7
    out = val.hold_and_force_step(panda, setup, val.ArmJob(robot="panda"), "pid")
    assert out["stable"]
    assert out["null_drift_rad"] < val.NULL_DRIFT_MAX_RAD
    assert out["stiffness_error_pct"] < 5.0
    assert out["saturation"] == 0.0


def test_singular_approach_keeps_the_command_finite_and_within_limits(short_battery):
    robot = load_robot("panda")  # a 6-D pose task (the UR arms' designs hold position only)
    setup = val.design(robot)
    assert setup.task.orientation
    out = val.approach_singular(robot, setup, val.ArmJob(robot="panda"), "pid")
    assert out["finite"] and out["stable"]
    assert out["cond_end"] < 0.01  # the configuration reached is singular
    assert out["peak_tau_ratio"] <= 1.0


# --- the battery's own validity: every check must move the arm ------------------------------

@pytest.mark.parametrize("name", ["so100", "so101", "ur3", "ur5"])
def test_default_friction_is_a_small_fraction_of_the_gravity_torque_not_of_the_rating(name):
    """Arms whose URDF has no friction: Coulomb 5 % of the gravity-torque scale, shared by rated
    torque, so that the 10 % mass error and the hold disturbance can move the joints."""
    import pinocchio as pin

    robot = load_robot(name)
    assert not np.any(robot.model.friction)
    coulomb, viscous = val.plant_friction(robot)
    g = pin.computeGeneralizedGravity(robot.model, robot.model.createData(), robot.q_home)
    g_scale = np.max(np.abs(g))
    np.testing.assert_allclose(
        coulomb, val.FRICTION_GRAVITY_FRACTION * g_scale * robot.torque_limit
        / np.max(robot.torque_limit))
    assert np.max(coulomb) < 0.01 * np.max(robot.torque_limit)  # far below 1 % of rated
    assert np.all(viscous >= coulomb)
    # the gravity error of the +10 % plant exceeds the friction on the most loaded joint
    i = int(np.argmax(np.abs(g)))
    assert 0.1 * abs(g[i]) > coulomb[i]


def test_urdf_friction_is_kept_and_high_friction_doubles_the_default_too():
    artra = load_robot("artra3")
    coulomb, _ = val.plant_friction(artra)
    np.testing.assert_allclose(coulomb, val.URDF_FRICTION_SCALE * artra.model.friction)
    ur5 = load_robot("ur5")
    base = val.plant_robot(ur5)
    rough = val.plant_robot(ur5, "high_friction")
    assert np.all(base.model.friction > 0)
    np.testing.assert_allclose(rough.model.friction, 2.0 * base.model.friction)


@pytest.mark.parametrize(("name", "variant"), [("artra3", "high_friction"), ("so100", "nominal"),
                                                ("ur3", "nominal"), ("artra2", "nominal")])
def test_hold_disturbance_and_force_step_exceed_the_friction_band(name, variant):
    robot = load_robot(name)
    setup = val.design(robot, variant)
    band = setup.friction_band
    assert band > 0.0
    # band: the endpoint force that frees every loaded joint, checked on the plant's numbers
    plant = val.plant_robot(robot, variant)
    J = val._jacobian(plant.model, plant.model.createData(), robot.q_home, robot.frame_id)[:3]
    unit = setup.force / np.linalg.norm(setup.force)
    lever = np.abs(unit @ J)
    loaded = lever >= 0.2 * lever.max()
    assert np.all(band * lever[loaded] >= plant.model.friction[loaded] - 1e-12)
    assert np.linalg.norm(setup.hold_disturbance) >= val.FRICTION_MARGIN * band - 1e-12
    assert np.linalg.norm(setup.force) >= val.FRICTION_MARGIN * band - 1e-12
    np.testing.assert_allclose(setup.hold_disturbance / np.linalg.norm(setup.hold_disturbance),
                               unit)


def test_a_redundant_chain_frees_only_the_joints_the_task_needs():
    """PR2's torso lift carries the upper body (60 N of friction); its arm alone spans xyz."""
    from controller.robots import example_robot_data_dir
    from controller.validation.design import BAND_MOBILITY, friction_band

    pr2 = load_urdf(example_robot_data_dir() / "pr2_description/urdf/pr2.urdf",
                    frame="l_gripper_l_finger_tip_frame", lock_joints=["l_gripper_l_finger_joint"])
    plant = val.plant_robot(pr2)
    unit = np.array([0.0, 0.0, -1.0])
    rows = (0, 1, 2)
    every = friction_band(plant, pr2.q_home, unit)
    band = friction_band(plant, pr2.q_home, unit, rows)
    assert every > 50.0 and band < 0.1 * every  # 60.2 N -> 3.3 N
    # The joints freed at that force give the task the mobility the rule asks for.
    J = val._jacobian(plant.model, plant.model.createData(), pr2.q_home, pr2.frame_id)[:3]
    lever = np.abs(unit @ J)
    free = band * lever >= plant.model.friction - 1e-12
    assert not free[0]  # the torso lift stays stuck
    sv = np.linalg.svd(J[:, free], compute_uv=False)
    assert sv[2] >= BAND_MOBILITY * np.linalg.svd(J, compute_uv=False)[2]
    # A chain that needs every loaded joint gets the band without rows.
    artra = load_robot("artra3")
    ap = val.plant_robot(artra)
    assert friction_band(ap, artra.q_home, unit, rows) == friction_band(ap, artra.q_home, unit)


def test_hold_and_force_step_move_a_light_arm_measurably(short_battery):
    """SO-100: before, friction held its joints and every mode read 0.000 mm."""
    robot = load_robot("so100")
    setup = val.design(robot)
    job = val.ArmJob(robot="so100")
    k_o = setup.impedance.stiffness[setup.force_axis]
    d = np.linalg.norm(setup.hold_disturbance)
    conv = val.hold_and_force_step(robot, setup, job, "conventional")
    assert conv["stable"]
    assert conv["sse_m"] >= val.MOVE_FRACTION * d / k_o
    assert conv["displacement_m"] >= val.MOVE_FRACTION * np.linalg.norm(setup.force) / k_o


def test_a_check_that_cannot_move_the_arm_is_a_battery_failure_not_a_pass():
    robot = load_robot("ur3")
    setup = val.design(robot)
    hold = {"stable": True, "sse_m": 0.0, "stiffness_error_pct": 0.5, "peak_tau_ratio": 0.1,
            "saturation": 0.0, "null_drift_rad": 0.0, "displacement_m": 0.0}
    runs = {m: {"hold_force": dict(hold), "track": {"stable": True, "rms_m": 1e-4,
                                                     "peak_tau_ratio": 0.1, "saturation": 0.0},
                "singular": {"stable": True, "peak_tau_ratio": 0.1, "saturation": 0.0,
                             "cond_end": 1e-3}} for m in val.MODES}
    rec = val.summarise(val.ArmJob(robot="ur3"), robot, setup, runs, 0.0)
    assert not rec["passed"]
    text = "\n".join(rec["failures"])
    assert "ur3: battery: hold (conventional) moved the endpoint 0.000 mm" in text
    for mode in val.MODES:
        assert f"ur3: battery: force step ({mode}) moved the endpoint 0.000 mm" in text


def test_the_hold_expects_the_endpoint_to_move_in_metres_not_in_radians():
    """A pose task's compliance answers a force with a displacement and a rotation; the
    validity check counted both in one norm, and iCub's right gripper was expected to move
    105 mm (29 mm of them displacement) and called friction-stuck at 20 mm."""
    from controller.analysis import static_stiffness

    robot = _erd_arm("icub:r_gripper")
    setup = val.design(robot)
    assert setup.task.orientation
    C = np.linalg.pinv(static_stiffness(robot, setup.task, setup.impedance.stiffness,
                                        setup.posture_stiffness))
    d_vec = np.zeros(setup.task.dim)
    d_vec[:3] = setup.hold_disturbance
    moved = float(np.linalg.norm((C @ d_vec)[:3]))
    assert np.linalg.norm(C @ d_vec) > 2.0 * moved  # the rotation would dominate the figure
    hold = {"stable": True, "sse_m": 0.5 * moved, "stiffness_error_pct": 0.5,
            "peak_tau_ratio": 0.1, "saturation": 0.0, "null_drift_rad": 0.0,
            "displacement_m": 1.0}
    runs = {m: {"hold_force": dict(hold), "track": {"stable": True, "rms_m": 1e-4,
                                                     "peak_tau_ratio": 0.1, "saturation": 0.0},
                "singular": {"stable": True, "peak_tau_ratio": 0.1, "saturation": 0.0,
                             "cond_end": 1e-3}} for m in val.MODES}
    rec = val.summarise(_erd_job("icub:r_gripper"), robot, setup, runs, 0.0)
    assert not any(dg["cause"] == "friction_stuck" for dg in rec["diagnoses"])


# --- stability: bounded, finite, not diverging (not "settled") ------------------------------

def _trace(err, v):
    n = len(err)
    x = np.zeros((n, 1))
    x[:, 0] = err
    z = np.zeros((n, 1))
    return val.Trace(x=x, x_true=np.zeros((n, 3)), x_d=z, x_m=z, rot_err=np.zeros(n),
                     tau_ratio=np.zeros(n), saturated=np.zeros(n, bool), v_max=np.asarray(v),
                     q=np.zeros((n, 1)), finite=True)


def test_stability_is_bounded_and_not_diverging_rather_than_settled():
    t = np.arange(3000) * val.CONTROL_DT
    sag = 0.6 * (1.0 - np.exp(-t / 1.5))  # still moving 6 mm per 0.5 s at the end: converging
    assert val._stable(_trace(sag, np.full_like(t, 0.1)))[0]
    ringing = 0.01 * np.sin(2 * np.pi * 3 * t)  # bounded limit cycle
    assert val._stable(_trace(ringing, np.abs(np.cos(2 * np.pi * 3 * t))))[0]
    growing = 1e-3 * np.exp(t) * np.sin(2 * np.pi * 3 * t)
    ok, why = val._stable(_trace(np.abs(growing), np.full_like(t, 0.1)))
    assert not ok and "error envelope growing" in why
    drift = 0.05 * t  # constant-speed drift: unbounded
    assert not val._stable(_trace(drift, np.full_like(t, 0.1)))[0]
    ok, why = val._stable(_trace(sag, np.full_like(t, 25.0)))
    assert not ok and "joint speed" in why
    spin = 0.1 * np.exp(t)  # joint speeds growing without bound
    ok, why = val._stable(_trace(sag, spin))
    assert not ok and "joint-speed envelope growing" in why
    bad = _trace(sag, np.full_like(t, 0.1))
    bad.finite = False
    assert not val._stable(bad)[0]


def test_conventional_sag_under_an_unsensed_payload_is_stable_and_far_from_pid(short_battery):
    robot = load_robot("artra2")
    job = val.ArmJob(robot="artra2", variant="payload_5kg")
    setup = val.design(robot, job.variant)
    conv = val.hold_and_force_step(robot, setup, job, "conventional")
    pid = val.hold_and_force_step(robot, setup, job, "pid")
    assert conv["stable"], conv["unstable_reason"]
    assert conv["sse_m"] > 0.3  # d / K_o: 5 kg × 9.81 / 79 N/m, the sag the PID exists to fix
    assert pid["stable"] and pid["sse_m"] < 0.1 * conv["sse_m"]


def test_a_failed_check_names_the_arm_and_the_check():
    robot = load_robot("artra2")
    setup = val.design(robot)
    hold = {"stable": True, "sse_m": 1e-3, "stiffness_error_pct": 9.0, "peak_tau_ratio": 0.3,
            "saturation": 0.0, "null_drift_rad": 0.0}
    runs = {m: {"hold_force": dict(hold), "track": {"stable": True, "rms_m": 1e-3,
                                                     "peak_tau_ratio": 0.3, "saturation": 0.0},
                "singular": {"stable": m != "pd", "peak_tau_ratio": 0.3, "saturation": 0.0,
                             "cond_end": 1e-3}} for m in val.MODES}
    runs["conventional"]["hold_force"]["sse_m"] = 2e-3
    rec = val.summarise(val.ArmJob(robot="artra2", variant="payload_5kg"), robot, setup, runs, 0.0)
    assert not rec["passed"] and not rec["stable"]
    text = "\n".join(rec["failures"])
    assert "artra2+payload_5kg: stiffness (pid) realised 9.00 % off K_o" in text
    assert "artra2+payload_5kg: singular (pd) not stable" in text
    assert "artra2+payload_5kg: steady-state error (pid)" in text


def test_an_arm_that_cannot_load_is_reported_not_raised():
    rec = val._safe_validate(val.ArmJob(robot="no_such_arm"))
    assert not rec["passed"] and rec["status"] == "refused"
    assert rec["failures"][0].startswith("no_such_arm: ") and "no_such_arm" in rec["reason"]


# --- the command ---------------------------------------------------------------------------

def test_cli_writes_the_issue_json_schema(tiny_battery, tmp_path, capsys):
    from bench.cli import main

    path = tmp_path / "v.json"
    table = tmp_path / "v.md"
    code = main(["validate", "--robot", "double_pendulum", "--json", str(path), "--jobs", "1",
                 "--markdown", str(table)])
    doc = json.loads(path.read_text())
    # The Markdown table (docs/VALIDATION.md's) is the same from the run and from its JSON.
    assert table.read_text() == val.format_markdown(doc["arms"]) + "\n"
    assert "| double_pendulum | 2 | 0 | " in table.read_text()
    (arm,) = doc["arms"]
    for key in ("name", "nv", "task_dim", "stable", "stiffness_error_pct", "sse_m",
                "peak_tau_ratio", "passed"):
        assert key in arm
    assert set(arm["sse_m"]) == {"conventional", "pd", "pid"}
    assert arm["name"] == "double_pendulum" and arm["nv"] == 2 and arm["task_dim"] == 2
    out = capsys.readouterr().out
    assert "double_pendulum" in out and "sse PID mm" in out
    # --design-only gives the same design hash without the battery, and refuses what it refuses.
    designs = tmp_path / "d.json"
    assert main(["validate", "--robot", "double_pendulum", "--robot", "ur5", "--design-only",
                 "--jobs", "1", "--quiet", "--json", str(designs)]) == 0
    got = {r["name"]: r for r in json.loads(designs.read_text())["arms"]}
    assert got["double_pendulum"]["design_hash"] == arm["design_hash"]
    assert got["ur5"]["status"] == "designed" and got["ur5"]["task"]
    assert len(got["ur5"]["design_hash"]) == 16
    assert got["ur5"]["design_hash"] != got["double_pendulum"]["design_hash"]
    assert "ur5" in capsys.readouterr().out
    assert code == (0 if arm["passed"] else 1)


def test_jobs_for_all_cover_every_arm_and_every_paper_arm_variant():
    jobs = val.all_jobs()
    labels = {j.label for j in jobs}
    for arm in ("ur3", "ur5", "ur10", "panda", "kinova", "xarm7", "z1", "so100", "so101",
                "double_pendulum", "artra3", "artra2"):
        assert arm in labels
    for v in ("mass_plus20", "mass_minus20", "payload_5kg", "long_forearm", "high_friction"):
        assert f"artra3+{v}" in labels and f"artra2+{v}" in labels


def test_sweep_runs_on_a_local_dask_cluster(tiny_battery):
    import distributed  # in the test extra: this test runs, it never skips

    jobs = [val.ArmJob(robot="double_pendulum"), val.ArmJob(robot="no_such_arm")]
    # Threads, not processes: the workers see the shortened battery of this test.
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        results = val.run_dask(jobs, client, progress=False)
    assert [r["name"] for r in results] == ["double_pendulum", "no_such_arm"]
    assert results[0]["nv"] == 2 and not results[1]["passed"]
    local = val.run_local(jobs[:1], workers=1, progress=False)
    assert local[0]["sse_m"] == pytest.approx(results[0]["sse_m"])  # same seed, same numbers


def test_user_urdf_path_with_frame_is_validated_like_a_registered_arm():
    from controller.robots import URDF_DIR

    job = val.ArmJob(urdf=str(URDF_DIR / "artra2.urdf"), frame="tool")
    robot = job.load()
    setup = val.design(robot)
    assert robot.nv == 2 and setup.task.dim == 2
    assert dataclasses.replace(job, variant="payload_5kg").label == "artra2+payload_5kg"


#: The arms of TIAGo's four URDFs whose cases these tests keep: read as torque-controlled
#: throughout (torso lift, wrist and fingers), as the sweep read them before the loader locked
#: the joints their ros_control elements declare position-controlled or passive
#: (tests/test_transmissions.py).
TORQUE_READ = ("tiago:", "tiago_dual:", "tiago_no_hand:", "tiago_pro:")


def _erd_job(label):
    from controller.validation.discover import example_robot_data_jobs

    job = next(j for j in example_robot_data_jobs() if j.label == label)
    return dataclasses.replace(job, transmissions="ignore") if label.startswith(TORQUE_READ) else job


def _erd_arm(label):
    return _erd_job(label).load()


def _erd_designed(label):
    """(job, robot, design) of an example-robot-data arm."""
    d = importlib.import_module("controller.validation.design")
    job = _erd_job(label)
    robot = job.load()
    return job, robot, d.design(robot)


def test_the_force_step_stays_within_a_third_of_the_reach_where_friction_sizes_it():
    """Kinova Gen2's URDF at the paper's 79 N/m: two friction bands along z (13.6 N) would
    step 0.17 m of a 0.26 m reach, into the workspace boundary; the design raises the
    stiffness instead. (Those 13.6 N, held and stepped, also load a joint past STEP_LOAD_MAX:
    the design's step goes along y, where the step fits the reach at the paper's stiffness.)"""
    from controller.task import task_fit

    d = importlib.import_module("controller.validation.design")
    robot = _erd_arm("kinova")
    fit = task_fit(robot)
    along_z, why = d._design_along(robot, fit.task, fit.reason, "nominal", 2)
    assert "would load a joint past" in why
    chosen = d.design(robot)
    assert chosen.force[1] != 0.0 and "the force step along y" in chosen.task_reason
    for setup in (along_z, chosen):
        step = np.linalg.norm(setup.force) / setup.impedance.stiffness[setup.force_axis]
        assert step <= d.STEP_REACH_FRACTION * setup.reach * (1 + 1e-9)
        assert setup.stability.stable
    assert "friction floor" in along_z.gain_rule
    # where friction does not size the step, the paper's values stay
    paper = d.design(load_robot("artra2"))
    np.testing.assert_allclose(paper.impedance.stiffness, 2.0 * (2 * np.pi) ** 2)
    assert paper.gain_rule == "the paper's target inertia"


def test_the_singular_approach_stays_where_the_arm_can_hold_itself():
    """Talos's arm stretched sideways needed its shoulder's whole rating; Kinova's one-joint
    lines reach only σ_min/σ_max 0.15, the line to its upright neutral pose 0."""
    import pinocchio as pin

    from controller.home import GRAVITY_FRACTION

    d = importlib.import_module("controller.validation.design")
    for robot in (_erd_arm("talos_left_arm"), load_robot("kinova")):
        setup = d.design(robot)
        model, data = robot.model, robot.model.createData()
        delta = pin.difference(model, robot.q_home, setup.q_singular)
        for s in np.linspace(0.0, 1.0, 21):  # the approach's whole path, not only its end
            g = pin.computeGeneralizedGravity(model, data, pin.integrate(model, robot.q_home,
                                                                         s * delta))
            assert np.max(np.abs(g) / robot.torque_limit) <= GRAVITY_FRACTION + 1e-9
    sv = np.linalg.svd(val._jacobian(model, data, setup.q_singular, robot.frame_id)[:3],
                       compute_uv=False)
    assert sv[-1] / sv[0] < d.SINGULAR_COND


def test_the_posture_holds_the_null_space_against_the_gravity_error_and_its_integral_force():
    """TIAGo's ring finger: the PID integral holds the 10 % heavier arm (torso included) with
    12.7 N at the finger tip, and that force's geometric stiffness ∂(Jᵀ F)/∂q outweighs the
    finger joints' springs (0.13 N·m/rad). Springs alone predicted 0.016 rad on the finger's
    third joint; the hold rolled it 0.125 rad and failed the 0.1 rad check. With the term, the
    design stiffens the finger to the bound, 0.05 rad, and the hold gives 0.083 (the rest is
    not in the linear balance at home: the stiffening acts through the null-space projector of
    home, and the arm moves), within the check; without the stiffening it fails the check."""


    d = importlib.import_module("controller.validation.design")
    robot = _erd_arm("tiago:hand_ring_flex_3_link")
    setup = d.design(robot)
    assert "posture ×" in setup.gain_rule and setup.stability.radius < d.STABLE_RADIUS
    predicted = float(np.max(np.abs(d.null_space_deflection(robot, setup.task,
                                                            setup.posture_stiffness))))
    assert predicted <= d.NULL_DEFLECTION_RAD * 1.001
    assert 0.7 * predicted < _null_hold(robot, setup) < battery.NULL_DRIFT_MAX_RAD
    soft = dataclasses.replace(setup, posture_stiffness=_posture_base(robot))
    assert _null_hold(robot, soft) > battery.NULL_DRIFT_MAX_RAD


def _posture_base(robot):
    d = importlib.import_module("controller.validation.design")
    return d.posture_springs(robot, analysis.mass_matrix(robot.model, robot.model.createData(),
                                                         robot.q_home), d.POSTURE_HZ)


@pytest.mark.parametrize("name", ["g1_29dof_rev_1_0:right_rubber_hand", "alex_nub_hands:Head"])
def test_the_posture_is_stiffened_only_on_the_joints_that_sag(name):
    """One factor on every joint (13x on TIAGo's left arm, to hold its light wrist) made the
    arm's static endpoint stiffness 16x the target and the PID's realised stiffness 12 % off it.
    Per joint, the same null-space bound leaves the rest of the arm at its springs: the static
    endpoint stiffness stays within 2.5x K_o, and below the one-factor design's."""
    d = importlib.import_module("controller.validation.design")
    robot = _erd_arm(name)
    setup = d.design(robot)
    base = _posture_base(robot)
    s = d.posture_stiffening(robot, setup.task, base)
    assert np.all(s >= 1.0 - 1e-12) and np.any(s <= 1.0 + 1e-12)
    np.testing.assert_allclose(setup.posture_stiffness,
                               d.posture_in_null_space(robot, setup.task, base, s * base))
    sag = d.null_space_deflection(robot, setup.task, setup.posture_stiffness)
    assert np.max(np.abs(sag)) <= d.NULL_DEFLECTION_RAD * 1.001  # the rounds converge
    f = setup.force_axis
    k_o = setup.impedance.stiffness  # the endpoint stiffness with the posture, statically
    k_joint = analysis.static_stiffness(robot, setup.task, k_o, setup.posture_stiffness)[f, f]
    k_uniform = analysis.static_stiffness(robot, setup.task, k_o, s.max() * base)[f, f]
    assert k_joint <= 2.5 * setup.impedance.stiffness[f] < k_uniform


@pytest.mark.parametrize("name", ["tiago_dual:hand_left_index_link",
                                  "g1_29dof_rev_1_0:right_rubber_hand"])
def test_what_the_stiffening_adds_to_the_posture_acts_in_the_null_space_only(name):
    """The factors' share of the posture goes through P = N Nᵀ, the projector on the task's
    null space at home: along the task it adds nothing, in the null space the matrix is the
    stiffened springs themselves. On the diagonal, TIAGo dual's left palm (one factor, 10×, on
    every joint) had a static endpoint stiffness 13× K_o and the PID read 14 % off K_o; through
    P the same factor leaves it at 1.3× K_o and the arm passes."""
    d = importlib.import_module("controller.validation.design")
    robot = _erd_arm(name)
    setup = d.design(robot)
    K = setup.posture_stiffness
    assert K.shape == (robot.nv, robot.nv) and np.allclose(K, K.T)
    assert np.linalg.eigvalsh(K).min() >= -1e-9 * np.abs(K).max()
    base = _posture_base(robot)
    J = val._jacobian(robot.model, robot.model.createData(), robot.q_home,
                      robot.frame_id)[setup.task.rows]
    added = K - np.diag(base)
    assert np.abs(added).max() > 0.0
    assert np.abs(added @ J.T).max() <= 1e-9 * np.abs(added).max()  # nothing along the task
    N = d.null_basis(robot, setup.task)
    uniform = "up to" not in setup.gain_rule  # "posture × 10.4" (one factor) or "× up to 27.5"
    assert uniform == (name == "tiago_dual:hand_left_index_link")
    s = d.posture_stiffening(robot, setup.task, base, per_joint=not uniform)
    np.testing.assert_allclose(K, d.posture_in_null_space(robot, setup.task, base, s * base))
    np.testing.assert_allclose(N.T @ K @ N, N.T @ np.diag(s * base) @ N,
                               atol=1e-9 * np.abs(K).max())
    f = setup.force_axis
    k_o = setup.impedance.stiffness  # the endpoint stiffness with the posture, statically
    assert (analysis.static_stiffness(robot, setup.task, k_o, K)[f, f]
            < analysis.static_stiffness(robot, setup.task, k_o, s * base)[f, f])


def test_a_joint_too_light_for_a_spring_of_its_own_gets_one_factor_on_every_joint(monkeypatch):
    """Where the per-joint rounds need more than POSTURE_FACTOR_MAX on a joint, every joint gets
    the one factor that holds the bound (raised until it does: NULL_DEFLECTION_RAD to 0.1 %)."""
    d = importlib.import_module("controller.validation.design")
    robot = _erd_arm("alex_nub_hands:Head")
    task = d.design(robot).task
    base = _posture_base(robot)
    assert d.posture_stiffening(robot, task, base).max() > 2.0  # per joint: 13x
    monkeypatch.setattr(importlib.import_module("controller.validation.posture"),
                        "POSTURE_FACTOR_MAX", 2.0)
    s = d.posture_stiffening(robot, task, base)
    assert np.all(s == s[0]) and s[0] > 2.0
    sag = d.null_space_deflection(robot, task, s * base)
    assert d.NULL_DEFLECTION_RAD * 0.5 < np.max(np.abs(sag)) <= d.NULL_DEFLECTION_RAD * 1.001


def test_the_force_step_stays_within_the_ratings():
    """The human model's head chain: its target stiffness times the nominal 5 cm asks a
    push of 859 N, more than the 738 N at which a joint reaches STEP_LOAD_MAX of its rating.
    The step is capped there, gravity and the hold disturbance included. (Alex's spine-and-neck
    chain was the case on xyz: 1.6 kN, 223 % of the spine's rating, every mode saturated and
    diverged on the battery's own push; on the two axes it moves, x and z, the cap no longer
    binds.)"""
    d = importlib.import_module("controller.validation.design")
    robot = _erd_arm("human:middle_head")
    setup = d.design(robot)
    push = float(np.linalg.norm(setup.force))
    unit = setup.force / push
    plant = d.plant_robot(robot)
    cap = d.step_load_cap(robot, plant, unit, setup.hold_disturbance)
    assert setup.impedance.stiffness[setup.force_axis] * min(0.05, 0.1 * setup.reach) > cap
    assert push <= cap * (1 + 1e-9)
    travel = min(d.axis_reach(robot, setup.task.position_axes, s * unit,
                              2 * d.STEP_REACH_FRACTION * setup.reach) for s in (1, -1))
    wanted = setup.impedance.stiffness[setup.force_axis] * min(
        0.05, 0.1 * setup.reach, d.AXIS_REACH_USE * travel)
    assert push == pytest.approx(max(min(wanted, cap), d.FRICTION_MARGIN * setup.friction_band))
    assert battery.torque_feasibility(robot, setup)["loaded"] <= d.STEP_LOAD_MAX * (1 + 1e-9)
    at_cap = dataclasses.replace(setup, force=unit * cap)  # the cap is where the load reaches it
    assert battery.torque_feasibility(robot, at_cap)["loaded"] == pytest.approx(d.STEP_LOAD_MAX)


def _geometric_stiffness(robot, unit):
    """∂(J(q)ᵀ u)/∂q at home from Pinocchio's analytic Jacobian time variation: column j is
    J̇(q, e_j)ᵀ u (an independent route to what budget.buckling_load differentiates)."""
    import pinocchio as pin

    m, data = robot.model, robot.model.createData()
    cols = []
    for e in np.eye(m.nv):
        pin.computeJointJacobiansTimeVariation(m, data, robot.q_home, e)
        pin.updateFramePlacements(m, data)
        dJ = pin.getFrameJacobianTimeVariation(m, data, robot.frame_id, pin.LOCAL_WORLD_ALIGNED)
        cols.append(dJ[:3].T @ unit)
    H = np.column_stack(cols)
    return 0.5 * (H + H.T)


def test_the_buckling_load_is_where_the_static_stiffness_gives_way():
    """PR2's laser tilt: its torso's friction asked 120 N along z, held and stepped, and every
    mode diverged (the tilt joint at 339 rad/s): a push along z tips the 0.65 N·m tilt joint,
    whose only spring is the task's x stiffness through a 3 cm lever. budget.buckling_load is
    the force at which ``Jᵀ K J + K_q − F H_u`` stops being positive definite (H_u here from
    Pinocchio's Jacobian time variation, not the finite differences the design uses)."""
    d = importlib.import_module("controller.validation.design")
    budget = importlib.import_module("controller.validation.budget")
    robot = _erd_arm("pr2:laser_tilt_link")
    setup = d.design(robot)
    k = setup.impedance.stiffness + np.minimum(setup.compensator.kp, setup.compensator.kp_pid)
    J = val._jacobian(robot.model, robot.model.createData(), robot.q_home,
                      robot.frame_id)[setup.task.rows]
    K = J.T @ (k[:, None] * J) + analysis.posture_matrix(setup.posture_stiffness, robot.nv)
    down = np.array([0.0, 0.0, -1.0])
    load = budget.buckling_load(robot, setup.task, k, setup.posture_stiffness, down)
    assert load < 10.0  # against 2 x 120 N of friction floor along z
    H = _geometric_stiffness(robot, down)
    assert np.linalg.eigvalsh(K - 0.99 * load * H).min() > 0.0
    assert np.linalg.eigvalsh(K - 1.01 * load * H).min() < 0.0
    assert abs(np.linalg.eigvalsh(K - load * H)).min() < 1e-4 * np.abs(K).max()
    # Along x the force has no lever on the tilt: it does not buckle the arm.
    assert budget.buckling_load(robot, setup.task, k, setup.posture_stiffness,
                                np.array([-1.0, 0.0, 0.0])) > 1e3


def test_a_force_step_that_would_buckle_the_arm_goes_along_another_axis():
    """Alex's left arm buckles at 40 N along z with its compensated stiffness; its friction
    floor there, 11 N held and 11 N stepped, took more than half of that, and the PID hold
    drifted its null space 0.13 rad (limit 0.1). Along x it would too; along y its joints carry
    the floor, the step goes that way, the reason says why, and the hold keeps its null space."""
    from controller.task import task_fit

    d = importlib.import_module("controller.validation.design")
    robot = _erd_arm("alex_nub_hands:leftNub")
    setup = d.design(robot)
    assert np.flatnonzero(setup.force).tolist() == [1]
    assert np.flatnonzero(setup.hold_disturbance).tolist() == [1]
    assert "the force step along y: along z" in setup.task_reason
    assert "would buckle the arm" in setup.task_reason
    fit = task_fit(robot)
    along_z, why = d._design_along(robot, fit.task, fit.reason, "nominal", 2)
    assert "buckle" in why
    floor = d.FRICTION_MARGIN * along_z.friction_band
    k = along_z.impedance.stiffness + np.minimum(along_z.compensator.kp,
                                                 along_z.compensator.kp_pid)
    unit = along_z.force / np.linalg.norm(along_z.force)
    load = d.buckling_load(robot, along_z.task, k, along_z.posture_stiffness, unit)
    assert 2.0 * floor > d.BUCKLING_USE * load
    assert _null_hold(robot, setup) < battery.NULL_DRIFT_MAX_RAD
    assert _null_hold(robot, along_z) > battery.NULL_DRIFT_MAX_RAD


def _null_hold(robot, setup):
    """The PID hold's largest null-space excursion [rad] on the battery's plant, as the
    battery's null-space check reads it."""
    import pinocchio as pin

    d = importlib.import_module("controller.validation.design")
    arm = d.plant_for(robot, setup, "nominal", 0)
    arm.reset(robot.q_home)
    arm.disturbance_force = setup.hold_disturbance.copy()
    trace = battery.closed_loop(d.controller_for(robot, setup, "pid"), arm, battery.HOLD_S)
    assert trace.finite
    N = d.null_basis(robot, setup.task)
    dq = np.array([pin.difference(robot.model, trace.q[0], q) for q in trace.q])
    return float(np.max(np.abs(dq @ N @ N.T)))


def test_the_integral_bound_is_the_first_joint_to_saturate_along_each_axis():
    """TIAGo: a 3 N·m wrist taken at the full reach capped the integral at 2.3 N, below the
    hold's own disturbance; along each axis the bound is min_i τ_max,i / |J_ri|."""
    import pinocchio as pin

    d = importlib.import_module("controller.validation.design")
    robot = _erd_arm("tiago:hand_index_link")
    setup = d.design(robot)
    lim = d.integral_limits(robot, setup.task, setup.reach)
    m = robot.model
    J = pin.computeFrameJacobian(m, m.createData(), robot.q_home, robot.frame_id,
                                 pin.LOCAL_WORLD_ALIGNED)[setup.task.rows]
    for r in range(setup.task.dim):
        moved = np.abs(J[r]) > 1e-9
        assert lim[r] == pytest.approx(np.min(robot.torque_limit[moved] / np.abs(J[r, moved])))
    assert np.all(lim[:setup.task.n_position] > 5 * np.linalg.norm(setup.hold_disturbance))
    assert np.all(lim[:setup.task.n_position] > np.min(robot.torque_limit) / setup.reach)


def test_the_force_step_pushes_the_way_the_hold_disturbance_does():
    """Talos's head is pushed up by its gravity-model error: a downward step undid the 4 N hold
    disturbance, friction turned round, and the head moved 1.6 mm where its static stiffness
    predicts 20 mm. The step now adds to the disturbance, on the plant variants too (a lighter
    plant is pushed the other way)."""
    d = importlib.import_module("controller.validation.design")
    for robot, variant in ((_erd_arm("talos_reduced:rgbd_depth_optical_frame"), "nominal"),
                           (load_robot("artra3"), "mass_minus20"),
                           (load_robot("artra3"), "nominal")):
        setup = d.design(robot, variant)
        f, h = setup.force, setup.hold_disturbance
        assert np.linalg.norm(h) > 0.0
        np.testing.assert_allclose(f / np.linalg.norm(f), h / np.linalg.norm(h), atol=1e-12)
    assert d.design(_erd_arm("talos_reduced:rgbd_depth_optical_frame")).force[2] > 0.0


def test_the_force_step_stays_within_the_travel_the_chain_has_along_it():
    """Talos's head camera rises 36 mm at most with its x and y held (head_1 at its lower limit;
    scipy's bounded least squares misses 40 mm by 3 mm): the step asked 51 mm and the PID read
    52 % off K_o. The travel is measured both ways and the step keeps to half of it."""
    d = importlib.import_module("controller.validation.design")
    robot = _erd_arm("talos_reduced:rgbd_depth_optical_frame")
    up = d.axis_reach(robot, (0, 1, 2), np.array([0.0, 0.0, 1.0]), 0.1)
    down = d.axis_reach(robot, (0, 1, 2), np.array([0.0, 0.0, -1.0]), 0.1)
    assert 0.03 <= up < 0.04 and down < 0.1
    setup = d.design(robot)
    step = np.linalg.norm(setup.force) / setup.impedance.stiffness[setup.force_axis]
    assert step <= d.AXIS_REACH_USE * min(up, down) * (1 + 1e-9)
    # an arm with room keeps the paper's step; a URDF range of [0, 0] is no range at all
    assert d.axis_reach(load_robot("ur5"), (0, 1, 2), np.array([0.0, 0.0, -1.0]), 0.1) == 0.1
    assert d.axis_reach(_erd_arm("double_pendulum"), (1,), np.array([0.0, 1.0, 0.0]), 0.05) == 0.05


def test_noise_on_a_slow_response_is_not_read_as_growth():
    """TIAGo pro's left arm: a bounded 3 s oscillation of the PID hold rose over its last three
    windows inside the envelope it had already reached, and conventional's sag under the force
    step (time constant ~12 s) had one noisy rise no smaller than the one before; both were
    called diverging. A divergence that leaves its envelope, noisy or not, still is."""
    w = int(round(val.WINDOW_S / val.CONTROL_DT))

    def windows(peaks_mm):  # an envelope with these maxima per window (the runs' figures)
        return np.repeat(1e-3 * np.asarray(peaks_mm), w)

    hold = windows([3.25, 2.65, 3.51, 3.30, 1.87, 1.44, 2.36, 3.60])
    assert val._stable(_trace(hold, np.full(hold.size, 0.05)))[0]
    force = windows([33.46, 8.00, 9.90, 14.72, 19.66, 24.51, 28.35, 30.41, 32.17, 33.75, 35.23,
                     36.71, 38.10, 39.48, 40.69, 42.17, 43.20, 44.52, 45.47, 46.62])
    assert val._stable(_trace(force, np.full(force.size, 0.05)))[0]
    rng = np.random.default_rng(0)
    t10 = np.arange(10000) * val.CONTROL_DT
    diverging = 1e-3 * np.exp(t10 / 2.0) + 3e-4 * rng.standard_normal(t10.size)
    ok, why = val._stable(_trace(np.abs(diverging), np.full_like(t10, 0.05)))
    assert not ok and why == "error envelope growing"
    after_a_transient = np.where(t10 < 0.5, 0.03, 1e-3 * np.exp(t10 / 2.5))
    assert not val._stable(_trace(after_a_transient, np.full_like(t10, 0.05)))[0]
    # a steady divergence still under an earlier overshoot (30 mm for 1 s; 12 mm at the end)
    under_an_overshoot = np.where(t10 < 1.0, 0.03, 1e-3 * np.exp(t10 / 4.0))
    assert not val._stable(_trace(under_an_overshoot, np.full_like(t10, 0.05)))[0]


def test_a_singular_run_still_growing_when_its_hold_ends_is_judged_on_a_longer_hold():
    """TIAGo dual's head camera, conventional: the error envelope is still rising when the 1 s
    hold at the singular pose ends (UR10 joint-limited's wrist did so until its posture's
    fallback springs went through the null-space projector). Held 3 s longer, the run rests."""
    job, robot, setup = _erd_designed("tiago_dual:xtion_depth_optical_frame")
    r = battery.approach_singular(robot, setup, job, "conventional")
    assert r["growing_at_hold_end"] == "error envelope growing"
    assert r["stable"] and r["settle_s"] == battery.SINGULAR_SETTLE_S


def test_a_track_still_ringing_when_its_rest_ends_is_judged_on_a_longer_rest():
    """ANYmal's leg under the conventional law: its slowest mode (0.56 Hz, ζ about 0.2) is
    slower than the 1.5 s rest, so the error rises through all three of the rest's windows
    (27 → 43 mm) and read as a divergence. Held 4.5 s longer, it settles at 32 mm."""
    job, robot, setup = _erd_designed("anymal_b_simple_description/anymal:LF_FOOT")
    r = battery.track(robot, setup, job, "conventional")
    assert r["growing_at_rest_end"] == "error envelope growing"
    assert r["stable"] and r["settle_s"] == battery.TRACK_SETTLE_S
    # A track that rests within its 1.5 s is judged on it, as before: no second run.
    assert "settle_s" not in battery.track(robot, setup, job, "pid")


def test_a_hold_still_sagging_when_the_step_comes_is_judged_on_a_longer_hold():
    """PR2's stereo camera under the conventional law sags 2 mm a window through its 4 s hold
    (the d / K_o sag of an unsensed load, ρ of its rises about 1): judged on the hold alone,
    8 s longer, the rises shrink and the hold is stable; its figures stay the 4 s hold's."""
    job, robot, setup = _erd_designed("pr2:narrow_stereo_gazebo_r_stereo_camera_optical_frame")
    r = battery.hold_and_force_step(robot, setup, job, "conventional")
    assert r["hold_growing_at_end"] == "error envelope growing"
    assert r["stable"] and r["hold_settle_s"] == battery.HOLD_SETTLE_S
    assert 0.01 < r["sse_m"] < 0.03  # the sag at 4 s (16.9 mm), not at 12 s (47 mm)


def test_a_run_past_a_joint_range_is_noted():
    """Kinova's PID approach to its singular pose takes its second joint 0.29 rad past its
    URDF range (the plant has no joint stops); the record says so, as a note, not a failure.
    (Romeo small's right arm did, 1.01 rad on its wrist yaw, with the versions of numpy and
    scipy of 2026-12-21; its approach now ends inside its ranges.)"""
    from controller.validation.arms import ArmJob
    from controller.validation.verdict import range_notes

    d = importlib.import_module("controller.validation.design")
    robot = load_robot("kinova")
    r = battery.approach_singular(robot, d.design(robot), ArmJob(robot="kinova"), "pid")
    assert r["range_excess_joint"] == "j2s6s200_joint_2" and r["range_excess"] > 0.2
    assert r["stable"]
    note, = range_notes({"pid": {"singular": r}})
    assert note.startswith("singular (pid) took j2s6s200_joint_2 0.")


def test_a_run_within_the_joint_ranges_has_no_range_excess():
    robot = load_robot("ur5")
    lo, hi = robot.model.lowerPositionLimit, robot.model.upperPositionLimit
    inside = np.linspace(0.5 * lo, 0.5 * hi, 7)
    assert battery.range_excess(robot, inside) == {"range_excess": 0.0, "range_excess_joint": ""}
    out = inside.copy()
    out[3, 2] = hi[2] + 0.25
    assert battery.range_excess(robot, out) == {
        "range_excess": pytest.approx(0.25), "range_excess_joint": robot.model.names[3]}


def test_friction_at_rest_is_the_coulomb_equilibrium_of_the_springs():
    """plant._rest_with_friction: a joint whose load stays within its friction does not move,
    the others rest where spring, load and sliding friction balance (checked on random springs
    by those conditions, not by a second solver)."""
    from controller.validation.plant import _rest_with_friction

    rng = np.random.default_rng(3)
    for _ in range(5):
        A = rng.normal(size=(6, 6))
        K = A @ A.T + 0.5 * np.eye(6)
        b = 3.0 * rng.normal(size=6)
        c = np.abs(rng.normal(size=6))
        x = _rest_with_friction(K, b, c)
        r = b - K @ x  # what friction has to hold
        moving = np.abs(x) > 1e-9
        np.testing.assert_allclose(r[moving], c[moving] * np.sign(x[moving]), atol=1e-7)
        assert np.all(np.abs(r[~moving]) <= c[~moving] + 1e-7)


def test_where_two_friction_bands_overload_a_joint_the_band_is_where_friction_lets_go():
    """PR2's right arm: its pose task's band was 18.4 N, set by the upper-arm roll (1 cm of lever
    for a vertical force, 0.18 N·m of friction); two of them loaded the wrist to 137 % of its
    rating and the stiffness was raised to 192 N/m to keep the step short. Under 0.76 N friction
    held back half of conventional's displacement on the pose (1.09 N on the position task the
    arm has since its posture's stiffening went through the null-space projector), and that is
    the band now."""
    d = importlib.import_module("controller.validation.design")
    robot = _erd_arm("pr2:r_gripper_l_finger_tip_frame")
    setup = d.design(robot)
    plant = d.plant_robot(robot)
    unit = setup.force / np.linalg.norm(setup.force)
    assert d.friction_band(plant, robot.q_home, unit, setup.task.rows) > 15.0
    assert setup.friction_band < 1.5
    assert setup.friction_band == pytest.approx(d.sliding_band(
        plant, robot.q_home, unit, setup.task.rows, setup.impedance.stiffness,
        setup.posture_stiffness), rel=1e-6)
    assert battery.torque_feasibility(robot, setup)["loaded"] <= d.STEP_LOAD_MAX
    # ... and the stiffness is no longer raised for the 18.4 N band (it was 192 N/m)
    assert setup.impedance.stiffness[setup.force_axis] < 100.0
    # where two bands are within the ratings, the band is friction_band's, as before
    for name in ("ur5", "artra3"):
        arm = load_robot(name)
        s = d.design(arm)
        u = s.force / np.linalg.norm(s.force)
        assert s.friction_band == d.friction_band(d.plant_robot(arm), arm.q_home, u, s.task.rows)


def test_the_null_space_check_judges_the_null_space_part_of_the_hold_excursion():
    """alex's right arm moved 0.121 rad in the first 0.55 s of the PID hold while the task
    took out the unsensed disturbance, 0.067 rad of it in the null space: the check read the
    task's transient as null-space drift. A motion along the task's columns is no drift; one
    along null(J) is all drift."""
    from controller.validation.posture import null_basis

    robot = load_robot("panda")
    setup = val.design(robot)
    N = null_basis(robot, setup.task)
    assert N.shape[1] == 1
    J = val._jacobian(robot.model, robot.model.createData(), robot.q_home,
                      robot.frame_id)[setup.task.rows]
    along_task = np.linalg.pinv(J) @ np.full(setup.task.dim, 0.01)  # orthogonal to null(J)
    s = np.linspace(0.0, 1.0, 50)[:, None]
    qs = robot.q_home + s * along_task
    excursion, null = battery._hold_excursion(robot, setup, qs)
    assert excursion == pytest.approx(np.max(np.abs(along_task))) and null < 1e-12
    qs = robot.q_home + s * 0.2 * N[:, 0]
    excursion, null = battery._hold_excursion(robot, setup, qs)
    assert null == pytest.approx(excursion) == pytest.approx(0.2 * np.max(np.abs(N)))


def test_the_verdict_names_a_loop_the_urdf_damping_slows():
    """TIAGo pro's right gripper: the design judges its loop on a plant without friction or
    damping (PID's slowest mode 3.2 s); with the URDF's joint damping (1000 N·s/m on the torso
    lift) the battery's plants have, the same loop decays in about 28 s, and its 10 s force step
    reads 29 % off K_o. The record carries both figures and a failure read that way says so;
    the Panda, whose URDF damping is 0.003, is as the design saw it."""
    d = importlib.import_module("controller.validation.design")
    verdict = importlib.import_module("controller.validation.verdict")
    job = _erd_job("tiago_pro:gripper_right_fingertip_left_link")
    robot = job.load()
    decay = verdict.decay_with_plant_damping(robot, d.design(robot))
    assert 2.0 < decay["design_plant"] < 5.0 and 20.0 < decay["with_urdf_damping"] < 40.0
    assert verdict._slow_note(decay).startswith(" (the PID loop's slowest mode decays in 2")
    panda = load_robot("panda")
    decay = verdict.decay_with_plant_damping(panda, d.design(panda))
    assert decay["with_urdf_damping"] == pytest.approx(decay["design_plant"], rel=0.05)
    assert verdict._slow_note(decay) == ""
