"""Which array namespace a control law runs in: jax.numpy for JAX arrays (and tracers), NumPy otherwise.

The control laws, the signals and the observation are written once against the namespace of the arrays they
are given, so the batched JAX env and the single-robot NumPy controller (hopper_mjx.deploy) run one source.
This module never imports JAX: it only recognises JAX arrays when JAX is already loaded.
"""

from __future__ import annotations

import sys
from types import ModuleType
from typing import Any

import numpy as np


def namespace(*arrays: Any) -> ModuleType:
    """jax.numpy when any argument is a JAX array (a tracer inside jit counts), else numpy."""
    jax = sys.modules.get("jax")
    if jax is not None and any(isinstance(a, jax.Array) for a in arrays):
        return sys.modules["jax.numpy"]
    return np
