"""The hybrid controller of one physics step, composed from the laws: phase, T1 (jump PD), T2 and T3.

What the env's step runs in every physics substep and hopper_mjx.deploy runs on one robot: the phase detector,
the jump PD (Eq. 1-3) plus the learned thrust where the config has one, and the arm torques, the flight
controller's in flight and the stance PD's (Eq. 4-5) in contact. Written once for NumPy and JAX (the namespace
of the signals); the config's switches are Python, so each config compiles to one graph.
"""

from __future__ import annotations

from hopper_mjx.arrays import namespace
from hopper_mjx.config import Config
from hopper_mjx.control.baseline import baseline_flight_torques
from hopper_mjx.control.hybrid import FLIGHT, Array, arm_torque, detect_phase, jump_torque, saturate
from hopper_mjx.sim.signals import Signals, in_obs_frame


def action_torques(cfg: Config, action: Array) -> tuple[Array, Array | float]:
    """The policy's action in [-1, 1] as torques: (T2, T3) N*m for the flight controller, and the thrust added
    to T1 (N*m, 0.0 without env.thrust_correction). Clipped as the env clips it."""
    xp = namespace(action)
    limit = cfg.controller.arm_torque_limit
    unit = xp.clip(action, -1.0, 1.0)
    thrust = unit[2] * cfg.env.thrust_correction if cfg.env.action_dim == 3 else 0.0  # N*m added to T1
    return xp.clip(unit[:2] * cfg.env.action_scale, -limit, limit), thrust


def arm_torques(cfg: Config, s: Signals, seen: Signals, action: Array, phase: Array) -> Array:
    """(T2, T3): the flight controller's in flight, the stance PD's in contact (N*m).

    `s` is in world axes (the baseline turns it into the heading frame itself); `seen` in env.obs_frame,
    the frame the policy observes and the stance PD's risky-landing test reads its leg angles in."""
    ccfg, ecfg = cfg.controller, cfg.env
    xp = namespace(s.leg_angles, action)
    if ecfg.flight_controller == "none":
        flight = xp.zeros(2, dtype=s.leg_angles.dtype)
    elif ecfg.flight_controller == "policy":
        flight = action
    else:  # 'baseline'
        flight = baseline_flight_torques(s.leg_angles, s.leg_rates, s.body_velocity, ccfg, s.yaw)
    # arm 1 turns about y (pairs with the leg angle about y), arm 2 about x.
    stance = arm_torque(seen.arm_world_angles, seen.arm_world_rates, seen.leg_angles[::-1], ccfg)
    return xp.where(phase == FLIGHT, flight, stance)


def hybrid_torques(
    cfg: Config, s: Signals, phase: Array, action: Array, thrust: Array | float = 0.0
) -> tuple[Array, Array, Array, Array]:
    """One physics step of the hybrid controller: (new phase, touchdown, lift-off, torques (T1, T2, T3) N*m).

    `s` are this step's signals in world axes, `phase` the last step's, `action` the arm torques the flight
    controller was given (N*m, held over the control step), `thrust` the learned addition to T1 (N*m)."""
    ccfg = cfg.controller
    xp = namespace(s.alpha, phase, action)
    new_phase = detect_phase(phase, s.toe_force, s.spring_rate, ccfg)
    touchdown = (phase == FLIGHT) & (new_phase != FLIGHT)
    liftoff = (phase != FLIGHT) & (new_phase == FLIGHT)
    t1 = jump_torque(new_phase, s.alpha, s.alpha_rate, s.spring_d, s.spring_rate, ccfg)
    if cfg.env.flight_controller == "policy" and cfg.env.action_dim == 3:  # two actions compile as they did before
        t1 = saturate(t1 + thrust, ccfg.fourlink_torque_limit)
    arms = arm_torques(cfg, s, in_obs_frame(s, cfg.env.obs_frame), action, new_phase)
    torques = xp.concatenate([xp.reshape(t1, (1,)), arms]) * (0.0 if cfg.env.actuators_off else 1.0)
    return new_phase, touchdown, liftoff, torques
