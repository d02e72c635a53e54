"""Where one physics substep of the `mujoco-c` backend goes: MuJoCo's C step, the host copies, and the rest.

The env step of the quick preset (random actions in [-1, 1], resets on) and bare physics (make_physics_step,
zero torques) each run as a jitted lax.scan of K = 20 control steps (100 substeps) on N lanes. The C
stepper's own clock (`CStep.timings`) splits the time spent inside its host callback into copy_in (the
packed float32 inputs into MuJoCo's float64 state), c_step (`mujoco.batch.Batch.step`, one thread per core)
and copy_out; everything else per substep is "outside": XLA's kernels (controllers, resets, reward,
observation, actor-free here) plus JAX's callback machinery (turning buffers into arrays and back). MuJoCo's
own batch stepping of the same lanes and the same number of steps, timed in the same rounds, is c_alone:
c_step - c_alone is what MuJoCo loses by being called from inside XLA (threads woken per call, caches).
The callback bridge is the one split here (robot.c_bridge='callback'); the same env through the FFI handler
(c_bridge='ffi', the default) is timed in the same rounds as one number per substep (env_ffi_total_ms), and so
is that env without its auto-reset (env_ffi_no_reset_*: every lane stepped on past its end), which bounds what
faster resets could give (issue 47, item 3).

    python -m benchmarks.substep --quick --json /tmp/s.json   # 128 lanes, a smoke run
    python -m benchmarks.substep                              # 128 and 1024 lanes
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from typing import Any

from benchmarks.harness import Benchmark, Case, Plan, enable_compilation_cache, main, progress

CONTROL_STEPS = 20  # one training iteration's K
FULL_LANES, QUICK_LANES = (128, 1024), (128,)
FULL_REPS, QUICK_REPS = 8, 3
PARTS = ("copy_in", "c_step", "copy_out")


def case(lanes: int, reps: int, seed: int) -> dict[str, Any]:
    """One lane count: both scans compiled and warmed up, then `reps` rounds of env, bare physics, C alone."""
    enable_compilation_cache()
    import jax
    import jax.numpy as jnp
    from mujoco.batch import Batch

    from hopper_mjx.config import PRESETS, replace
    from hopper_mjx.env import HopperEnv
    from hopper_mjx.sim.physics import make_physics_step

    env = HopperEnv(replace(PRESETS["quick"], robot={"physics": "mujoco-c", "c_bridge": "callback"}))
    stepper, n_sub = env._physics_step, env.n_substeps
    substeps = CONTROL_STEPS * n_sub

    def env_scan_of(step: Any) -> Any:
        """K control steps of `step` under random actions drawn from `key` (the same actions for every env)."""

        def env_scan(state: Any, key: jax.Array) -> Any:
            def body(s: Any, k: jax.Array) -> tuple[Any, jax.Array]:
                action = jax.random.uniform(k, (lanes, env.action_dim), minval=-1.0, maxval=1.0)
                s = step(s, action)
                return s, jnp.sum(s.lanes.terminated | s.lanes.truncated)

            state, ended = jax.lax.scan(body, state, jax.random.split(key, CONTROL_STEPS))
            return state, jnp.sum(ended)  # lanes that ended in the K steps

        return jax.jit(env_scan)

    physics_step = make_physics_step(env.robot, n_sub)

    def physics_scan(data: Any, ground_pos: jax.Array, ground_quat: jax.Array) -> Any:
        zeros, ctrl = jnp.zeros((lanes, 3)), jnp.zeros((lanes, env.robot.mj_model.nu))
        body = lambda d, _: (physics_step(d, ctrl, zeros, ground_pos, ground_quat), None)  # noqa: E731
        return jax.lax.scan(body, data, None, length=CONTROL_STEPS)[0]

    env_run, physics_run = env_scan_of(env.step), jax.jit(physics_scan)
    # The same env through the FFI handler (robot.c_bridge='ffi', the default where it builds): one number per
    # substep, since no Python runs inside it to split the time. And the same without the auto-reset (the step's
    # lanes, each stepped on past its end): what resetting the lanes that ended costs.
    ffi_env = HopperEnv(replace(env.cfg, robot={"c_bridge": "ffi"}))

    def without_resets(state: Any, action: jax.Array) -> Any:
        return state.replace(lanes=jax.vmap(ffi_env.step_lane)(state.lanes, action)[0])

    ffi_run, ffi_no_reset_run = env_scan_of(ffi_env.step), env_scan_of(without_resets)
    state = env.reset(jax.random.PRNGKey(seed), lanes)
    for i in range(3):  # compile, then lanes spread over flight and stance
        state = jax.block_until_ready(env_run(state, jax.random.PRNGKey(i)))[0]
    physics_args = (state.lanes.data, state.lanes.ground_pos, state.lanes.ground_quat)
    jax.block_until_ready(physics_run(*physics_args))
    jax.block_until_ready(ffi_run(state, jax.random.PRNGKey(0)))
    jax.block_until_ready(ffi_no_reset_run(state, jax.random.PRNGKey(0)))
    progress(0, reps)

    batch = Batch(env.robot.mj_model, nsim=lanes, nthread=stepper.threads)
    start_state = {f: jax.device_get(getattr(state.lanes.data, f)).astype("float64") for f in ("qpos", "qvel")}
    fields = {f: batch.bind(f) for f in start_state}

    def timed(call: Any, *args: Any) -> tuple[float, dict[str, float]]:
        stepper.timings = {}
        begin = time.perf_counter()
        jax.block_until_ready(call(*args))
        seconds, parts = time.perf_counter() - begin, stepper.timings
        stepper.timings = None
        return seconds, parts

    rounds: dict[str, list[dict[str, float]]] = {"env": [], "physics": []}
    c_alone, ended = [], []
    ffi_s: dict[str, list[float]] = {"env_ffi": [], "env_ffi_no_reset": []}
    for i in range(reps):
        seconds, parts = timed(env_run, state, jax.random.PRNGKey(100 + i))
        rounds["env"].append({"total": seconds, **parts})
        seconds, parts = timed(physics_run, *physics_args)
        rounds["physics"].append({"total": seconds, **parts})
        counts = {}
        for name, run in (("env_ffi", ffi_run), ("env_ffi_no_reset", ffi_no_reset_run)):
            begin = time.perf_counter()
            _, counts[name] = jax.block_until_ready(run(state, jax.random.PRNGKey(100 + i)))
            ffi_s[name].append(time.perf_counter() - begin)
        ended.append(int(counts["env_ffi"]))  # without resets, an ended lane would count again each step
        for name, value in start_state.items():
            fields[name][...] = value
        begin = time.perf_counter()
        batch.step(nstep=substeps)
        c_alone.append(time.perf_counter() - begin)
        progress(i + 1, reps)

    def per_substep_ms(values: list[float]) -> float:
        return round(1e3 * statistics.median(values) / substeps, 4)

    result: dict[str, Any] = {"lanes": lanes, "substeps_per_round": substeps, "reps": reps}
    result["c_alone_ms"] = per_substep_ms(c_alone)
    for loop, rows in rounds.items():
        assert all(r["calls"] == substeps for r in rows), "one host callback per physics substep"
        for part in ("total", *PARTS):
            result[f"{loop}_{part}_ms"] = per_substep_ms([r[part] for r in rows])
        outside = [r["total"] - sum(r[p] for p in PARTS) for r in rows]
        result[f"{loop}_outside_ms"] = per_substep_ms(outside)
        result[f"{loop}_c_share"] = round(statistics.median(r["c_step"] / r["total"] for r in rows), 3)
        result[f"{loop}_to_c_alone"] = round(
            statistics.median(c / r["total"] for c, r in zip(c_alone, rows, strict=True)), 3
        )
    for name, times in ffi_s.items():
        result[f"{name}_total_ms"] = per_substep_ms(times)
        result[f"{name}_to_c_alone"] = round(statistics.median(c / f for c, f in zip(c_alone, times, strict=True)), 3)
    result["ended_per_control_step"] = round(statistics.mean(ended) / CONTROL_STEPS, 2)  # in the FFI env's rounds
    return result


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    return case(spec["lanes"], spec["reps"], spec["seed"])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--lanes", type=int, nargs="+", metavar="N", help="lane counts (default 128 1024; quick 128)")
    parser.add_argument("--reps", type=int, help=f"timed rounds (default {FULL_REPS}, quick {QUICK_REPS})")


def plan(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Plan:
    reps = args.reps or (QUICK_REPS if args.quick else FULL_REPS)
    cases = []
    for lanes in args.lanes or (QUICK_LANES if args.quick else FULL_LANES):
        stall, first = 300.0 + 0.1 * lanes, 600.0 + 0.1 * lanes  # a cold compile of the env scan is ~1 min here
        cases.append(
            Case({"lanes": lanes}, {"lanes": lanes, "reps": reps, "seed": 0}, stall, first, first + stall * reps)
        )
    return Plan(cases, {"control_steps": CONTROL_STEPS})


BENCHMARK = Benchmark(
    name="substep",
    module="benchmarks.substep",
    doc=__doc__ or "",
    plan=plan,
    measure=measure,
    add_arguments=add_arguments,
    short=("env_total_ms", "env_c_step_ms", "env_outside_ms", "c_alone_ms", "hang", "error"),
    columns=(
        ("lanes", "lanes"),
        ("c_alone_ms", "C alone ms"),
        ("env_total_ms", "env ms"),
        ("env_c_step_ms", "env: C step"),
        ("env_copy_in_ms", "copy in"),
        ("env_copy_out_ms", "copy out"),
        ("env_outside_ms", "outside"),
        ("physics_total_ms", "bare physics ms"),
        ("physics_outside_ms", "bare: outside"),
        ("env_to_c_alone", "env speed / C alone"),
        ("env_ffi_total_ms", "env ms, FFI"),
        ("env_ffi_to_c_alone", "FFI env speed / C alone"),
        ("env_ffi_no_reset_to_c_alone", "FFI, no resets / C alone"),
        ("ended_per_control_step", "lanes ended per control step"),
        ("hang", "hang"),
    ),
)

if __name__ == "__main__":
    sys.exit(main(BENCHMARK))
