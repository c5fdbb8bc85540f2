"""Torque-based impedance control stabilised by a PID endpoint-motion compensator, on Pinocchio.

Example::

    from controller import (load_robot, TaskSpace, TargetImpedance, CompensatorGains,
                            ImpedanceController)

    robot = load_robot("artra2")                       # the paper's arm, vertical plane
    imp = TargetImpedance.from_frequency(inertia=[1.2, 2.0], frequency_hz=[1.2, 1.0],
                                         damping_ratio=[0.2, 0.4])
    ctrl = ImpedanceController(robot, TaskSpace.position("xz"), imp,
                               CompensatorGains.design(imp, frequency_hz=2.0, damping_ratio=0.7),
                               mode="pid")
    ctrl.reset(q, v)
    tau = ctrl.update(q, v, wrench, dt)                # every cycle
"""

from controller.errors import (
    ConfigError,
    FrameNotFoundError,
    ImpedanceError,
    InvalidGainError,
    InvalidStateError,
    RobotNotFoundError,
    UrdfError,
)
from controller.gains import MODES, CompensatorGains, TargetImpedance
from controller.law import ImpedanceController
from controller.robots import (
    ARMS,
    Robot,
    example_robot_data_dir,
    load_robot,
    load_urdf,
    robot_names,
)
from controller.task import TaskSpace

__all__ = [
    "ARMS",
    "MODES",
    "CompensatorGains",
    "ConfigError",
    "FrameNotFoundError",
    "ImpedanceController",
    "ImpedanceError",
    "InvalidGainError",
    "InvalidStateError",
    "Robot",
    "RobotNotFoundError",
    "TargetImpedance",
    "TaskSpace",
    "UrdfError",
    "example_robot_data_dir",
    "load_robot",
    "load_urdf",
    "robot_names",
]
