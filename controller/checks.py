"""What the controller accepts: the measured state, the configuration's unit vectors, the target.

Every refusal is an :class:`~controller.errors.InvalidStateError` naming the field, the value and
what would be valid, raised before anything changes.

**Measured state** (every cycle, allocation-free): float64 arrays of the model's shapes, finite,
``‖q‖ ≤ MAX_JOINT_POSITION``, ``‖v‖ ≤ MAX_JOINT_VELOCITY``, ``‖wrench‖ ≤ MAX_WRENCH`` (one
absurd sample must not poison â and X_m for the next cycles), a finite period ``dt ≥ 0``.

**Unit vectors in q.** A continuous joint's q is a (cos θ, sin θ) pair (a planar joint's last two
entries, a spherical or floating joint's quaternion likewise must have unit norm). Pinocchio uses
the pair as a rotation matrix without normalising it, so a pair off the unit circle scales every
length beyond the joint (``q × 10``: a target 22 m away on the Kinova). Refused when
``|‖(cos, sin)‖ − 1| > UNIT_NORM_TOLERANCE`` (1e-6): an angle-quantised encoder gives exact pairs,
a pair rounded to float32 is within 1e-7, and 1e-6 on a 1 m arm is 1 µm.

**Target** (``set_target``, outside the hot path): the position within the arm's reach,
``‖X_d − c‖ ≤ REACH_FACTOR · R + REACH_MARGIN`` on the task's axes, where ``c`` is the first joint
of the control frame's chain (fixed on a fixed-base arm) and ``R`` the sum of the distances
joint-to-joint along the chain to the frame plus each prismatic joint's stroke: by the triangle
inequality no configuration puts the frame further than R from c. The factor and margin (2, 1 m)
leave room for targets beyond the workspace that push into an obstacle; where the chain's reach is
unbounded (a prismatic joint without limits, a planar or floating joint) ``‖X_d − c‖`` must stay
within ``MAX_TARGET_DISTANCE``. ``‖Ẋ_d‖ ≤ MAX_TARGET_VELOCITY`` and
``‖Ẍ_d‖ ≤ MAX_TARGET_ACCELERATION``; the law's terms of the target (K_o X_d, B_o Ẋ_d, M_o Ẍ_d)
must be finite with the controller's gains.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from controller.errors import ConfigError, InvalidGainError, InvalidStateError

#: Plausibility bounds on the measured state (Euclidean norms): a sample beyond them is a sensor
#: or transport fault, refused before it can poison the estimator or the virtual reference.
MAX_JOINT_POSITION = 1e3  # ‖q‖ [rad]
MAX_JOINT_VELOCITY = 1e3  # ‖v‖ [rad/s]
MAX_WRENCH = 1e6  # ‖(f, m)‖ [N, N·m]
#: Largest |‖(cos, sin)‖ − 1| of a continuous joint's q (and of a quaternion's norm).
UNIT_NORM_TOLERANCE = 1e-6
#: Target bounds: ‖X_d − c‖ ≤ REACH_FACTOR · R + REACH_MARGIN (module docstring).
REACH_FACTOR = 2.0
REACH_MARGIN = 1.0  # [m]
MAX_TARGET_DISTANCE = 1e3  # [m], where the reach is unbounded
MAX_TARGET_VELOCITY = 1e2  # ‖Ẋ_d‖ [m/s, rad/s]
MAX_TARGET_ACCELERATION = 1e4  # ‖Ẍ_d‖ [m/s², rad/s²]

_F64 = np.dtype(np.float64)
_W6 = (6,)
_NUMBER = (int, float, np.integer, np.floating)

#: Joint types whose q holds a unit vector: (offset in the joint's q, length).
_UNIT_PARTS = {
    "JointModelRUBX": (0, 2), "JointModelRUBY": (0, 2), "JointModelRUBZ": (0, 2),
    "JointModelRevoluteUnboundedUnaligned": (0, 2), "JointModelPlanar": (2, 2),
    "JointModelSpherical": (0, 4), "JointModelFreeFlyer": (3, 4),
}


def coerce(value: object) -> object:
    """Real array-likes become float64 arrays outside the hot path; anything else (complex,
    strings, ragged lists) is returned as is, for the shape/dtype check to refuse clearly."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        return value
    return arr.astype(float) if arr.dtype.kind in "iuf" else value


def is_number(value: object) -> bool:
    return isinstance(value, _NUMBER) and not isinstance(value, bool)


def joint_vector(name: str, value: object, nv: int) -> np.ndarray:
    """A scalar or (nv,) real vector as a fresh float64 (nv,) array, or InvalidGainError."""
    arr = coerce(value)
    if not isinstance(arr, np.ndarray) or arr.dtype != _F64 or arr.shape not in ((), (1,), (nv,)):
        raise InvalidGainError(name, value, f"expected a real number or {nv} of them (one per joint)")
    return np.broadcast_to(arr, (nv,)).copy()


def nonnegative_joint_vector(name: str, value: object, nv: int) -> np.ndarray:
    """:func:`joint_vector` with every entry finite and >= 0 (a gain per joint), else
    InvalidGainError."""
    return _nonnegative(name, value, joint_vector(name, value, nv))


def _nonnegative(name: str, value: object, k: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(k)) or np.any(k < 0.0):
        raise InvalidGainError(name, value, "must be finite and >= 0")
    return k


def joint_stiffness(name: str, value: object, nv: int) -> np.ndarray:
    """A joint stiffness as a fresh float64 array: a scalar or (nv,) vector of springs, each
    finite and >= 0, or a symmetric positive semi-definite (nv, nv) matrix; else
    InvalidGainError naming what is wrong."""
    arr = coerce(value)
    if isinstance(arr, np.ndarray) and arr.dtype == _F64 and arr.shape == (nv, nv):
        if not np.all(np.isfinite(arr)):
            raise InvalidGainError(name, value, "must be finite")
        scale = max(float(np.abs(arr).max()), 1e-300)
        asym = float(np.abs(arr - arr.T).max())
        if asym > 1e-9 * scale:
            raise InvalidGainError(name, value, f"must be symmetric (|K − Kᵀ| reaches {asym:.3g})")
        low = float(np.linalg.eigvalsh(0.5 * (arr + arr.T)).min())
        if low < -1e-9 * scale:
            raise InvalidGainError(name, value, "must be positive semi-definite (an eigenvalue "
                                   f"is {low:.3g}): a negative spring pushes the arm away")
        return 0.5 * (arr + arr.T)
    try:
        k = joint_vector(name, value, nv)
    except InvalidGainError:
        raise InvalidGainError(name, value, f"expected a real number, {nv} of them (one per "
                               f"joint) or a symmetric ({nv}, {nv}) matrix") from None
    return _nonnegative(name, value, k)


def as_vector(name: str, value: object, size: int) -> np.ndarray:
    """``value`` itself if it is a finite float64 array of shape (size,), else InvalidStateError."""
    if type(value) is not np.ndarray:
        raise InvalidStateError(
            name, f"expected a numpy float64 array of shape ({size},), got {type(value).__name__}"
        )
    if value.dtype != _F64:
        raise InvalidStateError(name, f"expected dtype float64, got {value.dtype}")
    if value.shape != (size,):
        raise InvalidStateError(name, f"expected shape ({size},), got {value.shape}")
    bad = np.flatnonzero(~np.isfinite(value))
    if bad.size:
        raise InvalidStateError(name, f"non-finite value {value[bad[0]]} at index {int(bad[0])}")
    return value


def check_norm(name: str, arr: np.ndarray, bound: float, unit: str) -> None:
    """InvalidStateError if ‖arr‖ > bound (no overflow warning on huge values)."""
    norm = math.hypot(*arr.tolist())
    if not norm <= bound:
        raise InvalidStateError(
            name, f"norm {norm:.3g} [{unit}] is beyond the plausible {bound:g}: "
            "a sensor or transport fault",
        )


def all_finite(arr: np.ndarray, scratch: np.ndarray) -> bool:
    """True iff every value of ``arr`` is finite; allocates nothing (``scratch``: a bool array of
    ``arr``'s shape). One dot product is finite iff every value is, or it overflowed: then check
    exactly. ``np.vdot`` overflows to inf without a RuntimeWarning."""
    return math.isfinite(np.vdot(arr, arr)) or bool(np.isfinite(arr, out=scratch).all())


def unit_norm_parts(model: pin.Model) -> list[tuple[str, int, int]]:
    """(joint name, first index in q, length) of every unit vector held in q."""
    parts = []
    for j in range(1, model.njoints):
        if model.nqs[j] == model.nvs[j]:
            continue
        kind = model.joints[j].shortname()
        if kind not in _UNIT_PARTS:
            raise ConfigError(model.name, f"joint {model.names[j]!r} of type {kind} (nq != nv) "
                                          f"is not supported; supported: {', '.join(_UNIT_PARTS)}")
        offset, size = _UNIT_PARTS[kind]
        parts.append((str(model.names[j]), int(model.idx_qs[j]) + offset, size))
    return parts


class StateCheck:
    """The measured-state checks of one model, allocation-free on valid input."""

    def __init__(self, model: pin.Model) -> None:
        self.model = model
        self.nq, self.nv = int(model.nq), int(model.nv)
        self._q_shape, self._v_shape = (self.nq,), (self.nv,)
        self.unit_parts = unit_norm_parts(model)

    def check(self, q: np.ndarray, v: np.ndarray, wrench: np.ndarray, dt: float) -> None:
        """The inputs of one cycle (the hot path: a few comparisons and three dot products)."""
        ndarray = np.ndarray
        if not (
            type(q) is ndarray and type(v) is ndarray and type(wrench) is ndarray
            and q.dtype is _F64 and v.dtype is _F64 and wrench.dtype is _F64
            and q.shape == self._q_shape and v.shape == self._v_shape and wrench.shape == _W6
        ):
            for name, arr, size in (("q", q, self.nq), ("v", v, self.nv), ("wrench", wrench, 6)):
                as_vector(name, arr, size)  # raises with the precise reason
        # NaN fails every comparison, so one test per array covers non-finite and implausible.
        # np.vdot, unlike ndarray.dot, overflows to inf without a RuntimeWarning: huge input
        # raises InvalidStateError even where warnings are errors.
        if not (
            np.vdot(q, q) <= MAX_JOINT_POSITION**2 and np.vdot(v, v) <= MAX_JOINT_VELOCITY**2
            and np.vdot(wrench, wrench) <= MAX_WRENCH**2
        ):
            for name, arr, bound, unit in (
                ("q", q, MAX_JOINT_POSITION, "rad"), ("v", v, MAX_JOINT_VELOCITY, "rad/s"),
                ("wrench", wrench, MAX_WRENCH, "N, N·m"),
            ):
                as_vector(name, arr, arr.shape[0])
                check_norm(name, arr, bound, unit)
        if self.unit_parts and not pin.isNormalized(self.model, q, UNIT_NORM_TOLERANCE):
            self.check_unit_norms(q)
        if not (isinstance(dt, _NUMBER) and not isinstance(dt, bool) and math.isfinite(dt)
                and dt >= 0.0):
            raise InvalidStateError(
                "dt", f"measured period must be a finite number >= 0 [s], got {dt!r}"
            )

    def check_configuration(self, q: object, v: object) -> tuple[np.ndarray, np.ndarray | None]:
        """``reset``'s q and v (array-likes), as float64 arrays; v may be None (at rest)."""
        qa = as_vector("q", coerce(q), self.nq)
        check_norm("q", qa, MAX_JOINT_POSITION, "rad")
        self.check_unit_norms(qa)
        if v is None:
            return qa, None
        va = as_vector("v", coerce(v), self.nv)
        check_norm("v", va, MAX_JOINT_VELOCITY, "rad/s")
        return qa, va

    def check_unit_norms(self, q: np.ndarray) -> None:
        """InvalidStateError naming the first joint whose unit vector in q is off the unit norm."""
        for joint, start, size in self.unit_parts:
            part = q[start : start + size]
            norm = math.sqrt(float(np.dot(part, part)))
            if not abs(norm - 1.0) <= UNIT_NORM_TOLERANCE:
                what = "(cos θ, sin θ)" if size == 2 else "quaternion"
                raise InvalidStateError(
                    "q", f"joint {joint!r}: {what} = q[{start}:{start + size}] = "
                    f"{np.array2string(part, precision=6)} has norm {norm:.9g}; valid: within "
                    f"{UNIT_NORM_TOLERANCE:g} of 1 (a continuous joint's q is a point of the "
                    "unit circle, e.g. pin.integrate or (cos θ, sin θ) of the measured angle)",
                )


def chain_reach(model: pin.Model, frame_id: int) -> tuple[np.ndarray, float]:
    """(c, R): the first joint of the frame's chain (world) and the chain's reach from it [m].

    R is the sum of the joint-to-joint distances along the chain, the last joint to the frame,
    and the stroke max(|lower|, |upper|) of each prismatic joint: no configuration puts the
    frame further than R from c (triangle inequality). ``inf`` where a joint translates without
    bound (unlimited prismatic, planar, floating).
    """
    frame = model.frames[frame_id]
    chain = []
    j = int(frame.parentJoint)
    while j > 0:
        chain.append(j)
        j = int(model.parents[j])
    reach = float(np.linalg.norm(frame.placement.translation))
    if not chain:  # a frame on the universe: it cannot move
        return np.array(frame.placement.translation, dtype=float), reach
    root = chain[-1]
    centre = np.array(model.jointPlacements[root].translation, dtype=float)
    for j in chain:
        if j != root:
            reach += float(np.linalg.norm(model.jointPlacements[j].translation))
        kind = model.joints[j].shortname()
        if kind.startswith("JointModelP") and kind != "JointModelPlanar":  # PX, PY, PZ, unaligned
            iq = int(model.idx_qs[j])
            stroke = max(abs(float(model.lowerPositionLimit[iq])),
                         abs(float(model.upperPositionLimit[iq])))
            # Without limits Pinocchio stores ±DBL_MAX (or ±inf): unbounded.
            reach += stroke if stroke <= MAX_TARGET_DISTANCE else math.inf
        elif kind in ("JointModelPlanar", "JointModelFreeFlyer", "JointModelTranslation"):
            reach = math.inf
    return centre, reach


def target_bound(reach: float) -> float:
    """Largest ‖X_d − c‖ accepted for a chain of reach R [m] (module docstring)."""
    return REACH_FACTOR * reach + REACH_MARGIN if math.isfinite(reach) else MAX_TARGET_DISTANCE


def check_target(pos: np.ndarray, vel: np.ndarray | None, acc: np.ndarray | None, *,
                 centre: np.ndarray, reach: float, gains: np.ndarray, task: str) -> None:
    """``set_target``'s plausibility (module docstring); InvalidStateError naming the field.

    Args:
        pos, vel, acc: X_d on the position axes [m], Ẋ_d and Ẍ_d on every axis (or None).
        centre: The chain's first joint on the position axes (world) [m].
        reach: The chain's reach R [m] (:func:`chain_reach`).
        gains: Rows (M_o, B_o, K_o) of the target impedance, one column per task axis.
        task: The task's name, for messages.
    """
    bound = target_bound(reach)
    dist = math.hypot(*(pos - centre).tolist())
    if not dist <= bound:
        raise InvalidStateError(
            "x_d", f"{pos.tolist()} [m] is {dist:.3g} m from the arm's first joint at "
            f"{np.round(centre, 4).tolist()} on the task axes {task}; valid: within {bound:.4g} m "
            f"({REACH_FACTOR:g} × the reach {reach:.4g} m of the chain + {REACH_MARGIN:g} m)")
    for name, value, limit, unit in (("xd_d", vel, MAX_TARGET_VELOCITY, "m/s, rad/s"),
                                     ("xdd_d", acc, MAX_TARGET_ACCELERATION, "m/s², rad/s²")):
        if value is not None:
            check_norm(name, value, limit, unit)
    m_o, b_o, k_o = gains
    terms = [("x_d", "K_o (X_d − c)", k_o[: pos.size] * (pos - centre))]
    if vel is not None:
        terms.append(("xd_d", "B_o Ẋ_d", b_o * vel))
    if acc is not None:
        terms.append(("xdd_d", "M_o Ẍ_d", m_o * acc))
    with np.errstate(over="ignore", invalid="ignore"):
        for name, what, term in terms:
            if not np.all(np.isfinite(term)):
                raise InvalidStateError(name, f"{what} = {term} is not finite with these gains")


def nonfinite_block(field: str, flat: np.ndarray, names: tuple[str, ...]) -> InvalidStateError:
    """The error naming the first non-finite block of ``flat`` (len(names) equal blocks)."""
    n = flat.size // len(names)
    for i, name in enumerate(names):
        row = flat[i * n : (i + 1) * n]
        if not np.all(np.isfinite(row)):
            return InvalidStateError(
                field, f"non-finite intermediate {name} = {row} from q, v, wrench, dt and the "
                "target; the cycle is refused and nothing changed")
    return InvalidStateError(field, "non-finite intermediate")


def torque_limit_vector(value: object, nv: int) -> np.ndarray:
    """A validated (nv,) torque limit [N·m], or InvalidGainError naming what is valid."""
    limit = joint_vector("torque_limit", value, nv)
    if not np.all(np.isfinite(limit)) or np.any(limit <= 0.0):
        raise InvalidGainError("torque_limit", value, "must be finite and > 0 [N·m]")
    return limit


def selector(indices: tuple[int, ...]) -> slice | np.ndarray:
    """Indices in order as a basic slice where one gives them ((0, 2) -> 0:3:2, (2, 0) -> 2::-2),
    else as an index array for np.take."""
    if len(indices) == 1:
        return slice(indices[0], indices[0] + 1)
    step = indices[1] - indices[0]
    if step == 0 or any(b - a != step for a, b in zip(indices, indices[1:])):
        return np.array(indices, dtype=np.intp)
    stop = indices[-1] + step
    return slice(indices[0], stop if stop >= 0 else None, step)
