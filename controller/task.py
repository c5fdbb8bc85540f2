"""Task spaces: which world-aligned coordinates of the control point the law acts on.

:func:`task_fit` / :func:`task_for` choose the task a chain can do: a 6-D pose only where it
can hold one (nv ≥ 6, rank 6 at home), else the position axes it moves, with a sentence why.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from controller.errors import ConfigError

if TYPE_CHECKING:
    from controller.robots import Robot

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


@dataclasses.dataclass(frozen=True)
class TaskFit:
    """The task a chain can do at a configuration, and why (:func:`task_fit`).

    Attributes:
        task: A 6-D pose where the chain can hold one, else position on the axes it moves.
        reason: One sentence for a report.
        singular_values: Of the 6-D Jacobian with its angular rows × ``length`` [m/rad], (≤ 6,).
        position_singular_values: Of its position rows [m/rad], (≤ 3,).
        length: The chain's reach L scaling the angular rows [m].
    """

    task: TaskSpace
    reason: str
    singular_values: tuple[float, ...]
    position_singular_values: tuple[float, ...]
    length: float


#: A position direction the chain moves at under this fraction of its best direction
#: (σ_i / σ_max of the position rows at home) is left out of a position task **[choice: the
#: validation's near-singular home, HOME_COND_MIN]**.
POSITION_COND_MIN = 0.02


def task_fit(robot: Robot, q: np.ndarray | None = None) -> TaskFit:
    """The task that fits the chain at ``q`` (default: its home).

    Rule: a 6-D pose where the chain has nv ≥ 6 joints and its 6-D ``LOCAL_WORLD_ALIGNED``
    Jacobian (angular rows × the reach L, so both halves are in m/rad) has rank 6; otherwise a
    position task on the world axes the chain moves: r = rank of the position rows J_p, the axes
    the first r pivots of a column-pivoted QR of J_pᵀ (the best-conditioned r rows), in x, y, z
    order. Rank counts singular values above ``RANK_TOL`` × L (:mod:`controller.home`) and,
    for the position rows, above :data:`POSITION_COND_MIN` of the largest.
    """
    import pinocchio as pin  # noqa: PLC0415 (task.py stays importable without a model)
    import scipy.linalg  # noqa: PLC0415

    from controller.checks import chain_reach  # noqa: PLC0415
    from controller.home import RANK_TOL  # noqa: PLC0415

    model = robot.model
    q = robot.q_home if q is None else np.asarray(q, dtype=float)
    J = pin.computeFrameJacobian(model, model.createData(), q, robot.frame_id,
                                 pin.LOCAL_WORLD_ALIGNED).reshape(6, model.nv)
    _, reach = chain_reach(model, robot.frame_id)
    length = reach if np.isfinite(reach) and reach > 0 else 1.0
    tol = RANK_TOL * length
    sv6 = np.linalg.svd(np.vstack([J[:3], length * J[3:]]), compute_uv=False)
    svp = np.linalg.svd(J[:3], compute_uv=False)
    rank6 = int(np.sum(sv6 > tol))
    rankp = int(np.sum(svp > tol))
    # A direction the chain moves at under POSITION_COND_MIN of its best is not one it can be
    # stiff along: the task leaves out the axis nearest to it (alex's head: σ 0.0114 m/rad in
    # its weakest direction against 0.6 in its best; on xyz its stiffness read 6.9 % off K_o).
    weak = rankp - int(np.sum(svp > max(tol, POSITION_COND_MIN * float(svp[0]))))
    rankp -= weak
    fit = dict(singular_values=tuple(float(x) for x in sv6),
               position_singular_values=tuple(float(x) for x in svp), length=float(length))
    nv = model.nv
    if nv >= 6 and rank6 == 6:
        return TaskFit(TaskSpace.pose(), (
            f"pose: the chain's {nv} joints span the 6 directions at home (σ_min "
            f"{sv6[5]:.3g} m/rad, angular rows × {length:.2f} m)"), **fit)
    if rankp == 0:
        raise ConfigError(robot.name, f"the chain cannot move frame {robot.frame!r} at home "
                                      f"(position Jacobian σ {np.round(svp, 6).tolist()} m/rad): "
                                      "no position task (a frame on its joints' axes, as a "
                                      "wheel's or a rotor's, only turns)")
    _, _, piv = scipy.linalg.qr(J[:3].T, pivoting=True, mode="economic")
    axes = tuple(sorted(int(a) for a in piv[:rankp]))
    task = TaskSpace(axes)
    why = (f"{nv} joints cannot hold a pose (it needs 6)" if nv < 6 else
           f"the 6-D Jacobian has rank {rank6} at home (σ_6 {sv6[5]:.3g} m/rad): a pose task "
           "would be singular")
    moved = ("along x, y and z" if rankp == 3 else
             f"along {rankp} world axes only ({', '.join('xyz'[a] for a in axes)}; position "
             f"rows rank {rankp})")
    if weak:
        moved += (f"; the next direction at σ {svp[rankp]:.3g} m/rad, {svp[rankp] / svp[0]:.2g} "
                  f"of its best (under {POSITION_COND_MIN:g}): too weak to be stiff along")
    return TaskFit(task, f"position {task}: {why}; the chain moves the frame {moved}", **fit)


def task_for(robot: Robot, q: np.ndarray | None = None) -> TaskSpace:
    """The task of :func:`task_fit` (its reason: ``task_fit(robot).reason``)."""
    return task_fit(robot, q).task
