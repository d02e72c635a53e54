"""The ground plane a lane's toe meets: the toe's height above it, and its pose after a drop or tilt.

Written once for NumPy and JAX (the namespace of the inputs): the env moves its mocap ground with these, and so
does the stock-MuJoCo run of hopper_mjx.deploy. A `plan` is anything with the attributes of
control.disturbances.Schedule that these read (drop, drop_hop, drop_second_hop, tilt, tilt_axis, tilt_hop).
"""

from __future__ import annotations

from typing import Any

from hopper_mjx.arrays import namespace

NO_HOP = 0  # a hop index of 0 means "never"
Array = Any  # a numpy.ndarray or a jax.Array


def horizontal(angle: Array) -> Array:
    """Unit vector in the x-y plane at `angle` rad from +x."""
    xp = namespace(angle)
    return xp.stack([xp.cos(angle), xp.sin(angle), xp.zeros_like(angle)])


def axis_angle_quat(axis: Array, angle: Array) -> Array:
    """Quaternion (w, x, y, z) of a rotation by `angle` rad about unit `axis`."""
    xp = namespace(axis, angle)
    return xp.concatenate([xp.cos(angle / 2)[None], xp.sin(angle / 2) * axis])


def ground_after_liftoff(
    plan: Any, next_hop: Array, toe_position: Array, ground_pos: Array, ground_quat: Array
) -> tuple[Array, Array]:
    """The ground the toe will meet at touchdown `next_hop`, set while the robot is in the air.

    A drop lowers the ground by `drop`; a tilt turns it about a horizontal axis through the point under the
    toe, so the toe meets the tilted ground at the height it would have met the flat one.
    """
    xp = namespace(next_hop, toe_position, ground_pos, ground_quat, plan.drop)
    drops = (next_hop == plan.drop_hop) | (next_hop == plan.drop_second_hop)
    drops = drops & (next_hop != NO_HOP)
    lowered = ground_pos[2] + xp.where(drops, -plan.drop, 0.0)
    ground_pos = xp.stack([ground_pos[0], ground_pos[1], lowered])
    tilts = (next_hop == plan.tilt_hop) & (next_hop != NO_HOP)
    pivot = xp.stack([toe_position[0], toe_position[1], ground_pos[2]])
    ground_pos = xp.where(tilts, pivot, ground_pos)
    ground_quat = xp.where(tilts, axis_angle_quat(plan.tilt_axis, plan.tilt), ground_quat)
    return ground_pos, ground_quat


def height_above_ground(point: Array, ground_pos: Array, ground_quat: Array) -> Array:
    """Signed distance (m) of `point` above the lane's ground plane."""
    xp = namespace(point, ground_pos, ground_quat)
    w, x, y, z = ground_quat
    normal = xp.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])  # R @ e_z
    return xp.dot(point - ground_pos, normal)
