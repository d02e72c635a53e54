"""The controllers and the disturbances: the paper's hybrid controller (phase detector, jump PD of Eq. 1-3,
stance arm PD of Eq. 4-5), a classical flight controller to measure the learned one against, and the
per-lane pushes, ground drops and tilts. Pure JAX functions of one lane's signals."""

from hopper_mjx.control.baseline import baseline_flight_torques, to_heading_frame
from hopper_mjx.control.hybrid import (
    ALPHA0,
    FLIGHT,
    LANDING,
    PHASE_NAMES,
    TAKEOFF,
    arm_torque,
    detect_phase,
    jump_error,
    jump_torque,
    landing_is_risky,
    saturate,
)

__all__ = [
    "ALPHA0",
    "FLIGHT",
    "LANDING",
    "PHASE_NAMES",
    "TAKEOFF",
    "arm_torque",
    "baseline_flight_torques",
    "detect_phase",
    "jump_error",
    "jump_torque",
    "landing_is_risky",
    "saturate",
    "to_heading_frame",
]
