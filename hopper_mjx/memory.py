"""Will it fit? Sizes of what a run allocates, checked against this machine's free memory before allocating.

A lane count or a duration that cannot fit should be one clear line before anything compiles, not an
out-of-memory kill (or swap) minutes later. The estimates count the arrays that scale with the request
(lanes, replay slots, recorded steps); `HEADROOM` leaves room for XLA's temporaries.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
import psutil

from hopper_mjx.config import ConfigError

HEADROOM = 0.5  # a request may use at most this fraction of the memory free now
GIB = 2**30


def tree_bytes(tree: Any) -> int:
    """Bytes of every array (or jax.ShapeDtypeStruct) in a pytree."""
    return int(
        sum(np.prod(leaf.shape, dtype=np.int64) * np.dtype(leaf.dtype).itemsize for leaf in jax.tree.leaves(tree))
    )


def available_bytes() -> int:
    """Memory free for new allocations on this host now, bytes."""
    return int(psutil.virtual_memory().available)


def check_fits(needed: int, what: str, fix: str, available: int | None = None) -> None:
    """ConfigError unless `needed` bytes fit within HEADROOM of the free memory; says how much and what to change."""
    available = available_bytes() if available is None else available
    if needed > HEADROOM * available:
        raise ConfigError(
            f"{what} would need {needed / GIB:,.1f} GiB, and this machine has {available / GIB:,.1f} GiB free "
            f"(at most {HEADROOM:.0%} of it is used): {fix}"
        )
