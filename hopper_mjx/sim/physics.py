"""The batched physics step: `n_substeps` physics steps (MJX or MuJoCo C) in a lax.scan, vmapped over lanes, under one jit."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import jax
import jax.numpy as jnp

from hopper_mjx.config import ConfigError
from hopper_mjx.sim.c_physics import LaneData, c_step
from hopper_mjx.sim.engine import mjx
from hopper_mjx.sim.robot import Robot

PhysicsStep = Callable[[LaneData, jax.Array, jax.Array, jax.Array, jax.Array], LaneData]


def apply_inputs(
    robot: Robot, data: LaneData, ctrl: jax.Array, push: jax.Array, ground_pos: jax.Array, ground_quat: jax.Array
) -> LaneData:
    """Write one lane's controls (nu,), torso force (3,) N, and ground pose (3,), (4,) into its data."""
    ids = robot.ids
    xfrc = data.xfrc_applied.at[ids.torso_body, :3].set(push)
    return data.replace(
        ctrl=ctrl,
        xfrc_applied=xfrc,
        mocap_pos=data.mocap_pos.at[ids.ground_mocap].set(ground_pos),
        mocap_quat=data.mocap_quat.at[ids.ground_mocap].set(ground_quat),
    )


def lane_step(robot: Robot) -> Callable[[LaneData], LaneData]:
    """One physics step of one lane (vmappable) on the configured backend: mjx.step, or MuJoCo's C engine."""
    if robot.cfg.physics == "mujoco-c":
        return c_step(robot.mj_model, robot.cfg.c_threads, robot.cfg.c_bridge)
    return partial(mjx.step, robot.mjx_model)


def make_physics_step(robot: Robot, n_substeps: int) -> PhysicsStep:
    """A jitted step(data[N], ctrl[N, nu], push[N, 3], ground_pos[N, 3], ground_quat[N, 4]) -> data[N].

    Inputs are held for all `n_substeps` physics steps (one control period). This is the bare physics
    that the environment's step is measured against.
    """
    if not isinstance(n_substeps, int) or n_substeps < 1:
        raise ConfigError(f"n_substeps must be a positive integer, got {n_substeps!r}")
    step = lane_step(robot)

    def lane(
        data: LaneData, ctrl: jax.Array, push: jax.Array, ground_pos: jax.Array, ground_quat: jax.Array
    ) -> LaneData:
        data = apply_inputs(robot, data, ctrl, push, ground_pos, ground_quat)
        data, _ = jax.lax.scan(lambda d, _: (step(d), None), data, None, length=n_substeps)
        return data

    return jax.jit(jax.vmap(lane))


def check_lanes(lanes: int) -> int:
    """Validate a lane count."""
    if not isinstance(lanes, int) or lanes < 1:
        raise ConfigError(f"lanes must be a positive integer, got {lanes!r}")
    return lanes


def lane_is_finite(data: LaneData) -> jax.Array:
    """True for each lane whose state has no NaN or inf (batched data -> bool[N])."""
    finite = jnp.all(jnp.isfinite(data.qpos), axis=-1) & jnp.all(jnp.isfinite(data.qvel), axis=-1)
    return finite & jnp.all(jnp.abs(data.qvel) < 1e4, axis=-1)
