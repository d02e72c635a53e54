"""Actor and critic MLPs for DDPG (Flax linen).

The actor maps a normalized observation to an action in [-1, 1]^action_dim (tanh); the environment
scales that to torques (the arm torques T2, T3, and with env.thrust_correction a third, added to T1). The
critic maps (normalized observation, action) to a scalar Q value.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from flax import linen as nn

Mirrors = tuple[tuple[tuple[float, ...], ...], tuple[tuple[float, ...], ...]]  # static (hashable) sign tables

FINAL_INIT_SCALE = 3e-3
"""Final-layer weights and biases are drawn from U(-3e-3, 3e-3) so the first actions and Q values are near 0."""


def symmetric_uniform(scale: float) -> Callable[..., jax.Array]:
    """Initializer drawing from U(-scale, scale); flax's `uniform` only covers [0, scale)."""

    def init(key: jax.Array, shape: tuple[int, ...], dtype: jnp.dtype = jnp.float32) -> jax.Array:
        return jax.random.uniform(key, shape, dtype, -scale, scale)

    return init


class Actor(nn.Module):
    """Deterministic policy mu(s): ReLU MLP with a tanh output, so actions start small and stay in [-1, 1]."""

    hidden: tuple[int, ...]
    action_dim: int
    mirrors: Mirrors | None = None
    """(observation signs [G, obs_dim], action signs [G, action_dim]) of G mirror images: the action is the mean of
    the MLP's over them, each mapped back, so mirroring the observation mirrors the action (ddpg.mirror_actor)."""

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        """obs [..., obs_dim] (normalized) -> action [..., action_dim] in [-1, 1]."""
        x = obs if self.mirrors is None else obs[..., None, :] * jnp.asarray(self.mirrors[0])  # [..., G, obs_dim]
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        init = symmetric_uniform(FINAL_INIT_SCALE)
        x = jnp.tanh(nn.Dense(self.action_dim, kernel_init=init, bias_init=init)(x))
        return x if self.mirrors is None else jnp.mean(x * jnp.asarray(self.mirrors[1]), axis=-2)


class Critic(nn.Module):
    """Action value Q(s, a): ReLU MLP on the concatenated observation and action.

    atoms = 1: the scalar Q. atoms > 1: the logits of a categorical distribution of the return over that many
    fixed values (ddpg.critic_atoms; the learner owns the support)."""

    hidden: tuple[int, ...]
    atoms: int = 1

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """obs [..., obs_dim] (normalized), action [..., action_dim] -> Q [...] (atoms 1) or logits [..., atoms]."""
        x = jnp.concatenate([obs, action], axis=-1)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        init = symmetric_uniform(FINAL_INIT_SCALE)
        q = nn.Dense(self.atoms, kernel_init=init, bias_init=init)(x)
        return q[..., 0] if self.atoms == 1 else q


def static_mirrors(mirrors: tuple | None) -> Mirrors | None:
    """Sign arrays as nested tuples, the hashable form a Flax module's field needs."""
    if mirrors is None:
        return None
    obs_signs, action_signs = (tuple(tuple(float(v) for v in row) for row in signs) for signs in mirrors)
    return obs_signs, action_signs


def actor_layers(actor_params: dict) -> list[tuple[jax.Array, jax.Array]]:
    """The actor's Dense layers in order as (kernel [in, out], bias [out]): what the NumPy export and the
    evaluation's forward pass (hopper_mjx.numpy_policy.mlp_forward) consume."""
    params = actor_params["params"]
    names = sorted(params, key=lambda name: int(name.rsplit("_", 1)[1]))  # Dense_0, Dense_1, ...
    return [(params[name]["kernel"], params[name]["bias"]) for name in names]
