"""The results table's evaluations: eval.py on every column of the README's table, 100 test seeds each, kept
as benchmarks/results/eval_<name>.json (each scenario's summary, without the per-lane arrays) for the tables
that `python -m benchmarks.render` writes into README.md and docs/evaluation.md.

    python -m benchmarks.evaluation                      # run all five evaluations (~50 min on 2 cores)
    python -m benchmarks.evaluation --only paper robust beyond  # the committed policies only
    python -m benchmarks.evaluation --from out           # keep what eval.py already wrote to out/eval_<name>/
    python -m benchmarks.evaluation --quick              # 8 seeds each: eval_<name>_quick.json (a smoke run)
    python -m benchmarks.evaluation --only paper --scenario push_any30,push_any36  # measure these, keep the rest

With --scenario, eval.py runs those scenarios alone and their entries replace (or join, in eval.py's order) the
ones in eval_<name>.json; the file's `added` list says which entries were measured when, by which command.

eval.py runs with XLA's CPU instruction set pinned as the recipes pin it (`hopper_mjx.recipes.ISA_FLAG`). Each file
records the eval.py command, the machine and versions, the MJCF's sha256, the commit, and for a
policy the sha256 of the policy file; with --from, also when eval.py wrote the results it was made from.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks.harness import REPO, RESULTS_DIR, machine_info, write_results
from hopper_mjx.recipes import RecipeError, stage_env

SEEDS, QUICK_SEEDS = 100, 8
# file name -> (column name in the table, eval.py flags)
RUNS: dict[str, tuple[str, list[str]]] = {
    "none": ("none", ["--controller", "none", "--physics", "mujoco-c", "--scenario", "flat"]),
    "baseline": ("baseline", ["--controller", "baseline", "--physics", "mujoco-c", "--scenario", "all"]),
    "paper": ("paper policy", ["--policy", "policies/paper.npz", "--scenario", "all"]),
    "robust": ("robust policy", ["--policy", "policies/robust.npz", "--scenario", "all"]),
    "beyond": ("beyond policy", ["--policy", "policies/beyond.npz", "--scenario", "all"]),
}
DROPPED = ("per_lane",)  # per-seed arrays: in eval.py's own results.json, not in the summary


def summary(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """eval.py's results.json without the per-lane arrays (what the tables need, a few kB)."""
    return [{k: v for k, v in r.items() if k not in DROPPED} for r in results]


def _sha256(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


def keep(name: str, out_dir: Path, summarized_from: bool, seeds: int = SEEDS, suffix: str = "") -> Path:
    """Write benchmarks/results/eval_<name><suffix>.json from eval.py's `out_dir`/results.json."""
    column, flags = RUNS[name]
    source = (out_dir / "results.json").resolve()
    shown = source.relative_to(REPO) if source.is_relative_to(REPO) else source
    payload: dict[str, Any] = {
        "column": column,
        "command": " ".join(["python eval.py", *flags, "--seeds", str(seeds), "--out", str(shown.parent)]),
    }
    if "--policy" in flags:
        policy = REPO / flags[flags.index("--policy") + 1]
        payload["policy_sha256"] = _sha256(policy)
    if summarized_from:
        payload["summarized_from"] = str(shown)
        payload["results_written_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(source.stat().st_mtime))
    payload["results"] = summary(json.loads(source.read_text()))
    return write_results(f"eval_{name}{suffix}", payload)


def add_scenarios(name: str, out_dirs: list[Path], seeds: int = SEEDS) -> Path:
    """Merge eval.py's results of a few scenarios (`out_dirs`, one each) into benchmarks/results/eval_<name>.json."""
    from hopper_mjx.evaluation.scenarios import GROUPS  # the order of eval.py's --scenario all

    path = RESULTS_DIR / f"eval_{name}.json"
    payload = json.loads(path.read_text())
    new = [r for d in out_dirs for r in summary(json.loads((d / "results.json").read_text()))]
    by_name = {r["scenario"]: r for r in payload["results"]} | {r["scenario"]: r for r in new}
    order = [s.name for s in GROUPS["all"]]
    payload["results"] = sorted(
        by_name.values(), key=lambda r: order.index(r["scenario"]) if r["scenario"] in order else len(order)
    )
    flags = RUNS[name][1]
    scenario = flags.index("--scenario") + 1
    added = {
        "scenarios": [r["scenario"] for r in new],
        "commands": [
            " ".join(
                ["python eval.py", *flags[:scenario], r["scenario"], *flags[scenario + 1 :], "--seeds", str(seeds)]
            )
            for r in new
        ],
        "machine": machine_info(),
    }
    payload["added"] = [a for a in payload.get("added", []) if not set(a["scenarios"]) & set(added["scenarios"])]
    payload["added"].append(added)
    path.write_text(json.dumps(payload, indent=2) + "\n")
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.evaluation", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("--only", nargs="+", choices=list(RUNS), metavar="NAME", help="these columns only")
    parser.add_argument("--from", dest="source", type=Path, metavar="DIR", help="summarize DIR/eval_<name>/ only")
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_SEEDS} seeds each (a smoke run, not for quoting)")
    parser.add_argument("--scenario", help="comma-separated scenarios to measure and merge into the kept files")
    args = parser.parse_args(argv)
    try:  # eval.py under the recipes' pinned instruction set, so a column equals its recipe's test stage
        os.environ.update(stage_env())
    except RecipeError as error:
        parser.error(str(error))
    if args.scenario:
        for name in args.only or list(RUNS):
            out_dirs = []
            for scenario in args.scenario.split(","):
                flags = list(RUNS[name][1])
                flags[flags.index("--scenario") + 1] = scenario.strip()
                out_dirs.append(REPO / "out" / f"eval_{name}" / scenario.strip())
                flags += ["--seeds", str(SEEDS), "--out", str(out_dirs[-1]), "--no-figures"]
                print(f"=== python eval.py {' '.join(flags)}", flush=True)
                if subprocess.run([sys.executable, "eval.py", *flags], cwd=REPO).returncode:
                    print(f"eval.py failed for {name}; its results file is unchanged", file=sys.stderr)
                    return 1
            print(f"wrote {add_scenarios(name, out_dirs).relative_to(REPO)}")
        return 0
    names = args.only or list(RUNS)
    seeds, suffix = (QUICK_SEEDS, "_quick") if args.quick else (SEEDS, "")
    for name in names:
        if args.source is not None:
            out_dir = args.source / f"eval_{name}"
            if not (out_dir / "results.json").is_file():
                parser.error(f"no eval.py results in {out_dir} (expected {out_dir / 'results.json'})")
        else:
            out_dir = REPO / "out" / f"eval_{name}{suffix}"
            flags = [*RUNS[name][1], "--seeds", str(seeds), "--out", str(out_dir), "--no-figures"]
            print(f"=== python eval.py {' '.join(flags)}", flush=True)
            if subprocess.run([sys.executable, "eval.py", *flags], cwd=REPO).returncode:
                print(f"eval.py failed for {name}; its results file is unchanged", file=sys.stderr)
                return 1
        path = keep(name, out_dir, args.source is not None, seeds, suffix)
        print(f"wrote {path.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
