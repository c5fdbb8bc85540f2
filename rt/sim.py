"""A simulated torque-controlled geared arm (the plant behind the motor drivers).

Pinocchio's forward dynamics (ABA) integrates the plant's *own* model — possibly a variant of the
controller's — at a finer step than the control period, with what a real harmonic-drive arm has
and the controller's model lacks (SPEC §4):

* reflected rotor inertia (``model.armature``, rotor inertia × ratio²);
* link-mass errors (``PlantConfig.mass_scale``);
* joint friction: Coulomb/static (``model.friction``) with stiction, Karnopp-style so that a
  joint really sticks, and viscous (``model.damping``), integrated implicitly so that a stiff
  damper on a light joint cannot diverge (see :meth:`SimulatedArm._substep`);
* the actuator's torque-control bandwidth: a first-order lag at 20 Hz;
* torque linearity error (within 3 % of rated torque) and saturation at the rated torque;
* quantised encoders, noisy velocity, a noisy/quantised six-axis wrist force sensor;
* a payload that can be attached or dropped during a run, an environment (contact) force and an
  unsensed disturbance force at the endpoint;
* holding brakes on every joint (:meth:`SimulatedArm.set_brake`): after ``brake_engage_s`` a
  friction brake of ``brake_torque_fraction`` × the rated torque per joint, stick-slip like the
  joint friction, so that an engaged brake holds the arm still and slows a moving one.

The force sensor measures the wrench that the payload and the environment apply **on the arm**,
in the sensor's own frame, about the sensor origin (a tared sensor: the tool flange beyond it is
part of the arm's model). The controller never reads the simulator's true accelerations: only
:meth:`SimulatedArm.read` is for it; :meth:`SimulatedArm.true_state` is for evaluation.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np
import pinocchio as pin

from controller.errors import ConfigError, InvalidStateError
from controller.robots import Robot
from controller.variants import scaled_inertia

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

#: Environment force law: (endpoint position (3,), endpoint velocity (3,)) -> force on the arm (3,)
ForceField = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclasses.dataclass(frozen=True)
class PlantConfig:
    """What makes the simulated arm differ from the controller's ideal model.

    Attributes:
        physics_dt: Integration step [s].
        torque_lag_hz: Bandwidth of the joint torque control (first-order lag) [Hz];
            ``None`` for an ideal actuator.
        armature: Reflected rotor inertia per joint [kg·m²] (scalar or (nv,)).
        mass_scale: Factor on every link's mass and rotational inertia (plant vs. model).
        friction_scale: Factor on the URDF's Coulomb friction (``model.friction``).
        viscous_scale: Factor on the URDF's viscous friction (``model.damping``).
        stiction_ratio: Static friction / Coulomb friction (≥ 1).
        stick_velocity: Below this joint speed a joint may stick [rad/s].
        linearity_error: Reference/output torque non-linearity, fraction of rated torque.
        encoder_resolution: Joint-angle quantisation [rad] (0: none).
        velocity_noise: Standard deviation of the measured joint velocity [rad/s].
        force_noise: Standard deviation of the measured force [N] (moments: × 0.1 m).
        force_resolution: Force quantisation [N] (moments: × 0.1 m).
        force_filter_hz: Bandwidth of the force sensor (first-order low-pass of the wrench,
            integrated at ``physics_dt``: a sensor's own dynamics or its driver's filter) [Hz];
            ``None`` (default): the sensor reads the true wrench.
        brake_torque_fraction: Holding torque of each joint's brake, fraction of its rated
            torque (a harmonic-drive arm's brake holds about its rated torque or more).
        brake_engage_s: Delay from a brake request to the brake holding [s] (spring-applied
            brakes take 10–50 ms).
    """

    physics_dt: float = 1e-4
    torque_lag_hz: float | None = 20.0
    armature: float | Sequence[float] | np.ndarray = 0.04
    mass_scale: float = 1.0
    friction_scale: float = 1.0
    viscous_scale: float = 1.0
    stiction_ratio: float = 1.0
    stick_velocity: float = 5e-3
    linearity_error: float = 0.03
    encoder_resolution: float = 2.0 * math.pi / (4096 * 40)  # 12-bit resolver × ratio 40
    velocity_noise: float = 2e-3
    force_noise: float = 0.05
    force_resolution: float = 0.02
    force_filter_hz: float | None = None
    brake_torque_fraction: float = 1.5
    brake_engage_s: float = 0.02  # [s]

    def __post_init__(self) -> None:
        for name in ("physics_dt", "mass_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError("PlantConfig", f"{name} = {value!r} must be finite and > 0")
        for name in ("friction_scale", "viscous_scale", "stick_velocity", "linearity_error",
                     "encoder_resolution", "velocity_noise", "force_noise", "force_resolution",
                     "brake_torque_fraction", "brake_engage_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError("PlantConfig", f"{name} = {value!r} must be finite and >= 0")
        if self.torque_lag_hz is not None and not (self.torque_lag_hz > 0.0):
            raise ConfigError("PlantConfig", f"torque_lag_hz = {self.torque_lag_hz!r} must be > 0")
        if self.force_filter_hz is not None and not (self.force_filter_hz > 0.0):
            raise ConfigError("PlantConfig", f"force_filter_hz = {self.force_filter_hz!r} must be > 0")
        if self.stiction_ratio < 1.0:
            raise ConfigError("PlantConfig", f"stiction_ratio = {self.stiction_ratio} must be >= 1")

    @classmethod
    def ideal(cls, physics_dt: float = 1e-4) -> PlantConfig:
        """The controller's model exactly: no friction, lag, armature, noise or error."""
        return cls(
            physics_dt=physics_dt, torque_lag_hz=None, armature=0.0, friction_scale=0.0,
            viscous_scale=0.0, linearity_error=0.0, encoder_resolution=0.0, velocity_noise=0.0,
            force_noise=0.0, force_resolution=0.0,
        )


def torque_nonlinearity(cfg: PlantConfig, rng: np.random.Generator,
                        nv: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint torque non-linearity: a gain error and a sine-shaped bow, each drawn uniformly
    within ± half of ``cfg.linearity_error`` (together ≤ linearity × rated)."""
    gain = rng.uniform(-1.0, 1.0, nv) * 0.5 * cfg.linearity_error
    bow = rng.uniform(-1.0, 1.0, nv) * 0.5 * cfg.linearity_error
    return gain, bow


def actuator_output(tau_cmd: np.ndarray, rated: np.ndarray, gain: np.ndarray,
                    bow: np.ndarray) -> np.ndarray:
    """The output torque for ``tau_cmd`` [N·m]: the non-linearity, saturated at the rating."""
    u = np.clip(tau_cmd, -rated, rated) / rated
    out = tau_cmd + rated * (gain * u + bow * np.sin(np.pi * u))
    return np.clip(out, -rated, rated)


def add_sensor_errors(cfg: PlantConfig, rng: np.random.Generator, reading: SensorReading) -> None:
    """The velocity noise, force noise and force quantisation of ``cfg``, on ``reading`` in place
    (its v and wrench set to the true values first; moments: the force figures × 0.1 m)."""
    if cfg.velocity_noise > 0.0:
        reading.v += rng.normal(0.0, cfg.velocity_noise, reading.v.shape[0])
    w = reading.wrench
    if cfg.force_noise > 0.0:
        w[:3] += rng.normal(0.0, cfg.force_noise, 3)
        w[3:] += rng.normal(0.0, 0.1 * cfg.force_noise, 3)
    if cfg.force_resolution > 0.0:
        w[:3] = np.round(w[:3] / cfg.force_resolution) * cfg.force_resolution
        res_m = 0.1 * cfg.force_resolution
        w[3:] = np.round(w[3:] / res_m) * res_m


@dataclasses.dataclass
class SensorReading:
    """What the motor drivers and the force sensor report (the controller's only input).

    Attributes:
        q: Joint positions (nq,) [rad].
        v: Joint velocities (nv,) [rad/s].
        wrench: Wrench on the arm in the sensor frame (f, m) (6,) [N, N·m].
        t: Plant time [s].
        seq: Sample number, +1 per :meth:`SimulatedArm.step`.
    """

    q: np.ndarray
    v: np.ndarray
    wrench: np.ndarray
    t: float = 0.0
    seq: int = 0


class SimulatedArm:
    """A torque-controlled geared arm integrated with Pinocchio's ABA.

    Args:
        robot: The plant's own description (its model is copied, never shared).
        config: Plant imperfections; ``PlantConfig()`` is the paper's geared arm.
        seed: Seed of the sensor noise and of the per-joint torque non-linearity.
    """

    def __init__(self, robot: Robot, config: PlantConfig | None = None, seed: int = 0) -> None:
        self.robot = robot
        self.config = cfg = config or PlantConfig()
        model = pin.Model(robot.model)
        nv = model.nv
        model.armature = np.broadcast_to(np.asarray(cfg.armature, dtype=float), (nv,)).copy()
        if cfg.mass_scale != 1.0:
            for j in range(1, model.njoints):
                model.inertias[j] = scaled_inertia(model.inertias[j], cfg.mass_scale)
        self.model = model
        self.data = model.createData()
        self._data_sensor = model.createData()
        self._inertia_nominal = [pin.Inertia(Y) for Y in model.inertias]
        self.coulomb = np.array(robot.model.friction, dtype=float) * cfg.friction_scale
        self.viscous = np.array(robot.model.damping, dtype=float) * cfg.viscous_scale
        self.torque_limit = np.array(robot.torque_limit, dtype=float)
        rng = np.random.default_rng(seed)
        self._rng = rng
        self._lin_gain, self._lin_bow = torque_nonlinearity(cfg, rng, nv)

        self.frame_id = robot.frame_id
        self.sensor_frame_id = robot.sensor_frame_id
        self._payload_joint = model.frames[self.frame_id].parentJoint
        self._tool_in_joint = model.frames[self.frame_id].placement

        self.q = robot.q_home.copy()
        self.v = np.zeros(nv)
        self.a = np.zeros(nv)
        self.tau_actuator = np.zeros(nv)  # output torque after the lag
        self.t = 0.0
        self.seq = 0
        self.payload_mass = 0.0
        self.payload_offset = np.zeros(3)
        self.disturbance_force = np.zeros(3)  # at the endpoint, world axes, NOT sensed [N]
        self.environment: ForceField | None = None  # sensed contact force at the endpoint
        self._f_env = np.zeros(3)
        self._reading = SensorReading(self.q.copy(), self.v.copy(), np.zeros(6))
        self._tau_ext = np.zeros(nv)
        self._wrench_filtered = np.zeros(6)  # sensor state when force_filter_hz is set
        self.brake_torque = cfg.brake_torque_fraction * self.torque_limit  # [N·m]
        self.brake_requested = False
        self._brake_timer = 0.0  # [s] since the request

    # ------------------------------------------------------------------------------------------
    def reset(self, q0: np.ndarray | None = None, v0: np.ndarray | None = None) -> None:
        """Start at rest (or at ``v0``) at ``q0`` (default: the robot's home)."""
        q = self.robot.q_home if q0 is None else np.asarray(q0, dtype=float)
        if q.shape != (self.model.nq,) or not np.all(np.isfinite(q)):
            raise InvalidStateError("q0", f"expected {self.model.nq} finite values")
        self.q = q.copy()
        self.v = np.zeros(self.model.nv) if v0 is None else np.asarray(v0, dtype=float).copy()
        self.a = np.zeros(self.model.nv)
        self.t = 0.0
        self.seq = 0
        # Start with the actuators already holding the arm against gravity, as after a brake
        # release under gravity compensation.
        self.tau_actuator = pin.computeGeneralizedGravity(self.model, self.data, self.q).copy()
        self._wrench_filtered[:] = self.true_wrench()
        self.brake_requested = False
        self._brake_timer = 0.0

    def set_brake(self, engage: bool) -> None:
        """Request the holding brakes (engaged ``brake_engage_s`` later) or release them (at
        once)."""
        engage = bool(engage)
        if engage and not self.brake_requested:
            self._brake_timer = 0.0
        self.brake_requested = engage

    @property
    def brake_engaged(self) -> bool:
        """True while the brakes hold (requested, and the engagement delay has passed)."""
        return self.brake_requested and self._brake_timer >= self.config.brake_engage_s

    def attach_payload(self, mass_kg: float, offset: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """Rigidly attach a point mass at ``offset`` [m] from the tool frame (tool axes)."""
        if not (math.isfinite(mass_kg) and mass_kg >= 0.0):
            raise ConfigError("payload", f"mass {mass_kg!r} kg must be finite and >= 0")
        self.payload_mass = float(mass_kg)
        self.payload_offset = np.asarray(offset, dtype=float).reshape(3).copy()
        j = self._payload_joint
        point = self._tool_in_joint.act(self.payload_offset)
        self.model.inertias[j] = self._inertia_nominal[j] + pin.Inertia(
            self.payload_mass, point, np.zeros((3, 3))
        )

    def detach_payload(self) -> None:
        """Drop the payload (it falls away at once)."""
        self.payload_mass = 0.0
        j = self._payload_joint
        self.model.inertias[j] = pin.Inertia(self._inertia_nominal[j])

    # ------------------------------------------------------------------------------------------
    def step(self, tau_cmd: np.ndarray, duration: float) -> None:
        """Apply ``tau_cmd`` (held) for ``duration`` [s], integrating at ``physics_dt``."""
        tau_cmd = np.asarray(tau_cmd, dtype=float)
        if tau_cmd.shape != (self.model.nv,):
            raise InvalidStateError("tau_cmd", f"expected shape ({self.model.nv},)")
        if not np.all(np.isfinite(tau_cmd)):
            raise InvalidStateError("tau_cmd", "non-finite torque command reached the plant")
        cfg = self.config
        n = max(1, int(round(duration / cfg.physics_dt)))
        h = duration / n
        tau_ref = self._actuator_output(tau_cmd)
        lag = 1.0 if cfg.torque_lag_hz is None else 1.0 - math.exp(-2 * math.pi * cfg.torque_lag_hz * h)
        beta = 0.0 if cfg.force_filter_hz is None else 1.0 - math.exp(-2 * math.pi * cfg.force_filter_hz * h)
        for _ in range(n):
            self.tau_actuator += lag * (tau_ref - self.tau_actuator)
            self._substep(h)
            if beta:
                self._wrench_filtered += beta * (self.true_wrench() - self._wrench_filtered)
        self.seq += 1

    def _actuator_output(self, tau_cmd: np.ndarray) -> np.ndarray:
        return actuator_output(tau_cmd, self.torque_limit, self._lin_gain, self._lin_bow)

    def _external_torque(self) -> np.ndarray:
        """Generalised torque of the environment and disturbance forces at the endpoint."""
        tau = self._tau_ext
        tau.fill(0.0)
        if self.environment is None and not self.disturbance_force.any():
            self._f_env.fill(0.0)
            return tau
        model, data = self.model, self.data
        J = pin.computeFrameJacobian(model, data, self.q, self.frame_id, _LWA).reshape(6, -1)[:3]
        f = self.disturbance_force.copy()
        if self.environment is not None:
            p = data.oMf[self.frame_id].translation
            self._f_env[:] = self.environment(p.copy(), J @ self.v)
            f += self._f_env
        else:
            self._f_env.fill(0.0)
        tau += J.T @ f
        return tau

    def _substep(self, h: float) -> None:
        """One semi-implicit Euler step of ``h`` [s], implicit in the viscous friction D::

            (M + A + h D) a = τ − h(q, v) − D v,    v⁺ = v + h a,    q⁺ = q ⊕ h v⁺

        (A: the armature), i.e. the damping torque is −D v⁺. ABA and RNEA add ``model.armature``·a,
        so both run with the armature raised by h·D for the step and restored after it; the
        Karnopp stick torque (RNEA at the stopping acceleration) includes the same term. An
        explicit −D v diverges once h·D exceeds twice a joint's inertia (TIAGo's wrist: h·D/I = 25).
        """
        if not self.viscous.any():
            self._substep_dynamics(h)
            return
        model = self.model
        armature = model.armature.copy()  # the plant's true reflected rotor inertia
        model.armature = armature + h * self.viscous
        try:
            self._substep_dynamics(h)
        finally:
            model.armature = armature

    def _substep_dynamics(self, h: float) -> None:
        model, data = self.model, self.data
        q, v = self.q, self.v
        tau_drive = self.tau_actuator + self._external_torque() - self.viscous * v
        coulomb = self.coulomb
        static = coulomb * self.config.stiction_ratio
        if self.brake_requested:
            self._brake_timer += h
            if self.brake_engaged:  # a friction brake on every joint, on top of the gears'
                self._braked_substep(h, tau_drive, coulomb + self.brake_torque,
                                     static + self.brake_torque)
                return
        if coulomb.any():
            stick = np.abs(v) < self.config.stick_velocity
            tau_f = np.where(stick, 0.0, -coulomb * np.sign(v))
            if stick.any():
                # Karnopp: the torque that would stop the stuck joints within this step, capped
                # by static friction; joints that break away get Coulomb friction.
                a_free = pin.aba(model, data, q, v, tau_drive + tau_f)
                a_target = np.where(stick, -v / h, a_free)
                needed = pin.rnea(model, data, q, v, a_target) - (tau_drive + tau_f)
                held = np.abs(needed) <= static
                tau_f = np.where(stick & held, needed, tau_f)
                tau_f = np.where(stick & ~held, coulomb * np.sign(needed), tau_f)
            tau_drive = tau_drive + tau_f
        self.a = pin.aba(model, data, q, v, tau_drive).copy()
        self.v = v + h * self.a
        self.q = pin.integrate(model, q, self.v * h)
        self.t += h

    def _braked_substep(self, h: float, tau_drive: np.ndarray, kinetic: np.ndarray,
                        static: np.ndarray) -> None:
        """A step with the brakes holding: stick-slip solved for all joints together.

        The brake torques dwarf every other torque, so the per-joint Karnopp rule of
        :meth:`_substep_dynamics` (stuck joints' torques from accelerations that assume the
        moving joints' free motion) would let a braked arm chatter and creep. Here the stuck set
        S (every joint whose stopping torque the brake can give) has its acceleration fixed at
        -v/h and the sliding set its friction torque fixed at -kinetic·sign(v), and the mixed
        problem M a = τ - n(q, v) is solved exactly; a joint whose stopping torque exceeds its
        static friction slides, until the sets agree (at most nv rounds).
        """
        model, data = self.model, self.data
        q, v = self.q, self.v
        nv = model.nv
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        b = tau_drive - pin.nonLinearEffects(model, data, q, v)  # M a = b + τ_f
        stuck = np.ones(nv, dtype=bool)
        a = np.zeros(nv)
        tau_f = np.zeros(nv)
        for _ in range(nv + 1):
            slide = ~stuck
            # Friction opposes the motion; a joint at rest that breaks away slides the way its
            # holding torque pointed (the friction gives what it can of it).
            tau_f[slide] = kinetic[slide] * np.where(v[slide] != 0.0, -np.sign(v[slide]),
                                                     np.sign(tau_f[slide]))
            a[stuck] = -v[stuck] / h
            if slide.any():
                rhs = b[slide] + tau_f[slide] - M[np.ix_(slide, stuck)] @ a[stuck]
                a[slide] = np.linalg.solve(M[np.ix_(slide, slide)], rhs)
            tau_f[stuck] = M[stuck] @ a - b[stuck]  # the torque that stops them this step
            over = stuck & (np.abs(tau_f) > static)
            if not over.any():
                break
            stuck &= ~over  # the worst offenders slide; solve again
        v_new = v + h * a
        v_new[stuck] = 0.0
        # A sliding joint is slowed, never reversed, by its brake within one step.
        v_new[~stuck & (v * v_new < 0.0)] = 0.0
        self.a = (v_new - v) / h
        self.v = v_new
        self.q = pin.integrate(model, q, self.v * h)
        self.t += h

    # ------------------------------------------------------------------------------------------
    def read(self) -> SensorReading:
        """Sensor values now (quantised, noisy). The returned object is refreshed in place."""
        cfg, r = self.config, self._reading
        rng = self._rng
        if cfg.encoder_resolution > 0.0 and self.model.nq == self.model.nv:
            np.round(self.q / cfg.encoder_resolution, out=r.q)
            r.q *= cfg.encoder_resolution
        else:
            r.q[:] = self.q
        r.v[:] = self.v
        r.wrench[:] = self.true_wrench() if cfg.force_filter_hz is None else self._wrench_filtered
        add_sensor_errors(cfg, rng, r)
        r.t = self.t
        r.seq = self.seq
        return r

    def true_wrench(self) -> np.ndarray:
        """The exact wrench on the arm at the sensor, in the sensor frame (f, m) [N, N·m]."""
        model, data = self.model, self._data_sensor
        pin.forwardKinematics(model, data, self.q, self.v, self.a)
        oMs = pin.updateFramePlacement(model, data, self.sensor_frame_id)
        oMt = pin.updateFramePlacement(model, data, self.frame_id)
        f = np.zeros(3)
        m = np.zeros(3)
        if self.payload_mass > 0.0:
            # point mass at the payload point p: force on the arm m (g − a_p)
            tool_acc = pin.getFrameClassicalAcceleration(model, data, self.frame_id, _LWA)
            tool_vel = pin.getFrameVelocity(model, data, self.frame_id, _LWA)
            r = oMt.rotation @ self.payload_offset
            w, dw = tool_vel.angular, tool_acc.angular
            a_p = tool_acc.linear + np.cross(dw, r) + np.cross(w, np.cross(w, r))
            fp = self.payload_mass * (model.gravity.linear - a_p)
            f += fp
            m += np.cross(oMt.translation + r - oMs.translation, fp)
        fe = self._f_env
        if fe.any():
            f += fe
            m += np.cross(oMt.translation - oMs.translation, fe)
        R_T = oMs.rotation.T
        return np.concatenate([R_T @ f, R_T @ m])

    def true_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, v, a) of the plant — for evaluation only, never for the controller."""
        return self.q.copy(), self.v.copy(), self.a.copy()

    def endpoint_position(self) -> np.ndarray:
        """True world position of the control point [m]."""
        pin.framesForwardKinematics(self.model, self._data_sensor, self.q)
        return self._data_sensor.oMf[self.frame_id].translation.copy()

    def gravity_torque(self) -> np.ndarray:
        """The plant's true gravity torque at its current configuration [N·m]."""
        return pin.computeGeneralizedGravity(self.model, self._data_sensor, self.q).copy()
