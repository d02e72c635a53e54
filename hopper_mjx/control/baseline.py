"""A classical flight controller (not the paper's): Raibert-style arm torques in the torso's heading frame.

The reference the learned flight policy is measured against (`env.flight_controller="baseline"`). Sign
conventions as in hopper_mjx.control.hybrid; like it, written once for NumPy and JAX (the namespace of its inputs).
"""

from __future__ import annotations

from hopper_mjx.arrays import namespace
from hopper_mjx.config import ControllerConfig
from hopper_mjx.control.hybrid import Array, saturate


def to_heading_frame(xy: Array, yaw: Array) -> Array:
    """World-frame horizontal components (x, y) of a vector, or of a small tilt, in the torso's heading frame."""
    xp = namespace(xy, yaw)
    c, s = xp.cos(yaw), xp.sin(yaw)
    return xp.stack([c * xy[0] + s * xy[1], -s * xy[0] + c * xy[1]])


def baseline_flight_torques(
    leg_angles: Array,
    leg_rates: Array,
    body_velocity: Array,
    cfg: ControllerConfig,
    yaw: Array | float = 0.0,
) -> Array:
    """Classical flight controller: arm torques (T2, T3) that place the leg Raibert-style (N*m).

    The target leg angle leans the toe into the horizontal velocity (kv per m/s) to brake it at the next
    stance; the arm torque's reaction on the torso turns the leg toward that target.
    `leg_angles` = (A_lx, A_ly), `leg_rates` = (W_lx, W_ly), `body_velocity` = (vx, vy, vz), all in world
    axes; `yaw` (rad) is the torso's heading. The arms turn about the torso's own axes, and a hopper on a
    point toe slowly turns about z, so errors are taken in the heading frame: in world axes a robot turned
    by 45 deg would mix its two corrections (measured: after pushes, lanes that had turned 30-50 deg fell).
    """
    tilt, rate = to_heading_frame(leg_angles, yaw), to_heading_frame(leg_rates, yaw)
    velocity = to_heading_frame(body_velocity[:2], yaw)
    target_x = cfg.baseline_kv * velocity[1]  # toe toward +y leans the leg positively about x
    target_y = -cfg.baseline_kv * velocity[0]  # toe toward +x leans the leg negatively about y
    t2 = cfg.baseline_kp * (tilt[1] - target_y) + cfg.baseline_kd * rate[1]
    t3 = cfg.baseline_kp * (tilt[0] - target_x) + cfg.baseline_kd * rate[0]
    return saturate(namespace(t2, t3).stack([t2, t3]), cfg.arm_torque_limit)
