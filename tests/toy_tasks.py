"""A tiny continuous-control task in pure JAX and a compact DDPG training loop for the tests.

Task: a 2D point mass, batched over lanes, must reach the origin and stay there.
  obs = (x, y, vx, vy); action = force in [-1, 1]^2 (unit mass, so acceleration in m/s^2);
  reward = -(|p|^2 + 0.1 |v|^2 + 0.01 |a|^2) per step; DT = 0.1 s; episodes are truncated after
  EPISODE_STEPS (never terminated), so every stored transition bootstraps.

The training loop uses hopper_mjx.ddpg the way the real one should: collect K steps on all lanes with
exploration noise, merge the new observations into the normalizer, insert into the replay ring, run U
updates on uniform minibatches; one jitted lax.scan over the iterations.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from hopper_mjx.config import DDPGConfig
from hopper_mjx.ddpg import (
    DDPGState,
    Transition,
    make_ddpg,
    noise_decay,
    noise_init,
    noise_reset,
    noise_sample,
    normalizer_update,
    replay_init,
    replay_insert,
    replay_sample,
)

DT = 0.1  # s per control step
EPISODE_STEPS = 50  # control steps before truncation
OBS_DIM = 4
ACTION_DIM = 2
INIT_POS = 1.0  # initial position drawn uniformly in [-INIT_POS, INIT_POS]^2, m
INIT_VEL = 0.5  # initial velocity drawn uniformly in [-INIT_VEL, INIT_VEL]^2, m/s


@struct.dataclass
class PointMass:
    pos: jax.Array  # [lanes, 2] m
    vel: jax.Array  # [lanes, 2] m/s
    t: jax.Array  # [lanes] int32 control steps into the episode


def point_mass_reset(key: jax.Array, lanes: int) -> PointMass:
    k_pos, k_vel = jax.random.split(key)
    pos = jax.random.uniform(k_pos, (lanes, 2), minval=-INIT_POS, maxval=INIT_POS)
    vel = jax.random.uniform(k_vel, (lanes, 2), minval=-INIT_VEL, maxval=INIT_VEL)
    return PointMass(pos=pos, vel=vel, t=jnp.zeros((lanes,), jnp.int32))


def point_mass_obs(state: PointMass) -> jax.Array:
    return jnp.concatenate([state.pos, state.vel], axis=-1)  # [lanes, 4]


def point_mass_step(state: PointMass, action: jax.Array) -> tuple[PointMass, jax.Array, jax.Array, jax.Array]:
    """Semi-implicit Euler step; returns (state, reward [lanes], terminated [lanes] bool, truncated [lanes] bool)."""
    action = jnp.clip(action, -1.0, 1.0)
    vel = state.vel + DT * action
    pos = state.pos + DT * vel
    reward = -(jnp.sum(pos**2, -1) + 0.1 * jnp.sum(vel**2, -1) + 0.01 * jnp.sum(action**2, -1))
    t = state.t + 1
    terminated = jnp.zeros_like(t, dtype=bool)
    truncated = t >= EPISODE_STEPS
    return PointMass(pos=pos, vel=vel, t=t), reward, terminated, truncated


def auto_reset(state: PointMass, done: jax.Array, key: jax.Array) -> PointMass:
    """Replace the lanes where done with fresh episodes."""
    fresh = point_mass_reset(key, state.t.shape[0])
    return jax.tree.map(lambda f, s: jnp.where(done.reshape(done.shape + (1,) * (s.ndim - 1)), f, s), fresh, state)


def evaluate(policy: Callable[[jax.Array, jax.Array], jax.Array], key: jax.Array, lanes: int = 256) -> jax.Array:
    """Mean undiscounted return of one full episode per lane; policy(obs [lanes, 4], key) -> action [lanes, 2]."""
    reset_key, run_key = jax.random.split(key)
    state = point_mass_reset(reset_key, lanes)

    def step(state: PointMass, k: jax.Array) -> tuple[PointMass, jax.Array]:
        state, reward, _, _ = point_mass_step(state, policy(point_mass_obs(state), k))
        return state, reward

    _, rewards = jax.lax.scan(step, state, jax.random.split(run_key, EPISODE_STEPS))
    return jnp.mean(jnp.sum(rewards, axis=0))


class TrainResult(NamedTuple):
    state: DDPGState
    metrics: dict[str, jax.Array]  # each [iterations]
    replay_size: jax.Array


def train_point_mass(
    key: jax.Array,
    cfg: DDPGConfig,
    lanes: int = 64,
    steps_per_iter: int = 10,
    updates_per_iter: int = 10,
    iterations: int = 100,
    warmup_iters: int = 1,
) -> TrainResult:
    """Train DDPG on the point mass; jit with the ints and cfg static (see `make_point_mass_trainer`)."""
    ddpg = make_ddpg(OBS_DIM, ACTION_DIM, cfg)
    init_key, env_key, t_key, loop_key = jax.random.split(key, 4)
    ddpg_state = ddpg.init(init_key)
    env = point_mass_reset(env_key, lanes)
    # Stagger the lanes' episode clocks so their resets do not all fall on the same step.
    env = env.replace(t=jax.random.randint(t_key, (lanes,), 0, EPISODE_STEPS))
    noise = noise_init(lanes, ACTION_DIM, cfg)
    example = Transition(
        obs=jnp.zeros((OBS_DIM,)),
        action=jnp.zeros((ACTION_DIM,)),
        reward=jnp.zeros(()),
        next_obs=jnp.zeros((OBS_DIM,)),
        terminated=jnp.zeros(()),
        steps=jnp.zeros(()),
    )
    buffer = replay_init(cfg.buffer_size, example)

    def collect_step(carry: tuple, k: jax.Array) -> tuple[tuple, Transition]:
        ddpg_state, env, noise = carry
        k_noise, k_reset = jax.random.split(k)
        obs = point_mass_obs(env)
        noise, eps = noise_sample(noise, k_noise, cfg)
        action = jnp.clip(ddpg.act(ddpg_state, obs) + eps, -1.0, 1.0)
        env, reward, terminated, truncated = point_mass_step(env, action)
        # next_obs is the real last observation even when the episode is cut; terminated says whether to bootstrap.
        transition = Transition(
            obs, action, reward, point_mass_obs(env), terminated.astype(jnp.float32), jnp.ones(lanes)
        )
        done = terminated | truncated
        noise = noise_reset(noise, done)
        env = auto_reset(env, done, k_reset)
        return (ddpg_state, env, noise), transition

    def learn(ddpg_state: DDPGState, buffer: object, k: jax.Array) -> tuple[DDPGState, dict[str, jax.Array]]:
        def one_update(s: DDPGState, kk: jax.Array) -> tuple[DDPGState, dict[str, jax.Array]]:
            return ddpg.update(s, replay_sample(buffer, kk, cfg.batch_size))

        ddpg_state, metrics = jax.lax.scan(one_update, ddpg_state, jax.random.split(k, updates_per_iter))
        return ddpg_state, jax.tree.map(jnp.mean, metrics)

    metric_shapes = jax.eval_shape(learn, ddpg_state, buffer, loop_key)[1]

    def skip(ddpg_state: DDPGState, buffer: object, k: jax.Array) -> tuple[DDPGState, dict[str, jax.Array]]:
        return ddpg_state, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), metric_shapes)

    def iteration(carry: tuple, it: jax.Array) -> tuple[tuple, dict[str, jax.Array]]:
        ddpg_state, buffer, env, noise, k = carry
        k, k_collect, k_learn = jax.random.split(k, 3)
        (_, env, noise), batch = jax.lax.scan(
            collect_step, (ddpg_state, env, noise), jax.random.split(k_collect, steps_per_iter)
        )
        batch = jax.tree.map(lambda x: x.reshape(steps_per_iter * lanes, *x.shape[2:]), batch)  # [K*lanes, ...]
        ddpg_state = ddpg_state.replace(normalizer=normalizer_update(ddpg_state.normalizer, batch.obs))
        buffer = replay_insert(buffer, batch)
        ddpg_state, metrics = jax.lax.cond(it >= warmup_iters, learn, skip, ddpg_state, buffer, k_learn)
        noise = noise_decay(noise, cfg)
        metrics = {**metrics, "collect_reward": jnp.mean(batch.reward), "noise_sigma": noise.sigma}
        return (ddpg_state, buffer, env, noise, k), metrics

    carry = (ddpg_state, buffer, env, noise, loop_key)
    (ddpg_state, buffer, _, _, _), metrics = jax.lax.scan(iteration, carry, jnp.arange(iterations))
    return TrainResult(state=ddpg_state, metrics=metrics, replay_size=buffer.size)


def make_point_mass_trainer(cfg: DDPGConfig, **loop: int) -> Callable[[jax.Array], TrainResult]:
    """The whole training run as one jitted function of the key (compiled once)."""
    return jax.jit(lambda key: train_point_mass(key, cfg, **loop))
