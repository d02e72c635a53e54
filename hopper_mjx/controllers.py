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


def to_heading_frame(xy: jax.Array, yaw: jax.Array) -> jax.Array:
    """World-frame horizontal components (x, y) of a vector, or of a small tilt, in the torso's heading frame."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * xy[0] + s * xy[1], -s * xy[0] + c * xy[1]])


def baseline_flight_torques(
    leg_angles: jax.Array,
    leg_rates: jax.Array,
    body_velocity: jax.Array,
    cfg: ControllerConfig,
    yaw: jax.Array | float = 0.0,
) -> jax.Array:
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
    return saturate(jnp.stack([t2, t3]), cfg.arm_torque_limit)


def saturate(torque: jax.Array, limit: float) -> jax.Array:
    """Clip a torque to [-limit, limit] N*m."""
    return jnp.clip(torque, -limit, limit)
