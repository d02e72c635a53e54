"""Exploration noise for DDPG, one independent process per environment lane.

'ou': Ornstein-Uhlenbeck with unit time step per control step, x <- x + theta (0 - x) + sigma N(0, 1),
which gives temporally correlated pushes (stationary std sigma / sqrt(theta (2 - theta)), ~1.9 sigma
at theta 0.15). 'gaussian': independent sigma N(0, 1) each step. Noise is in action units ([-1, 1]).
With ddpg.noise_sigma_max set, lane i's sigma is the current sigma times `lane_scales(lanes, cfg)[i]`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from hopper_mjx.config import DDPGConfig


@struct.dataclass
class NoiseState:
    """Per-lane OU state and the current (decaying) noise scale."""

    ou: jax.Array  # [lanes, action_dim] float32; unused (stays 0) for gaussian noise
    sigma: jax.Array  # [] float32


def noise_init(lanes: int, action_dim: int, cfg: DDPGConfig) -> NoiseState:
    """Zero OU state, sigma = cfg.noise_sigma."""
    return NoiseState(
        ou=jnp.zeros((lanes, action_dim), jnp.float32),
        sigma=jnp.asarray(cfg.noise_sigma, jnp.float32),
    )


def lane_scales(lanes: int, cfg: DDPGConfig) -> jax.Array:
    """Each lane's multiple of the shared sigma: 1 everywhere, or log-even from 1 to noise_sigma_max / noise_sigma."""
    if cfg.noise_sigma_max <= 0.0:
        return jnp.ones(lanes, jnp.float32)
    return jnp.geomspace(1.0, cfg.noise_sigma_max / cfg.noise_sigma, lanes, dtype=jnp.float32)


def noise_sample(state: NoiseState, key: jax.Array, cfg: DDPGConfig) -> tuple[NoiseState, jax.Array]:
    """Advance the noise by one control step; returns (state, noise [lanes, action_dim]) to add to the action."""
    eps = jax.random.normal(key, state.ou.shape, state.ou.dtype)
    sigma = state.sigma
    if cfg.noise_sigma_max > 0.0:  # static: the default draws exactly what it always drew
        sigma = sigma * lane_scales(state.ou.shape[0], cfg)[:, None]
    if cfg.noise == "ou":  # static config choice, not a traced value
        ou = state.ou + cfg.noise_theta * (0.0 - state.ou) + sigma * eps
        return state.replace(ou=ou), ou
    return state, sigma * eps


def noise_reset(state: NoiseState, done: jax.Array) -> NoiseState:
    """Zero the OU state of lanes whose episode ended (done: bool [lanes]), so a new episode starts unbiased."""
    return state.replace(ou=jnp.where(done[:, None], 0.0, state.ou))


def noise_decay(state: NoiseState, cfg: DDPGConfig) -> NoiseState:
    """Multiply sigma by cfg.noise_decay (call once per iteration), floored at cfg.noise_sigma_min.

    The floor never raises sigma: a run started below noise_sigma_min (e.g. sigma 0) keeps its sigma.
    """
    floor = jnp.minimum(state.sigma, cfg.noise_sigma_min)
    return state.replace(sigma=jnp.maximum(state.sigma * cfg.noise_decay, floor))
