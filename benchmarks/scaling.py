"""Lanes split over 1 vs 2 CPU devices on this machine: env steps/s and training steps/s, and the scaling.

One child process starts JAX with XLA_FLAGS=--xla_force_host_platform_device_count=2 and times, alternately,
the same total lanes on one device (no mesh) and split over two (hopper_mjx.training.parallel.lane_mesh(2)):
- env-only: a jitted lax.scan of K = train.env_steps_per_iter control steps with zero actions;
- training: `trainer.iteration` (collect K steps, insert, U updates; warm-up 0 so every timed call learns).
Both are counted in control steps per second (lanes * K / s). The scaling efficiency is
(steps/s on 2 devices) / (2 * steps/s on 1 device): 1.0 would be perfect; on a 2-core machine the one-device
program already uses both cores for part of its work, so less than 1 is expected.

    python -m benchmarks.scaling                    # quick preset at 256 lanes
    python -m benchmarks.scaling --lanes 128 512 --json /tmp/s.json

The parent sets XLA_FLAGS for the children only (the forced device count must be set before JAX starts).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from typing import Any

from benchmarks.harness import Benchmark, Case, Plan, enable_compilation_cache, main, progress
from benchmarks.physics import DEVICE_FLAG

DEFAULT_LANES = (256,)
REPS, QUICK_REPS = 8, 4


def case(lanes: int, reps: int) -> dict[str, Any]:
    """Time env-only and training on 1 and 2 devices, alternating, in this (2-device) process."""
    import jax
    import jax.numpy as jnp

    enable_compilation_cache()
    from hopper_mjx.config import PRESETS, replace
    from hopper_mjx.training import make_train, parallel

    assert jax.device_count() == 2, f"expected 2 forced CPU devices, got {jax.devices()}"
    cfg = replace(PRESETS["quick"], train={"lanes": lanes, "warmup_iters": 0})
    k = cfg.train.env_steps_per_iter
    runs: dict[int, dict[str, Any]] = {}
    for devices in (1, 2):
        mesh = parallel.lane_mesh(2) if devices == 2 else None
        trainer = make_train(cfg, mesh=mesh)
        state = trainer.init(jax.random.PRNGKey(0))
        env = trainer.env

        def env_only(env_state: Any, env: Any = env) -> Any:
            zero = jnp.zeros((lanes, env.action_dim))
            return jax.lax.scan(lambda s, _: (env.step(s, zero), None), env_state, None, length=k)[0]

        if mesh is None:
            env_fn = jax.jit(env_only, donate_argnums=0)
        else:
            sharding = trainer.shardings.env
            env_fn = jax.jit(env_only, in_shardings=(sharding,), out_shardings=sharding, donate_argnums=0)
        start = time.perf_counter()
        state, _ = jax.block_until_ready(trainer.iteration(state))
        train_compile = time.perf_counter() - start
        env_state = jax.tree.map(jnp.copy, state.env)  # own buffers: env_fn donates them
        if mesh is not None:
            env_state = jax.device_put(env_state, trainer.shardings.env)
        start = time.perf_counter()
        env_state = jax.block_until_ready(env_fn(env_state))
        env_compile = time.perf_counter() - start
        runs[devices] = {
            "trainer": trainer,
            "state": state,
            "env_fn": env_fn,
            "env_state": env_state,
            "train_s": [],
            "env_s": [],
            "compile_s": round(train_compile + env_compile, 1),
        }
        progress(0, reps)
    for rep in range(reps):
        for run in runs.values():
            start = time.perf_counter()
            run["state"], _ = jax.block_until_ready(run["trainer"].iteration(run["state"]))
            run["train_s"].append(time.perf_counter() - start)
            start = time.perf_counter()
            run["env_state"] = jax.block_until_ready(run["env_fn"](run["env_state"]))
            run["env_s"].append(time.perf_counter() - start)
        progress(rep + 1, reps)
    out: dict[str, Any] = {"lanes": lanes, "control_steps_per_call": k}
    for devices, run in runs.items():
        out[f"env_steps_per_s_{devices}dev"] = round(lanes * k / statistics.median(run["env_s"]), 1)
        out[f"train_steps_per_s_{devices}dev"] = round(lanes * k / statistics.median(run["train_s"]), 1)
        out[f"compile_s_{devices}dev"] = run["compile_s"]
    out["env_scaling_efficiency"] = round(out["env_steps_per_s_2dev"] / (2 * out["env_steps_per_s_1dev"]), 3)
    out["train_scaling_efficiency"] = round(out["train_steps_per_s_2dev"] / (2 * out["train_steps_per_s_1dev"]), 3)
    lanes_per_device = sorted({s.data.shape[0] for s in runs[2]["state"].env.lanes.obs.addressable_shards})
    out["lanes_per_device_2dev"] = lanes_per_device
    return out


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    return case(spec["lanes"], spec["reps"])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--lanes", type=int, nargs="+", default=list(DEFAULT_LANES), metavar="N", help="total lanes")


def plan(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Plan:
    if any(n % 2 for n in args.lanes):
        parser.error("--lanes must be even (they are split over 2 devices)")
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + DEVICE_FLAG).strip()  # inherited by children
    reps = QUICK_REPS if args.quick else REPS
    cases = [
        Case({"lanes": n}, {"lanes": n, "reps": reps}, stall_s=600.0, first_stall_s=900.0, total_s=3600.0)
        for n in args.lanes
    ]
    return Plan(cases, {"xla_flags": DEVICE_FLAG})


BENCHMARK = Benchmark(
    name="scaling",
    module="benchmarks.scaling",
    doc=__doc__ or "",
    plan=plan,
    measure=measure,
    add_arguments=add_arguments,
    short=("env_scaling_efficiency", "train_scaling_efficiency", "hang", "error"),
    columns=(
        ("lanes", "lanes"),
        ("env_steps_per_s_1dev", "env 1 dev"),
        ("env_steps_per_s_2dev", "env 2 dev"),
        ("env_scaling_efficiency", "env eff."),
        ("train_steps_per_s_1dev", "train 1 dev"),
        ("train_steps_per_s_2dev", "train 2 dev"),
        ("train_scaling_efficiency", "train eff."),
        ("hang", "hang"),
    ),
)

if __name__ == "__main__":
    sys.exit(main(BENCHMARK))
