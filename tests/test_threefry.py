"""Random draws lowered unrolled on the CPU (hopper_mjx.threefry): no loop, and the bits of JAX's stock lowering."""

from __future__ import annotations

import json
import subprocess
import sys

import jax
import numpy as np
from jax.extend.random import threefry_2x32

from hopper_mjx.threefry import use_unrolled_threefry

# Draws like the env's and the learner's: splits, folds, uniforms, normals, integers, under vmap.
DRAWS = """
import jax, jax.numpy as jnp, json
def draws(key):
    a, b = jax.random.split(key)
    keys = jax.random.split(jax.random.fold_in(b, 7), 4)
    return [jax.random.uniform(a, (3,)), jax.vmap(lambda k: jax.random.normal(k, (2,)))(keys),
            jax.random.randint(b, (5,), 0, 1000), jax.random.bits(a, (4,))]
out = jax.jit(draws)(jax.random.PRNGKey(2024))
print(json.dumps([jnp.ravel(x).view(jnp.uint32).tolist() for x in out]))
"""


def test_the_cpu_lowering_has_no_loop() -> None:
    assert use_unrolled_threefry()
    text = jax.jit(lambda k: jax.random.uniform(k, (8,))).lower(jax.random.PRNGKey(0)).as_text()
    assert "threefry" in text.lower() or "xor" in text  # the hash is there...
    assert "while" not in text  # ...without JAX's CPU loop


def test_the_same_bits_as_jax_stock_lowering() -> None:
    # Random123's known answer for threefry2x32 (20 rounds).
    key, count = np.array([0x13198A2E, 0x03707344], np.uint32), np.array([0x243F6A88, 0x85A308D3], np.uint32)
    assert [int(v) for v in jax.jit(threefry_2x32)(key, count)] == [0xC4923A9C, 0x483DF7A0]
    # A process that never imports hopper_mjx lowers with JAX's own loop.
    stock = subprocess.run([sys.executable, "-c", DRAWS], capture_output=True, text=True, check=True)
    namespace: dict = {}
    exec(DRAWS.replace("print(", "result = ("), namespace)  # noqa: S102 -- the same source, in this process
    ours = json.loads(namespace["result"])
    assert json.loads(stock.stdout.strip().splitlines()[-1]) == ours
    assert len(ours[3]) == 4 and len(ours[1]) == 8
