"""The thrust warm start (hopper_mjx.training.thrust): a two-action policy gains a zero third output, the
addition to T1, and acts as its source until that output is trained; eval reads its width from its config."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from hopper_mjx import evaluation
from hopper_mjx.config import PRESETS, Config, ConfigError, replace
from hopper_mjx.ddpg import make_ddpg
from hopper_mjx.evaluation.setup import EvalError
from hopper_mjx.numpy_policy import NumpyPolicy, mlp_forward
from hopper_mjx.sim.signals import OBS_DIM
from hopper_mjx.training import thrust
from hopper_mjx.training.run import _learner_from_policy

REPO = Path(__file__).resolve().parent.parent
BEYOND = REPO / "policies" / "beyond_cloned.npz"  # two actions: the beyond policy before its thrust output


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
    assert widened.metadata["source"]["command"] == source.metadata["command"]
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


def test_a_thrust_head_beside_the_source_units_leaves_the_arms_and_adds_its_own_output():
    """merged_layers: one wider MLP (block-diagonal) whose first two outputs are the source's and whose third is
    the head's, each computed from its own units only."""
    source = NumpyPolicy.load(BEYOND)
    rng = np.random.default_rng(1)
    head = [
        (rng.normal(size=(OBS_DIM, 8)).astype(np.float32), rng.normal(size=8).astype(np.float32)),
        (rng.normal(size=(8, 8)).astype(np.float32), rng.normal(size=8).astype(np.float32)),
        (rng.normal(size=(8, 1)).astype(np.float32) * 0.3, np.float32([0.1])),
    ]
    merged = thrust.merged_layers(list(source.layers), head)
    assert [k.shape for k, _ in merged] == [(OBS_DIM, 72), (72, 72), (72, 3)]
    obs = source.obs_mean + np.sqrt(source.obs_var) * rng.normal(size=(256, OBS_DIM)).astype(np.float32)
    norm = (source.obs_mean, source.obs_var, source.obs_clip)
    both = mlp_forward(tuple(merged), *norm, obs, np)
    np.testing.assert_allclose(both[:, :2], source(obs), atol=1e-6)
    np.testing.assert_allclose(both[:, 2], mlp_forward(tuple(head), *norm, obs, np)[:, 0], atol=1e-6)
    with pytest.raises(EvalError, match="3 layers and one output"):
        thrust.merged_layers(list(source.layers), head[1:])


def test_the_head_fits_its_demonstrations_and_adds_nothing_on_the_anchors():
    """fit_head on a known target (a thrust that follows one observation) with anchor states elsewhere: the fit
    comes within 5% of the demonstrations' mean square (0.1) and stays near zero on the anchors."""
    source = NumpyPolicy.load(BEYOND)
    rng = np.random.default_rng(2)
    sd = np.sqrt(source.obs_var)
    demo_obs = (source.obs_mean + sd * rng.normal(size=(2000, OBS_DIM))).astype(np.float32)
    demo_obs[:, 0] = source.obs_mean[0] + sd[0] * (2.0 + rng.random(2000))  # the pushed states: 2-3 sd out
    target = (0.5 * np.tanh((demo_obs[:, 1] - source.obs_mean[1]) / sd[1])).astype(np.float32)
    anchors = (source.obs_mean + sd * rng.normal(size=(4000, OBS_DIM))).astype(np.float32)
    anchors[:, 0] = source.obs_mean[0] - np.abs(anchors[:, 0] - source.obs_mean[0])  # the unpushed: at or below
    fit = thrust.HeadFit(hidden=32, steps=1500, batch=512, lr=3e-3)
    head, record = thrust.fit_head(source, (demo_obs, target), anchors, fit, lambda _: None)
    assert record["demo_thrust_ms"] > 0.03 and record["demo_mse"] < 0.05 * record["demo_thrust_ms"]
    norm = (source.obs_mean, source.obs_var, source.obs_clip)
    assert record["anchor_ms"] < 0.005 and np.abs(mlp_forward(tuple(head), *norm, anchors, np)).max() < 0.3
    with pytest.raises(EvalError, match="--hidden"):
        thrust.HeadFit(hidden=0)


@pytest.mark.slow  # compiles a short rollout of the source policy for the anchor states (~40 s on 2 cores)
def test_the_command_fits_a_head_and_writes_a_policy_that_keeps_the_arms(tmp_path):
    source = NumpyPolicy.load(BEYOND)
    rng = np.random.default_rng(3)
    obs = (source.obs_mean + np.sqrt(source.obs_var) * rng.normal(size=(300, OBS_DIM))).astype(np.float32)
    target = np.zeros((300, 3), np.float32)
    target[:, 2] = 0.4  # a steady push on T1 in these states
    np.savez(tmp_path / "demos.npz", obs=obs, flight=np.ones(300, bool), target=target, seed=np.zeros(300, int))
    out = tmp_path / "head.npz"
    argv = ["--policy", str(BEYOND), "--thrust-nm", "36", "--demos", str(tmp_path / "demos.npz"), "--out", str(out)]
    assert thrust.main([*argv, "--anchor-lanes", "8", "--anchor-s", "0.5", "--fit-steps", "300", "--hidden", "16"]) == 0
    fitted = NumpyPolicy.load(out)
    np.testing.assert_allclose(fitted(obs)[:, :2], source(obs), atol=1e-6)
    assert abs(float(fitted(obs)[:, 2].mean()) - 0.4) < 0.1
    record = fitted.metadata["thrust_head"]
    assert record["hidden"] == 16 and record["anchor_lanes"] == 8 and str(tmp_path / "demos.npz") in record["demos"]
    assert evaluation.config_from_policy(fitted, log=lambda _: None).env.thrust_correction == 36.0
    np.savez(tmp_path / "two.npz", obs=obs, target=target[:, :2])  # a two-action recording: no thrust in it
    assert thrust.main([*argv[:5], str(tmp_path / "two.npz"), "--out", str(tmp_path / "x.npz")]) == 2


def test_anchor_states_too_large_for_memory_are_refused(monkeypatch):
    from hopper_mjx import memory
    from hopper_mjx.config import ConfigError

    monkeypatch.setattr(memory, "available_bytes", lambda: 4 * memory.GIB)
    thrust.check_anchors_fit(1_024, 2_000)  # ~0.6 GB
    with pytest.raises(ConfigError, match="100,000 anchor lanes x 2,000 steps .* lower --anchor-lanes"):
        thrust.check_anchors_fit(100_000, 2_000)  # ~58 GB


def _thrust_run_config(policy: Path, **ddpg: object) -> Config:
    """The robust preset as beyond_cloned was trained, with a thrust output that DDPG trains alone from `policy`."""
    ddpg = {"actor_hidden": (64, 64), "train_outputs": "thrust", "freeze_normalizer": True} | ddpg
    env = {"stance_correction": 1.0, "thrust_correction": 36.0}
    return replace(PRESETS["robust"], env=env, ddpg=ddpg, train={"init_policy": str(policy)})


def test_a_run_starts_its_actor_and_normalizer_from_a_policy_file(tmp_path):
    """train.init_policy: the learner's actor computes the file's actions (and its target and average are it);
    the critics stay fresh. Widths, scales or phases that differ from the config's are refused by name."""
    path = thrust.with_thrust_output(BEYOND, 36.0, tmp_path / "t.npz")
    policy, cfg = NumpyPolicy.load(path), _thrust_run_config(path)
    ddpg = make_ddpg(OBS_DIM, 3, cfg.ddpg)
    fresh = ddpg.init(jax.random.key(0))
    learner = _learner_from_policy(cfg, str(path), fresh)
    obs = (policy.obs_mean + np.sqrt(policy.obs_var) * np.random.default_rng(2).normal(size=(128, OBS_DIM))).astype(
        np.float32
    )
    np.testing.assert_allclose(np.asarray(ddpg.act(learner, obs)), policy(obs), atol=1e-6)
    for copy in (learner.target_actor_params, learner.average_actor_params):
        assert all(jax.tree.leaves(jax.tree.map(np.array_equal, copy, learner.actor_params)))
    same = jax.tree.map(np.array_equal, learner.critic_params, fresh.critic_params)
    assert all(jax.tree.leaves(same))
    for changes, message in (
        ({"ddpg": {"actor_hidden": (32, 32)}}, "hidden widths \\[64, 64\\]"),
        ({"env": {"thrust_correction": 20.0}}, "action_scale"),
        ({"env": {"stance_correction": 0.5}}, "was trained with env.stance_correction 1.0"),
        ({"train": {"init_policy": str(tmp_path / "none.npz")}}, "no policy file"),
    ):
        other = replace(cfg, **changes)
        fresh = make_ddpg(OBS_DIM, 3, other.ddpg).init(jax.random.key(0))
        with pytest.raises(ConfigError, match=message):
            _learner_from_policy(other, other.train.init_policy, fresh)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"env": {"thrust_correction": 0.0}}, "train_outputs='thrust' .* needs"),
        ({"ddpg": {"freeze_normalizer": False}}, "train_outputs='thrust' .* needs"),
        ({"train": {"init_from": "runs/x"}}, "both start the learner"),
        ({"train": {"clone_steps": 10}}, "clone_steps"),
    ],
)
def test_a_thrust_only_run_is_refused_without_what_it_needs(changes: dict, message: str):
    with pytest.raises(ConfigError, match=message):
        replace(_thrust_run_config(BEYOND), **changes)


@pytest.mark.slow
def test_train_py_learns_the_thrust_output_and_leaves_the_arms(tmp_path):
    """python train.py --train.init-policy P --ddpg.train-outputs thrust, end to end on 16 lanes: the exported
    policy's arm outputs are the source's to float precision, its thrust output has moved, its scale is [1, 1, 36]."""
    path = thrust.with_thrust_output(BEYOND, 36.0, tmp_path / "t.npz")
    tiny = ["--train.lanes", "16", "--train.iterations", "4", "--train.warmup-iters", "1", "--ddpg.batch-size", "64"]
    tiny += ["--train.updates-per-iter", "10", "--train.eval-every", "0", "--train.log-every", "1", "--devices", "1"]
    result = subprocess.run(
        [
            sys.executable,
            str(REPO / "train.py"),
            "--preset",
            "robust",
            "--run-dir",
            str(tmp_path / "run"),
            "--no-progress",
        ]
        + ["--env.stance-correction", "1.0", "--env.thrust-correction", "36", "--ddpg.actor-hidden", "64,64"]
        + ["--train.init-policy", str(path), "--ddpg.train-outputs", "thrust", "--ddpg.freeze-normalizer", "true"]
        + tiny,
        capture_output=True,
        text=True,
        timeout=900,
        cwd=REPO,
    )
    assert result.returncode == 0, result.stderr
    source, trained = NumpyPolicy.load(BEYOND), NumpyPolicy.load(tmp_path / "run" / "policy.npz")
    obs = (source.obs_mean + np.sqrt(source.obs_var) * np.random.default_rng(4).normal(size=(256, OBS_DIM))).astype(
        np.float32
    )
    np.testing.assert_allclose(trained(obs)[:, :2], source(obs), atol=1e-6)
    assert float(np.abs(trained(obs)[:, 2]).max()) > 1e-4
    np.testing.assert_array_equal(trained.action_scale, [1.0, 1.0, 36.0])
    np.testing.assert_array_equal(trained.obs_mean, source.obs_mean)
    assert trained.metadata["source"]["policy"] == str(path) and trained.metadata["source"]["source"]["sha256"]
