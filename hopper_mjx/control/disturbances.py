"""Per-lane disturbance schedules: a push on the upper body, ground height changes and a ground tilt.

The ranges travel as arrays (`DisturbanceRanges`) inside the environment state, not as Python
constants baked into the compiled step, so changing them never retraces. Each episode draws one
`Schedule` per lane at reset; the step reads it to set `xfrc_applied` and the lane's mocap ground.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from hopper_mjx.config import ConfigError, DisturbanceConfig
from hopper_mjx.control.push import push_at  # noqa: F401 -- the schedule's laws, shared with hopper_mjx.deploy
from hopper_mjx.sim.ground import (  # noqa: F401
    NO_HOP,
    axis_angle_quat,
    ground_after_liftoff,
    height_above_ground,
    horizontal,
)


@struct.dataclass
class DisturbanceRanges:
    """DisturbanceConfig as float32 arrays (scalars), so they are data of the jitted step."""

    push_prob: jax.Array
    push_force: jax.Array  # (2,) N, min and max
    push_duration: jax.Array  # s
    push_time: jax.Array  # (2,) s
    push_direction: jax.Array  # (2,) rad
    drop_prob: jax.Array
    drop: jax.Array  # (2,) m
    drop_hop: jax.Array  # (2,) touchdown index
    drop_second_hop: jax.Array  # touchdown index of a repeat of the same drop, 0 = none
    tilt_prob: jax.Array
    tilt: jax.Array  # (2,) rad
    tilt_axis: jax.Array  # (2,) rad
    tilt_hop: jax.Array  # (2,)


def ranges_from_config(cfg: DisturbanceConfig) -> DisturbanceRanges:
    """Convert the (validated) config ranges to arrays."""
    f = lambda *v: jnp.asarray(v if len(v) > 1 else v[0], jnp.float32)  # noqa: E731
    return DisturbanceRanges(
        push_prob=f(cfg.push_prob),
        push_force=f(cfg.push_force_min, cfg.push_force_max),
        push_duration=f(cfg.push_duration),
        push_time=f(cfg.push_time_min, cfg.push_time_max),
        push_direction=jnp.deg2rad(f(cfg.push_direction_min_deg, cfg.push_direction_max_deg)),
        drop_prob=f(cfg.drop_prob),
        drop=f(cfg.drop_min, cfg.drop_max),
        drop_hop=f(cfg.drop_hop_min, cfg.drop_hop_max),
        drop_second_hop=f(cfg.drop_second_hop),
        tilt_prob=f(cfg.tilt_prob),
        tilt=jnp.deg2rad(f(cfg.tilt_min_deg, cfg.tilt_max_deg)),
        tilt_axis=jnp.deg2rad(f(cfg.tilt_axis_min_deg, cfg.tilt_axis_max_deg)),
        tilt_hop=f(cfg.tilt_hop_min, cfg.tilt_hop_max),
    )


@struct.dataclass
class Schedule:
    """One lane's disturbances for one episode."""

    push_force: jax.Array  # (3,) N, horizontal; zero for no push
    push_start: jax.Array  # s into the episode
    push_duration: jax.Array  # s
    drop: jax.Array  # m the ground is lowered (negative raises it)
    drop_hop: jax.Array  # int32 touchdown whose ground is lowered, 0 = none
    drop_second_hop: jax.Array  # int32 touchdown where the same drop repeats, 0 = none
    tilt: jax.Array  # rad
    tilt_axis: jax.Array  # (3,) unit horizontal axis
    tilt_hop: jax.Array  # int32 touchdown whose ground is tilted, 0 = none


def _uniform(key: jax.Array, bounds: jax.Array) -> jax.Array:
    return jax.random.uniform(key, (), minval=bounds[0], maxval=bounds[1])


def _hop(key: jax.Array, bounds: jax.Array) -> jax.Array:
    return jnp.floor(jax.random.uniform(key, (), minval=bounds[0], maxval=bounds[1] + 1.0 - 1e-6)).astype(jnp.int32)


def sample_schedule(key: jax.Array, ranges: DisturbanceRanges, timestep: float) -> Schedule:
    """Draw one lane's schedule. Push start times and delays are rounded to the physics grid so F*duration is exact."""
    keys = jax.random.split(key, 11)
    has_push = jax.random.uniform(keys[0]) < ranges.push_prob
    has_drop = jax.random.uniform(keys[1]) < ranges.drop_prob
    has_tilt = jax.random.uniform(keys[2]) < ranges.tilt_prob
    heading = _uniform(keys[4], ranges.push_direction)
    force = _uniform(keys[3], ranges.push_force) * horizontal(heading)
    on_grid = lambda seconds: jnp.round(seconds / timestep) * timestep  # noqa: E731
    drop_hop = jnp.where(has_drop, _hop(keys[7], ranges.drop_hop), NO_HOP)
    return Schedule(
        push_force=jnp.where(has_push, force, 0.0),
        push_start=on_grid(_uniform(keys[5], ranges.push_time)),
        push_duration=ranges.push_duration,
        drop=jnp.where(has_drop, _uniform(keys[6], ranges.drop), 0.0),
        drop_hop=drop_hop,
        drop_second_hop=jnp.where(has_drop, ranges.drop_second_hop.astype(jnp.int32), NO_HOP),
        tilt=jnp.where(has_tilt, _uniform(keys[8], ranges.tilt), 0.0),
        tilt_axis=horizontal(_uniform(keys[9], ranges.tilt_axis)),
        tilt_hop=jnp.where(has_tilt, _hop(keys[10], ranges.tilt_hop), NO_HOP),
    )


def fixed_schedule(
    lanes: int,
    *,
    push_force: float = 0.0,
    push_direction_deg: float = 0.0,
    push_start: float = 0.0,
    push_duration: float = 0.1,
    drop: float = 0.0,
    drop_hop: int = NO_HOP,
    drop_second_hop: int = NO_HOP,
    tilt_deg: float = 0.0,
    tilt_axis_deg: float = 0.0,
    tilt_hop: int = NO_HOP,
) -> Schedule:
    """The same exact disturbances on every lane (the paper's tests), validated here."""
    if push_force < 0 or push_duration < 0 or push_start < 0:
        raise ConfigError(
            f"push force, duration and start must be >= 0, got {push_force} N, {push_duration} s, {push_start} s"
        )
    for name, hop in (("drop_hop", drop_hop), ("drop_second_hop", drop_second_hop), ("tilt_hop", tilt_hop)):
        if hop != NO_HOP and hop < 1:
            raise ConfigError(f"{name} must be >= 1 (hops count from 1), got {hop}")
    one = Schedule(
        push_force=push_force * horizontal(jnp.deg2rad(jnp.float32(push_direction_deg))),
        push_start=jnp.float32(push_start),
        push_duration=jnp.float32(push_duration),
        drop=jnp.float32(drop),
        drop_hop=jnp.int32(drop_hop),
        drop_second_hop=jnp.int32(drop_second_hop),
        tilt=jnp.deg2rad(jnp.float32(tilt_deg)),
        tilt_axis=horizontal(jnp.deg2rad(jnp.float32(tilt_axis_deg))),
        tilt_hop=jnp.int32(tilt_hop),
    )
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (lanes, *jnp.shape(x))), one)
