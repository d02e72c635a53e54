"""The batched hopper environment: `reset(key, lanes) -> EnvState`, `step(state, action) -> EnvState`.

One control step (100 Hz) runs `n_substeps` physics steps in a lax.scan; in every substep the phase
detector, the jump PD and the stance arm PD run at the physics rate, the disturbances are applied, and
the learned (or baseline) arm torques act in flight. Lanes that end (fallen, timed out, or non-finite)
are reset for real from their own keys; the observation that ended them is kept in `final_obs`.
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hopper_mjx import control as ctl
from hopper_mjx.config import Config, ConfigError
from hopper_mjx.control import disturbances as dist
from hopper_mjx.control.torques import action_torques, arm_torques
from hopper_mjx.control.torques import hybrid_torques as controller_torques
from hopper_mjx.reward import REWARD_TERMS, reward_terms, step_reward
from hopper_mjx.sim.c_physics import CData, LaneData
from hopper_mjx.sim.engine import mjx, mujoco
from hopper_mjx.sim.physics import apply_inputs, check_lanes, lane_is_finite, lane_step
from hopper_mjx.sim.robot import Robot, load_robot
from hopper_mjx.sim.signals import (
    OBS_DIM,
    OBS_NAMES,
    Signals,
    has_fallen,
    in_obs_frame,
    mirror_signs,
    policy_observation,
    read_signals,
)

ACTION_DIM = 2  # (T2, T3), each in [-1, 1], times env.action_scale N*m; env.thrust_correction adds a third (T1)
IDENTITY_QUAT = (1.0, 0.0, 0.0, 0.0)


@struct.dataclass
class LaneState:
    """Everything one lane carries from step to step."""

    data: LaneData  # mjx.Data on MJX; on MuJoCo's C engine only the fields it steps (c_physics.CData)
    obs: jax.Array  # (24,) Table 1 observation after this step (of the new episode if the lane was reset)
    final_obs: jax.Array  # (24,) observation that ended this step, before any reset: bootstrap from it
    reward: jax.Array  # reward of this step, Eq. 6
    terminated: jax.Array  # bool: fell (or went non-finite) during this step
    truncated: jax.Array  # bool: reached the time limit during this step
    nonfinite: jax.Array  # bool: the physics went non-finite during this step (then also terminated)
    phase: jax.Array  # int32: controllers.FLIGHT / LANDING / TAKEOFF
    hops: jax.Array  # int32: touchdowns this episode
    steps: jax.Array  # int32: control steps this episode
    torques: jax.Array  # (3,) N*m applied in the last substep (T1, T2, T3)
    ground_pos: jax.Array  # (3,) m, pose of this lane's ground
    ground_quat: jax.Array  # (4,)
    schedule: dist.Schedule
    episode_return: jax.Array  # running sum of rewards this episode
    key: jax.Array  # this lane's PRNG key, advanced at every reset


@struct.dataclass
class EnvState:
    """All lanes, the disturbance ranges (data, so changing them does not retrace), and this step's metrics."""

    lanes: LaneState
    ranges: dist.DisturbanceRanges
    metrics: dict

    @property
    def obs(self) -> jax.Array:
        return self.lanes.obs

    @property
    def reward(self) -> jax.Array:
        return self.lanes.reward

    @property
    def terminated(self) -> jax.Array:
        return self.lanes.terminated

    @property
    def truncated(self) -> jax.Array:
        return self.lanes.truncated

    @property
    def done(self) -> jax.Array:
        return self.lanes.terminated | self.lanes.truncated


def action_scale(cfg: Config) -> tuple[float, ...]:
    """N*m per unit of each action, as the exported policy records it: (T2, T3) at env.action_scale capped by
    the arm torque limit, and with env.thrust_correction the addition to T1."""
    arms = min(cfg.env.action_scale, cfg.controller.arm_torque_limit)
    return (arms, arms) + ((cfg.env.thrust_correction,) if cfg.env.action_dim == 3 else ())


def action_names(cfg: Config) -> tuple[str, ...]:
    """What each action sets, named as Table 1 names the torque it drives: T_2, T_3 and the addition to T_1."""
    return ("T_2", "T_3") + (("T_1",) if cfg.env.action_dim == 3 else ())


def actor_mirrors(cfg: Config) -> tuple[np.ndarray, np.ndarray] | None:
    """With ddpg.mirror_actor, the (observation, action) signs of the robot's mirror images, (4, 24) and
    (4, action_dim), that the actor averages over (signals.MIRROR_FLIPS); else None."""
    if not cfg.ddpg.mirror_actor:
        return None
    return mirror_signs(OBS_NAMES), mirror_signs(action_names(cfg))


class HopperEnv:
    """Pure functions over `EnvState`; jit them (or the loop that calls them) once."""

    def __init__(self, cfg: Config | None = None, robot: Robot | None = None) -> None:
        self.cfg = cfg or Config()
        if self.cfg.robot.impl == "warp":  # mjx.make_data for warp needs the MjModel and a contact buffer sized
            raise ConfigError(  # for all lanes at once, which reset(key, lanes) would have to build: not done yet
                "robot.impl='warp': HopperEnv does not run MJX-Warp yet (use impl='jax' or physics='mujoco-c'); "
                "`python -m benchmarks.physics` measures MJX-Warp's physics step alone"
            )
        self.robot = robot or load_robot(self.cfg.robot)
        self.n_substeps = self.cfg.n_substeps
        self.episode_steps = self.cfg.episode_steps
        self.obs_dim = OBS_DIM
        self.action_dim = self.cfg.env.action_dim
        model = self.robot.mj_model
        self._check_torque_limits()
        self.body_weight = self.robot.total_mass * 9.81  # N
        # Made on this process's own device (mjx's default, jax.devices()[0], belongs to process 0).
        device = jax.local_devices()[0] if self.cfg.robot.impl == "jax" else None
        self._template = mjx.make_data(self.robot.mjx_model, device=device)
        self._physics_step = lane_step(self.robot)  # mjx.step or MuJoCo's C engine, per robot.physics
        # Toe centre in the torso frame at the rest pose, to place the toe at the drop height.
        data = mujoco.MjData(model)
        data.qpos[:3] = 0.0
        mujoco.mj_kinematics(model, data)
        self._toe_offset = jnp.asarray(data.site_xpos[self.robot.ids.toe_site], jnp.float32)
        self._toe_radius = float(model.geom_size[self.robot.ids.toe_geom][0])

    # ----- reset -----

    def initial_state(self, key: jax.Array, schedule: dist.Schedule) -> LaneState:
        """A fresh lane: dropped from a random height with a random small tilt and horizontal speed (and, where
        the config asks, a random heading and arm angles)."""
        cfg, ids = self.cfg.env, self.robot.ids
        k_height, k_axis, k_tilt, k_dir, k_speed = jax.random.split(key, 5)
        k_yaw, k_arms = jax.random.fold_in(key, 1), jax.random.fold_in(key, 2)  # the five draws above stay as they were
        height = jax.random.uniform(k_height, (), minval=cfg.drop_height_min, maxval=cfg.drop_height_max)
        axis = dist.horizontal(jax.random.uniform(k_axis, (), maxval=2 * math.pi))
        tilt = jnp.deg2rad(jax.random.uniform(k_tilt, (), maxval=cfg.init_tilt_deg))
        yaw = jnp.deg2rad(jax.random.uniform(k_yaw, (), minval=-cfg.init_yaw_deg, maxval=cfg.init_yaw_deg))
        quat = _quat_mul(dist.axis_angle_quat(jnp.array([0.0, 0.0, 1.0]), yaw), dist.axis_angle_quat(axis, tilt))
        toe_world = _rotate(quat, self._toe_offset)
        position = jnp.array([0.0, 0.0, 0.0]).at[2].set(height + self._toe_radius - toe_world[2])
        velocity = jax.random.uniform(k_speed, (), maxval=cfg.init_speed) * dist.horizontal(
            jax.random.uniform(k_dir, (), maxval=2 * math.pi)
        )
        arms = jnp.deg2rad(jax.random.uniform(k_arms, (2,), minval=-cfg.init_arm_deg, maxval=cfg.init_arm_deg))
        qpos = self._template.qpos.at[0:3].set(position).at[3:7].set(quat)
        qpos = qpos.at[ids.arm1_qpos].set(arms[0]).at[ids.arm2_qpos].set(arms[1])
        qvel = self._template.qvel.at[0:3].set(velocity)
        ground_pos = jnp.zeros(3)
        ground_quat = jnp.asarray(IDENTITY_QUAT)
        ground_pos, ground_quat = dist.ground_after_liftoff(
            schedule, jnp.int32(1), position + toe_world, ground_pos, ground_quat
        )
        data = self._fresh_data(qpos, qvel, ground_pos, ground_quat)
        torques = jnp.zeros(3)
        obs = self._observe(read_signals(ids, data), torques, ground_pos, ground_quat)
        return LaneState(
            data=data,
            obs=obs,
            final_obs=obs,
            reward=jnp.float32(0.0),
            terminated=jnp.bool_(False),
            truncated=jnp.bool_(False),
            nonfinite=jnp.bool_(False),
            phase=jnp.int32(ctl.FLIGHT),
            hops=jnp.int32(0),
            steps=jnp.int32(0),
            torques=torques,
            ground_pos=ground_pos,
            ground_quat=ground_quat,
            schedule=schedule,
            episode_return=jnp.float32(0.0),
            key=key,
        )

    def _fresh_data(self, qpos: jax.Array, qvel: jax.Array, ground_pos: jax.Array, ground_quat: jax.Array) -> LaneData:
        """A lane's data at (qpos, qvel) with positions, velocities and sensors computed by MJX; no forces (the robot
        starts in the air). On `mujoco-c`, only the fields the C engine steps (CData)."""
        data = self._fresh_mjx_data(qpos, qvel, ground_pos, ground_quat)
        return CData.of(data) if self.robot.cfg.physics == "mujoco-c" else data

    def _fresh_mjx_data(
        self, qpos: jax.Array, qvel: jax.Array, ground_pos: jax.Array, ground_quat: jax.Array
    ) -> mjx.Data:
        model, ids = self.robot.mjx_model, self.robot.ids
        data = self._template.replace(
            qpos=qpos,
            qvel=qvel,
            mocap_pos=self._template.mocap_pos.at[ids.ground_mocap].set(ground_pos),
            mocap_quat=self._template.mocap_quat.at[ids.ground_mocap].set(ground_quat),
        )
        if self.robot.cfg.impl != "jax":
            return mjx.forward(model, data)
        data = mjx.kinematics(model, data)
        data = mjx.com_pos(model, data)
        data = mjx.sensor_pos(model, data)
        data = mjx.com_vel(model, data)
        return mjx.sensor_vel(model, data)

    def reset_lane(self, lane_key: jax.Array, ranges: dist.DisturbanceRanges) -> LaneState:
        """One fresh lane from its own key (what `reset` and the auto-reset do per lane; vmappable)."""
        next_key, sample_key, schedule_key = jax.random.split(lane_key, 3)
        schedule = dist.sample_schedule(schedule_key, ranges, self.robot.cfg.timestep)
        return self.initial_state(sample_key, schedule).replace(key=next_key)

    def reset(self, key: jax.Array, lanes: int, schedule: dist.Schedule | None = None) -> EnvState:
        """`lanes` fresh lanes. A fixed `schedule` (batched, e.g. from disturbances.fixed_schedule) replaces the
        random draw for this first episode; auto-resets draw from the ranges again."""
        check_lanes(lanes)
        ranges = dist.ranges_from_config(self.cfg.disturbances)
        # Jitted so the state's arrays are committed like the step's outputs: the first step then compiles once.
        return self._jit_reset(key, ranges, schedule, lanes)

    @partial(jax.jit, static_argnums=(0, 4))
    def _jit_reset(
        self, key: jax.Array, ranges: dist.DisturbanceRanges, schedule: dist.Schedule | None, lanes: int
    ) -> EnvState:
        keys = jax.random.split(key, lanes)
        if schedule is None:
            lane_states = jax.vmap(self.reset_lane, in_axes=(0, None))(keys, ranges)
        else:
            lane_states = jax.vmap(self.initial_state)(keys, schedule)
            lane_states = lane_states.replace(key=jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys))
        return EnvState(lanes=lane_states, ranges=ranges, metrics=self._empty_metrics(lanes))

    def _empty_metrics(self, lanes: int) -> dict:
        z = jnp.float32(0.0)
        metrics = {f"reward/{name}": z for name in REWARD_TERMS}
        metrics.update(
            {
                k: z
                for k in (
                    "reward",
                    "episodes",
                    "falls",
                    "nonfinite",
                    "episode_return",
                    "episode_length",
                    "episode_hops",
                    "touchdowns",
                )
            }
        )
        return metrics

    def _check_torque_limits(self) -> None:
        """The controllers' saturation must fit the MJCF motors' ctrlrange, which MuJoCo would clip silently."""
        ccfg, ids, ctrlrange = self.cfg.controller, self.robot.ids, self.robot.mj_model.actuator_ctrlrange
        limits = {"fourlink_torque_limit": (ccfg.fourlink_torque_limit, (ids.fourlink_act,))}
        limits["arm_torque_limit"] = (ccfg.arm_torque_limit, (ids.arm1_act, ids.arm2_act))
        for name, (limit, actuators) in limits.items():
            motor = min(min(-ctrlrange[a][0], ctrlrange[a][1]) for a in actuators)
            if limit > motor:
                raise ConfigError(
                    f"controller.{name} = {limit} N*m exceeds the MJCF motor's ctrlrange (+-{motor:g} N*m) "
                    f"in {self.robot.cfg.xml_path}; MuJoCo would clip it"
                )

    # ----- step -----

    def _in_obs_frame(self, s: Signals) -> Signals:
        """The signals in env.obs_frame's axes: world axes (Table 1 as printed) or the torso's heading frame."""
        return in_obs_frame(s, self.cfg.env.obs_frame)

    def _observe(self, s: Signals, torques: jax.Array, ground_pos: jax.Array, ground_quat: jax.Array) -> jax.Array:
        """Table 1's 24 observations as the policy sees them (signals.policy_observation, shared with deploy)."""
        return policy_observation(s, torques, ground_pos, ground_quat, self.cfg.env.obs_frame, self.cfg.env.toe_height)

    @property
    def _learned(self) -> bool:
        """The action sets (part of) the flight arm torques."""
        return self.cfg.env.flight_controller == "policy"

    def _arm_torques(self, s: Signals, seen: Signals, action: jax.Array, phase: jax.Array) -> jax.Array:
        """(T2, T3) of control.torques.arm_torques for this env's config (N*m)."""
        return arm_torques(self.cfg, s, seen, action, phase)

    def hybrid_torques(
        self, s: Signals, phase: jax.Array, action: jax.Array, thrust: jax.Array | float = 0.0
    ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        """The hybrid controller of one physics substep: (new phase, touchdown, lift-off, torques (T1, T2, T3) N*m).

        control.torques.hybrid_torques for this env's config: the one source hopper_mjx.deploy runs too."""
        return controller_torques(self.cfg, s, phase, action, thrust)

    def step_reward(
        self,
        s: Signals,
        torques: jax.Array,
        phase: jax.Array,
        mean_toe_force: jax.Array,
        steps: jax.Array,
    ) -> tuple[jax.Array, dict]:
        """This control step's reward and its terms (env.reward), from the signals at its end."""
        ecfg = self.cfg.env
        terms = reward_terms(
            s,
            torques,  # the torque terms charge the learner for the torque it chose
            mean_toe_force,
            self.body_weight,
            ecfg.reward,
            ecfg.alive_bonus,
            ecfg.max_leg_tilt,
            self.cfg.controller.arm_torque_limit,
            ecfg.arm_travel_scale,
            phase == ctl.FLIGHT,
            ecfg.hop_speed_weight,
        )
        return step_reward(terms, ecfg.reward, steps * ecfg.control_dt, ecfg.control_dt), terms

    def has_fallen(self, s: Signals, ground_pos: jax.Array, ground_quat: jax.Array) -> jax.Array:
        """Termination: the leg tilted past env.max_leg_tilt about x or y, or the torso near its ground."""
        return has_fallen(s, ground_pos, ground_quat, self.cfg.env.max_leg_tilt, self.cfg.env.min_torso_height)

    def step_lane(self, lane: LaneState, action: jax.Array) -> tuple[LaneState, dict]:
        """One control step of one lane, no reset (vmappable; `step` is this vmapped plus the auto-reset).

        `terminated` is a fall or non-finite physics, `truncated` the cfg.episode_steps limit; the info dict
        holds each reward term and `fell`. Nothing here looks at other lanes.
        """
        cfg, ids, model = self.cfg, self.robot.ids, self.robot.mjx_model
        if action.shape != (self.action_dim,):  # else unit[2] below would read a clamped index, silently
            raise ValueError(f"one lane's action must have shape ({self.action_dim},), got {tuple(action.shape)}")
        action, thrust = action_torques(cfg, action)  # (T2, T3) N*m, and N*m added to T1
        start_time = lane.steps * cfg.env.control_dt

        def substep(carry: tuple, i: jax.Array) -> tuple:
            data, phase, hops, ground_pos, ground_quat, torques, toe_force_sum = carry
            s = read_signals(ids, data)
            phase, touchdown, liftoff, torques = self.hybrid_torques(s, phase, action, thrust)
            hops = hops + touchdown.astype(jnp.int32)
            time = start_time + i * self.robot.cfg.timestep  # s
            next_pos, next_quat = dist.ground_after_liftoff(
                lane.schedule, hops + 1, s.toe_position, ground_pos, ground_quat
            )
            ground_pos = jnp.where(liftoff, next_pos, ground_pos)
            ground_quat = jnp.where(liftoff, next_quat, ground_quat)
            actuators = jnp.asarray([ids.fourlink_act, ids.arm1_act, ids.arm2_act])
            ctrl = jnp.zeros(model.nu).at[actuators].set(torques)
            push = dist.push_at(lane.schedule, time)
            data = apply_inputs(self.robot, data, ctrl, push, ground_pos, ground_quat)
            data = self._physics_step(data)
            return (data, phase, hops, ground_pos, ground_quat, torques, toe_force_sum + s.toe_force), None

        carry = (lane.data, lane.phase, lane.hops, lane.ground_pos, lane.ground_quat, lane.torques, jnp.float32(0.0))
        carry, _ = jax.lax.scan(substep, carry, jnp.arange(self.n_substeps))
        data, phase, hops, ground_pos, ground_quat, torques, toe_force_sum = carry

        s = read_signals(ids, data)
        finite = lane_is_finite(data)
        steps = lane.steps + 1
        reward, terms = self.step_reward(s, torques, phase, toe_force_sum / self.n_substeps, steps)
        fell = self.has_fallen(s, ground_pos, ground_quat)
        # A non-finite lane ends as terminated with a zeroed observation and reward: never learned from.
        obs = self._observe(s, torques, ground_pos, ground_quat)
        obs = jnp.where(finite & jnp.all(jnp.isfinite(obs)), obs, 0.0)
        reward = jnp.where(finite & jnp.isfinite(reward), reward, 0.0)
        terminated = fell | ~finite
        truncated = ~terminated & (steps >= self.episode_steps)
        stepped = lane.replace(
            data=data,
            obs=obs,
            final_obs=obs,
            reward=reward,
            terminated=terminated,
            truncated=truncated,
            nonfinite=~finite,
            phase=phase,
            hops=hops,
            steps=steps,
            torques=torques,
            ground_pos=ground_pos,
            ground_quat=ground_quat,
            episode_return=lane.episode_return + reward,
        )
        info = {f"reward/{k}": v for k, v in terms.items()}
        info.update(fell=fell & finite)
        return stepped, info

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        """Advance every lane one control step with `action` (lanes, action_dim) in [-1, 1]; reset the lanes that end."""
        lanes = state.lanes.obs.shape[0]
        if action.shape != (lanes, self.action_dim):
            names = "T2, T3, T1 added" if self.action_dim == 3 else "T2, T3"
            raise ValueError(
                f"action must have shape ({lanes}, {self.action_dim}) = (lanes, [{names}]), got {tuple(action.shape)}"
            )
        stepped, info = jax.vmap(self.step_lane)(state.lanes, action)
        done = stepped.terminated | stepped.truncated
        lanes_after = self._reset_done(stepped, done, state.ranges)
        donef = done.astype(jnp.float32)
        metrics = {k: jnp.mean(v) for k, v in info.items() if k.startswith("reward/")}
        metrics.update(
            reward=jnp.mean(stepped.reward),
            episodes=jnp.sum(donef),
            falls=jnp.sum(info["fell"].astype(jnp.float32)),
            nonfinite=jnp.sum(stepped.nonfinite.astype(jnp.float32)),
            episode_return=jnp.sum(stepped.episode_return * donef),
            episode_length=jnp.sum(stepped.steps * donef),
            episode_hops=jnp.sum(stepped.hops * donef),
            touchdowns=jnp.sum((stepped.hops - state.lanes.hops).clip(0).astype(jnp.float32)),
        )
        return state.replace(lanes=lanes_after, metrics=metrics)

    def _reset_done(self, stepped: LaneState, done: jax.Array, ranges: dist.DisturbanceRanges) -> LaneState:
        """The lanes that ended, reset from their own keys: when at most env.reset_chunk lanes ended, only those
        (a step where two of 1,024 lanes end resets two, not 1,024), else every lane in one pass, kept where
        done (lanes that end together, as at a common time limit, cost one pass, not many)."""
        lanes, chunk = done.shape[0], self.cfg.env.reset_chunk

        def every_lane() -> LaneState:
            return jax.tree.map(partial(_select, done), self._fresh_lanes(stepped, ranges), stepped)

        if chunk == 0 or chunk >= lanes:
            return jax.lax.cond(jnp.any(done), every_lane, lambda: stepped)

        def ended_lanes() -> LaneState:
            (picked,) = jnp.nonzero(done, size=chunk, fill_value=lanes)  # past the end: padding, dropped below
            fresh = self._fresh_lanes(jax.tree.map(lambda x: x.at[picked].get(mode="clip"), stepped), ranges)
            return jax.tree.map(lambda x, f: x.at[picked].set(f, mode="drop"), stepped, fresh)

        ended = jnp.sum(done)
        return jax.lax.switch(jnp.minimum(ended, 1) + (ended > chunk), (lambda: stepped, ended_lanes, every_lane))

    def _fresh_lanes(self, ended: LaneState, ranges: dist.DisturbanceRanges) -> LaneState:
        """New episodes for lanes (batched) that ended; what ended them (final_obs, reward, flags) is kept."""
        fresh = jax.vmap(self.reset_lane, in_axes=(0, None))(ended.key, ranges)
        return fresh.replace(
            final_obs=ended.final_obs,
            reward=ended.reward,
            terminated=ended.terminated,
            truncated=ended.truncated,
            nonfinite=ended.nonfinite,
        )


def _select(mask: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)


def _quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product a * b of (w, x, y, z) quaternions: rotate by b, then by a."""
    return jnp.concatenate([a[:1] * b[:1] - a[1:] @ b[1:], a[0] * b[1:] + b[0] * a[1:] + jnp.cross(a[1:], b[1:])])


def _rotate(quat: jax.Array, v: jax.Array) -> jax.Array:
    """Rotate vector `v` by unit quaternion `quat` (w, x, y, z)."""
    w, u = quat[0], quat[1:]
    return v + 2.0 * jnp.cross(u, jnp.cross(u, v) + w * v)
