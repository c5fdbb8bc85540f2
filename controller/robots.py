"""Loading arms: any URDF by path, any ``example-robot-data`` arm or the paper's arm by short name.

A :class:`Robot` bundles what the controller needs from a description: the Pinocchio model, the
control-point (end-effector) frame, the wrist force-sensor frame, the torque limits and a
sensible, non-singular home configuration. Only the kinematic/dynamic model is built: meshes are
never loaded.

The arm is a chain (issue 11). :func:`load_urdf` takes as the arm the joints from the root (or
``base=LINK``) to the control frame and locks every other joint with
``pin.buildReducedModel`` (at its neutral value, or ``lock={"joint": value}``): a humanoid's
arm, a mobile manipulator's arm without its wheels, a quadruped's arm without its legs.
``Robot.locked`` / ``Robot.locked_values`` say what was locked, ``Robot.notes`` what else was
decided:

* **floating and planar roots** (``JointModelFreeFlyer``, ``JointModelPlanar``: a URDF
  ``floating``/``planar`` joint, or ``root_joint=pin.JointModelFreeFlyer()``), and any other
  multi-DOF joint on the chain, are **fixed** at their neutral placement (identity, or the
  ``lock`` value) with a note: an arm is validated on a fixed base, which is what a user
  bringing a mobile or floating robot's arm wants. ``floating="refuse"`` refuses them instead.
* **mimic joints** are loaded as mimic joints (``buildModelFromUrdf(..., mimic=True)``).
  Pinocchio 4.1 runs RNEA, CRBA and the Jacobians on them but not ABA nor ``computeMinverse``
  (the simulated plant, the QP allocation), and its Jacobians then have ``nvExtended`` columns,
  not ``nv``: a mimic joint *on the chain* is refused with that reason, unless its primary is
  locked (``lock_joints=["gripper_joint"]``: a gripper held shut on the arm), when it is locked
  with it; off the chain it is locked with the rest (its placement follows its locked primary).
  ``mimic=False`` reads the URDF as before, every mimic joint an independent one.
* **joints a torque law cannot command** are locked too: where the URDF's ros_control
  elements declare an effort interface for some joints, a chain joint declared without one
  (TIAGo's position-controlled torso lift, head and hand drives, its passive finger joints) is
  locked with a note (:mod:`controller.transmissions`; ``transmissions="ignore"`` keeps them).
* **the home**: given (``home=`` joint values, ``q_home=`` a configuration) or automatic,
  :func:`controller.home.automatic_home` (σ_min of the task Jacobian maximised within the limits,
  gravity ≤ 50 % of each rating); :func:`controller.home.gravity_load` says when gravity at the
  home exceeds a rating, and the note says it too.
"""

from __future__ import annotations

import dataclasses
import os
import sysconfig
import types
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from controller.errors import ConfigError, FrameNotFoundError, RobotNotFoundError, UrdfError
from controller.transmissions import POLICIES as TRANSMISSION_POLICIES
from controller.transmissions import describe as describe_interfaces
from controller.transmissions import not_torque_controlled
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
        locked: Joints of the URDF's model that were locked (off the chain, or asked), in
            model order.
        locked_values: Their configuration values: ``(q,)`` [rad or m] for revolute and
            prismatic joints, ``(cos θ, sin θ)`` for continuous ones, ``(x, y, z, qx, qy, qz,
            qw)`` for a free-flyer, ``()`` for a mimic joint (it follows its primary).
        notes: What the loader decided that a report must say (a floating root fixed, mimic
            joints locked, how the home was chosen, gravity beyond a rating at home).
        base: The link the chain starts from (``None``: the root).
        home_source: ``"registered"``, ``"given"``, ``"neutral"`` or ``"automatic"``.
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
    locked: tuple[str, ...] = ()
    locked_values: Mapping[str, tuple[float, ...]] = dataclasses.field(
        default_factory=lambda: types.MappingProxyType({}))
    notes: tuple[str, ...] = ()
    base: str | None = None
    home_source: str = "neutral"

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
        if isinstance(limit, str):
            raise ConfigError(self.name, f"torque_limit={limit!r}; valid: N·m values")
        return dataclasses.replace(
            self, torque_limit=_torque_limit(self.urdf_path, self.model, limit)[0])

    def __repr__(self) -> str:
        return (
            f"Robot({self.name!r}, nq={self.nq}, nv={self.nv}, frame={self.frame!r}, "
            f"sensor_frame={self.sensor_frame!r}, torque_limit={np.round(self.torque_limit, 1)} N·m, "
            f"locked={len(self.locked)} joints)"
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
    chain: bool = True  # False: every joint of the tree is the arm
    mimic: bool = True  # False: the URDF's mimic joints as independent joints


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
        description="Franka Emika Panda with its two finger joints, 9 DOF (the whole tree; the "
                    "URDF's mimic on finger 2 ignored: independent fingers, as before issue 11)",
        chain=False, mimic=False,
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
    # Registered homes are joint angles (home=: integrate() maps them onto continuous joints
    # too); with other locked joints the registered home no longer fits: automatic.
    registered = spec.q_home is not None and lock_joints is None
    robot = load_urdf(
        root / spec.path,
        frame=frame or spec.frame,
        sensor_frame=spec.sensor_frame,
        lock_joints=locked,
        home=spec.q_home if registered else None,
        torque_limit=spec.torque_limit,
        name=aliases[key],
        chain=spec.chain,
        mimic=spec.mimic,
    )
    if registered:
        robot = dataclasses.replace(robot, home_source="registered", notes=tuple(
            n for n in robot.notes if not n.startswith("home given")) + ("registered home",))
    return robot


def _check_urdf_text(path: Path) -> dict[str, str]:
    """Refuse a file Pinocchio's parser must not see (:mod:`controller.urdf_check`); return its
    links whose inertia is not positive semi-definite (refused once they move with the arm)."""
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
    return check_urdf_tree(path, text, defer_inertia=True)


def _moving_links(model: pin.Model, arm: set[int], links: Iterable[str]) -> list[str]:
    """Those of ``links`` (URDF link names) that move with the arm's joints ``arm`` of the full
    ``model``: their body hangs below an arm joint (a locked gripper on the wrist moves too)."""
    moving = []
    for name in links:
        if not model.existBodyName(name):
            continue
        j = int(model.frames[model.getBodyId(name)].parentJoint)
        while j != 0 and j not in arm:
            j = int(model.parents[j])
        if j != 0:
            moving.append(name)
    return moving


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


#: What the ``floating=`` argument of :func:`load_urdf` accepts.
FLOATING_POLICIES = ("fix", "refuse")

_FLOATING_KINDS = {"JointModelFreeFlyer": "floating", "JointModelPlanar": "planar"}


def load_urdf(
    path: str | os.PathLike[str],
    frame: str,
    *,
    sensor_frame: str | None = None,
    base: str | None = None,
    lock: Mapping[str, float | Sequence[float]] | None = None,
    lock_joints: Sequence[str] = (),
    chain: bool = True,
    home: Sequence[float] | np.ndarray | str | None = None,
    q_home: Sequence[float] | np.ndarray | None = None,
    home_seed: int = 0,
    root_joint: pin.JointModel | None = None,
    floating: str = "fix",
    mimic: bool = True,
    transmissions: str = "lock",
    torque_limit: Sequence[float] | float | np.ndarray | None = None,
    name: str | None = None,
) -> Robot:
    """Load any URDF as a :class:`Robot`: the chain from the root (or ``base``) to ``frame``.

    Args:
        path: URDF file.
        frame: Control-point (end-effector) frame name.
        sensor_frame: Wrist force-sensor frame; defaults to ``frame``.
        base: Link the arm starts from (it must lie between the root and ``frame``); the joints
            before it are locked. ``None``: the root.
        lock: Joints locked at a given value instead of the neutral one, ``{"name": value}``:
            an angle [rad] or position [m] for one-DOF joints (an angle for continuous ones),
            the nv tangent values from the neutral configuration for a multi-DOF joint (a
            free-flyer's 6: translation [m], rotation vector [rad]). A chain joint named here
            is locked too (e.g. the paper's fixed shoulder yaw).
        lock_joints: More joints to lock at their neutral value.
        chain: ``False``: every joint of the tree is the arm (only ``lock``/``lock_joints``
            are locked), as before issue 11.
        home: The home as joint values after locking, (nv,) [rad or m] (integrated from the
            neutral configuration, so an angle for a continuous joint), e.g. the CLI's
            ``--home q1,q2,...``; ``"neutral"``: the neutral configuration; ``None``: automatic
            (:func:`controller.home.automatic_home`). It must lie within the joint limits.
        q_home: The home as a configuration vector (nq,) instead (exclusive with ``home``).
        home_seed: Seed of the automatic home's search.
        root_joint: A Pinocchio root joint to add (``pin.JointModelFreeFlyer()``: the model of
            a floating-base robot); fixed or refused as ``floating`` says.
        floating: ``"fix"`` (default) or ``"refuse"`` a floating or planar joint (and any other
            multi-DOF joint) on the chain; fixing it keeps its neutral placement (identity) or
            its ``lock`` value, with a note.
        mimic: Load mimic joints as such (default). A mimic joint on the chain is refused
            (module docstring), one off the chain is locked. ``False``: independent joints.
        transmissions: ``"lock"`` (default): a chain joint the URDF's ros_control elements
            declare without an effort interface, where they declare one for other joints, is
            not torque-controlled on the robot and is locked, with a note (TIAGo's torso lift,
            head and hand: :mod:`controller.transmissions`); ``"ignore"``: every chain joint
            is taken as torque-controlled (as with ``chain=False``).
        torque_limit: Per-joint torque limit [N·m] of the arm (after locking); required where
            the URDF gives no effort, unless ``"gravity"``: the URDF's limits, and where it
            gives none :func:`controller.home.derived_torque_limit` (an assumption, with a note:
            what the validation of an arm without ratings uses).
        name: Name to report (defaults to the file stem).

    The file is checked before Pinocchio parses it (:mod:`controller.urdf_check`: one tree, no
    cycle, caps on size, links and attributes, finite numbers in range, a non-zero axis per
    moving joint, positive semi-definite inertias) and the model after.

    Raises:
        UrdfError: missing, hostile, malformed or physically invalid file.
        FrameNotFoundError: unknown frame or base (the message lists the frames that exist).
        ConfigError: a base off the chain, bad ``lock``/``lock_joints``, a floating joint with
            ``floating="refuse"``, a mimic joint on the chain, an arm left with no joint, a bad
            home or torque limits.
    """
    path = Path(path)
    bad_inertia = _check_urdf_text(path)
    if floating not in FLOATING_POLICIES:
        raise ConfigError(path, f"floating={floating!r}; valid: {', '.join(FLOATING_POLICIES)}")
    if transmissions not in TRANSMISSION_POLICIES:
        raise ConfigError(path, f"transmissions={transmissions!r}; valid: "
                                f"{', '.join(TRANSMISSION_POLICIES)}")
    if home is not None and q_home is not None:
        raise ConfigError(path, "give home (joint values) or q_home (a configuration), not both")
    notes: list[str] = []
    try:
        full = _build(path, root_joint, bool(mimic))
        unbuilt: dict[str, tuple[str, float, float]] = {}
    except UrdfError as exc:
        if not mimic:
            raise
        # Pinocchio 4.1 refuses some trees' mimic joints ("the parent joint of the mimic joint
        # is not in the kinematic tree": Talos's and Romeo's grippers). Read without them; the
        # mimic joints are then locked where their locked primaries put them (below).
        unbuilt = _urdf_mimics(path)
        if not unbuilt:
            raise
        full = _build(path, root_joint, False)
        notes.append(f"Pinocchio {pin.__version__} cannot build the mimic joints of this URDF "
                     f"({exc.reason.removeprefix('Pinocchio cannot parse it: ')}); read as "
                     "independent joints, each locked with its primary")
    if full.nv == 0:
        raise UrdfError(path, "the model has no movable joint")

    frames = [f.name for f in full.frames]
    for fname, role in ((frame, "frame"), (sensor_frame, "sensor frame"), (base, "base link")):
        if fname is not None and not full.existFrame(fname):
            raise FrameNotFoundError(fname, frames, source=str(path), role=role)
    joint_names = list(full.names)[1:]
    lock = dict(lock or {})
    unknown = [j for j in [*lock, *lock_joints] if j not in joint_names]
    if unknown:
        raise ConfigError(path, f"cannot lock unknown joints {unknown}; joints: {joint_names}")

    mimics = {j for j in range(1, full.njoints) if full.joints[j].shortname() == "JointModelMimic"}
    for jname in lock:
        if full.getJointId(jname) in mimics:
            raise ConfigError(path, f"joint {jname!r} is a mimic joint: it follows its primary "
                                    "and has no value of its own to lock at")

    # The arm: the joints supporting the control frame, after the base.
    arm_ids = _chain_joints(path, full, frame, base) if chain else list(range(1, full.njoints))
    asked = {full.getJointId(j) for j in [*lock, *lock_joints]}
    user_locked = [full.names[j] for j in arm_ids if j in asked]
    untorqued = _untorqued_chain_joints(path, full, arm_ids, asked,
                                        transmissions if chain else "ignore")
    primary_of = {full.getJointId(m): full.getJointId(p) for m, (p, _, _) in unbuilt.items()}
    arm = _arm_joints(path, full, frame, arm_ids, asked, untorqued, primary_of, mimics, floating,
                      lock, notes)
    locked_ids = sorted(set(range(1, full.njoints)) - arm)
    moving_bad = _moving_links(full, arm, bad_inertia)
    if moving_bad:
        raise UrdfError(path, bad_inertia[moving_bad[0]])
    if bad_inertia:
        notes.append(f"links {sorted(bad_inertia)} have a rotational inertia that is not positive "
                     "semi-definite; they are locked to the fixed base, where it does not enter "
                     "M(q)")

    q_ref = pin.neutral(full)
    for jname, value in lock.items():
        q_ref = _lock_value(path, full, q_ref, jname, value)
    for m, (p, multiplier, offset) in unbuilt.items():  # q_mimic = multiplier q_primary + offset
        jm, jp = full.getJointId(m), full.getJointId(p)
        if full.nqs[jm] == 1 and full.nqs[jp] == 1:
            q_ref[full.idx_qs[jm]] = multiplier * q_ref[full.idx_qs[jp]] + offset
    locked_names = tuple(full.names[j] for j in locked_ids)
    locked_values = {full.names[j]: tuple(float(x) for x in q_ref[
        full.idx_qs[j]:full.idx_qs[j] + full.nqs[j]]) for j in locked_ids}
    locked_mimics = [full.names[j] for j in locked_ids if j in mimics]
    if locked_mimics:
        notes.append(f"mimic joints {locked_mimics} locked (their placement follows their "
                     "locked primary)")
    if not arm:
        _refuse_an_empty_arm(path, full, base, frame, untorqued, user_locked, locked_names)
    if locked_ids:
        _disambiguate_joint_names(full, locked_names)
        renamed = _unique_frame_names(full)
        try:
            model = pin.buildReducedModel(full, locked_ids, q_ref)
        except (ValueError, RuntimeError) as exc:
            raise ConfigError(path, f"Pinocchio cannot lock {list(locked_names)}: {exc}") from None
        _restore_frame_names(model, renamed)
    else:
        model = full
    _check_inertias(path, model)

    frame_id = _frame_id(model, frame)
    sensor_name = sensor_frame or frame
    sensor_id = _frame_id(model, sensor_name)
    limit, limit_note = _torque_limit(path, model, torque_limit)
    if limit_note:
        notes.append(limit_note)
    model.name = name or path.stem

    q, source = _home(path, model, frame_id, limit, home, q_home, home_seed, notes)
    robot = Robot(
        name=name or path.stem,
        model=model,
        frame=frame,
        frame_id=frame_id,
        sensor_frame=sensor_name,
        sensor_frame_id=sensor_id,
        torque_limit=limit,
        q_home=q,
        urdf_path=path,
        locked=locked_names,
        locked_values=types.MappingProxyType(locked_values),
        notes=tuple(notes),
        base=base,
        home_source=source,
    )
    from controller.home import gravity_load  # noqa: PLC0415

    load = gravity_load(robot)
    if not load.feasible:
        robot = dataclasses.replace(robot, notes=(*robot.notes, load.message))
    return robot


def _build(path: Path, root_joint: pin.JointModel | None, mimic: bool) -> pin.Model:
    try:
        if root_joint is None:
            return pin.buildModelFromUrdf(str(path), mimic=mimic)
        return pin.buildModelFromUrdf(str(path), root_joint, mimic=mimic)
    except Exception as exc:  # Pinocchio raises plain RuntimeError/ValueError
        raise UrdfError(path, f"Pinocchio cannot parse it: {exc}") from None


def _home(path: Path, model: pin.Model, frame_id: int, limit: np.ndarray,
          home: Sequence[float] | np.ndarray | str | None,
          q_home: Sequence[float] | np.ndarray | None, home_seed: int,
          notes: list[str]) -> tuple[np.ndarray, str]:
    """The arm's home configuration and where it came from (``given``, ``neutral``,
    ``automatic``), with its note: :func:`load_urdf`'s ``home`` / ``q_home`` / ``home_seed``."""
    if q_home is not None:
        q = np.asarray(q_home, dtype=float)
        if q.shape != (model.nq,) or not np.all(np.isfinite(q)):
            raise ConfigError(path, f"q_home must be {model.nq} finite values, got {q_home!r}")
        notes.append("home given (q_home)")
        return q, "given"
    if isinstance(home, str):
        if home != "neutral":
            raise ConfigError(path, f"home={home!r}; valid: joint values, 'neutral' or None")
        notes.append("home: the neutral configuration")
        return pin.neutral(model), "neutral"
    if home is not None:
        notes.append("home given")
        return _home_from_values(path, model, home), "given"
    from controller.home import automatic_home  # noqa: PLC0415 (home imports checks, not us)

    found = automatic_home(model, frame_id, limit, seed=home_seed)
    notes.append(found.note)
    return found.q, "automatic"


def _refuse_an_empty_arm(path: Path, full: pin.Model, base: str | None, frame: str,
                         untorqued: Mapping[str, tuple[str, ...]], user_locked: Sequence[str],
                         locked_names: Sequence[str]) -> None:
    """Raise the ConfigError of a chain left with no joint: for want of a torque-controlled
    joint (naming the declarations and what the user locked), or because all were locked."""
    root = next((f.name for f in full.frames if f.type == pin.FrameType.BODY), "")
    start = f"link {base!r}" if base else f"the root link {root!r}"
    if untorqued:
        also = f"; {list(user_locked)} locked as asked" if user_locked else ""
        raise ConfigError(path, f"no joint between {start} and {frame!r} takes a torque "
                                f"command: the URDF's ros_control elements declare "
                                f"{describe_interfaces(untorqued)} without an effort interface"
                                f"{also} (transmissions='ignore', --transmissions ignore or "
                                "transmissions = \"ignore\" in the arm's TOML, takes every chain "
                                "joint as torque-controlled)")
    raise ConfigError(path, f"no joint left to move between {start} and {frame!r} "
                            f"(locked: {list(locked_names)})")


def _untorqued_chain_joints(path: Path, model: pin.Model, arm_ids: Sequence[int],
                            asked: set[int], policy: str) -> dict[str, tuple[str, ...]]:
    """The chain joints (not locked otherwise) that the URDF declares without an effort
    interface, with their interfaces (:func:`controller.transmissions.not_torque_controlled`);
    ``{}`` with ``policy="ignore"``. The file passed :func:`_check_urdf_text`."""
    if policy == "ignore":
        return {}
    declared = not_torque_controlled(ET.fromstring(path.read_bytes()))
    return {model.names[j]: declared[model.names[j]] for j in arm_ids
            if j not in asked and model.names[j] in declared}


def _arm_joints(path: Path, full: pin.Model, frame: str, arm_ids: Sequence[int], asked: set[int],
                untorqued: Mapping[str, tuple[str, ...]], primary_of: Mapping[int, int],
                mimics: set[int], floating: str, lock: Mapping[str, Any],
                notes: list[str]) -> set[int]:
    """The joint ids of the arm: ``arm_ids`` less those locked (asked, declared without a
    torque command, mimics held by a locked primary, fixed floating joints), with the notes;
    ``asked`` grows by the locked ones. Raises ConfigError for a mimic joint on the chain
    that would move with its primary, or not follow it (module docstring)."""
    asked |= {full.getJointId(j) for j in untorqued}
    for jid in arm_ids:
        if jid in asked:
            continue
        if jid in primary_of and (primary_of[jid] in asked or primary_of[jid] not in arm_ids):
            asked.add(jid)  # an unbuilt mimic joint with its primary locked: locked too
            continue
        if jid in mimics and _primary(full, jid) in asked:
            asked.add(jid)  # a locked primary holds its mimic: both are locked
            continue
        if jid in mimics:
            raise ConfigError(path, (
                f"joint {full.names[jid]!r} mimics another joint and lies on the chain to "
                f"{frame!r}: Pinocchio {pin.__version__} has no ABA nor computeMinverse for mimic "
                "joints (the simulated plant, the QP allocation) and its Jacobians get nvExtended "
                f"columns; lock its primary {full.names[_primary(full, jid)]!r} "
                "(lock_joints), choose a frame before it, or load with mimic=False "
                "(independent joints)"))
        kind = full.joints[jid].shortname()
        if kind in _FLOATING_KINDS or full.joints[jid].nv > 1:
            what = _FLOATING_KINDS.get(kind, "multi-DOF")
            if floating == "refuse":
                raise ConfigError(path, (
                    f"joint {full.names[jid]!r} ({kind}) is a {what} joint on the chain to "
                    f"{frame!r}: an unactuated base is not an arm; load with floating='fix' to "
                    "fix it, or base=LINK to start the arm after it"))
            asked.add(jid)
            notes.append(f"{what} joint {full.names[jid]!r} ({kind}) fixed at "
                         f"{'its lock value' if full.names[jid] in lock else 'the world origin'}"
                         ": the arm is validated on a fixed base")
    arm = set(arm_ids) - asked
    for m, p in primary_of.items():
        if m in arm or p in arm:
            raise ConfigError(path, (
                f"joint {full.names[m]!r} mimics {full.names[p]!r}, and the chain to {frame!r} "
                f"moves {'it' if m in arm else 'its primary'}: Pinocchio {pin.__version__} "
                f"cannot build this URDF's mimic joints; lock {full.names[p]!r} (lock_joints) "
                "or load with mimic=False (independent joints)"))
    for jid in arm_ids:  # a locked mimic joint whose primary moves would no longer follow it
        if jid in mimics and jid in asked and _primary(full, jid) in arm:
            why = ("its URDF declares it without an effort interface"
                   if full.names[jid] in untorqued else "asked")
            raise ConfigError(path, (
                f"joint {full.names[jid]!r} mimics {full.names[_primary(full, jid)]!r}, which "
                f"the chain to {frame!r} moves: locked ({why}), it would no longer follow it; "
                f"lock {full.names[_primary(full, jid)]!r} too (lock_joints), or load with "
                "mimic=False (independent joints)"))
    if untorqued:
        notes.append(f"locked, not torque-controlled (the URDF's ros_control elements declare "
                     f"them without an effort interface): {describe_interfaces(untorqued)}")
    return arm


def _urdf_mimics(path: Path) -> dict[str, tuple[str, float, float]]:
    """``{mimic joint: (primary, multiplier, offset)}`` from the URDF's ``<mimic>`` elements
    (the file passed :func:`_check_urdf_text`; defaults 1 and 0 as in the URDF spec)."""
    out = {}
    for j in ET.fromstring(path.read_bytes()).findall("joint"):
        m = j.find("mimic")
        if m is not None and m.get("joint"):
            try:
                out[j.get("name", "")] = (m.get("joint", ""), float(m.get("multiplier", 1.0)),
                                          float(m.get("offset", 0.0)))
            except ValueError:
                raise UrdfError(path, f"joint {j.get('name')!r}: <mimic> multiplier/offset "
                                      "must be numbers") from None
    return out


def _primary(model: pin.Model, mimic_id: int) -> int:
    """The joint a mimic joint follows (the one owning the configuration entry it reads)."""
    idx_q = model.joints[mimic_id].extract().idx_q
    return next(j for j in range(1, model.njoints)
                if model.joints[j].shortname() != "JointModelMimic" and model.idx_qs[j] == idx_q
                and model.nqs[j] > 0)


def _chain_joints(path: Path, model: pin.Model, frame: str, base: str | None) -> list[int]:
    """Ids of the joints from the root (or after ``base``'s joint) to ``frame``, root first."""
    jf = int(model.frames[_frame_id(model, frame)].parentJoint)
    support = [int(j) for j in model.supports[jf] if j > 0]
    if base is None:
        return support
    jb = int(model.frames[_frame_id(model, base)].parentJoint)
    if jb != 0 and jb not in support:
        raise ConfigError(path, (
            f"base link {base!r} is not between the root and {frame!r}: it hangs on joint "
            f"{model.names[jb]!r}, off the chain {[model.names[j] for j in support]}"))
    return support[support.index(jb) + 1:] if jb else support


def _lock_value(path: Path, model: pin.Model, q: np.ndarray, name: str,
                value: float | Sequence[float]) -> np.ndarray:
    """``q`` with joint ``name`` moved to ``value`` (tangent values from neutral, nv_j)."""
    jid = model.getJointId(name)
    nv_j, iv = int(model.nvs[jid]), int(model.idx_vs[jid])
    vals = np.atleast_1d(np.asarray(value, dtype=float))
    if vals.shape != (nv_j,) or not np.all(np.isfinite(vals)):
        raise ConfigError(path, f"lock[{name!r}] must be {nv_j} finite value(s), got {value!r}")
    dv = np.zeros(model.nv)
    dv[iv:iv + nv_j] = vals
    iq, nq_j = int(model.idx_qs[jid]), int(model.nqs[jid])
    moved = pin.integrate(model, pin.neutral(model), dv)
    out = q.copy()
    out[iq:iq + nq_j] = moved[iq:iq + nq_j]
    if nq_j == nv_j == 1:
        low, up = model.lowerPositionLimit[iq], model.upperPositionLimit[iq]
        if _limited(low, up) and not low - 1e-9 <= out[iq] <= up + 1e-9:
            raise ConfigError(path, f"lock[{name!r}] = {out[iq]:g} is beyond the joint's limits "
                                    f"[{low:g}, {up:g}]")
    return out


def _limited(low: float, up: float) -> bool:
    """Whether a one-DOF joint has position limits (a URDF without them gives [0, 0] or ±∞)."""
    return bool(up > low and abs(low) < 1e10 and abs(up) < 1e10)


def _home_from_values(path: Path, model: pin.Model, home: Sequence[float] | np.ndarray) -> np.ndarray:
    """A configuration from joint values (nv,), checked against the position limits."""
    values = np.asarray(home, dtype=float)
    if values.shape != (model.nv,) or not np.all(np.isfinite(values)):
        raise ConfigError(path, f"home must be {model.nv} finite joint values "
                                f"({', '.join(model.names[1:])}), got {home!r}")
    q = pin.integrate(model, pin.neutral(model), values)
    out = []
    for j in range(1, model.njoints):
        if model.nqs[j] == 1 and model.nvs[j] == 1:
            iq = model.idx_qs[j]
            low, up = model.lowerPositionLimit[iq], model.upperPositionLimit[iq]
            if _limited(low, up) and not low - 1e-9 <= q[iq] <= up + 1e-9:
                out.append(f"{model.names[j]} = {q[iq]:g} not in [{low:g}, {up:g}]")
    if out:
        raise ConfigError(path, f"home is beyond the joint limits: {'; '.join(out)}")
    return q


def _disambiguate_joint_names(model: pin.Model, lock_joints: Sequence[str]) -> None:
    """Rename a locked joint whose name is also another frame's (SO-100's link "gripper",
    anymal's fixed frame "RH_HAA").

    ``buildReducedModel`` looks its joints' frames up by name and refuses ambiguous ones.
    """
    for name in lock_joints:
        if not any(fr.name == name and fr.type != pin.FrameType.JOINT for fr in model.frames):
            continue
        jid = model.getJointId(name)
        model.names[jid] = f"{name}_joint"
        for i, fr in enumerate(model.frames):
            if fr.name == name and fr.type == pin.FrameType.JOINT:
                fr.name = f"{name}_joint"
                model.frames[i] = fr


def _unique_frame_names(model: pin.Model) -> dict[str, str]:
    """Give every non-body frame that shares its name a temporary unique one; the map back.

    ``buildReducedModel`` finds each frame's parent by name and refuses ambiguous ones: ANYmal
    C's joints are named as their links, B1-Z1 has a fixed joint and a link "gripperStator".
    """
    counts: dict[str, int] = {}
    for fr in model.frames:
        counts[fr.name] = counts.get(fr.name, 0) + 1
    back: dict[str, str] = {}
    for i, fr in enumerate(model.frames):
        if counts[fr.name] < 2 or fr.type == pin.FrameType.BODY:
            continue
        new = f"{fr.name}#{int(fr.type)}"
        back[new] = fr.name
        if fr.type == pin.FrameType.JOINT and model.names[fr.parentJoint] == fr.name:
            model.names[fr.parentJoint] = new
        fr.name = new
        model.frames[i] = fr
    return back


def _restore_frame_names(model: pin.Model, back: dict[str, str]) -> None:
    """Undo :func:`_unique_frame_names` on the reduced model (joint and frame names)."""
    if not back:
        return
    for j in range(model.njoints):
        if model.names[j] in back:
            model.names[j] = back[model.names[j]]
    for i, fr in enumerate(model.frames):
        if fr.name in back:
            fr.name = back[fr.name]
            model.frames[i] = fr


def _frame_id(model: pin.Model, name: str) -> int:
    # Prefer a body or fixed frame over a joint frame of the same name (SO-100 has both).
    for ftype in (pin.FrameType.BODY, pin.FrameType.FIXED_JOINT, pin.FrameType.OP_FRAME):
        if model.existFrame(name, ftype):
            return int(model.getFrameId(name, ftype))
    return int(model.getFrameId(name))


def _torque_limit(
    path: Path, model: pin.Model, override: Sequence[float] | float | np.ndarray | str | None
) -> tuple[np.ndarray, str | None]:
    """The arm's torque limits and, where some were derived, the note that says so."""
    note = None
    if isinstance(override, str):
        if override != "gravity":
            raise ConfigError(path, f"torque_limit={override!r}; valid: N·m values, 'gravity' "
                                    "or None (the URDF's effort limits)")
        limit = np.array(model.effortLimit, dtype=float)
    elif override is not None:
        try:
            limit = np.broadcast_to(np.asarray(override, dtype=float), (model.nv,)).copy()
        except ValueError:
            raise ConfigError(path, f"torque_limit {override!r}: give one value or {model.nv} "
                                    "(one per joint of the arm) [N·m]") from None
    else:
        limit = np.array(model.effortLimit, dtype=float)
    bad = [
        model.names[j]
        for j in range(1, model.njoints)
        for k in range(model.idx_vs[j], model.idx_vs[j] + model.nvs[j])
        if not (np.isfinite(limit[k]) and limit[k] > 0.0)
    ]
    if bad and override == "gravity":
        from controller.home import DERIVED_LIMIT_FACTOR, derived_torque_limit  # noqa: PLC0415

        missing = ~(np.isfinite(limit) & (limit > 0.0))
        limit[missing] = derived_torque_limit(model)[missing]
        note = (f"joints {bad} have no effort limit in the URDF: assumed "
                f"{np.round(limit[missing], 3).tolist()} N·m ({DERIVED_LIMIT_FACTOR:g} × the "
                "largest gravity torque each can carry; give torque_limit= for the real ratings)")
        bad = [] if np.all(limit > 0.0) else bad
    if bad and override is not None and not isinstance(override, str):
        raise ConfigError(path, f"torque_limit {np.asarray(override, dtype=float).tolist()} "
                                f"[N·m] is not positive and finite for joints {bad}")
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
    return limit, note
