"""Controller configuration files (TOML, read with :mod:`tomllib`).

A file describes one controller; units are part of the key names (SI)::

    [robot]
    name = "artra2"              # a load_robot short name, or:
    # urdf = "arm.urdf"          # a URDF path (relative to this file)
    frame = "tool"               # control-point frame (optional with a short name)
    torque_limit_nm = 120.0      # optional: scalar or per joint [N·m]

    [task]
    axes = "xz"                  # "x", "xz", "zx", "xyz", ... or "pose"; per-axis values
                                 # below follow this order ("zx": z first)

    [impedance]                  # per task axis (a scalar applies to every axis)
    inertia_kg = [1.2, 2.0]      # M_o [kg]
    frequency_hz = [1.2, 1.0]    # natural frequency [Hz]
    damping_ratio = [0.2, 0.4]   # ζ

    [compensator]                # the error dynamics it should give (SPEC §3); optional
    frequency_hz = 2.0
    damping_ratio = 0.7
    integral_ratio = 0.25
    integral_limit_n = 50.0      # anti-windup bound on |K_i ∫e| [N]

    [controller]
    mode = "pid"                 # conventional | pd | pid

:func:`load_config` validates everything before it builds anything, and builds everything
before it returns: an error is one :class:`~controller.errors.ConfigError` naming the file, the
key and what is valid, and nothing is half-loaded.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from pathlib import Path
from typing import Any

from controller.errors import ConfigError, ImpedanceError
from controller.gains import MODES, CompensatorGains, TargetImpedance
from controller.robots import Robot, load_robot, load_urdf, robot_names
from controller.task import TaskSpace

#: Largest configuration file accepted [bytes].
MAX_CONFIG_BYTES = 1024 * 1024

# section -> {key: (kind, required)}; kind: "str", "num" (scalar), "nums" (scalar or list)
_SCHEMA: dict[str, dict[str, tuple[str, bool]]] = {
    "robot": {"name": ("str", False), "urdf": ("str", False), "frame": ("str", False),
              "torque_limit_nm": ("nums", False)},
    "task": {"axes": ("str", True)},
    "impedance": {"inertia_kg": ("nums", True), "frequency_hz": ("nums", True),
                  "damping_ratio": ("nums", True)},
    "compensator": {"frequency_hz": ("nums", False), "damping_ratio": ("nums", False),
                    "integral_ratio": ("num", False), "integral_limit_n": ("nums", False)},
    "controller": {"mode": ("str", False)},
}
_REQUIRED_SECTIONS = ("robot", "task", "impedance")


@dataclasses.dataclass(frozen=True, eq=False)
class ControllerConfig:
    """A validated configuration: everything needed to build an ImpedanceController.

    Attributes:
        path: The file it came from.
        robot: The arm.
        task: The task space.
        impedance: Target impedance.
        compensator: Compensator gains.
        mode: ``conventional``, ``pd`` or ``pid``.
    """

    path: Path
    robot: Robot
    task: TaskSpace
    impedance: TargetImpedance
    compensator: CompensatorGains
    mode: str

    def build(self, **kwargs: Any) -> Any:
        """The :class:`controller.law.ImpedanceController` of this configuration."""
        from controller.law import ImpedanceController

        return ImpedanceController(self.robot, self.task, self.impedance, self.compensator,
                                   self.mode, **kwargs)


def _err(path: Path, key: str, reason: str) -> ConfigError:
    return ConfigError(path, f"{key}: {reason}")


def _kind_ok(kind: str, value: Any) -> bool:
    def num(x: Any) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)

    if kind == "str":
        return isinstance(value, str) and value != ""
    if kind == "num":
        return num(value)
    return num(value) or (isinstance(value, list) and len(value) > 0 and all(num(x) for x in value))


_KIND_TEXT = {"str": "a non-empty string", "num": "a finite number",
              "nums": "a finite number or a non-empty list of finite numbers"}


def _validate(path: Path, doc: dict[str, Any]) -> str:
    for section in doc:
        if section not in _SCHEMA:
            raise _err(path, f"[{section}]",
                       f"unknown section; valid sections: {', '.join(_SCHEMA)}")
        if not isinstance(doc[section], dict):
            raise _err(path, section, "must be a table ([section])")
    for section in _REQUIRED_SECTIONS:
        if section not in doc:
            raise _err(path, f"[{section}]", "missing section")
    for section, table in doc.items():
        schema = _SCHEMA[section]
        for key, value in table.items():
            if key not in schema:
                raise _err(path, f"[{section}].{key}",
                           f"unknown key (check its unit suffix); valid keys: {', '.join(schema)}")
            kind = schema[key][0]
            if not _kind_ok(kind, value):
                raise _err(path, f"[{section}].{key}",
                           f"got {value!r} ({type(value).__name__}); expected {_KIND_TEXT[kind]}")
        for key, (_, required) in schema.items():
            if required and key not in table:
                raise _err(path, f"[{section}].{key}", "missing key")
    robot = doc["robot"]
    if ("name" in robot) == ("urdf" in robot):
        raise _err(path, "[robot]", "give exactly one of name = '<short name>' or "
                   f"urdf = '<path>'; short names: {', '.join(robot_names())}")
    if "urdf" in robot and "frame" not in robot:
        raise _err(path, "[robot].frame", "missing key (required with urdf)")
    mode = doc.get("controller", {}).get("mode", "pid")
    if mode not in MODES:
        raise _err(path, "[controller].mode", f"got {mode!r}; choose one of: {', '.join(MODES)}")
    return str(mode)


def load_config(path: str | os.PathLike[str]) -> ControllerConfig:
    """Read, validate and build a controller configuration.

    Raises:
        ConfigError: unreadable file, TOML syntax error, unknown/missing section or key,
            wrong type, or values the objects refuse — naming the file and the key.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(path, "file not found" if not path.exists() else "not a regular file")
    size = path.stat().st_size
    if size > MAX_CONFIG_BYTES:
        raise ConfigError(path, f"file is {size} bytes; refusing configs over {MAX_CONFIG_BYTES}")
    try:
        with path.open("rb") as fh:
            doc = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, f"not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(path, f"cannot be read: {exc}") from None
    mode = _validate(path, doc)
    rob, imp_t, comp_t = doc["robot"], doc["impedance"], doc.get("compensator", {})
    key = "[robot]"
    try:
        limit = rob.get("torque_limit_nm")
        if "name" in rob:
            key = "[robot].name"
            robot = load_robot(rob["name"], frame=rob.get("frame"))
            if limit is not None:
                key = "[robot].torque_limit_nm"
                robot = robot.with_torque_limit(limit)
        else:
            key = "[robot].urdf"
            urdf = Path(rob["urdf"])
            urdf = urdf if urdf.is_absolute() else path.parent / urdf
            robot = load_urdf(urdf, rob["frame"], torque_limit=limit)
        key = "[task].axes"
        task = TaskSpace.parse(doc["task"]["axes"])
        key = "[impedance]"
        imp = TargetImpedance.from_frequency(imp_t["inertia_kg"], imp_t["frequency_hz"],
                                             imp_t["damping_ratio"]).broadcast(task.dim)
        key = "[compensator]"
        comp = CompensatorGains.design(
            imp, frequency_hz=comp_t.get("frequency_hz", 2.0),
            damping_ratio=comp_t.get("damping_ratio", 0.7),
            integral_ratio=float(comp_t.get("integral_ratio", 0.25)),
            integral_limit=comp_t.get("integral_limit_n", 50.0))
        key = "[controller]"
        cfg = ControllerConfig(path, robot, task, imp, comp, mode)
        cfg.build()  # every cross-check the controller makes (task vs arm) happens now
    except ConfigError as exc:
        raise _err(path, key, exc.reason) from None
    except ImpedanceError as exc:
        raise _err(path, key, str(exc)) from None
    return cfg

