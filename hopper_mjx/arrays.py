"""Which array namespace a control law runs in: jax.numpy for JAX arrays (and tracers), NumPy otherwise.

The control laws, the signals and the observation are written once against the namespace of the arrays they
are given, so the batched JAX env and the single-robot NumPy controller (hopper_mjx.deploy) run one source.
This module never imports JAX: it only recognises JAX arrays when JAX is already loaded.

On NumPy the laws act on scalars and 2- or 3-vectors, where a few NumPy functions cost more in Python than the
arithmetic (np.stack ~5 us, np.select ~15 us): `FastNumpy` is NumPy with those few replaced by equal-valued
cheaper forms, so the controller keeps up with 500 Hz physics (docs/deploy.md).
"""

from __future__ import annotations

import sys
from types import ModuleType, SimpleNamespace
from typing import Any

import numpy as np


class FastNumpy:
    """numpy, with stack, clip, select and linalg.norm as cheaper equal-valued forms for small arrays."""

    def __getattr__(self, name: str) -> Any:
        return getattr(np, name)

    @staticmethod
    def stack(arrays: list) -> np.ndarray:
        """np.stack along a new first axis (all inputs the same shape)."""
        return np.array(arrays)

    @staticmethod
    def clip(x: Any, lo: Any, hi: Any) -> Any:
        return np.minimum(np.maximum(x, lo), hi)

    @staticmethod
    def select(conditions: list, choices: list, default: Any) -> Any:
        """The first choice whose condition holds, else `default` (np.select)."""
        out = default
        for condition, choice in zip(reversed(conditions), reversed(choices), strict=True):
            out = np.where(condition, choice, out)
        return out

    linalg = SimpleNamespace(norm=lambda v: np.sqrt(np.sum(np.square(v))))


FAST_NUMPY = FastNumpy()
NUMPY_TYPES = frozenset({np.ndarray, np.float64, np.float32, np.int32, np.int64, np.bool_, float, int, bool})


def namespace(*arrays: Any) -> ModuleType | FastNumpy:
    """jax.numpy when any argument is a JAX array (a tracer inside jit counts), else NumPy (as FastNumpy)."""
    if all(type(a) in NUMPY_TYPES for a in arrays):  # the controller's every call: skip JAX's isinstance check
        return FAST_NUMPY
    jax = sys.modules.get("jax")
    if jax is not None and any(isinstance(a, jax.Array) for a in arrays):
        return sys.modules["jax.numpy"]
    return FAST_NUMPY
