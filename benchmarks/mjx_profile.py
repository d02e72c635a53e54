"""Where MJX's step goes on the hopper (issue 47): each stage of `mjx.step` timed alone, and the solver's levers.

Stages: every stage of mujoco-mjx's `step` (impl="jax") as its own jitted, vmapped function over `--lanes` lanes,
on realistic data (the physics benchmark's lanes, `benchmarks/physics.py`, stepped `--warmup-steps` under its
random torques so that lanes in flight and in contact are mixed), each fed the output of the stages before it,
timed alternately on one CPU device and with the lanes split over two (XLA_FLAGS=
--xla_force_host_platform_device_count=2, set by the parent for its children). A stage returns only the fields it
changes. The solver is also split into its setup (one cost evaluation), one line search and one constraint and
gradient update; `step` is the whole `mjx.step` in one jit, for the sum's fusion loss.

Levers: `make_physics_step` (5 substeps in a scan, the physics benchmark's step) on one model option changed at a
time from MJX's default (`RobotConfig`: Newton, line search 3), each against the default and MuJoCo C's
`mujoco.batch` (2 threads, the same states), alternating calls in one process. The `newton` part times CG against
Newton in a child per lane count and device split: a deadlock (LAPACK's batched Cholesky hung here before
hopper_mjx.sim.cholesky; shared/design/platform.md) is caught by the harness's stall guard and recorded as
"hang": true.

    python -m benchmarks.mjx_profile --quick --json /tmp/m.json   # smoke run at 256 lanes, a few minutes
    python -m benchmarks.mjx_profile                              # 1024 lanes: stages, levers, CG vs Newton at 1024 / 2048
    python -m benchmarks.mjx_profile --parts levers --levers default cg ls6@2

Accuracy is not measured here: a lever adopted must pass tests/test_model.py and tests/test_backends.py, and
`python -m benchmarks.solver` (10 s simulated, no lane non-finite).
"""

from __future__ import annotations

import argparse
import functools
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from benchmarks.harness import Benchmark, Case, Plan, enable_compilation_cache, main, progress
from benchmarks.physics import (
    DEVICE_FLAG,
    N_SUBSTEPS,
    _finite_lanes,
    contact_lanes,
    initial_states,
    random_torques,
    split_over_devices,
)

LANES, QUICK_LANES = 1024, 256
NEWTON_LANES, QUICK_NEWTON_LANES = (1024, 2048), (256,)
WARMUP_STEPS = 200  # physics steps before measuring: the lanes land after ~105-170, stance lasts ~90 (at 300 all fly)
EXTRA_LIFT = 0.1  # m, random per lane on top of the physics benchmark's lift, so that flight and stance mix
STAGE_REPS, QUICK_STAGE_REPS = 15, 3  # timed samples per stage and device split
STAGE_BURST = 5  # calls per sample, blocked once at the end (keeps dispatch out of the small stages)
LEVER_ROUNDS, QUICK_LEVER_ROUNDS = 12, 3  # alternating rounds, one control period (5 substeps) per variant each
NEWTON_STALL_S = 150.0  # no progress for this long: the deadlock

# name -> one change of MJX's default options (RobotConfig: Newton, 3 iterations, line search 3), applied to the
# compiled MjModel before mjx.put_model
LEVERS: dict[str, dict[str, Any]] = {
    "default": {},
    "cg": {"solver": "CG", "iterations": 8},  # the MJCF's solver, and MJX's before RobotConfig.mjx_solver
    "it2": {"iterations": 2},
    "it4": {"iterations": 4},
    "it8": {"iterations": 8},  # the MJCF's
    "ls6": {"ls_iterations": 6},  # the MJCF's, and MJX's before RobotConfig.mjx_ls_iterations
    "ls2": {"ls_iterations": 2},
    "tol1e-4": {"tolerance": 1e-4},
    "no_warmstart": {"disable": ["WARMSTART"]},
    "no_eulerdamp": {"disable": ["EULERDAMP"]},
    "unused_flags": {"disable": ["FILTERPARENT", "FRICTIONLOSS", "MIDPHASE", "ISLAND", "REFSAFE"]},
    "condim1": {"condim": 1},  # a frictionless toe: other physics, measured for what the friction rows cost
}
DEFAULT_LEVERS = list(LEVERS) + ["default@2", "cg@2", "ls6@2"]
QUICK_LEVERS = ["default", "cg", "default@2", "cg@2"]


# ----- shared by both children -----


def _jax_setup() -> Any:
    enable_compilation_cache()
    import jax

    return jax


def apply_lever(model: Any, lever: dict[str, Any]) -> Any:
    """`model` (a mujoco.MjModel, changed in place and returned) with the lever's option changes."""
    import mujoco

    for key in ("iterations", "ls_iterations", "tolerance"):
        if key in lever:
            setattr(model.opt, key, lever[key])
    if "solver" in lever:
        model.opt.solver = getattr(mujoco.mjtSolver, f"mjSOL_{lever['solver']}")
    for flag in lever.get("disable", ()):
        model.opt.disableflags |= getattr(mujoco.mjtDisableBit, f"mjDSBL_{flag}")
    if "condim" in lever:
        model.geom_condim[:] = lever["condim"]
    return model


def lever_robot(lever: dict[str, Any]) -> Any:
    """The robot as the env loads it, with one lever applied."""
    from hopper_mjx.config import RobotConfig
    from hopper_mjx.sim.model import build_mj_model, lookup_ids
    from hopper_mjx.sim.robot import Robot, put_mjx_model

    cfg = RobotConfig()
    model = apply_lever(build_mj_model(cfg), lever)
    solver = lever["solver"].lower() if "solver" in lever else cfg.mjx_solver
    ls_iterations = lever.get("ls_iterations", cfg.mjx_ls_iterations)
    mjx_model = put_mjx_model(model, "jax", ls_iterations, solver, lever.get("iterations", cfg.mjx_solver_iterations))
    return Robot(cfg=cfg, mj_model=model, mjx_model=mjx_model, ids=lookup_ids(model))


def warm_lanes(robot: Any, lanes: int, steps: int, seed: int = 0) -> tuple[Any, Any, np.ndarray]:
    """(step, data, ctrl): the physics benchmark's lanes, each lifted up to EXTRA_LIFT more, stepped `steps` physics
    steps under its random torques with the default model; `ctrl` holds the torques of the calls after those."""
    jax = _jax_setup()
    import jax.numpy as jnp

    from hopper_mjx.sim.engine import mjx
    from hopper_mjx.sim.physics import make_physics_step

    step = make_physics_step(robot, n_substeps=N_SUBSTEPS)
    qpos, qvel = initial_states(robot.mj_model, lanes, seed)
    qpos[:, 2] += np.random.default_rng(seed + 2).uniform(0.0, EXTRA_LIFT, lanes)  # lanes land, bounce out of step
    warm_calls = steps // N_SUBSTEPS
    ctrl = random_torques(robot, warm_calls + 1000, lanes, seed).astype(np.float32)
    template = mjx.make_data(robot.mjx_model)
    data = jax.vmap(lambda q, v: template.replace(qpos=q, qvel=v))(
        jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32)
    )
    data = jax.device_put(data, jax.devices()[0])
    inputs = _ground_inputs(lanes)
    for i in range(warm_calls):
        data = step(data, ctrl[i], *inputs)
    return step, jax.block_until_ready(data), ctrl[warm_calls:]


def _ground_inputs(lanes: int) -> tuple[Any, Any, Any]:
    import jax.numpy as jnp

    quat = jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (lanes, 1))
    return jnp.zeros((lanes, 3)), jnp.zeros((lanes, 3)), quat


def _one_device(tree: Any) -> Any:
    import jax

    return jax.device_put(tree, jax.devices()[0])


def _contact(robot: Any, data: Any) -> int:
    return contact_lanes(robot, np.asarray(data.sensordata))


# ----- the stages child -----


def stages(m: Any) -> list[tuple[str, Callable[[Any], Any]]]:
    """mjx.step (impl="jax", Euler) as consecutive stages of one lane: (name, data -> data); composed, they are
    mujoco.mjx._src.forward.step."""
    from mujoco.mjx._src import collision_driver, constraint, forward, sensor, smooth, solver

    def seq(*fns: Callable[[Any, Any], Any]) -> Callable[[Any], Any]:
        return lambda d: functools.reduce(lambda d, f: f(m, d), fns, d)

    return [
        (
            "kinematics (kinematics, com_pos, camlight, tendon)",
            seq(smooth.kinematics, smooth.com_pos, smooth.camlight, smooth.tendon),
        ),  # fmt: skip
        ("inertia (crb, tendon_armature, factor_m)", seq(smooth.crb, smooth.tendon_armature, smooth.factor_m)),
        ("collision", seq(collision_driver.collision)),
        ("make_constraint", seq(constraint.make_constraint)),
        ("transmission, sensor_pos", seq(smooth.transmission, sensor.sensor_pos)),
        ("fwd_velocity, sensor_vel", seq(forward.fwd_velocity, sensor.sensor_vel)),
        ("fwd_actuation, fwd_acceleration", seq(forward.fwd_actuation, forward.fwd_acceleration)),
        ("solver (solve)", seq(solver.solve)),
        ("sensor_acc", seq(sensor.sensor_acc)),
        ("euler", seq(forward.euler)),
    ]


def solver_parts(m: Any) -> list[tuple[str, Callable[[Any], Any]]]:
    """The solver's pieces, each on the solver's input: its setup (one cost and gradient evaluation, `Context`),
    the setup and one line search, and those and one constraint and gradient update (one solver iteration)."""
    from mujoco.mjx._src import solver

    def setup(d: Any) -> Any:
        return solver.Context.create(m, d)

    def linesearch(d: Any) -> Any:
        return solver._linesearch(m, d, solver.Context.create(m, d))

    def iteration(d: Any) -> Any:  # the update after a line search (on the same qacc XLA would share the setup's)
        ctx = solver._linesearch(m, d, solver.Context.create(m, d))
        return solver._update_gradient(m, d, solver._update_constraint(m, d, ctx))

    return [("solver: setup (Context.create)", setup), ("solver: setup + line search", linesearch),
            ("solver: setup + line search + constraint, gradient update", iteration)]  # fmt: skip


def _changed_only(fn: Callable[[Any], Any]) -> Callable[[Any], list[Any]]:
    """fn, returning only the output leaves that are not its input leaves (no copies of untouched fields)."""
    import jax

    def changed(d: Any) -> list[Any]:
        kept = {id(x) for x in jax.tree.leaves(d)}
        return [x for x in jax.tree.leaves(fn(d)) if id(x) not in kept]

    return changed


def _burst(fn: Callable[[Any], Any], arg: Any) -> float:
    import jax

    start = time.perf_counter()
    out = [fn(arg) for _ in range(STAGE_BURST)]
    jax.block_until_ready(out)
    return (time.perf_counter() - start) / STAGE_BURST


def case_stages(case: dict[str, Any]) -> dict[str, Any]:
    """Each stage's time per call (lanes vmapped), on one device and split over two, alternating."""
    jax = _jax_setup()
    from hopper_mjx.sim.engine import mjx
    from hopper_mjx.sim.robot import load_robot

    assert jax.device_count() >= 2, f"expected 2 forced CPU devices, got {jax.devices()}"
    lanes, reps = case["lanes"], case["reps"]
    robot = load_robot()
    m = robot.mjx_model
    _, data, _ = warm_lanes(robot, lanes, case["warmup_steps"])
    named = stages(m)
    parts = solver_parts(m)
    rows: list[dict[str, Any]] = []
    d = data
    for name, fn in named:  # each stage's input: the outputs of the stages before it
        full = jax.jit(jax.vmap(fn))
        rows.append({"stage": name, "fn": jax.jit(jax.vmap(_changed_only(fn))), "input": d})
        if name.startswith("solver"):
            rows += [{"stage": n, "fn": jax.jit(jax.vmap(f)), "input": d} for n, f in parts]
        d = jax.block_until_ready(full(d))
    whole = jax.jit(jax.vmap(functools.partial(mjx.step, m)))
    reference = jax.block_until_ready(whole(data))
    composed_error = float(
        max(
            np.nanmax(np.abs(np.asarray(d.qpos - reference.qpos))),
            np.nanmax(np.abs(np.asarray(d.qvel - reference.qvel))),
        )
    )
    rows.append({"stage": "step (whole mjx.step, one jit)", "fn": whole, "input": data})
    noop = jax.jit(lambda x: x + 1.0)
    rows.append({"stage": "(a jitted no-op call)", "fn": noop, "input": data.time})
    for row in rows:
        row["inputs"] = {1: _one_device(row["input"]), 2: split_over_devices(row["input"])}
        for devices in (1, 2):  # compile
            jax.block_until_ready(row["fn"](row["inputs"][devices]))
        row["s"] = {1: [], 2: []}
    progress(0, reps)
    for rep in range(reps):
        for row in rows:
            for devices in (1, 2):
                row["s"][devices].append(_burst(row["fn"], row["inputs"][devices]))
        progress(rep + 1, reps)
    out_rows = []
    for row in rows:
        ms = {k: 1e3 * statistics.median(v) for k, v in row["s"].items()}
        out_rows.append({"stage": row["stage"], "ms_1dev": round(ms[1], 4), "ms_2dev": round(ms[2], 4)})
    total = {k: sum(r[f"ms_{k}dev"] for r in out_rows[: len(named) + len(parts)] if not r["stage"].startswith("solver:"))
             for k in (1, 2)}  # fmt: skip
    for r in out_rows:
        if r["stage"] in dict(named):
            r["share_1dev"] = round(r["ms_1dev"] / total[1], 3)
            r["share_2dev"] = round(r["ms_2dev"] / total[2], 3)
    return {
        "lanes": lanes,
        "warmup_steps": case["warmup_steps"],
        "contact_lanes": _contact(robot, data),
        "stages": out_rows,
        "sum_of_stages_ms_1dev": round(total[1], 4),
        "sum_of_stages_ms_2dev": round(total[2], 4),
        "composed_vs_step_max_abs": composed_error,
        "efc_rows": int(data._impl.efc_J.shape[1]),
        "efc_rows_by_type": _efc_rows(robot),
        "dtypes": sorted({str(x.dtype) for x in jax.tree.leaves(data) if hasattr(x, "dtype")}),
        "solver": {
            "iterations": int(robot.mjx_model.opt.iterations),
            "ls_iterations": int(robot.mjx_model.opt.ls_iterations),
            "tolerance": float(robot.mjx_model.opt.tolerance),
        },  # fmt: skip
    }


def _efc_rows(robot: Any) -> dict[str, int]:
    """How many constraint rows MJX allocates for each kind (it always allocates all; C only the active ones)."""
    from hopper_mjx.sim.engine import mjx

    d = mjx.make_data(robot.mjx_model)
    impl = d._impl
    return {"equality": int(impl.ne), "friction_loss": int(impl.nf), "limit": int(impl.nl),
            "contact": int(impl.nefc - impl.ne - impl.nf - impl.nl), "contacts": int(impl.ncon)}  # fmt: skip


# ----- the levers child -----


def _c_batch(robot: Any, data: Any, nthread: int = 2) -> tuple[Callable[[np.ndarray], None], Any]:
    """(call, batch): MuJoCo C's batch stepping from the MJX lanes' state; call(ctrl) steps N_SUBSTEPS."""
    from mujoco.batch import Batch

    lanes = int(data.qpos.shape[0])
    batch = Batch(robot.mj_model, nsim=lanes, nthread=nthread)
    for field in ("qpos", "qvel", "qacc_warmstart"):
        batch.bind(field)[:] = np.asarray(getattr(data, field), np.float64)
    ctl = batch.bind("ctrl")

    def call(ctrl: np.ndarray) -> None:
        ctl[:] = ctrl
        batch.step(nstep=N_SUBSTEPS)

    return call, batch


def case_levers(case: dict[str, Any]) -> dict[str, Any]:
    """Each lever's step and the default's and MuJoCo C's, one control period each in turn, `rounds` times."""
    jax = _jax_setup()
    from hopper_mjx.sim.physics import lane_is_finite, make_physics_step
    from hopper_mjx.sim.robot import load_robot

    lanes, rounds = case["lanes"], case["rounds"]
    robot = load_robot()
    _, data, ctrl = warm_lanes(robot, lanes, case["warmup_steps"])
    inputs = _ground_inputs(lanes)
    variants: dict[str, dict[str, Any]] = {}
    for label in case["levers"]:
        name, _, devices = label.partition("@")
        devices = int(devices or 1)
        place = split_over_devices if devices == 2 else _one_device
        var_robot = robot if name == "default" else lever_robot(LEVERS[name])
        step = make_physics_step(var_robot, n_substeps=N_SUBSTEPS)
        state, args = place(data), place(inputs)
        start = time.perf_counter()
        state = jax.block_until_ready(step(state, place(ctrl[0]), *args))
        variants[label] = {"step": step, "state": state, "args": args, "place": place, "s": [],
                           "compile_s": round(time.perf_counter() - start, 1), "robot": var_robot}  # fmt: skip
        progress(0, rounds)
    c_call, batch = _c_batch(robot, data)
    c_call(ctrl[0])
    c_s: list[float] = []
    for r in range(1, rounds + 1):
        for v in variants.values():
            u = v["place"](ctrl[r])
            start = time.perf_counter()
            v["state"] = jax.block_until_ready(v["step"](v["state"], u, *v["args"]))
            v["s"].append(time.perf_counter() - start)
        start = time.perf_counter()
        c_call(ctrl[r])
        c_s.append(time.perf_counter() - start)
        progress(r, rounds)
    c_rate = lanes * N_SUBSTEPS / statistics.median(c_s)
    rows = []
    for label, v in variants.items():
        rate = lanes * N_SUBSTEPS / statistics.median(v["s"])
        opt = v["robot"].mjx_model.opt
        rows.append(
            {
                "lever": label,
                "steps_per_s": round(rate, 1),
                "ratio_to_c_batch": round(rate / c_rate, 3),
                "compile_s": v["compile_s"],
                "nonfinite_lanes": int(lanes - np.asarray(lane_is_finite(v["state"])).sum()),
                "contact_lanes_end": _contact(robot, v["state"]),
                "options": {
                    "iterations": int(opt.iterations),
                    "ls_iterations": int(opt.ls_iterations),
                    "tolerance": float(opt.tolerance),
                    "solver": int(opt.solver),
                    "disableflags": int(opt.disableflags),
                },  # fmt: skip
            }
        )
    c_bad = ~_finite_lanes(np.asarray(batch.bind("qpos")), np.asarray(batch.bind("qvel")))
    baseline = next((x for x in rows if x["lever"] == "default"), None) or next(
        (x for x in rows if x["lever"] == "default@2"), None
    )  # the newton part's split children have only the split default
    for row in rows:
        if baseline:
            row["ratio_to_default"] = round(row["steps_per_s"] / baseline["steps_per_s"], 3)
    return {
        "lanes": lanes,
        "rounds": rounds,
        "warmup_steps": case["warmup_steps"],
        "contact_lanes_start": _contact(robot, data),
        "c_batch_steps_per_s": round(c_rate, 1),
        "c_batch_nonfinite_lanes": int(c_bad.sum()),
        "levers": rows,
    }


CASES = {"stages": case_stages, "levers": case_levers}


def measure(case: dict[str, Any]) -> dict[str, Any]:
    """The child's side: one case, by its kind."""
    return CASES[case["kind"]](case)


# ----- parent -----


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--lanes", type=int, metavar="N", help=f"lanes (default {LANES}, quick {QUICK_LANES})")
    parser.add_argument("--parts", nargs="+", choices=("stages", "levers", "newton"),
                        default=["stages", "levers", "newton"], help="what to run (default all)")  # fmt: skip
    parser.add_argument("--levers", nargs="+", metavar="NAME",
                        help=f"levers, NAME or NAME@2 (split over 2 devices), of: {', '.join(LEVERS)}")  # fmt: skip
    parser.add_argument("--newton-lanes", type=int, nargs="+", metavar="N",
                        help=f"lane counts of the Newton children (default {' '.join(map(str, NEWTON_LANES))})")  # fmt: skip
    parser.add_argument("--warmup-steps", type=int, default=WARMUP_STEPS, metavar="K",
                        help=f"physics steps before measuring (default {WARMUP_STEPS})")  # fmt: skip


def plan(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Plan:
    import os

    lanes = args.lanes or (QUICK_LANES if args.quick else LANES)
    if lanes % 2:
        parser.error("--lanes must be even (they are split over 2 devices)")
    levers = args.levers or (QUICK_LEVERS if args.quick else DEFAULT_LEVERS)
    unknown = [x for x in levers if x.partition("@")[0] not in LEVERS or x.partition("@")[2] not in ("", "1", "2")]
    if unknown:
        parser.error(f"unknown levers {unknown}; known: {', '.join(LEVERS)} (NAME@2 splits over 2 devices)")
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + DEVICE_FLAG).strip()  # inherited by children
    base = {"lanes": lanes, "warmup_steps": args.warmup_steps}
    cases = []
    if "stages" in args.parts:
        spec = {"kind": "stages", "reps": QUICK_STAGE_REPS if args.quick else STAGE_REPS, **base}
        cases.append(Case({"part": "stages", "lanes": lanes}, spec, first_stall_s=900.0))
    rounds = QUICK_LEVER_ROUNDS if args.quick else LEVER_ROUNDS
    if "levers" in args.parts:
        spec = {"kind": "levers", "levers": levers, "rounds": rounds, **base}
        cases.append(Case({"part": "levers", "lanes": lanes}, spec, first_stall_s=1800.0))
    if "newton" in args.parts:
        for n in args.newton_lanes or (QUICK_NEWTON_LANES if args.quick else NEWTON_LANES):
            for devices in (1, 2):
                suffix = "@2" if devices == 2 else ""
                spec = {"kind": "levers", "levers": [f"default{suffix}", f"cg{suffix}"], "rounds": rounds,
                        "lanes": n, "warmup_steps": args.warmup_steps}  # fmt: skip
                label = {"part": "newton", "lanes": n, "devices": devices}
                # a deadlock stops all progress: the stall guard kills the child
                cases.append(Case(label, spec, stall_s=NEWTON_STALL_S, first_stall_s=NEWTON_STALL_S + 300.0,
                                  total_s=1200.0))  # fmt: skip
    return Plan(cases, {"xla_flags": DEVICE_FLAG, "n_substeps": N_SUBSTEPS, "levers_defined": LEVERS})


def finish(results: list[dict[str, Any]], args: argparse.Namespace) -> dict[str, Any]:
    """Print the stage and lever tables (the summary table the harness prints only lists the children)."""
    from benchmarks.harness import markdown_table

    for r in results:
        if r.get("part") == "stages" and "stages" in r:
            print(markdown_table(r["stages"], [("stage", "stage"), ("ms_1dev", "ms, 1 device"),
                  ("share_1dev", "share"), ("ms_2dev", "ms, 2 devices"), ("share_2dev", "share")]))  # fmt: skip
        if "levers" in r and isinstance(r["levers"], list):
            print(f"\nlanes {r['lanes']}, MuJoCo C batch {r['c_batch_steps_per_s']:,.0f} steps/s")
            print(markdown_table(r["levers"], [("lever", "lever"), ("steps_per_s", "steps/s"),
                  ("ratio_to_default", "/ default"), ("ratio_to_c_batch", "/ C batch"),
                  ("nonfinite_lanes", "non-finite"), ("compile_s", "compile s")]))  # fmt: skip
    return {}


BENCHMARK = Benchmark(
    name="mjx_profile",
    module="benchmarks.mjx_profile",
    doc=__doc__ or "",
    plan=plan,
    measure=measure,
    add_arguments=add_arguments,
    finish=finish,
    short=("sum_of_stages_ms_1dev", "sum_of_stages_ms_2dev", "c_batch_steps_per_s", "hang", "hang_reason", "error"),
    columns=(
        ("part", "part"),
        ("lanes", "lanes"),
        ("devices", "devices"),
        ("sum_of_stages_ms_1dev", "stages ms, 1 dev"),
        ("sum_of_stages_ms_2dev", "stages ms, 2 dev"),
        ("c_batch_steps_per_s", "C batch steps/s"),
        ("hang", "hang"),
    ),
)

if __name__ == "__main__":
    sys.exit(main(BENCHMARK))
