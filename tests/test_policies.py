"""The committed policies are what the README says they are: learned actors that set the flight arm torques
themselves (paper, robust: the paper's split of work; beyond: also an output added to the jump PD's thrust), never a
residual on a hand-written flight controller. And they load with NumPy alone and fit this env."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hopper_mjx.config import MODEL_PATH
from hopper_mjx.numpy_policy import NumpyPolicy
from hopper_mjx.sim.robot import model_sha256
from hopper_mjx.sim.signals import OBS_DIM, OBS_NAMES

POLICIES = Path(__file__).resolve().parent.parent / "policies"
THRUST = {"paper.npz": 0.0, "robust.npz": 0.0, "beyond.npz": 36.0}  # N*m, env.thrust_correction


@pytest.mark.parametrize("name", sorted(THRUST))
def test_committed_policy_is_pure_ddpg_on_this_model(name):
    policy = NumpyPolicy.load(POLICIES / name)
    env = policy.metadata["config"]["env"]
    assert env["flight_controller"] == "policy", "a committed policy sets the flight torques itself"
    in_stance = (env.get("policy_in_all_phases", False), env.get("stance_correction", 0.0))  # fields since removed
    assert in_stance == (False, 0.0), "a committed policy leaves stance to the stance PD"
    assert env.get("thrust_correction", 0.0) == THRUST[name]  # written before the field existed: none
    outputs = 3 if THRUST[name] else 2  # the arm torques, and the addition to T1 where there is one
    assert policy.obs_dim == OBS_DIM and tuple(policy.obs_names) == OBS_NAMES and policy.action_dim == outputs
    assert policy.metadata["model_sha256"] == model_sha256(MODEL_PATH), "trained on another MJCF than the committed one"
    # chosen on validation seeds: by training's own validation, or afterwards among the checkpoints (selection)
    chosen = policy.metadata.get("selection") or policy.metadata["validation"]
    assert chosen["survival"] >= 0.9
    if name == "paper.npz":  # the paper's setting: no disturbance while training
        dist = policy.metadata["config"]["disturbances"]
        assert dist["push_prob"] == dist["drop_prob"] == dist["tilt_prob"] == 0.0
    action = policy(np.zeros((3, OBS_DIM), np.float32))
    assert action.shape == (3, outputs) and np.all(np.abs(action) <= 1.0)


@pytest.mark.parametrize("name", sorted(THRUST))
def test_committed_policy_runs_under_its_own_config(name):
    """eval.py and hopper_mjx.deploy read the policy's config (fields removed since it was trained are dropped): its
    corrections, its outputs, without a note that it fell back."""
    from hopper_mjx.policy_config import trained_config

    policy, notes = NumpyPolicy.load(POLICIES / name), []
    cfg = trained_config(policy, log=notes.append)
    assert not any("does not apply" in note for note in notes), notes
    assert cfg.env.thrust_correction == THRUST[name]
    assert cfg.env.action_dim == policy.action_dim and cfg.env.flight_controller == "policy"
