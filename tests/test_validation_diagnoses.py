"""controller.validation: the split from bench/validate.py, diagnoses, --urdf-dir, the MuJoCo plant.

The battery is cut to a fraction of a second per phase (module constants of
controller.validation.battery, read at call time); the figures asserted are either pinned from
the code before the split or the diagnoses themselves, never the full battery's pass/fail.
"""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

import bench.validate as val
from controller import load_robot
from controller.robots import URDF_DIR
from controller.validation import ArmJob, battery, design, plant_for
from controller.validation.discover import jobs_for_urdf, urdf_dir_jobs

TINY = {"HOLD_S": 0.6, "FORCE_S": 0.6, "TRACK_S": 0.3, "TRACK_REST_S": 0.3, "SINGULAR_S": 0.3}


@pytest.fixture
def tiny_battery(monkeypatch):
    for name, value in TINY.items():
        monkeypatch.setattr(battery, name, value)


@pytest.fixture(scope="module")
def pendulum():
    return load_robot("double_pendulum")


# --- the split keeps the names and the figures ------------------------------------------------

def test_bench_validate_reexports_the_library_names_unchanged():
    import importlib

    design_mod = importlib.import_module("controller.validation.design")  # the package's
    # ``design`` attribute is the function

    assert val.design is design_mod.design and val.plant_for is design_mod.plant_for
    assert val._controller is design_mod.controller_for
    assert val.validate_arm is battery.validate_arm and val.summarise is battery.summarise
    assert val.ArmJob is ArmJob and val.CONTROL_DT == 1e-3 and val.PHYSICS_DT == 5e-4


def test_split_keeps_the_figures_of_the_code_before_it(tiny_battery, pendulum):
    """Pinned from commit 564dd80 (bench/validate.py before the split), same tiny battery."""
    setup = design(pendulum)
    job = ArmJob(robot="double_pendulum")
    pid = battery.hold_and_force_step(pendulum, setup, job, "pid")
    conv = battery.track(pendulum, setup, job, "conventional")
    assert pid["sse_m"] == pytest.approx(0.000763126998433982, rel=1e-9)
    assert pid["stiffness_realised"] == pytest.approx(90.77120102018847, rel=1e-9)
    assert pid["peak_tau_ratio"] == pytest.approx(0.6231591238992883, rel=1e-9)
    assert conv["rms_m"] == pytest.approx(0.0009277166286158209, rel=1e-9)


# --- diagnoses, never crashes ---------------------------------------------------------------

class _BlowingUp:
    """A plant that goes non-finite after a few steps whatever the torque (a plant blow-up)."""

    def __init__(self, arm, steps=5):
        self._arm, self._left = arm, steps

    def __getattr__(self, name):
        return getattr(self._arm, name)

    def step(self, tau, dt):
        self._arm.step(tau, dt)
        self._left -= 1
        if self._left <= 0:
            self._arm.q[:] = np.nan


def test_a_plant_that_blows_up_alone_is_plant_unstable_and_never_blamed_on_friction(
        tiny_battery, monkeypatch):
    real = battery.plant_for
    monkeypatch.setattr(battery, "plant_for", lambda *a, **k: _BlowingUp(real(*a, **k)))
    rec = battery.validate_arm(ArmJob(robot="double_pendulum"))
    assert rec["status"] == "fail" and rec["cause"] == "plant_unstable"
    assert rec["reason"].startswith("plant_unstable: ")
    assert "diverges with zero torque" in rec["reason"]
    assert {d["cause"] for d in rec["diagnoses"]} == {"plant_unstable"}
    assert "friction" not in " ".join(rec["failures"])


def test_a_diverging_run_is_diverged_and_its_figures_are_not_judged(tiny_battery, pendulum):
    """A closed loop that diverges (the law's, the plant alone is fine): ``diverged``; the
    infinite errors and zero motion of that run are not turned into friction or stiffness
    failures."""
    setup = design(pendulum)
    ok = {"stable": True, "finite": True, "sse_m": 2e-3, "stiffness_error_pct": 1.0,
          "displacement_m": 0.05, "peak_tau_ratio": 0.3, "saturation": 0.0,
          "null_drift_rad": 0.0}
    bad = {**battery._run_defaults("hold_force"), "stable": False, "finite": False,
           "unstable_reason": "force step: non-finite state or torque"}
    track = {"stable": True, "rms_m": 1e-3, "peak_tau_ratio": 0.3, "saturation": 0.0}
    sing = {"stable": True, "peak_tau_ratio": 0.3, "saturation": 0.0, "cond_end": 1e-3}
    runs = {m: {"hold_force": dict(bad if m == "pd" else ok), "track": dict(track),
                "singular": dict(sing)} for m in battery.MODES}
    runs["pid"]["hold_force"]["sse_m"] = 1e-5
    rec = battery.summarise(ArmJob(robot="double_pendulum"), pendulum, setup, runs, 0.0)
    assert rec["status"] == "fail" and rec["cause"] == "diverged"
    assert rec["reason"] == ("diverged: hold_force (pd) not stable: force step: non-finite state "
                             "or torque")
    assert [d["cause"] for d in rec["diagnoses"]] == ["diverged"]
    assert "friction" not in rec["reason"]
    # A finite run that lost stability while the torque saturated says how much it did.
    runs["pd"]["hold_force"] = {**ok, "stable": False, "saturation": 0.674,
                                "unstable_reason": "joint speed 40.6 rad/s >= 20"}
    rec = battery.summarise(ArmJob(robot="double_pendulum"), pendulum, setup, runs, 0.0)
    assert rec["reason"] == ("diverged: hold_force (pd) not stable: joint speed 40.6 rad/s >= 20; "
                             "torque saturated on 67 % of its cycles")


def test_a_real_closed_loop_divergence_is_found(tiny_battery, pendulum):
    """Target inertia far above twice the endpoint mass: the acceleration loop diverges."""
    import dataclasses

    from controller import TargetImpedance

    setup = design(pendulum)
    big = TargetImpedance.from_frequency(setup.impedance.inertia * 400.0, 1.0, 0.4)
    setup = dataclasses.replace(setup, impedance=big)
    out = battery.hold_and_force_step(pendulum, setup, ArmJob(robot="double_pendulum"), "pid")
    assert not out["stable"]
    assert battery._run_cause("hold_force", out, plant_unstable="") == "diverged"


def test_an_exception_inside_a_run_is_a_recorded_failure_and_the_battery_goes_on(monkeypatch):
    calls = []

    def fake(test):
        def run(robot, setup, job, mode):
            calls.append((test, mode))
            if test == "track" and mode == "pd":
                raise RuntimeError("boom in the\ntracking run")
            if test == "hold_force":
                return {"stable": True, "finite": True, "sse_m": 1e-2 if mode == "conventional"
                        else 1e-5, "stiffness_error_pct": 1.0, "displacement_m": 1.0,
                        "peak_tau_ratio": 0.3, "saturation": 0.0, "null_drift_rad": 0.0}
            if test == "track":
                return {"stable": True, "finite": True, "rms_m": 1e-3, "peak_tau_ratio": 0.3,
                        "saturation": 0.0}
            return {"stable": True, "finite": True, "peak_tau_ratio": 0.3, "saturation": 0.0,
                    "cond_end": 1e-3}
        return run

    monkeypatch.setattr(battery, "RUNS", {t: fake(t) for t in ("hold_force", "track",
                                                               "singular")})
    rec = battery._safe_validate(ArmJob(robot="double_pendulum"))
    assert len(calls) == 9  # every run ran, the one that raised included
    assert rec["status"] == "fail" and rec["cause"] == "error"
    assert rec["reason"] == ("error: track (pd) not stable: raised RuntimeError: boom in the "
                             "tracking run")
    assert rec["runs"]["pd"]["track"]["error"] == "RuntimeError: boom in the tracking run"


def test_torque_infeasibility_is_reported_before_any_run(monkeypatch, pendulum):
    weak = pendulum.with_torque_limit(0.5 * np.max(np.abs(
        __import__("pinocchio").computeGeneralizedGravity(
            pendulum.model, pendulum.model.createData(), pendulum.q_home))))
    monkeypatch.setattr(ArmJob, "load", lambda self: weak)
    monkeypatch.setattr(battery, "RUNS", {})  # a run would fail the test: there is none
    rec = battery.validate_arm(ArmJob(robot="double_pendulum"))
    assert rec["status"] == "refused" and rec["cause"] == "torque_infeasible"
    assert rec["reason"].startswith("gravity at home needs ")
    assert "% of " in rec["reason"] and "'s rating (" in rec["reason"]
    assert rec["torque"]["gravity"] > 1.0


# --- --urdf-dir -------------------------------------------------------------------------------

FLOATING = """<robot name="flyer">
  <link name="world"/>
  <link name="base"><inertial><mass value="1"/>
    <inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="root" type="floating"><parent link="world"/><child link="base"/></joint>
  <link name="tip"><inertial><mass value="1"/>
    <inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="tip"/><axis xyz="0 0 1"/>
    <limit effort="10" velocity="1" lower="-1" upper="1"/></joint>
</robot>
"""
#: Well-formed, with a moving chain, but the loader refuses it: a moving body without mass.
MASSLESS = FLOATING.replace('type="floating"', 'type="fixed"').replace(
    '<inertial><mass value="1"/>\n    <inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" '
    'iyz="0"/></inertial></link>\n  <joint name="j1"', '</link>\n  <joint name="j1"')


@pytest.fixture
def urdf_dir(tmp_path):
    (tmp_path / "good.urdf").write_text((URDF_DIR / "artra2.urdf").read_text())
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "broken.urdf").write_text('<robot name="x"><link name="a"/>\n<joint ')
    (tmp_path / "floating.urdf").write_text(FLOATING)
    (tmp_path / "massless.urdf").write_text(MASSLESS)
    return tmp_path


def test_urdf_dir_finds_one_arm_per_chain_and_refuses_what_cannot_be_an_arm(urdf_dir):
    jobs = {j.label: j for j in urdf_dir_jobs(urdf_dir)}
    assert set(jobs) == {"good", "broken", "floating", "massless"}
    assert jobs["good"].frame == "tool" and jobs["good"].refused is None
    assert jobs["broken"].refused.startswith("not a readable XML file")
    assert jobs["floating"].refused.startswith("floating base: joint 'root' is floating")
    assert jobs["massless"].refused.endswith("other than joints that move no mass (no "
                                             "<inertial> below them)")


def test_a_toml_next_to_the_urdf_names_frame_and_home(tmp_path):
    urdf = tmp_path / "arm.urdf"
    urdf.write_text((URDF_DIR / "artra2.urdf").read_text())
    (tmp_path / "arm.toml").write_text('frame = "tool"\nbase = "base_link"\nhome = [0.3, 0.6]\n')
    (job,) = jobs_for_urdf(urdf)
    assert (job.frame, job.base, job.home) == ("tool", "base_link", (0.3, 0.6))
    np.testing.assert_allclose(job.load().q_home, [0.3, 0.6])
    (tmp_path / "arm.toml").write_text('home = "up"\n')
    (bad,) = jobs_for_urdf(urdf)
    assert bad.refused == "arm.toml: 'frame' (a string) is required"


def test_a_toml_locks_joints_and_gives_torque_limits(tmp_path):
    urdf = tmp_path / "arm.urdf"
    urdf.write_text((URDF_DIR / "artra3.urdf").read_text())
    (tmp_path / "arm.toml").write_text(
        'frame = "tool"\nlock = {shoulder_yaw = 0.2}\ntorque_limit = [40, 30]\n')
    (job,) = jobs_for_urdf(urdf)
    robot = job.load()
    assert robot.locked == ("shoulder_yaw",) and robot.nv == 2
    np.testing.assert_allclose(robot.torque_limit, [40, 30])
    (tmp_path / "arm.toml").write_text('frame = "tool"\nlock = 3\n')
    (bad,) = jobs_for_urdf(urdf)
    assert bad.refused.startswith("arm.toml: 'lock' must be")


def test_discovery_locks_grippers_and_refuses_a_mimic_of_a_missing_joint():
    from controller.robots import example_robot_data_dir

    erd = example_robot_data_dir()
    (panda,) = jobs_for_urdf(erd / "panda_description/urdf/panda.urdf")  # fingers: one arm
    assert panda.lock == (("panda_finger_joint1", None),)
    assert panda.load().nv == 7
    pr2 = {j.frame: j for j in jobs_for_urdf(erd / "pr2_description/urdf/pr2.urdf")}
    assert pr2["l_gripper_l_finger_tip_frame"].load().nv == 8
    (alex,) = jobs_for_urdf(erd / "alex_description/urdf/alex_psyonic_hands.urdf")
    assert alex.refused == ("joint 'Left_index_q2' mimics 'index_q1', which the URDF does not "
                            "have (Pinocchio refuses the file)")


def test_a_wheel_is_refused_and_a_massless_gripper_joint_is_locked():
    """TIAGo's wheel spins about its own origin: no position task (the sweep raised a numpy
    error for its one-joint chain). Romeo's LAAS gripper joint moves a link without mass: the
    chain to the hand stops before it instead of being refused for a singular M(q)."""
    from controller.robots import example_robot_data_dir

    erd = example_robot_data_dir()
    wheel = next(j for j in jobs_for_urdf(erd / "tiago_description/robots/tiago.urdf")
                 if j.frame == "wheel_left_link")
    rec = battery._safe_validate(dataclasses.replace(wheel, transmissions="ignore"))
    assert rec["status"] == "refused"
    assert rec["reason"].startswith("the chain cannot move frame 'wheel_left_link' at home")
    # By default it is refused sooner: its URDF declares it velocity-controlled.
    assert "wheel_left_joint (VelocityJointInterface)" in battery._safe_validate(wheel)["reason"]
    romeo = {j.frame: j for j in jobs_for_urdf(
        erd / "romeo_description/urdf/romeo_laas_small.urdf")}
    assert ("l_gripper_joint", None) in romeo["LArm_effector"].lock
    assert romeo["LArm_effector"].load().nv == 8


def test_the_massless_joints_of_a_deep_chain_are_found_without_recursion():
    """Discovery reads the raw XML before the loader's caps: a 5000-link chain must not raise
    RecursionError; its last joint, to a link without mass, is the one massless joint."""
    import xml.etree.ElementTree as ET

    from controller.validation.discover import massless_joints

    n = 5000
    links = "".join(f'<link name="l{i}"><inertial><mass value="1"/></inertial></link>'
                    for i in range(n)) + '<link name="tip"/>'
    joints = "".join(f'<joint name="j{i}" type="revolute"><parent link="l{i - 1}"/>'
                     f'<child link="l{i}"/></joint>' for i in range(1, n))
    joints += f'<joint name="jtip" type="revolute"><parent link="l{n - 1}"/><child link="tip"/></joint>'
    assert massless_joints(ET.fromstring(f"<robot>{links}{joints}</robot>")) == ("jtip",)


def test_friction_no_stable_stiffness_can_measure_is_refused_before_any_run(monkeypatch):
    """Allegro's URDF gives its fingers 5–12 N·m of friction against 15 N·m ratings: two
    friction bands at the fingertip (131 N) would move it 6.6 m at the stiffest stable K_o, a
    hundred times its 5.7 cm reach. The battery ran and read 9000 % stiffness errors."""
    from controller.robots import example_robot_data_dir

    monkeypatch.setattr(battery, "RUNS", {})  # a run would fail the test: there is none
    hand = example_robot_data_dir() / "allegro_hand_description/urdf/allegro_left_hand.urdf"
    finger = next(j for j in jobs_for_urdf(hand) if j.frame == "link_3.0_tip")
    rec = battery.validate_arm(finger)
    assert rec["status"] == "refused" and rec["cause"] == "friction_stuck"
    assert rec["reason"].startswith("friction beyond any stable stiffness: the force step (131 N")
    assert "beyond its 0.0567 m reach" in rec["reason"]


def test_cli_urdf_dir_records_pass_fail_and_refused_with_reasons(tiny_battery, urdf_dir,
                                                                  tmp_path, capsys):
    from bench.cli import main

    out = tmp_path / "dir.json"
    code = main(["validate", "--urdf-dir", str(urdf_dir), "--json", str(out), "--jobs", "1",
                 "--quiet"])
    doc = json.loads(out.read_text())
    arms = {a["name"]: a for a in doc["arms"]}
    for a in arms.values():
        for key in ("name", "urdf", "frame", "locked", "home", "status", "reason",
                    "stiffness_error_pct", "sse_m", "sse_ratio"):
            assert key in a, (a["name"], key)
        assert a["status"] in ("pass", "fail", "refused")
        assert a["status"] == "pass" or (a["reason"] and "\n" not in a["reason"])
        assert a["locked"] == []
    assert arms["good"]["status"] in ("pass", "fail") and arms["good"]["frame"] == "tool"
    assert arms["good"]["urdf"].endswith("good.urdf") and len(arms["good"]["home"]) == 2
    assert arms["broken"]["status"] == "refused"
    assert arms["floating"]["status"] == "refused" and "floating base" in arms["floating"]["reason"]
    assert arms["massless"]["status"] == "refused" and "mass" in arms["massless"]["reason"]
    assert doc["counts"]["refused"] == 3
    # Where it ran, with the versions a verdict can depend on (a verdict flipped with them once).
    import numpy
    import scipy

    packages = doc["machine"]["packages"]
    assert packages["numpy"] == numpy.__version__ and packages["scipy"] == scipy.__version__
    assert packages["pin"] and packages["proxsuite"] and packages["example-robot-data"]
    printed = capsys.readouterr().out
    assert "Traceback" not in printed and "REFUSED  floating: floating base" in printed
    assert code == 1


# --- the MuJoCo plant -------------------------------------------------------------------------

def test_the_battery_runs_on_the_mujoco_plant_for_a_small_arm(tiny_battery, pendulum):
    from rt.mujoco_sim import MujocoArm

    setup = design(pendulum)
    job = ArmJob(robot="double_pendulum", plant="mujoco")
    assert isinstance(plant_for(pendulum, setup, "nominal", 0, plant="mujoco"), MujocoArm)
    out = battery.hold_and_force_step(pendulum, setup, job, "pid")
    assert out["finite"] and out["stable"], out.get("unstable_reason")
    assert math.isfinite(out["stiffness_error_pct"]) and out["sse_m"] < 5e-3


def test_a_variant_the_mujoco_plant_rejects_is_an_error_not_a_refusal(monkeypatch):
    """The variants are applied to MuJoCo's model (rt.mujoco_model.apply_steps); if that mapping
    is broken (here: switched off) the arm still builds, so the variant's record is the
    battery's ``error``, never a refusal that would hide it."""
    import rt.mujoco_sim

    monkeypatch.setattr(rt.mujoco_sim, "apply_steps", lambda spec, robot, steps: None)
    rec = battery._safe_validate(ArmJob(robot="artra2", variant="payload_5kg", plant="mujoco"))
    assert rec["status"] == "fail" and rec["cause"] == "error" and rec["plant"] == "mujoco"
    assert rec["reason"].startswith("error: mujoco plant, variant payload_5kg: ")
    assert "disagrees with Pinocchio" in rec["reason"]


def test_an_unknown_plant_is_refused_with_the_choices(pendulum):
    from controller.errors import ConfigError

    with pytest.raises(ConfigError, match="pinocchio, mujoco"):
        plant_for(pendulum, design(pendulum), "nominal", 0, plant="bullet")


def test_readme_and_docs_name_the_library_home():
    root = Path(__file__).resolve().parents[1]
    assert "controller.validation" in (root / "docs" / "VALIDATION.md").read_text()


def test_cli_sets_the_base_locks_home_and_torque_limits_of_a_urdf(capsys):
    from bench import cli
    from bench.validate import jobs_from_args

    parser = cli.build_parser()
    urdf = str(URDF_DIR / "artra3.urdf")
    args = parser.parse_args(["validate", "--urdf", urdf, "--frame", "tool", "--lock",
                              "shoulder_yaw=0.1", "--home", "0.3,0.6", "--torque-limit", "90,40"])
    (job,) = jobs_from_args(args)
    robot = job.load()
    assert robot.locked == ("shoulder_yaw",) and robot.locked_values["shoulder_yaw"] == (0.1,)
    np.testing.assert_allclose(robot.q_home, [0.3, 0.6])
    np.testing.assert_allclose(robot.torque_limit, [90, 40])
    with pytest.raises(SystemExit):
        parser.parse_args(["validate", "--urdf", urdf, "--frame", "tool", "--lock", "a=up"])
    assert "the value of 'a' must be a finite number" in capsys.readouterr().err
    with pytest.raises(Exception, match="--home set the arm of --urdf PATH"):
        jobs_from_args(parser.parse_args(["validate", "--home", "1,2"]))
    assert job.transmissions == "lock"
    (job,) = jobs_from_args(parser.parse_args(["validate", "--urdf", urdf, "--frame", "tool",
                                               "--transmissions", "ignore"]))
    assert job.transmissions == "ignore"
    with pytest.raises(Exception, match="--transmissions set the arm of --urdf PATH"):
        jobs_from_args(parser.parse_args(["validate", "--transmissions", "ignore"]))


def test_a_figure_read_with_the_integral_at_its_bound_says_so(tiny_battery, pendulum):
    """PR2's left fingertip read 46 % off K_o with its PID integral at the anti-windup bound on
    z and rx through the force step (the stiffened posture, projected at home, resists 11 cm
    away): the run records the axes where the integral sat at its bound, and the verdict names
    them, so that the figure is read as the bound's, not the law's."""
    import dataclasses

    setup = design(pendulum)
    tight = dataclasses.replace(setup.compensator, integral_limit=1e-3)
    out = battery.hold_and_force_step(pendulum, dataclasses.replace(setup, compensator=tight),
                                      ArmJob(robot="double_pendulum"), "pid")
    assert out["integral_at_bound"]["force step"] == setup.task.labels
    free = battery.hold_and_force_step(pendulum, setup, ArmJob(robot="double_pendulum"), "pid")
    assert free["integral_at_bound"] == {"hold": [], "force step": []}

    ok = {"stable": True, "finite": True, "sse_m": 2e-3, "stiffness_error_pct": 1.0,
          "displacement_m": 0.05, "peak_tau_ratio": 0.3, "saturation": 0.0,
          "null_drift_rad": 0.0}
    track = {"stable": True, "rms_m": 1e-3, "peak_tau_ratio": 0.3, "saturation": 0.0}
    sing = {"stable": True, "peak_tau_ratio": 0.3, "saturation": 0.0, "cond_end": 1e-3}
    runs = {m: {"hold_force": dict(ok), "track": dict(track), "singular": dict(sing)}
            for m in battery.MODES}
    runs["pid"]["hold_force"].update(sse_m=1e-5, stiffness_error_pct=46.0,
                                     integral_at_bound={"hold": [], "force step": ["z", "rx"]})
    rec = battery.summarise(ArmJob(robot="double_pendulum"), pendulum, setup, runs, 0.0)
    assert rec["reason"].endswith("(the PID integral at its anti-windup bound on z, rx: "
                                  "design.integral_limits)")
