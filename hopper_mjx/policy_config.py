"""The config a policy was trained with, read from its file's metadata: what eval.py and hopper_mjx.deploy run it
under (the policy's robot, controller gains and observation settings). No JAX."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

from hopper_mjx.config import Config, ConfigError, RemovedFeatureError, config_from_dict, replace
from hopper_mjx.numpy_policy import NumpyPolicy
from hopper_mjx.sim.model import model_sha256
from hopper_mjx.versions import installed_versions

LEARNED = ("policy",)  # the flight controllers that use the policy's action
ENV_FIELDS_FROM_POLICY = (
    "control_dt",
    "reward",
    "obs_frame",
    "toe_height",
    "thrust_correction",
    "max_leg_tilt",
    "min_torso_height",
)


def trained_config(policy: NumpyPolicy, log: Callable[[str], None] = print) -> Config:
    """The default config with the policy's own robot, controller gains and the env settings it learned with
    (ENV_FIELDS_FROM_POLICY, and a learned flight controller); notes where its MJCF or engine differ."""
    stored = policy.metadata.get("config") if isinstance(policy.metadata, dict) else None
    if not isinstance(stored, dict):
        log("note: the policy file carries no training config; evaluating with the default config")
        return Config()
    try:
        trained = config_from_dict(stored, removed="drop")  # what only shaped its training is dropped
    except RemovedFeatureError:
        raise  # it acts through a feature this version lacks: no config here runs it as trained
    except (ConfigError, TypeError, ValueError) as error:
        log(f"note: the policy's training config does not apply here ({error}); evaluating with the default config")
        return Config()
    default = Config()
    xml = trained.robot.xml_path if Path(trained.robot.xml_path).is_file() else default.robot.xml_path
    trained_sha = policy.metadata.get("model_sha256")
    if trained_sha is not None and trained_sha != model_sha256(xml):
        log(
            f"note: the MJCF at {xml} is not the one the policy was trained on (its sha256 differs); its results may not hold"
        )
    trained_engine = policy.metadata.get("engine_versions")
    if isinstance(trained_engine, dict) and trained_engine != installed_versions():
        now = ", ".join(f"{k} {v}" for k, v in installed_versions().items())
        then = ", ".join(f"{k} {v}" for k, v in trained_engine.items())
        log(f"note: the policy learned on {then}; this is {now}; its results may not hold")
    env = {k: getattr(trained.env, k) for k in ENV_FIELDS_FROM_POLICY}  # the default's flight controller: 'policy'
    robot = dataclasses.replace(trained.robot, xml_path=xml)
    return replace(dataclasses.replace(default, robot=robot, controller=trained.controller), env=env)
