"""The arms in a directory of URDFs: what ``impedance validate --urdf-dir DIR`` validates.

Every ``*.urdf`` under DIR (recursively, sorted) gives one :class:`ArmJob` per arm:

* by default one arm per *chain*: each link with no child joint (a leaf) that at least one
  revolute, continuous or prismatic joint moves is a control frame; leaves moved by the same
  joints (a camera and a tool on one link) are one arm, the deepest leaf named first. A
  gripper or hand is not an arm: the joints other joints mimic (its drive) and their mimic
  joints are locked at neutral (:func:`gripper_joints`), so the fingers of one hand are the
  leaves of one arm, the arm that carries the hand. The loader locks the chain joints the
  URDF declares without an effort interface (TIAGo's torso lift, head and finger joints:
  :mod:`controller.transmissions`), and refuses a chain left without a torque-controlled joint;
* or the arms named in a small TOML file next to the URDF (``<stem>.toml``), read with
  :mod:`tomllib`: ``frame = "tool0"`` (required), ``base = "link"``, ``home = [q1, ...]``,
  ``lock = ["joint", ...]`` or ``lock = {joint = value}``, ``torque_limit = [N·m, ...]`` (or one
  number), ``transmissions = "ignore"`` (every chain joint torque-controlled, whatever the
  URDF's ros_control elements declare: :mod:`controller.transmissions`) at the top level for
  one arm, or one ``[[arm]]`` table per arm.

A file that cannot be an arm is a job with ``refused`` set and a one-line reason (not XML, no
``<robot>``, a floating or planar root joint, no movable chain, a bad TOML): the sweep records
it and goes on. What the loader itself refuses (:func:`controller.load_urdf`) is found in the
worker, and recorded the same way (:func:`controller.validation.battery.validate_arm`).
"""

from __future__ import annotations

import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

from controller.robots import example_robot_data_dir
from controller.transmissions import POLICIES
from controller.validation.arms import ArmJob

MOVING = ("revolute", "continuous", "prismatic")
#: Root joints that make the base move: refused (the chain-locking work may fix them instead).
FLOATING = ("floating", "planar")


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def gripper_joints(root: ET.Element) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``(drives, mimics)``: the joints that ``<mimic>`` joints follow, and those joints.

    URDFs use ``<mimic>`` for the coupled fingers of grippers and hands; the drive and its
    mimics are locked for an arm's validation (a mimic joint on the chain would be refused:
    :func:`controller.load_urdf`).
    """
    mimics, drives = [], set()
    for j in root.findall("joint"):
        m = j.find("mimic")
        if m is not None and m.get("joint"):
            mimics.append(j.get("name", ""))
            drives.add(m.get("joint", ""))
    return tuple(sorted(drives)), tuple(sorted(mimics))


def massless_joints(root: ET.Element) -> tuple[str, ...]:
    """The moving joints below which no link has mass (Romeo's LAAS gripper: a revolute joint
    to a link without ``<inertial>``): they move nothing, the joint-space inertia would be
    singular; they are locked, as a gripper's drive is."""
    mass: dict[str, float] = {}
    for link in root.findall("link"):
        m = link.find("inertial/mass")
        try:
            mass[link.get("name", "")] = float(m.get("value", 0.0)) if m is not None else 0.0
        except ValueError:
            mass[link.get("name", "")] = 0.0  # the loader refuses the number itself
    child_of: dict[str, list[tuple[str, str, str]]] = {}
    for j in root.findall("joint"):
        p, c = j.find("parent"), j.find("child")
        if p is not None and c is not None:
            child_of.setdefault(p.get("link", ""), []).append(
                (c.get("link", ""), j.get("name", ""), j.get("type", "")))
    # The mass below each link, leaves first, without recursion (a deep or cyclic chain is the
    # loader's to refuse, not a RecursionError here).
    below: dict[str, float] = {}
    children = {c for kids in child_of.values() for c, _, _ in kids}
    order, stack, seen = [], [link for link in mass if link not in children], set()
    while stack:
        link = stack.pop()
        if link in seen:
            continue
        seen.add(link)
        order.append(link)
        stack.extend(c for c, _, _ in child_of.get(link, ()))
    for link in reversed(order):
        below[link] = mass.get(link, 0.0) + sum(below.get(c, 0.0)
                                                for c, _, _ in child_of.get(link, ()))
    return tuple(sorted(name for kids in child_of.values() for c, name, kind in kids
                        if kind in MOVING and below.get(c, 0.0) <= 0.0))


def chains(root: ET.Element) -> list[tuple[str, tuple[str, ...]]]:
    """``(leaf link, moving joints from the root to it)`` per arm of a URDF's tree.

    One entry per distinct set of moving joints (the deepest leaf, then by name), leaving out
    the chains another chain continues. A gripper's joints (:func:`gripper_joints`) do not
    count as moving, nor do the joints that move no mass (:func:`massless_joints`).
    """
    drives, mimics = gripper_joints(root)
    gripper = set(drives) | set(mimics) | set(massless_joints(root))
    parent_of: dict[str, tuple[str, str, str]] = {}  # child link -> (parent link, joint, type)
    parents = set()
    for j in root.findall("joint"):
        p, c = j.find("parent"), j.find("child")
        if p is None or c is None:
            continue
        parent_of[c.get("link", "")] = (p.get("link", ""), j.get("name", ""), j.get("type", ""))
        parents.add(p.get("link", ""))
    leaves = sorted(link.get("name", "") for link in root.findall("link")
                    if link.get("name", "") not in parents)
    best: dict[tuple[str, ...], tuple[int, str]] = {}
    for leaf in leaves:
        moving: list[str] = []
        depth, link, seen = 0, leaf, set()
        while link in parent_of and link not in seen:
            seen.add(link)
            link, joint, kind = parent_of[link]
            depth += 1
            if kind in MOVING and joint not in gripper:
                moving.append(joint)
        if not moving:
            continue
        key = tuple(reversed(moving))
        if key not in best or depth > best[key][0]:
            best[key] = (depth, leaf)
    # A chain that another one continues (a visual frame or a camera half-way up an arm, a
    # rotor link on a leg) does not end an arm.
    ends = [key for key in best if not any(len(o) > len(key) and o[:len(key)] == key
                                           for o in best)]
    return sorted(((best[key][1], key) for key in ends), key=lambda e: e[0])


def _refused(path: Path, name: str, reason: str) -> ArmJob:
    return ArmJob(urdf=str(path), name=name, refused=_one_line(reason))


def _from_toml(path: Path, toml: Path, name: str) -> list[ArmJob]:
    try:
        doc = tomllib.loads(toml.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        return [_refused(path, name, f"{toml.name}: {exc}")]
    arms = doc.get("arm", [doc])
    if not isinstance(arms, list) or not arms:
        return [_refused(path, name, f"{toml.name}: [[arm]] must be a list of tables")]
    jobs = []
    for i, arm in enumerate(arms):
        label = name if len(arms) == 1 else f"{name}:{arm.get('frame', i)}"
        frame, base, home = arm.get("frame"), arm.get("base"), arm.get("home")
        if not isinstance(frame, str) or not frame:
            jobs.append(_refused(path, label, f"{toml.name}: 'frame' (a string) is required"))
            continue
        if base is not None and not isinstance(base, str):
            jobs.append(_refused(path, label, f"{toml.name}: 'base' must be a link name"))
            continue
        if home is not None:
            if not (isinstance(home, list)
                    and all(isinstance(x, int | float) and not isinstance(x, bool) for x in home)):
                jobs.append(_refused(path, label, f"{toml.name}: 'home' must be a list of numbers"))
                continue
            home = tuple(float(x) for x in home)
        transmissions = arm.get("transmissions", "lock")
        if transmissions not in POLICIES:
            valid = " or ".join('"' + k + '"' for k in POLICIES)
            jobs.append(_refused(path, label, f"{toml.name}: 'transmissions' must be {valid}, "
                                 f"not {transmissions!r}"))
            continue
        try:
            lock = _toml_lock(arm.get("lock", ()))
            limit = _toml_limit(arm.get("torque_limit"))
        except ValueError as exc:
            jobs.append(_refused(path, label, f"{toml.name}: {exc}"))
            continue
        jobs.append(ArmJob(urdf=str(path), frame=frame, name=label, base=base, home=home,
                           lock=lock, torque_limit=limit, transmissions=transmissions))
    return jobs


def _number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _toml_lock(value: object) -> tuple[tuple[str, float | None], ...]:
    if isinstance(value, dict) and all(_number(v) for v in value.values()):
        return tuple((str(k), float(v)) for k, v in value.items())
    if isinstance(value, list | tuple) and all(isinstance(k, str) for k in value):
        return tuple((k, None) for k in value)
    raise ValueError("'lock' must be a list of joint names or a table {joint = value}")


def _toml_limit(value: object) -> tuple[float, ...] | None:
    if value is None:
        return None
    if _number(value):
        return (float(value),)
    if isinstance(value, list) and value and all(_number(x) for x in value):
        return tuple(float(x) for x in value)
    raise ValueError("'torque_limit' must be a number or a list of numbers [N·m]")


def jobs_for_urdf(path: Path, name: str | None = None) -> list[ArmJob]:
    """The arms of one URDF file (see the module docstring); never raises for a bad file."""
    name = name or path.stem
    toml = path.with_suffix(".toml")
    try:
        root = ET.fromstring(path.read_bytes())
    except (OSError, ET.ParseError) as exc:
        return [_refused(path, name, f"not a readable XML file: {exc}")]
    if root.tag != "robot":
        return [_refused(path, name, f"no <robot> root element (found <{root.tag}>): not a URDF")]
    for j in root.findall("joint"):
        if j.get("type") in FLOATING:
            return [_refused(path, name, f"floating base: joint {j.get('name')!r} is "
                             f"{j.get('type')} (a moving root); give the arm a fixed base")]
    names = {j.get("name") for j in root.findall("joint")}
    for j in root.findall("joint"):
        m = j.find("mimic")
        if m is not None and m.get("joint") not in names:
            return [_refused(path, name, f"joint {j.get('name')!r} mimics {m.get('joint')!r}, "
                             "which the URDF does not have (Pinocchio refuses the file)")]
    if toml.is_file():
        return _from_toml(path, toml, name)
    found = chains(root)
    massless = massless_joints(root)
    if not found:
        others = [what for what, there in (
            ("a gripper's (mimic) joints", any(gripper_joints(root))),
            ("joints that move no mass (no <inertial> below them)", massless))
            if there]
        return [_refused(path, name, "no movable chain: no link below a revolute, continuous "
                         "or prismatic joint" + (f" other than {' and '.join(others)}"
                                                 if others else ""))]
    lock = tuple((j, None) for j in (*gripper_joints(root)[0], *massless))
    if len(found) == 1:
        return [ArmJob(urdf=str(path), frame=found[0][0], name=name, lock=lock)]
    return [ArmJob(urdf=str(path), frame=leaf, name=f"{name}:{leaf}", lock=lock)
            for leaf, _ in found]


def urdf_dir_jobs(directory: str | Path, seed: int = 0, plant: str = "pinocchio"
                  ) -> list[ArmJob]:
    """Every arm of every ``*.urdf`` under ``directory``, named by the file's stem (with its
    first directory under ``directory`` where two files share a stem)."""
    directory = Path(directory)
    jobs: list[ArmJob] = []
    paths = sorted(directory.rglob("*.urdf"))
    stems = [p.stem for p in paths]
    for path in paths:
        rel = path.relative_to(directory)
        name = path.stem if stems.count(path.stem) == 1 else f"{rel.parts[0]}/{path.stem}"
        for job in jobs_for_urdf(path, name=name):
            jobs.append(ArmJob(**{**job.__dict__, "seed": seed, "plant": plant}))
    return jobs


def example_robot_data_jobs(seed: int = 0, plant: str = "pinocchio") -> list[ArmJob]:
    """Every arm of every robot ``example-robot-data`` ships (its ``robots/`` directory)."""
    return urdf_dir_jobs(example_robot_data_dir(), seed=seed, plant=plant)
