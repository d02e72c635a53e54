"""Physics throughput of the hopper: MJX (jax, warp) and physics='mujoco-c' (MuJoCo C called from the jitted
step through its FFI handler, "jax+mujoco-c", and through the pure_callback, "jax+mujoco-c-callback": robot.c_bridge)
against MuJoCo's own C stepping (mujoco.batch, 2 threads) on the same MjModel.

Every backend steps the same lanes (the robot's rest pose lifted 0.2 m, small random tilt, speed and arm
angles) under the same bounded random torques (|T1| <= 3 N*m, |T2|, |T3| <= 1 N*m, new each call), one
call = one control period of `n_substeps` physics steps. Reported: physics steps per second over all
lanes, simulated lane-seconds per wall second, compile time, peak RSS, and lanes that went non-finite
(for MuJoCo C also the lanes its instability check silently reset). Each backend runs in its own process, one
after another; the `mjx-jax|mujoco-c` case times MJX and MuJoCo's C batch in one process, a call of each in
turn from the same lanes, so that its ratio (the median of the rounds' ratios) does not see this machine's drift.

    python -m benchmarks.physics --quick --json /tmp/p.json     # smoke run, ~2 minutes on 2 cores
    python -m benchmarks.physics                                # N = 256, 1024, 4096
    python -m benchmarks.physics --lanes 1024 --warmup-calls 30 # one size, timed after the lanes land

(`python -m benchmarks.solver` times MJX's solver settings with this module's cases.)

Each case runs in a child process; one that stops making progress (the batched-Cholesky deadlock of
shared/design/platform.md) is killed and recorded as "hang": true.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from benchmarks.harness import Benchmark, Case, Plan, enable_compilation_cache, main, progress, time_calls
from hopper_mjx.cli import DEVICE_COUNT_FLAG

N_SUBSTEPS = 5
LIFT = 0.2  # m above the rest pose
T1_MAX, ARM_MAX = 3.0, 1.0  # N*m, random torque bounds
FULL_LANES = (256, 1024, 4096)
QUICK_LANES = (256, 1024)
FULL_CALLS, QUICK_CALLS = 20, 10
SINGLE_CALLS_FULL, SINGLE_CALLS_QUICK = 10000, 2000  # the loop is fast: run it long enough to time


# ----- inputs shared by every backend -----


def initial_states(model: Any, lanes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel), float64 (lanes, nq) / (lanes, nv): rest pose lifted LIFT m, small random perturbations.

    Only the free joint and the arms are perturbed: moving a rhombus hinge alone would open the loop that
    the joint equalities close, and the solver's first steps would be measuring that instead.
    """
    import mujoco

    rng = np.random.default_rng(seed)
    qpos = np.tile(np.asarray(model.qpos0, np.float64), (lanes, 1))
    qvel = np.zeros((lanes, model.nv))
    qpos[:, 0:2] += rng.uniform(-0.01, 0.01, (lanes, 2))
    qpos[:, 2] += LIFT + rng.uniform(-0.01, 0.01, lanes)
    heading = rng.uniform(0.0, 2.0 * math.pi, lanes)
    tilt = np.deg2rad(rng.uniform(0.0, 2.0, lanes))
    qpos[:, 3] = np.cos(tilt / 2)
    qpos[:, 4] = np.sin(tilt / 2) * np.cos(heading)
    qpos[:, 5] = np.sin(tilt / 2) * np.sin(heading)
    qpos[:, 6] = 0.0
    qvel[:, 0:3] = rng.normal(0.0, 0.05, (lanes, 3))
    qvel[:, 3:6] = rng.normal(0.0, 0.1, (lanes, 3))
    for name in ("arm1", "arm2"):
        joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        qpos[:, model.jnt_qposadr[joint]] += rng.uniform(-0.1, 0.1, lanes)
    return qpos, qvel


def random_torques(robot: Any, calls: int, lanes: int, seed: int) -> np.ndarray:
    """(calls, lanes, nu) controls: T1 on the four-link within +-T1_MAX, arm torques within +-ARM_MAX."""
    rng = np.random.default_rng(seed + 1)
    ids = robot.ids
    ctrl = np.zeros((calls, lanes, robot.mj_model.nu))
    ctrl[..., ids.fourlink_act] = rng.uniform(-T1_MAX, T1_MAX, (calls, lanes))
    ctrl[..., ids.arm1_act] = rng.uniform(-ARM_MAX, ARM_MAX, (calls, lanes))
    ctrl[..., ids.arm2_act] = rng.uniform(-ARM_MAX, ARM_MAX, (calls, lanes))
    return ctrl


def _finite_lanes(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """The criterion of hopper_mjx.sim.physics.lane_is_finite, on NumPy arrays."""
    finite = np.all(np.isfinite(qpos), axis=-1) & np.all(np.isfinite(qvel), axis=-1)
    with np.errstate(invalid="ignore"):
        return finite & np.all(np.abs(qvel) < 1e4, axis=-1)


def contact_lanes(robot: Any, sensordata: np.ndarray) -> int:
    """Lanes whose toe touches the ground (touch sensor > 0): the solver's cost depends on how many do."""
    return int(np.sum(robot.ids.sensor(sensordata, "toe_touch", 1)[..., 0] > 0.0))


def toe_depths(robot: Any, sensordata: np.ndarray) -> np.ndarray:
    """How far each lane's toe sphere is below the (flat, z = 0) ground, m; positive = penetration.

    A too-small solver iteration cap shows up here (soft, sinking contacts) long before it shows up as NaN.
    """
    radius = float(robot.mj_model.geom_size[robot.ids.toe_geom][0])
    return radius - robot.ids.sensor(sensordata, "toe_pos", 3)[..., 2]


def _quality(robot: Any, sensordata: np.ndarray) -> dict[str, Any]:
    depth = toe_depths(robot, np.asarray(sensordata, np.float64))
    with np.errstate(invalid="ignore"):
        return {
            "contact_lanes_end": contact_lanes(robot, sensordata),
            "toe_sunk_lanes": int(np.sum(depth > 0.01)),  # toe more than 1 cm into the ground
            "max_toe_depth_m": round(float(np.nanmax(depth)), 4),
        }


def _rates(result: dict[str, Any], lanes: int, calls: int, seconds: float, dt: float) -> dict[str, Any]:
    steps_per_s = lanes * N_SUBSTEPS * calls / seconds if seconds > 0 else None
    result["steps_per_s"] = round(steps_per_s, 1) if steps_per_s else None
    result["sim_lane_s_per_s"] = round(steps_per_s * dt, 2) if steps_per_s else None  # lane-seconds / wall second
    return result


# ----- child cases -----

DEVICE_FLAG = f"{DEVICE_COUNT_FLAG}=2"  # a "devices": 2 case's CPU devices


def lane_split() -> Any:
    """The sharding of a leading (lane) axis over the process's first two devices (as training splits it)."""
    from jax.sharding import NamedSharding, PartitionSpec

    from hopper_mjx.training.parallel import LANES, lane_mesh

    return NamedSharding(lane_mesh(2), PartitionSpec(LANES))


def split_over_devices(tree: Any) -> Any:
    """`tree` with its leading (lane) axis split over the process's first two devices."""
    import jax

    return jax.device_put(tree, lane_split())


def _mjx_stepper(case: dict[str, Any]) -> tuple[Any, Callable[[Any, int], Any], Any]:
    """(robot, call, data): `make_physics_step` on the case's backend over its lanes; call(data, i) is call i."""
    enable_compilation_cache()
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from hopper_mjx.config import RobotConfig
    from hopper_mjx.sim.physics import make_physics_step
    from hopper_mjx.sim.robot import load_robot

    lanes, calls, impl, warmup = case["lanes"], case["calls"], case["impl"], case.get("warmup", 0)
    overrides = {
        k: case[k] for k in ("solver_iterations", "ls_iterations", "mjx_solver", "physics", "c_bridge") if k in case
    }
    if "ls_iterations" in overrides:  # a solver setting: MJX's line search too
        overrides["mjx_ls_iterations"] = overrides["ls_iterations"]
    if "solver_iterations" in overrides:  # and MJX's iterations
        overrides["mjx_solver_iterations"] = overrides["solver_iterations"]
    robot = load_robot(RobotConfig(impl=impl, **overrides))
    model = robot.mj_model
    step = make_physics_step(robot, n_substeps=N_SUBSTEPS)

    qpos, qvel = initial_states(model, lanes, case["seed"])
    ctrl = [jnp.asarray(c, jnp.float32) for c in random_torques(robot, warmup + calls + 1, lanes, case["seed"])]
    push = jnp.zeros((lanes, 3))
    ground_pos = jnp.zeros((lanes, 3))
    ground_quat = jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (lanes, 1))
    if impl == "warp":  # MJX-Warp's contact buffer is shared by all lanes; its default silently drops contacts
        template = mjx.make_data(robot.mj_model, impl="warp", naconmax=2 * lanes)  # warp: from the MjModel
    else:
        template = mjx.make_data(robot.mjx_model)
    data = jax.vmap(lambda q, v: template.replace(qpos=q, qvel=v))(
        jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32)
    )
    # Commit every input to the device: vmap's output mixes committed and uncommitted leaves, and the step's
    # own (committed) output would then lower differently and compile a second time on the second call. With
    # "devices": 2 the lanes are split over two CPU devices, as `python train.py` runs MJX (cli.split_over_cpu_cores).
    place = lane_split() if case.get("devices", 1) == 2 else jax.devices()[0]
    data, push, ground_pos, ground_quat = jax.device_put((data, push, ground_pos, ground_quat), place)
    ctrl = jax.device_put(ctrl, place)
    data = jax.block_until_ready(data)

    def call(d: Any, i: int) -> Any:
        return step(d, ctrl[i], push, ground_pos, ground_quat)

    return robot, call, data


def case_mjx(case: dict[str, Any]) -> dict[str, Any]:
    """`make_physics_step` over N lanes, `calls` consecutive calls after compiling."""
    import mujoco

    from hopper_mjx.sim.physics import lane_is_finite

    lanes, calls, warmup = case["lanes"], case["calls"], case.get("warmup", 0)
    robot, call, data = _mjx_stepper(case)
    model = robot.mj_model
    stepped_model = model if robot.cfg.physics == "mujoco-c" else robot.mjx_model  # its solver options
    data, timing = time_calls(call, data, calls, budget_s=case.get("budget_s"), warmup=warmup)
    done = len(timing.call_s)
    finite = np.asarray(lane_is_finite(data))
    torso_z = np.asarray(data.qpos[:, 2])
    result = {
        **timing.summary(),
        "nonfinite_lanes": int(lanes - finite.sum()),
        **_quality(robot, np.asarray(data.sensordata)),
        "warmup_calls": warmup,
        "solver": mujoco.mjtSolver(int(stepped_model.opt.solver)).name.removeprefix("mjSOL_").lower(),
        "solver_iterations": int(stepped_model.opt.iterations),
        "ls_iterations": int(stepped_model.opt.ls_iterations),
        "sim_s": round((warmup + done + 1) * N_SUBSTEPS * model.opt.timestep, 3),  # incl. the compile call
        "completed": done == calls,
        "fallen_lanes": int(np.sum(torso_z < 0.05)),  # torso near or under the ground (only the toe collides)
    }
    return _rates(result, lanes, done, timing.total_s, model.opt.timestep)


def _c_batch_stepper(
    robot: Any, batch: Any, qpos0: np.ndarray, qvel0: np.ndarray, ctrl: np.ndarray
) -> tuple[Callable[[int], None], Callable[[int], dict[str, Any]]]:
    """(call, health) of a `mujoco.batch.Batch` set to (qpos0, qvel0): call(i) steps N_SUBSTEPS under ctrl[i];
    health(calls) after that many calls: the lanes that went bad (non-finite, reset by MuJoCo, or in an error)
    and where the toes are."""
    import mujoco

    qpos, qvel, ctl, sim_time = batch.bind("qpos"), batch.bind("qvel"), batch.bind("ctrl"), batch.bind("time")
    qpos[:] = qpos0
    qvel[:] = qvel0
    errors: set[int] = set()
    timestep = robot.mj_model.opt.timestep

    def call(i: int) -> None:
        ctl[:] = ctrl[i]
        try:
            batch.step(nstep=N_SUBSTEPS)
        except mujoco.batch.SimulationError as error:  # those lanes keep their state; count them
            errors.update(int(k) for k in error.ids)

    def health(calls: int) -> dict[str, Any]:
        # mj_step's instability check resets a diverging simulation (time back to 0) instead of leaving NaN.
        reset = np.asarray(sim_time) < calls * N_SUBSTEPS * timestep - 0.5 * timestep
        bad = ~_finite_lanes(np.asarray(qpos), np.asarray(qvel)) | reset
        bad[list(errors)] = True
        return {
            "nonfinite_lanes": int(bad.sum()),
            "reset_lanes": int(reset.sum()),
            "error_lanes": len(errors),
            **_quality(robot, np.asarray(batch.bind("sensordata"))),
        }

    return call, health


def case_c_batch(case: dict[str, Any]) -> dict[str, Any]:
    """MuJoCo's C stepping over N simulations on a thread pool (`mujoco.batch.Batch`, else `mujoco.rollout`)."""

    from hopper_mjx.sim.robot import load_robot

    lanes, calls, nthread, warmup = case["lanes"], case["calls"], case["nthread"], case.get("warmup", 0)
    robot = load_robot()
    model = robot.mj_model
    qpos0, qvel0 = initial_states(model, lanes, case["seed"])
    ctrl = random_torques(robot, warmup + calls + 1, lanes, case["seed"])
    try:
        from mujoco.batch import Batch
    except ImportError:  # the fallback has no warm-up; it is only there for MuJoCo builds without mujoco.batch
        return _c_rollout(case, robot, qpos0, qvel0, ctrl[warmup:])

    start = time.perf_counter()
    call, health = _c_batch_stepper(robot, Batch(model, nsim=lanes, nthread=nthread), qpos0, qvel0, ctrl)
    call(0)
    setup_s = time.perf_counter() - start
    progress(0, calls)
    for i in range(1, warmup + 1):
        call(i)
    times = []
    for i in range(warmup + 1, warmup + calls + 1):
        start = time.perf_counter()
        call(i)
        times.append(time.perf_counter() - start)
        progress(i - warmup, calls)
    result = {
        "api": "mujoco.batch.Batch",
        "nthread": nthread,
        "compile_s": round(setup_s, 3),  # no compilation: Batch construction + the first call
        "calls": calls,
        "total_s": round(sum(times), 4),
        "median_call_s": round(float(np.median(times)), 5),
        **health(warmup + calls + 1),
        "warmup_calls": warmup,
        "solver_iterations": int(model.opt.iterations),
        "ls_iterations": int(model.opt.ls_iterations),
    }
    return _rates(result, lanes, calls, sum(times), model.opt.timestep)


def case_paired(case: dict[str, Any]) -> dict[str, Any]:
    """MJX and MuJoCo C's batch from the same lanes under the same torques, one call each in turn, in one process.

    Timed in separate processes one after another, the two see this machine at different speeds (C's own speed
    here moved 2x between runs); each round's pair sees the same machine, so the median of the rounds' ratios is
    the figure to quote (issue 47)."""
    import jax
    from mujoco.batch import Batch

    from hopper_mjx.sim.physics import lane_is_finite

    lanes, calls, warmup, nthread = case["lanes"], case["calls"], case.get("warmup", 0), case["nthread"]
    robot, mjx_call, data = _mjx_stepper(case)
    qpos0, qvel0 = initial_states(robot.mj_model, lanes, case["seed"])
    ctrl = random_torques(robot, warmup + calls + 1, lanes, case["seed"])  # the torques _mjx_stepper applies
    c_call, c_health = _c_batch_stepper(robot, Batch(robot.mj_model, nsim=lanes, nthread=nthread), qpos0, qvel0, ctrl)
    start = time.perf_counter()
    data = jax.block_until_ready(mjx_call(data, 0))
    compile_s = time.perf_counter() - start
    c_call(0)
    progress(0, calls)
    for i in range(1, warmup + 1):
        data = jax.block_until_ready(mjx_call(data, i))
        c_call(i)
    mjx_s, c_s = [], []
    for i in range(warmup + 1, warmup + calls + 1):
        start = time.perf_counter()
        data = jax.block_until_ready(mjx_call(data, i))
        mjx_s.append(time.perf_counter() - start)
        start = time.perf_counter()
        c_call(i)
        c_s.append(time.perf_counter() - start)
        progress(i - warmup, calls)
    c = c_health(warmup + calls + 1)
    return {
        "compile_s": round(compile_s, 3),
        "calls": calls,
        "warmup_calls": warmup,
        "nthread": nthread,
        "steps_per_s": round(lanes * N_SUBSTEPS / float(np.median(mjx_s)), 1),  # MJX's, from its median call
        "c_batch_steps_per_s": round(lanes * N_SUBSTEPS / float(np.median(c_s)), 1),
        "ratio_paired": round(float(np.median(np.array(c_s) / np.array(mjx_s))), 3),  # MJX / C, round by round
        "nonfinite_lanes": int(lanes - np.asarray(lane_is_finite(data)).sum()),
        "c_batch_nonfinite_lanes": c["nonfinite_lanes"],
        "contact_lanes_end": c["contact_lanes_end"],
    }


def _c_rollout(
    case: dict[str, Any], robot: Any, qpos0: np.ndarray, qvel0: np.ndarray, ctrl: np.ndarray
) -> dict[str, Any]:
    """Fallback for MuJoCo builds without mujoco.batch: mujoco.rollout on `nthread` threads, one call per period."""
    import mujoco
    from mujoco import rollout

    lanes, calls, nthread = case["lanes"], case["calls"], case["nthread"]
    model = robot.mj_model
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    data = mujoco.MjData(model)
    state = np.zeros((lanes, mujoco.mj_stateSize(model, spec)))
    for k in range(lanes):
        data.qpos[:], data.qvel[:] = qpos0[k], qvel0[k]
        mujoco.mj_getState(model, data, state[k], spec)
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    with rollout.Rollout(nthread=nthread) as runner:

        def call(i: int) -> np.ndarray:
            control = np.repeat(ctrl[i][:, None, :], N_SUBSTEPS, axis=1)
            states, _ = runner.rollout(model, datas, state, control, nstep=N_SUBSTEPS)
            return states[:, -1, :]

        start = time.perf_counter()
        state = call(0)
        setup_s = time.perf_counter() - start
        progress(0, calls)
        times = []
        for i in range(1, calls + 1):
            start = time.perf_counter()
            state = call(i)
            times.append(time.perf_counter() - start)
            progress(i, calls)
    nq = model.nq
    bad = ~_finite_lanes(state[:, 1 : 1 + nq], state[:, 1 + nq : 1 + nq + model.nv])
    result = {
        "api": "mujoco.rollout",
        "nthread": nthread,
        "compile_s": round(setup_s, 3),
        "calls": calls,
        "total_s": round(sum(times), 4),
        "nonfinite_lanes": int(bad.sum()),
    }
    return _rates(result, lanes, calls, sum(times), model.opt.timestep)


def case_c_single(case: dict[str, Any]) -> dict[str, Any]:
    """One MjData stepped by mj_step in a Python loop: the scale for what 'fast' means per lane."""
    import mujoco

    from hopper_mjx.sim.robot import load_robot

    calls = case["calls"]
    robot = load_robot()
    model = robot.mj_model
    data = mujoco.MjData(model)
    qpos0, qvel0 = initial_states(model, 1, case["seed"])
    ctrl = random_torques(robot, calls, 1, case["seed"])[:, 0]
    data.qpos[:], data.qvel[:] = qpos0[0], qvel0[0]
    progress(0, calls)
    start = time.perf_counter()
    for i in range(calls):
        data.ctrl[:] = ctrl[i]
        for _ in range(N_SUBSTEPS):
            mujoco.mj_step(model, data)
    seconds = time.perf_counter() - start
    progress(calls, calls)
    bad = not _finite_lanes(data.qpos[None], data.qvel[None])[0]
    bad |= data.time < calls * N_SUBSTEPS * model.opt.timestep - 0.5 * model.opt.timestep
    result = {"api": "mj_step loop", "compile_s": 0.0, "calls": calls, "total_s": round(seconds, 4)}
    result["nonfinite_lanes"] = int(bad)
    return _rates(result, 1, calls, seconds, model.opt.timestep)


CASES = {"mjx": case_mjx, "c_batch": case_c_batch, "c_single": case_c_single, "paired": case_paired}


def measure(case: dict[str, Any]) -> dict[str, Any]:
    """The child's side: one case, by its kind; "devices": 2 gives the child two CPU devices (before JAX starts)."""
    if case.get("devices", 1) == 2:
        if "jax" in sys.modules:
            raise RuntimeError("a two-device case must set XLA's device count before JAX is imported")
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {DEVICE_FLAG}".strip()
    return CASES[case["kind"]](case)


# ----- parent -----


def warp_available() -> str | None:
    """None when MJX-Warp can run here, else why not (it is an optional extra; never installed by this script)."""
    try:
        import mujoco_warp  # noqa: F401
        import warp  # noqa: F401
    except Exception as error:  # ImportError, or warp failing to initialise
        return f"{type(error).__name__}: {error}"
    return None


def physics_case(spec: dict[str, Any], label: dict[str, Any], timeout_scale: float = 1.0) -> Case:
    """A case of this module's child, with stall limits that grow with the lane count."""
    lanes = spec.get("lanes", 1)
    stall = 120.0 + 0.1 * lanes * timeout_scale  # one call at 4096 lanes is ~10-30 s here; a deadlock is forever
    first = 300.0 + 0.1 * lanes * timeout_scale  # includes a cold compile (30-60 s; warp builds kernels ~45 s)
    total = first + stall * spec.get("calls", 1)
    return Case(label, spec, stall, first, total, module="benchmarks.physics")


def c_batch_case(lanes: int, calls: int, warmup: int, nthread: int = 2) -> Case:
    """MuJoCo's own C batch stepping at `lanes`: the baseline every other benchmark divides by."""
    spec = {"kind": "c_batch", "nthread": nthread, "lanes": lanes, "calls": calls, "seed": 0, "warmup": warmup}
    return physics_case(spec, {"backend": "mujoco-c", "lanes": lanes})


def plan(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Plan:
    """All backends at each lane count, then one MjData in a Python loop."""
    lanes_list = args.lanes or (QUICK_LANES if args.quick else FULL_LANES)
    calls = QUICK_CALLS if args.quick else FULL_CALLS
    warp_missing = warp_available()
    cases: list[Case] = []
    for lanes in lanes_list:
        base = {"lanes": lanes, "calls": calls, "seed": 0, "warmup": args.warmup_calls}
        cases.append(physics_case({"kind": "mjx", "impl": "jax", **base}, {"backend": "mjx-jax", "lanes": lanes}))
        label = {"backend": "mjx-warp", "lanes": lanes}
        if warp_missing:
            cases.append(Case(label, skip=warp_missing))
        else:
            cases.append(physics_case({"kind": "mjx", "impl": "warp", **base}, label))
        for bridge, name in (("ffi", "jax+mujoco-c"), ("callback", "jax+mujoco-c-callback")):
            label = {"backend": name, "lanes": lanes}  # physics='mujoco-c': C steps inside the jitted step
            spec = {"kind": "mjx", "impl": "jax", "physics": "mujoco-c", "c_bridge": bridge, **base}
            cases.append(physics_case(spec, label))
        cases.append(c_batch_case(lanes, calls, args.warmup_calls))
        spec = {"kind": "paired", "impl": "jax", "nthread": 2, **base}  # MJX and C in turn, in one process
        cases.append(physics_case(spec, {"backend": "mjx-jax|mujoco-c", "lanes": lanes}))
        spec = spec | {"devices": 2}  # MJX's lanes over both cores, as train.py runs it; C's 2 threads
        cases.append(physics_case(spec, {"backend": "mjx-jax@2|mujoco-c", "lanes": lanes}))
    single = SINGLE_CALLS_QUICK if args.quick else SINGLE_CALLS_FULL
    cases.append(
        physics_case({"kind": "c_single", "calls": single, "seed": 0}, {"backend": "mujoco-c-single", "lanes": 1})
    )
    extra = {
        "n_substeps": N_SUBSTEPS,
        "warmup_calls": args.warmup_calls,
        "torque_bounds_nm": {"T1": T1_MAX, "T2": ARM_MAX, "T3": ARM_MAX},
    }
    return Plan(cases, extra)


def finish(results: list[dict[str, Any]], args: argparse.Namespace) -> dict[str, Any]:
    """Each backend's ratio to MuJoCo's C batch stepping at the same lanes (measured in this run)."""
    c_rate = {r["lanes"]: r.get("steps_per_s") for r in results if r.get("backend") == "mujoco-c"}
    for r in results:
        if "ratio_paired" in r:  # timed beside its own C batch: that is its ratio
            r["ratio_to_c_batch"] = r["ratio_paired"]
        elif r.get("steps_per_s") and c_rate.get(r["lanes"]):
            r["ratio_to_c_batch"] = round(r["steps_per_s"] / c_rate[r["lanes"]], 3)
    return {}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--lanes",
        type=int,
        nargs="+",
        metavar="N",
        help=f"lane counts (default {' '.join(map(str, FULL_LANES))}; quick {' '.join(map(str, QUICK_LANES))})",
    )
    parser.add_argument(
        "--warmup-calls",
        type=int,
        default=0,
        metavar="K",
        help="untimed calls before the timed ones (default 0). The lanes start 0.2 m up and land after ~21 "
        "calls, so the default 20 timed calls are mostly flight; K = 30 times them in contact",
    )


SHORT = ("steps_per_s", "sim_lane_s_per_s", "compile_s", "nonfinite_lanes", "peak_rss_mb", "hang", "error")
BENCHMARK = Benchmark(
    name="physics",
    module="benchmarks.physics",
    doc=__doc__ or "",
    plan=plan,
    measure=measure,
    add_arguments=add_arguments,
    finish=finish,
    short=SHORT,
    columns=(
        ("backend", "backend"),
        ("lanes", "lanes"),
        ("steps_per_s", "steps/s"),
        ("ratio_to_c_batch", "/ C batch"),
        ("sim_lane_s_per_s", "lane-s/s"),
        ("compile_s", "compile s"),
        ("peak_rss_mb", "peak RSS MiB"),
        ("nonfinite_lanes", "non-finite lanes"),
        ("hang", "hang"),
        ("reason", "skipped"),
    ),
)

if __name__ == "__main__":
    sys.exit(main(BENCHMARK))
