"""The paper's controllers against hand-computed values (Eq. 1-5), phase detection and saturation."""

from __future__ import annotations

import math

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hopper_mjx import control as ctl
from hopper_mjx.config import ConfigError, ControllerConfig
from hopper_mjx.reward import reward_terms
from hopper_mjx.sim.signals import Signals, _heading

CFG = ControllerConfig()


def test_k1_follows_eq2_and_e1_vanishes_at_rest():
    assert CFG.k1 == pytest.approx(4 * CFG.k2 * CFG.leg_free_length / math.pi)
    assert float(ctl.jump_error(jnp.float32(math.pi / 4), jnp.float32(0.0), CFG)) == pytest.approx(0.0, abs=1e-6)
    # By hand: alpha = 0.7, d = -0.05 m, k2 = 1/0.3, L0 = 0.3 -> e1 = 4/pi*0.7 - (0.3 - 0.05)/0.3
    expected = 4 / math.pi * 0.7 - 0.25 / 0.3
    assert float(ctl.jump_error(jnp.float32(0.7), jnp.float32(-0.05), CFG)) == pytest.approx(expected, rel=1e-5)


def test_jump_gains_switch_at_the_phase_boundaries():
    cfg = ControllerConfig(landing_kp=2.0, landing_kd=0.1, takeoff_kp=7.0, takeoff_kd=0.3, fourlink_torque_limit=100.0)
    alpha, alpha_rate, d, d_rate = 0.7, 0.5, -0.05, 0.2
    e1 = cfg.k1 * alpha - cfg.k2 * (cfg.leg_free_length + d)
    e1_rate = cfg.k1 * alpha_rate - cfg.k2 * d_rate
    args = (jnp.float32(alpha), jnp.float32(alpha_rate), jnp.float32(d), jnp.float32(d_rate), cfg)
    assert float(ctl.jump_torque(jnp.int32(ctl.LANDING), *args)) == pytest.approx(-(2.0 * e1 + 0.1 * e1_rate), rel=1e-5)
    assert float(ctl.jump_torque(jnp.int32(ctl.TAKEOFF), *args)) == pytest.approx(-(7.0 * e1 + 0.3 * e1_rate), rel=1e-5)
    assert float(ctl.jump_torque(jnp.int32(ctl.FLIGHT), *args)) == 0.0  # T1 = 0 in flight (paper)


def test_phase_detector_has_hysteresis_and_latches_takeoff():
    cfg = ControllerConfig(contact_on_force=1.0, contact_off_force=0.2)  # N
    phase = lambda prev, force, rate: int(ctl.detect_phase(jnp.int32(prev), jnp.float32(force), jnp.float32(rate), cfg))  # noqa: E731
    assert phase(ctl.FLIGHT, 0.5, -1.0) == ctl.FLIGHT  # below the on threshold: still flying
    assert phase(ctl.FLIGHT, 5.0, -1.0) == ctl.LANDING  # touchdown, spring compressing
    assert phase(ctl.LANDING, 0.5, -1.0) == ctl.LANDING  # above the off threshold: one weak step does not end contact
    assert phase(ctl.LANDING, 30.0, -0.001) == ctl.LANDING  # near maximum compression
    assert phase(ctl.LANDING, 30.0, 0.5) == ctl.TAKEOFF  # extending: after maximum compression
    assert phase(ctl.TAKEOFF, 30.0, -0.5) == ctl.TAKEOFF  # latched until lift-off
    assert phase(ctl.TAKEOFF, 0.1, 0.5) == ctl.FLIGHT  # lift-off


def test_arm_pd_safe_and_risky_gains():
    cfg = ControllerConfig(arm_safe_kp=2.0, arm_safe_kd=0.1, arm_risky_kp=0.5, arm_risky_kd=0.02, risky_leg_angle=0.01)
    # Arm above horizontal (+0.2 rad), leg leaning the other way: the correction helps -> safe gains.
    safe = ctl.arm_torque(jnp.float32(0.2), jnp.float32(0.3), jnp.float32(-0.1), cfg)
    assert float(safe) == pytest.approx(-(2.0 * 0.2 + 0.1 * 0.3), rel=1e-5)
    # Same arm, leg leaning the same way: the reaction would tilt the leg further (Fig. 7 modes 1, 3) -> risky.
    risky = ctl.arm_torque(jnp.float32(0.2), jnp.float32(0.3), jnp.float32(0.1), cfg)
    assert float(risky) == pytest.approx(-(0.5 * 0.2 + 0.02 * 0.3), rel=1e-5)
    assert bool(ctl.landing_is_risky(jnp.float32(0.2), jnp.float32(0.1), cfg))
    assert not bool(ctl.landing_is_risky(jnp.float32(0.2), jnp.float32(0.005), cfg))  # inside the dead band


def test_every_torque_saturates():
    cfg = ControllerConfig(landing_kp=1e4, arm_safe_kp=1e4, baseline_kp=1e4)
    t1 = ctl.jump_torque(
        jnp.int32(ctl.LANDING), jnp.float32(1.0), jnp.float32(0), jnp.float32(-0.1), jnp.float32(0), cfg
    )
    assert float(t1) == -cfg.fourlink_torque_limit
    assert float(ctl.arm_torque(jnp.float32(-1.0), jnp.float32(0), jnp.float32(0), cfg)) == cfg.arm_torque_limit
    flight = ctl.baseline_flight_torques(jnp.array([0.3, -0.3]), jnp.zeros(2), jnp.zeros(3), cfg)
    assert jnp.allclose(flight, jnp.array([-1.0, 1.0]) * cfg.arm_torque_limit)


def test_baseline_turns_the_leg_back_to_vertical():
    # Leg tilted +0.1 rad about y: T2 > 0, whose reaction -T2 on the torso turns the leg back.
    t2, t3 = ctl.baseline_flight_torques(jnp.array([0.0, 0.1]), jnp.zeros(2), jnp.zeros(3), CFG)
    assert float(t2) > 0 and float(t3) == 0.0
    # Moving in +x, the toe is placed ahead: target leg angle about y is negative, so upright gives T2 > 0.
    speed = 0.5 / (CFG.baseline_kp * CFG.baseline_kv)  # m/s: half the torque limit, below saturation
    t2, _ = ctl.baseline_flight_torques(jnp.zeros(2), jnp.zeros(2), jnp.array([speed, 0, 0]), CFG)
    assert float(t2) == pytest.approx(CFG.baseline_kp * CFG.baseline_kv * speed, rel=1e-5)


def test_bad_controller_config():
    with pytest.raises(ConfigError, match="contact_on_force"):
        ControllerConfig(contact_on_force=0.1, contact_off_force=0.5)
    with pytest.raises(ConfigError, match="arm_torque_limit"):
        ControllerConfig(arm_torque_limit=0.0)


def _signals(leg=(0.06, -0.3), arm_joints=(0.5, -3.0), arm_world=(0.1, -0.2)) -> Signals:
    z3, z = jnp.zeros(3), jnp.float32(0.0)
    return Signals(
        body_velocity=z3,
        toe_velocity=z3,
        toe_position=z3,
        body_position=z3,
        yaw_rate=z,
        yaw=z,
        leg_angles=jnp.asarray(leg, jnp.float32),
        leg_rates=jnp.zeros(2),
        alpha=z,
        alpha_rate=z,
        arm_world_angles=jnp.asarray(arm_world, jnp.float32),
        arm_world_rates=jnp.zeros(2),
        arm_joint_angles=jnp.asarray(arm_joints, jnp.float32),
        toe_force=z,
        spring_d=z,
        spring_rate=z,
    )


def test_reward_terms_by_hand():
    torques = jnp.asarray([2.0, 0.5, -3.0])  # T1, T2, T3 in N*m; |T3| beyond the 1 N*m limit saturates its term
    balance = reward_terms(_signals(), torques, 10.0, 16.0, "balance", 0.0, 0.6, 1.0)
    expected = {
        "leg_x": -0.2 * 0.06 / 0.6,
        "leg_y": -0.2 * 0.3 / 0.6,
        "arm1_joint": -0.1 * 0.5 / (np.pi / 2),
        "arm2_joint": -0.1,  # |3.0| > pi/2: clipped at the bound
        "toe_force": 0.0,
        "torque2": -0.1 * 0.5,
        "torque3": -0.1,
        "arm1_level": 0.0,
        "arm2_level": 0.0,
        "alive": 1.0,
    }
    for name, value in expected.items():
        np.testing.assert_allclose(float(balance[name]), value, rtol=1e-5, atol=1e-7, err_msg=name)
    worst = reward_terms(_signals(leg=(0.6, 0.6), arm_joints=(2, 2)), jnp.asarray([0, 1, 1.0]), 0, 16, "balance")
    np.testing.assert_allclose(float(sum(worst.values())), 0.2, rtol=1e-6)  # a living step is never worth less

    moving = _signals(leg=(0.05, -0.3), arm_joints=(0.3, -3.0)).replace(
        body_velocity=jnp.asarray([0.3, -0.4, 2.0]), yaw_rate=jnp.float32(-0.5)
    )
    steady = reward_terms(moving, torques, 10.0, 16.0, "steady", 0.0, 0.6, 1.0)
    expected = {
        "leg_x": -0.15 * (0.05 / 0.1) ** 2,
        "leg_y": -0.15,  # 0.3 rad > 0.1: saturated
        "arm1_joint": -0.1 * (0.3 / 0.6) ** 2,
        "arm2_joint": -0.1,
        "speed": -0.2 * (0.5 / 0.5) ** 2,  # |(0.3, -0.4)| = 0.5 m/s; the vertical 2 m/s is hopping, not drift
        "hop_speed": 0.0,  # env.hop_speed_weight 0: off
        "spin": -0.05 * 0.5**2,
        "torque2": -0.025 * 0.5,
        "torque3": -0.025,
        "toe_force": 0.0,
        "arm1_level": 0.0,
        "arm2_level": 0.0,
        "alive": 1.0,
    }
    assert set(steady) == set(expected)
    for name, value in expected.items():
        np.testing.assert_allclose(float(steady[name]), value, rtol=1e-5, atol=1e-7, err_msg=name)
    worst = moving.replace(leg_angles=jnp.asarray([1.0, 1.0]), arm_joint_angles=jnp.asarray([2.0, 2.0]))
    worst = worst.replace(yaw_rate=jnp.float32(9.0))
    worst_terms = reward_terms(worst, jnp.asarray([0, 1, 1.0]), 0, 16, "steady")
    np.testing.assert_allclose(float(sum(worst_terms.values())), 0.2, rtol=1e-5)  # a living step is worth >= 0.2
    wide = reward_terms(moving, torques, 10.0, 16.0, "steady", arm_travel_scale=1.5)  # env.arm_travel_scale
    np.testing.assert_allclose(float(wide["arm1_joint"]), -0.1 * (0.3 / 1.5) ** 2, rtol=1e-5)
    np.testing.assert_allclose(float(wide["arm2_joint"]), -0.1, rtol=1e-5)  # 3 rad is past 1.5: saturated
    slow = moving.replace(body_velocity=jnp.asarray([0.06, -0.08, 2.0]))  # 0.1 m/s horizontal
    flight = reward_terms(slow, torques, 10.0, 16.0, "steady", in_flight=True, hop_speed_weight=0.15)
    stance = reward_terms(slow, torques, 10.0, 16.0, "steady", in_flight=False, hop_speed_weight=0.15)
    np.testing.assert_allclose(float(flight["hop_speed"]), -0.15 * 0.1 / 0.2, rtol=1e-5)  # linear up to 0.2 m/s
    assert float(stance["hop_speed"]) == 0.0  # stance's swing of the speed is how a hop brakes: not charged
    fast = reward_terms(worst, torques, 10.0, 16.0, "steady", in_flight=True, hop_speed_weight=0.19)
    assert float(fast["hop_speed"]) == pytest.approx(-0.19)  # 0.5 m/s > 0.2: saturated
    assert float(sum(fast.values())) > 0.0  # with env.hop_speed_weight < 0.2, still worth more than a fall

    fixed = reward_terms(_signals(), torques, 10.0, 16.0, "paper_fixed")
    paper = reward_terms(_signals(), torques, 10.0, 16.0, "paper")
    np.testing.assert_allclose(float(fixed["toe_force"]), 0.3 * 10.0 / 16.0, rtol=1e-6)  # Fn in body weights
    np.testing.assert_allclose(float(paper["toe_force"]), 0.3 * 10.0, rtol=1e-6)  # Fn in N, as printed
    np.testing.assert_allclose(float(fixed["arm1_level"]), -8 * 0.1, rtol=1e-6)
    np.testing.assert_allclose(float(paper["arm2_level"]), 8 * 0.2, rtol=1e-6)
    np.testing.assert_allclose(float(paper["torque3"]), 0.35 - 5 * 3.0, rtol=1e-6)
    np.testing.assert_allclose(float(paper["leg_y"]), 0.6 - 0.3, rtol=1e-6)


def test_baseline_works_in_the_heading_frame():
    # Turned by 90 deg, the torso's x axis is world +y: a world tilt (0.1 about x) is -0.1 about its own y.
    turned = ctl.baseline_flight_torques(jnp.array([0.1, 0.0]), jnp.zeros(2), jnp.zeros(3), CFG, jnp.pi / 2)
    straight = ctl.baseline_flight_torques(jnp.array([0.0, -0.1]), jnp.zeros(2), jnp.zeros(3), CFG, 0.0)
    np.testing.assert_allclose(np.asarray(turned), np.asarray(straight), atol=1e-6)
    # Moving along world +y when turned by 90 deg is moving along the torso's own +x.
    speed = 0.5 / (CFG.baseline_kp * CFG.baseline_kv)
    turned = ctl.baseline_flight_torques(jnp.zeros(2), jnp.zeros(2), jnp.array([0.0, speed, 0]), CFG, jnp.pi / 2)
    straight = ctl.baseline_flight_torques(jnp.zeros(2), jnp.zeros(2), jnp.array([speed, 0.0, 0]), CFG, 0.0)
    np.testing.assert_allclose(np.asarray(turned), np.asarray(straight), atol=1e-6)


def test_heading_of_a_turned_and_tilted_torso():
    """Signals.yaw: where the torso's x axis points in the horizontal plane, checked against MuJoCo's rotation."""
    yaw, tilt = 0.7, np.array([np.cos(0.1), np.sin(0.1) * 0.6, np.sin(0.1) * 0.8, 0.0])  # 0.2 rad about (.6,.8,0)
    turn = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    quat = np.zeros(4)
    mujoco.mju_mulQuat(quat, turn, tilt)
    matrix = np.zeros(9)
    mujoco.mju_quat2Mat(matrix, quat)
    x_axis = matrix.reshape(3, 3)[:, 0]
    assert float(_heading(jnp.asarray(quat))) == pytest.approx(np.arctan2(x_axis[1], x_axis[0]), abs=1e-5)
    assert float(_heading(jnp.asarray(turn))) == pytest.approx(yaw, abs=1e-6)
