"""The hopper's MJCF compiled for MuJoCo's C engine, and every id looked up once by name; no JAX.

Shared by the JAX env (through hopper_mjx.sim.robot, which adds the MJX model) and by hopper_mjx.deploy, the
controller that runs one robot in stock MuJoCo.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from hopper_mjx.config import ConfigError, RobotConfig

ALPHA0 = math.pi / 4  # rad, rest half-angle of the rhombus (paper Eq. 2)
RHOMBUS_GEOMS = ("link1", "link2", "link3", "link4")
ARM_GEOMS = {
    "arm1": ("arm1_rod", "arm1_weight_pos", "arm1_weight_neg"),
    "arm2": ("arm2_rod", "arm2_weight_pos", "arm2_weight_neg"),
}
SENSORS = (
    "toe_touch",
    "torso_linvel",
    "torso_angvel",
    "toe_linvel",
    "toe_pos",
    "leg_angvel",
    "torso_pos",
    "leg_zaxis",
    "arm1_xaxis",
    "arm2_yaxis",
)


@dataclass(frozen=True)
class RobotIds:
    """Indices into mjData arrays, looked up by name once so no code hard-codes a number."""

    torso_body: int
    arm1_body: int
    arm2_body: int
    ground_mocap: int  # row of mocap_pos / mocap_quat
    toe_geom: int
    ground_geom: int
    torso_site: int
    leg_site: int
    toe_site: int
    arm1_site: int
    arm2_site: int
    rhombus_bottom_site: int
    link4_end_site: int
    fourlink_qpos: int
    spring_qpos: int
    arm1_qpos: int
    arm2_qpos: int
    fourlink_dof: int
    spring_dof: int
    arm1_dof: int
    arm2_dof: int
    fourlink_act: int
    arm1_act: int
    arm2_act: int
    sensor_adr: dict[str, int]  # start of each named sensor in sensordata

    def sensor(self, sensordata: np.ndarray, name: str, dim: int) -> np.ndarray:
        """Slice one named sensor out of `sensordata` (works on NumPy and JAX arrays, batched or not)."""
        start = self.sensor_adr[name]
        return sensordata[..., start : start + dim]


def _name(kind: mujoco.mjtObj, model: mujoco.MjModel, name: str) -> int:
    index = mujoco.mj_name2id(model, kind, name)
    if index < 0:
        raise ConfigError(f"the MJCF has no {kind.name.removeprefix('mjOBJ_').lower()} named {name!r}")
    return index


def model_sha256(xml_path: str | Path) -> str | None:
    """SHA-256 of the MJCF file's bytes, None if unreadable: policy files carry it, so that evaluating a policy on
    a model other than the one it learned on (another torso, another leg) is reported instead of silent."""
    try:
        return hashlib.sha256(Path(xml_path).read_bytes()).hexdigest()
    except OSError:
        return None


def build_mj_model(cfg: RobotConfig) -> mujoco.MjModel:
    """Compile models/hopper.xml with the masses, spring, damping, friction and solver options of `cfg`."""
    path = Path(cfg.xml_path)
    if not path.is_file():
        raise ConfigError(f"robot.xml_path: no MJCF file at {str(path)!r}")
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except Exception as error:  # MuJoCo raises ValueError with its parser message
        raise ConfigError(f"robot.xml_path: cannot parse {str(path)!r}: {error}") from None

    def geom(name: str) -> mujoco.MjsGeom:
        found = spec.geom(name)
        if found is None:
            raise ConfigError(f"the MJCF at {str(path)!r} has no geom named {name!r}")
        return found

    geom("torso").mass = cfg.torso_mass
    geom("toe").mass = cfg.toe_mass
    for name in RHOMBUS_GEOMS:
        geom(name).mass = cfg.link_mass
    for names in ARM_GEOMS.values():  # scale rod and counterweights together, keeping their proportions
        scale = cfg.arm_mass / sum(geom(n).mass for n in names)
        for n in names:
            geom(n).mass = geom(n).mass * scale
    spring = spec.joint("spring")
    spring.stiffness[0] = cfg.spring_stiffness
    spring.damping[0] = cfg.spring_damping
    spec.joint("fourlink").stiffness[0] = cfg.fourlink_stiffness
    for arm in ("arm1", "arm2"):
        spec.joint(arm).damping[0] = cfg.arm_damping
    for name in ("toe", "ground"):
        geom(name).friction[0] = cfg.friction
    spec.option.timestep = cfg.timestep
    spec.option.iterations = cfg.solver_iterations
    spec.option.ls_iterations = cfg.ls_iterations
    try:
        return spec.compile()
    except Exception as error:
        raise ConfigError(f"the MJCF at {str(path)!r} does not compile with these parameters: {error}") from None


def lookup_ids(model: mujoco.MjModel) -> RobotIds:
    """Every index the controllers, observation and disturbances need, by name."""
    body = lambda n: _name(mujoco.mjtObj.mjOBJ_BODY, model, n)  # noqa: E731
    site = lambda n: _name(mujoco.mjtObj.mjOBJ_SITE, model, n)  # noqa: E731
    joint = lambda n: _name(mujoco.mjtObj.mjOBJ_JOINT, model, n)  # noqa: E731
    act = lambda n: _name(mujoco.mjtObj.mjOBJ_ACTUATOR, model, n)  # noqa: E731
    geom = lambda n: _name(mujoco.mjtObj.mjOBJ_GEOM, model, n)  # noqa: E731
    ground_body = body("ground")
    if model.body_mocapid[ground_body] < 0:
        raise ConfigError("the body 'ground' must be a mocap body so each lane can move its ground")
    sensor_adr = {n: int(model.sensor_adr[_name(mujoco.mjtObj.mjOBJ_SENSOR, model, n)]) for n in SENSORS}
    return RobotIds(
        torso_body=body("torso"),
        arm1_body=body("arm1"),
        arm2_body=body("arm2"),
        ground_mocap=int(model.body_mocapid[ground_body]),
        toe_geom=geom("toe"),
        ground_geom=geom("ground"),
        torso_site=site("torso"),
        leg_site=site("leg"),
        toe_site=site("toe"),
        arm1_site=site("arm1"),
        arm2_site=site("arm2"),
        rhombus_bottom_site=site("rhombus_bottom"),
        link4_end_site=site("link4_end"),
        fourlink_qpos=int(model.jnt_qposadr[joint("fourlink")]),
        spring_qpos=int(model.jnt_qposadr[joint("spring")]),
        arm1_qpos=int(model.jnt_qposadr[joint("arm1")]),
        arm2_qpos=int(model.jnt_qposadr[joint("arm2")]),
        fourlink_dof=int(model.jnt_dofadr[joint("fourlink")]),
        spring_dof=int(model.jnt_dofadr[joint("spring")]),
        arm1_dof=int(model.jnt_dofadr[joint("arm1")]),
        arm2_dof=int(model.jnt_dofadr[joint("arm2")]),
        fourlink_act=act("fourlink"),
        arm1_act=act("arm1"),
        arm2_act=act("arm2"),
        sensor_adr=sensor_adr,
    )


def rhombus_height(alpha: float, link_length: float = 0.06) -> float:
    """Distance from the top to the bottom vertex of the rhombus, m, for half-angle `alpha` (rad)."""
    return 2.0 * link_length * math.cos(alpha)


def loop_closure_error(data: mujoco.MjData, ids: RobotIds) -> float:
    """How far the free end of link4 is from the bottom vertex B, m: zero when the four-link loop is closed."""
    return float(np.linalg.norm(data.site_xpos[ids.link4_end_site] - data.site_xpos[ids.rhombus_bottom_site]))
