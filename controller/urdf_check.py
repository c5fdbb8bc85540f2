"""A URDF's tree and numbers, checked with the standard library before Pinocchio parses it.

Pinocchio's URDF parser (urdfdom on TinyXML2) trusts its input: a kinematic cycle or a serial
chain of 4 500 links overflows its recursion (a segfault), one element with 200 000 attributes
takes minutes, and a number it cannot read (``ixx="nan"``, ``ixx="0,0012"``) becomes 0 with one
line on stderr. :func:`check_urdf_tree` reads the file with :mod:`xml.etree.ElementTree` first
(a streaming parse that stops at the first cap exceeded) and refuses, with a
:class:`~controller.errors.UrdfError` naming the file, the element and the value, anything that
would crash, hang or be silently misread.

Caps (a robot description is kilobytes: the largest ``example-robot-data`` URDF, TIAGo dual, is
211 kB with 102 links):

========================  ==========  =======================================================
cap                       value       why
========================  ==========  =======================================================
file size                 4 MiB       20 × the largest description in example-robot-data
elements                  100 000     every element of the file, comments excluded
attributes per element    64          a URDF element has at most 6 (``<inertia>``)
element nesting           32          a URDF nests 5 deep (robot/link/visual/geometry/mesh)
links                     1 000       a humanoid has about 100
links from the root       200         Pinocchio's parser recurses once per link (≈ 2 kB of
                                      C stack each: 4 500 overflow an 8 MiB stack)
joint effort              1e5 N·m     ``MAX_EFFORT``: a 1 t payload on a 10 m lever
link mass                 1e5 kg      ``MAX_MASS``
rotational inertia        1e5 kg·m²   ``MAX_INERTIA``, each entry of the tensor
offsets (``xyz``)         1 km        ``MAX_OFFSET``, each coordinate
========================  ==========  =======================================================

The tree: exactly one root link, every other link the child of exactly one joint, every joint's
parent and child links declared, no cycle, unique link and joint names.

The numbers that Pinocchio reads (``<inertial>``: origin, mass, inertia; ``<joint>``: origin,
axis, limit, dynamics) must be plain decimal numbers ('.' as the decimal separator), finite and
within the caps above; masses, efforts, velocities, damping and friction ≥ 0; a moving joint's
axis of non-zero length; an inertia tensor positive semi-definite to within
``PSD_ATOL`` + 1e-6 × its largest moment (TIAGo's antennas have −3.5e-8 kg·m²; the merged
bodies are checked strictly after Pinocchio has built the model), except on the fixed base (the
root link and the links welded to it by fixed joints), whose inertia never enters M(q): the
trunk of Romeo's small model has a principal moment of −0.021 kg·m². The triangle inequality of the
principal moments (I₁ + I₂ ≥ I₃) is *not* enforced: 12 example-robot-data URDFs that Pinocchio
loads break it (Allegro hand by 20 %, PR2's placeholder sensor mount and Romeo's small model by
a factor 5), and an inertia that breaks it still gives a positive-definite M(q).
An effort of 0 is left to :func:`controller.robots.load_urdf`, which asks for ``torque_limit=``.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from controller.errors import UrdfError

#: Largest URDF accepted [bytes].
MAX_URDF_BYTES = 4 * 1024 * 1024
#: Largest number of XML elements in a URDF.
MAX_ELEMENTS = 100_000
#: Largest number of attributes on one element.
MAX_ATTRIBUTES = 64
#: Deepest element nesting (the <robot> element is depth 1).
MAX_NESTING = 32
#: Largest number of links.
MAX_LINKS = 1000
#: Longest chain of links from the root link (the root counts 1).
MAX_CHAIN = 200
#: Largest joint effort limit [N·m or N].
MAX_EFFORT = 1e5
#: Largest link mass [kg].
MAX_MASS = 1e5
#: Largest entry of a rotational inertia tensor [kg·m²].
MAX_INERTIA = 1e5
#: Largest coordinate of an ``xyz`` offset [m].
MAX_OFFSET = 1e3
#: How negative the smallest principal moment of one link may be (plus 1e-6 of the largest) [kg·m²].
PSD_ATOL = 1e-6

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_CHUNK = 64 * 1024
_INERTIA_KEYS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
_MOVING = ("revolute", "continuous", "prismatic")


def check_urdf_tree(path: Path, text: str, defer_inertia: bool = False) -> dict[str, str]:
    """Refuse a URDF that would crash, hang or be misread by Pinocchio's parser.

    Args:
        path: The file (for messages).
        text: Its contents (already read as UTF-8, DOCTYPE/ENTITY-free).
        defer_inertia: Return the moving links whose rotational inertia is not positive
            semi-definite instead of refusing the file: the caller knows which links the arm
            moves (:func:`controller.robots.load_urdf` locks the rest to the base, where their
            inertia never enters M(q)). Pinocchio parses such a file.

    Returns:
        ``{link: reason}`` of the deferred links (empty unless ``defer_inertia``).

    Raises:
        UrdfError: the first problem found, naming the file, the element and the value.
    """
    if len(text.encode("utf-8")) > MAX_URDF_BYTES:
        raise UrdfError(path, f"file is over {MAX_URDF_BYTES} bytes; refusing larger URDFs")
    root = _parse(path, text)
    links: dict[str, ET.Element] = {}
    for el in root.findall("link"):
        name = el.get("name", "")
        if not name:
            raise UrdfError(path, "a <link> has no name")
        if name in links:
            raise UrdfError(path, f"link {name!r} is declared twice")
        links[name] = el
    if not links:
        raise UrdfError(path, "no <link> element: nothing to build a model from")
    if len(links) > MAX_LINKS:
        raise UrdfError(path, f"{len(links)} links; refusing URDFs with more than {MAX_LINKS}")
    parent_of: dict[str, tuple[str, str, str]] = {}  # child link -> (joint, parent link, type)
    children: dict[str, list[str]] = {name: [] for name in links}
    joints: set[str] = set()
    for el in root.findall("joint"):
        jname = el.get("name", "")
        if not jname:
            raise UrdfError(path, "a <joint> has no name")
        if jname in joints:
            raise UrdfError(path, f"joint {jname!r} is declared twice")
        joints.add(jname)
        where = f"joint {jname!r}"
        ends = []
        for tag in ("parent", "child"):
            sub = el.find(tag)
            link = None if sub is None else sub.get("link")
            if not link:
                raise UrdfError(path, f"{where} has no <{tag} link=...>")
            if link not in links:
                raise UrdfError(path, f"{where}: {tag} link {link!r} is not declared "
                                      f"(links: {_names(links)})")
            ends.append(link)
        parent, child = ends
        if child == parent:
            raise UrdfError(path, f"{where} joins link {child!r} to itself (a kinematic cycle)")
        if child in parent_of:
            raise UrdfError(path, f"link {child!r} is the child of two joints "
                                  f"({parent_of[child][0]!r} and {jname!r}): a URDF is a tree")
        parent_of[child] = (jname, parent, el.get("type", ""))
        children[parent].append(child)
        _check_joint(path, where, el)
    roots = [name for name in links if name not in parent_of]
    if not roots:
        raise UrdfError(path, "no root link: every link is some joint's child (a kinematic "
                              "cycle)")
    if len(roots) > 1:
        raise UrdfError(path, f"{len(roots)} root links ({_names(roots)}): the links must form "
                              "one tree (is a joint missing?)")
    depth = {roots[0]: 1}
    stack = [roots[0]]
    while stack:  # iterative: a deep chain must not recurse here either
        name = stack.pop()
        for child in children[name]:
            depth[child] = depth[name] + 1
            if depth[child] > MAX_CHAIN:
                raise UrdfError(path, f"a chain of more than {MAX_CHAIN} links from the root "
                                      f"{roots[0]!r} (at link {child!r}); refusing deeper trees")
            stack.append(child)
    if len(depth) < len(links):
        cycle = [name for name in links if name not in depth]
        raise UrdfError(path, f"kinematic cycle: links {_names(cycle)} are not reachable from "
                              f"the root link {roots[0]!r}")
    base = {roots[0]}  # the fixed base: the root and the links welded to it
    for name in sorted(depth, key=depth.__getitem__):
        if name in parent_of and parent_of[name][2] == "fixed" and parent_of[name][1] in base:
            base.add(name)
    deferred: dict[str, str] = {}
    for name, el in links.items():
        bad = _check_inertial(path, f"link {name!r}", el, tensor_enters_m=name not in base)
        if bad is not None:
            if not defer_inertia:
                raise UrdfError(path, bad)
            deferred[name] = bad
    return deferred


def _names(names: Iterable[str]) -> str:
    items = sorted(names)
    shown = ", ".join(repr(n) for n in items[:8])
    return shown + (f" ... ({len(items)} in all)" if len(items) > 8 else "")


def _parse(path: Path, text: str) -> ET.Element:
    """The <robot> element, parsed as a stream that stops at the first cap exceeded."""
    parser = ET.XMLPullParser(events=("start", "end"))
    depth = elements = 0
    root: ET.Element | None = None
    try:
        for i in range(0, len(text), _CHUNK):
            parser.feed(text[i : i + _CHUNK])
            for event, el in parser.read_events():
                if event == "end":
                    depth -= 1
                    continue
                depth += 1
                elements += 1
                if root is None:
                    root = el
                if depth > MAX_NESTING:
                    raise UrdfError(path, f"elements nested more than {MAX_NESTING} deep "
                                          f"(at <{el.tag}>)")
                if elements > MAX_ELEMENTS:
                    raise UrdfError(path, f"more than {MAX_ELEMENTS} XML elements; refusing")
                if len(el.attrib) > MAX_ATTRIBUTES:
                    raise UrdfError(path, f"<{el.tag} name={el.get('name')!r}> has "
                                          f"{len(el.attrib)} attributes; refusing more than "
                                          f"{MAX_ATTRIBUTES} on one element")
        parser.close()
    except ET.ParseError as exc:
        raise UrdfError(path, f"not well-formed XML: {exc}") from None
    if root is None or root.tag != "robot":
        tag = None if root is None else root.tag
        raise UrdfError(path, f"the root element is <{tag}>, not <robot>: not a URDF")
    return root


def _number(path: Path, where: str, el: ET.Element, key: str, default: float | None = None,
            low: float = -math.inf, high: float = math.inf, what: str = "") -> float | None:
    raw = el.get(key)
    if raw is None:
        return default
    value = _parse_number(path, where, el, key, raw.strip())
    if not low <= value <= high:
        raise UrdfError(path, f"{where}: <{el.tag} {key}=\"{raw}\"> is out of range; valid: "
                              f"{what or f'{low:g} to {high:g}'}")
    return value


def _parse_number(path: Path, where: str, el: ET.Element, key: str, raw: str) -> float:
    if not _NUMBER.fullmatch(raw):
        hint = " (use '.' as the decimal separator)" if "," in raw else ""
        raise UrdfError(path, f"{where}: <{el.tag} {key}=\"{raw}\"> is not a finite decimal "
                              f"number{hint}; Pinocchio would read it as 0")
    value = float(raw)
    if not math.isfinite(value):
        raise UrdfError(path, f"{where}: <{el.tag} {key}=\"{raw}\"> overflows a double")
    return value


def _vector(path: Path, where: str, el: ET.Element | None, key: str,
            bound: float | None = None) -> np.ndarray | None:
    if el is None or el.get(key) is None:
        return None
    raw = el.get(key, "")
    parts = raw.split()
    if len(parts) != 3:
        raise UrdfError(path, f"{where}: <{el.tag} {key}=\"{raw}\"> needs 3 numbers")
    vec = np.array([_parse_number(path, where, el, key, p) for p in parts])
    if bound is not None and np.max(np.abs(vec)) > bound:
        raise UrdfError(path, f"{where}: <{el.tag} {key}=\"{raw}\"> is beyond ±{bound:g} m")
    return vec


def _check_origin(path: Path, where: str, el: ET.Element) -> None:
    origin = el.find("origin")
    _vector(path, where, origin, "xyz", MAX_OFFSET)
    _vector(path, where, origin, "rpy")


def _check_joint(path: Path, where: str, el: ET.Element) -> None:
    _check_origin(path, where, el)
    kind = el.get("type", "")
    axis = _vector(path, where, el.find("axis"), "xyz")
    if axis is not None and kind in _MOVING and not float(np.linalg.norm(axis)) > 1e-9:
        raise UrdfError(path, f"{where}: <axis xyz=\"{el.find('axis').get('xyz')}\"> has zero "  # type: ignore[union-attr]
                              "length: the joint would move nothing (a singular inertia matrix)")
    limit = el.find("limit")
    if limit is not None:
        _number(path, where, limit, "effort", low=0.0, high=MAX_EFFORT,
                what=f"0 to {MAX_EFFORT:g} [N·m or N] (0: give torque_limit= when loading)")
        _number(path, where, limit, "velocity", low=0.0, what=">= 0 [rad/s or m/s]")
        lower = _number(path, where, limit, "lower")
        upper = _number(path, where, limit, "upper")
        if lower is not None and upper is not None and kind in ("revolute", "prismatic") \
                and upper < lower:
            raise UrdfError(path, f"{where}: <limit lower=\"{lower:g}\" upper=\"{upper:g}\">: "
                                  "the upper limit is below the lower one")
    dyn = el.find("dynamics")
    if dyn is not None:
        for key in ("damping", "friction"):
            _number(path, where, dyn, key, low=0.0, what=">= 0")


def _check_inertial(path: Path, where: str, link: ET.Element, tensor_enters_m: bool
                    ) -> str | None:
    """Raise on a malformed ``<inertial>``; return why its tensor is not positive
    semi-definite where that matters (``tensor_enters_m``), else None."""
    inertial = link.find("inertial")
    if inertial is None:
        return None  # a massless link; load_urdf checks that every joint still moves some mass
    _check_origin(path, where, inertial)
    mass = inertial.find("mass")
    if mass is None or mass.get("value") is None:
        raise UrdfError(path, f"{where}: <inertial> without <mass value=...>")
    _number(path, where, mass, "value", low=0.0, high=MAX_MASS, what=f"a mass 0 to {MAX_MASS:g} kg")
    tensor = inertial.find("inertia")
    if tensor is None:
        raise UrdfError(path, f"{where}: <inertial> without <inertia ixx=... izz=...>")
    missing = [k for k in _INERTIA_KEYS if tensor.get(k) is None]
    if missing:
        raise UrdfError(path, f"{where}: <inertia> lacks {', '.join(missing)}")
    ixx, ixy, ixz, iyy, iyz, izz = (
        float(_number(path, where, tensor, k, low=-MAX_INERTIA, high=MAX_INERTIA,  # type: ignore[arg-type]
                      what=f"|value| <= {MAX_INERTIA:g} kg·m²")) for k in _INERTIA_KEYS)
    inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    eig = np.linalg.eigvalsh(inertia)  # ascending
    scale = float(np.max(np.abs(eig)))
    if tensor_enters_m and eig[0] < -(PSD_ATOL + 1e-6 * scale):
        return (f"{where}: rotational inertia is not positive semi-definite "
                f"(principal moments {np.round(eig, 9).tolist()} kg·m²)")
    return None
