"""n-step returns over one collected chunk: each transition sums up to n rewards before it bootstraps.

gamma 0.99 at 100 Hz sees ~1 s ahead, and a one-step critic carries a fall back to the push that caused it one
step per round of target updates; summing n rewards moves that information n steps per round (as in Rainbow,
D4PG and Parallel Q-Learning). The window of a transition stops early at an episode's end (a fall: no bootstrap;
a time limit: bootstrap from the real last observation) and at the chunk's last step, which the next iteration
does not see, so the transitions near a chunk's end sum fewer rewards; `steps` records how many, and the critic
discounts its bootstrap by gamma**steps. The actions after the first are the behaviour policy's, noise
included: the usual small off-policy bias of n-step DDPG, accepted for the shorter credit path.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hopper_mjx.ddpg.learner import Transition


def n_step_transitions(
    chunk: Transition, done: jax.Array, valid: jax.Array, gamma: float, n: int
) -> tuple[Transition, jax.Array]:
    """Turn one-step transitions [K, lanes, ...] (time first, all with steps = 1) into n-step ones.

    done [K, lanes]: the episode ended at that step (fall or time limit; the env reset the lane after it).
    valid [K, lanes]: the step's simulation was finite. A transition is valid when every step it sums is.
    Returns the n-step chunk (same shapes) and its validity.
    """
    k = done.shape[0]

    def ahead(x: jax.Array, i: int) -> jax.Array:
        """x shifted i steps back in time (entry t holds x[t + i]); past the chunk's end: zeros."""
        if i == 0:
            return x
        return jnp.concatenate([x[i:], jnp.zeros((min(i, k), *x.shape[1:]), x.dtype)])[:k]

    reward = jnp.zeros_like(chunk.reward)
    steps = jnp.zeros_like(chunk.reward)
    next_obs, terminated = chunk.next_obs, chunk.terminated
    all_valid = jnp.ones_like(valid)
    is_open = jnp.ones_like(done)  # the window still sums rewards
    in_chunk = jnp.arange(k)[:, None]  # [K, 1] the window's first step
    for i in range(n):
        here = is_open & (in_chunk + i < k)
        reward = reward + jnp.where(here, gamma**i * ahead(chunk.reward, i), 0.0)
        steps = steps + here
        next_obs = jnp.where(here[..., None], ahead(chunk.next_obs, i), next_obs)
        terminated = jnp.where(here, ahead(chunk.terminated, i), terminated)
        all_valid = all_valid & (~here | ahead(valid, i))
        is_open = here & ~ahead(done, i)
    return chunk.replace(reward=reward, next_obs=next_obs, terminated=terminated, steps=steps), all_valid
