"""The controller object a robot's computer runs: sensors of one mujoco.MjData in, (T1, T2, T3) N*m out.

Every physics step (500 Hz) it reads the signals (hopper_mjx.sim.signals.read_signals, the env's source), updates
the phase and returns the torques of control.torques.hybrid_torques; every control step (100 Hz) it first builds
Table 1's observation in the frame the policy was trained in and runs the NumPy actor. The env's step does the
same in the same order, so on one seed the two give the same torques (tests/test_deploy.py). No JAX.

Speed: the laws are jit-traceable (they branch only on the config), so at construction the controller traces
its two compositions (read the signals, then the torques; read the signals, then the observation) once on
symbolic scalars (arrays.scalar_jit) into straight-line Python on floats, as jax.jit traces them for the env.
The same source, the same float operations in the same order as the laws run on Python floats
(arrays.ScalarMath), without ~300 Python calls a step around them (docs/deploy.md, tests/test_deploy.py).
"""

from __future__ import annotations

import dataclasses
from functools import partial
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import mujoco
import numpy as np

from hopper_mjx.arrays import Vec, scalar_jit
from hopper_mjx.config import MODEL_PATH, Config, ConfigError, replace
from hopper_mjx.control.hybrid import FLIGHT
from hopper_mjx.control.torques import action_torques, hybrid_torques
from hopper_mjx.numpy_policy import NumpyPolicy
from hopper_mjx.policy_config import LEARNED, trained_config
from hopper_mjx.sim.model import RobotIds, lookup_ids, model_sha256
from hopper_mjx.sim.signals import OBS_FRAMES, OBS_NAMES, Signals, policy_observation, read_signals

CONTROLLERS = ("policy", "baseline", "none")  # the flight controllers deploy runs


class DeployError(ValueError):
    """A policy that does not fit this robot or controller, or a bad option; the message is one line."""


def controller_config(
    policy: NumpyPolicy | None,
    controller: str = "policy",
    xml_path: str | Path = MODEL_PATH,
    obs_frame: str | None = None,
) -> Config:
    """The config the controller runs: the policy's own (as eval.py runs it), or the defaults for 'baseline' /
    'none'. Refuses, in one line naming both, a policy trained on another MJCF (sha256) or in another frame."""
    if controller not in CONTROLLERS:
        raise DeployError(f"controller must be one of {', '.join(CONTROLLERS)}, got {controller!r}")
    if (policy is None) == (controller == "policy"):
        raise DeployError("a policy is needed exactly when the controller is 'policy'")
    xml_path = Path(xml_path)
    if policy is None:
        cfg = Config()
        flight = {"flight_controller": controller, "actuators_off": controller == "none"}
    else:
        if tuple(policy.obs_names) != OBS_NAMES:
            raise DeployError("the policy's observation names differ from Table 1's order in hopper_mjx.sim.signals")
        trained_sha, here_sha = policy.metadata.get("model_sha256"), model_sha256(xml_path)
        if trained_sha is not None and trained_sha != here_sha:
            raise DeployError(
                f"the policy was trained on the MJCF with sha256 {trained_sha[:12]}..., but {xml_path} has "
                f"{str(here_sha)[:12]}...: run it on its own model"
            )
        try:
            cfg = trained_config(policy, log=lambda _: None)
        except ConfigError as error:  # it acts through a feature this version no longer has
            raise DeployError(str(error)) from None
        trained_frame = cfg.env.obs_frame
        if obs_frame is not None and obs_frame != trained_frame:
            raise DeployError(
                f"the policy was trained with observations in the {trained_frame!r} frame, but this controller "
                f"observes in {obs_frame!r}: use --obs-frame {trained_frame} (or none)"
            )
        flight = {"flight_controller": "policy", "actuators_off": False}
        if policy.action_dim != cfg.env.action_dim:
            raise DeployError(f"the policy outputs {policy.action_dim} actions; its config takes {cfg.env.action_dim}")
    if obs_frame is not None and obs_frame not in OBS_FRAMES:
        raise DeployError(f"obs_frame must be one of {', '.join(OBS_FRAMES)}, got {obs_frame!r}")
    try:
        cfg = replace(cfg, env=flight)
    except ConfigError as error:
        raise DeployError(str(error)) from None
    return dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, xml_path=str(xml_path)))


def _step_law(
    cfg: Config, ids: RobotIds, qpos: Any, qvel: Any, sensordata: Any, phase: Any, action: Any, thrust: Any
) -> tuple:
    """One physics step as the env's substep composes it: the signals, then control.torques.hybrid_torques."""
    s = read_signals(ids, SimpleNamespace(qpos=qpos, qvel=qvel, sensordata=sensordata))
    return hybrid_torques(cfg, s, phase, action, thrust)


def _observe_law(
    cfg: Config, ids: RobotIds, qpos: Any, qvel: Any, sensordata: Any, torques: Any, pos: Any, quat: Any
) -> Any:
    """Table 1's observation as the env's step builds it: the signals, then signals.policy_observation."""
    s = read_signals(ids, SimpleNamespace(qpos=qpos, qvel=qvel, sensordata=sensordata))
    return policy_observation(s, torques, pos, quat, cfg.env.obs_frame, cfg.env.toe_height)


class HybridController:
    """The paper's hybrid controller for one robot: call it once per physics step with the robot's MjData.

    State it keeps between calls: the phase (with the detector's hysteresis), the touchdown count, the action
    held over the control step, and the torques last applied (Table 1 observes them). `ground_pose` is the
    terrain estimate the observation's toe height is measured from (env.toe_height = 'ground'): by default the
    pose of the MJCF's ground, which a robot would get from its map or a range sensor.
    """

    def __init__(self, model: mujoco.MjModel, cfg: Config, policy: NumpyPolicy | None = None) -> None:
        if (policy is None) == (cfg.env.flight_controller in LEARNED):
            raise DeployError(f"a policy is needed exactly when env.flight_controller is one of {', '.join(LEARNED)}")
        if abs(model.opt.timestep - cfg.robot.timestep) > 1e-12:
            raise DeployError(f"the model's timestep {model.opt.timestep} s is not the config's {cfg.robot.timestep} s")
        self.cfg, self.policy = cfg, policy
        self.ids: RobotIds = lookup_ids(model)
        self.n_substeps = cfg.n_substeps  # physics steps per control step
        sizes = (model.nq, model.nv, model.nsensordata)
        self._step = scalar_jit(partial(_step_law, cfg, self.ids), *sizes, None, 2, None)
        self._observe = scalar_jit(partial(_observe_law, cfg, self.ids), *sizes, 3, 3, 4)
        self.reset()

    def reset(self) -> None:
        """A fresh start (the robot in the air): flight phase, no hops, no torques yet."""
        self.phase = FLIGHT
        self.hops = 0  # touchdowns so far
        self.steps = 0  # physics steps so far
        self.torques = np.zeros(3)  # N*m, applied in the last physics step
        self.obs = np.zeros(len(OBS_NAMES), np.float32)
        self.action, self.thrust = (0.0, 0.0), 0.0  # N*m, held over the control step
        self.touchdown = self.liftoff = False  # in the last physics step
        self._torques: tuple = (0.0, 0.0, 0.0)  # self.torques as floats
        self._readings: tuple | None = None  # this step's qpos, qvel and sensordata as lists of floats

    @property
    def signals(self) -> Signals | None:
        """The signals of the last step (read_signals on its readings, on demand: the traced step keeps none)."""
        if self._readings is None:
            return None
        qpos, qvel, sensordata = map(Vec, self._readings)
        return read_signals(self.ids, SimpleNamespace(qpos=qpos, qvel=qvel, sensordata=sensordata))

    def ground_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Position (3,) m and quaternion (4,) of the ground under the robot."""
        return data.mocap_pos[self.ids.ground_mocap], data.mocap_quat[self.ids.ground_mocap]

    def __call__(self, data: mujoco.MjData) -> np.ndarray:
        """(T1, T2, T3) N*m for this physics step, from the sensors and joint readings in `data`."""
        readings = qpos, qvel, sensordata = data.qpos.tolist(), data.qvel.tolist(), data.sensordata.tolist()
        if self.steps % self.n_substeps == 0:  # a control step starts: observe and act (100 Hz)
            pos, quat = (a.tolist() for a in self.ground_pose(data))
            self.obs = np.array(self._observe(*readings, self._torques, pos, quat), np.float32)
            if self.policy is not None:  # the actor and its clipping in NumPy float32, as before; held as floats
                action, thrust = action_torques(self.cfg, self.policy(self.obs))
                self.action, self.thrust = tuple(action.tolist()), float(thrust)
        phase, touchdown, liftoff, *torques = self._step(qpos, qvel, sensordata, self.phase, self.action, self.thrust)
        self.phase, self.touchdown, self.liftoff = phase, touchdown, liftoff
        self.hops += touchdown
        self.steps += 1
        self._torques, self._readings = tuple(torques), readings
        self.torques = np.array(torques)
        return self.torques
