"""Tests of hopper_mjx.training.evolution: its inputs are checked, its scorer runs the policy exactly as the
recovery search does, and the evolved file is the source policy with only its last layers changed."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hopper_mjx.evaluation.setup import EvalError, enable_compilation_cache
from hopper_mjx.numpy_policy import NumpyPolicy
from hopper_mjx.training import evolution

REPO = Path(__file__).resolve().parents[1]
BEYOND = REPO / "policies" / "beyond_cloned.npz"  # two actions: the beyond policy before its thrust output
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
    for bad in (
        {"sigma": 0.0},
        {"lr": float("nan")},
        {"pairs": 0},
        {"after_s": 60.0},
        {"keep_weight": -1.0},
        {"layers": 0},
        {"margin_weight": -0.5},
        {"margin_weight": float("inf")},
        {"anchor_choice": "best"},
        {"lead_s": 0.0},
        {"lead_s": 20.0},
        {"perturb": "arms"},
    ):
        with pytest.raises(EvalError):
            evolution.Evolution(str(BEYOND), (group,), **bad)
    assert evolution.main(["--policy", str(BEYOND), "--out", "x.json", "--group", "push32:36:0:3000000:8"]) == 2
    robust = str(REPO / "policies" / "robust.npz")  # flight only: no stance correction to evolve with
    assert evolution.main(["--policy", robust, "--out", "x.npz", "--group", "push32:36:0:3000000:8"]) == 2
    thrustless = ["--policy", str(BEYOND), "--out", "x.npz", "--group", "push32:36:0:3000000:8", "--perturb", "thrust"]
    assert evolution.main(thrustless) == 2  # beyond has no thrust output to perturb


def test_perturbing_the_thrust_alone_masks_every_other_weight():
    """--perturb thrust: of the output layer (kernel [64, 3], bias [3]) and a layer before it, only the kernel's
    third column and the third bias are perturbed (the mask is 1 there, 0 elsewhere, in the flat order)."""
    shapes = [(24, 64), (64,), (64, 3), (3,)]
    mask = np.asarray(evolution.perturbed(shapes, "thrust"))
    kernel = mask[24 * 64 + 64 : -3].reshape(64, 3)
    assert mask.shape == (24 * 64 + 64 + 64 * 3 + 3,) and mask.sum() == 65
    np.testing.assert_array_equal(kernel, np.tile([0.0, 0.0, 1.0], (64, 1)))
    np.testing.assert_array_equal(mask[-3:], [0.0, 0.0, 1.0])
    assert not mask[: 24 * 64 + 64].any()
    assert np.all(np.asarray(evolution.perturbed(shapes, "all")) == 1.0)


def test_the_riskiest_anchors_are_the_survivors_that_tilted_furthest():
    kept, peak = np.array([3, 5, 8, 9]), np.array([0.1, 0.4, 0.2, 0.4])
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(evolution.pick_anchors(kept, peak, 3, "riskiest", rng), [5, 9, 8])
    drawn = evolution.pick_anchors(kept, peak, 9, "random", rng)  # all of them, at most once each
    np.testing.assert_array_equal(np.sort(drawn), kept)


def test_a_block_with_nothing_to_score_is_refused_with_what_to_do():
    """The first block must hold falls; a later block of fresh seeds is scored on its anchors when it holds none,
    and with neither the run stops saying which block and what to give."""
    evolution.check_something_to_score(3, 0, 0)
    evolution.check_something_to_score(0, 40, 2)  # a later block: its anchors alone
    with pytest.raises(EvalError, match="falls on none of these seeds: nothing to evolve against$"):
        evolution.check_something_to_score(0, 40, 0)
    with pytest.raises(EvalError, match=r"block 2 of the seeds \(generation 3\) and no anchors.*--anchors above 0"):
        evolution.check_something_to_score(0, 0, 2)


def test_a_generation_too_large_for_memory_is_refused(monkeypatch):
    from hopper_mjx import memory
    from hopper_mjx.config import ConfigError

    monkeypatch.setattr(memory, "available_bytes", lambda: 4 * memory.GIB)
    evolution.check_lanes_fit(10_000, 1_000, 260)  # ~30 MB
    with pytest.raises(ConfigError, match="scoring 1,000,000 lanes .* lower --pairs"):
        evolution.check_lanes_fit(10_000, 1_000_000, 260)  # ~30 GB


def test_the_evolved_file_changes_only_the_last_layers_and_says_how(tmp_path):
    ev = evolution.Evolution(str(BEYOND), (evolution.Group("push32", 36.0, 0.0, 3_000_000, 8),), layers=2)
    source = NumpyPolicy.load(BEYOND)
    layers = [(k + 0.01, b - 0.01) for k, b in zip(source.kernels[-2:], source.biases[-2:], strict=True)]
    out = tmp_path / "evolved.npz"
    evolution.write_policy(out, ev, layers, [{"generation": 0}], "python -m hopper_mjx.training.evolution ...")
    evolved = NumpyPolicy.load(out)
    np.testing.assert_array_equal(source.kernels[0], evolved.kernels[0])
    np.testing.assert_array_equal(source.biases[0], evolved.biases[0])
    for (kernel, bias), got_k, got_b in zip(layers, evolved.kernels[-2:], evolved.biases[-2:], strict=True):
        np.testing.assert_array_equal(got_k, kernel)
        np.testing.assert_array_equal(got_b, bias)
    with np.load(out) as npz:
        meta = json.loads(str(npz["metadata"]))
    with np.load(BEYOND) as npz:
        assert meta["config"] == json.loads(str(npz["metadata"]))["config"]  # it runs as the source did
    assert meta["source"]["policy"] == str(BEYOND) and len(meta["source"]["sha256"]) == 64
    assert meta["evolution"]["groups"][0]["first_seed"] == 3_000_000 and meta["evolution"]["layers"] == 2
    with pytest.raises(EvalError, match="layer 2 is"):
        evolution.write_policy(out, ev, [(layers[1][0][:, :1], layers[1][1])], [], "")
    with pytest.raises(EvalError, match="has 3 layers, not 4"):
        evolution.write_policy(out, ev, layers * 2, [], "")
    assert evolution.snapshot_path(tmp_path / "es.npz", 0) == tmp_path / "es.g1.npz"


@pytest.mark.slow  # compiles the recovery search's trial and the scorer (~1-2 min on 2 cores)
def test_the_scorer_runs_the_policy_as_the_recovery_search_does(tmp_path, capsys):
    """With the policy's own last layers in every lane (one or two of them), the scorer keeps each seed up exactly
    as long as the recovery search's trial with nothing added (which runs the policy through mlp_forward), and
    gives a fall the full tilt charge and a survivor less; a lead as long as the push's start is the seed's start
    state; a later block of fresh seeds starts from those seeds' own states; two generations of the command on fresh
    seeds write a policy whose first layer is the source's, the same in its last snapshot, and the second generation
    scores the falls that the policy after the first step has on the second block."""
    from hopper_mjx.evaluation import recovery
    from hopper_mjx.evaluation.rollout import schedule_for

    search = recovery.Search(
        policy=str(BEYOND), phases="all", scenario="push32", push_force=40.0, seed=3_000_360, seeds=12, after_s=2.0
    )
    base = recovery.make_base(search)
    pushes = recovery.pushes_of(search)
    states = [recovery.state_before_push(base, search, 3_000_360 + i, p)[0] for i, p in enumerate(pushes)]
    trial, knots, horizon = recovery.make_trial(base, search)
    stacked = evolution._stack(states)
    expected, _ = trial(stacked, jnp.zeros((len(states), knots, 2), jnp.float32))
    expected = np.asarray(expected)
    from_start, _ = recovery.state_before_push(base, search, 3_000_360, pushes[0], lead_s=0.8)  # push at 0.8 s
    fresh = base.env.reset(jax.random.PRNGKey(3_000_360), 1, schedule_for([pushes[0]]))
    np.testing.assert_array_equal(np.asarray(from_start.lanes.obs), np.asarray(fresh.lanes.obs))
    assert int(from_start.lanes.steps[0]) == 0
    ev = evolution.Evolution(str(BEYOND), (evolution.Group("push32", 40.0, 0.0, 3_000_360, 6),), fresh_seeds=True)
    _, block, _ = evolution._states(ev, 1, base)  # the second block: seeds 3,000,366-371, 0.1 s before their pushes
    np.testing.assert_array_equal(np.asarray(block[0].lanes.obs), np.asarray(states[6].lanes.obs))
    assert (expected < horizon).any() and (expected == horizon).any()  # falls and survivors
    for layers in (1, 2):
        own = [(w[None], b[None]) for w, b in base.params[0][-layers:]]  # one member for every lane
        up, peak = evolution.make_scorer(base, horizon, layers)(stacked, own)
        np.testing.assert_array_equal(np.asarray(up), expected)
        peak = np.asarray(peak)
        assert np.all(peak[expected < horizon] == 1.0)
        assert np.all((peak[expected == horizon] > 0.0) & (peak[expected == horizon] < 1.0))
    # Two members over two copies of the seeds, member-major: the first block is the policy's own, whatever the second.
    w, b = base.params[0][-1]
    two = [(jnp.stack([w, jnp.zeros_like(w)]), jnp.stack([b, jnp.zeros_like(b)]))]
    up, _ = evolution.make_scorer(base, horizon, 1)(evolution._stack(states, 2), two)
    np.testing.assert_array_equal(np.asarray(up)[: len(states)], expected)
    assert not np.array_equal(np.asarray(up)[len(states) :], expected)  # a zero output layer keeps fewer up
    out = tmp_path / "evolved.npz"
    group = "push32:40:0:3000360:6"  # two blocks of fresh seeds: the 12 above
    flags = ["--pairs", "1", "--generations", "2", "--after-s", "2", "--anchors", "1", "--layers", "2"]
    flags += ["--margin-weight", "0.5", "--anchor-choice", "riskiest", "--snapshots", "--fresh-seeds"]
    capsys.readouterr()
    assert evolution.main(["--policy", str(BEYOND), "--out", str(out), "--group", group, *flags]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    assert len(rows) == 2 and rows[0]["falls"] == int((expected[:6] < horizon).sum())  # the source's, block 0
    after_one = NumpyPolicy.load(evolution.snapshot_path(out, 0))  # the policy generation 1 selected its seeds with
    own = [(k[None], b[None]) for k, b in zip(after_one.kernels[-2:], after_one.biases[-2:], strict=True)]
    up, _ = evolution.make_scorer(base, horizon, 2)(evolution._stack(states[6:]), own)
    assert rows[1]["falls"] == int((np.asarray(up) < horizon).sum())  # its falls on block 1
    evolved, source = NumpyPolicy.load(out), NumpyPolicy.load(BEYOND)
    np.testing.assert_array_equal(evolved.kernels[0], source.kernels[0])
    assert not np.array_equal(evolved.kernels[-1], source.kernels[-1])
    assert not np.array_equal(evolved.kernels[-2], source.kernels[-2])
    snapshot = NumpyPolicy.load(evolution.snapshot_path(out, 1))  # after the last generation: the same weights
    for a, c in zip(snapshot.kernels + snapshot.biases, evolved.kernels + evolved.biases, strict=True):
        np.testing.assert_array_equal(a, c)
