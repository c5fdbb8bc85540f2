"""Loading arms: any URDF by path, any ``example-robot-data`` arm or the paper's arm by short name.

A :class:`Robot` bundles what the controller needs from a description: the Pinocchio model, the
control-point (end-effector) frame, the wrist force-sensor frame, the torque limits and a
sensible, non-singular home configuration. Only the kinematic/dynamic model is built: meshes are
never loaded.
"""

from __future__ import annotations

import dataclasses
import os
import sysconfig
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from controller.errors import ConfigError, FrameNotFoundError, RobotNotFoundError, UrdfError
from controller.urdf_check import MAX_EFFORT, MAX_URDF_BYTES, check_urdf_tree

#: Directory of the project's own URDFs (``urdf/`` beside the packages).
URDF_DIR = Path(__file__).resolve().parent.parent / "urdf"

#: Largest torque limit accepted, from a URDF's effort or given [N·m] (``urdf_check.MAX_EFFORT``).
MAX_TORQUE_LIMIT = MAX_EFFORT


@dataclasses.dataclass(frozen=True, eq=False)
class Robot:
    """An arm as the controller (or a simulated plant) sees it.

    Attributes:
        name: Short name or file stem.
        model: Pinocchio model (locked joints already removed).
        frame: Name of the control-point frame (the endpoint, ``X`` in the paper).
        frame_id: Its Pinocchio frame id.
        sensor_frame: Name of the wrist force-sensor frame (the control frame if none is given).
        sensor_frame_id: Its Pinocchio frame id.
        torque_limit: Actuator torque limit per joint [N·m], shape ``(nv,)``, read-only
            (:meth:`with_torque_limit` makes an arm with another one).
        q_home: A non-singular start configuration, shape ``(nq,)``.
        urdf_path: Where the model came from.
    """

    name: str
    model: pin.Model
    frame: str
    frame_id: int
    sensor_frame: str
    sensor_frame_id: int
    torque_limit: np.ndarray
    q_home: np.ndarray
    urdf_path: Path

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    @property
    def nv(self) -> int:
        return int(self.model.nv)

    def copy_model(self) -> pin.Model:
        """A deep copy of the model, e.g. to perturb it into a plant variant."""
        return pin.Model(self.model)

    def with_model(self, model: pin.Model, name: str | None = None) -> Robot:
        """The same arm (frames, limits, home) on another model of the same structure."""
        if model.nq != self.model.nq or model.nv != self.model.nv:
            raise ConfigError(name or self.name, "variant model must keep nq and nv")
        return dataclasses.replace(self, model=model, name=name or self.name)

    def with_torque_limit(self, limit: Sequence[float] | float | np.ndarray) -> Robot:
        """The same arm with another actuator torque limit (per joint or one for all) [N·m].

        Raises:
            ConfigError: a limit that is not finite, positive and at most
                :data:`MAX_TORQUE_LIMIT` on every joint, naming them.
        """
        return dataclasses.replace(
            self, torque_limit=_torque_limit(self.urdf_path, self.model, limit))

    def __repr__(self) -> str:
        return (
            f"Robot({self.name!r}, nq={self.nq}, nv={self.nv}, frame={self.frame!r}, "
            f"sensor_frame={self.sensor_frame!r}, torque_limit={np.round(self.torque_limit, 1)} N·m)"
        )


def example_robot_data_dir() -> Path:
    """The ``robots/`` directory of the installed ``example-robot-data`` wheel.

    The wheel (6.x) ships URDFs and meshes but no Python module; its files live under the cmeel
    prefix next to Pinocchio's.
    """
    candidates = [Path(pin.__file__).resolve()]
    candidates += [Path(p) for p in {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}]
    for start in candidates:
        for parent in [start, *start.parents]:
            robots = parent / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
            if robots.is_dir():
                return robots
            robots = parent / "share" / "example-robot-data" / "robots"
            if parent.name == "cmeel.prefix" and robots.is_dir():
                return robots
    raise ConfigError(
        "example-robot-data",
        "robots directory not found under the cmeel prefix; install it with "
        "`pip install example-robot-data`",
    )


@dataclasses.dataclass(frozen=True)
class ArmSpec:
    """How to load one registered arm."""

    source: str  # "project" (urdf/) or "erd" (example-robot-data)
    path: str  # relative to the source directory
    frame: str
    sensor_frame: str | None = None
    lock_joints: tuple[str, ...] = ()
    q_home: tuple[float, ...] | None = None  # joint angles (nv,) after locking; None: neutral
    torque_limit: tuple[float, ...] | None = None  # overrides missing URDF effort limits
    description: str = ""


_PI = float(np.pi)

#: Arms known by short name. Home configurations are away from singularities and joint limits.
ARMS: dict[str, ArmSpec] = {
    "artra3": ArmSpec(
        "project", "artra3.urdf", "tool", "ft_sensor", (), (0.0, -_PI / 4, _PI / 2),
        description="the paper's 3-DOF ARTRA arm (2 shoulder + 1 elbow joints)",
    ),
    "artra2": ArmSpec(
        "project", "artra2.urdf", "tool", "ft_sensor", (), (-_PI / 4, _PI / 2),
        description="the paper's experiment: artra3 with the shoulder yaw fixed (vertical x-z plane)",
    ),
    "ur3": ArmSpec(
        "erd", "ur_description/urdf/ur3_robot.urdf", "tool0", None, (),
        (0.0, -_PI / 2, _PI / 2, -_PI / 2, -_PI / 2, 0.0), description="Universal Robots UR3",
    ),
    "ur5": ArmSpec(
        "erd", "ur_description/urdf/ur5_robot.urdf", "tool0", None, (),
        (0.0, -_PI / 2, _PI / 2, -_PI / 2, -_PI / 2, 0.0), description="Universal Robots UR5",
    ),
    "ur10": ArmSpec(
        "erd", "ur_description/urdf/ur10_robot.urdf", "tool0", None, (),
        (0.0, -_PI / 2, _PI / 2, -_PI / 2, -_PI / 2, 0.0), description="Universal Robots UR10",
    ),
    "panda": ArmSpec(
        "erd", "panda_description/urdf/panda.urdf", "panda_hand_tcp", None,
        ("panda_finger_joint1", "panda_finger_joint2"),
        (0.0, -_PI / 4, 0.0, -3 * _PI / 4, 0.0, _PI / 2, _PI / 4),
        description="Franka Emika Panda (fingers locked), 7 DOF",
    ),
    "panda_fingers": ArmSpec(
        "erd", "panda_description/urdf/panda.urdf", "panda_hand_tcp", None, (),
        (0.0, -_PI / 4, 0.0, -3 * _PI / 4, 0.0, _PI / 2, _PI / 4, 0.02, 0.02),
        description="Franka Emika Panda with its two finger joints, 9 DOF",
    ),
    "kinova": ArmSpec(
        "erd", "kinova_description/robots/kinova.urdf", "j2s6s200_end_effector", None, (),
        (0.0, 3.6, 1.5, 1.0, 1.5, 0.0), description="Kinova Jaco j2s6s200, 6 DOF (continuous joints: nq=9, nv=6)",
    ),
    "xarm7": ArmSpec(
        "erd", "xarm_description/urdf/xarm7.urdf", "link_eef", None, (),
        (0.0, 0.3, 0.0, 1.2, 0.0, 0.9, 0.0), description="UFactory xArm7, 7 DOF",
    ),
    "z1": ArmSpec(
        "erd", "z1_description/urdf/z1.urdf", "gripperStator", None, ("jointGripper",),
        (0.0, 1.2, -1.2, -0.3, 0.0, 0.0), description="Unitree Z1 (gripper locked), 6 DOF",
    ),
    "so100": ArmSpec(
        "erd", "so_arm_description/urdf/so100.urdf", "gripper", None, ("gripper",),
        (0.0, 1.6, -1.6, 0.6, 0.0), description="SO-100 (jaw locked), 5 DOF",
    ),
    "so101": ArmSpec(
        "erd", "so_arm_description/urdf/so101.urdf", "gripper_frame_link", None, ("gripper",),
        (0.0, -0.6, 0.8, 0.6, 0.0), description="SO-101 (jaw locked), 5 DOF",
    ),
    "double_pendulum": ArmSpec(
        "erd", "double_pendulum_description/urdf/double_pendulum_simple.urdf", "link3", None, (),
        (0.5, 1.0), (5.0, 5.0),
        description="double pendulum, 2 DOF (no effort limits in its URDF: 5 N·m chosen)",
    ),
}


def robot_names() -> list[str]:
    """Short names accepted by :func:`load_robot`."""
    return sorted(ARMS)


def load_robot(
    name: str,
    *,
    frame: str | None = None,
    lock_joints: Sequence[str] | None = None,
) -> Robot:
    """Load a registered arm by short name.

    Args:
        name: One of :func:`robot_names` (``artra3``, ``artra2``, ``ur5``, ``panda``, ...).
        frame: Override the control-point frame.
        lock_joints: Override the joints locked at their home value.

    Raises:
        RobotNotFoundError: ``name`` is unknown (the message lists the valid names).
    """
    key = name.lower().replace("-", "").replace("_", "")
    aliases = {k.replace("_", ""): k for k in ARMS}
    if key not in aliases:
        raise RobotNotFoundError(name, ARMS)
    spec = ARMS[aliases[key]]
    root = URDF_DIR if spec.source == "project" else example_robot_data_dir()
    locked = tuple(spec.lock_joints if lock_joints is None else lock_joints)
    robot = load_urdf(
        root / spec.path,
        frame=frame or spec.frame,
        sensor_frame=spec.sensor_frame,
        lock_joints=locked,
        torque_limit=spec.torque_limit,
        name=aliases[key],
    )
    if spec.q_home is not None and lock_joints is None:
        # Registered homes are joint angles; integrate() maps them onto continuous joints too.
        home = pin.integrate(robot.model, pin.neutral(robot.model), np.array(spec.q_home))
        robot = dataclasses.replace(robot, q_home=home)
    return robot


def _check_urdf_text(path: Path) -> None:
    """Refuse a file Pinocchio's parser must not see (:mod:`controller.urdf_check`)."""
    if not path.exists():
        raise UrdfError(path, "file not found")
    if not path.is_file():
        raise UrdfError(path, "not a regular file")
    size = path.stat().st_size
    if size == 0:
        raise UrdfError(path, "file is empty")
    if size > MAX_URDF_BYTES:
        raise UrdfError(path, f"file is {size} bytes; refusing URDFs over {MAX_URDF_BYTES} bytes")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UrdfError(path, f"cannot be read as UTF-8 text ({exc})") from None
    head = text.lstrip()[:4096]
    if "<!ENTITY" in text or "<!DOCTYPE" in head:
        raise UrdfError(path, "DOCTYPE/ENTITY declarations are not allowed in a URDF")
    if "<robot" not in text:
        raise UrdfError(path, "no <robot> element: not a URDF")
    check_urdf_tree(path, text)


def _check_inertias(path: Path, model: pin.Model) -> None:
    moving_mass = 0.0
    for jid in range(1, model.njoints):
        inertia = model.inertias[jid]
        if not np.isfinite(inertia.mass) or inertia.mass < 0.0:
            raise UrdfError(path, f"body of joint {model.names[jid]!r} has mass {inertia.mass} kg")
        eig = np.linalg.eigvalsh(inertia.inertia)
        if not np.all(np.isfinite(eig)) or eig.min() < -1e-9:
            raise UrdfError(
                path,
                f"rotational inertia of the body of joint {model.names[jid]!r} is not positive "
                f"semi-definite (eigenvalues {np.round(eig, 6).tolist()} kg·m²)",
            )
        moving_mass += inertia.mass
    if moving_mass <= 0.0:
        raise UrdfError(path, "the moving bodies have no mass: no <inertial> elements?")
    # Every joint must move some mass, else M(q) is singular (a link without <inertial>).
    subtree = [float(model.inertias[j].mass) for j in range(model.njoints)]
    for jid in range(model.njoints - 1, 0, -1):
        subtree[model.parents[jid]] += subtree[jid]
    for jid in range(1, model.njoints):
        if subtree[jid] <= 0.0 and model.nvs[jid] > 0:
            raise UrdfError(
                path,
                f"joint {model.names[jid]!r} moves no mass (its links have no <inertial>): the "
                "joint-space inertia matrix would be singular",
            )


def load_urdf(
    path: str | os.PathLike[str],
    frame: str,
    *,
    sensor_frame: str | None = None,
    lock_joints: Sequence[str] = (),
    q_home: Sequence[float] | np.ndarray | None = None,
    torque_limit: Sequence[float] | float | np.ndarray | None = None,
    name: str | None = None,
) -> Robot:
    """Load any URDF as a :class:`Robot`.

    Args:
        path: URDF file.
        frame: Control-point (end-effector) frame name.
        sensor_frame: Wrist force-sensor frame; defaults to ``frame``.
        lock_joints: Joints fixed at their home/neutral value (e.g. a gripper, or the paper's
            fixed shoulder joint).
        q_home: Home configuration after locking, ``(nq,)``; defaults to the neutral one.
        torque_limit: Per-joint torque limit [N·m]; required where the URDF gives no effort.
        name: Name to report (defaults to the file stem).

    The file is checked before Pinocchio parses it (:mod:`controller.urdf_check`: one tree, no
    cycle, caps on size, links and attributes, finite numbers in range, a non-zero axis per
    moving joint, positive semi-definite inertias) and the model after.

    Raises:
        UrdfError: missing, hostile, malformed or physically invalid file.
        FrameNotFoundError: unknown frame (the message lists the frames that exist).
        ConfigError: bad ``lock_joints``, ``q_home`` or torque limits.
    """
    path = Path(path)
    _check_urdf_text(path)
    try:
        full = pin.buildModelFromUrdf(str(path))
    except Exception as exc:  # Pinocchio raises plain RuntimeError/ValueError
        raise UrdfError(path, f"Pinocchio cannot parse it: {exc}") from None
    if full.nv == 0:
        raise UrdfError(path, "the model has no movable joint")

    joint_names = list(full.names)[1:]
    unknown = [j for j in lock_joints if j not in joint_names]
    if unknown:
        raise ConfigError(path, f"cannot lock unknown joints {unknown}; joints: {joint_names}")
    if lock_joints:
        ids = [full.getJointId(j) for j in lock_joints]
        _disambiguate_joint_names(full, lock_joints)
        q_ref = pin.neutral(full)
        model = pin.buildReducedModel(full, ids, q_ref)
    else:
        model = full
    _check_inertias(path, model)

    frames = [f.name for f in model.frames]
    for fname in (frame, sensor_frame):
        if fname is not None and not model.existFrame(fname):
            raise FrameNotFoundError(fname, frames, source=str(path))
    frame_id = _frame_id(model, frame)
    sensor_name = sensor_frame or frame
    sensor_id = _frame_id(model, sensor_name)

    limit = _torque_limit(path, model, torque_limit)
    if q_home is None:
        home = pin.neutral(model)
    else:
        home = np.asarray(q_home, dtype=float)
        if home.shape != (model.nq,) or not np.all(np.isfinite(home)):
            raise ConfigError(path, f"q_home must be {model.nq} finite values, got {q_home!r}")
    model.name = name or path.stem
    return Robot(
        name=name or path.stem,
        model=model,
        frame=frame,
        frame_id=frame_id,
        sensor_frame=sensor_name,
        sensor_frame_id=sensor_id,
        torque_limit=limit,
        q_home=home,
        urdf_path=path,
    )


def _disambiguate_joint_names(model: pin.Model, lock_joints: Sequence[str]) -> None:
    """Rename a locked joint whose name is also a link's (SO-100: "gripper").

    ``buildReducedModel`` looks its joints' frames up by name and refuses ambiguous ones.
    """
    for name in lock_joints:
        if not model.existFrame(name, pin.FrameType.BODY):
            continue
        jid = model.getJointId(name)
        model.names[jid] = f"{name}_joint"
        for i, fr in enumerate(model.frames):
            if fr.name == name and fr.type == pin.FrameType.JOINT:
                fr.name = f"{name}_joint"
                model.frames[i] = fr


def _frame_id(model: pin.Model, name: str) -> int:
    # Prefer a body or fixed frame over a joint frame of the same name (SO-100 has both).
    for ftype in (pin.FrameType.BODY, pin.FrameType.FIXED_JOINT, pin.FrameType.OP_FRAME):
        if model.existFrame(name, ftype):
            return int(model.getFrameId(name, ftype))
    return int(model.getFrameId(name))


def _torque_limit(
    path: Path, model: pin.Model, override: Sequence[float] | float | np.ndarray | None
) -> np.ndarray:
    if override is not None:
        limit = np.broadcast_to(np.asarray(override, dtype=float), (model.nv,)).copy()
    else:
        limit = np.array(model.effortLimit, dtype=float)
    bad = [
        model.names[j]
        for j in range(1, model.njoints)
        for k in range(model.idx_vs[j], model.idx_vs[j] + model.nvs[j])
        if not (np.isfinite(limit[k]) and limit[k] > 0.0)
    ]
    if bad:
        raise ConfigError(
            path,
            f"joints {bad} have no positive, finite effort limit; give torque_limit=[N·m] "
            "(a controller never outputs an unbounded torque)",
        )
    huge = {
        model.names[j]: float(limit[k])
        for j in range(1, model.njoints)
        for k in range(model.idx_vs[j], model.idx_vs[j] + model.nvs[j])
        if limit[k] > MAX_TORQUE_LIMIT
    }
    if huge:
        raise ConfigError(
            path,
            f"torque_limit of joints {huge} [N·m] is implausible; valid: finite, > 0 and "
            f"<= {MAX_TORQUE_LIMIT:g} N·m",
        )
    limit.flags.writeable = False
    return limit
