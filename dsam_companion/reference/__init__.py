"""Reference generation: the thesis's end-effector trajectories and their inverse kinematics to
full-state references (base position/attitude, joints, rates, accelerations, rotor speeds)."""

from .inverse import NX, ReferenceTable, ReferenceWindow, attitude_from_thrust, build_reference, rot_to_quat
from .trajectories import (
    EETarget,
    Trajectory,
    blackboard_line,
    eight,
    fixed_end_effector,
    hover,
    min_jerk,
    surface_writing,
    warped_time,
)

__all__ = [
    "NX",
    "EETarget",
    "ReferenceTable",
    "ReferenceWindow",
    "Trajectory",
    "attitude_from_thrust",
    "blackboard_line",
    "build_reference",
    "eight",
    "fixed_end_effector",
    "hover",
    "min_jerk",
    "rot_to_quat",
    "surface_writing",
    "warped_time",
]
