"""Validate the law on any arm, from Python: the design rules and the battery.

``from controller.validation import ArmJob, validate_arm`` runs the battery of
``impedance validate`` on one arm and returns its record (:func:`validate_arm`; it never raises
for a run that fails: :func:`validate_arm_safe` also turns a load failure into a record).

* :mod:`controller.validation.design`: gains, disturbances and the plant derived from the arm
  (:func:`design`, :class:`Setup`, :func:`design_hash`, :func:`task_for`, :func:`plant_for`,
  :func:`friction_band`, :func:`hold_direction`, :func:`singular_configuration`);
* :mod:`controller.validation.posture`: the null-space springs (:func:`posture_stiffening`,
  :func:`null_space_deflection`);
* :mod:`controller.validation.battery`: the closed-loop runs (:func:`closed_loop`, hold and
  force step, track, singular approach), the stability rule, :func:`validate_arm`;
* :mod:`controller.validation.verdict`: the checks on the runs, the causes of a failure and
  the arm's record (:func:`summarise`);
* :mod:`controller.validation.arms`: :class:`ArmJob` (one arm of a sweep), :func:`all_jobs`.

Unlike the control law, this package depends on ``rt``'s simulated plants
(:class:`rt.sim.SimulatedArm`, :class:`rt.mujoco_sim.MujocoArm`).
"""

from controller.validation.arms import ALL_ARMS, VARIANT_ARMS, ArmJob, all_jobs
from controller.validation.battery import (
    MODES,
    Trace,
    approach_singular,
    closed_loop,
    design_record,
    hold_and_force_step,
    summarise,
    track,
    validate_arm,
)
from controller.validation.battery import _safe_validate as validate_arm_safe
from controller.validation.design import (
    CONTROL_DT,
    PHYSICS_DT,
    Setup,
    controller_for,
    design,
    design_hash,
    friction_band,
    hold_direction,
    plant_for,
    plant_friction,
    plant_robot,
    singular_configuration,
    task_for,
)

__all__ = [
    "ALL_ARMS", "CONTROL_DT", "MODES", "PHYSICS_DT", "VARIANT_ARMS", "ArmJob", "Setup", "Trace",
    "all_jobs", "approach_singular", "closed_loop", "controller_for", "design", "design_hash",
    "design_record", "friction_band",
    "hold_and_force_step", "hold_direction", "plant_for", "plant_friction", "plant_robot",
    "singular_configuration", "summarise", "task_for", "track", "validate_arm",
    "validate_arm_safe",
]
