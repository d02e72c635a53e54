"""Several controllers' evaluations side by side, as the markdown table the README and docs show.

python -m hopper_mjx.evaluation.compare baseline=out/eval_baseline "paper policy=out/eval_paper" ...
(each DIR an eval.py --out folder with its results.json)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hopper_mjx.evaluation.reports import fmt


def _cell(r: dict) -> str:
    """One controller on one scenario: survival, and what the paper reports beside it (hops, apex, fall time,
    the worst heading, the sweep's threshold)."""
    if r["params"]["kind"] in ("sweep", "random_sweep"):
        return f"{fmt(r.get('max_survivable_force_n'), '.1f')} N"
    text = f"{r['survival_rate']:.0%}"
    if r["scenario"] == "flat":
        apex = "-" if r["apex_height_mean_m"] is None else f"{r['apex_height_mean_m']:.3f} m"
        text += f", {r['hops_mean']:.1f} hops, apex {apex}"
    if r["params"]["kind"] == "directions":
        text += f" (worst heading {min(g['survival_rate'] for g in r['groups']):.0%})"
    if r["fall_time_mean_s"] is not None and r["survival_rate"] < 1.0:
        text += f", falls at {r['fall_time_mean_s']:.1f} s"
    return text


# rows read from another scenario's entry: the torso's horizontal path over flat ground's 40 s (hopping in place)
DERIVED_ROWS = {"flat": ("flat drift", lambda r: f"{r['distance_m']:.2f} m")}


def comparison_table(runs: dict[str, list[dict]]) -> str:
    """A markdown table: one row per scenario (with the paper's outcome), one column per controller's results."""
    scenarios = list(dict.fromkeys(r["scenario"] for results in runs.values() for r in results))
    by_run = {name: {r["scenario"]: r for r in results} for name, results in runs.items()}
    paper = {r["scenario"]: r["paper_outcome"] for results in runs.values() for r in results}
    seeds = {name: max(r["seeds"] for r in results) for name, results in runs.items()}
    head = ["scenario", "paper"] + [f"{name} ({seeds[name]} seeds)" for name in runs]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for scenario in scenarios:
        cells = [_cell(by_run[name][scenario]) if scenario in by_run[name] else "-" for name in runs]
        lines.append("| " + " | ".join([scenario, paper[scenario], *cells]) + " |")
        if scenario in DERIVED_ROWS:
            label, cell = DERIVED_ROWS[scenario]
            cells = [cell(by_run[name][scenario]) if scenario in by_run[name] else "-" for name in runs]
            lines.append("| " + " | ".join([label, "-", *cells]) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Print the markdown comparison of eval.py output folders given as NAME=DIR."""
    parser = argparse.ArgumentParser(prog="python -m hopper_mjx.evaluation.compare", description=__doc__)
    parser.add_argument("runs", nargs="+", metavar="NAME=DIR", help="a column name and an eval.py --out folder")
    args = parser.parse_args(argv)
    runs = {}
    for item in args.runs:
        name, _, folder = item.partition("=")
        path = Path(folder) / "results.json"
        if not name or not path.is_file():
            print(f"{parser.prog}: error: {item!r} is not NAME=DIR with a DIR/results.json", file=sys.stderr)
            return 2
        runs[name] = json.loads(path.read_text())
    print(comparison_table(runs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
