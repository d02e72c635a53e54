"""MuJoCo's C engine driven by the project's own JAX controllers: the reference the MJX tests compare to."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from hopper_mjx import control as ctl
from hopper_mjx.config import ControllerConfig, RobotConfig
from hopper_mjx.sim.robot import build_mj_model, lookup_ids, loop_closure_error
from hopper_mjx.sim.signals import read_signals

UPRIGHT_JOINTS = (
    '<joint name="root_x" type="slide" axis="1 0 0"/><joint name="root_y" type="slide" axis="0 1 0"/>'
    '<joint name="root_z" type="slide" axis="0 0 1"/>'
)


def upright_model(tmp_dir: Path, cfg: RobotConfig | None = None) -> mujoco.MjModel:
    """The robot with its torso's rotation removed (three slides instead of the free joint): the leg stays upright."""
    cfg = cfg or RobotConfig()
    text = Path(cfg.xml_path).read_text().replace('<freejoint name="root"/>', UPRIGHT_JOINTS)
    path = Path(tmp_dir) / "hopper_upright.xml"
    path.write_text(text)
    return build_mj_model(RobotConfig(**{**cfg.__dict__, "xml_path": str(path)}))


def place_toe(
    model: mujoco.MjModel, data: mujoco.MjData, height: float, tilt_deg: float = 0.0, axis_deg: float = 0.0
) -> None:
    """Put the toe's lowest point `height` m above the ground, the body tilted about a horizontal axis."""
    ids = lookup_ids(model)
    if model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE:
        half = np.deg2rad(tilt_deg) / 2
        axis = np.deg2rad(axis_deg)
        data.qpos[3:7] = [np.cos(half), np.sin(half) * np.cos(axis), np.sin(half) * np.sin(axis), 0.0]
    mujoco.mj_forward(model, data)
    radius = model.geom_size[ids.toe_geom][0]
    z_adr = 2
    data.qpos[z_adr] += height - (data.geom_xpos[ids.toe_geom][2] - radius)
    mujoco.mj_forward(model, data)


def run_with_controllers(
    model: mujoco.MjModel, data: mujoco.MjData, seconds: float, ccfg: ControllerConfig, jump: bool = True
) -> dict[str, np.ndarray]:
    """Step `data` in C for `seconds` with the jump PD (Eq. 1-3) in JAX, arms unpowered; record the trajectory."""
    ids = lookup_ids(model)

    @jax.jit
    def control(qpos, qvel, sensordata, site_xmat, xpos, phase):
        lane = SimpleNamespace(
            qpos=qpos, qvel=qvel, sensordata=sensordata, site_xmat=site_xmat.reshape(-1, 3, 3), xpos=xpos
        )
        s = read_signals(ids, lane)
        phase = ctl.detect_phase(phase, s.toe_force, s.spring_rate, ccfg)
        t1 = ctl.jump_torque(phase, s.alpha, s.alpha_rate, s.spring_d, s.spring_rate, ccfg)
        return phase, jnp.where(jump, t1, 0.0)

    phase = ctl.FLIGHT
    record = {k: [] for k in ("torso_z", "spring_d", "alpha", "closure", "phase", "touch")}
    for _ in range(int(round(seconds / model.opt.timestep))):
        phase, t1 = control(data.qpos, data.qvel, data.sensordata, data.site_xmat, data.xpos, jnp.int32(phase))
        data.ctrl[:] = 0.0
        data.ctrl[ids.fourlink_act] = float(t1)
        mujoco.mj_step(model, data)
        record["torso_z"].append(data.xpos[ids.torso_body][2])
        record["spring_d"].append(data.qpos[ids.spring_qpos])
        record["alpha"].append(data.qpos[ids.fourlink_qpos])
        record["closure"].append(loop_closure_error(data, ids))
        record["phase"].append(int(phase))
        record["touch"].append(data.sensordata[ids.sensor_adr["toe_touch"]])
    return {k: np.asarray(v) for k, v in record.items()}


def apexes(height: np.ndarray) -> np.ndarray:
    """Local maxima of a height trace (one per flight)."""
    inner = height[1:-1]
    return inner[(inner >= height[:-2]) & (inner > height[2:])]


def touchdowns(phase: np.ndarray) -> int:
    """Number of flight -> contact transitions in a phase trace."""
    phase = np.asarray(phase)
    return int(np.sum((phase[:-1] == ctl.FLIGHT) & (phase[1:] != ctl.FLIGHT)))
