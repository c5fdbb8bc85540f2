"""A wall on MuJoCo's own contact solver: the MuJoCo arm with a sphere at its tool and a plane.

:class:`MujocoWallArm` is :class:`rt.mujoco_sim.MujocoArm` with two geoms added before the model
is compiled: a sphere of radius :attr:`ContactWall.tool_radius` centred on the control frame (on
the tool body, beyond the wrist sensor, so that the sensor reads the contact force from MuJoCo's
constraint forces) and a frictionless plane (``condim = 1``) whose surface is the wall. No other
geometry exists, so that pair is the only contact.

**Stiffness and damping from k_e and b_e** (solref/solimp, direct form). MuJoCo's soft contact
gives, for the normal force f ≥ 0 of an active contact with penetration r < 0 and normal
velocity v, reference acceleration :math:`a_{ref} = -B v - K d\\, r` and regulariser
:math:`R = \\tfrac{1-d}{d} \\tilde A` (d the impedance from ``solimp``, constant here:
d_min = d_max = :attr:`ContactWall.impedance`; :math:`\\tilde A` MuJoCo's approximation of the
contact's inverse inertia, ``body_invweight0`` of the tool body at ``qpos0``); the solved force
is :math:`f = (a_{ref} - a_1)/R` with a_1 the constrained normal acceleration. With
``solref = (−k_s, −b_s)`` MuJoCo sets :math:`K = k_s/d^2`, :math:`B = b_s/d`, so

    f = −(k_s r + b_s v) / ((1 − d) Ã)  −  a_1 d / ((1 − d) Ã)

and ``solref = (−k_e (1 − d) Ã, −b_e (1 − d) Ã)`` gives the spring-damper f = −k_e r − b_e v
plus an added mass d / ((1 − d) Ã) on the contact normal: 0.1 % of the arm's effective mass at
d = 1e-3 (the default). ``tests/test_contact_sim.py`` checks F = k_e · penetration in a static
push. The force is unilateral (MuJoCo's contact pushes only), like :class:`rt.environment.Wall`.

The wall can be moved between runs (:meth:`MujocoWallArm.place_wall`: the plane hangs on a mocap
body) and its stiffness changed (:meth:`MujocoWallArm.set_wall`).
:attr:`MujocoWallArm.last_force` is the normal force of the last physics step (the same
convention as ``Wall.last_force``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import mujoco
import numpy as np

from controller.errors import ConfigError
from controller.robots import Robot
from rt.mujoco_sim import MujocoArm
from rt.sim import PlantConfig

__all__ = ["ContactWall", "MujocoWallArm"]

_WALL_GEOM = "impedance_wall"
_WALL_BODY = "impedance_wall_body"
_TOOL_GEOM = "impedance_tool_sphere"


@dataclasses.dataclass(frozen=True)
class ContactWall:
    """A plane wall and the tool sphere that touches it, on MuJoCo's contact solver.

    Attributes:
        point: A point of the wall's surface, world axes (3,) [m]: the control frame touches
            the wall there (the sphere's surface then touches the plane).
        normal: Outward normal (3,), from the wall into free space; normalised here.
        stiffness: k_e [N/m], > 0.
        damping: b_e [N·s/m], >= 0.
        tool_radius: Radius of the sphere at the control frame [m].
        impedance: MuJoCo's constraint impedance d (solimp d_min = d_max), in (0, 1): the
            contact's added mass is d / (1 − d) of the approximate contact mass.
    """

    point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    stiffness: float = 1e4
    damping: float = 0.0
    tool_radius: float = 0.005
    impedance: float = 1e-3

    def __post_init__(self) -> None:
        p = np.asarray(self.point, dtype=float).reshape(3)
        n = np.asarray(self.normal, dtype=float).reshape(3)
        norm = float(np.linalg.norm(n))
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(n)) and norm > 0.0):
            raise ConfigError("ContactWall", f"point {self.point!r} and normal {self.normal!r} "
                              "must be finite, normal ≠ 0")
        if not (math.isfinite(self.stiffness) and self.stiffness > 0.0):
            raise ConfigError("ContactWall", f"stiffness = {self.stiffness!r} N/m must be > 0")
        if not (math.isfinite(self.damping) and self.damping >= 0.0):
            raise ConfigError("ContactWall", f"damping = {self.damping!r} N·s/m must be >= 0")
        if not (math.isfinite(self.tool_radius) and self.tool_radius > 0.0):
            raise ConfigError("ContactWall", f"tool_radius = {self.tool_radius!r} m must be > 0")
        if not (0.0 < self.impedance < 1.0):
            raise ConfigError("ContactWall", f"impedance = {self.impedance!r} must be in (0, 1)")
        object.__setattr__(self, "point", tuple(float(x) for x in p))
        object.__setattr__(self, "normal", tuple(float(x) for x in n / norm))

    @classmethod
    def with_damping_ratio(cls, point: Sequence[float], normal: Sequence[float], stiffness: float,
                           damping_ratio: float, mass: float, **kw: float) -> ContactWall:
        """b_e = 2 ζ_e √(k_e m) (as :meth:`rt.environment.Wall.with_damping_ratio`)."""
        if not (math.isfinite(damping_ratio) and damping_ratio >= 0.0 and mass > 0.0):
            raise ConfigError("ContactWall", f"damping_ratio {damping_ratio!r}, mass {mass!r}")
        return cls(tuple(point), tuple(normal), stiffness,  # type: ignore[arg-type]
                   2.0 * damping_ratio * math.sqrt(stiffness * mass), **kw)


def _quat_z_to(n: np.ndarray) -> list[float]:
    """Unit quaternion (w, x, y, z) rotating the z axis onto the unit vector n."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, n))
    if c < -1.0 + 1e-12:
        return [0.0, 1.0, 0.0, 0.0]
    axis = np.cross(z, n)
    q = np.array([1.0 + c, *axis])
    return (q / np.linalg.norm(q)).tolist()


class MujocoWallArm(MujocoArm):
    """:class:`MujocoArm` with a tool sphere and a wall on MuJoCo's contact solver.

    Args:
        robot, config, seed: As :class:`MujocoArm`.
        wall: The wall (its placement, k_e, b_e, the tool radius).

    Attributes:
        wall: The wall in force.
        last_force: Normal contact force of the last physics step [N] (0 out of contact).
        contact: In contact at the last physics step.
    """

    def __init__(self, robot: Robot, config: PlantConfig | None = None, seed: int = 0,
                 *, wall: ContactWall | None = None) -> None:
        self.wall = wall or ContactWall()
        super().__init__(robot, config, seed)
        m = self.mj_model
        self._g_wall = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, _WALL_GEOM)
        self._g_tool = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, _TOOL_GEOM)
        b_wall = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, _WALL_BODY)
        self._b_wall, self._mocap = b_wall, int(m.body_mocapid[b_wall])
        self._f6 = np.zeros(6)
        self.last_force = 0.0
        self.contact = False
        self.set_wall(self.wall)

    def _extend_spec(self, spec: mujoco.MjSpec) -> None:
        """The tool sphere (massless, on the tool body) and the wall plane (world body)."""
        tool = spec.body("impedance_tool")
        s = tool.add_geom(name=_TOOL_GEOM, type=mujoco.mjtGeom.mjGEOM_SPHERE,
                          size=[self.wall.tool_radius, 0.0, 0.0])
        s.density = 0.0  # no mass: the arm's inertia stays the URDF's (checked at load)
        s.condim = 1
        # On a mocap body: MuJoCo places world-body geoms once, a mocap body every step.
        body = spec.worldbody.add_body(name=_WALL_BODY, mocap=True)
        w = body.add_geom(name=_WALL_GEOM, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 1.0])
        w.condim = 1
        d = self.wall.impedance
        for g in (s, w):
            g.solimp = [d, d, 0.001, 0.5, 2.0]

    @property
    def contact_inverse_inertia(self) -> float:
        """MuJoCo's approximate inverse inertia of the contact Ã [1/kg] (``body_invweight0``)."""
        return float(self.mj_model.body_invweight0[self._b_tool, 0])

    def set_wall(self, wall: ContactWall) -> None:
        """Put ``wall`` in force: place the plane, set solref from k_e and b_e (module docstring).

        The tool radius and the impedance are fixed at construction.
        """
        if (wall.tool_radius, wall.impedance) != (self.wall.tool_radius, self.wall.impedance):
            raise ConfigError("ContactWall", "tool_radius and impedance are fixed at construction")
        self.wall = wall
        m = self.mj_model
        n = np.asarray(wall.normal)
        # The plane lies one radius inside the wall, so that the sphere touches it when its
        # centre (the control frame) reaches the wall's surface.
        pos, quat = np.asarray(wall.point) - wall.tool_radius * n, _quat_z_to(n)
        m.body_pos[self._b_wall], m.body_quat[self._b_wall] = pos, quat  # kept by reset()
        self.mj_data.mocap_pos[self._mocap], self.mj_data.mocap_quat[self._mocap] = pos, quat
        scale = (1.0 - wall.impedance) * self.contact_inverse_inertia
        m.geom_solref[self._g_wall] = (-wall.stiffness * scale, -wall.damping * scale)
        m.geom_solref[self._g_tool] = m.geom_solref[self._g_wall]
        # Both geoms carry the same solref, so however MuJoCo mixes the pair's it is this one.
        # MuJoCo 3 weights the pair by solmix (set equal); MuJoCo 4 has no solmix.
        if hasattr(m, "geom_solmix"):
            m.geom_solmix[[self._g_wall, self._g_tool]] = 1.0
        self._fresh = False

    def place_wall(self, point: Sequence[float], normal: Sequence[float] | None = None) -> None:
        """Move the wall's surface to ``point`` (and ``normal``), k_e and b_e unchanged."""
        self.set_wall(dataclasses.replace(self.wall, point=tuple(point),  # type: ignore[arg-type]
                                          normal=self.wall.normal if normal is None else tuple(normal)))

    def penetration(self) -> float:
        """Depth of the control frame inside the wall, (p_0 − p) · n [m] (> 0: inside)."""
        return float(np.dot(np.asarray(self.wall.point) - self.endpoint_position(),
                            np.asarray(self.wall.normal)))

    def _integrate(self, k: int) -> None:
        super()._integrate(k)
        m, d = self.mj_model, self.mj_data
        f = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            if self._g_wall in (c.geom1, c.geom2) and c.efc_address >= 0:
                mujoco.mj_contactForce(m, d, i, self._f6)
                f += float(self._f6[0])
        self.last_force = f
        self.contact = f > 0.0
