"""URDFs that used to crash, hang or be misread by Pinocchio's parser (issue 10, section 2).

Each case starts from the paper's arm (``urdf/artra3.urdf``) or a generated chain and breaks one
thing; :func:`controller.load_urdf` must refuse it with one :class:`UrdfError` naming the file
and the element or value at fault, before Pinocchio sees it (``controller/urdf_check.py``).
What each did before the check is in the case's comment.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest

from controller import ConfigError, UrdfError, load_robot, load_urdf
from controller.config import load_config
from controller.robots import MAX_TORQUE_LIMIT, URDF_DIR, example_robot_data_dir
from controller.urdf_check import MAX_ATTRIBUTES, MAX_CHAIN, MAX_LINKS

ARTRA = (URDF_DIR / "artra3.urdf").read_text()


def _link(name: str) -> str:
    return (f'<link name="{name}"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" '
            'izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>\n')


def _joint(name: str, parent: str, child: str) -> str:
    return (f'<joint name="{name}" type="revolute"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>'
            '<limit effort="10" velocity="1" lower="-1" upper="1"/></joint>\n')


def _chain(n: int) -> str:
    return ('<robot name="chain">' + "".join(_link(f"l{i}") for i in range(n))
            + "".join(_joint(f"j{i}", f"l{i - 1}", f"l{i}") for i in range(1, n)) + "</robot>")


# a -> b -> c -> b: link b has two parents. Pinocchio 3.x/4.1 recursed for ever (segfault).
CYCLE = ('<robot name="cycle">' + _link("a") + _link("b") + _link("c") + _joint("jb", "a", "b")
         + _joint("jc", "b", "c") + _joint("ja", "c", "b") + "</robot>")
# a -> b, and c <-> d: a cycle off the tree. Pinocchio silently dropped c and d (nv = 1).
DETACHED_CYCLE = ('<robot name="cycle">' + _link("a") + _link("b") + _link("c") + _link("d")
                  + _joint("j1", "a", "b") + _joint("j2", "c", "d") + _joint("j3", "d", "c")
                  + "</robot>")


def _forearm(text: str, old: str, new: str) -> str:
    """Replace the first ``old`` after the elbow joint (the forearm's inertial)."""
    head, sep, tail = text.partition('<joint name="elbow"')
    assert old in tail, old
    return head + sep + tail.replace(old, new, 1)


def _ixx(value: str):
    return lambda t: _forearm(t, 'ixx="0.0012"', f'ixx="{value}"')


#: (case, the URDF text, text the message must contain)
CASES = [
    ("kinematic cycle (a segfault)", lambda t: CYCLE, "link 'b' is the child of two joints"),
    ("cycle off the tree (silently dropped)", lambda t: DETACHED_CYCLE,
     "kinematic cycle: links 'c', 'd' are not reachable from the root link 'a'"),
    ("joint joining a link to itself", lambda t: t.replace(
        '<child link="forearm"/>', '<child link="upper_arm"/>', 1), "to itself"),
    ("two root links", lambda t: t.replace("</robot>", _link("loose") + "</robot>"),
     "2 root links"),
    ("joint to an undeclared link", lambda t: t.replace(
        '<child link="forearm"/>', '<child link="forarm"/>', 1), "'forarm' is not declared"),
    ("4 500-link chain, 1.4 MB (a segfault)", lambda t: _chain(4500),
     f"4500 links; refusing URDFs with more than {MAX_LINKS}"),
    ("chain deeper than the cap", lambda t: _chain(MAX_CHAIN + 1),
     f"a chain of more than {MAX_CHAIN} links"),
    ("200 000 attributes on one element (207 s)", lambda t: t.replace(
        '<link name="tool"', '<link name="tool" ' + " ".join(
            f'a{i}="{i}"' for i in range(200_000)), 1),
     f"<link name='tool'> has 200001 attributes; refusing more than {MAX_ATTRIBUTES}"),
    ("ixx = nan (read as 0)", _ixx("nan"), "link 'forearm': <inertia ixx=\"nan\"> is not a finite"),
    ("ixx = 0,0012 (read as 0)", _ixx("0,0012"), "(use '.' as the decimal separator)"),
    ("ixx = 1e999", _ixx("1e999"), "overflows a double"),
    ("huge mass", lambda t: t.replace('<mass value="1.4"/>', '<mass value="1e300"/>', 1),
     "a mass 0 to 100000 kg"),
    ("zero joint axis (singular M)", lambda t: t.replace(
        'axis xyz="0 1 0"', 'axis xyz="0 0 0"', 1), "has zero length"),
    ("joint axis of two numbers", lambda t: t.replace(
        'axis xyz="0 1 0"', 'axis xyz="0 1"', 1), "needs 3 numbers"),
    ("effort 1e300", lambda t: t.replace('effort="120"', 'effort="1e300"', 1),
     f"valid: 0 to {MAX_TORQUE_LIMIT:g} [N·m or N]"),
    ("negative effort", lambda t: t.replace('effort="120"', 'effort="-120"', 1),
     "out of range"),
    ("offset of 1e9 m", lambda t: t.replace('<origin xyz="0 0 0.5"', '<origin xyz="0 0 1e9"', 1),
     "is beyond ±1000 m"),
    ("upper limit below lower", lambda t: t.replace('lower="-2.9"', 'lower="3.5"', 1),
     "the upper limit is below the lower one"),
    ("negative damping", lambda t: t.replace("<limit ", '<dynamics damping="-1"/><limit ', 1),
     "<dynamics damping=\"-1\"> is out of range"),
    ("not a robot", lambda t: "<robotx/><!-- <robot -->", "not <robot>"),
]


def test_the_cases_break_what_they_say():
    """Each edit of the paper's arm really changes the file (a silent no-op would pass)."""
    for case, transform, _ in CASES:
        assert transform(ARTRA) != ARTRA, case


@pytest.mark.parametrize(("case", "transform", "needle"), CASES, ids=[c[0] for c in CASES])
def test_bad_urdf_tree_or_number_is_refused_naming_file_and_element(tmp_path, case, transform,
                                                                    needle):
    path = tmp_path / "bad.urdf"
    path.write_text(transform(ARTRA))
    t0 = time.perf_counter()
    with pytest.raises(UrdfError) as info:
        load_urdf(path, frame="tool")
    msg = str(info.value)
    assert str(path) in msg and needle in msg, msg
    assert time.perf_counter() - t0 < 30.0  # [s] refused quickly (the attributes took 207 s)


def test_crashing_urdfs_are_refused_in_a_child_process(tmp_path):
    """The two URDFs that segfaulted Pinocchio, loaded in a child: a regression of the check
    shows as a failed test, not as a crashed test run."""
    for name, text in (("cycle.urdf", CYCLE), ("chain.urdf", _chain(4500))):
        (tmp_path / name).write_text(text)
    code = textwrap.dedent(f"""
        from controller import UrdfError, load_urdf
        for name in ("cycle.urdf", "chain.urdf"):
            try:
                load_urdf({str(tmp_path)!r} + "/" + name, frame="l1")
            except UrdfError as exc:
                print("refused", exc.reason)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("refused") == 2, out.stdout


def test_effort_of_zero_still_asks_for_a_torque_limit(tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_text(ARTRA.replace('effort="120"', 'effort="0"'))
    with pytest.raises(ConfigError, match="torque_limit"):
        load_urdf(path, frame="tool")
    assert load_urdf(path, frame="tool", torque_limit=50.0).nv == 3


def test_implausible_torque_limit_is_refused_from_python_and_toml(tmp_path):
    robot = load_robot("artra2")
    with pytest.raises(ConfigError, match=r"implausible; valid: finite, > 0 and <= 100000 N·m"):
        robot.with_torque_limit(1e300)
    path = tmp_path / "arm.urdf"
    path.write_text(ARTRA)
    with pytest.raises(ConfigError, match="implausible"):
        load_urdf(path, frame="tool", torque_limit=[120.0, 2e5, 120.0])
    toml = tmp_path / "c.toml"
    toml.write_text(textwrap.dedent("""
        [robot]
        name = "artra2"
        torque_limit_nm = 1e300
        [task]
        axes = "xz"
        [impedance]
        inertia_kg = [1.2, 2.0]
        frequency_hz = [1.2, 1.0]
        damping_ratio = [0.2, 0.4]
    """))
    with pytest.raises(ConfigError) as info:
        load_config(toml)
    msg = str(info.value)
    assert "c.toml" in msg and "[robot].torque_limit_nm" in msg and "<= 100000 N·m" in msg, msg


def test_robot_torque_limit_is_read_only():
    robot = load_robot("artra2")
    with pytest.raises(ValueError):
        robot.torque_limit[:] = 30.0


def test_every_example_robot_data_urdf_passes_the_check():
    """No URDF of example-robot-data that Pinocchio can build is refused by the check (ur3.urdf
    is an empty xacro leftover Pinocchio refuses too)."""
    from controller.urdf_check import check_urdf_tree

    refused = {}
    for path in sorted(example_robot_data_dir().rglob("*.urdf")):
        try:
            check_urdf_tree(path, path.read_text())
        except UrdfError as exc:
            refused[str(path.relative_to(example_robot_data_dir()))] = exc.reason
    # romeo_laas_small: a non-PSD inertia on a moving link (its leg's): refused here, and by
    # load_urdf only for a chain that moves that link (test below).
    assert set(refused) <= {"ur_description/urdf/ur3.urdf",
                            "romeo_description/urdf/romeo_laas_small.urdf"}, refused
    assert "ur_description/urdf/ur3.urdf" in refused


def test_a_bad_inertia_is_refused_only_where_the_arm_moves_it():
    """Romeo's LAAS model: its left hip's inertia has a principal moment of −0.0027 kg·m². The
    arm to the left gripper locks that leg to the base (the inertia never enters M(q)); the
    leg's own chain moves it and is refused, naming the link."""
    path = example_robot_data_dir() / "romeo_description/urdf/romeo_laas_small.urdf"
    arm = load_urdf(path, frame="LArm_effector")
    assert any("LHipPitch_link" in note and "fixed base" in note for note in arm.notes)
    with pytest.raises(UrdfError, match="link 'LHipPitch_link': rotational inertia is not "
                                        "positive semi-definite"):
        load_urdf(path, frame="LAnkleRollCollision_shape")


def test_a_chain_at_the_caps_loads(tmp_path):
    path = tmp_path / "chain.urdf"
    path.write_text(_chain(MAX_CHAIN))
    assert load_urdf(path, frame=f"l{MAX_CHAIN - 1}").nv == MAX_CHAIN - 1


def test_fixed_base_inertia_is_not_required_to_be_positive_semi_definite(tmp_path):
    """The root link's inertia never enters M(q) (Romeo's small model has a non-PSD trunk)."""
    text = ARTRA.replace('ixx="', 'ixx="-5" old_ixx="', 1)  # the first link: the base
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    assert load_urdf(path, frame="tool").nv == 3
