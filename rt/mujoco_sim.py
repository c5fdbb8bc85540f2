"""The simulated geared arm on MuJoCo: a second plant, independent of the project's own.

:class:`MujocoArm` has the interface of :class:`rt.sim.SimulatedArm` (the same constructor,
``reset``/``read``/``step``, payload, disturbance, environment, brakes) so that an experiment can
run on either plant; the physics is MuJoCo's, the model built by MuJoCo's URDF importer from the
arm's URDF, never from Pinocchio's model.

How the MuJoCo model is built (:func:`build_spec`):

* the arm's URDF text, with ``<visual>``/``<collision>`` removed (no meshes are read) and the
  joints the :class:`~controller.robots.Robot` locked made ``fixed`` (Pinocchio locks them at
  their neutral value, 0), goes through MuJoCo's URDF importer (``MjSpec.from_string`` with
  ``<mujoco><compiler discardvisual="true" fusestatic="false" balanceinertia="false"/>``; the
  spec is compiled directly — ``mj_saveLastXML`` would round every number to 6 digits);
* sites at the control frame and the sensor frame, on the body of each frame's parent joint,
  at Pinocchio's frame placement relative to that joint (a URDF child link's frame is its
  joint's frame in both engines);
* the wrist sensor is a massless body welded at the sensor frame carrying a ``force`` and a
  ``torque`` sensor; beyond it, massless bodies at the control frame (where the environment force
  acts: ``xfrc_applied`` on a massless body acts at its origin) and the payload body (a point mass
  set by ``body_mass``/``body_ipos`` on :meth:`MujocoArm.attach_payload`). The sensor therefore
  reads, from MuJoCo's own constraint forces (``cfrc_int``), what the payload and the environment
  apply on the arm, inertial forces included — a tared sensor, as in ``SimulatedArm``: URDF links
  beyond the sensor frame stay part of the arm. The unsensed disturbance force acts on another
  massless body at the control frame, outside the sensor's subtree;
* joint limits and the URDF's actuator force ranges are switched off (``SimulatedArm`` has none);
  no geometry, so no contact.
* a plant variant (``variant=``, :mod:`controller.variants`): its steps applied to that spec by
  :func:`rt.mujoco_model.apply_steps` (masses and inertias scaled, a welded payload body on the
  forearm, the forearm's bodies, sites and inertials stretched), and the variant itself applied
  to Pinocchio's model for the check below (the spec building is in :mod:`rt.mujoco_model`).

What is put on top (SPEC §4, the values of :class:`rt.sim.PlantConfig`):

* armature: ``dof_armature``; ``mass_scale``: ``body_mass`` and ``body_inertia`` of every body;
* Coulomb friction: ``dof_frictionloss`` = the URDF's friction × ``friction_scale``; viscous:
  ``dof_damping`` = the URDF's damping × ``viscous_scale`` (integrated implicitly by MuJoCo's
  Euler integrator, as ``SimulatedArm`` does). MuJoCo's dry friction is a soft constraint
  (stiffened here: ``solreffriction`` at two physics steps, ``solimpfriction`` 0.99…0.999): a
  joint held by friction *creeps* at a speed proportional to the load, where the Karnopp model of
  ``SimulatedArm`` sticks; ``stiction_ratio`` has no counterpart (static = Coulomb);
* the 20 Hz torque lag: a ``motor`` actuator per joint with ``filterexact`` dynamics and
  ``actearly`` (the discrete lag of ``SimulatedArm``, applied before each physics step);
* the torque non-linearity and saturation, the encoder quantisation, the velocity noise and the
  force sensor's noise, quantisation and optional low-pass: as in ``SimulatedArm``, from the
  same random stream (same seed, same per-joint non-linearity);
* the holding brakes: after ``brake_engage_s``, ``dof_frictionloss`` raised by
  ``brake_torque_fraction`` × the rated torque (a friction brake, like ``SimulatedArm``'s, that
  also slows a moving arm), with MuJoCo's noslip post-solver on while they hold, so that an
  engaged brake does not creep (:data:`BRAKE_NOSLIP_ITERATIONS`).

At load the model is checked against Pinocchio's plant model (the arm's model with the same
variant, armature and mass scale): M(q), g(q), the Coriolis torque and the control-point position at
seeded configurations (:attr:`MujocoArm.agreement`); beyond ``tolerance`` it is refused
(:class:`ModelMismatchError`), so that a URDF the two parsers read differently never runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np
import pinocchio as pin

from controller.errors import ConfigError, InvalidStateError
from controller.robots import Robot
from controller.variants import PlantVariant, get_variant, scaled_inertia
from rt.mujoco_model import (
    _PAYLOAD_BODY,
    _PUSH_BODY,
    _SENSOR_SITE,
    _TOOL_BODY,
    _TOOL_SITE,
    apply_steps,
    build_spec,
    stripped_urdf,
)
from rt.sim import (
    ForceField,
    PlantConfig,
    SensorReading,
    actuator_output,
    add_sensor_errors,
    torque_nonlinearity,
)

__all__ = ["AGREEMENT_TOLERANCE", "ModelMismatchError", "MujocoArm", "build_spec", "stripped_urdf"]

#: Noslip iterations while the brakes hold: MuJoCo's post-solver that removes the creep of its
#: soft dry friction (2e-5 rad/s on artra2 under its weight without it, 4e-9 rad/s with 5).
BRAKE_NOSLIP_ITERATIONS = 5

#: Largest relative disagreement between the MuJoCo and the Pinocchio model accepted at load.
AGREEMENT_TOLERANCE = 1e-6

class ModelMismatchError(ConfigError):
    """The MuJoCo model built from the URDF disagrees with Pinocchio's beyond the tolerance."""


class MujocoArm:
    """A torque-controlled geared arm integrated by MuJoCo (interface of ``SimulatedArm``).

    Args:
        robot: The plant's description (its URDF is read; its Pinocchio model only checks),
            *before* ``variant``: a model the variant already changed does not match the URDF.
        config: Plant imperfections; ``PlantConfig()`` is the paper's geared arm.
        seed: Seed of the sensor noise and of the per-joint torque non-linearity (the same
            stream as ``SimulatedArm``'s).
        tolerance: Largest relative model disagreement with Pinocchio accepted at load.
        variant: A plant variant (:data:`controller.variants.VARIANTS` name or a
            :class:`~controller.variants.PlantVariant`): its steps are applied to MuJoCo's
            import of the URDF (:func:`rt.mujoco_model.apply_steps`) and the variant itself to
            ``robot``'s Pinocchio model, and the two results are checked against each other.

    Attributes:
        agreement: Largest relative errors against Pinocchio at load: ``mass_matrix``,
            ``gravity``, ``coriolis``, ``tool_position`` (relative to the reach), and
            ``tool_position_m`` [m], over ``configurations`` seeded configurations.
        mj_model, mj_data: The MuJoCo model and data.
        model: The Pinocchio plant model it was checked against (the variant, armature, mass
            scale).
        plant_robot: ``robot`` with the variant applied (its friction is the plant's).
        variant: The variant's name (``"nominal"`` without one).

    Raises:
        ModelMismatchError: The two models disagree beyond ``tolerance``.
    """

    def __init__(self, robot: Robot, config: PlantConfig | None = None, seed: int = 0,
                 *, tolerance: float = AGREEMENT_TOLERANCE,
                 variant: str | PlantVariant | None = None) -> None:
        self.robot = robot
        self.config = cfg = config or PlantConfig()
        pv = get_variant(variant) if isinstance(variant, str) else variant
        self.variant = "nominal" if pv is None else pv.name
        self.plant_robot = robot if pv is None or not pv.steps else pv(robot)
        pmodel = pin.Model(self.plant_robot.model)
        nv = pmodel.nv
        armature = np.broadcast_to(np.asarray(cfg.armature, dtype=float), (nv,)).copy()
        pmodel.armature = armature
        if cfg.mass_scale != 1.0:
            for j in range(1, pmodel.njoints):
                pmodel.inertias[j] = scaled_inertia(pmodel.inertias[j], cfg.mass_scale)
        self.model = pmodel
        self.data = pmodel.createData()

        self._spec = build_spec(robot, cfg)
        if pv is not None:
            apply_steps(self._spec, robot, pv.steps)
        self._extend_spec(self._spec)
        m = self._spec.compile()
        self.mj_model = m
        self.mj_data = mujoco.MjData(m)
        self._scratch = mujoco.MjData(m)

        # Pinocchio joint j <-> MuJoCo joint of the same name.
        self._jnt: list[tuple[int, int, int, int, int]] = []  # (idx_q, nq, idx_v, qposadr, dofadr)
        for jid in range(1, pmodel.njoints):
            mj_j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, pmodel.names[jid])
            self._jnt.append((pmodel.idx_qs[jid], pmodel.nqs[jid], pmodel.idx_vs[jid],
                              int(m.jnt_qposadr[mj_j]), int(m.jnt_dofadr[mj_j])))
        self._dof = np.empty(nv, dtype=int)  # Pinocchio v index -> MuJoCo dof
        for _, _, iv, _, dof in self._jnt:
            self._dof[iv] = dof
        self._simple = all(nq == 1 for _, nq, _, _, _ in self._jnt)
        self._qpos_of_q = np.array([adr for _, _, _, adr, _ in self._jnt], dtype=int)
        self._act = np.empty(nv, dtype=int)  # Pinocchio v index -> MuJoCo actuator
        for jid in range(1, pmodel.njoints):
            a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"motor_{pmodel.names[jid]}")
            self._act[pmodel.idx_vs[jid]] = a

        def bid(name: str) -> int:
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)

        self._b_tool, self._b_payload, self._b_push = bid(_TOOL_BODY), bid(_PAYLOAD_BODY), bid(_PUSH_BODY)
        self._s_tool = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, _TOOL_SITE)
        self._s_sensor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, _SENSOR_SITE)
        self._adr_force = int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "ft_force")])
        self._adr_torque = int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "ft_torque")])

        # Massless bodies get their parent's centre as ipos from the compiler; xfrc_applied acts
        # at xipos, so pin it to the body origin (the control frame).
        for b in (self._b_tool, self._b_push, self._b_payload):
            m.body_ipos[b] = 0.0
            m.body_iquat[b] = (1.0, 0.0, 0.0, 0.0)
        # The actuator model on top (PlantConfig), then MuJoCo's derived constants again.
        m.body_mass[:] *= cfg.mass_scale
        m.body_inertia[:] *= cfg.mass_scale
        self.coulomb = np.array(pmodel.friction, dtype=float) * cfg.friction_scale
        self.viscous = np.array(pmodel.damping, dtype=float) * cfg.viscous_scale
        m.dof_armature[self._dof] = armature
        m.dof_damping[self._dof] = self.viscous
        m.dof_frictionloss[self._dof] = self.coulomb
        mujoco.mj_setConst(m, self._scratch)
        # The payload's centre moves at run time (attach_payload's offset): no "same frame" shortcut
        # from xpos to xipos in MuJoCo's kinematics for these bodies.
        m.body_sameframe[[self._b_tool, self._b_push, self._b_payload]] = 0
        self.agreement = self._check_agreement(tolerance)

        self.torque_limit = np.array(robot.torque_limit, dtype=float)
        rng = np.random.default_rng(seed)
        self._rng = rng
        self._lin_gain, self._lin_bow = torque_nonlinearity(cfg, rng, nv)  # as SimulatedArm

        self.frame_id = robot.frame_id
        self.sensor_frame_id = robot.sensor_frame_id
        self.seq = 0
        self.payload_mass = 0.0
        self.payload_offset = np.zeros(3)
        self.disturbance_force = np.zeros(3)  # at the endpoint, world axes, NOT sensed [N]
        self.environment: ForceField | None = None  # sensed contact force at the endpoint
        self._f_env = np.zeros(3)
        self._vel6 = np.zeros(6)
        self._reading = SensorReading(robot.q_home.copy(), np.zeros(nv), np.zeros(6))
        self._wrench = np.zeros(6)
        self._wrench_filtered = np.zeros(6)
        self._ctrl = np.zeros(nv)
        self.brake_torque = cfg.brake_torque_fraction * self.torque_limit  # [N·m]
        self.brake_requested = False
        self._brake_timer = 0.0
        self._fresh = False  # mj_data's derived quantities (sensors, kinematics) match its state
        self.reset()

    def _extend_spec(self, spec: mujoco.MjSpec) -> None:
        """Hook for subclasses: add to the spec before it is compiled (geometry for contact,
        ``rt.mujoco_contact``). Nothing here."""

    # ------------------------------------------------------------------------------------------
    def _set_qpos(self, d: mujoco.MjData, q: np.ndarray) -> None:
        if self._simple:
            d.qpos[self._qpos_of_q] = q
            return
        for iq, nq, _, adr, _ in self._jnt:
            d.qpos[adr] = q[iq] if nq == 1 else math.atan2(q[iq + 1], q[iq])

    def _get_q(self, d: mujoco.MjData, out: np.ndarray) -> np.ndarray:
        if self._simple:
            out[:] = d.qpos[self._qpos_of_q]
            return out
        for iq, nq, _, adr, _ in self._jnt:
            if nq == 1:
                out[iq] = d.qpos[adr]
            else:
                out[iq], out[iq + 1] = math.cos(d.qpos[adr]), math.sin(d.qpos[adr])
        return out

    def _check_agreement(self, tolerance: float) -> dict:
        """M(q), g(q), C(q, v) v and the tool position against Pinocchio's plant model."""
        pm, pd = self.model, self.data
        m, d = self.mj_model, self._scratch
        rng = np.random.default_rng(20240613)
        lo = np.clip(pm.lowerPositionLimit, -math.pi, math.pi)
        hi = np.clip(pm.upperPositionLimit, -math.pi, math.pi)
        configs = [self.robot.q_home.copy()]
        for _ in range(5):
            angles = rng.uniform(-1.0, 1.0, pm.nv) * math.pi
            q = np.empty(pm.nq)
            for iq, nq, iv, _, _ in self._jnt:
                if nq == 1:
                    q[iq] = rng.uniform(lo[iq], hi[iq]) if hi[iq] > lo[iq] else lo[iq]
                else:
                    q[iq], q[iq + 1] = math.cos(angles[iv]), math.sin(angles[iv])
            configs.append(q)
        M_mj = np.zeros((m.nv, m.nv))
        reach = 0.0
        err = {"mass_matrix": 0.0, "gravity": 0.0, "coriolis": 0.0, "tool_position_m": 0.0}
        for q in configs:
            v = rng.normal(0.0, 1.0, pm.nv)
            self._set_qpos(d, q)
            d.qvel[:] = 0.0
            mujoco.mj_forward(m, d)
            mujoco.mj_fullM(m, d, M_mj)
            M = M_mj[np.ix_(self._dof, self._dof)]
            g = d.qfrc_bias[self._dof].copy()
            p = d.site_xpos[self._s_tool].copy()
            d.qvel[self._dof] = v
            mujoco.mj_forward(m, d)
            c = d.qfrc_bias[self._dof] - g
            M_p = pin.crba(pm, pd, q)
            M_p = np.triu(M_p) + np.triu(M_p, 1).T
            g_p = pin.computeGeneralizedGravity(pm, pd, q)
            c_p = pin.rnea(pm, pd, q, v, np.zeros(pm.nv)) - g_p
            pin.framesForwardKinematics(pm, pd, q)
            p_p = pd.oMf[self.robot.frame_id].translation
            reach = max(reach, float(np.linalg.norm(p_p)))
            err["mass_matrix"] = max(err["mass_matrix"],
                                     float(np.linalg.norm(M - M_p) / np.linalg.norm(M_p)))
            err["gravity"] = max(err["gravity"],
                                 float(np.linalg.norm(g - g_p) / max(np.linalg.norm(g_p), 1e-9)))
            err["coriolis"] = max(err["coriolis"],
                                  float(np.linalg.norm(c - c_p) / max(np.linalg.norm(c_p), 1e-9)))
            err["tool_position_m"] = max(err["tool_position_m"], float(np.linalg.norm(p - p_p)))
        err["tool_position"] = err["tool_position_m"] / max(reach, 1e-9)
        err["configurations"] = len(configs)
        bad = {k: v for k, v in err.items()
               if k in ("mass_matrix", "gravity", "coriolis", "tool_position") and not v <= tolerance}
        if bad:
            raise ModelMismatchError(
                self.plant_robot.name, "the MuJoCo model built from the URDF"
                + ("" if self.variant == "nominal" else f" with variant {self.variant!r}")
                + " disagrees with Pinocchio's: "
                + ", ".join(f"{k} relative error {v:.2e}" for k, v in bad.items())
                + f" (tolerance {tolerance:.0e}, {len(configs)} configurations)")
        return err

    # ------------------------------------------------------------------------------------------
    def reset(self, q0: np.ndarray | None = None, v0: np.ndarray | None = None) -> None:
        """Start at rest (or at ``v0``) at ``q0`` (default: the robot's home)."""
        nq, nv = self.model.nq, self.model.nv
        q = self.robot.q_home if q0 is None else np.asarray(q0, dtype=float)
        if q.shape != (nq,) or not np.all(np.isfinite(q)):
            raise InvalidStateError("q0", f"expected {nq} finite values")
        v = np.zeros(nv) if v0 is None else np.asarray(v0, dtype=float)
        if v.shape != (nv,) or not np.all(np.isfinite(v)):
            raise InvalidStateError("v0", f"expected {nv} finite values")
        m, d = self.mj_model, self.mj_data
        mujoco.mj_resetData(m, d)
        self._set_qpos(d, q)
        d.qvel[self._dof] = v
        self.seq = 0
        self.brake_requested = False
        self._brake_timer = 0.0
        self._release_brakes()
        # Start with the actuators already holding the arm against gravity (as SimulatedArm).
        g = self.gravity_torque()
        if m.na:
            d.act[m.actuator_actadr[self._act]] = g
        d.ctrl[self._act] = g
        self._fresh = False
        self._forward()
        self._wrench_filtered[:] = self.true_wrench()

    def set_brake(self, engage: bool) -> None:
        """Request the holding brakes (engaged ``brake_engage_s`` later) or release them (at
        once)."""
        engage = bool(engage)
        if engage and not self.brake_requested:
            self._brake_timer = 0.0
        self.brake_requested = engage
        if not engage:
            self._release_brakes()

    def _release_brakes(self) -> None:
        self.mj_model.dof_frictionloss[self._dof] = self.coulomb
        self.mj_model.opt.noslip_iterations = 0

    @property
    def brake_engaged(self) -> bool:
        """True while the brakes hold (requested, and the engagement delay has passed)."""
        return self.brake_requested and self._brake_timer >= self.config.brake_engage_s

    def attach_payload(self, mass_kg: float, offset: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """Rigidly attach a point mass at ``offset`` [m] from the tool frame (tool axes): the
        mass of the welded payload body beyond the wrist sensor."""
        if not (math.isfinite(mass_kg) and mass_kg >= 0.0):
            raise ConfigError("payload", f"mass {mass_kg!r} kg must be finite and >= 0")
        self.payload_mass = float(mass_kg)
        self.payload_offset = np.asarray(offset, dtype=float).reshape(3).copy()
        m = self.mj_model
        m.body_mass[self._b_payload] = self.payload_mass
        m.body_ipos[self._b_payload] = self.payload_offset
        m.body_inertia[self._b_payload] = 0.0
        self._fresh = False

    def detach_payload(self) -> None:
        """Drop the payload (it falls away at once)."""
        self.attach_payload(0.0)

    # ------------------------------------------------------------------------------------------
    def _forward(self) -> None:
        if not self._fresh:
            d = self.mj_data
            d.xfrc_applied[self._b_push, :3] = self.disturbance_force
            mujoco.mj_forward(self.mj_model, d)
            self._fresh = True

    def step(self, tau_cmd: np.ndarray, duration: float) -> None:
        """Apply ``tau_cmd`` (held) for ``duration`` [s], integrating at ``physics_dt``."""
        tau_cmd = np.asarray(tau_cmd, dtype=float)
        if tau_cmd.shape != (self.model.nv,):
            raise InvalidStateError("tau_cmd", f"expected shape ({self.model.nv},)")
        if not np.all(np.isfinite(tau_cmd)):
            raise InvalidStateError("tau_cmd", "non-finite torque command reached the plant")
        cfg = self.config
        m, d = self.mj_model, self.mj_data
        n = max(1, int(round(duration / cfg.physics_dt)))
        h = duration / n
        m.opt.timestep = h
        d.ctrl[self._act] = self._actuator_output(tau_cmd)
        d.xfrc_applied[self._b_push, :3] = self.disturbance_force
        # The substeps before the brakes engage and after (SimulatedArm's timer: += h, then test).
        n_free = n
        if self.brake_requested and not self.brake_engaged:
            timer = self._brake_timer
            for i in range(n):
                timer += h
                if timer >= cfg.brake_engage_s:
                    n_free = i
                    break
        elif self.brake_engaged:
            n_free = 0
        for k, brake in ((n_free, False), (n - n_free, True)):
            if k == 0:
                continue
            if brake:
                m.dof_frictionloss[self._dof] = self.coulomb + self.brake_torque
                m.opt.noslip_iterations = BRAKE_NOSLIP_ITERATIONS
            self._integrate(k)
        if self.brake_requested:
            self._brake_timer += n * h
        self.seq += 1
        self._fresh = False

    def _integrate(self, k: int) -> None:
        m, d = self.mj_model, self.mj_data
        beta = 0.0 if self.config.force_filter_hz is None else (
            1.0 - math.exp(-2 * math.pi * self.config.force_filter_hz * m.opt.timestep))
        if self.environment is None and not beta:
            self._f_env.fill(0.0)
            d.xfrc_applied[self._b_tool, :3] = 0.0
            mujoco.mj_step(m, d, nstep=k)
            return
        for _ in range(k):
            mujoco.mj_step1(m, d)  # positions and velocities of this state
            if self.environment is not None:
                mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, self._s_tool, self._vel6, 0)
                self._f_env[:] = self.environment(d.site_xpos[self._s_tool].copy(),
                                                  self._vel6[3:].copy())
            else:
                self._f_env.fill(0.0)
            d.xfrc_applied[self._b_tool, :3] = self._f_env
            mujoco.mj_step2(m, d)  # sensors of this state, then the Euler step
            if beta:
                self._wrench_filtered += beta * (self._sensed(d) - self._wrench_filtered)

    def _actuator_output(self, tau_cmd: np.ndarray) -> np.ndarray:
        return actuator_output(tau_cmd, self.torque_limit, self._lin_gain, self._lin_bow)

    def _sensed(self, d: mujoco.MjData) -> np.ndarray:
        # MuJoCo's force/torque sensors give the force the parent exerts on the sensor's subtree
        # (payload, environment) in the site frame; the arm feels the opposite.
        w = self._wrench
        w[:3] = d.sensordata[self._adr_force:self._adr_force + 3]
        w[3:] = d.sensordata[self._adr_torque:self._adr_torque + 3]
        np.negative(w, out=w)
        return w

    # ------------------------------------------------------------------------------------------
    def read(self) -> SensorReading:
        """Sensor values now (quantised, noisy). The returned object is refreshed in place."""
        cfg, r = self.config, self._reading
        rng = self._rng
        d = self.mj_data
        self._get_q(d, r.q)
        if cfg.encoder_resolution > 0.0 and self.model.nq == self.model.nv:
            np.round(r.q / cfg.encoder_resolution, out=r.q)
            r.q *= cfg.encoder_resolution
        r.v[:] = d.qvel[self._dof]
        r.wrench[:] = self.true_wrench() if cfg.force_filter_hz is None else self._wrench_filtered
        add_sensor_errors(cfg, rng, r)
        r.t = float(d.time)
        r.seq = self.seq
        return r

    def true_wrench(self) -> np.ndarray:
        """The exact wrench on the arm at the sensor, in the sensor frame (f, m) [N, N·m], from
        MuJoCo's force and torque sensors."""
        self._forward()
        return self._sensed(self.mj_data).copy()

    @property
    def q(self) -> np.ndarray:
        """True joint positions (Pinocchio's layout) [rad]."""
        return self._get_q(self.mj_data, np.empty(self.model.nq))

    @property
    def v(self) -> np.ndarray:
        """True joint velocities [rad/s]."""
        return self.mj_data.qvel[self._dof].copy()

    @property
    def a(self) -> np.ndarray:
        """Joint accelerations of the last evaluated state [rad/s²]."""
        self._forward()
        return self.mj_data.qacc[self._dof].copy()

    @property
    def t(self) -> float:
        """Plant time [s]."""
        return float(self.mj_data.time)

    @property
    def tau_actuator(self) -> np.ndarray:
        """The actuators' output torque (after the lag) [N·m]."""
        d = self.mj_data
        m = self.mj_model
        return (d.act[m.actuator_actadr[self._act]] if m.na else d.ctrl[self._act]).copy()

    def true_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, v, a) of the plant — for evaluation only, never for the controller."""
        return self.q, self.v, self.a

    def endpoint_position(self) -> np.ndarray:
        """True world position of the control point [m]."""
        m, d = self.mj_model, self._scratch
        d.qpos[:] = self.mj_data.qpos
        mujoco.mj_kinematics(m, d)
        return d.site_xpos[self._s_tool].copy()

    def gravity_torque(self) -> np.ndarray:
        """The plant's true gravity torque at its current configuration (payload included) [N·m]."""
        m, d = self.mj_model, self._scratch
        d.qpos[:] = self.mj_data.qpos
        d.qvel[:] = 0.0
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        mujoco.mj_rne(m, d, 0, d.qfrc_bias)
        return d.qfrc_bias[self._dof].copy()

    def __repr__(self) -> str:
        return (f"MujocoArm({self.robot.name!r}, nv={self.model.nv}, "
                f"physics_dt={self.config.physics_dt * 1e3:g} ms, "
                f"M agreement {self.agreement['mass_matrix']:.1e})")
