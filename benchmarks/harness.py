"""The one harness every benchmark runs on: a child process per case, timing, machine info, JSON, printing.

A benchmark module says only what it measures: a `Benchmark` (its name, its flags, the cases a run is made of,
how one case is measured in the child, the columns of its table) and `main(BENCHMARK)`. The harness does the
rest. Every case runs in its own child process (`python -m <module> --case JSON`), so a deadlocked XLA call
(see shared/design/platform.md: batched LAPACK Cholesky on 2 cores) is reported as a hang instead of blocking
the whole run, and each case's peak RSS is its own. Every results file records the machine, the package
versions, the MJCF's sha256 and the commit it was measured on.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import queue
import resource
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from hopper_mjx.recipes import host_cpu

REPO = Path(__file__).resolve().parent.parent
RESULTS_DIR = REPO / "benchmarks" / "results"
CACHE_DIR = REPO / ".jax_cache"
RESULT_TAG = "BENCH_RESULT "  # prefix of the one stdout line a child case reports through
PROGRESS_TAG = "BENCH_PROGRESS "  # prefix of the heartbeat lines that tell the parent a child is alive


def enable_compilation_cache(cache_dir: Path = CACHE_DIR) -> Path:
    """Point JAX's persistent compilation cache at the repo's cache, so reruns skip the 10-30 s compiles."""
    import jax

    cache_dir.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(cache_dir))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return cache_dir


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MiB (ru_maxrss is KiB on Linux, bytes on macOS)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    scale = 1024.0 * 1024.0 if sys.platform == "darwin" else 1024.0
    try:
        import psutil

        current = psutil.Process().memory_info().rss / (1024.0 * 1024.0)
    except ImportError:
        current = 0.0
    return round(max(peak / scale, current), 1)


def _version(module: str) -> str | None:
    try:
        from importlib.metadata import version

        return version(module)
    except Exception:
        return None


def _mjcf_sha256() -> str | None:
    from hopper_mjx.config import MODEL_PATH  # light: no MuJoCo or JAX
    from hopper_mjx.sim.robot import model_sha256

    return model_sha256(MODEL_PATH)


CODE = ("hopper_mjx", "benchmarks/*.py", "models", "pyproject.toml")  # what a measurement depends on


def _commit() -> str | None:
    """HEAD, with "+dirty" when the code differs from it: a result measured on uncommitted code says so
    (edits to docs or results do not count)."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", *CODE], cwd=REPO,
                               capture_output=True, text=True)  # fmt: skip
    except OSError:
        return None
    if head.returncode != 0:
        return None
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def machine_info() -> dict[str, Any]:
    """What the numbers depend on: cores (and how many this process may use), load, versions, model, commit."""
    host = host_cpu()
    info: dict[str, Any] = {
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu": host["cpu"],  # the CPU's kind: float32 results and timings both move with it (docs/results.md)
        "isa": host["isa"],
        "jax": _version("jax"),
        "jaxlib": _version("jaxlib"),
        "mujoco": _version("mujoco"),
        "mujoco_mjx": _version("mujoco-mjx"),
        "numpy": _version("numpy"),
        "warp_lang": _version("warp-lang"),
        "mujoco_warp": _version("mujoco-warp"),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "loadavg_at_start": [round(x, 2) for x in os.getloadavg()],
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "mjcf_sha256": _mjcf_sha256(),
        "commit": _commit(),
    }
    if hasattr(os, "sched_getaffinity"):
        info["usable_cpus"] = len(os.sched_getaffinity(0))
    try:
        import psutil

        info["cpu_count_physical"] = psutil.cpu_count(logical=False)
        info["memory_gb"] = round(psutil.virtual_memory().total / 2**30, 1)
    except ImportError:
        pass
    return info


@dataclass
class Timing:
    """Wall times of one compile-and-run measurement, s."""

    compile_s: float  # first call: trace + compile (or cache load) + one run
    call_s: list[float] = field(default_factory=list)  # each timed call, blocked until ready

    @property
    def total_s(self) -> float:
        return float(sum(self.call_s))

    @property
    def median_s(self) -> float:
        return float(statistics.median(self.call_s))

    def summary(self) -> dict[str, float]:
        """The figures worth keeping in JSON (not every call's time)."""
        if not self.call_s:
            return {"compile_s": round(self.compile_s, 3), "calls": 0}
        return {
            "compile_s": round(self.compile_s, 3),
            "calls": len(self.call_s),
            "total_s": round(self.total_s, 4),
            "median_call_s": round(self.median_s, 5),
            "min_call_s": round(min(self.call_s), 5),
            "max_call_s": round(max(self.call_s), 5),
        }


def time_calls(
    call: Callable[[Any, int], Any],
    state: Any,
    reps: int,
    budget_s: float | None = None,
    warmup: int = 0,
) -> tuple[Any, Timing]:
    """Run `state = call(state, i)` once to compile, `warmup` more times untimed, then `reps` timed times.

    Every call is blocked until ready. Consecutive calls chain their state, as training does, so nothing is
    measured on a stale input. The first call (i = 0) is reported as compile time. With `budget_s`, stops
    early once the timed calls have used that much wall time (the caller sees fewer entries in `call_s`).
    """
    import jax

    start = time.perf_counter()
    state = jax.block_until_ready(call(state, 0))
    timing = Timing(compile_s=time.perf_counter() - start)
    progress(0, reps)
    for i in range(1, warmup + 1):
        state = jax.block_until_ready(call(state, i))
        progress(0, reps)
    for i in range(warmup + 1, warmup + reps + 1):
        start = time.perf_counter()
        state = jax.block_until_ready(call(state, i))
        timing.call_s.append(time.perf_counter() - start)
        progress(i - warmup, reps)
        if budget_s is not None and timing.total_s >= budget_s:
            break
    return state, timing


def progress(done: int, total: int) -> None:
    """Heartbeat for the parent's hang detector (no-op cost: one short stdout line)."""
    print(f"{PROGRESS_TAG}{done}/{total}", flush=True)


def report_child_result(result: dict[str, Any]) -> None:
    """Hand a child case's result to the parent (the parent parses the tagged stdout line)."""
    result.setdefault("peak_rss_mb", peak_rss_mb())
    print(RESULT_TAG + json.dumps(result), flush=True)


def run_isolated(
    argv: Sequence[str],
    label: dict[str, Any],
    stall_s: float,
    first_stall_s: float,
    total_s: float,
) -> dict[str, Any]:
    """Run one case as `python argv...` in the repository; return its result, or `label` + hang/error fields.

    A hang is declared when the child prints no heartbeat for `stall_s` (or `first_stall_s` before its
    first call, which includes compilation), or runs longer than `total_s`. A signal.alarm in-process would
    not do: a deadlocked XLA call never returns to the interpreter, so the handler never runs.
    """
    cmd = [sys.executable, *argv]
    started = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=None, text=True, cwd=REPO, bufsize=1)
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    result: dict[str, Any] | None = None
    heartbeats = 0
    why = ""
    while True:
        elapsed = time.perf_counter() - started
        wait = min(first_stall_s if heartbeats == 0 else stall_s, total_s - elapsed)
        if wait <= 0:
            why = f"ran longer than {total_s:.0f} s"
            break
        try:
            line = lines.get(timeout=wait)
        except queue.Empty:
            why = f"no progress for {wait:.0f} s" if total_s - elapsed > wait else f"ran longer than {total_s:.0f} s"
            break
        if line is None:
            break
        if line.startswith(PROGRESS_TAG.strip()):
            heartbeats += 1
        elif line.startswith(RESULT_TAG):
            result = json.loads(line[len(RESULT_TAG) :])
        else:
            sys.stdout.write(line)  # the child's own prints (library warnings) pass through
    wall = round(time.perf_counter() - started, 1)
    if why:
        proc.kill()  # only the child we started; XLA's threads die with it
        proc.wait()
        return {**label, "hang": True, "hang_reason": why, "heartbeats": heartbeats, "wall_s": wall}
    rc = proc.wait()
    if result is None:
        return {**label, "hang": False, "error": f"child exited with code {rc} and no result", "wall_s": wall}
    return {**label, "hang": False, **result, "wall_s": wall}


def write_results(
    name: str, payload: dict[str, Any], json_path: str | None = None, machine: dict[str, Any] | None = None
) -> Path:
    """Write `payload` to benchmarks/results/<name>.json, or to `json_path` instead (a probe, or a run of a few
    cases, then leaves the committed results and the tables rendered from them alone), after the machine
    info: `machine`, taken when the run started (its commit and load), or read now."""
    payload = {"benchmark": name, "machine": machine or machine_info(), **payload}
    text = json.dumps(payload, indent=2, default=_json_default) + "\n"
    path = Path(json_path) if json_path else RESULTS_DIR / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "__dataclass_fields__"):
        return asdict(value)
    return str(value)


def markdown_table(rows: list[dict[str, Any]], columns: list[tuple[str, str]]) -> str:
    """Rows as a markdown table; `columns` is (key, header); missing values print as '-'."""

    def cell(value: Any) -> str:
        if value is None:
            return "-"
        if isinstance(value, bool):
            return "yes" if value else "no"
        if isinstance(value, float):
            return f"{value:,.0f}" if abs(value) >= 100 else f"{value:.3g}"
        return str(value)

    lines = ["| " + " | ".join(h for _, h in columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(row.get(k)) for k, _ in columns) + " |" for row in rows]
    return "\n".join(lines)


# ----- what a benchmark module declares, and the one main loop that runs it -----


@dataclass(frozen=True)
class Case:
    """One row of a run: what it is (`label`), what its child measures (`spec`), and when it counts as hung.

    `module` names another benchmark whose child measures it (the solver benchmark's cases run in the physics
    benchmark's child); `skip` records a row that cannot run here, and why.
    """

    label: dict[str, Any]
    spec: dict[str, Any] = field(default_factory=dict)
    stall_s: float = 300.0  # no heartbeat for this long after the first one: hung
    first_stall_s: float = 600.0  # before the first heartbeat (a cold compile included)
    total_s: float = 3600.0  # the whole case, s
    module: str | None = None
    skip: str | None = None


@dataclass(frozen=True)
class Plan:
    """What the parent runs: the cases in order, and the fields the results file records beside them."""

    cases: list[Case]
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Benchmark:
    """A benchmark, declared: everything else (children, hang guard, JSON, table) is the harness's.

    `plan(args, parser)` runs in the parent without JAX and may call `parser.error`; `measure(spec)` runs in
    the child and returns the case's figures; `finish(results, args)` may add fields across rows (ratios
    between cases, goals) and returns extra fields for the file; `short` are the keys printed after a case.
    """

    name: str  # results/<name>.json, results/<name>_quick.json for --quick
    module: str  # e.g. "benchmarks.physics": the children run `python -m <module> --case JSON`
    doc: str
    plan: Callable[[argparse.Namespace, argparse.ArgumentParser], Plan]
    measure: Callable[[dict[str, Any]], dict[str, Any]]
    columns: Sequence[tuple[str, str]]
    add_arguments: Callable[[argparse.ArgumentParser], None] = lambda parser: None
    finish: Callable[[list[dict[str, Any]], argparse.Namespace], dict[str, Any]] | None = None
    short: Sequence[str] = ("hang", "error")


def make_parser(bench: Benchmark) -> argparse.ArgumentParser:
    """The benchmark's flags after the ones every benchmark shares (--json, --quick, the hidden --case)."""
    parser = argparse.ArgumentParser(
        prog=f"python -m {bench.module}", description=bench.doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--json", metavar="PATH", help="write the results JSON here instead of benchmarks/results/<name>.json"
    )
    parser.add_argument(
        "--quick", action="store_true", help="small sizes and few repetitions (a smoke run, not for quoting)"
    )
    parser.add_argument("--case", help=argparse.SUPPRESS)  # internal: measure one case in this (child) process
    bench.add_arguments(parser)
    return parser


def run_case(case: Case, default_module: str) -> dict[str, Any]:
    """One case in its own child process, with the hang guard; a skipped case becomes its label and reason."""
    if case.skip:
        return {**case.label, "skipped": True, "reason": case.skip}
    argv = ["-m", case.module or default_module, "--case", json.dumps(case.spec)]
    return run_isolated(argv, case.label, case.stall_s, case.first_stall_s, case.total_s)


def main(bench: Benchmark, argv: list[str] | None = None) -> int:
    """Parse the flags; in a child, measure one case; in the parent, run the plan, write the JSON, print the table."""
    parser = make_parser(bench)
    args = parser.parse_args(argv)
    if args.case:
        report_child_result(bench.measure(json.loads(args.case)))
        return 0
    plan = bench.plan(args, parser)
    machine = machine_info()  # at the start: the commit measured and the load it started under
    results = []
    for case in plan.cases:
        print(f"-- {bench.name}: " + ", ".join(f"{k}={v}" for k, v in case.label.items()), flush=True)
        result = run_case(case, bench.module)
        print("   " + ", ".join(f"{k}={result[k]}" for k in (*bench.short, "reason") if k in result), flush=True)
        results.append(result)
    extra = bench.finish(results, args) if bench.finish else {}
    name = bench.name + ("_quick" if args.quick else "")
    payload = {"mode": "quick" if args.quick else "full", **plan.extra, **extra, "results": results}
    path = write_results(name, payload, args.json, machine)
    print()
    print(markdown_table(results, list(bench.columns)))
    print(f"\nwrote {path.relative_to(REPO) if path.is_relative_to(REPO) else path}")
    return 0 if all(not r.get("hang") and "error" not in r for r in results) else 1
