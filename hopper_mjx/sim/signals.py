"""The robot's measured signals, read from one lane's data, and the paper's 24 observations (Table 1).

Written once for NumPy and JAX (the namespace of the data's arrays): the env reads an mjx.Data or a
c_physics.CData with these, hopper_mjx.deploy a stock mujoco.MjData, as a robot reads its encoders, IMU and
toe force sensor. This module imports no JAX.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from hopper_mjx.arrays import namespace
from hopper_mjx.sim.ground import height_above_ground
from hopper_mjx.sim.model import RobotIds

Array = Any  # a numpy.ndarray or a Array
LaneData = Any  # anything with qpos, qvel and sensordata: mjx.Data, c_physics.CData, mujoco.MjData
OBS_FRAMES = ("world", "heading")  # env.obs_frame
TOE_HEIGHTS = ("world", "ground")  # env.toe_height

# Table 1 of the paper, in its order: (name, unit, meaning).
OBSERVATIONS: tuple[tuple[str, str, str], ...] = (
    ("V_b_x", "m/s", "body velocity, world x"),
    ("V_b_y", "m/s", "body velocity, world y"),
    ("V_b_z", "m/s", "body velocity, world z"),
    ("V_t_x", "m/s", "toe velocity, world x"),
    ("V_t_y", "m/s", "toe velocity, world y"),
    ("V_t_z", "m/s", "toe velocity, world z"),
    ("P_t_z", "m", "toe centre height, world z"),
    ("W_b_z", "rad/s", "body yaw rate, world z"),
    ("A_l_x", "rad", "leg angle about world x"),
    ("A_l_y", "rad", "leg angle about world y"),
    ("W_l_x", "rad/s", "leg angular rate about world x"),
    ("W_l_y", "rad/s", "leg angular rate about world y"),
    ("A_4l", "rad", "four-link half-angle alpha"),
    ("W_4l", "rad/s", "four-link folding rate"),
    ("A_a1_y", "rad", "arm 1 angle about world y (0 = horizontal)"),
    ("A_a2_x", "rad", "arm 2 angle about world x (0 = horizontal)"),
    ("F_n", "N", "toe normal force"),
    ("P_s", "m", "spring deformation d (< 0 compressed)"),
    ("V_s", "m/s", "spring deformation rate"),
    ("T_1", "N*m", "torque of actuator 1 (four-link)"),
    ("T_2", "N*m", "torque of actuator 2 (arm 1)"),
    ("T_3", "N*m", "torque of actuator 3 (arm 2)"),
    ("A_a1", "rad", "arm 1 joint position"),
    ("A_a2", "rad", "arm 2 joint position"),
)
OBS_NAMES: tuple[str, ...] = tuple(name for name, _, _ in OBSERVATIONS)
OBS_UNITS: tuple[str, ...] = tuple(unit for _, unit, _ in OBSERVATIONS)
OBS_DIM = len(OBSERVATIONS)

# What changes sign when the robot is mirrored through the torso's y-z plane (x -> -x) or its x-z plane (y -> -y):
# velocities along the mirrored axis, and angles and rates about the other horizontal axis and about z (rotations
# are axial vectors); the torques are named as observed (T_1 four-link, T_2 arm 1 about y, T_3 arm 2 about x). The
# MJCF is exactly symmetric under the y mirror; under the x mirror only nearly, since the rhombus closes by joint
# equalities with the shank hanging from link 3's side (tests/test_model.py measures both).
MIRROR_FLIPS: dict[str, tuple[str, ...]] = {
    "x": ("V_b_x", "V_t_x", "W_b_z", "A_l_y", "W_l_y", "A_a1_y", "T_2", "A_a1"),
    "y": ("V_b_y", "V_t_y", "W_b_z", "A_l_x", "W_l_x", "A_a2_x", "T_3", "A_a2"),
}


def mirror_signs(names: tuple[str, ...]) -> np.ndarray:
    """(4, len(names)) float32 signs of the named signals under the mirror group: no mirror, x, y, both."""
    flips = {axis: np.array([-1.0 if n in MIRROR_FLIPS[axis] else 1.0 for n in names]) for axis in "xy"}
    return np.stack([np.ones(len(names)), flips["x"], flips["y"], flips["x"] * flips["y"]]).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class Signals:
    """What the controllers and the observation need, for one lane (world frame, SI units)."""

    body_velocity: Array  # (3,) m/s
    toe_velocity: Array  # (3,) m/s
    toe_position: Array  # (3,) m
    body_position: Array  # (3,) m
    yaw_rate: Array  # rad/s
    yaw: Array  # rad: the torso's heading about world z (not in Table 1; the classical baseline uses it)
    leg_angles: Array  # (2,) rad, (about x, about y)
    leg_rates: Array  # (2,) rad/s
    alpha: Array  # rad
    alpha_rate: Array  # rad/s
    arm_world_angles: Array  # (2,) rad: each arm rod's elevation above the horizontal (arm 1 about y, arm 2 about x)
    arm_world_rates: Array  # (2,) rad/s: its rate about its own hinge axis (torso y, torso x)
    arm_joint_angles: Array  # (2,) rad
    toe_force: Array  # N
    spring_d: Array  # m
    spring_rate: Array  # m/s

    def replace(self, **changes: Array) -> Signals:
        """These signals with some fields changed (dataclasses.replace re-runs __init__: ~5 us a call on the
        deploy controller's path, where this is ~0.3 us)."""
        if not changes.keys() <= SIGNAL_FIELDS:
            raise TypeError(f"Signals has no field {sorted(changes.keys() - SIGNAL_FIELDS)[0]!r}")
        new = object.__new__(Signals)
        new.__dict__.update(self.__dict__, **changes)
        return new

    def in_heading_frame(self) -> Signals:
        """The same signals with their horizontal components in the torso's heading frame (x forward, turned
        by yaw about world z): body and toe velocity, leg angles and rates. The arms' angles and rates are
        about their own hinges already. A robot turned about z then reads as one that is not."""
        xp = namespace(self.yaw, self.body_velocity)
        c, s = xp.cos(self.yaw), xp.sin(self.yaw)

        def turn(xy: Array) -> Array:  # world (x, y) components into the heading frame
            return xp.stack([c * xy[0] + s * xy[1], -s * xy[0] + c * xy[1]])

        def turn_tilt(angles: Array) -> Array:  # (about x, about y): their tangents turn like a vector
            return xp.arctan(turn(xp.tan(angles)))

        def turn_horizontal(v: Array) -> Array:  # a 3-vector with its (x, y) turned, z kept
            return xp.concatenate([turn(v[:2]), v[2:]])

        return self.replace(
            body_velocity=turn_horizontal(self.body_velocity),
            toe_velocity=turn_horizontal(self.toe_velocity),
            leg_angles=turn_tilt(self.leg_angles),
            leg_rates=turn(self.leg_rates),
        )


SIGNAL_FIELDS = frozenset(field.name for field in dataclasses.fields(Signals))


def _heading(quat: Array) -> Array:
    """Yaw of a (w, x, y, z) quaternion, rad: where its x axis points in the horizontal plane."""
    w, x, y, z = quat
    return namespace(quat).arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _elevation(direction: Array) -> Array:
    """Angle of a direction above the horizontal plane, rad (negative below it)."""
    xp = namespace(direction)
    return xp.arctan2(direction[2], xp.linalg.norm(direction[:2]))


def read_signals(ids: RobotIds, data: LaneData) -> Signals:
    """Signals of one lane from qpos/qvel and sensordata only, the two things every physics backend returns.

    Joint values are the current qpos/qvel; frame values are sensors of the last step's kinematics (after
    mj_step, MuJoCo's sensordata is the one its forward pass computed before integrating).
    """
    xp = namespace(data.qpos)
    sensordata = data.sensordata
    leg_up = ids.sensor(sensordata, "leg_zaxis", 3)  # shank z axis: from the toe toward the hip
    arm1_rod = ids.sensor(sensordata, "arm1_xaxis", 3)  # arm 1 rod lies along its local x
    arm2_rod = ids.sensor(sensordata, "arm2_yaxis", 3)  # arm 2 rod lies along its local y
    torso_angvel = ids.sensor(sensordata, "torso_angvel", 3)
    leg_angvel = ids.sensor(sensordata, "leg_angvel", 3)
    arm_joint_rates = xp.stack([data.qvel[ids.arm1_dof], data.qvel[ids.arm2_dof]])
    return Signals(
        body_velocity=ids.sensor(sensordata, "torso_linvel", 3),
        toe_velocity=ids.sensor(sensordata, "toe_linvel", 3),
        toe_position=ids.sensor(sensordata, "toe_pos", 3),
        body_position=ids.sensor(sensordata, "torso_pos", 3),
        yaw_rate=torso_angvel[2],
        yaw=_heading(data.qpos[3:7]),  # the free joint `root` comes first: qpos 0-2 position, 3-6 quaternion
        # A rotation by a about +x takes z to (0, -sin a, cos a); by b about +y takes z to (sin b, 0, cos b).
        leg_angles=xp.stack([xp.arctan2(-leg_up[1], leg_up[2]), xp.arctan2(leg_up[0], leg_up[2])]),
        leg_rates=leg_angvel[:2],
        alpha=data.qpos[ids.fourlink_qpos],
        alpha_rate=data.qvel[ids.fourlink_dof],
        # About +y, x goes to (cos, 0, -sin) (the -x end rises); about +x, y goes to (0, cos, sin): so the rod's
        # elevation, whatever the heading (the angle about world y alone reads +-90 deg once the torso has
        # turned 90 deg about z, which sent the stance arm PD to its limits).
        arm_world_angles=xp.stack([_elevation(-arm1_rod), _elevation(arm2_rod)]),
        # The free joint's angular velocity is in the torso frame, whose y and x axes are the arms' hinges.
        arm_world_rates=xp.stack([data.qvel[4], data.qvel[3]]) + arm_joint_rates,
        arm_joint_angles=xp.stack([data.qpos[ids.arm1_qpos], data.qpos[ids.arm2_qpos]]),
        toe_force=ids.sensor(sensordata, "toe_touch", 1)[0],
        spring_d=data.qpos[ids.spring_qpos],
        spring_rate=data.qvel[ids.spring_dof],
    )


def observation(s: Signals, torques: Array) -> Array:
    """The 24 observations of Table 1, in its order, from the signals and the applied torques (T1, T2, T3)."""
    xp = namespace(torques, s.body_velocity)
    return xp.concatenate(
        [
            s.body_velocity,
            s.toe_velocity,
            s.toe_position[2:3],
            xp.reshape(s.yaw_rate, (1,)),
            s.leg_angles,
            s.leg_rates,
            xp.reshape(s.alpha, (1,)),
            xp.reshape(s.alpha_rate, (1,)),
            s.arm_world_angles,
            xp.reshape(s.toe_force, (1,)),
            xp.reshape(s.spring_d, (1,)),
            xp.reshape(s.spring_rate, (1,)),
            torques,
            s.arm_joint_angles,
        ]
    )


def in_obs_frame(s: Signals, obs_frame: str) -> Signals:
    """The signals in env.obs_frame's axes: world axes (Table 1 as printed) or the torso's heading frame."""
    return s.in_heading_frame() if obs_frame == "heading" else s


def policy_observation(
    s: Signals, torques: Array, ground_pos: Array, ground_quat: Array, obs_frame: str, toe_height: str
) -> Array:
    """Table 1's 24 observations as the policy sees them: in `obs_frame`, with the toe's height measured
    from the world's z = 0 or, with toe_height = 'ground', from the ground under the toe (its pose given)."""
    seen = in_obs_frame(s, obs_frame)
    if toe_height == "ground":
        xp = namespace(s.toe_position, ground_pos)
        height = height_above_ground(s.toe_position, ground_pos, ground_quat)
        seen = seen.replace(toe_position=xp.stack([seen.toe_position[0], seen.toe_position[1], height]))
    return observation(seen, torques)


def has_fallen(
    s: Signals, ground_pos: Array, ground_quat: Array, max_leg_tilt: float, min_torso_height: float
) -> Array:
    """The env's termination: the leg tilted past `max_leg_tilt` rad about x or y, or the torso lower than
    `min_torso_height` m above its ground."""
    xp = namespace(s.leg_angles, ground_pos)
    torso_height = height_above_ground(s.body_position, ground_pos, ground_quat)
    return (xp.max(abs(s.leg_angles)) > max_leg_tilt) | (torso_height < min_torso_height)
