"""Train the hopper's flight-phase balance policy with DDPG on batched MJX.

python train.py                          # the `quick` preset: minutes on a laptop CPU
python train.py --preset paper --run-dir runs/paper
python train.py --preset robust --train.lanes 1024 --ddpg.actor-lr 1e-4
python train.py --resume --run-dir runs/paper
python train.py --export runs/paper      # newest checkpoint -> runs/paper/policy.npz
python train.py --devices 1              # MJX on one CPU device (the default splits over one per core)
python train.py --distributed --coordinator host0:1234 --num-processes 2 --process-id 0   # one per host
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent


def build_parser() -> argparse.ArgumentParser:
    """The command line: run options, then one --section.field flag per config field (config-only imports)."""
    from hopper_mjx import cli
    from hopper_mjx.config import PRESETS

    parser = cli.OneLineParser(
        prog="train.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--preset", default=None, choices=list(PRESETS), help="starting configuration [default: quick]")
    parser.add_argument(
        "--run-dir", default=None, help="where checkpoints, logs and policy.npz go [default: runs/<preset>]"
    )
    parser.add_argument("--seed", type=int, default=None, help="training seed (same as --train.seed)")
    parser.add_argument(
        "--resume", action="store_true", help="continue the run in --run-dir from its newest checkpoint"
    )
    parser.add_argument(
        "--export", metavar="RUN_DIR", default=None, help="export RUN_DIR's newest checkpoint to policy.npz and exit"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (log lines only)")
    parser.add_argument(
        "--devices",
        type=int,
        default=None,
        help="split the lanes over this many devices [default: every accelerator, or with MJX on a CPU one "
        "device per core; --devices 1 turns that off]",
    )
    parser.add_argument(
        "--distributed",
        action="store_true",
        help="join a multi-process run (jax.distributed); without the three flags below JAX reads "
        "JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID or detects Slurm",
    )
    parser.add_argument("--coordinator", default=None, help="HOST:PORT of process 0 (with --distributed)")
    parser.add_argument("--num-processes", type=int, default=None, help="processes in the run (with --distributed)")
    parser.add_argument("--process-id", type=int, default=None, help="this process's rank (with --distributed)")
    cli.add_config_flags(parser)
    return parser


RESUMABLE = frozenset({"iterations", "checkpoint_every", "keep_checkpoints", "log_every"})  # --resume may change these


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    from hopper_mjx import cli
    from hopper_mjx.config import ConfigError, load_run_config

    parser = build_parser()
    args = parser.parse_args(argv)
    command = "python train.py " + shlex.join(argv)
    if args.devices is not None and args.devices < 1:
        cli.fail(parser.prog, f"--devices must be >= 1, got {args.devices}")
    run_dir = Path(args.run_dir or f"runs/{args.preset or 'quick'}")
    try:  # the config first, with nothing but the config module: the CPU device count must be set before JAX starts
        changes = cli.overrides(args)
        if args.seed is not None:
            changes.setdefault("train", {})["seed"] = args.seed
        if args.export:
            cfg = None
        elif args.resume:  # the run's own flags may be repeated (a job script's habit), a different value not
            cfg = cli.resume_config(load_run_config(run_dir), args.preset, changes, RESUMABLE)
        else:
            cfg = cli.build_config(args.preset or "quick", changes)
            if (run_dir / "checkpoints").exists():
                cli.fail(
                    parser.prog,
                    f"{run_dir} already holds a run; pass --resume to continue it or choose another --run-dir",
                )
    except ConfigError as error:
        cli.fail(parser.prog, str(error))
    cpu_devices = None if cfg is None or args.distributed else cli.split_over_cpu_cores(cfg, args.devices)

    import jax

    jax.config.update("jax_compilation_cache_dir", str(REPO / ".jax_cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    from hopper_mjx.versions import EngineVersionError

    try:
        from hopper_mjx.training import checkpoint, parallel, run
    except EngineVersionError as error:  # mujoco and mujoco-mjx from different releases
        cli.fail(parser.prog, str(error))

    if args.distributed:
        parallel.initialize_distributed(args.coordinator, args.num_processes, args.process_id)
    try:
        if args.export:
            print(f"exported {run.export_from_checkpoint(args.export, None, command)}")
            return 0
        devices = cli.training_devices(args.devices, cpu_devices, jax.default_backend(), jax.device_count())
        mesh = parallel.lane_mesh(devices) if devices > 1 else None
        where = f" on {devices} {jax.devices()[0].platform.upper()} devices" if mesh is not None else ""
        if parallel.is_main_process():
            what = "resuming" if args.resume else f"preset {args.preset or 'quick'}:"
            print(f"{what} {cfg.train.lanes} lanes x {cfg.train.iterations} iterations{where} -> {run_dir}")
        run.train(cfg, run_dir, command, resume=args.resume, show_progress=not args.no_progress, mesh=mesh)
    except (ConfigError, checkpoint.CheckpointError) as error:
        cli.fail(parser.prog, str(error))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
