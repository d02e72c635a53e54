"""Learning curves from runs' metrics.csv: mean return, hops per episode and validation survival against env
steps and wall-clock (the wall-clock includes the validations).

python -m hopper_mjx.evaluation.curves runs/quick runs/paper --out docs/
-> docs/learning_curves_steps.png, docs/learning_curves_wallclock.png
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
from matplotlib.figure import Figure  # noqa: E402

from hopper_mjx.evaluation.figures import FIG_DPI, FIG_INCHES  # noqa: E402

PANELS = (
    ("mean_return", "mean return per episode"),
    ("hops_per_episode", "hops per episode"),
    ("val/survival", "validation survival"),  # runs trained with train.eval_every; others have no such line
)
AXES = (("env_steps", "control steps (all lanes)", "steps"), ("wall_s", "wall-clock, s", "wallclock"))


def read_metrics(run_dir: str | Path) -> dict[str, list[float]]:
    """The columns of a run's metrics.csv as float lists (blank cells as NaN)."""
    path = Path(run_dir) / "metrics.csv"
    if not path.is_file():
        raise FileNotFoundError(f"no metrics.csv in {str(run_dir)!r}: not a training run directory")
    with path.open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{str(path)!r} has no rows yet")
    return {k: [float(r[k]) if r.get(k) not in (None, "") else math.nan for r in rows] for k in rows[0]}


def learning_curves(run_dirs: list[str | Path], out_dir: str | Path) -> list[Path]:
    """One PNG per x axis (env steps, wall-clock), one panel per measure, one line per run (named by its folder)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs = {Path(r).name: read_metrics(r) for r in run_dirs}
    written = []
    for x_key, x_label, suffix in AXES:
        fig = Figure(figsize=FIG_INCHES, dpi=FIG_DPI, layout="constrained")
        axes = fig.subplots(len(PANELS), 1, sharex=True)
        for ax, (y_key, y_label) in zip(axes, PANELS, strict=True):
            for name, columns in runs.items():  # windows where no episode ended have no value: skip, do not break
                values = columns.get(y_key, [math.nan] * len(columns[x_key]))
                points = [(x, y) for x, y in zip(columns[x_key], values, strict=True) if math.isfinite(y)]
                ax.plot([x for x, _ in points], [y for _, y in points], marker=".", markersize=3, label=name)
            ax.set_ylabel(y_label)
            ax.grid(alpha=0.3)
        axes[0].legend()
        axes[-1].set_xlabel(x_label)
        fig.suptitle("DDPG on the batched hopper: finished episodes per log window; validation every N")
        path = out / f"learning_curves_{suffix}.png"
        fig.savefig(path)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hopper_mjx.evaluation.curves", description=__doc__)
    parser.add_argument("runs", nargs="+", help="training run directories (each with a metrics.csv)")
    parser.add_argument("--out", default="docs", help="folder for the PNGs [default: docs]")
    args = parser.parse_args(argv)
    try:
        for path in learning_curves(args.runs, args.out):
            print(path)
    except (FileNotFoundError, ValueError) as error:
        print(f"python -m hopper_mjx.evaluation.curves: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
