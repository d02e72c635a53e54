"""Running observation normalization.

The training loop merges each batch of new observations into running per-feature mean and variance;
the networks see (obs - mean) / std, clipped. The merge is the exact parallel (Chan et al.) formula,
written with the batch weight w = B / (n + B) so no large sums are formed and float32 stays accurate
after millions of samples.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class NormalizerState:
    """Running statistics of the observations seen so far (population variance, ddof=0)."""

    mean: jax.Array  # [obs_dim] float32
    var: jax.Array  # [obs_dim] float32; 1 before any data, so normalize() is the identity then
    count: jax.Array  # [] float32, observations merged so far


def normalizer_init(obs_dim: int) -> NormalizerState:
    """Empty statistics: mean 0, var 1, count 0 (normalize() is the identity until the first update)."""
    return NormalizerState(
        mean=jnp.zeros((obs_dim,), jnp.float32),
        var=jnp.ones((obs_dim,), jnp.float32),
        count=jnp.zeros((), jnp.float32),
    )


def normalizer_update(
    state: NormalizerState, batch: jax.Array, mirror_signs: jax.Array | None = None
) -> NormalizerState:
    """Merge a batch [..., obs_dim] (any leading dims, at least one row) into the running statistics.

    Exact: after any sequence of updates, mean/var equal those of all rows seen, up to rounding. With
    `mirror_signs` [G, obs_dim] every row is merged with its G sign-flipped images, so a flipped feature's mean
    is 0 and normalizing commutes with the flips (what a mirrored actor needs: networks.Actor.mirrors).
    """
    obs_dim = state.mean.shape[-1]
    rows = jnp.reshape(batch, (-1, obs_dim)).astype(jnp.float32)
    if mirror_signs is not None:
        rows = jnp.reshape(rows[None] * jnp.asarray(mirror_signs, jnp.float32)[:, None, :], (-1, obs_dim))
    n_batch = rows.shape[0]
    if n_batch == 0:  # static shape, not a traced value
        raise ValueError("normalizer_update needs at least one observation")
    batch_mean = jnp.mean(rows, axis=0)
    batch_var = jnp.mean(jnp.square(rows - batch_mean), axis=0)  # two-pass: no cancellation

    total = state.count + n_batch
    w = n_batch / total  # weight of the new batch in the merged statistics, in (0, 1]
    delta = batch_mean - state.mean
    mean = state.mean + w * delta
    # Chan's M2 merge divided by the total count: (n var + B bvar + delta^2 n B / (n + B)) / (n + B).
    var = (1.0 - w) * state.var + w * batch_var + w * (1.0 - w) * jnp.square(delta)
    return NormalizerState(mean=mean, var=var, count=total)


OBS_CLIP = 10.0  # normalized observations are clipped to [-OBS_CLIP, OBS_CLIP]


def normalize(state: NormalizerState, obs: jax.Array, clip: float = OBS_CLIP, eps: float = 1e-8) -> jax.Array:
    """(obs - mean) / sqrt(var + eps), clipped to [-clip, clip]; obs [..., obs_dim] -> same shape.

    The clip bounds what the networks see when a rare observation (or a feature that was constant so far)
    lies far outside the statistics.
    """
    z = (obs - state.mean) * jax.lax.rsqrt(state.var + eps)
    return jnp.clip(z, -clip, clip)
