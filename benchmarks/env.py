"""What the environment costs over bare physics: HopperEnv.step against make_physics_step, same substeps,
on each physics backend (--physics mjx mujoco-c).

Both run a jitted lax.scan of 10 control steps over N lanes and are counted in physics steps per second
(lanes * n_substeps * 10 / s). The environment gets zero actions (the jump controller and the stance arm PD
still act, lanes that end are reset); bare physics gets zero torques. Both start from the same states,
taken after a few untimed environment scans so that lanes are spread over flight and stance (a fresh reset
drops every lane from ~0.2 m: the first ~20 control steps would be all flight). Env and physics scans are
timed alternately; overhead_pct is the median of the paired ratios, which cancels most of the load drift
of a shared machine (overhead_pct_best, min over min, is the cross-check).

The goal being measured: the env step costs at most 15% over bare physics (overhead_pct <= 15).

    python -m benchmarks.env --quick --json /tmp/e.json    # N = 256, smoke run
    python -m benchmarks.env                               # N = 1024, 4096

Each lane count runs in a child process; one that stops making progress is killed and reported as a hang.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from typing import Any

import numpy as np

from benchmarks.harness import Benchmark, Case, Plan, enable_compilation_cache, main, progress

CONTROL_STEPS = 10  # control steps per timed scan
GOAL_PCT = 15.0
FULL_LANES, QUICK_LANES = (1024, 4096), (256,)
FULL_REPS, QUICK_REPS = 5, 6
WARMUP_SCANS = 3  # untimed env scans (30 control steps) before timing


def _toe_contacts(robot: Any, sensordata: Any) -> int:
    """Lanes whose toe touch sensor reads a force: the solver's cost follows the number of lanes in contact."""
    return int(np.sum(np.asarray(robot.ids.sensor(sensordata, "toe_touch", 1))[..., 0] > 0.0))


def case(lanes: int, reps: int, warmup_scans: int, seed: int, physics: str = "mjx") -> dict[str, Any]:
    """One lane count: compile both scans, warm up, then `reps` alternating timed scans of each."""
    enable_compilation_cache()
    import jax
    import jax.numpy as jnp

    from hopper_mjx.config import Config, replace
    from hopper_mjx.env import HopperEnv
    from hopper_mjx.sim.physics import lane_is_finite, make_physics_step

    env = HopperEnv(replace(Config(), robot={"physics": physics}))
    robot, n_sub = env.robot, env.n_substeps
    device = jax.devices()[0]

    def env_scan(state: Any, actions: jax.Array) -> tuple[Any, jax.Array]:
        def body(s: Any, _: None) -> tuple[Any, jax.Array]:
            s = env.step(s, actions)
            return s, s.metrics["episodes"]

        state, episodes = jax.lax.scan(body, state, None, length=CONTROL_STEPS)
        return state, jnp.sum(episodes)

    physics_step = make_physics_step(robot, n_substeps=n_sub)

    def physics_scan(data: Any, ctrl: jax.Array, push: jax.Array, ground_pos: jax.Array, ground_quat: jax.Array) -> Any:
        def body(d: Any, _: None) -> tuple[Any, None]:
            return physics_step(d, ctrl, push, ground_pos, ground_quat), None

        return jax.lax.scan(body, data, None, length=CONTROL_STEPS)[0]

    env_run, physics_run = jax.jit(env_scan), jax.jit(physics_scan)
    # Committed inputs: the scans' outputs are committed, and a mixed input would compile a second time.
    state = jax.device_put(env.reset(jax.random.PRNGKey(seed), lanes), device)
    actions = jax.device_put(jnp.zeros((lanes, env.action_dim)), device)

    start = time.perf_counter()
    state, _ = jax.block_until_ready(env_run(state, actions))
    env_compile_s = time.perf_counter() - start
    progress(0, reps)
    for _ in range(max(0, warmup_scans - 1)):
        state, _ = jax.block_until_ready(env_run(state, actions))
        progress(0, reps)

    lanes_state = state.lanes
    physics_inputs = jax.device_put(
        (
            jnp.zeros((lanes, robot.mj_model.nu)),
            jnp.zeros((lanes, 3)),
            lanes_state.ground_pos,
            lanes_state.ground_quat,
        ),
        device,
    )
    data = jax.device_put(lanes_state.data, device)
    contacts_start = _toe_contacts(robot, state.lanes.data.sensordata)
    start = time.perf_counter()
    data = jax.block_until_ready(physics_run(data, *physics_inputs))
    physics_compile_s = time.perf_counter() - start
    progress(0, reps)

    env_s, physics_s, episodes = [], [], 0
    for i in range(reps):
        start = time.perf_counter()
        state, ended = jax.block_until_ready(env_run(state, actions))
        env_s.append(time.perf_counter() - start)
        episodes += int(ended)
        start = time.perf_counter()
        data = jax.block_until_ready(physics_run(data, *physics_inputs))
        physics_s.append(time.perf_counter() - start)
        progress(i + 1, reps)

    steps = lanes * n_sub * CONTROL_STEPS
    env_med, physics_med = statistics.median(env_s), statistics.median(physics_s)
    # Each env scan is timed right beside a physics scan, so their ratio sees the same machine load; the
    # median of those paired ratios is the headline, best-of (min / min) the cross-check.
    overhead = 100.0 * (statistics.median([e / p for e, p in zip(env_s, physics_s, strict=True)]) - 1.0)
    overhead_best = 100.0 * (min(env_s) / min(physics_s) - 1.0)
    return {
        "physics": physics,
        "physics_steps_per_s": round(steps / physics_med, 1),
        "env_steps_per_s": round(steps / env_med, 1),
        "overhead_pct": round(overhead, 1),
        "overhead_pct_best": round(overhead_best, 1),
        "meets_goal": overhead <= GOAL_PCT,
        "env_sim_lane_s_per_s": round(steps / env_med * robot.mj_model.opt.timestep, 2),
        "n_substeps": n_sub,
        "control_steps_per_scan": CONTROL_STEPS,
        "reps": reps,
        "env_median_scan_s": round(env_med, 4),
        "physics_median_scan_s": round(physics_med, 4),
        "env_scan_s": [round(x, 4) for x in env_s],
        "physics_scan_s": [round(x, 4) for x in physics_s],
        "env_compile_s": round(env_compile_s, 2),
        "physics_compile_s": round(physics_compile_s, 2),
        "contact_lanes_at_start": contacts_start,
        "env_contact_lanes_end": _toe_contacts(robot, state.lanes.data.sensordata),
        "physics_contact_lanes_end": _toe_contacts(robot, data.sensordata),
        "env_episodes_ended_while_timed": episodes,
        "physics_nonfinite_lanes": int(lanes - np.asarray(lane_is_finite(data)).sum()),
    }


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    return case(spec["lanes"], spec["reps"], spec["warmup_scans"], spec["seed"], spec["physics"])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--lanes", type=int, nargs="+", metavar="N", help="lane counts (default 1024 4096; quick 256)")
    parser.add_argument("--reps", type=int, help=f"timed scans of each kind (default {FULL_REPS}, quick {QUICK_REPS})")
    parser.add_argument(
        "--physics", nargs="+", default=["mjx", "mujoco-c"], help="backends (robot.physics; default mjx mujoco-c)"
    )


def plan(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Plan:
    from hopper_mjx.config import PHYSICS_BACKENDS  # light: no JAX work in the parent

    if set(args.physics) - set(PHYSICS_BACKENDS):
        parser.error(
            f"unknown --physics {sorted(set(args.physics) - set(PHYSICS_BACKENDS))}; choose from {PHYSICS_BACKENDS}"
        )
    lanes_list = args.lanes or (QUICK_LANES if args.quick else FULL_LANES)
    reps = args.reps or (QUICK_REPS if args.quick else FULL_REPS)
    cases = []
    for lanes in lanes_list:
        for physics in args.physics:
            spec = {"lanes": lanes, "reps": reps, "warmup_scans": WARMUP_SCANS, "seed": 0, "physics": physics}
            stall = 180.0 + 0.15 * lanes  # one scan at 4096 lanes is ~1 min here; a deadlock is forever
            first = 400.0 + 0.15 * lanes  # cold compile of the env scan (~1 min) plus the first run
            total = first + stall * (WARMUP_SCANS + 2 * reps + 2)
            cases.append(Case({"physics": physics, "lanes": lanes}, spec, stall, first, total))
    return Plan(cases, {"goal_overhead_pct": GOAL_PCT})


BENCHMARK = Benchmark(
    name="env",
    module="benchmarks.env",
    doc=__doc__ or "",
    plan=plan,
    measure=measure,
    add_arguments=add_arguments,
    short=("physics_steps_per_s", "env_steps_per_s", "overhead_pct", "hang", "error"),
    columns=(
        ("physics", "backend"),
        ("lanes", "lanes"),
        ("physics_steps_per_s", "physics steps/s"),
        ("env_steps_per_s", "env (physics steps/s)"),
        ("overhead_pct", "overhead %"),
        ("meets_goal", f"<= {GOAL_PCT:.0f}%"),
        ("contact_lanes_at_start", "lanes in contact"),
        ("env_compile_s", "env compile s"),
        ("peak_rss_mb", "peak RSS MiB"),
        ("hang", "hang"),
    ),
)

if __name__ == "__main__":
    sys.exit(main(BENCHMARK))
