"""What the validation battery runs on: one arm of a sweep (:class:`ArmJob`), the sweeps.

An :class:`ArmJob` is picklable (a name or a URDF path, a frame, a variant, a seed): the
worker of a process pool or a Dask cluster loads the URDF itself.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from controller import Robot, load_robot, load_urdf, robot_names
from controller.validation.design import _non_singular_home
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
    """

    robot: str | None = None
    urdf: str | None = None
    frame: str | None = None
    variant: str = "nominal"
    seed: int = 0

    @property
    def label(self) -> str:
        base = self.robot or Path(self.urdf or "?").stem
        return base if self.variant == "nominal" else f"{base}+{self.variant}"

    def load(self) -> Robot:
        """The controller's nominal model of this arm."""
        if self.robot is not None:
            return load_robot(self.robot)
        if self.urdf is None or self.frame is None:
            raise ValueError("an ArmJob needs robot, or urdf and frame")
        robot = load_urdf(self.urdf, frame=self.frame)
        q_home = _non_singular_home(robot)
        return dataclasses.replace(robot, q_home=q_home)


def all_jobs(seed: int = 0) -> list[ArmJob]:
    """``--all``: every arm, plus every variant of the paper's arm (3-DOF and 2-DOF)."""
    jobs = [ArmJob(robot=name, seed=seed) for name in ALL_ARMS]
    jobs += [ArmJob(robot=arm, variant=v, seed=seed) for arm in VARIANT_ARMS for v in VARIANTS
             if v != "nominal"]
    return jobs


