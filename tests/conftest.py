"""Suite-wide fixtures: one persistent compilation cache, and compiled functions shared across tests."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import pytest

REPO = Path(__file__).resolve().parent.parent
jax.config.update("jax_compilation_cache_dir", str(REPO / ".jax_cache"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

from hopper_mjx.config import Config, replace  # noqa: E402
from hopper_mjx.env import HopperEnv  # noqa: E402
from hopper_mjx.sim.robot import load_robot  # noqa: E402

ENV_LANES = 4
MAX_WORKERS = 4  # pytest-xdist workers at most: each compiles the programs its test files share


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """`-n auto` (pyproject's addopts): one worker per core for the default run, which is mostly single-threaded
    compiling; one for a run that selects the long checks, which load every core themselves (train.py, 4096
    lanes) under the suite's 900 s limit per test."""
    if "not slow" not in (config.option.markexpr or ""):
        return 1
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(cores, MAX_WORKERS))


@pytest.fixture(scope="session")
def robot():
    return load_robot()


@pytest.fixture(scope="session")
def baseline_env(robot):
    """The environment with the classical flight controller (no policy needed), shared by the env tests."""
    cfg = replace(Config(), env={"flight_controller": "baseline", "episode_s": 40.0})
    return HopperEnv(cfg, robot)


BASELINE_TRACES: list[int] = []  # one entry per trace of the shared step: retraces show up here


@pytest.fixture(scope="session")
def baseline_step(baseline_env):
    """env.step jitted once for ENV_LANES lanes; every env test calls this one compiled function."""

    def step(state, action):
        BASELINE_TRACES.append(1)
        return baseline_env.step(state, action)

    return jax.jit(step)
