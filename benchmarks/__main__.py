"""Rerun every benchmark and the results table's evaluations, then render the tables of README.md and docs/.

    python -m benchmarks --full                   # every benchmark as docs/ quotes it (~2.5 h on 2 cores)
    python -m benchmarks --quick                  # a smoke run of each: *_quick.json, docs/ untouched
    python -m benchmarks --full --only physics env

Each benchmark runs as its own `python -m benchmarks.<name>` (its children inherit nothing from the others,
e.g. the scaling benchmark's forced device count); one that fails or hangs is reported and the rest still run.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

from benchmarks.harness import REPO

# name -> (the flags docs/ quotes it with, about how long the full run takes here on 2 cores, min)
FULL_RUNS: dict[str, tuple[list[str], int]] = {
    "physics": ([], 3),
    "solver": ([], 10),
    "mjx_profile": ([], 30),  # where MJX's step goes, its levers, Newton's deadlock re-checked
    "env": ([], 6),
    "train": (["--presets", "quick", "--lanes", "128", "1024"], 10),
    "substep": ([], 4),
    "scaling": (["--lanes", "256", "1024"], 6),
    "peers": (["--budget", "768000"], 13),  # 300 of the default preset's iterations, each agent
    "time_to_target": ([], 60),
    "evaluation": ([], 40),  # eval.py on the results table's four columns, 100 seeds each
    "deploy": ([], 2),  # the NumPy controller on one stock-MuJoCo robot: us per step, real-time factor
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--full", action="store_true", help="the runs docs/ quotes; then re-render docs/ tables")
    mode.add_argument("--quick", action="store_true", help="a smoke run of each benchmark (not for quoting)")
    parser.add_argument("--only", nargs="+", choices=list(FULL_RUNS), metavar="NAME", help="these benchmarks only")
    args = parser.parse_args(argv)
    names = args.only or list(FULL_RUNS)
    if args.full:
        minutes = sum(FULL_RUNS[n][1] for n in names)
        print(f"running {', '.join(names)}: about {minutes} min on a 2-core CPU", flush=True)
    failed = []
    for name in names:
        flags = ["--quick"] if args.quick else FULL_RUNS[name][0]
        print(f"\n=== python -m benchmarks.{name} {' '.join(flags)}", flush=True)
        started = time.perf_counter()
        rc = subprocess.run([sys.executable, "-m", f"benchmarks.{name}", *flags], cwd=REPO).returncode
        print(f"=== {name}: exit {rc} after {time.perf_counter() - started:.0f} s", flush=True)
        if rc:
            failed.append(name)
    if args.full:
        from benchmarks.render import plot_time_to_target, render_docs

        for path in render_docs():
            print(f"rendered the tables of {path.relative_to(REPO)}")
        if figure := plot_time_to_target():
            print(f"drew {figure.relative_to(REPO)}")
    if failed:
        print(f"failed or hung: {', '.join(failed)} (their rows say which case and why)", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
