"""The reward: every term of Eq. 6 (as printed, and fixed) or of the bounded variants, each a small function
of one lane's signals, logged on its own as `reward/<term>`; and how the terms make one step's reward."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hopper_mjx.config import STATIONARY_REWARDS
from hopper_mjx.sim.signals import Signals

REWARD_TERMS = (
    "leg_x",
    "leg_y",
    "arm1_joint",
    "arm2_joint",
    "toe_force",
    "torque2",
    "torque3",
    "arm1_level",
    "arm2_level",
    "speed",
    "hop_speed",
    "spin",
    "alive",
)


def reward_terms(
    s: Signals,
    torques: jax.Array,
    mean_toe_force: jax.Array,
    body_weight: float,
    variant: str,
    alive_bonus: float = 0.0,
    max_leg_tilt: float = 0.6,
    torque_limit: float = 1.0,
    arm_travel_scale: float | None = None,
    in_flight: jax.Array | bool = False,
    hop_speed_weight: float = 0.0,
) -> dict:
    """The bracketed terms of Eq. 6 ('paper', 'paper_fixed'), or the bounded 'balance' / 'steady' terms, each on
    its own.

    'balance' keeps every living step worth between 0.2 and 1 (alive 1, leg tilt up to -0.2 per axis,
    arm joint angle and arm torque up to -0.1 each), so surviving always beats falling; the paper's terms
    can turn a living step negative once the arms swing, which teaches a learner to fall early.
    'steady' (weights in STEADY) also charges what drifts before a fall, quadratically near zero: the
    horizontal speed, the arms' travel toward their stops and the yaw rate, and the leg's tilt in degrees
    rather than as a fraction of the fall limit. With `hop_speed_weight` it charges each flight's horizontal
    speed too, linearly up to HOP_SPEED_SCALE: in the air that speed is constant and is the hop's drift, which
    the instantaneous charge, dominated by each stance's swing, barely sees (docs/learning.md, finding 12).
    """
    zero = jnp.float32(0.0)
    if variant == "steady":
        speed = jnp.linalg.norm(s.body_velocity[:2])  # m/s, horizontal
        arm_scale = STEADY["arm"][1] if arm_travel_scale is None else arm_travel_scale  # rad (env.arm_travel_scale)
        return {
            "leg_x": -STEADY["leg"][0] * _bowl(s.leg_angles[0], STEADY["leg"][1]),
            "leg_y": -STEADY["leg"][0] * _bowl(s.leg_angles[1], STEADY["leg"][1]),
            "arm1_joint": -STEADY["arm"][0] * _bowl(s.arm_joint_angles[0], arm_scale),
            "arm2_joint": -STEADY["arm"][0] * _bowl(s.arm_joint_angles[1], arm_scale),
            "toe_force": zero,
            "torque2": -STEADY["torque"][0] * jnp.minimum(jnp.abs(torques[1]) / torque_limit, 1.0),
            "torque3": -STEADY["torque"][0] * jnp.minimum(jnp.abs(torques[2]) / torque_limit, 1.0),
            "arm1_level": zero,
            "arm2_level": zero,
            "speed": -STEADY["speed"][0] * _bowl(speed, STEADY["speed"][1]),
            "hop_speed": jnp.where(in_flight, -hop_speed_weight * jnp.minimum(speed / HOP_SPEED_SCALE, 1.0), zero),
            "spin": -STEADY["spin"][0] * _bowl(s.yaw_rate, STEADY["spin"][1]),
            "alive": jnp.float32(1.0 + alive_bonus),
        }
    if variant == "balance":
        return {
            "leg_x": -0.2 * jnp.minimum(jnp.abs(s.leg_angles[0]) / max_leg_tilt, 1.0),
            "leg_y": -0.2 * jnp.minimum(jnp.abs(s.leg_angles[1]) / max_leg_tilt, 1.0),
            "arm1_joint": -0.1 * jnp.minimum(jnp.abs(s.arm_joint_angles[0]) / (jnp.pi / 2), 1.0),
            "arm2_joint": -0.1 * jnp.minimum(jnp.abs(s.arm_joint_angles[1]) / (jnp.pi / 2), 1.0),
            "toe_force": zero,
            "torque2": -0.1 * jnp.minimum(jnp.abs(torques[1]) / torque_limit, 1.0),
            "torque3": -0.1 * jnp.minimum(jnp.abs(torques[2]) / torque_limit, 1.0),
            "arm1_level": zero,
            "arm2_level": zero,
            "speed": zero,
            "hop_speed": zero,
            "spin": zero,
            "alive": jnp.float32(1.0 + alive_bonus),
        }
    level_sign = 8.0 if variant == "paper" else -8.0  # printed +8|.| contradicts "keep the hands horizontal"
    force = mean_toe_force if variant == "paper" else mean_toe_force / body_weight
    return {
        "leg_x": 0.6 - jnp.abs(s.leg_angles[0]),
        "leg_y": 0.6 - jnp.abs(s.leg_angles[1]),
        "arm1_joint": -jnp.abs(s.arm_joint_angles[0]),
        "arm2_joint": -jnp.abs(s.arm_joint_angles[1]),
        "toe_force": 0.3 * force,
        "torque2": 0.35 - 5.0 * jnp.abs(torques[1]),
        "torque3": 0.35 - 5.0 * jnp.abs(torques[2]),
        "arm1_level": level_sign * jnp.abs(s.arm_world_angles[0]),
        "arm2_level": level_sign * jnp.abs(s.arm_world_angles[1]),
        "speed": zero,
        "spin": zero,
        "alive": jnp.float32(alive_bonus),
    }


# 'steady': (weight, scale) of each penalty, charged as weight * min((value / scale)^2, 1). The weights sum to
# 0.8, so a living step is worth 0.2-1 and surviving always beats falling.
STEADY = {
    "leg": (0.15, 0.1),  # per axis; rad: the leg 6 deg from vertical costs the full 0.15
    "arm": (0.1, 0.6),  # per arm joint; rad: the arms' travel is a budget (stops at +-1.57); env.arm_travel_scale
    "speed": (0.2, 0.5),  # horizontal body speed, m/s: hopping in place, not drifting away
    "spin": (0.05, 1.0),  # yaw rate, rad/s: the arms act about the torso's axes, which turn with it
    "torque": (0.025, 1.0),  # per arm motor, charged linearly in |T| / limit
}


HOP_SPEED_SCALE = 0.2  # m/s: a flight this fast (8 m in 40 s) costs the full env.hop_speed_weight


def _bowl(value: jax.Array, scale: float) -> jax.Array:
    """min((value / scale)^2, 1): quadratic near zero, saturating at one scale."""
    return jnp.minimum(jnp.square(value / scale), 1.0)


def step_reward(terms: dict, variant: str, episode_time: jax.Array, control_dt: float) -> jax.Array:
    """One control step's reward from its terms: their sum for the stationary variants, Eq. 6's
    r = 60 t [sum] Ts otherwise (t the time into the episode, s, which the policy does not observe)."""
    total = sum(terms.values())
    return total if variant in STATIONARY_REWARDS else 60.0 * episode_time * total * control_dt
