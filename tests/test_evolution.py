"""Tests of hopper_mjx.training.evolution: its inputs are checked, its scorer runs the policy exactly as the
recovery search does, and the evolved file is the source policy with only its output layer changed."""

from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from hopper_mjx.evaluation.setup import EvalError, enable_compilation_cache
from hopper_mjx.numpy_policy import NumpyPolicy
from hopper_mjx.training import evolution

REPO = Path(__file__).resolve().parents[1]
BEYOND = REPO / "policies" / "beyond.npz"
enable_compilation_cache(REPO / ".jax_cache")


def test_groups_and_settings_are_checked():
    group = evolution.Group.parse("push32:36:40:3000000:8")
    assert group == evolution.Group("push32", 36.0, 40.0, 3_000_000, 8)
    assert evolution.Group.parse("push32:36:40:3000000:8:5").anchors == 5  # this group's own anchors
    for bad in ("push32:36:3000000:8", "push32:36:40:3000000:8:5:5"):
        with pytest.raises(EvalError, match="SCENARIO:FORCE_MIN"):
            evolution.Group.parse(bad)
    with pytest.raises(EvalError, match="training seeds"):  # the validation seeds are not trained on
        evolution.Evolution(str(BEYOND), (evolution.Group("push32", 36.0, 0.0, 2_000_000, 8),))
    with pytest.raises(EvalError, match="anchors must be >= 0"):
        evolution.Evolution(str(BEYOND), (evolution.Group.parse("push32:36:40:3000000:8:-2"),))
    with pytest.raises(EvalError, match="at least one --group"):
        evolution.Evolution(str(BEYOND), ())
    for bad in ({"sigma": 0.0}, {"lr": float("nan")}, {"pairs": 0}, {"after_s": 60.0}, {"keep_weight": -1.0}):
        with pytest.raises(EvalError):
            evolution.Evolution(str(BEYOND), (group,), **bad)
    assert evolution.main(["--policy", str(BEYOND), "--out", "x.json", "--group", "push32:36:0:3000000:8"]) == 2
    robust = str(REPO / "policies" / "robust.npz")  # flight only: no stance correction to evolve with
    assert evolution.main(["--policy", robust, "--out", "x.npz", "--group", "push32:36:0:3000000:8"]) == 2


def test_a_generation_too_large_for_memory_is_refused(monkeypatch):
    from hopper_mjx import memory
    from hopper_mjx.config import ConfigError

    monkeypatch.setattr(memory, "available_bytes", lambda: 4 * memory.GIB)
    evolution.check_lanes_fit(10_000, 1_000, 260)  # ~30 MB
    with pytest.raises(ConfigError, match="scoring 1,000,000 lanes .* lower --pairs"):
        evolution.check_lanes_fit(10_000, 1_000_000, 260)  # ~30 GB


def test_the_evolved_file_changes_only_the_output_layer_and_says_how(tmp_path):
    ev = evolution.Evolution(str(BEYOND), (evolution.Group("push32", 36.0, 0.0, 3_000_000, 8),))
    source = NumpyPolicy.load(BEYOND)
    kernel, bias = source.kernels[-1] + 0.01, source.biases[-1] - 0.01
    out = tmp_path / "evolved.npz"
    evolution.write_policy(out, ev, kernel, bias, [{"generation": 0}], "python -m hopper_mjx.training.evolution ...")
    evolved = NumpyPolicy.load(out)
    for a, b in zip(source.kernels[:-1] + source.biases[:-1], evolved.kernels[:-1] + evolved.biases[:-1], strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(evolved.kernels[-1], kernel)
    np.testing.assert_array_equal(evolved.biases[-1], bias)
    with np.load(out) as npz:
        meta = json.loads(str(npz["metadata"]))
    with np.load(BEYOND) as npz:
        assert meta["config"] == json.loads(str(npz["metadata"]))["config"]  # it runs as the source did
    assert meta["source"]["policy"] == str(BEYOND) and len(meta["source"]["sha256"]) == 64
    assert meta["evolution"]["groups"][0]["first_seed"] == 3_000_000
    with pytest.raises(EvalError, match="output layer"):
        evolution.write_policy(out, ev, kernel[:, :1], bias, [], "")


@pytest.mark.slow  # compiles the recovery search's trial and the scorer (~1-2 min on 2 cores)
def test_the_scorer_runs_the_policy_as_the_recovery_search_does(tmp_path):
    """With the policy's own output layer in every lane, the scorer keeps each seed up exactly as long as the
    recovery search's trial with nothing added (which runs the policy through mlp_forward); one generation of the
    command on those seeds writes a policy whose hidden layers are the source's."""
    from hopper_mjx.evaluation import recovery

    search = recovery.Search(
        policy=str(BEYOND), phases="all", scenario="push32", push_force=40.0, seed=3_000_360, seeds=12, after_s=2.0
    )
    base = recovery.make_base(search)
    pushes = recovery.pushes_of(search)
    states = [recovery.state_before_push(base, search, 3_000_360 + i, p)[0] for i, p in enumerate(pushes)]
    trial, knots, horizon = recovery.make_trial(base, search)
    stacked = evolution._stack(states)
    expected, _ = trial(stacked, jnp.zeros((len(states), knots, 2), jnp.float32))
    w, b = base.params[0][-1]
    got = evolution.make_scorer(base, horizon)(
        stacked, jnp.repeat(w[None], len(states), 0), jnp.repeat(b[None], len(states), 0)
    )
    np.testing.assert_array_equal(np.asarray(got), np.asarray(expected))
    assert (np.asarray(expected) < horizon).any() and (np.asarray(expected) == horizon).any()  # falls and survivors
    out = tmp_path / "evolved.npz"
    group = "push32:40:0:3000360:12"
    flags = ["--pairs", "1", "--generations", "1", "--after-s", "2", "--anchors", "1"]
    assert evolution.main(["--policy", str(BEYOND), "--out", str(out), "--group", group, *flags]) == 0
    evolved, source = NumpyPolicy.load(out), NumpyPolicy.load(BEYOND)
    np.testing.assert_array_equal(evolved.kernels[0], source.kernels[0])
    assert not np.array_equal(evolved.kernels[-1], source.kernels[-1])
