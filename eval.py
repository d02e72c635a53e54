"""Evaluate a controller or a trained policy on the paper's tests and ours; a thin CLI over hopper_mjx.evaluation.

    python eval.py --policy policy.npz --scenario all
    python eval.py --controller baseline --scenario flat --seeds 8 --duration-s 10
    python eval.py --checkpoint runs/quick --scenario push --force 28 --direction-deg 90 --at-time 0.8
    python eval.py --controller none --scenario drop --height-cm 4 --at-hop 3 --video

Writes results.json, results.csv, one trace .npz and the figures per scenario, and (with --video) a GIF/MP4
into --out. Seeds start at 1,000,000 so they never overlap training's.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported lazily below, so that --help and bad flags answer before JAX loads
    from hopper_mjx.config import Config
    from hopper_mjx.numpy_policy import NumpyPolicy

REPO = Path(__file__).resolve().parent
PARAMETRIC_OPTIONS = {
    "push": ("force", "duration", "direction_deg", "at_time"),
    "drop": ("height_cm", "at_hop", "second_hop"),
    "tilt": ("deg", "axis_deg", "at_hop"),
}
PARAMETRIC_DEFAULTS = {
    "force": 25.0,
    "duration": 0.1,
    "direction_deg": 0.0,
    "at_time": 0.8,
    "height_cm": 3.0,
    "at_hop": 3,
    "second_hop": 0,
    "deg": 3.0,
    "axis_deg": 90.0,
}


def build_parser() -> argparse.ArgumentParser:
    """The CLI; every option says its unit."""
    from hopper_mjx.evaluation import FIRST_EVAL_SEED
    from hopper_mjx.evaluation.scenarios import names

    p = argparse.ArgumentParser(
        prog="eval.py",
        description="Evaluate the hopper on the paper's tests and ours, many seeds in parallel lanes.",
        allow_abbrev=False,
    )
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", type=Path, help="an exported policy.npz (flight arm torques from the actor)")
    who.add_argument("--checkpoint", type=Path, help="a training run's checkpoint directory (newest checkpoint)")
    who.add_argument(
        "--controller",
        choices=("none", "baseline"),
        help="no learned policy: none = all actuators off (the paper's passive drop), baseline = jump PD + classical flight torques",
    )
    p.add_argument("--step", type=int, help="with --checkpoint: that checkpoint step (default: the newest)")
    p.add_argument("--scenario", default="all", help=f"one of: {', '.join(names())}")
    p.add_argument("--seeds", type=int, default=64, help="seeds (parallel lanes) per scenario")
    p.add_argument("--seed", type=int, default=FIRST_EVAL_SEED, help=f"first seed, >= {FIRST_EVAL_SEED:,}")
    p.add_argument("--duration-s", type=float, default=40.0, help="episode length, s (paper: 40)")
    p.add_argument(
        "--batch", type=int, default=None, help="lanes per rollout [default: as many as fit in memory, at most 1024]"
    )
    p.add_argument("--out", type=Path, default=REPO / "out" / "eval", help="output directory")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument(
        "--physics",
        choices=("mjx", "mujoco-c"),
        help="physics backend (default: the policy's own, else mjx); mujoco-c is the faster one on a CPU",
    )
    p.add_argument("--video", action="store_true", help="render the first scenario's first seed (needs OpenGL)")
    p.add_argument("--video-s", type=float, default=10.0, help="seconds of episode in the video")
    g = p.add_argument_group("parametric scenarios (--scenario push | drop | tilt)")
    g.add_argument("--force", type=float, help="push: force, N (default 25)")
    g.add_argument("--duration", type=float, help="push: duration, s (default 0.1)")
    g.add_argument("--direction-deg", type=float, help="push: direction, deg from +x (default 0)")
    g.add_argument("--at-time", type=float, help="push: start, s into the episode (default 0.8)")
    g.add_argument("--height-cm", type=float, help="drop: ground lowered by, cm; negative raises (default 3)")
    g.add_argument("--at-hop", type=int, help="drop/tilt: touchdown number, from 1 (default 3)")
    g.add_argument("--second-hop", type=int, help="drop: touchdown where the drop repeats, 0 = none (default 0)")
    g.add_argument("--deg", type=float, help="tilt: angle, deg (default 3)")
    g.add_argument("--axis-deg", type=float, help="tilt: horizontal axis, deg from +x (default 90 = about y)")
    return p


def parametric_scenario(args: argparse.Namespace) -> list:
    """The scenarios named by --scenario, with the parametric options checked against it."""
    from hopper_mjx.evaluation import EvalError, scenarios

    given = {k for opts in PARAMETRIC_OPTIONS.values() for k in opts if getattr(args, k) is not None}
    allowed = set(PARAMETRIC_OPTIONS.get(args.scenario, ()))
    if given - allowed:
        flags = ", ".join("--" + k.replace("_", "-") for k in sorted(given - allowed))
        raise EvalError(f"{flags} do not apply to --scenario {args.scenario}")
    if args.scenario not in PARAMETRIC_OPTIONS:
        return list(scenarios.select(args.scenario))
    values = {k: PARAMETRIC_DEFAULTS[k] if getattr(args, k) is None else getattr(args, k) for k in allowed}
    return [getattr(scenarios, args.scenario)(**values)]


def load_checkpoint_policy(directory: Path, step: int | None = None) -> NumpyPolicy:
    """The newest (or the given) checkpoint's policy (a NumpyPolicy), checked like an exported one."""
    from hopper_mjx import evaluation as ev
    from hopper_mjx.training.checkpoint import CheckpointError, load_policy_from_checkpoint

    if not directory.is_dir():
        raise ev.EvalError(f"no checkpoint directory at {str(directory)!r}")
    try:
        policy = load_policy_from_checkpoint(directory, step)
    except (CheckpointError, OSError, ValueError, KeyError) as error:
        raise ev.EvalError(f"cannot load a policy from checkpoint {str(directory)!r}: {error}") from None
    return ev.check_policy(policy, str(directory))


def evaluation_config(args: argparse.Namespace, policy: NumpyPolicy | None) -> Config:
    """The config the scenarios run under: a policy's own (its robot, controllers and actions, acting in flight),
    else the default one with --controller; --physics replaces the engine."""
    from hopper_mjx import evaluation as ev
    from hopper_mjx.config import replace

    base = ev.config_from_policy(policy) if policy is not None else None
    cfg = ev.eval_config("policy" if policy is not None else args.controller, args.duration_s, base)
    return replace(cfg, robot={"physics": args.physics}) if args.physics else cfg


def run(args: argparse.Namespace) -> int:
    """Load the controller, run the scenarios, print the table, write the reports."""
    from hopper_mjx import evaluation as ev

    ev.check_seeds(args.seed, args.seeds)
    if not (args.video_s > 0 and math.isfinite(args.video_s)):
        raise ev.EvalError(f"--video-s must be a positive number of seconds, got {args.video_s}")
    if args.step is not None and args.checkpoint is None:
        raise ev.EvalError("--step picks a checkpoint: give it with --checkpoint RUN_DIR")
    chosen = parametric_scenario(args)
    policy, tags = None, {}
    if args.policy is not None:
        policy, tags = ev.load_policy(args.policy), {"policy": str(args.policy)}
    elif args.checkpoint is not None:
        policy = load_checkpoint_policy(args.checkpoint, args.step)
        tags = {"checkpoint": str(args.checkpoint)} | ({} if args.step is None else {"step": args.step})
    cfg = evaluation_config(args, policy)
    evaluator = ev.Evaluator(cfg, args.seeds, policy, batch=args.batch, progress=True)
    results, _ = ev.evaluate(chosen, evaluator, args.seed, args.out, figures=not args.no_figures, tags=tags)
    print()
    print(ev.format_table(results))
    print(
        f"\nwrote {args.out / 'results.json'}, {args.out / 'results.csv'}" + ("" if args.no_figures else " and figures")
    )
    if args.video:
        from hopper_mjx.evaluation.figures import make_video

        first = chosen[0].name
        video, hint = make_video(
            args.out / f"{first}_trace.npz", args.out / f"{first}_seed{args.seed}.mp4", 0, args.video_s
        )
        print(f"video: {video}" if video else hint)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Parse, run; user errors exit with status 2 and one line on stderr, no traceback."""
    from hopper_mjx.versions import EngineVersionError

    try:
        from hopper_mjx.evaluation import EvalError, enable_compilation_cache
    except EngineVersionError as error:  # mujoco and mujoco-mjx from different releases
        sys.stderr.write(f"eval.py: error: {error}\n")
        return 2
    from hopper_mjx.config import ConfigError
    from hopper_mjx.evaluation.scenarios import ScenarioError
    from hopper_mjx.numpy_policy import PolicyFileError

    enable_compilation_cache()  # REPO_CACHE, the one train.py uses
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return run(args)
    except (EvalError, ConfigError, PolicyFileError, ScenarioError) as error:
        parser.exit(2, f"eval.py: error: {' '.join(str(error).split())}\n")
    return 2


if __name__ == "__main__":
    sys.exit(main())
