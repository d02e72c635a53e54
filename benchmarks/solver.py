"""MJX's solver settings: speed against contact quality, MJX at N = 1024 lanes over 10 s of simulated time.

Each (CG iterations, line-search iterations) setting steps the physics benchmark's lanes under its random
bounded torques (`benchmarks/physics.py`) long enough to see which settings go unstable or let the toe sink:
steps/s, how far it got, non-finite lanes, lanes whose toe is more than 1 cm into the ground, the deepest toe.
A setting stops early once its timed calls have used --budget wall seconds (the result says how far it got).

    python -m benchmarks.solver                         # 4/4, 8/3 (MJX's default), 8/6, 15/10
    python -m benchmarks.solver --settings 100,50 --budget 300
"""

from __future__ import annotations

import argparse
import sys

from benchmarks.harness import Benchmark, Plan, main
from benchmarks.physics import N_SUBSTEPS, measure, physics_case

SETTINGS = ((4, 4), (8, 3), (8, 6), (15, 10))  # (iterations, line-search iterations); MJX's default is 8/3
LANES = 1024
SIM_S_FULL, SIM_S_QUICK = 10.0, 2.0  # simulated seconds per setting
BUDGET_FULL, BUDGET_QUICK = 900.0, 15.0  # wall s of timed calls per setting before stopping early


def _setting(text: str) -> tuple[int, int]:
    try:
        iterations, ls_iterations = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected I,L (two integers, e.g. 8,6), got {text!r}") from None
    if iterations < 1 or ls_iterations < 1:
        raise argparse.ArgumentTypeError(f"iterations must be >= 1, got {text!r}")
    return iterations, ls_iterations


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--lanes", type=int, default=LANES, metavar="N", help=f"lanes (default {LANES})")
    parser.add_argument(
        "--settings", nargs="+", type=_setting, metavar="I,L", help="(iterations, ls_iterations) pairs, e.g. 8,6"
    )
    parser.add_argument(
        "--budget",
        type=float,
        metavar="S",
        help=f"wall seconds of timed calls per setting (default {BUDGET_FULL:.0f}, quick {BUDGET_QUICK:.0f})",
    )


def plan(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Plan:
    from hopper_mjx.config import RobotConfig  # light: no JAX

    sim_s = SIM_S_QUICK if args.quick else SIM_S_FULL
    calls = round(sim_s / (N_SUBSTEPS * RobotConfig().timestep)) - 1  # the compile call is the first period
    budget = args.budget or (BUDGET_QUICK if args.quick else BUDGET_FULL)
    cases = []
    for iterations, ls_iterations in args.settings or SETTINGS:
        spec = {
            "kind": "mjx",
            "impl": "jax",
            "lanes": args.lanes,
            "calls": calls,
            "seed": 0,
            "solver_iterations": iterations,
            "ls_iterations": ls_iterations,
            "budget_s": budget,
        }
        label = {"option": f"iterations={iterations} ls={ls_iterations}", "lanes": args.lanes}
        cases.append(physics_case(spec, label))
    return Plan(cases, {"n_substeps": N_SUBSTEPS, "sim_s": sim_s, "budget_s": budget})


BENCHMARK = Benchmark(
    name="solver",
    module="benchmarks.solver",
    doc=__doc__ or "",
    plan=plan,
    measure=measure,  # the physics benchmark's cases: its child measures them
    add_arguments=add_arguments,
    short=("steps_per_s", "sim_s", "nonfinite_lanes", "max_toe_depth_m", "hang", "error"),
    columns=(
        ("option", "solver"),
        ("steps_per_s", "steps/s"),
        ("sim_lane_s_per_s", "lane-s/s"),
        ("sim_s", "simulated s"),
        ("completed", "completed"),
        ("nonfinite_lanes", "non-finite lanes"),
        ("toe_sunk_lanes", "toe > 1 cm deep"),
        ("max_toe_depth_m", "max toe depth m"),
        ("fallen_lanes", "fallen lanes"),
        ("compile_s", "compile s"),
        ("hang", "hang"),
    ),
)

if __name__ == "__main__":
    sys.exit(main(BENCHMARK))
