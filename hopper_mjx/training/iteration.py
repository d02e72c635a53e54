"""`make_train(cfg)`: DDPG on the batched hopper, one jitted iteration = collect K steps, then U updates.

    iteration(state):
        lax.scan over K control steps on all lanes: action = actor(obs) + noise -> env.step -> transitions
        (ddpg.n_step > 1: each sums up to n rewards of its lane within those K steps)
        normalizer <- new observations; replay <- transitions (non-finite lanes left out)
        lax.scan over U gradient steps: sample, critic + actor update, soft targets (after warm-up)
        noise scale decays

Nothing in the iteration touches the host; the host loop (train.py) logs, checkpoints and exports.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from hopper_mjx.config import Config, ConfigError
from hopper_mjx.ddpg import (
    DDPG,
    DDPGState,
    NoiseState,
    ReplayBuffer,
    Transition,
    make_ddpg,
    n_step_transitions,
    noise_decay,
    noise_init,
    noise_reset,
    noise_sample,
    normalizer_update,
    replay_init,
    replay_insert,
    replay_sample,
)
from hopper_mjx.env import EnvState, HopperEnv, actor_mirrors
from hopper_mjx.memory import check_fits, tree_bytes
from hopper_mjx.training import parallel

# Env metrics summed over the K steps of an iteration (counts); the others are averaged.
SUMMED_METRICS = ("episodes", "falls", "nonfinite", "episode_return", "episode_length", "episode_hops", "touchdowns")


@struct.dataclass
class TrainState:
    """Everything a run needs to continue exactly: learner, replay, environment, noise, RNG, counters."""

    ddpg: DDPGState
    replay: ReplayBuffer
    env: EnvState
    noise: NoiseState
    key: jax.Array
    iteration: jax.Array  # int32, iterations done
    env_steps: jax.Array  # int32, control steps summed over lanes


class Trainer(NamedTuple):
    """The pure pieces of a run, built once from the config."""

    cfg: Config
    env: HopperEnv
    ddpg: DDPG
    init: Callable[[jax.Array], TrainState]  # jitted
    iteration: Callable[[TrainState], tuple[TrainState, dict[str, Any]]]  # jitted; the input state is donated
    shardings: Any = None  # TrainState-shaped NamedShardings when built on a mesh, else None


def make_train(cfg: Config, env: HopperEnv | None = None, mesh: Mesh | None = None) -> Trainer:
    """Build the environment, the learner and the jitted training iteration for `cfg`.

    With a `mesh` (see hopper_mjx.training.parallel), lanes, noise and replay slots are split over its devices and
    each minibatch is split too, so the gradient is the all-reduced mean of per-device gradients.
    """
    if mesh is not None and mesh.size > 1 and cfg.robot.physics == "mujoco-c":
        raise ConfigError(
            "robot.physics='mujoco-c' steps every lane on the host's C threads (robot.c_threads, all cores by default): "
            "train it on one device (--devices 1)"
        )
    env = env or HopperEnv(cfg)
    mirrors = actor_mirrors(cfg)
    ddpg = make_ddpg(env.obs_dim, env.action_dim, cfg.ddpg, mirrors)
    tcfg, dcfg = cfg.train, cfg.ddpg
    lanes = tcfg.lanes
    capacity = max(dcfg.buffer_size, lanes * tcfg.env_steps_per_iter)
    if mesh is not None:
        capacity = -(-capacity // mesh.size) * mesh.size  # round up to a multiple of the devices
        parallel.check_divisible(lanes, capacity, mesh)
        if dcfg.batch_size % mesh.size:
            raise ConfigError(f"ddpg.batch_size {dcfg.batch_size} must be a multiple of the {mesh.size} devices")

    def init(key: jax.Array) -> TrainState:
        k_ddpg, k_env, k_run = jax.random.split(key, 3)
        example = Transition(
            obs=jnp.zeros(env.obs_dim),
            action=jnp.zeros(env.action_dim),
            reward=jnp.zeros(()),
            next_obs=jnp.zeros(env.obs_dim),
            terminated=jnp.zeros(()),
            steps=jnp.zeros(()),
        )
        return TrainState(
            ddpg=ddpg.init(k_ddpg),
            replay=replay_init(capacity, example),
            env=env.reset(k_env, lanes),
            noise=noise_init(lanes, env.action_dim, dcfg),
            key=k_run,
            iteration=jnp.int32(0),
            env_steps=jnp.int32(0),
        )

    def collect(carry: tuple, _: None) -> tuple:
        env_state, noise, key, learner = carry
        key, k_noise = jax.random.split(key)
        noise, eps = noise_sample(noise, k_noise, dcfg)
        action = jnp.clip(ddpg.act(learner, env_state.obs) + eps, -1.0, 1.0)
        next_state = env.step(env_state, action)
        transition = Transition(
            obs=env_state.obs,
            action=action,
            reward=next_state.reward,
            next_obs=next_state.lanes.final_obs,  # the real last observation, also on truncation: bootstrap from it
            terminated=next_state.terminated.astype(jnp.float32),
            steps=jnp.ones(lanes),
        )
        valid = ~next_state.lanes.nonfinite  # transitions of lanes that blew up are never learned from
        noise = noise_reset(noise, next_state.done)
        return (next_state, noise, key, learner), (transition, valid, next_state.done, next_state.metrics)

    def learn(learner: DDPGState, replay: ReplayBuffer, key: jax.Array) -> tuple[DDPGState, dict]:
        def one_update(learner: DDPGState, k: jax.Array) -> tuple[DDPGState, dict]:
            batch = replay_sample(replay, k, dcfg.batch_size)
            if mesh is not None:  # data-parallel learner: each device takes its share of the minibatch
                batch = jax.lax.with_sharding_constraint(batch, NamedSharding(mesh, PartitionSpec(parallel.LANES)))
            return ddpg.update(learner, batch)

        return jax.lax.scan(one_update, learner, jax.random.split(key, tcfg.updates_per_iter))

    def iteration(state: TrainState) -> tuple[TrainState, dict]:
        key, k_collect, k_learn = jax.random.split(state.key, 3)
        (env_state, noise, _, _), (transitions, valid, done, env_metrics) = jax.lax.scan(
            collect, (state.env, state.noise, k_collect, state.ddpg), None, length=tcfg.env_steps_per_iter
        )
        if dcfg.n_step > 1:  # static
            transitions, valid = n_step_transitions(transitions, done, valid, dcfg.gamma, dcfg.n_step)
        flat = jax.tree.map(lambda x: x.reshape((-1, *x.shape[2:])), transitions)
        flat_valid = valid.reshape(-1)
        learner = state.ddpg.replace(
            normalizer=normalizer_update(state.ddpg.normalizer, flat.obs, None if mirrors is None else mirrors[0])
        )
        replay = replay_insert(state.replay, flat, valid=flat_valid)
        if tcfg.updates_per_iter > 0:
            shapes = jax.eval_shape(learn, learner, replay, k_learn)[1]
            skipped = jax.tree.map(lambda s: jnp.full(s.shape, jnp.nan, s.dtype), shapes)
            learner, learn_metrics = jax.lax.cond(
                state.iteration >= tcfg.warmup_iters,
                lambda: learn(learner, replay, k_learn),
                lambda: (learner, skipped),
            )
            # the actor's metrics are NaN on the updates that skip it: averaged over the others
            mean = {k: jnp.nanmean if k.startswith("actor_") else jnp.mean for k in learn_metrics}
            learn_metrics = {f"learn/{k}": mean[k](v) for k, v in learn_metrics.items()}
        else:
            learn_metrics = {}
        metrics = {k: (jnp.sum(v) if k in SUMMED_METRICS else jnp.mean(v)) for k, v in env_metrics.items()}
        metrics.update(learn_metrics)
        metrics["noise_sigma"] = noise.sigma
        metrics["replay_size"] = replay.size
        new_state = TrainState(
            ddpg=learner,
            replay=replay,
            env=env_state,
            noise=noise_decay(noise, dcfg),
            key=key,
            iteration=state.iteration + 1,
            env_steps=state.env_steps + tcfg.env_steps_per_iter * lanes,
        )
        return new_state, metrics

    abstract = jax.eval_shape(init, jax.random.PRNGKey(0))
    per_host = tree_bytes(abstract) // jax.process_count()
    collected = tree_bytes(jax.eval_shape(lambda: env.reset(jax.random.PRNGKey(0), lanes))) * tcfg.env_steps_per_iter
    projection = 4 * dcfg.batch_size * dcfg.critic_atoms**2  # the distributional critic's [B, atoms, atoms] float32
    check_fits(
        2 * per_host + collected // jax.process_count() + projection,  # the state, its successor, one iteration's lanes
        f"training {lanes:,} lanes with {capacity:,} replay slots and {max(dcfg.critic_atoms, 1)} critic atoms",
        "lower train.lanes, ddpg.buffer_size or ddpg.critic_atoms",
    )
    if mesh is None:
        return Trainer(cfg, env, ddpg, init=jax.jit(init), iteration=jax.jit(iteration, donate_argnums=0))
    shardings = parallel.state_shardings(abstract, mesh)
    replicated = NamedSharding(mesh, PartitionSpec())
    return Trainer(
        cfg,
        env,
        ddpg,
        init=jax.jit(init, out_shardings=shardings),
        iteration=jax.jit(
            iteration, in_shardings=(shardings,), out_shardings=(shardings, replicated), donate_argnums=0
        ),
        shardings=shardings,
    )
