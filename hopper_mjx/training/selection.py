"""Choosing among a run's saved checkpoints on validation seeds of any scenario, after training.

Training validates on one scenario as it goes (train.eval_scenario, flat ground by default), and at 32 seeds
every checkpoint of a good run may tie there. A policy that must also hold pushes can then be chosen among the
saved checkpoints on more seeds of the scenario it must hold, still from VALIDATION_SEED up, so the test seeds
(1,000,000 up) stay unseen by the choice:

    python -m hopper_mjx.training.selection runs/paper --scenario push_random --seeds 100 --export runs/paper/policy_push_random.npz

One compiled rollout serves every checkpoint (the weights are data). The rows are written beside the run as
selection_<scenario>_<seeds>.json; the export records the choice in its metadata ("selection").
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from hopper_mjx.config import ConfigError, replace
from hopper_mjx.ddpg import deployed_actor
from hopper_mjx.training import checkpoint


def checkpoint_steps(run_dir: str | Path) -> list[int]:
    """The run's complete checkpoints, oldest first."""
    mngr, _, _ = checkpoint.open_step(run_dir, None)  # the same errors as a restore: no folder, no checkpoint
    return sorted(int(s) for s in mngr.all_steps())


def validate_checkpoints(
    run_dir: str | Path,
    scenario: str,
    seeds: int,
    steps: Sequence[int] | None = None,
    physics: str | None = None,
    log: Callable[[str], None] = print,
) -> list[dict]:
    """Each checkpoint's deployed actor on `seeds` validation seeds of `scenario` (40 s, the run's own
    validation length): one row per step with its survival, mean time up (s), mean hops and wall-clock (s)."""
    from hopper_mjx.evaluation.setup import policy_params
    from hopper_mjx.training.validation import Validator

    steps = list(steps) if steps else checkpoint_steps(run_dir)
    cfg = checkpoint.load_config(run_dir)
    cfg = replace(cfg, train={"eval_scenario": scenario, "eval_seeds": seeds})
    if physics:
        cfg = replace(cfg, robot={"physics": physics})
    validator = Validator(cfg)  # checks the scenario and the seed count before anything runs
    rows = []
    for step in steps:
        policy = checkpoint.load_policy_from_checkpoint(run_dir, step)
        result = validator.run(policy_params(policy), step)
        rows.append(
            {
                "iteration": step,
                "survival": result.survival,
                "time_up_s": result.time_up_s,
                "hops": result.hops,
                "seconds": result.seconds,
            }
        )
        log(
            f"checkpoint {step:>6}: {result.survival:6.1%} of {seeds} seeds survive {scenario} "
            f"(mean time up {result.time_up_s:.1f} s, {result.seconds:.0f} s)"
        )
    return rows


def best(rows: Sequence[dict]) -> dict:
    """The row that survived most; ties go to the later checkpoint (trained longer), as in training."""
    return max(rows, key=lambda row: (row["survival"], row["iteration"]))


def build_parser() -> argparse.ArgumentParser:
    from hopper_mjx.cli import OneLineParser

    p = OneLineParser(
        prog="python -m hopper_mjx.training.selection",
        description="Validate every saved checkpoint of a run on one scenario's validation seeds; export the best.",
        allow_abbrev=False,
    )
    p.add_argument("run_dir", type=Path, help="a training run directory (with checkpoints/ and config.json)")
    p.add_argument("--scenario", default="flat", help="a scenario of eval.py (not push_sweep); default flat")
    p.add_argument("--seeds", type=int, default=100, help="validation seeds per checkpoint (from 2,000,000)")
    p.add_argument("--steps", default="", help="comma-separated checkpoint steps (default: every saved one)")
    p.add_argument("--physics", choices=("mjx", "mujoco-c"), help="physics to validate on (default: the run's)")
    p.add_argument("--export", type=Path, help="write the best checkpoint's policy here (a policy.npz)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        steps = [int(s) for s in args.steps.split(",") if s.strip()]
    except ValueError:
        print(f"error: --steps expects comma-separated integers, got {args.steps!r}", file=sys.stderr)
        return 2
    try:
        rows = validate_checkpoints(args.run_dir, args.scenario, args.seeds, steps, args.physics)
        chosen = best(rows)
        record = {"scenario": args.scenario, "seeds": args.seeds, "physics": args.physics, "rows": rows}
        out = args.run_dir / f"selection_{args.scenario}_{args.seeds}.json"
        out.write_text(json.dumps(record, indent=1) + "\n")
        print(f"best: checkpoint {chosen['iteration']} ({chosen['survival']:.1%}); wrote {out}")
        if args.export:
            cfg, learner, step = checkpoint.restore_learner(args.run_dir, chosen["iteration"])
            selection = {"scenario": args.scenario, "seeds": args.seeds, **chosen}
            path = checkpoint.export_policy(
                deployed_actor(learner, cfg.ddpg),
                learner.normalizer,
                cfg,
                args.export,
                " ".join(["python -m hopper_mjx.training.selection", *(argv if argv is not None else sys.argv[1:])]),
                {"iterations": step, "selection": selection},
            )
            print(f"exported checkpoint {step} -> {path}")
    except (ConfigError, checkpoint.CheckpointError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
