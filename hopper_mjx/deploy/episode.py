"""One robot in stock MuJoCo driven by the deploy controller: eval.py's disturbances and what it measures.

A `Robot` here is an MjData stepped by mujoco.mj_step with the controller's torques, the pushes written to
xfrc_applied and the ground (a mocap body) moved at lift-off by sim.ground.ground_after_liftoff, as the env does.
The measures (survival, hops, apex, fall time, path length) are eval.py's, per control step. No JAX.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import partial
from types import SimpleNamespace
from typing import Any

import mujoco
import numpy as np

from hopper_mjx.arrays import scalar_jit
from hopper_mjx.config import ABOUT_Y_DEG, MAX_GROUND_STEP, MAX_TILT_DEG
from hopper_mjx.control.hybrid import FLIGHT
from hopper_mjx.control.push import push_at
from hopper_mjx.deploy.controller import DeployError, HybridController
from hopper_mjx.sim.ground import NO_HOP, ground_after_liftoff, height_above_ground, horizontal
from hopper_mjx.sim.signals import has_fallen, read_signals


def _fallen_law(ids: Any, max_leg_tilt: float, min_torso_height: float, *lane: Any) -> Any:
    """signals.has_fallen of one lane's readings (qpos, qvel, sensordata) and its ground pose (pos, quat)."""
    qpos, qvel, sensordata, pos, quat = lane
    s = read_signals(ids, SimpleNamespace(qpos=qpos, qvel=qvel, sensordata=sensordata))
    return has_fallen(s, pos, quat, max_leg_tilt, min_torso_height)


@dataclass(frozen=True)
class Push:
    """A horizontal force on the upper body: `--push FORCE@TIME:HEADING` (N, s, deg from +x)."""

    force_n: float
    start_s: float
    heading_deg: float = 0.0
    duration_s: float = 0.1

    @property
    def push_force(self) -> np.ndarray:  # (3,) N, as control.push.push_at reads it
        return self.force_n * horizontal(np.deg2rad(self.heading_deg))

    @property
    def push_start(self) -> float:
        return self.start_s

    @property
    def push_duration(self) -> float:
        return self.duration_s


@dataclass(frozen=True)
class GroundChange:
    """A drop (m, lowered) or a tilt (rad about a horizontal axis) of the ground the toe meets at touchdown `hop`,
    under the attribute names sim.ground.ground_after_liftoff reads."""

    drop: float = 0.0
    drop_hop: int = NO_HOP
    drop_second_hop: int = NO_HOP
    tilt: float = 0.0
    tilt_axis: np.ndarray = field(default_factory=lambda: horizontal(np.deg2rad(ABOUT_Y_DEG)))
    tilt_hop: int = NO_HOP


def parse_push(text: str) -> Push:
    """`FORCE@TIME:HEADING`, e.g. 25@0.8:0 (N, s, deg from +x); the heading may be left out (0)."""
    usage = f"--push {text!r}: expected FORCE@TIME[:HEADING] in N, s and deg from +x, e.g. 25@0.8:90"
    try:
        force, rest = text.split("@")
        start, _, heading = rest.partition(":")
        push = Push(float(force), float(start), float(heading) if heading else 0.0)
    except ValueError:
        raise DeployError(usage) from None
    if not (push.force_n >= 0 and push.start_s >= 0 and all(map(math.isfinite, (push.force_n, push.start_s)))):
        raise DeployError(f"{usage} (force and time must be finite and >= 0)")
    return push


def parse_drop(text: str) -> GroundChange:
    """`CM@HOP`: the ground `CM` cm lower (negative: higher) at touchdown HOP (from 1)."""
    usage = f"--drop {text!r}: expected CM@HOP, e.g. 3@3 (cm lower at touchdown 3)"
    try:
        cm, hop = text.split("@")
        change = GroundChange(drop=float(cm) / 100.0, drop_hop=int(hop))
    except ValueError:
        raise DeployError(usage) from None
    if change.drop_hop < 1 or not abs(change.drop) <= MAX_GROUND_STEP:  # NaN fails it too
        raise DeployError(f"{usage} (HOP >= 1, |CM| <= {100 * MAX_GROUND_STEP:g}, as eval.py)")
    return change


def parse_tilt(text: str) -> GroundChange:
    """`DEG@HOP[:AXIS]`: the ground tilted DEG about a horizontal axis AXIS deg from +x (default 90, about y)."""
    usage = f"--tilt {text!r}: expected DEG@HOP[:AXIS], e.g. 3@3 or 3@3:0 (deg, touchdown, axis deg from +x)"
    try:
        deg, rest = text.split("@")
        hop, _, axis = rest.partition(":")
        axis_deg = float(axis) if axis else ABOUT_Y_DEG
        change = GroundChange(
            tilt=math.radians(float(deg)), tilt_hop=int(hop), tilt_axis=horizontal(np.deg2rad(axis_deg))
        )
    except ValueError:
        raise DeployError(usage) from None
    if change.tilt_hop < 1 or not abs(math.degrees(change.tilt)) <= MAX_TILT_DEG:
        raise DeployError(f"{usage} (HOP >= 1, |DEG| <= {MAX_TILT_DEG:g}, as eval.py)")
    return change


class Robot:
    """One MjData stepped with the controller's torques and the disturbances; the measures eval.py reports."""

    def __init__(
        self,
        model: mujoco.MjModel,
        controller: HybridController,
        qpos: np.ndarray,
        qvel: np.ndarray,
        pushes: tuple[Push, ...] = (),
        ground: tuple[GroundChange, ...] = (),
    ) -> None:
        self.model, self.controller, self.ids = model, controller, controller.ids
        self.pushes, self.ground = list(pushes), tuple(ground)
        self.data = mujoco.MjData(model)
        self.data.qpos[:], self.data.qvel[:] = qpos, qvel
        self.actuators = [self.ids.fourlink_act, self.ids.arm1_act, self.ids.arm2_act]
        ecfg, sizes = controller.cfg.env, (model.nq, model.nv, model.nsensordata)
        fallen = partial(_fallen_law, self.ids, ecfg.max_leg_tilt, ecfg.min_torso_height)
        self._fallen = scalar_jit(fallen, *sizes, 3, 4)  # the env's fall test, traced as the controller is
        self.dt = model.opt.timestep  # s
        mujoco.mj_kinematics(model, self.data)
        toe = self.data.site_xpos[self.ids.toe_site].copy()
        self._move_ground(1, toe)  # the ground of the first touchdown (a drop at hop 1), as env.initial_state does
        mujoco.mj_forward(model, self.data)
        self.controller.reset()
        self.physics_steps = 0
        self.fell, self.fall_time_s, self.controller_s = False, None, 0.0
        self.hops = 0
        self.path_m, self.xy = 0.0, self._torso()[:2].copy()
        self.heights = [self._height()] * 2  # torso above its ground at the last two control steps, m
        self.last_phase, self.apexes = FLIGHT, []

    def _torso(self) -> np.ndarray:
        return self.ids.sensor(self.data.sensordata, "torso_pos", 3)

    def _height(self) -> float:
        mocap = self.ids.ground_mocap
        return float(height_above_ground(self._torso(), self.data.mocap_pos[mocap], self.data.mocap_quat[mocap]))

    def _move_ground(self, next_hop: int, toe: np.ndarray) -> None:
        mocap = self.ids.ground_mocap
        pos, quat = self.data.mocap_pos[mocap].copy(), self.data.mocap_quat[mocap].copy()
        for change in self.ground:
            pos, quat = ground_after_liftoff(change, np.int32(next_hop), toe, pos, quat)
        self.data.mocap_pos[mocap], self.data.mocap_quat[mocap] = pos, quat

    def push(self, push: Push) -> None:
        """Add a push (the viewer's keys): it starts at its start time, from now if that has passed."""
        self.pushes.append(push)

    @property
    def time_s(self) -> float:
        return self.physics_steps * self.dt

    def step(self) -> None:
        """One physics step: controller, disturbances, mj_step; the measures after a full control step."""
        begin = time.perf_counter()
        torques = self.controller(self.data)
        self.controller_s += time.perf_counter() - begin
        if self.controller.liftoff:
            self._move_ground(self.controller.hops + 1, np.array(self.controller.signals.toe_position))
        self.data.ctrl[self.actuators] = torques
        force = np.zeros(3)
        for push in self.pushes:
            force += push_at(push, self.time_s)
        self.data.xfrc_applied[self.ids.torso_body, :3] = force
        mujoco.mj_step(self.model, self.data)
        self.physics_steps += 1
        if self.physics_steps % self.controller.n_substeps == 0:
            self._measure()

    def _measure(self) -> None:
        """eval.py's per-control-step bookkeeping: fall, hops, path length, apexes of the torso's height."""
        mocap = self.ids.ground_mocap
        finite = np.all(np.isfinite(self.data.qpos)) and np.all(np.abs(self.data.qvel) < 1e4)
        readings = (getattr(self.data, name).tolist() for name in ("qpos", "qvel", "sensordata"))
        pose = self.data.mocap_pos[mocap].tolist(), self.data.mocap_quat[mocap].tolist()
        if not finite or self._fallen(*readings, *pose)[0]:
            self.fell, self.fall_time_s = True, round(self.time_s, 6)
            return
        self.hops = self.controller.hops
        xy = self._torso()[:2].copy()
        self.path_m += float(np.linalg.norm(xy - self.xy))
        self.xy = xy
        h = self._height()
        h1, h2 = self.heights
        if self.last_phase == FLIGHT and h1 > h2 and h1 >= h:
            self.apexes.append(h1)
        self.heights, self.last_phase = [h, h1], int(self.controller.phase)

    def run(self, seconds: float) -> dict:
        """Step until `seconds` of robot time or a fall; what eval.py reports for this seed."""
        steps = round(seconds / self.dt)
        begin = time.perf_counter()
        while self.physics_steps < steps and not self.fell:
            self.step()
        wall = time.perf_counter() - begin
        return self.measures(wall)

    def measures(self, wall_s: float) -> dict:
        """survived, hops, apex_m, fall_time_s (None when it stands), distance_m, realtime_factor,
        controller_us_per_step."""
        return {
            "survived": not self.fell,
            "hops": int(self.hops),
            "apex_m": float(np.mean(self.apexes)) if self.apexes else None,
            "fall_time_s": self.fall_time_s,
            "distance_m": round(self.path_m, 4),
            "seconds": round(self.time_s, 4),
            "realtime_factor": round(self.time_s / wall_s, 2) if wall_s > 0 else None,
            "controller_us_per_step": round(1e6 * self.controller_s / max(1, self.physics_steps), 2),
        }
