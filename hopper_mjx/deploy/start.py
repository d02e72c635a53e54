"""eval.py's initial state for a seed, so a stock-MuJoCo run and eval.py start seed for seed from the same state.

The state is drawn by the env's JAX PRNG (env.initial_state), so this one function imports JAX, when called:
the controller itself (hopper_mjx.deploy.controller) never does.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from hopper_mjx.config import Config


def initial_state(cfg: Config, seed: int, duration_s: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel) of eval.py's lane for `seed` under the policy's config `cfg` (float32, as the env holds them)."""
    import jax  # noqa: PLC0415 -- JAX only here, for the env's PRNG

    from hopper_mjx.control.disturbances import fixed_schedule  # noqa: PLC0415
    from hopper_mjx.env import HopperEnv  # noqa: PLC0415
    from hopper_mjx.evaluation.setup import eval_config  # noqa: PLC0415

    base = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, physics="mjx"))  # the start alone: no C lanes
    env = HopperEnv(eval_config(cfg.env.flight_controller, duration_s, base))
    lane = env.reset(jax.random.PRNGKey(seed), 1, fixed_schedule(1)).lanes
    return np.asarray(lane.data.qpos[0]), np.asarray(lane.data.qvel[0])
