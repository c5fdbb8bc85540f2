"""Task spaces: which world-aligned coordinates of the control point the law acts on."""

from __future__ import annotations

import dataclasses

import numpy as np

from controller.errors import ConfigError

_AXIS = {"x": 0, "y": 1, "z": 2}


@dataclasses.dataclass(frozen=True)
class TaskSpace:
    """A selection of the 6 rows of the ``LOCAL_WORLD_ALIGNED`` frame Jacobian.

    Attributes:
        position_axes: World axes of the position that are controlled (subset of x, y, z), in
            the order given: ``position("zx")`` is (2, 0), its first axis is z. Per-axis values
            (impedance, gains, targets, errors) follow this order.
        orientation: Whether the orientation (3 rotational axes, SO(3) log-map error) is too.
    """

    position_axes: tuple[int, ...]
    orientation: bool = False

    def __post_init__(self) -> None:
        axes = tuple(self.position_axes)
        if any(type(a) not in (int,) and not isinstance(a, np.integer) for a in axes) or any(
                a not in (0, 1, 2) for a in axes):
            raise ConfigError("task", f"position axes must be among 0, 1, 2 (x, y, z); got {axes}")
        if len(set(axes)) != len(axes):
            raise ConfigError("task", f"position axes must be distinct; got {axes}")
        if not axes and not self.orientation:
            raise ConfigError("task", "a task needs at least one axis")
        if self.orientation and axes != (0, 1, 2):
            raise ConfigError("task", f"a pose task controls x, y, z in that order; got {axes}")
        # Kept in the order given (not sorted): per-axis values land on the axis named.
        object.__setattr__(self, "position_axes", tuple(int(a) for a in axes))

    @classmethod
    def position(cls, axes: str = "xyz") -> TaskSpace:
        """Position task on the named world axes, e.g. ``"xz"`` (the paper's vertical plane).

        The order is kept: ``"zx"`` is the task (z, x), whose first per-axis value (inertia,
        target, error ...) is z's.
        """
        if not isinstance(axes, str):
            raise ConfigError("task", f"axes must be a string of 'x', 'y', 'z', got {axes!r}")
        try:
            idx = tuple(_AXIS[c] for c in axes.lower())
        except KeyError:
            raise ConfigError("task", f"axes {axes!r}: use letters among 'x', 'y', 'z'") from None
        if len(set(idx)) != len(idx):
            raise ConfigError("task", f"axes {axes!r}: each of 'x', 'y', 'z' at most once")
        return cls(idx)

    @classmethod
    def pose(cls) -> TaskSpace:
        """6-D pose task: position (x, y, z) and orientation."""
        return cls((0, 1, 2), orientation=True)

    @classmethod
    def parse(cls, spec: str) -> TaskSpace:
        """``"xz"``, ``"xyz"`` or ``"pose"``."""
        if not isinstance(spec, str):
            raise ConfigError("task", f"task must be 'pose' or axes such as 'xz', got {spec!r}")
        return cls.pose() if spec.lower() in ("pose", "6d", "6") else cls.position(spec)

    @property
    def n_position(self) -> int:
        return len(self.position_axes)

    @property
    def dim(self) -> int:
        return self.n_position + (3 if self.orientation else 0)

    @property
    def rows(self) -> np.ndarray:
        """Row indices into a 6×nv LOCAL_WORLD_ALIGNED Jacobian (linear rows 0–2, angular 3–5)."""
        return np.array(self.position_axes + ((3, 4, 5) if self.orientation else ()), dtype=np.intp)

    @property
    def labels(self) -> list[str]:
        names = ["x", "y", "z"]
        return [names[a] for a in self.position_axes] + (["rx", "ry", "rz"] if self.orientation else [])

    def __str__(self) -> str:
        return "pose" if self.orientation else "".join(self.labels)
