"""JAX's random bits on the CPU without a loop per draw: threefry2x32 lowered unrolled, the same bits.

JAX lowers its threefry2x32 hash (every `jax.random` draw) on the CPU as a 5-iteration `fori_loop`, to compile
faster, and unrolled on every other platform. XLA's CPU runtime runs such a loop one iteration at a time, so each
draw site in a jitted program pays a loop's dispatch: a fresh lane's reset alone draws at 23 sites (the start, the
pushes, the ground), which a step of 128 lanes on `mujoco-c` paid whenever a lane ended. Lowered unrolled, JAX's own
rule for the other platforms, the draws are the same integer operations, so the same bits (tested against JAX's
stock lowering), and the training iteration ran ~20% faster at 128 lanes (docs/performance.md). It compiled no
slower.

`use_unrolled_threefry()` runs when `hopper_mjx.sim.engine` or `hopper_mjx.ddpg` is imported, before anything here
is traced; it touches one lowering rule of JAX's (a private module: it is skipped, keeping JAX's own, where a JAX
release lacks it). A program lowered before that import keeps JAX's loop: the numbers are the same either way.
"""

from __future__ import annotations

_INSTALLED: list[bool] = []


def use_unrolled_threefry() -> bool:
    """Lower threefry2x32 unrolled on the CPU from now on; True if installed (idempotent)."""
    if _INSTALLED:
        return _INSTALLED[0]
    from jax.extend.random import threefry2x32_p
    from jax.interpreters import mlir

    try:
        from jax._src.random.threefry2x32 import _threefry2x32_lowering_rule as unrolled  # the other platforms' rule
    except ImportError:  # another JAX release: keep its own lowering
        _INSTALLED.append(False)
        return False
    mlir.register_lowering(threefry2x32_p, unrolled, platform="cpu")
    _INSTALLED.append(True)
    return True


use_unrolled_threefry()
