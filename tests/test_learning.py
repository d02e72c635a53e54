"""The quick preset learns on the hopper: its policy stays up longer than the untrained actor it started from.

`python train.py` exactly as the quick start runs it (300 iterations, ~3 minutes here), then both policies
evaluated deterministically (no exploration noise) with eval.py on 32 seeds that training never uses
(>= 1,000,000), flat ground, 10 s. Measured on this 2-core CPU (seed 0): the untrained actor stays up
~0.95 s (like zero flight torque); after 150 iterations 1.55 s; after the full 300, survives 40 s in 56%
of 32 seeds.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _run(*argv: str) -> None:
    run = subprocess.run([sys.executable, *argv], cwd=REPO, capture_output=True, text=True, timeout=1800)
    assert run.returncode == 0, run.stderr[-3000:]


def _time_up(policy: Path, out: Path) -> float:
    """Mean over the seeds of the time to the first fall (10 s for a seed that never falls)."""
    _run(
        "eval.py",
        "--policy",
        str(policy),
        "--scenario",
        "flat",
        "--seeds",
        "32",
        "--duration-s",
        "10",
        "--no-figures",
        "--out",
        str(out),
    )
    (result,) = json.loads((out / "results.json").read_text())
    end_times = result["per_lane"]["end_time_s"]
    return sum(end_times) / len(end_times)


@pytest.mark.slow
def test_quick_preset_stays_up_longer_than_its_untrained_actor(tmp_path: Path) -> None:
    untrained, trained = tmp_path / "untrained", tmp_path / "trained"
    _run("train.py", "--no-progress", "--run-dir", str(untrained), "--train.iterations", "1")  # warm-up only
    _run("train.py", "--no-progress", "--run-dir", str(trained))  # the quick preset as it ships
    before = _time_up(untrained / "policy.npz", tmp_path / "eval_untrained")
    after = _time_up(trained / "policy.npz", tmp_path / "eval_trained")
    print(f"mean time up on flat ground (10 s): untrained {before:.2f} s, quick preset {after:.2f} s")
    assert after > 3.0 * before, f"no learning: mean time up {before:.2f} s -> {after:.2f} s"
