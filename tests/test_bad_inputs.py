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
