"""Choosing among a run's saved checkpoints on validation seeds of any scenario, after training.

Training validates on one scenario as it goes (train.eval_scenario, flat ground by default), and at 32 seeds
every checkpoint of a good run may tie there. A policy that must also hold pushes can then be chosen among the
saved checkpoints on more seeds of the scenario it must hold, still from VALIDATION_SEED up, so the test seeds
(1,000,000 up) stay unseen by the choice:

    python -m hopper_mjx.training.selection runs/paper --scenario push_random --seeds 100 --export runs/paper/policy_push_random.npz

Several scenarios (`--scenario push_random,push32_dirs`) rank the checkpoints by their mean survival over them.
One compiled rollout per scenario serves every checkpoint (the weights are data). The rows are written beside
the run as selection_<scenarios joined by +>_<seeds>.json; the export records the choice in its metadata
("selection") with the run's own training command.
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


AVERAGED = ("survival", "time_up_s", "hops")  # a row's figures, each the mean over its scenarios


def validate_checkpoints(
    run_dir: str | Path,
    scenarios: str | Sequence[str],
    seeds: int,
    steps: Sequence[int] | None = None,
    physics: str | None = None,
    log: Callable[[str], None] = print,
) -> list[dict]:
    """Each checkpoint's deployed actor on `seeds` validation seeds of each scenario (40 s, the run's own
    validation length): one row per step with its survival, mean time up (s) and mean hops, each the mean over
    the scenarios, its wall-clock (s), and with several scenarios each one's own figures ("by_scenario")."""
    from hopper_mjx.evaluation.setup import policy_params
    from hopper_mjx.training.validation import Validator

    names = [scenarios] if isinstance(scenarios, str) else list(scenarios)
    if not names or len(set(names)) != len(names):
        raise ConfigError(f"scenarios must be distinct and at least one, got {names}")
    steps = list(steps) if steps else checkpoint_steps(run_dir)
    cfg = checkpoint.load_config(run_dir)
    if physics:
        cfg = replace(cfg, robot={"physics": physics})
    # every scenario and the seed count are checked before anything runs
    validators = {name: Validator(replace(cfg, train={"eval_scenario": name, "eval_seeds": seeds})) for name in names}
    rows = []
    for step in steps:
        params = policy_params(checkpoint.load_policy_from_checkpoint(run_dir, step))
        results = {}
        for name, validator in validators.items():
            result = validator.run(params, step)
            results[name] = {
                "survival": result.survival,
                "time_up_s": result.time_up_s,
                "hops": result.hops,
                "drift_m": result.drift_m,
                "seconds": result.seconds,
            }
            log(
                f"checkpoint {step:>6}: {result.survival:6.1%} of {seeds} seeds survive {name} "
                f"(mean time up {result.time_up_s:.1f} s, drift {result.drift_m:.2f} m, {result.seconds:.0f} s)"
            )
        row = {"iteration": step, **{k: sum(r[k] for r in results.values()) / len(names) for k in AVERAGED}}
        row["seconds"] = sum(r["seconds"] for r in results.values())
        if len(names) > 1:
            row["by_scenario"] = results
        rows.append(row)
    return rows


def flat_drift(row: dict) -> float:
    """A selection row's drift on flat ground, m (the torso's mean horizontal path over its validation)."""
    return row["by_scenario"]["flat"]["drift_m"] if "by_scenario" in row else row["drift_m"]


def _holds_flat(row: dict) -> bool:
    """Every validation seed hopped the whole of flat ground: only then is its drift a measure of hopping in place
    (a checkpoint that falls at once travels little)."""
    return (row["by_scenario"]["flat"]["survival"] if "by_scenario" in row else row["survival"]) == 1.0


def best(rows: Sequence[dict], max_drift: float | None = None) -> dict:
    """The row that survived most; ties go to the later checkpoint (trained longer), as in training. With
    `max_drift` (m), only among the rows that hold flat ground on every seed and drift at most that there
    (ConfigError when none does)."""
    if max_drift is not None:
        holding = [row for row in rows if _holds_flat(row)]
        kept = [row for row in holding if flat_drift(row) <= max_drift]
        if not kept:
            least = min(holding, key=flat_drift, default=None)
            found = (
                f"the least: {flat_drift(least):.2f} m, checkpoint {least['iteration']}" if least else "none holds it"
            )
            raise ConfigError(
                f"no checkpoint holds flat ground on every validation seed while drifting <= {max_drift:g} m "
                f"({found}); train longer or allow more with --max-drift"
            )
        rows = kept
    return max(rows, key=lambda row: (row["survival"], row["iteration"]))


def build_parser() -> argparse.ArgumentParser:
    from hopper_mjx.cli import OneLineParser

    p = OneLineParser(
        prog="python -m hopper_mjx.training.selection",
        description="Validate every saved checkpoint of a run on one scenario's validation seeds; export the best.",
        allow_abbrev=False,
    )
    p.add_argument("run_dir", type=Path, help="a training run directory (with checkpoints/ and config.json)")
    p.add_argument(
        "--scenario",
        default="flat",
        help="a scenario of eval.py (not push_sweep), or several comma-separated, ranked by mean survival; default flat",
    )
    p.add_argument("--seeds", type=int, default=100, help="validation seeds per checkpoint (from 2,000,000)")
    p.add_argument("--steps", default="", help="comma-separated checkpoint steps (default: every saved one)")
    p.add_argument("--physics", choices=("mjx", "mujoco-c"), help="physics to validate on (default: the run's)")
    p.add_argument(
        "--max-drift",
        type=float,
        help="choose only among the checkpoints whose drift on flat ground's validation seeds (the torso's mean "
        "horizontal path over 40 s) is at most this many m; needs flat among --scenario",
    )
    p.add_argument("--export", type=Path, help="write the best checkpoint's policy here (a policy.npz)")
    return p


def main(argv: list[str] | None = None) -> int:
    from hopper_mjx.evaluation.setup import enable_compilation_cache

    args = build_parser().parse_args(argv)
    enable_compilation_cache()  # the validation rollouts train.py compiled (or an earlier selection) load from disk
    try:
        steps = [int(s) for s in args.steps.split(",") if s.strip()]
    except ValueError:
        print(f"error: --steps expects comma-separated integers, got {args.steps!r}", file=sys.stderr)
        return 2
    scenarios = [s.strip() for s in args.scenario.split(",")]
    if args.max_drift is not None and not (args.max_drift >= 0 and "flat" in scenarios):
        print(
            f"error: --max-drift needs a drift >= 0 m and flat among --scenario, got {args.max_drift}", file=sys.stderr
        )
        return 2
    try:
        rows = validate_checkpoints(args.run_dir, scenarios, args.seeds, steps, args.physics)
        record = {"scenario": args.scenario, "seeds": args.seeds, "physics": args.physics, "rows": rows}
        record["max_drift_m"] = args.max_drift
        out = args.run_dir / f"selection_{'+'.join(scenarios)}_{args.seeds}.json"
        out.write_text(json.dumps(record, indent=1) + "\n")  # the rows are kept even when none may be chosen
        chosen = best(rows, args.max_drift)
        mean = " (mean over the scenarios)" if len(scenarios) > 1 else ""
        drift = f", flat drift {flat_drift(chosen):.2f} m <= {args.max_drift:g} m" if args.max_drift is not None else ""
        print(f"best: checkpoint {chosen['iteration']} ({chosen['survival']:.1%}{mean}{drift}); wrote {out}")
        if args.export:
            cfg, learner, step = checkpoint.restore_learner(args.run_dir, chosen["iteration"])
            selection = {"scenario": args.scenario, "seeds": args.seeds, "max_drift_m": args.max_drift, **chosen}
            trained_by = json.loads((args.run_dir / checkpoint.CONFIG_FILE).read_text()).get("command", "")
            path = checkpoint.export_policy(
                deployed_actor(learner, cfg.ddpg),
                learner.normalizer,
                cfg,
                args.export,
                " ".join(["python -m hopper_mjx.training.selection", *(argv if argv is not None else sys.argv[1:])]),
                {"iterations": step, "selection": selection, "training_command": trained_by},
            )
            print(f"exported checkpoint {step} -> {path}")
    except (ConfigError, checkpoint.CheckpointError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
