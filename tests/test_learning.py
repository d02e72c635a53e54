"""The main command learns: `python train.py` (the default preset, exactly as the quick start runs it) ends with a
pure-DDPG policy (the actor alone sets the flight arm torques) that holds flat ground for 40 s in >= 90% of 32
seeds that neither training nor its validation used, and hops in place there (the torso's path <= 0.5 m).

Slow: the whole default run (2.5 min on 2 cores from an empty compilation cache on 2026-12-24: it stops at the
first validation that every seed survives within 0.5 m), then eval.py on 32 test seeds (>= 1,000,000) for 40 s.
The assertions are the survival rate and the drift, not a time.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent


def _run(*argv: str) -> subprocess.CompletedProcess:
    run = subprocess.run([sys.executable, *argv], cwd=REPO, capture_output=True, text=True, timeout=3600)
    assert run.returncode == 0, run.stderr[-3000:]
    return run


@pytest.mark.slow
@pytest.mark.timeout(3600)  # the training run alone took over 900 s (the suite's limit) here on a cold cache
def test_the_default_preset_learns_to_hold_flat_ground(tmp_path: Path) -> None:
    run_dir = tmp_path / "quick"
    _run("train.py", "--no-progress", "--run-dir", str(run_dir))
    policy = run_dir / "policy.npz"
    metadata = json.loads(str(np.load(policy)["metadata"]))
    assert metadata["config"]["env"]["flight_controller"] == "policy"  # the paper's split: no controller under it
    out = tmp_path / "eval"
    _run("eval.py", "--policy", str(policy), "--scenario", "flat", "--seeds", "32", "--no-figures", "--out", str(out))
    (result,) = json.loads((out / "results.json").read_text())
    print(
        f"default preset: flat ground 40 s, {result['survival_rate']:.0%} of 32 test seeds, {result['distance_m']:.2f} m"
    )
    assert result["duration_s"] == 40.0 and result["seeds"] == 32
    assert result["survival_rate"] >= 0.9, result["per_lane"]
    assert result["distance_m"] <= 0.5, f"the policy drifts {result['distance_m']:.2f} m over 40 s"
