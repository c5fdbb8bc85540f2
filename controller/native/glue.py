"""The glue between :class:`~controller.law.ImpedanceController` and its native cycle.

:func:`attach` hands the controller's own numpy buffers to a ``Native`` object of the extension
and makes the native ``step`` the controller's ``update`` (a METH_FASTCALL builtin bound to the
native object: no binding dispatcher in the call): one call from Python, the input checks,
the cycle, the bookkeeping (``saturated``, ``cycles``, the mode ramp's ``_blend``) in C++, the
preallocated read-only torque view returned. The controller's class becomes
:class:`NativeImpedanceController`, whose ``saturated``, ``cycles``, ``_blend`` and ``_ready`` are
properties on the native object's fields, so every Python method of the law (reset, set_mode,
the refusal's roll-back) reads and writes the state the native cycle uses.

What the native checks do not take (another type, dtype, shape, a bound, a non-number period,
update before reset) goes to :func:`_slow`: the Python checks, which raise naming the field (or
accept: np.float64 periods, lists ..., then the native cycle runs on the checked inputs). A cycle
the native law refuses (non-finite z or τ) goes to :func:`_refused`, which puts the cycle block
back and raises the Python law's error. The native object holds the controller (a bound
``update`` keeps it alive, as a Python bound method would); the garbage collector sees that
cycle (the extension's ``tp_traverse``).
"""

from __future__ import annotations

import tempfile
import typing
import warnings
from pathlib import Path

import numpy as np

from controller.checks import (
    MAX_JOINT_POSITION,
    MAX_JOINT_VELOCITY,
    MAX_WRENCH,
    UNIT_NORM_TOLERANCE,
    nonfinite_block,
)
from controller.errors import InvalidStateError

if typing.TYPE_CHECKING:
    from controller.law import ImpedanceController

_warned: set[str] = set()


def _field(name: str, cast: typing.Callable[[typing.Any], typing.Any],
           holder: str = "_native") -> property:
    """A property reading and writing ``name`` of the native object held in ``holder``."""
    def get(self: typing.Any) -> typing.Any:
        return getattr(getattr(self, holder), name)

    def put(self: typing.Any, value: typing.Any) -> None:
        setattr(getattr(self, holder), name, cast(value))

    return property(get, put)


def _swapped(cls: type, members: typing.Callable[[], dict[str, typing.Any]]) -> type:
    """The subclass of ``cls`` with ``members()`` that an object's ``__class__`` becomes when
    its state moves into the native object (one per base class, named as the base)."""
    made = _classes.get(cls)
    if made is None:
        made = type(cls.__name__, (cls,), {
            "__module__": cls.__module__, "__qualname__": cls.__qualname__,
            "__doc__": cls.__doc__, **members()})
        _classes[cls] = made
    return made


_classes: dict[type, type] = {}


def _native_class(cls: type) -> type:
    """``cls`` with the bookkeeping as properties on the native object."""
    return _swapped(cls, lambda: {
        "saturated": _field("saturated", bool), "cycles": _field("cycles", int),
        "_blend": _field("blend", float), "_ready": _field("ready", bool),
        "_scale_now": _field("scale_now", float)})


def attach(ctrl: ImpedanceController, warned: set[str]) -> None:
    """Run ``ctrl.update`` on the C++ cycle, on ``ctrl``'s own buffers; else say why once.

    Args:
        ctrl: A controller just built (its buffers and gains set).
        warned: The reasons already warned about (one warning per reason per process).
    """
    from controller import native

    reason = None
    try:
        module = native.load()
    except native.NativeUnavailable as exc:
        module, reason = None, str(exc)
    if module is None:
        if reason not in warned:
            warned.add(str(reason))
            warnings.warn(f"ImpedanceController: the Python law runs, not the native cycle: "
                          f"{reason}", native.NativeFallbackWarning, stacklevel=4)
        return
    c = ctrl
    imp = c.impedance
    with tempfile.TemporaryDirectory(prefix="impedance-native-") as tmp:
        path = Path(tmp) / "model.bin"
        c.model.saveToBinary(str(path))
        nat = module.Native(
            str(path), c.task.dim, c.task.orientation,
            list(c.task.position_axes), [int(r) for r in c.task.rows],
            int(c.frame_id), int(c.sensor_frame_id), c._filter_rate, c.max_dt,
            c.switch_time, [float(x) for x in imp.inertia],
            [float(x) for x in imp.damping], [float(x) for x in imp.stiffness],
            c._damping_on, c._posture_on, c._cycle, c._cycle_saved, c._gain,
            c._gain_from, c._gain_to, c._integral_max, c._integral_min,
            c._R_d, c._limit, c._neg_limit, c.joint_damping,
            c.posture_stiffness, c._q_posture)
    nat.set_checks(MAX_JOINT_POSITION, MAX_JOINT_VELOCITY, MAX_WRENCH,
                   bool(c._state_check.unit_parts), UNIT_NORM_TOLERANCE)
    if c._schedule is not None:
        _attach_schedule(nat, c)
    if c._alloc is not None:
        _attach_allocation(nat, c)
    state = {k: c.__dict__.pop(k) for k in ("saturated", "cycles", "_blend", "_ready",
                                            "_scale_now")}
    nat.set_glue(c, _slow, _refused, c._tau_view)
    c._native = nat
    c.__class__ = _native_class(type(c))
    for k, value in state.items():
        setattr(c, k, value)
    c.backend = "native"
    c.update = nat.bound_update()  # type: ignore[method-assign]


def _slow(ctrl: ImpedanceController, q: typing.Any, v: typing.Any, wrench: typing.Any,
          dt: typing.Any) -> np.ndarray:
    """What the native checks did not take: the Python checks, then the native cycle."""
    if not ctrl._ready:
        raise InvalidStateError("controller", "call reset(q, v) before update()")
    if ctrl._native.busy:
        raise InvalidStateError("controller", "a native loop (rt.native_loop.NativeLoop) is "
                                "running this controller: update() is refused until it ends")
    ctrl._state_check.check(q, v, wrench, dt)
    return typing.cast(np.ndarray, ctrl._native.checked_step(q, v, wrench, dt))


def _refused(ctrl: ImpedanceController, status: int, blend0: float,
             scale: float) -> typing.NoReturn:
    """The native cycle found a non-finite z (2), τ (3), J M⁻¹ (5) or allocated τ (6): the
    Python law's errors, after the Python law's roll-back (the mode ramp at ``blend0``, the
    schedule's scale at ``scale``)."""
    if status == 2:
        raise ctrl._refuse(blend0, scale, nonfinite_block("update", ctrl._zf, _z_names()))
    if status == 5:
        raise ctrl._refuse(blend0, scale, InvalidStateError("J, Minv", "J M^-1 is not finite"))
    if status == 6:
        raise ctrl._refuse(blend0, scale, InvalidStateError(
            "tau", f"the allocator returned a non-finite torque {ctrl._tau}"))
    rnea = np.asarray(ctrl._native.rnea_tau())
    raise ctrl._refuse(blend0, scale, InvalidStateError(
        "tau", f"non-finite torque {ctrl._tau} from the task force F = {ctrl._force} [N] and "
        f"rnea = {rnea} [N·m]: the gains times the errors overflow; check the "
        "impedance and compensator gains"))


def _z_names() -> tuple[str, ...]:
    from controller.law import _Z_NAMES

    return _Z_NAMES


# ----------------------------------------------------------------------------------------------
# the gain schedule and the torque allocation: their state where the native cycle writes it
# ----------------------------------------------------------------------------------------------
_STATE_CASTS = (float, float, float, float, float, bool, int, float, int)  # GainSchedule._STATE
_SCHEDULE_PARAMETERS = (
    "free_scale", "transient_scale", "contact_scale", "contact_force", "release_ratio",
    "rate_threshold", "steady_rate", "steady_time", "force_change", "rise_time", "_drop_rate",
    "force_filter_hz", "oscillation_backoff")


def _state_field(index: int, cast: typing.Callable[[typing.Any], typing.Any]) -> property:
    def get(self: typing.Any) -> typing.Any:
        return cast(self._native_state[index])

    def put(self: typing.Any, value: typing.Any) -> None:
        self._native_state[index] = value

    return property(get, put)


def _fixed_parameters(self: typing.Any, name: str, value: typing.Any) -> None:
    if name in _SCHEDULE_PARAMETERS:
        raise AttributeError(
            f"GainSchedule.{name} is fixed: a native controller copied the schedule's "
            "parameters when it was built; build a new GainSchedule and controller to change it")
    object.__setattr__(self, name, value)


def _attach_schedule(nat: typing.Any, c: ImpedanceController) -> None:
    """The schedule's state in a buffer the native cycle updates (the object's attributes read
    it), its parameters copied in and fixed; the controller's base rows scaled natively."""
    from controller.schedule import GainSchedule

    sched = c._schedule
    assert sched is not None
    if not hasattr(sched, "_native_state"):  # (a schedule shared by two controllers: once)
        state = np.zeros(GainSchedule.STATE_SIZE)
        sched.save_state(state)
        for name in GainSchedule._STATE:
            sched.__dict__.pop(name, None)
        sched.__dict__["_native_state"] = state
        sched.__class__ = _swapped(type(sched), lambda: {
            "__setattr__": _fixed_parameters,
            **{name: _state_field(i, cast)
               for i, (name, cast) in enumerate(zip(GainSchedule._STATE, _STATE_CASTS))}})
    none = float("nan")
    params = [none if getattr(sched, k) is None else float(getattr(sched, k))
              for k in _SCHEDULE_PARAMETERS]
    nat.set_schedule(params, sched._native_state, c._schedule_saved, c._gc, c._imax_base)


def _attach_allocation(nat: typing.Any, c: ImpedanceController) -> None:
    """The allocator's settings and the controller's buffers to the native cycle; the status's
    flags become properties on the native object, its ``reset`` also resets the native QP."""
    alloc = c._alloc
    assert alloc is not None
    cfg = alloc.config
    rate = [] if alloc.torque_rate_limit is None else [float(x) for x in alloc.torque_rate_limit]
    active = alloc.status.active
    nat.set_allocation(cfg.policy == "qp", rate, [float(x) for x in alloc._w_col[:, 0]],
                       cfg.regularization, cfg.direction_weight, cfg.eps_abs, cfg.max_iter,
                       cfg.max_iter_in, cfg.warm_start, c._tau_cmd, c._tau_prev, c._xdd_cmd,
                       c._Minv, active.view(np.uint8))
    status = _NativeAllocationStatus.__new__(_NativeAllocationStatus)
    status._nat = nat
    status.active = active
    for name in ("saturated", "rate_limited", "used_qp", "solver_ok", "iterations"):
        setattr(status, name, getattr(alloc.status, name))
    alloc.status = status
    alloc._native_cycle = nat
    alloc.__class__ = _swapped(type(alloc), lambda: {"reset": _native_reset})


def _native_reset(self: typing.Any) -> None:
    self._native_cycle.alloc_reset()
    super(type(self), self).reset()


def _make_status_class() -> type:
    from controller.allocation import AllocationStatus

    return type("AllocationStatus", (AllocationStatus,), {
        "__slots__": ("_nat",), "__module__": AllocationStatus.__module__,
        "__doc__": AllocationStatus.__doc__,
        "saturated": _field("alloc_saturated", bool, "_nat"),
        "rate_limited": _field("alloc_rate_limited", bool, "_nat"),
        "used_qp": _field("alloc_used_qp", bool, "_nat"),
        "solver_ok": _field("alloc_solver_ok", bool, "_nat"),
        "iterations": _field("alloc_iterations", int, "_nat")})


_NativeAllocationStatus = _make_status_class()
