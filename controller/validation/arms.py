"""What the validation battery runs on: one arm of a sweep (:class:`ArmJob`), the sweeps.

An :class:`ArmJob` is picklable (a name or a URDF path, a frame, a variant, a seed): the
worker of a process pool or a Dask cluster loads the URDF itself.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from controller import Robot, load_robot, load_urdf, robot_names
from controller.variants import VARIANTS

#: Arms of ``--all`` (every registered arm except the 9-DOF Panda variant with its fingers, whose
#: finger joints are prismatic grippers rather than arm joints) and the arms the variants apply to.
ALL_ARMS = tuple(n for n in robot_names() if n != "panda_fingers")
VARIANT_ARMS = ("artra3", "artra2")


@dataclasses.dataclass(frozen=True)
class ArmJob:
    """One arm of the sweep (picklable: the worker loads the URDFs itself).

    Attributes:
        robot: Short name (``load_robot``), or ``None`` with ``urdf``.
        urdf: URDF path (with ``frame``).
        frame: Control frame of ``urdf``.
        variant: Plant variant (:data:`controller.variants.VARIANTS`).
        seed: Seed of the plant's noise and torque non-linearity.
        plant: ``"pinocchio"`` (:class:`rt.sim.SimulatedArm`) or ``"mujoco"``
            (:class:`rt.mujoco_sim.MujocoArm`).
        home: Home configuration of ``urdf`` (nv joint values); default: the loader's
            automatic home (well-conditioned, gravity within the ratings).
        name: Name to report (default: the short name or the URDF's stem).
        base: The chain's base link (default: the URDF's root).
        lock: Joints locked besides those off the chain: ``(name, value)`` pairs, value None for
            the joint's neutral value (a gripper's drive joint, with the joints that mimic it).
        torque_limit: The arm's torque limits [N·m] (one, or one per joint after locking);
            default: the URDF's, and where it gives none the derived ones of
            ``load_urdf(torque_limit="gravity")`` (noted in the record).
        transmissions: ``"lock"`` the chain joints the URDF's ros_control elements declare
            without an effort interface (where they declare one for others), or ``"ignore"``
            (``controller.load_urdf``'s ``transmissions``).
        refused: Why this arm cannot be validated (found before loading: a floating base, no
            movable chain, a file that is not a URDF): the battery does not run.
    """

    robot: str | None = None
    urdf: str | None = None
    frame: str | None = None
    variant: str = "nominal"
    seed: int = 0
    plant: str = "pinocchio"
    home: tuple[float, ...] | None = None
    name: str | None = None
    base: str | None = None
    lock: tuple[tuple[str, float | None], ...] = ()
    torque_limit: tuple[float, ...] | None = None
    transmissions: str = "lock"
    refused: str | None = None

    @property
    def label(self) -> str:
        base = self.name or self.robot or Path(self.urdf or "?").stem
        return base if self.variant == "nominal" else f"{base}+{self.variant}"

    def load(self) -> Robot:
        """The controller's nominal model of this arm.

        Raises:
            controller.errors.ImpedanceError: the loader refuses the URDF, the frame or the home.
        """
        if self.robot is not None:
            return load_robot(self.robot)
        if self.urdf is None or self.frame is None:
            raise ValueError("an ArmJob needs robot, or urdf and frame")
        # The loader takes the chain from the root (or ``base``) to the frame, locks the rest
        # and, without ``home``, picks a well-conditioned home (controller.robots.load_urdf).
        return load_urdf(self.urdf, frame=self.frame, base=self.base, home=self.home,
                         name=self.name, transmissions=self.transmissions,
                         lock={j: v for j, v in self.lock if v is not None},
                         lock_joints=[j for j, v in self.lock if v is None],
                         torque_limit="gravity" if self.torque_limit is None
                         else self.torque_limit)


def all_jobs(seed: int = 0) -> list[ArmJob]:
    """``--all``: every arm, plus every variant of the paper's arm (3-DOF and 2-DOF)."""
    jobs = [ArmJob(robot=name, seed=seed) for name in ALL_ARMS]
    jobs += [ArmJob(robot=arm, variant=v, seed=seed) for arm in VARIANT_ARMS for v in VARIANTS
             if v != "nominal"]
    return jobs


