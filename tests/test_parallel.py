"""Lanes across devices (forced host CPU devices) and processes (jax.distributed on localhost).

JAX fixes its device count when it starts, so each check runs tests/parallel_worker.py in a fresh process.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

WORKER = Path(__file__).with_name("parallel_worker.py")
REPO = WORKER.parent.parent


def _env(**extra: str) -> dict[str, str]:
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(REPO), **extra)
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(REPO / ".jax_cache"))
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.mark.slow  # a 2-device worker compiles one- and two-device iterations (~160 s on 2 cores)
def test_two_devices_match_one_and_resume(tmp_path: Path) -> None:
    """Same parameters and replay as one device (float tolerance); lanes and slots really split; exact resume."""
    env = _env(XLA_FLAGS="--xla_force_host_platform_device_count=2")
    run = subprocess.run(
        [sys.executable, str(WORKER), "devices", str(tmp_path)], env=env, capture_output=True, text=True, timeout=900
    )
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads((tmp_path / "devices.json").read_text())
    assert report["obs_devices"] == 2 and report["obs_shard_shapes"] == [[2, 24]]  # 4 lanes: 2 per device
    assert report["divisibility_errors"] == [
        "train.lanes 3 must be a multiple of the 2 devices it is split over",
        "ddpg.batch_size 7 must be a multiple of the 2 devices",
    ]
    assert report["replay_shard_shapes"] == [[32, 24]]  # 64 slots: 32 per device
    assert report["actor_devices"] == 2  # replicated on both
    assert report["params_moved"] > 1e-6  # the iteration did learn something
    gap = report["one_vs_two"]
    assert gap["replay"] < 1e-4  # physics and noise: float reassociation only
    # Losses, Q and gradient norms of the update within 1%, plus 1e-4 absolute: at the first update the actor's
    # gradient norm is only ~3e-3 (the fresh critic is nearly flat in the action), and its gap measured 5e-5.
    for name, (one, two) in report["learn_metrics"].items():
        assert abs(one - two) <= 1e-2 * abs(one) + 1e-4, (name, one, two)
    # Adam's first steps move each weight by ~lr * sign(g): a weight whose gradient is ~0 may flip sign
    # between the two summation orders, so parameters agree to within lr * updates (the worker makes 3 x 2
    # updates: actor 1e-4 x 6, critic 1e-3 x 6), not to 1e-7. Measured on the x12 cube-torso robot: 3.1e-4, 4.0e-3.
    assert gap["actor"] < 6e-4 and gap["critic"] < 6e-3
    assert report["restored_step"] == 1 and report["restored_devices"] == 2
    assert report["one_device_restore"] == {"devices": 1, "diff": 0.0}  # export / eval of a split run
    assert report["resume_diff"] == 0.0


@pytest.mark.slow
def test_two_processes_train_together(tmp_path: Path) -> None:
    """jax.distributed with gloo CPU collectives: two processes, one device each, agree after 2 iterations,
    write one checkpoint together and both restore it."""
    port = _free_port()
    procs = [
        subprocess.Popen(
            [sys.executable, str(WORKER), "distributed", str(tmp_path), str(port), str(i)],
            env=_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    try:
        outputs = [p.communicate(timeout=900) for p in procs]
    finally:
        for p in procs:
            p.kill()
    for p, (_, err) in zip(procs, outputs, strict=True):
        assert p.returncode == 0, err[-3000:]
    reports = [json.loads((tmp_path / f"distributed_{i}.json").read_text()) for i in range(2)]
    for i, report in enumerate(reports):
        assert report["process_index"] == i and report["process_count"] == 2 and report["global_devices"] == 2
        assert report["local_lanes"] == 2 and report["iteration"] == 2
        assert np.isfinite(report["critic_loss"])
        assert report["restored_step"] == 2 and report["restored_matches"]  # one checkpoint, both resume
    for a, b in zip(reports[0]["actor"], reports[1]["actor"], strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
