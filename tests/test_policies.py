"""The committed policies are what the README says they are: learned actors that set the flight arm torques
themselves (paper, robust: the paper's split of work; beyond: also a correction added to the stance PD), never a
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
ALL_PHASES = {"paper.npz": False, "robust.npz": False, "beyond.npz": False}
STANCE_CORRECTION = {"paper.npz": 0.0, "robust.npz": 0.0, "beyond.npz": 1.0}  # share of the action added in stance


@pytest.mark.parametrize("name", sorted(ALL_PHASES))
def test_committed_policy_is_pure_ddpg_on_this_model(name):
    policy = NumpyPolicy.load(POLICIES / name)
    env = policy.metadata["config"]["env"]
    assert env["flight_controller"] == "policy", "a committed policy sets the flight torques itself"
    assert env["policy_in_all_phases"] is ALL_PHASES[name]
    assert env["stance_correction"] == STANCE_CORRECTION[name]
    assert policy.obs_dim == OBS_DIM and tuple(policy.obs_names) == OBS_NAMES and policy.action_dim == 2
    assert policy.metadata["model_sha256"] == model_sha256(MODEL_PATH), "trained on another MJCF than the committed one"
    # chosen on validation seeds: by training's own validation, or afterwards among the checkpoints (selection)
    chosen = policy.metadata.get("selection") or policy.metadata["validation"]
    assert chosen["survival"] >= 0.9
    if name == "paper.npz":  # the paper's setting: no disturbance while training
        dist = policy.metadata["config"]["disturbances"]
        assert dist["push_prob"] == dist["drop_prob"] == dist["tilt_prob"] == 0.0
    action = policy(np.zeros((3, OBS_DIM), np.float32))
    assert action.shape == (3, 2) and np.all(np.abs(action) <= 1.0)
