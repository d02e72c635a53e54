"""Replay memory as a ring buffer that lives on the device.

All arrays are preallocated with a leading `capacity` dimension, so inserting and sampling are pure
functions with static shapes that can sit inside one jitted training iteration.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ReplayBuffer:
    """Ring buffer of transitions.

    Slots [0, size) are filled; `position` is the slot the next item goes to. Until the buffer is full,
    position == size; after that, position marks the oldest item, which is overwritten next.
    """

    data: Any  # pytree of arrays, each [capacity, ...]
    position: jax.Array  # [] int32
    size: jax.Array  # [] int32

    @property
    def capacity(self) -> int:
        """Number of slots (static)."""
        return jax.tree.leaves(self.data)[0].shape[0]


def replay_init(capacity: int, example_transition: Any) -> ReplayBuffer:
    """Empty buffer shaped after one transition (a pytree of arrays without a batch dimension)."""
    if capacity < 1:
        raise ValueError(f"replay capacity must be >= 1, got {capacity}")
    data = jax.tree.map(
        lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype),
        example_transition,
    )
    return ReplayBuffer(data=data, position=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def replay_insert(buffer: ReplayBuffer, batch: Any, valid: jax.Array | None = None) -> ReplayBuffer:
    """Write a batch (same pytree, leading dim B <= capacity) at `position`, wrapping around.

    Item j of the batch goes to slot (position + j) % capacity, so after any sequence of inserts the
    buffer holds the newest `capacity` items. With a boolean mask `valid` [B], only the valid items are
    written, packed in order (e.g. to keep transitions of non-finite simulation lanes out of the buffer).
    """
    capacity = buffer.capacity
    n_batch = jax.tree.leaves(batch)[0].shape[0]
    if not 1 <= n_batch <= capacity:  # static shapes, not traced values
        raise ValueError(f"replay_insert needs 1 <= batch size <= capacity {capacity}, got {n_batch}")
    if valid is None:
        slots = (buffer.position + jnp.arange(n_batch, dtype=jnp.int32)) % capacity  # [B], all distinct
        written = jnp.int32(n_batch)
        data = jax.tree.map(
            lambda stored, new: stored.at[slots].set(new.astype(stored.dtype), unique_indices=True),
            buffer.data,
            batch,
        )
    else:
        valid = valid.astype(bool)
        offsets = jnp.cumsum(valid.astype(jnp.int32)) - 1
        slots = jnp.where(valid, (buffer.position + offsets) % capacity, capacity)  # out of range: dropped
        written = jnp.sum(valid.astype(jnp.int32))
        data = jax.tree.map(
            lambda stored, new: stored.at[slots].set(new.astype(stored.dtype), mode="drop"),
            buffer.data,
            batch,
        )
    return ReplayBuffer(
        data=data,
        position=(buffer.position + written) % capacity,
        size=jnp.minimum(buffer.size + written, capacity),
    )


def replay_sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Any:
    """Draw batch_size items uniformly, with replacement, from the filled slots [0, size).

    On an empty buffer this returns copies of slot 0 (zeros); the caller should insert first.
    """
    slots = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda stored: stored[slots], buffer.data)
