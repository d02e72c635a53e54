"""Evaluation results as files (results.json, results.csv) and as the printed side-by-side table."""

from __future__ import annotations

import csv
import json
from pathlib import Path

CSV_SKIP = ("per_lane",)


def write_results(results: list[dict], out_dir: str | Path) -> tuple[Path, Path]:
    """results.json (a list, one entry per scenario) and results.csv (one row each, nested values as JSON)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path, csv_path = out_dir / "results.json", out_dir / "results.csv"
    json_path.write_text(json.dumps(results, indent=1) + "\n")
    columns = list(dict.fromkeys(k for r in results for k in r if k not in CSV_SKIP))
    with csv_path.open("w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        for r in results:
            writer.writerow(
                {k: json.dumps(v) if isinstance(v, (dict, list)) else v for k, v in r.items() if k in columns}
            )
    return json_path, csv_path


def fmt(value: float | None, spec: str) -> str:
    """`value` formatted with `spec`, or '-' for a measure that does not exist (no fall, no apex)."""
    return "-" if value is None else format(value, spec)


def format_table(results: list[dict]) -> str:
    """The paper's outcome beside ours, with the measures behind ours."""
    w = max([len("scenario")] + [len(r["scenario"]) for r in results]) + 2
    head = (
        f"{'scenario':<{w}}{'paper':>9}{'ours':>9}{'survival':>9}{'hops':>7}{'fall t s':>9}{'dist m':>8}"
        f"{'apex m':>13}{'T1 rms':>8}{'T2 rms':>8}{'T3 rms':>8}{'T2,T3 sat':>11}"
    )
    lines = [head, "-" * len(head)]
    for r in results:
        apex = (
            "-" if r["apex_height_mean_m"] is None else f"{r['apex_height_mean_m']:.3f}+-{r['apex_height_std_m']:.3f}"
        )
        sat = f"{r['saturation_t2']:.2f},{r['saturation_t3']:.2f}"
        lines.append(
            f"{r['scenario']:<{w}}{r['paper_outcome']:>9}{r['outcome']:>9}{r['survival_rate']:>9.0%}"
            f"{r['hops_mean']:>7.1f}{fmt(r['fall_time_mean_s'], '.2f'):>9}{r['distance_m']:>8.2f}{apex:>13}"
            f"{r['torque_rms_t1_nm']:>8.2f}{r['torque_rms_t2_nm']:>8.2f}{r['torque_rms_t3_nm']:>8.2f}{sat:>11}"
        )
        if r["params"]["kind"] in ("sweep", "random_sweep"):
            share = r["params"].get("sweep_survival", 1.0)
            who = "every seed" if share == 1.0 else f"{share:.0%} of the seeds"
            lines.append(
                f"{'':<{w}}largest push {who} survived: {fmt(r.get('max_survivable_force_n'), '.1f')} N; "
                f"first failing: {fmt(r.get('first_failing_force_n'), '.1f')} N"
            )
        for g in r.get("groups", []) if r["params"]["kind"] == "directions" else []:
            lines.append(f"{'':<{w}}direction {g['direction_deg']:>5.0f} deg: survival {g['survival_rate']:.0%}")
        # where in the hop the pushes began: at a random time, and at 0.8 s, which finds each lane at its own
        # point in the hop, so a heading's rate depends on how many of its seeds were pushed late in flight
        timed = r["params"]["kind"] in ("random_push", "random_sweep", "directions")
        for b in r.get("by_push_timing", []) if timed else []:
            lo, hi = b["since_touchdown_s"]
            lines.append(
                f"{'':<{w}}pushed {lo:.1f}-{hi:.1f} s after a touchdown ({b['in_flight']:.0%} in flight): "
                f"survival {b['survival_rate']:.0%} of {b['seeds']}, arms up to {b['arm_max_deg_mean']:.0f} deg"
            )
    return "\n".join(lines)
