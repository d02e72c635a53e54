"""Shared benchmark plumbing: compilation cache, timing, memory, machine info, JSON output, hang-safe child runs.

Every benchmark case runs in its own child process (`run_isolated`) so that a deadlocked XLA call (see
shared/design/platform.md: batched LAPACK Cholesky on 2 cores) is reported as a hang instead of blocking the
whole run, and so that each case's peak RSS is its own.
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


def machine_info() -> dict[str, Any]:
    """What the numbers depend on: cores (and how many this process may use), load, library versions."""
    info: dict[str, Any] = {
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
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
    """Run one case as `python argv...`; return its result, or `label` + hang/error fields.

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
    name: str, results: list[dict[str, Any]], json_path: str | None, extra: dict[str, Any] | None = None
) -> Path:
    """Write {"machine", "results"} to benchmarks/results/<name>.json and, if given, to `json_path`."""
    payload: dict[str, Any] = {"benchmark": name, "machine": machine_info()}
    if extra:
        payload.update(extra)
    payload["results"] = results
    text = json.dumps(payload, indent=2, default=_json_default) + "\n"
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    copy = RESULTS_DIR / f"{name}.json"
    copy.write_text(text)
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(text)
    return copy


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "__dataclass_fields__"):
        return asdict(value)
    return str(value)


def make_parser(description: str) -> argparse.ArgumentParser:
    """An argument parser with the options every benchmark shares (--json, --quick, the hidden --case)."""
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", metavar="PATH", help="also write the results JSON here")
    parser.add_argument(
        "--quick", action="store_true", help="small sizes and few repetitions (a smoke run, not for quoting)"
    )
    parser.add_argument("--case", help=argparse.SUPPRESS)  # internal: run one case in this (child) process
    return parser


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


def print_summary(
    results: list[dict[str, Any]], columns: list[tuple[str, str]], path: Path, json_path: str | None
) -> None:
    """The markdown table of a run and where its JSON went (every benchmark script ends with this)."""
    print()
    print(markdown_table(results, columns))
    print(f"\nwrote {path}" + (f" and {json_path}" if json_path else ""))
