"""Environments the simulated arm's endpoint can touch (``SimulatedArm.environment``).

A :class:`Wall` is a half-space bounded by a plane, a linear spring-damper that pushes only when
penetrated (unilateral contact). With the outward unit normal n (from the wall into free space),
the surface point p_0, the endpoint position p and velocity v::

    d  = (p_0 − p) · n                       penetration depth [m] (> 0: inside the wall)
    ḋ  = −v · n                              penetration rate [m/s]
    f_n = max(0, k_e d + b_e ḋ)   if d > 0,  else 0           normal force [N]
    F_e = f_n n                              force ON the arm, world axes [N]

The clamp at zero keeps the wall from pulling the arm back while it leaves (a damper alone would),
so contact is lost, never sticky. The force reaches the controller only through the simulated
wrist force sensor (``rt.sim.SimulatedArm.read``), with whatever lag the plant gives it.

Soft environments are about k_e = 10³ N/m, rigid ones 10⁵ N/m; damping is given directly
(``damping`` [N·s/m]) or as a damping ratio of the contact resonance with a mass m
(:meth:`Wall.with_damping_ratio`: b_e = 2 ζ_e √(k_e m)), the parametrisation of
``bench.contact.Environment`` so that the linear analysis and the simulation describe one wall.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from controller.errors import ConfigError

__all__ = ["Wall"]


class Wall:
    """A unilateral spring-damper plane; a callable ``(p (3,), v (3,)) -> F_e (3,)`` [N].

    Args:
        point: A point of the surface, world axes (3,) [m].
        normal: Outward normal (3,), from the wall into free space; normalised here.
        stiffness: k_e [N/m], > 0.
        damping: b_e [N·s/m], >= 0.

    Attributes:
        contact: The endpoint pushed on the wall at the last evaluation.
        last_force: Normal force f_n of the last evaluation [N] (the simulator evaluates the
            wall once per physics step, so after ``SimulatedArm.step`` it is the force at its end).

    Raises:
        ConfigError: A non-finite or non-positive stiffness, a negative damping, a zero normal.
    """

    def __init__(
        self,
        point: Sequence[float] | np.ndarray,
        normal: Sequence[float] | np.ndarray,
        stiffness: float,
        damping: float = 0.0,
    ) -> None:
        p0 = np.asarray(point, dtype=float).reshape(3).copy()
        n = np.asarray(normal, dtype=float).reshape(3).copy()
        norm = float(np.linalg.norm(n))
        if not (np.all(np.isfinite(p0)) and np.all(np.isfinite(n)) and norm > 0.0):
            raise ConfigError("Wall", f"point {point!r} and normal {normal!r} must be finite, normal ≠ 0")
        if not (math.isfinite(stiffness) and stiffness > 0.0):
            raise ConfigError("Wall", f"stiffness = {stiffness!r} N/m must be finite and > 0")
        if not (math.isfinite(damping) and damping >= 0.0):
            raise ConfigError("Wall", f"damping = {damping!r} N·s/m must be finite and >= 0")
        self.point = p0
        self.normal = n / norm
        self.stiffness = float(stiffness)
        self.damping = float(damping)
        self.contact = False  # in contact at the last evaluation
        self.last_force = 0.0  # normal force f_n of the last evaluation [N]

    @classmethod
    def with_damping_ratio(
        cls,
        point: Sequence[float] | np.ndarray,
        normal: Sequence[float] | np.ndarray,
        stiffness: float,
        damping_ratio: float,
        mass: float,
    ) -> Wall:
        """A wall with b_e = 2 ζ_e √(k_e m): damping ratio ζ_e of the contact resonance of mass m [kg]."""
        if not (math.isfinite(damping_ratio) and damping_ratio >= 0.0):
            raise ConfigError("Wall", f"damping_ratio = {damping_ratio!r} must be finite and >= 0")
        if not (math.isfinite(mass) and mass > 0.0):
            raise ConfigError("Wall", f"mass = {mass!r} kg must be finite and > 0")
        if not (math.isfinite(stiffness) and stiffness > 0.0):
            raise ConfigError("Wall", f"stiffness = {stiffness!r} N/m must be finite and > 0")
        return cls(point, normal, stiffness, 2.0 * damping_ratio * math.sqrt(stiffness * mass))

    def penetration(self, p: np.ndarray) -> float:
        """d = (p_0 − p) · n [m]; > 0 inside the wall."""
        return float(np.dot(self.point - p, self.normal))

    def normal_force(self, p: np.ndarray, v: np.ndarray) -> float:
        """f_n = max(0, k_e d + b_e ḋ) when d > 0, else 0 [N] (the push on the arm)."""
        d = self.penetration(p)
        if d <= 0.0:
            return 0.0
        return max(0.0, self.stiffness * d - self.damping * float(np.dot(v, self.normal)))

    def __call__(self, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Force on the arm F_e = f_n n, world axes (3,) [N]."""
        f = self.normal_force(p, v)
        self.contact = f > 0.0
        self.last_force = f
        return f * self.normal

    def __repr__(self) -> str:
        return (
            f"Wall(point={np.round(self.point, 4).tolist()} m, normal={np.round(self.normal, 4).tolist()}, "
            f"k_e={self.stiffness:.4g} N/m, b_e={self.damping:.4g} N·s/m)"
        )
