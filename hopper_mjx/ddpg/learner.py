"""DDPG learner: state, initialization and one pure, jit-able gradient step.

Conventions:
- Actions are in [-1, 1]^action_dim (the actor's tanh range); the environment scales them.
- `terminated` is 1.0 only for a true terminal state (a fall). A truncated episode (time limit) is not
  terminal: the caller stores the real last observation as next_obs with terminated = 0, so the critic
  bootstraps through the time limit.
- The observation normalizer is owned by the caller, who merges new observations into it with
  `normalizer_update`; `update` only reads it, for both obs and next_obs.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from hopper_mjx.config import DDPGConfig
from hopper_mjx.ddpg.networks import Actor, Critic, static_mirrors
from hopper_mjx.ddpg.normalizer import NormalizerState, normalize, normalizer_init

Params = Any  # a flax parameter pytree


@struct.dataclass
class Transition:
    """One environment step, or a batch of them (leading dims [...])."""

    obs: jax.Array  # [..., obs_dim] raw (unnormalized) observation
    action: jax.Array  # [..., action_dim] action actually applied, in [-1, 1] (policy + noise, clipped)
    reward: jax.Array  # [...] unscaled reward; reward_scale is applied inside update
    next_obs: jax.Array  # [..., obs_dim] raw observation after the step (the real one, also on truncation)
    terminated: jax.Array  # [...] float 0/1: 1 only for a true terminal state, 0 on truncation
    steps: jax.Array  # [...] float: control steps whose rewards `reward` sums (1; up to ddpg.n_step, ddpg.returns)


@struct.dataclass
class DDPGState:
    """Everything the learner carries between updates."""

    actor_params: Params
    critic_params: Params
    target_actor_params: Params
    target_critic_params: Params
    average_actor_params: Params  # slow Polyak average of the actor (ddpg.actor_average): the one deployed
    actor_opt_state: optax.OptState
    critic_opt_state: optax.OptState
    normalizer: NormalizerState
    update_count: jax.Array  # [] int32, gradient steps taken


class DDPG(NamedTuple):
    """The learner's pure functions for one (obs_dim, action_dim, cfg); jit them (or the loop around them)."""

    init: Callable[[jax.Array], DDPGState]
    act: Callable[[DDPGState, jax.Array], jax.Array]
    update: Callable[[DDPGState, Transition], tuple[DDPGState, dict[str, jax.Array]]]  # -> (state, metrics)
    actor: Actor
    critic: Critic


def _optimizers(cfg: DDPGConfig) -> tuple[optax.GradientTransformation, optax.GradientTransformation]:
    """(actor, critic) optimizers: global-norm clip, then Adam. One place so init and update agree."""
    actor_opt = optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adam(cfg.actor_lr))
    critic_opt = optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adam(cfg.critic_lr))
    return actor_opt, critic_opt


def critic_target(
    reward: jax.Array,
    terminated: jax.Array,
    next_q: jax.Array,
    gamma: float,
    reward_scale: float,
    steps: jax.Array | float = 1.0,
) -> jax.Array:
    """Bellman target y = reward_scale * r + gamma**steps * (1 - terminated) * Q_targ(s', mu_targ(s')); shapes [...].

    Only true terminals cut the bootstrap; truncated steps arrive with terminated = 0. `r` sums `steps` rewards
    (discounted within; 1 step unless ddpg.n_step > 1).
    """
    return reward_scale * reward + gamma**steps * (1.0 - terminated) * next_q


def categorical_projection(
    probs: jax.Array,
    support: jax.Array,
    reward: jax.Array,
    terminated: jax.Array,
    gamma: float,
    reward_scale: float,
    steps: jax.Array | float = 1.0,
) -> jax.Array:
    """The distribution of the Bellman target (critic_target of every atom) put back on `support` (C51's projection).

    probs [..., atoms]: the next state's return distribution over `support` [atoms] (evenly spaced); reward,
    terminated, steps [...]. Each shifted atom, clipped to the support's ends, splits its mass between the two
    atoms beside it in proportion to how close it lies to each. Returns [..., atoms], summing to 1.
    """

    def per_atom(x: jax.Array | float) -> jax.Array:  # [...] -> [..., 1]
        return jnp.expand_dims(jnp.asarray(x, jnp.float32), -1)

    shifted = critic_target(per_atom(reward), per_atom(terminated), support, gamma, reward_scale, per_atom(steps))
    shifted = jnp.clip(shifted, support[0], support[-1])  # [..., atoms]
    spacing = support[1] - support[0]
    share = jnp.clip(1.0 - jnp.abs(shifted[..., :, None] - support) / spacing, 0.0, 1.0)  # [..., from, to]
    return jnp.einsum("...i,...ij->...j", probs, share)


def soft_update(target: Params, online: Params, tau: float) -> Params:
    """Polyak averaging: move every target parameter a fraction tau toward the online one."""
    return jax.tree.map(lambda t, o: t + tau * (o - t), target, online)


def copy_tree(tree: Params) -> Params:
    """Fresh buffers, not aliases, so a state can be donated to a jitted function without sharing arrays."""
    return jax.tree.map(jnp.array, tree)


def ddpg_init(
    key: jax.Array, obs_dim: int, action_dim: int, cfg: DDPGConfig, mirrors: tuple | None = None
) -> DDPGState:
    """Fresh networks, targets equal to (copies of) them, zeroed optimizer state, empty normalizer."""
    actor = Actor(hidden=tuple(cfg.actor_hidden), action_dim=action_dim, mirrors=static_mirrors(mirrors))
    critic = Critic(hidden=tuple(cfg.critic_hidden), atoms=max(cfg.critic_atoms, 1))
    actor_key, critic_key = jax.random.split(key)
    dummy_obs = jnp.zeros((1, obs_dim), jnp.float32)
    dummy_action = jnp.zeros((1, action_dim), jnp.float32)
    actor_params = actor.init(actor_key, dummy_obs)
    if cfg.twin_critics:  # a pair of independently initialized critics (TD3)
        critic_params = tuple(critic.init(k, dummy_obs, dummy_action) for k in jax.random.split(critic_key))
    else:
        critic_params = critic.init(critic_key, dummy_obs, dummy_action)
    actor_opt, critic_opt = _optimizers(cfg)
    return DDPGState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_actor_params=copy_tree(actor_params),
        target_critic_params=copy_tree(critic_params),
        average_actor_params=copy_tree(actor_params),
        actor_opt_state=actor_opt.init(actor_params),
        critic_opt_state=critic_opt.init(critic_params),
        normalizer=normalizer_init(obs_dim),
        update_count=jnp.zeros((), jnp.int32),
    )


def make_ddpg(obs_dim: int, action_dim: int, cfg: DDPGConfig, mirrors: tuple | None = None) -> DDPG:
    """Build init / act / update for these dimensions and hyper-parameters (all pure and jit-able); `mirrors`,
    the (observation, action) sign tables of a mirrored actor (networks.Actor.mirrors), or None."""
    actor = Actor(hidden=tuple(cfg.actor_hidden), action_dim=action_dim, mirrors=static_mirrors(mirrors))
    critic = Critic(hidden=tuple(cfg.critic_hidden), atoms=max(cfg.critic_atoms, 1))
    actor_opt, critic_opt = _optimizers(cfg)
    distributional = cfg.critic_atoms > 0
    support = jnp.linspace(cfg.critic_v_min, cfg.critic_v_max, max(cfg.critic_atoms, 2))  # [atoms] returns

    def init(key: jax.Array) -> DDPGState:
        return ddpg_init(key, obs_dim, action_dim, cfg, mirrors)

    def act(state: DDPGState, obs: jax.Array) -> jax.Array:
        """Deterministic action mu(normalize(obs)); obs [obs_dim] or [B, obs_dim] -> [action_dim] or [B, action_dim]."""
        return actor.apply(state.actor_params, normalize(state.normalizer, obs))

    def critic_outputs(params: Params, obs: jax.Array, action: jax.Array) -> jax.Array:
        """[n_critics, B] values, or [n_critics, B, atoms] logits: one row per critic (one row for plain DDPG)."""
        if cfg.twin_critics:
            return jnp.stack([critic.apply(p, obs, action) for p in params])
        return critic.apply(params, obs, action)[None]

    def mean_q(outputs: jax.Array) -> jax.Array:
        """The critic's values from its outputs: themselves, or the mean of each distribution."""
        return jax.nn.softmax(outputs) @ support if distributional else outputs

    def update(state: DDPGState, batch: Transition) -> tuple[DDPGState, dict[str, jax.Array]]:
        """One critic step, then (every `policy_delay` steps) one actor step against the updated critic and
        soft target updates. With the TD3 options on, the target is the smaller of two critics at a smoothed
        target action."""
        obs = normalize(state.normalizer, batch.obs)  # [B, obs_dim]
        next_obs = normalize(state.normalizer, batch.next_obs)  # [B, obs_dim]

        next_action = actor.apply(state.target_actor_params, next_obs)  # [B, action_dim]
        if cfg.target_noise > 0:
            key = jax.random.fold_in(jax.random.PRNGKey(0), state.update_count)  # deterministic per step
            eps = jnp.clip(
                cfg.target_noise * jax.random.normal(key, next_action.shape),
                -cfg.target_noise_clip,
                cfg.target_noise_clip,
            )
            next_action = jnp.clip(next_action + eps, -1.0, 1.0)
        next_outputs = critic_outputs(state.target_critic_params, next_obs, next_action)
        if distributional:  # static: the target distribution of the critic whose mean is smaller (clipped double Q)
            next_probs = jax.nn.softmax(next_outputs)  # [n_critics, B, atoms]
            smaller = jnp.argmin(next_probs @ support, axis=0)  # [B]
            next_probs = jnp.take_along_axis(next_probs, smaller[None, :, None], axis=0)[0]  # [B, atoms]
            target = categorical_projection(
                next_probs, support, batch.reward, batch.terminated, cfg.gamma, cfg.reward_scale, batch.steps
            )
            target = jax.lax.stop_gradient(target)  # [B, atoms]
            y = target @ support  # [B], for the metrics
        else:
            next_q = jnp.min(next_outputs, axis=0)  # [B]
            y = critic_target(batch.reward, batch.terminated, next_q, cfg.gamma, cfg.reward_scale, batch.steps)
            y = jax.lax.stop_gradient(y)  # [B]

        def critic_loss_fn(params: Params) -> tuple[jax.Array, jax.Array]:
            outputs = critic_outputs(params, obs, batch.action)
            if distributional:  # cross-entropy to the projected target, summed over the critics
                loss = -jnp.sum(target * jax.nn.log_softmax(outputs), axis=-1)  # [n_critics, B]
            else:
                loss = jnp.square(outputs - y)  # [n_critics, B]
            return jnp.mean(jnp.sum(loss, axis=0)), mean_q(outputs[0])

        (critic_loss, q), critic_grads = jax.value_and_grad(critic_loss_fn, has_aux=True)(state.critic_params)
        critic_updates, critic_opt_state = critic_opt.update(critic_grads, state.critic_opt_state, state.critic_params)
        critic_params = optax.apply_updates(state.critic_params, critic_updates)

        def actor_loss_fn(params: Params) -> jax.Array:
            action = actor.apply(params, obs)
            first_critic = critic_params[0] if cfg.twin_critics else critic_params  # TD3: the actor follows Q1 only
            return -jnp.mean(mean_q(critic.apply(first_critic, obs, action)))

        # The actor's gradient is computed only on the updates that apply it: with ddpg.policy_delay 2 that is half
        # of them, and the actor loss's pass through the critic is about a quarter of an update's time on a CPU.
        def move_actor_and_targets() -> tuple:
            actor_loss, actor_grads = jax.value_and_grad(actor_loss_fn)(state.actor_params)
            actor_updates, actor_opt_state = actor_opt.update(actor_grads, state.actor_opt_state, state.actor_params)
            actor_params = optax.apply_updates(state.actor_params, actor_updates)
            moved = (
                actor_params,
                actor_opt_state,
                soft_update(state.target_actor_params, actor_params, cfg.tau),
                soft_update(state.target_critic_params, critic_params, cfg.tau),
            )
            return moved, (actor_loss, optax.tree.norm(actor_grads))

        not_computed = (jnp.float32(jnp.nan),) * 2

        def hold() -> tuple:
            moved = (state.actor_params, state.actor_opt_state, state.target_actor_params, state.target_critic_params)
            return moved, not_computed

        if cfg.policy_delay == 1:  # static: plain DDPG moves everything every update
            moved, (actor_loss, actor_grad_norm) = move_actor_and_targets()
        else:
            moved, (actor_loss, actor_grad_norm) = jax.lax.cond(
                state.update_count % cfg.policy_delay != 0, hold, move_actor_and_targets
            )
        actor_params, actor_opt_state, target_actor_params, target_critic_params = moved

        average = state.average_actor_params
        if cfg.actor_average > 0:  # static choice
            average = soft_update(average, actor_params, cfg.actor_average)
        new_state = state.replace(
            average_actor_params=average,
            actor_params=actor_params,
            critic_params=critic_params,
            target_actor_params=target_actor_params,
            target_critic_params=target_critic_params,
            actor_opt_state=actor_opt_state,
            critic_opt_state=critic_opt_state,
            update_count=state.update_count + 1,
        )
        metrics = {
            "critic_loss": critic_loss,
            "actor_loss": actor_loss,
            "q_mean": jnp.mean(q),
            "target_q_mean": jnp.mean(y),
            "critic_grad_norm": optax.tree.norm(critic_grads),  # before clipping
            "actor_grad_norm": actor_grad_norm,  # before clipping
        }  # the actor's are NaN on updates that leave the actor alone (ddpg.policy_delay)
        return new_state, metrics

    return DDPG(init=init, act=act, update=update, actor=actor, critic=critic)


def deployed_actor(state: DDPGState, cfg: DDPGConfig) -> Params:
    """The actor to evaluate and export: the slow average when ddpg.actor_average > 0, else the online one."""
    return state.average_actor_params if cfg.actor_average > 0 else state.actor_params
