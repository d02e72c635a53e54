"""Learning curves: read a run's metrics.csv, draw one PNG per x axis; a folder without metrics is a clear error."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from PIL import Image

from hopper_mjx.evaluation.curves import learning_curves, read_metrics
from hopper_mjx.evaluation.figures import FIG_PX


def _write_run(folder: Path, rows: list[dict[str, float]]) -> Path:
    folder.mkdir(parents=True)
    with (folder / "metrics.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return folder


def test_curves_from_metrics(tmp_path: Path) -> None:
    rows = [
        {"iteration": i, "env_steps": 2560 * i, "wall_s": 0.6 * i, "mean_return": 40.0 + 5 * i, "hops_per_episode": ""}
        for i in range(1, 6)
    ]
    validated = [dict(row, **{"val/survival": 0.2 * row["iteration"] if row["iteration"] % 2 else ""}) for row in rows]
    run = _write_run(tmp_path / "quick", rows)
    columns = read_metrics(run)
    assert columns["env_steps"] == [2560.0 * i for i in range(1, 6)] and columns["mean_return"][-1] == 65.0
    assert all(v != v for v in columns["hops_per_episode"])  # blank cells are NaN
    other = read_metrics(_write_run(tmp_path / "paper", validated))
    assert other["val/survival"][0] == pytest.approx(0.2) and other["val/survival"][1] != other["val/survival"][1]
    paths = learning_curves([run, tmp_path / "paper"], tmp_path / "docs")  # one run without validation, one with
    assert [p.name for p in paths] == ["learning_curves_steps.png", "learning_curves_wallclock.png"]
    for p in paths:
        assert Image.open(p).size == FIG_PX


def test_missing_metrics_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="not a training run directory"):
        read_metrics(tmp_path)
