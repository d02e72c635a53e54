"""Run one robot in stock MuJoCo with the deploy controller: live in mujoco.viewer, or headless with eval.py's measures.

python -m hopper_mjx.deploy --policy policies/paper.npz
python -m hopper_mjx.deploy --policy policies/paper.npz --headless --seconds 40 --seed 1000000 --json out.json
python -m hopper_mjx.deploy --controller baseline --headless --push 25@0.8:0 --drop 3@3 --tilt 3@3:90
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from hopper_mjx.config import FIRST_EVAL_SEED, MODEL_PATH


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m hopper_mjx.deploy",
        description="The hybrid controller (NumPy) on one robot in stock MuJoCo, live in the viewer or headless.",
        allow_abbrev=False,
    )
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", type=Path, help="an exported policy.npz: the actor sets the flight arm torques")
    who.add_argument("--controller", choices=("baseline", "none"), help="no policy: the classical flight controller")
    p.add_argument("--headless", action="store_true", help="no window: run, print and (with --json) write the measures")
    p.add_argument("--seconds", type=float, default=40.0, help="robot time to run, s (paper: 40)")
    p.add_argument("--seed", type=int, default=FIRST_EVAL_SEED, help="eval.py's initial state for this seed")
    p.add_argument("--json", type=Path, help="write the measures here")
    p.add_argument("--push", action="append", default=[], help="FORCE@TIME[:HEADING]: N for 0.1 s at s, deg from +x")
    p.add_argument("--drop", action="append", default=[], help="CM@HOP: the ground CM cm lower at touchdown HOP")
    p.add_argument("--tilt", action="append", default=[], help="DEG@HOP[:AXIS]: ground tilted, axis deg from +x (90)")
    p.add_argument("--model", type=Path, default=MODEL_PATH, help="the MJCF (must be the one the policy learned on)")
    p.add_argument("--obs-frame", choices=("world", "heading"), help="check the policy observes in this frame")
    return p


def has_display() -> bool:
    """A window can open: a display on Linux (X11 or Wayland); other systems are assumed to have one."""
    return not sys.platform.startswith("linux") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from hopper_mjx.deploy.controller import DeployError, HybridController, controller_config
    from hopper_mjx.deploy.episode import Robot, parse_drop, parse_push, parse_tilt
    from hopper_mjx.numpy_policy import NumpyPolicy, PolicyFileError
    from hopper_mjx.sim.model import build_mj_model

    try:
        if not args.headless and not has_display():
            raise DeployError("no display to open the viewer on: add --headless (or run under xvfb-run)")
        if not args.seconds > 0:
            raise DeployError(f"--seconds must be > 0, got {args.seconds}")
        if not 0 <= args.seed < 2**32:
            raise DeployError(f"--seed must be a 32-bit unsigned integer, got {args.seed}")
        pushes = tuple(parse_push(t) for t in args.push)
        ground = tuple(parse_drop(t) for t in args.drop) + tuple(parse_tilt(t) for t in args.tilt)
        policy = NumpyPolicy.load(args.policy) if args.policy else None
        cfg = controller_config(policy, args.controller or "policy", args.model, args.obs_frame)
        model = build_mj_model(cfg.robot)
        from hopper_mjx.deploy.start import initial_state  # JAX, for eval.py's start of this seed only

        qpos, qvel = initial_state(cfg, args.seed, args.seconds)
        robot = Robot(model, HybridController(model, cfg, policy), qpos, qvel, pushes, ground)
    except (DeployError, PolicyFileError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.headless:
        result = robot.run(args.seconds)
    else:
        from hopper_mjx.deploy.viewer import run_viewer

        result = run_viewer(robot, args.seconds)
    result = {"seed": args.seed, **result}
    print(json.dumps(result))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
