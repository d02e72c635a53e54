"""hopper_mjx.sim.cholesky: LAPACK's Cholesky factors and triangular solves to float rounding, NaN where LAPACK
gives NaN, and MJX's Newton step compiled with them calls no LAPACK routine."""

import itertools
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hopper_mjx.sim.cholesky import UNROLLED_MAX, unrolled_cholesky, unrolled_triangular_solve, use_unrolled_cholesky


def _spd(n: int, batch: int, seed: int = 0) -> np.ndarray:
    a = np.random.default_rng(seed).normal(size=(batch, n, n))
    return (a @ a.transpose(0, 2, 1) + n * np.eye(n)).astype(np.float32)


def _close(got: np.ndarray, expected: np.ndarray, rtol: float = 2e-6) -> bool:
    return bool(np.allclose(got, expected, rtol=0, atol=rtol * np.abs(expected).max()))


@pytest.mark.parametrize("n", [1, 3, 14, UNROLLED_MAX])
def test_unrolled_factors_equal_numpys_in_float64_to_float32_rounding(n: int) -> None:
    a = _spd(n, 16, seed=n)
    low = np.asarray(jax.jit(unrolled_cholesky)(a))
    assert _close(low, np.linalg.cholesky(a.astype(np.float64)))
    assert np.all(np.triu(low, 1) == 0)
    upper_changed = a + np.triu(np.ones((n, n), np.float32), 1)  # only the lower triangle is read
    assert np.array_equal(np.asarray(jax.jit(unrolled_cholesky)(upper_changed)), low)


def test_a_matrix_that_is_not_positive_definite_gives_nan() -> None:
    a = np.diag([1.0, -1.0, 2.0]).astype(np.float32)
    assert np.isnan(np.asarray(unrolled_cholesky(a))[1:, 1:]).any()


@pytest.mark.parametrize(
    "left_side, lower, transpose_a, unit_diagonal", list(itertools.product((True, False), repeat=4))
)
def test_unrolled_triangular_solves_equal_numpys(left_side: bool, lower: bool, transpose_a: bool, unit_diagonal: bool):
    n, k = 14, 3
    rng = np.random.default_rng(int(left_side) + 2 * lower + 4 * transpose_a + 8 * unit_diagonal)
    a = (rng.normal(size=(5, n, n)) + 4 * np.eye(n)).astype(np.float32)  # only one triangle is read
    b = rng.normal(size=(5, n, k) if left_side else (5, k, n)).astype(np.float32)
    tri = np.tril(a) if lower else np.triu(a)
    if unit_diagonal:  # the diagonal is taken as ones, whatever a holds there
        tri = tri * (1 - np.eye(n)) + np.eye(n)
    op = np.swapaxes(tri, -1, -2) if transpose_a else tri  # op(a)
    if left_side:  # op(a) x = b
        expected = np.linalg.solve(op, b)
    else:  # x op(a) = b  <=>  op(a)^T x^T = b^T
        expected = np.swapaxes(np.linalg.solve(np.swapaxes(op, -1, -2), np.swapaxes(b, -1, -2)), -1, -2)
    flags = dict(
        left_side=left_side, lower=lower, transpose_a=transpose_a, conjugate_a=False, unit_diagonal=unit_diagonal
    )
    assert _close(np.asarray(unrolled_triangular_solve(a, b, **flags)), expected, rtol=2e-5)


@pytest.mark.parametrize("n", [14, UNROLLED_MAX + 6])
def test_the_registered_lowerings_call_no_lapack_and_keep_jaxs_results(n: int) -> None:
    a, b = _spd(n, 8, seed=100 + n), np.random.default_rng(n).normal(size=(8, n)).astype(np.float32)

    def factor_and_solve(a, b, scale):
        factor = jax.scipy.linalg.cho_factor(a * scale, lower=True)
        return jnp.tril(factor[0]), jax.scipy.linalg.cho_solve(factor, b)

    lapack = [np.asarray(x) for x in jax.jit(jax.vmap(factor_and_solve, (0, 0, None)))(a, b, 1.0)]
    use_unrolled_cholesky()
    ours = jax.jit(jax.vmap(lambda a, b: factor_and_solve(a, b, 2.0)))  # a new trace, lowered after the install
    assert not re.findall(r'custom_call_target="lapack_', ours.lower(a, b).compile().as_text())
    low, x = (np.asarray(v) for v in ours(a, b))
    assert _close(low, lapack[0] * np.sqrt(2.0)) and _close(x, lapack[1] / 2.0, rtol=2e-5)


def test_mjxs_newton_step_calls_no_lapack(robot) -> None:
    from hopper_mjx.sim.engine import mjx

    assert robot.mjx_model.opt.solver == 2  # mjSOL_NEWTON: the default (RobotConfig.mjx_solver)
    lanes = jax.vmap(lambda _: mjx.make_data(robot.mjx_model))(jnp.arange(4))
    compiled = jax.jit(jax.vmap(lambda d: mjx.step(robot.mjx_model, d))).lower(lanes).compile().as_text()
    assert not re.findall(r'custom_call_target="lapack_', compiled)


def test_an_unknown_mjx_solver_is_a_clear_error(robot) -> None:
    from hopper_mjx.config import ConfigError
    from hopper_mjx.sim.robot import put_mjx_model

    with pytest.raises(ConfigError, match="MJX's solver must be one of .*'pgs'"):
        put_mjx_model(robot.mj_model, "jax", solver="pgs")
