"""Target impedance and compensator gains: immutable, validated, built from what a user thinks in.

The paper specifies impedances per task axis as (inertia, natural frequency, damping ratio)
(SPEC §3)::

    M_o = m,   K_o = m ω²,   B_o = 2 ζ ω m,        ω = 2π f

and the compensator by the error dynamics it should give (the paper: 2.0 Hz, ζ = 0.7).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from controller.errors import InvalidGainError

#: A scalar or a per-axis (per-joint) vector.
ArrayLike = float | Sequence[float] | np.ndarray


def _axes(name: str, value: ArrayLike, n: int | None = None) -> np.ndarray:
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raw = None
    if raw is None or raw.dtype.kind not in "iuf":
        raise InvalidGainError(name, value, "expected a real number or a 1-D per-axis vector of them")
    arr = np.atleast_1d(raw.astype(float)).copy()
    if arr.ndim != 1 or arr.size == 0:
        raise InvalidGainError(name, value, "expected a scalar or a non-empty 1-D per-axis vector")
    if n is not None:
        if arr.size == 1:
            arr = np.full(n, arr[0])
        elif arr.size != n:
            raise InvalidGainError(name, value, f"expected a scalar or {n} values (one per axis)")
    if not np.all(np.isfinite(arr)):
        raise InvalidGainError(name, value, "every value must be finite")
    arr.setflags(write=False)
    return arr


def _broadcast(*named: tuple[str, ArrayLike]) -> list[np.ndarray]:
    sizes = {_axes(n, v).size for n, v in named}
    sizes.discard(1)
    if len(sizes) > 1:
        raise InvalidGainError(
            ", ".join(n for n, _ in named), [v for _, v in named], "per-axis sizes differ"
        )
    n = sizes.pop() if sizes else 1
    return [_axes(name, value, n) for name, value in named]


@dataclasses.dataclass(frozen=True, eq=False)
class TargetImpedance:
    """Target impedance per task axis: ``M_o (Ẍ − Ẍ_d) + B_o (Ẋ − Ẋ_d) + K_o (X − X_d) = F_e``.

    Attributes:
        inertia: M_o [kg] (or [kg·m²] on rotational axes), > 0.
        damping: B_o [N·s/m] (or [N·m·s/rad]), ≥ 0.
        stiffness: K_o [N/m] (or [N·m/rad]), ≥ 0.
    """

    inertia: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray

    def __post_init__(self) -> None:
        m, b, k = _broadcast(
            ("inertia", self.inertia), ("damping", self.damping), ("stiffness", self.stiffness)
        )
        if np.any(m <= 0.0):
            raise InvalidGainError("inertia", m.tolist(), "target inertia must be > 0 [kg]")
        if np.any(b < 0.0):
            raise InvalidGainError("damping", b.tolist(), "target damping must be >= 0 [N·s/m]")
        if np.any(k < 0.0):
            raise InvalidGainError("stiffness", k.tolist(), "target stiffness must be >= 0 [N/m]")
        object.__setattr__(self, "inertia", m)
        object.__setattr__(self, "damping", b)
        object.__setattr__(self, "stiffness", k)

    @classmethod
    def from_frequency(
        cls, inertia: ArrayLike, frequency_hz: ArrayLike, damping_ratio: ArrayLike
    ) -> TargetImpedance:
        """Build from (inertia [kg], natural frequency [Hz], damping ratio) per axis (SPEC §3)."""
        m, f, z = _broadcast(
            ("inertia", inertia), ("frequency_hz", frequency_hz), ("damping_ratio", damping_ratio)
        )
        if np.any(m <= 0.0):
            raise InvalidGainError("inertia", m.tolist(), "target inertia must be > 0 [kg]")
        if np.any(f <= 0.0):
            raise InvalidGainError("frequency_hz", f.tolist(), "natural frequency must be > 0 [Hz]")
        if np.any(z < 0.0):
            raise InvalidGainError("damping_ratio", z.tolist(), "damping ratio must be >= 0")
        w = 2.0 * math.pi * f
        return cls(inertia=m, damping=2.0 * z * w * m, stiffness=m * w**2)

    @property
    def dim(self) -> int:
        return int(self.inertia.size)

    @property
    def natural_frequency_hz(self) -> np.ndarray:
        return np.sqrt(self.stiffness / self.inertia) / (2.0 * math.pi)

    @property
    def damping_ratio(self) -> np.ndarray:
        wn = np.sqrt(self.stiffness / self.inertia)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(wn > 0, self.damping / (2.0 * self.inertia * np.where(wn > 0, wn, 1)), np.inf)

    def broadcast(self, n: int) -> TargetImpedance:
        """The same impedance on ``n`` axes (a scalar impedance applied to every axis)."""
        if self.dim == n:
            return self
        if self.dim != 1:
            raise InvalidGainError("impedance", self.dim, f"has {self.dim} axes, the task has {n}")
        return TargetImpedance(
            np.full(n, self.inertia[0]), np.full(n, self.damping[0]), np.full(n, self.stiffness[0])
        )

    def __repr__(self) -> str:
        return (
            f"TargetImpedance(M_o={np.round(self.inertia, 4).tolist()} kg, "
            f"B_o={np.round(self.damping, 4).tolist()} N·s/m, "
            f"K_o={np.round(self.stiffness, 4).tolist()} N/m)"
        )


@dataclasses.dataclass(frozen=True, eq=False)
class CompensatorGains:
    """Gains of the PID endpoint-motion compensator, eq. 5:
    ``U_c = Jᵀ [K_p (X_m − X) + K_v (Ẋ_m − Ẋ) + K_i ∫(X_m − X) dt]``.

    Attributes:
        kp: K_p of the ``pd`` mode [N/m], ≥ 0.
        kv: K_v of the ``pd`` mode [N·s/m], ≥ 0.
        ki: K_i of the ``pid`` mode [N/(m·s)], ≥ 0.
        kp_pid: K_p of the ``pid`` mode [N/m]; defaults to ``kp``.
        kv_pid: K_v of the ``pid`` mode [N·s/m]; defaults to ``kv``.
        integral_limit: anti-windup bound on |K_i ∫e| per axis [N]: the integral term never
            pushes harder than this.
    """

    kp: np.ndarray
    kv: np.ndarray
    ki: np.ndarray
    kp_pid: np.ndarray | None = None
    kv_pid: np.ndarray | None = None
    integral_limit: ArrayLike = 50.0

    def __post_init__(self) -> None:
        kp_pid = self.kp if self.kp_pid is None else self.kp_pid
        kv_pid = self.kv if self.kv_pid is None else self.kv_pid
        kp, kv, ki, kpp, kvp, lim = _broadcast(
            ("kp", self.kp), ("kv", self.kv), ("ki", self.ki), ("kp_pid", kp_pid),
            ("kv_pid", kv_pid), ("integral_limit", self.integral_limit),
        )
        for name, arr, unit in (
            ("kp", kp, "N/m"), ("kv", kv, "N·s/m"), ("ki", ki, "N/(m·s)"),
            ("kp_pid", kpp, "N/m"), ("kv_pid", kvp, "N·s/m"),
        ):
            if np.any(arr < 0.0):
                raise InvalidGainError(
                    name, arr.tolist(),
                    f"compensator gains must be >= 0 [{unit}]; a negative gain means the requested "
                    "error dynamics are slower than the target impedance",
                )
        if np.any(lim <= 0.0):
            raise InvalidGainError("integral_limit", lim.tolist(), "must be > 0 [N]")
        for name, arr in (("kp", kp), ("kv", kv), ("ki", ki), ("kp_pid", kpp), ("kv_pid", kvp),
                          ("integral_limit", lim)):
            object.__setattr__(self, name, arr)

    @classmethod
    def design(
        cls,
        impedance: TargetImpedance,
        frequency_hz: ArrayLike = 2.0,
        damping_ratio: ArrayLike = 0.7,
        integral_ratio: float = 0.25,
        integral_limit: ArrayLike = 50.0,
    ) -> CompensatorGains:
        """Design K_p, K_v, K_i from the desired error dynamics (SPEC §3, eq. 8).

        PD: ``M_o (s² + 2ζ_c ω_c s + ω_c²)`` gives
        ``K_p = M_o ω_c² − K_o`` and ``K_v = 2 ζ_c ω_c M_o − B_o``.

        PID **[choice]**: a third real pole at ``ω_i = integral_ratio · ω_c``: the
        characteristic polynomial ``M_o (s² + 2ζ_c ω_c s + ω_c²)(s + ω_i)`` of
        ``M_o s³ + (B_o+K_v) s² + (K_o+K_p) s + K_i`` gives
        ``K_v = M_o (2ζ_c ω_c + ω_i) − B_o``, ``K_p = M_o (ω_c² + 2ζ_c ω_c ω_i) − K_o``,
        ``K_i = M_o ω_c² ω_i``.

        Raises:
            InvalidGainError: the requested error dynamics are slower than the target impedance
                (K_p or K_v would be negative), naming the axis and the slowest valid frequency.
        """
        m, b, k = impedance.inertia, impedance.damping, impedance.stiffness
        n = impedance.dim
        f = _axes("frequency_hz", frequency_hz, n)
        z = _axes("damping_ratio", damping_ratio, n)
        if np.any(f <= 0.0):
            raise InvalidGainError("frequency_hz", f.tolist(), "must be > 0 [Hz]")
        if np.any(z <= 0.0):
            raise InvalidGainError("damping_ratio", z.tolist(), "must be > 0")
        if not (isinstance(integral_ratio, (int, float)) and 0.0 < integral_ratio < 1.0):
            raise InvalidGainError("integral_ratio", integral_ratio, "must be in (0, 1)")
        w = 2.0 * math.pi * f
        kp = m * w**2 - k
        kv = 2.0 * z * w * m - b
        for name, arr, need in (
            ("kp", kp, np.sqrt(k / m) / (2 * math.pi)),
            ("kv", kv, b / (2 * z * m) / (2 * math.pi)),
        ):
            bad = np.flatnonzero(arr < 0.0)
            if bad.size:
                i = int(bad[0])
                raise InvalidGainError(
                    f"compensator frequency_hz[{i}]", float(f[i]),
                    f"gives {name} = {arr[i]:.4g} < 0: the error dynamics must be faster than the "
                    f"target impedance; use frequency_hz > {need[i]:.4g} Hz on axis {i}",
                )
        wi = integral_ratio * w
        return cls(
            kp=kp, kv=kv, ki=m * w**2 * wi,
            kp_pid=kp + m * 2.0 * z * w * wi, kv_pid=kv + m * wi,
            integral_limit=integral_limit,
        )

    def for_mode(self, mode: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K_p, K_v, K_i) applied in ``mode`` (``conventional`` gives zeros)."""
        check_mode(mode)
        if mode == "conventional":
            zero = np.zeros_like(self.kp)
            return zero, zero, zero
        if mode == "pd":
            return self.kp, self.kv, np.zeros_like(self.kp)
        assert self.kp_pid is not None and self.kv_pid is not None  # set in __post_init__
        return self.kp_pid, self.kv_pid, self.ki

    def integral_bound(self, mode: str) -> np.ndarray:
        """Anti-windup bound on ∫e in ``mode``: integral_limit / K_i, inf where K_i = 0 [m·s]."""
        ki = self.for_mode(mode)[2]
        bound = np.full(ki.shape, np.inf)
        np.divide(self.integral_limit, ki, out=bound, where=ki > 0.0)
        return bound

    def broadcast(self, n: int) -> CompensatorGains:
        """The same gains on ``n`` axes."""
        if self.dim == n:
            return self
        if self.dim != 1:
            raise InvalidGainError("compensator", self.dim, f"has {self.dim} axes, the task has {n}")
        full = {f.name: np.full(n, np.asarray(getattr(self, f.name), dtype=float).ravel()[0])
                for f in dataclasses.fields(self)}
        return CompensatorGains(**full)

    @property
    def dim(self) -> int:
        return int(self.kp.size)

    def __repr__(self) -> str:
        r = lambda a: np.round(a, 3).tolist()  # noqa: E731
        return (
            f"CompensatorGains(PD: K_p={r(self.kp)} N/m, K_v={r(self.kv)} N·s/m; "
            f"PID: K_p={r(self.kp_pid)} N/m, K_v={r(self.kv_pid)} N·s/m, K_i={r(self.ki)} N/(m·s); "
            f"|K_i∫e| ≤ {r(self.integral_limit)} N)"
        )


MODES = ("conventional", "pd", "pid")
#: The law's acceleration estimator cut-off by default [Hz] (``ImpedanceController``'s
#: ``acceleration_filter_hz``); the analysis and the validation design assume it unless told.
ACCELERATION_FILTER_HZ = 40.0


def check_mode(mode: object) -> None:
    """Refuse anything but one of :data:`MODES`, naming the valid ones."""
    if not isinstance(mode, str) or mode not in MODES:
        raise InvalidGainError("mode", mode, f"choose one of: {', '.join(MODES)}")
