"""One exception tree for the whole library.

Every error names the file, value or frame at fault and, where there is a finite set of valid
choices, lists them (pink's ``FrameNotFound(name, frames)`` is the model).
"""

from __future__ import annotations

from collections.abc import Iterable


class ImpedanceError(Exception):
    """Base class of every error this library raises on purpose."""


class UrdfError(ImpedanceError, ValueError):
    """A URDF file is missing, unreadable, malformed or physically invalid."""

    def __init__(self, path: object, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


class FrameNotFoundError(ImpedanceError, KeyError):
    """A frame name does not exist in the model; the message lists the frames that do."""

    def __init__(self, name: str, frames: Iterable[str], source: str = "model",
                 role: str = "frame") -> None:
        self.name = name
        self.frames = sorted(set(frames))
        self.source = source
        self.role = role
        super().__init__(name)

    def __str__(self) -> str:
        return (
            f"{self.role} {self.name!r} not found in {self.source}; "
            f"available frames: {', '.join(self.frames)}"
        )


class RobotNotFoundError(ImpedanceError, KeyError):
    """An arm short name is unknown; the message lists the names that exist."""

    def __init__(self, name: str, choices: Iterable[str]) -> None:
        self.name = name
        self.choices = sorted(choices)
        super().__init__(name)

    def __str__(self) -> str:
        return f"unknown robot {self.name!r}; choose one of: {', '.join(self.choices)}"


class InvalidValueError(ImpedanceError, ValueError):
    """A named parameter has a value outside what is accepted (the base of the parameter errors).

    Attributes:
        name: The parameter at fault.
        value: The value given.
        valid: What would have been accepted.
    """

    def __init__(self, name: str, value: object, valid: str) -> None:
        self.name = name
        self.value = value
        self.valid = valid
        super().__init__(f"invalid {name} = {value!r}: {valid}")


class InvalidGainError(InvalidValueError):
    """A gain or impedance parameter is out of its valid range."""


class InvalidStateError(ImpedanceError, ValueError):
    """A state handed to the controller (q, v, wrench, dt, target) is malformed or non-finite."""

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


class ConfigError(ImpedanceError, ValueError):
    """A configuration (file or object) has a wrong type, unit or a missing key."""

    def __init__(self, source: object, reason: str) -> None:
        self.source = str(source)
        self.reason = reason
        super().__init__(f"{self.source}: {reason}")
