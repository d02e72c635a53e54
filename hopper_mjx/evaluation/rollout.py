"""The compiled rollout: one jitted `lax.while_loop` over chunks of a `lax.scan` of `env.step` for a config
and a lane count, stopping once every lane has ended; what it records, and how many lanes fit in memory.

The policy's weights, the seeds and the disturbance schedules are arguments (data), so every scenario and
every policy reuses the compiled rollout. Each lane counts only its first episode: the env auto-resets a
lane that ends, and the rollout masks everything after that first `done`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from hopper_mjx import control as ctl
from hopper_mjx.config import Config, ConfigError
from hopper_mjx.control import disturbances as dist
from hopper_mjx.env import HopperEnv
from hopper_mjx.evaluation.scenarios import Disturbance
from hopper_mjx.evaluation.setup import EvalError
from hopper_mjx.memory import HEADROOM, available_bytes, check_fits, tree_bytes
from hopper_mjx.numpy_policy import mlp_forward
from hopper_mjx.sim.signals import OBS_DIM, OBS_NAMES

RECORD_LANES = 4  # lanes whose trajectories are kept for figures and video
CHUNK_STEPS = 50  # control steps per while-loop chunk (0.5 s): the rollout can stop after any chunk
SATURATION_TOL = 1e-4  # a torque within this fraction of its limit counts as saturated
TORQUES = ("t1", "t2", "t3")


def schedule_for(plan: Sequence[Disturbance]) -> dist.Schedule:
    """Per-lane schedules from per-lane disturbances (each distinct one validated once by `fixed_schedule`)."""
    unique = list(dict.fromkeys(plan))
    try:
        one = [dist.fixed_schedule(1, **d.kwargs()) for d in unique]
    except ConfigError as error:
        raise EvalError(str(error)) from None
    index = np.asarray([unique.index(d) for d in plan]) if len(unique) > 1 else np.zeros(len(plan), int)
    stacked = jax.tree.map(lambda *x: jnp.concatenate(x), *one)
    return jax.tree.map(lambda x: x[index], stacked)


# ----- the compiled rollout -----


@dataclass
class Rollout:
    """A compiled rollout for one (config, lanes, recorded lanes): `run(params, seeds, schedule, record)`."""

    env: HopperEnv
    lanes: int
    record: int
    steps: int  # control steps per episode
    run: Callable
    called: bool = False  # compiled already (for the progress message)


@functools.lru_cache(maxsize=8)
def get_rollout(cfg: Config, lanes: int, record: int = RECORD_LANES) -> Rollout:
    """Build (once per config and lane count, shared by every caller in the process) the jitted rollout."""
    env = HopperEnv(cfg)
    ids = env.robot.ids
    steps = cfg.episode_steps
    chunk = min(CHUNK_STEPS, steps)
    chunks = -(-steps // chunk)
    limits = jnp.asarray([cfg.controller.fourlink_torque_limit] + [cfg.controller.arm_torque_limit] * 2)
    arm_obs = jnp.asarray([OBS_NAMES.index("A_a1"), OBS_NAMES.index("A_a2")])  # the arms' joint angles, rad
    dt = cfg.env.control_dt
    height = jax.vmap(dist.height_above_ground)

    def act(params: tuple | None, obs: jax.Array) -> jax.Array:
        if params is None:  # 'none' / 'baseline': the env ignores the action
            return jnp.zeros((lanes, env.action_dim))
        layers, mean, var, clip, mirrors = params
        return mlp_forward(layers, mean, var, clip, obs, jnp, mirrors)

    def reset(seeds: jax.Array, schedule: dist.Schedule) -> tuple:
        keys = jax.vmap(jax.random.PRNGKey)(seeds)
        # One single-lane reset per seed, so lane i depends on seed i only (not on the lane count).
        one = jax.vmap(lambda k, s: env.reset(k, 1, jax.tree.map(lambda x: x[None], s)))(keys, schedule)
        state = one.replace(
            lanes=jax.tree.map(lambda x: x[:, 0], one.lanes),
            ranges=jax.tree.map(lambda x: x[0], one.ranges),
            metrics=jax.tree.map(lambda x: x[0], one.metrics),
        )
        pos = ids.sensor(state.lanes.data.sensordata, "torso_pos", 3)
        h = height(pos, state.lanes.ground_pos, state.lanes.ground_quat)
        zeros, zeros3 = jnp.zeros(lanes), jnp.zeros((lanes, 3))
        acc = {
            "alive": jnp.ones(lanes, bool),
            "fell": jnp.zeros(lanes, bool),
            "end_step": jnp.zeros(lanes, jnp.int32),
            "hops": jnp.zeros(lanes, jnp.int32),
            "path": zeros,
            "xy": pos[:, :2],
            "h1": h,
            "h2": h,
            "phase1": state.lanes.phase,
            "apex_sum": zeros,
            "apex_sq": zeros,
            "apex_n": jnp.zeros(lanes, jnp.int32),
            "torque_sq": zeros3,
            "saturated": zeros3,
            "live_steps": jnp.zeros(lanes, jnp.int32),
            "return": zeros,
            "td_step": jnp.zeros(lanes, jnp.int32),  # control step of the latest touchdown (0 before the first)
            "push_phase": jnp.full(lanes, -1, jnp.int32),  # phase when the push began (-1: no push)
            "push_since_td": jnp.full(lanes, -1, jnp.int32),  # control steps from the latest touchdown to the push
            "arm_max": zeros,  # rad, the largest |arm joint angle| of the episode: how near the stops it came
        }
        return state, acc

    def step(carry: tuple, t: jax.Array, params: tuple | None, record: jax.Array) -> tuple:
        state, acc = carry
        new = env.step(state, act(params, state.obs))
        lane = new.lanes
        done, was = new.done, acc["alive"]
        ending, live = was & done, was & ~done  # after `done` the lane holds a fresh episode: mask it
        pos = ids.sensor(lane.data.sensordata, "torso_pos", 3)
        h = height(pos, lane.ground_pos, lane.ground_quat)
        apex = live & (acc["phase1"] == ctl.FLIGHT) & (acc["h1"] > acc["h2"]) & (acc["h1"] >= h)
        livef = live.astype(jnp.float32)
        torque = lane.torques
        sched = state.lanes.schedule  # the push begins in the control step whose start is nearest its start time
        push_begins = (
            was & (jnp.abs(t * dt - sched.push_start) < dt / 2) & (jnp.linalg.norm(sched.push_force, axis=-1) > 0)
        )
        td_step = jnp.where(live & (lane.hops > acc["hops"]), t + 1, acc["td_step"])
        acc = {
            "alive": live,
            "fell": acc["fell"] | (ending & new.terminated),
            "end_step": jnp.where(ending, t + 1, acc["end_step"]),
            "hops": jnp.where(live, lane.hops, acc["hops"]),
            "path": acc["path"] + livef * jnp.linalg.norm(pos[:, :2] - acc["xy"], axis=-1),
            "xy": jnp.where(live[:, None], pos[:, :2], acc["xy"]),
            "h1": jnp.where(live, h, acc["h1"]),
            "h2": jnp.where(live, acc["h1"], acc["h2"]),
            "phase1": jnp.where(live, lane.phase, acc["phase1"]),
            "apex_sum": acc["apex_sum"] + jnp.where(apex, acc["h1"], 0.0),
            "apex_sq": acc["apex_sq"] + jnp.where(apex, acc["h1"] ** 2, 0.0),
            "apex_n": acc["apex_n"] + apex.astype(jnp.int32),
            "torque_sq": acc["torque_sq"] + livef[:, None] * torque**2,
            "saturated": acc["saturated"]
            + livef[:, None] * (jnp.abs(torque) >= limits * (1 - SATURATION_TOL)).astype(jnp.float32),
            "live_steps": acc["live_steps"] + live.astype(jnp.int32),
            "return": acc["return"] + jnp.where(was, lane.reward, 0.0),  # the ending step's reward is kept
            "td_step": td_step,
            "push_phase": jnp.where(push_begins, state.lanes.phase, acc["push_phase"]),
            "push_since_td": jnp.where(push_begins, t - acc["td_step"], acc["push_since_td"]),
            "arm_max": jnp.maximum(acc["arm_max"], livef * jnp.max(jnp.abs(lane.obs[:, arm_obs]), axis=-1)),
        }
        row = jnp.concatenate(
            [
                lane.data.qpos[record],
                lane.data.qvel[record],
                lane.obs[record],
                lane.ground_pos[record],
                lane.ground_quat[record],
                jnp.stack([lane.phase[record], lane.hops[record], h[record], live[record]], axis=-1),
            ],
            axis=-1,
        ).astype(jnp.float32)
        return (new, acc), row

    def run(params: tuple | None, seeds: jax.Array, schedule: dist.Schedule, record: jax.Array) -> tuple:
        state, acc = reset(seeds, schedule)
        width = env.robot.mj_model.nq + env.robot.mj_model.nv + OBS_DIM + 3 + 4 + 4
        rows = jnp.zeros((chunks * chunk, record.shape[0], width), jnp.float32)

        def body(carry: tuple) -> tuple:
            c, state, acc, rows = carry
            ts = c * chunk + jnp.arange(chunk)
            (state, acc), chunk_rows = jax.lax.scan(lambda cr, t: step(cr, t, params, record), (state, acc), ts)
            return c + 1, state, acc, jax.lax.dynamic_update_slice(rows, chunk_rows, (c * chunk, 0, 0))

        def more(carry: tuple) -> jax.Array:
            return (carry[0] < chunks) & jnp.any(carry[2]["alive"])  # stop once every lane has ended

        _, _, acc, rows = jax.lax.while_loop(more, body, (jnp.int32(0), state, acc, rows))
        return acc, rows

    return Rollout(env=env, lanes=lanes, record=min(record, lanes), steps=steps, run=jax.jit(run))


MAX_BATCH = 1024  # lanes per compiled rollout: more gains little on a CPU and costs memory
HOST_BYTES_PER_SEED = 2048  # host memory per seed: its disturbance plan, schedule rows and per-lane results


def rollout_bytes(cfg: Config, lanes: int, record: int) -> int:
    """Memory a rollout of `lanes` lanes needs, bytes: the lane states (x4 for the step's copies and the
    auto-reset) and the recorded rows of `record` lanes over the whole episode."""
    env = HopperEnv(cfg)
    lane = tree_bytes(jax.eval_shape(lambda: env.reset(jax.random.PRNGKey(0), 1).lanes))
    steps = -(-cfg.episode_steps // min(CHUNK_STEPS, cfg.episode_steps)) * min(CHUNK_STEPS, cfg.episode_steps)
    width = env.robot.mj_model.nq + env.robot.mj_model.nv + OBS_DIM + 3 + 4 + 4
    return 4 * lane * lanes + steps * record * width * 4


def lanes_that_fit(cfg: Config, record: int = RECORD_LANES) -> int:
    """The largest batch of lanes (<= MAX_BATCH) whose rollout fits in memory; EvalError when not even one does."""
    one, more = rollout_bytes(cfg, 1, record), rollout_bytes(cfg, 2, record)
    per_lane, fixed = more - one, 2 * one - more
    budget = HEADROOM * available_bytes()
    try:
        check_fits(one, f"a {cfg.env.episode_s:g} s rollout", "shorten --duration-s")
    except ConfigError as error:
        raise EvalError(str(error)) from None
    return int(max(1, min(MAX_BATCH, (budget - fixed) // per_lane)))
