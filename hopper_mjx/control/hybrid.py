"""The paper's hybrid controllers as pure JAX functions of one lane's signals (vmap them over lanes).

Sign conventions (all angles in rad, torques in N*m):
- alpha is the rhombus half-angle (qpos of the `fourlink` hinge); a positive T1 opens it (alpha grows,
  the rhombus and so the leg get shorter).
- d is the spring deformation (qpos of the `spring` slide), negative when compressed.
- A_ly / A_lx are the leg's angles about the world y / x axes; the arm1 / arm2 hinges turn about the
  torso's y / x axes, so an arm torque T pushes the torso, and the leg with it, by -T about that axis.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hopper_mjx.config import ControllerConfig

FLIGHT, LANDING, TAKEOFF = 0, 1, 2
PHASE_NAMES = ("flight", "contact-landing", "contact-takeoff")
ALPHA0 = jnp.pi / 4  # rad


def detect_phase(
    prev_phase: jax.Array, toe_force: jax.Array, spring_rate: jax.Array, cfg: ControllerConfig
) -> jax.Array:
    """Next phase from the toe normal force (N) and the spring rate (m/s), with hysteresis.

    Contact starts above `contact_on_force` and ends below `contact_off_force`, so one chattering
    contact step does not flip the phase. Within a stance the phase goes landing -> take-off once the
    spring extends faster than `extending_rate`, and stays take-off until lift-off (latched).
    """
    was_in_contact = prev_phase != FLIGHT
    in_contact = jnp.where(was_in_contact, toe_force > cfg.contact_off_force, toe_force > cfg.contact_on_force)
    extending = (prev_phase == TAKEOFF) | (spring_rate > cfg.extending_rate)
    return jnp.where(in_contact, jnp.where(extending, TAKEOFF, LANDING), FLIGHT).astype(jnp.int32)


def jump_error(alpha: jax.Array, spring_d: jax.Array, cfg: ControllerConfig) -> jax.Array:
    """Eq. 1: e1 = k1 alpha - k2 (L0 + d), with k1 = 4 k2 L0 / pi (Eq. 2); zero at alpha = pi/4, d = 0."""
    return cfg.k1 * alpha - cfg.k2 * (cfg.leg_free_length + spring_d)


def jump_torque(
    phase: jax.Array,
    alpha: jax.Array,
    alpha_rate: jax.Array,
    spring_d: jax.Array,
    spring_rate: jax.Array,
    cfg: ControllerConfig,
) -> jax.Array:
    """Eq. 3: T1 = -(kp e1 + kd de1/dt) with the landing or the take-off gains; 0 in flight (N*m).

    The minus sign makes a positive gain drive e1 to zero (a positive torque opens alpha, raising e1).
    The optional flight return PD (off by default, a ruling) brings alpha back to pi/4 before touchdown.
    """
    error = jump_error(alpha, spring_d, cfg)
    error_rate = cfg.k1 * alpha_rate - cfg.k2 * spring_rate
    landing = -(cfg.landing_kp * error + cfg.landing_kd * error_rate)
    takeoff = -(cfg.takeoff_kp * (error - cfg.k1 * cfg.takeoff_alpha_offset) + cfg.takeoff_kd * error_rate)
    flight = -(cfg.flight_return_kp * (alpha - ALPHA0) + cfg.flight_return_kd * alpha_rate)
    torque = jnp.select([phase == LANDING, phase == TAKEOFF], [landing, takeoff], flight)
    return saturate(torque, cfg.fourlink_torque_limit)


def landing_is_risky(arm_angle: jax.Array, leg_angle: jax.Array, cfg: ControllerConfig) -> jax.Array:
    """Fig. 7 modes 1 and 3: the arm correction would tilt the leg further from vertical.

    The PD torque -kp*arm_angle pushes the torso by +kp*arm_angle about the same axis, which adds to
    the leg's tilt when arm and leg angles share a sign (ruling for the garbled Eq. 4-5 condition).
    """
    return (arm_angle * leg_angle > 0) & (jnp.abs(leg_angle) > cfg.risky_leg_angle)


def arm_torque(arm_angle: jax.Array, arm_rate: jax.Array, leg_angle: jax.Array, cfg: ControllerConfig) -> jax.Array:
    """Eq. 4-5: stance PD that brings an arm back to horizontal, safe or risky (reduced) gains (N*m).

    `arm_angle` is the arm's angle to the horizontal about its hinge axis (rad), `arm_rate` its rate.
    """
    risky = landing_is_risky(arm_angle, leg_angle, cfg)
    kp = jnp.where(risky, cfg.arm_risky_kp, cfg.arm_safe_kp)
    kd = jnp.where(risky, cfg.arm_risky_kd, cfg.arm_safe_kd)
    return saturate(-(kp * arm_angle + kd * arm_rate), cfg.arm_torque_limit)


def saturate(torque: jax.Array, limit: float) -> jax.Array:
    """Clip a torque to [-limit, limit] N*m."""
    return jnp.clip(torque, -limit, limit)
