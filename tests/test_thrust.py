"""The thrust warm start (hopper_mjx.training.thrust): a two-action policy gains a zero third output, the
addition to T1, and acts as its source until that output is trained; eval reads its width from its config."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hopper_mjx import evaluation
from hopper_mjx.evaluation.setup import EvalError
from hopper_mjx.numpy_policy import NumpyPolicy
from hopper_mjx.sim.signals import OBS_DIM
from hopper_mjx.training import thrust

BEYOND = Path(__file__).resolve().parent.parent / "policies" / "beyond.npz"


def test_a_zero_thrust_output_keeps_the_source_actor_and_says_so(tmp_path):
    out = thrust.with_thrust_output(BEYOND, 36.0, tmp_path / "t.npz", "the command")
    source, widened = NumpyPolicy.load(BEYOND), NumpyPolicy.load(out)
    obs = np.random.default_rng(0).normal(size=(64, OBS_DIM)).astype(np.float32) * np.sqrt(source.obs_var)
    obs += source.obs_mean
    np.testing.assert_array_equal(widened(obs)[:, :2], source(obs))
    np.testing.assert_array_equal(widened(obs)[:, 2], 0.0)
    np.testing.assert_array_equal(widened.action_scale, [1.0, 1.0, 36.0])  # N*m per unit: arms, T1
    env = widened.metadata["config"]["env"]
    assert env["thrust_correction"] == 36.0 and env["stance_correction"] == 1.0
    assert widened.metadata["source"]["sha256"] and widened.metadata["command"] == "the command"
    assert widened.metadata["source"]["config"] == source.metadata["config"]
    notes = []
    cfg = evaluation.config_from_policy(widened, log=notes.append)
    assert cfg.env.action_dim == 3 and cfg.env.thrust_correction == 36.0 and not notes
    with pytest.raises(EvalError, match="has 3 outputs"):
        thrust.with_thrust_output(out, 36.0, tmp_path / "again.npz")
    for bad in (0.0, 80.0):  # none, and above the four-link limit (72 N*m)
        with pytest.raises(EvalError, match="thrust"):
            thrust.with_thrust_output(BEYOND, bad, tmp_path / "bad.npz")
    assert not (tmp_path / "bad.npz").exists()


def test_a_three_output_policy_whose_config_takes_two_actions_is_refused(tmp_path):
    out = thrust.with_thrust_output(BEYOND, 36.0, tmp_path / "t.npz")
    with np.load(out) as npz:
        arrays = dict(npz)
    metadata = json.loads(str(arrays["metadata"]))
    metadata["config"]["env"]["thrust_correction"] = 0.0
    arrays["metadata"] = np.asarray(json.dumps(metadata))
    np.savez(tmp_path / "mislabelled.npz", **arrays)
    policy = evaluation.load_policy(tmp_path / "mislabelled.npz")  # the shape alone is one this env can take
    with pytest.raises(EvalError, match="outputs 3 actions"):
        evaluation.config_from_policy(policy, log=lambda _: None)
