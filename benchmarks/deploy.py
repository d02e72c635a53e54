"""The deploy controller on one robot in stock MuJoCo: its microseconds per physics step and the real-time factor.

Each case runs `hopper_mjx.deploy`'s headless episode (controller + disturbance bookkeeping + mujoco.mj_step, one
MjData, one Python thread) for `--seconds` of robot time from eval.py's first seed, `--reps` times; it reports
the median over runs of the controller's time per physics step (the NumPy phase detector, jump PD, stance PD,
observation and, every 5th step, the actor), of mj_step's alone on the same states, and the real-time factor
(robot seconds per wall second). Goals: <= 50 us per step (500 Hz physics with room to spare), >= 10x real time.

    python -m benchmarks.deploy --quick --json /tmp/d.json   # 2 s, one run
    python -m benchmarks.deploy                              # 20 s, 3 runs, policy and baseline
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from typing import Any

from benchmarks.harness import REPO, Benchmark, Case, Plan, main, progress

FULL_SECONDS, QUICK_SECONDS = 20.0, 2.0
FULL_REPS, QUICK_REPS = 3, 1
SEED = 1_000_000
GOAL_US, GOAL_RTF = 50.0, 10.0


def case(controller: str, seconds: float, reps: int) -> dict[str, Any]:
    import mujoco

    from hopper_mjx.deploy import HybridController, controller_config
    from hopper_mjx.deploy.episode import Robot
    from hopper_mjx.deploy.start import initial_state
    from hopper_mjx.numpy_policy import NumpyPolicy
    from hopper_mjx.sim.model import build_mj_model

    policy = NumpyPolicy.load(REPO / "policies" / "paper.npz") if controller == "policy" else None
    cfg = controller_config(policy, controller)
    model = build_mj_model(cfg.robot)
    qpos, qvel = initial_state(cfg, SEED, seconds)
    progress(0, reps)
    us, mj_us, rtf, hops = [], [], [], []
    for i in range(reps):
        robot = Robot(model, HybridController(model, cfg, policy), qpos, qvel)
        result = robot.run(seconds)
        us.append(result["controller_us_per_step"])
        rtf.append(result["realtime_factor"])
        hops.append(result["hops"])
        data, steps = mujoco.MjData(model), robot.physics_steps  # MuJoCo alone, the same number of steps
        data.qpos[:], data.qvel[:] = qpos, qvel
        begin = time.perf_counter()
        for _ in range(steps):
            mujoco.mj_step(model, data)
        mj_us.append(1e6 * (time.perf_counter() - begin) / steps)
        progress(i + 1, reps)
    return {
        "controller_us_per_step": round(statistics.median(us), 2),
        "mj_step_us": round(statistics.median(mj_us), 2),
        "realtime_factor": round(statistics.median(rtf), 2),
        "hops": hops[0],
        "seconds": seconds,
        "reps": reps,
        "us_goal_met": statistics.median(us) <= GOAL_US,
        "rtf_goal_met": statistics.median(rtf) >= GOAL_RTF,
    }


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    return case(spec["controller"], spec["seconds"], spec["reps"])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, help=f"robot time per run, s (default {FULL_SECONDS:g})")
    parser.add_argument("--reps", type=int, help=f"runs per controller (default {FULL_REPS}, quick {QUICK_REPS})")


def plan(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Plan:
    seconds = args.seconds or (QUICK_SECONDS if args.quick else FULL_SECONDS)
    reps = args.reps or (QUICK_REPS if args.quick else FULL_REPS)
    if not seconds > 0 or reps < 1:
        parser.error("--seconds must be > 0 and --reps >= 1")
    spec = {"seconds": seconds, "reps": reps}
    cases = [Case({"controller": c}, {"controller": c, **spec}) for c in ("policy", "baseline")]
    return Plan(cases, {"seed": SEED, "goal_us_per_step": GOAL_US, "goal_realtime_factor": GOAL_RTF})


BENCHMARK = Benchmark(
    name="deploy",
    module="benchmarks.deploy",
    doc=__doc__ or "",
    plan=plan,
    measure=measure,
    add_arguments=add_arguments,
    short=("controller_us_per_step", "mj_step_us", "realtime_factor", "hang", "error"),
    columns=(
        ("controller", "controller"),
        ("controller_us_per_step", "controller us/step"),
        ("mj_step_us", "mj_step us"),
        ("realtime_factor", "real-time factor"),
        ("hops", "hops"),
        ("hang", "hang"),
    ),
)

if __name__ == "__main__":
    sys.exit(main(BENCHMARK))
