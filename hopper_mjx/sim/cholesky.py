"""Cholesky factors and triangular solves of small matrices on the CPU as plain JAX arithmetic, for MJX's Newton.

MJX's Newton solver factors each lane's nv x nv Hessian (nv = 14 here) with `jax.scipy.linalg.cho_factor` and
solves with `cho_solve`. On the CPU JAX hands a batch of them to LAPACK (potrf, trsm) through a batch map over
XLA's intra-op threads, and on this 2-core machine that map deadlocks at 1,024 lanes and more
(shared/design/platform.md; docs/performance.md). Written out row by row, a 14 x 14 factorization is ~500
multiply-adds, and each solve ~100, that XLA fuses and vectorizes across the lanes: no LAPACK call, no thread
hand-off.

`use_unrolled_cholesky()` registers these as the CPU lowerings of `jax.lax.linalg.cholesky_p` and
`triangular_solve_p`, for everything the process compiles afterwards (the registry is JAX's and global):
matrices up to UNROLLED_MAX on a side are unrolled, larger ones go to XLA's own expanders, so neither calls
LAPACK. Results equal LAPACK's to float rounding (`tests/test_cholesky.py`); a matrix that is not positive
definite factors to NaN, as LAPACK's path gives, and the env's non-finite check resets such a lane.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.extend.mlir import ir
from jax.extend.mlir.dialects import chlo, stablehlo
from jax.interpreters import mlir

UNROLLED_MAX = 24  # n; the unrolled factorization grows as n^3 / 6 (14: ~460 multiply-adds, 24: ~2,300)


def unrolled_cholesky(a: jax.Array) -> jax.Array:
    """Lower-triangular L with L @ L^H = a for a batch (..., n, n) of Hermitian positive definite matrices; only
    a's lower triangle is read (as LAPACK's potrf with uplo='L')."""
    n = a.shape[-1]
    low: dict[tuple[int, int], jax.Array] = {}
    for j in range(n):
        diagonal = a[..., j, j] - sum((low[j, k] * jnp.conj(low[j, k]) for k in range(j)), jnp.zeros_like(a[..., j, j]))
        low[j, j] = jnp.sqrt(diagonal)  # NaN where a is not positive definite
        for i in range(j + 1, n):
            off = a[..., i, j] - sum((low[i, k] * jnp.conj(low[j, k]) for k in range(j)), jnp.zeros_like(a[..., i, j]))
            low[i, j] = off / low[j, j]
    zero = jnp.zeros_like(a[..., 0, 0])
    return jnp.stack([jnp.stack([low.get((i, j), zero) for j in range(n)], -1) for i in range(n)], -2)


def unrolled_triangular_solve(
    a: jax.Array,
    b: jax.Array,
    *,
    left_side: bool,
    lower: bool,
    transpose_a: bool,
    conjugate_a: bool,
    unit_diagonal: bool,
) -> jax.Array:
    """x with op(a) @ x = b (left_side) or x @ op(a) = b, a (..., n, n) triangular, by substitution row by row;
    op(a) is a, a^T or a^H, and only a's `lower` (else upper) triangle is read (as LAPACK's trsm)."""
    if conjugate_a:
        a = jnp.conj(a)
    if transpose_a:
        a, lower = jnp.swapaxes(a, -1, -2), not lower
    if not left_side:  # x a = b  <=>  a^T x^T = b^T
        a, lower, b = jnp.swapaxes(a, -1, -2), not lower, jnp.swapaxes(b, -1, -2)
    n = a.shape[-1]
    rows: dict[int, jax.Array] = {}
    for i in range(n) if lower else reversed(range(n)):
        solved = range(i) if lower else range(i + 1, n)
        rest = b[..., i, :] - sum((a[..., i, j, None] * rows[j] for j in solved), jnp.zeros_like(b[..., i, :]))
        rows[i] = rest if unit_diagonal else rest / a[..., i, i, None]
    x = jnp.stack([rows[i] for i in range(n)], -2)
    return x if left_side else jnp.swapaxes(x, -1, -2)


def _cholesky_lowering(ctx: mlir.LoweringRuleContext, operand: ir.Value) -> list[ir.Value]:
    if ctx.avals_in[0].shape[-1] <= UNROLLED_MAX:
        return mlir.lower_fun(unrolled_cholesky, multiple_results=False)(ctx, operand)
    return [stablehlo.cholesky(operand, lower=ir.BoolAttr.get(True))]  # XLA's expander: loops, no LAPACK


def _triangular_solve_lowering(ctx: mlir.LoweringRuleContext, a: ir.Value, b: ir.Value, **params: bool) -> list:
    if ctx.avals_in[0].shape[-1] <= UNROLLED_MAX:
        solve = lambda a, b: unrolled_triangular_solve(a, b, **params)  # noqa: E731
        return mlir.lower_fun(solve, multiple_results=False)(ctx, a, b)
    if params["conjugate_a"] and not params["transpose_a"]:
        a = chlo.conj(a)
    transpose = "NO_TRANSPOSE" if not params["transpose_a"] else "ADJOINT" if params["conjugate_a"] else "TRANSPOSE"
    flags = (ir.BoolAttr.get(params[k]) for k in ("left_side", "lower", "unit_diagonal"))
    return [stablehlo.triangular_solve(a, b, *flags, stablehlo.TransposeAttr.get(transpose))]  # XLA's expander


@functools.cache  # registers once per process
def use_unrolled_cholesky() -> None:
    """Make every Cholesky factor and triangular solve the process compiles for the CPU from now on plain JAX."""
    mlir.register_lowering(jax.lax.linalg.cholesky_p, _cholesky_lowering, platform="cpu")
    mlir.register_lowering(jax.lax.linalg.triangular_solve_p, _triangular_solve_lowering, platform="cpu")
