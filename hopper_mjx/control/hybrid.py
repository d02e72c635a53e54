"""The paper's hybrid controllers as pure functions of one robot's signals, written once for NumPy and JAX.

Each law runs in the array namespace of its inputs (hopper_mjx.arrays.namespace): jax.numpy inside the
batched env (vmap it over lanes), NumPy on a robot's computer (hopper_mjx.deploy). This module imports no JAX.

Sign conventions (all angles in rad, torques in N*m):
- alpha is the rhombus half-angle (qpos of the `fourlink` hinge); a positive T1 opens it (alpha grows,
  the rhombus and so the leg get shorter).
- d is the spring deformation (qpos of the `spring` slide), negative when compressed.
- A_ly / A_lx are the leg's angles about the world y / x axes; the arm1 / arm2 hinges turn about the
  torso's y / x axes, so an arm torque T pushes the torso, and the leg with it, by -T about that axis.
"""

from __future__ import annotations

import math
from typing import Any

from hopper_mjx.arrays import namespace
from hopper_mjx.config import ControllerConfig

Array = Any  # a numpy.ndarray or a Array (a tracer inside jit)

FLIGHT, LANDING, TAKEOFF = 0, 1, 2
PHASE_NAMES = ("flight", "contact-landing", "contact-takeoff")
ALPHA0 = math.pi / 4  # rad


def detect_phase(prev_phase: Array, toe_force: Array, spring_rate: Array, cfg: ControllerConfig) -> Array:
    """Next phase from the toe normal force (N) and the spring rate (m/s), with hysteresis.

    Contact starts above `contact_on_force` and ends below `contact_off_force`, so one chattering
    contact step does not flip the phase. Within a stance the phase goes landing -> take-off once the
    spring extends faster than `extending_rate`, and stays take-off until lift-off (latched).
    """
    xp = namespace(prev_phase, toe_force, spring_rate)
    was_in_contact = prev_phase != FLIGHT
    in_contact = xp.where(was_in_contact, toe_force > cfg.contact_off_force, toe_force > cfg.contact_on_force)
    extending = (prev_phase == TAKEOFF) | (spring_rate > cfg.extending_rate)
    return xp.astype(xp.where(in_contact, xp.where(extending, TAKEOFF, LANDING), FLIGHT), xp.int32)


def jump_error(alpha: Array, spring_d: Array, cfg: ControllerConfig) -> Array:
    """Eq. 1: e1 = k1 alpha - k2 (L0 + d), with k1 = 4 k2 L0 / pi (Eq. 2); zero at alpha = pi/4, d = 0."""
    return cfg.k1 * alpha - cfg.k2 * (cfg.leg_free_length + spring_d)


def jump_torque(
    phase: Array,
    alpha: Array,
    alpha_rate: Array,
    spring_d: Array,
    spring_rate: Array,
    cfg: ControllerConfig,
) -> Array:
    """Eq. 3: T1 = -(kp e1 + kd de1/dt) with the landing or the take-off gains; 0 in flight (N*m).

    The minus sign makes a positive gain drive e1 to zero (a positive torque opens alpha, raising e1).
    """
    xp = namespace(phase, alpha, alpha_rate, spring_d, spring_rate)
    error = jump_error(alpha, spring_d, cfg)
    error_rate = cfg.k1 * alpha_rate - cfg.k2 * spring_rate
    landing = -(cfg.landing_kp * error + cfg.landing_kd * error_rate)
    takeoff = -(cfg.takeoff_kp * error + cfg.takeoff_kd * error_rate)
    torque = xp.select([phase == LANDING, phase == TAKEOFF], [landing, takeoff], xp.zeros_like(landing))
    return saturate(torque, cfg.fourlink_torque_limit)


def landing_is_risky(arm_angle: Array, leg_angle: Array, cfg: ControllerConfig) -> Array:
    """Fig. 7 modes 1 and 3: the arm correction would tilt the leg further from vertical.

    The PD torque -kp*arm_angle pushes the torso by +kp*arm_angle about the same axis, which adds to
    the leg's tilt when arm and leg angles share a sign (ruling for the garbled Eq. 4-5 condition).
    """
    return (arm_angle * leg_angle > 0) & (abs(leg_angle) > cfg.risky_leg_angle)


def arm_torque(arm_angle: Array, arm_rate: Array, leg_angle: Array, cfg: ControllerConfig) -> Array:
    """Eq. 4-5: stance PD that brings an arm back to horizontal, safe or risky (reduced) gains (N*m).

    `arm_angle` is the arm's angle to the horizontal about its hinge axis (rad), `arm_rate` its rate.
    """
    xp = namespace(arm_angle, arm_rate, leg_angle)
    risky = landing_is_risky(arm_angle, leg_angle, cfg)
    kp = xp.where(risky, cfg.arm_risky_kp, cfg.arm_safe_kp)
    kd = xp.where(risky, cfg.arm_risky_kd, cfg.arm_safe_kd)
    return saturate(-(kp * arm_angle + kd * arm_rate), cfg.arm_torque_limit)


def saturate(torque: Array, limit: float) -> Array:
    """Clip a torque to [-limit, limit] N*m."""
    return namespace(torque).clip(torque, -limit, limit)
