"""The batched environment: observations, resets, non-finite lanes, disturbances, retracing, sustained hopping."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import BASELINE_TRACES, ENV_LANES
from mujoco import mjx

from hopper_mjx.config import Config, ConfigError, DisturbanceConfig, EnvConfig, RobotConfig, replace
from hopper_mjx.control import FLIGHT
from hopper_mjx.control import disturbances as dist
from hopper_mjx.env import HopperEnv
from hopper_mjx.sim.robot import load_robot
from hopper_mjx.sim.signals import OBS_DIM, OBS_NAMES, observation, read_signals

ZERO_ACTION = jnp.zeros((ENV_LANES, 2))


def rollout(step, state, steps: int, record=lambda s: None):
    """Run `steps` control steps with the shared compiled step; return the last state and the records."""
    records = []
    for _ in range(steps):
        state = step(state, ZERO_ACTION)
        records.append(jax.device_get(record(state)))
    return state, records


@pytest.fixture(scope="module")
def fresh_data(baseline_env):
    """The env's fresh-state builder (MJX forward) jitted once: op by op it costs ~50 s of dispatch on 2 cores."""
    return jax.jit(baseline_env._fresh_data)


def test_observation_names_and_meaning(baseline_env, fresh_data):
    """Table 1, spot-checked against MuJoCo's C data for the same tilted, moving state."""
    robot = baseline_env.robot
    model, ids = robot.mj_model, robot.ids
    assert len(OBS_NAMES) == OBS_DIM == 24
    qpos = np.array(model.qpos0)
    qpos[:3] = [0.1, -0.2, 0.5]
    half = np.deg2rad(12.0) / 2
    axis = np.array([0.6, 0.8, 0.0])
    qpos[3:7] = [np.cos(half), *(np.sin(half) * axis)]
    qpos[ids.arm1_qpos], qpos[ids.arm2_qpos] = 0.3, -0.4
    qpos[ids.fourlink_qpos] = 0.7
    qpos[ids.spring_qpos] = -0.03
    qvel = np.zeros(model.nv)
    qvel[:6] = [0.5, -0.3, -1.0, 0.4, -0.6, 0.2]
    qvel[ids.spring_dof] = 0.25
    data = fresh_data(jnp.asarray(qpos), jnp.asarray(qvel), jnp.zeros(3), jnp.array([1.0, 0, 0, 0]))
    torques = jnp.array([1.5, -0.25, 0.5])
    obs = np.asarray(observation(read_signals(ids, data), torques))
    c = mujoco.MjData(model)
    c.qpos[:], c.qvel[:] = qpos, qvel
    mujoco.mj_forward(model, c)
    o = dict(zip(OBS_NAMES, obs, strict=True))
    assert np.all(np.isfinite(obs))
    assert np.allclose(obs[0:3], c.sensordata[ids.sensor_adr["torso_linvel"] :][:3], atol=1e-5)
    velocity = np.zeros(6)
    mujoco.mj_objectVelocity(model, c, mujoco.mjtObj.mjOBJ_SITE, ids.toe_site, velocity, 0)
    assert np.allclose(obs[3:6], velocity[3:], atol=1e-4)
    assert o["P_t_z"] == pytest.approx(c.site_xpos[ids.toe_site][2], abs=1e-5)
    leg_up = c.site_xmat[ids.leg_site].reshape(3, 3)[:, 2]
    assert o["A_l_x"] == pytest.approx(np.arctan2(-leg_up[1], leg_up[2]), abs=1e-5)
    assert o["A_l_y"] == pytest.approx(np.arctan2(leg_up[0], leg_up[2]), abs=1e-5)
    assert abs(o["A_l_x"]) > 0.05 and abs(o["A_l_y"]) > 0.05  # a 12 deg tilt shows on both axes
    assert o["A_4l"] == pytest.approx(0.7) and o["P_s"] == pytest.approx(-0.03) and o["V_s"] == pytest.approx(0.25)
    assert o["A_a1"] == pytest.approx(0.3) and o["A_a2"] == pytest.approx(-0.4)
    arm1_rod = c.site_xmat[ids.arm1_site].reshape(3, 3)[:, 0]
    assert o["A_a1_y"] == pytest.approx(np.arctan2(-arm1_rod[2], np.linalg.norm(arm1_rod[:2])), abs=1e-5)
    arm2_rod = c.site_xmat[ids.arm2_site].reshape(3, 3)[:, 1]
    assert o["A_a2_x"] == pytest.approx(np.arctan2(arm2_rod[2], np.linalg.norm(arm2_rod[:2])), abs=1e-5)
    assert o["W_b_z"] == pytest.approx(c.sensordata[ids.sensor_adr["torso_angvel"] + 2], abs=1e-5)
    assert [o["T_1"], o["T_2"], o["T_3"]] == pytest.approx([1.5, -0.25, 0.5])
    assert o["F_n"] == 0.0  # in the air


def test_heading_frame_signals_do_not_see_a_turn_about_z(baseline_env, fresh_data):
    """The same tilted, moving, arms-swung state, and that state turned by 100 deg about world z: in the torso's
    heading frame every signal reads the same (and the arms' elevations do in any frame)."""
    ids, model = baseline_env.robot.ids, baseline_env.robot.mj_model
    qpos, qvel = np.array(model.qpos0), np.zeros(model.nv)
    qpos[:3], qpos[3:7] = [0.0, 0.0, 0.5], [np.cos(0.1), np.sin(0.1) * 0.6, np.sin(0.1) * 0.8, 0.0]
    qpos[ids.arm1_qpos], qpos[ids.arm2_qpos] = 0.3, -0.4
    qvel[:6] = [0.5, -0.3, -1.0, 0.4, -0.6, 0.2]  # world linear, torso-frame angular velocity
    turn = 100.0 * np.pi / 180
    turned_qpos, turned_qvel = qpos.copy(), qvel.copy()
    mujoco.mju_mulQuat(turned_qpos[3:7], np.array([np.cos(turn / 2), 0, 0, np.sin(turn / 2)]), qpos[3:7])
    rz = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    turned_qvel[:2] = rz @ qvel[:2]
    ground = (jnp.zeros(3), jnp.array([1.0, 0, 0, 0]))
    signals = [
        read_signals(ids, fresh_data(jnp.asarray(p, jnp.float32), jnp.asarray(v, jnp.float32), *ground))
        for p, v in ((qpos, qvel), (turned_qpos, turned_qvel))
    ]
    straight, turned = (s.in_heading_frame() for s in signals)
    assert float(turned.yaw - straight.yaw) == pytest.approx(turn, abs=1e-5)
    for name in ("body_velocity", "toe_velocity", "leg_angles", "leg_rates", "arm_world_angles", "arm_world_rates"):
        np.testing.assert_allclose(getattr(turned, name), getattr(straight, name), atol=2e-5, err_msg=name)
    assert np.abs(np.asarray(signals[1].leg_angles - signals[0].leg_angles)).max() > 0.05  # world axes do see it
    np.testing.assert_allclose(signals[1].arm_world_angles, signals[0].arm_world_angles, atol=2e-5)


def test_same_seed_same_trajectory_and_resets_are_randomized(baseline_env, baseline_step):
    a = baseline_env.reset(jax.random.PRNGKey(3), ENV_LANES)
    b = baseline_env.reset(jax.random.PRNGKey(3), ENV_LANES)
    heights = np.asarray(a.lanes.data.qpos[:, 2])
    assert len(np.unique(heights)) == ENV_LANES, "each lane must start from its own random state"
    a, _ = rollout(baseline_step, a, 30)
    b, _ = rollout(baseline_step, b, 30)
    assert np.array_equal(np.asarray(a.obs), np.asarray(b.obs))
    c = baseline_env.reset(jax.random.PRNGKey(4), ENV_LANES)
    assert not np.allclose(np.asarray(c.lanes.data.qpos[:, 2]), heights)


def test_non_finite_lane_is_reset_and_counted(baseline_env, baseline_step):
    state = baseline_env.reset(jax.random.PRNGKey(5), ENV_LANES)
    state, _ = rollout(baseline_step, state, 5)
    clean = baseline_step(state, ZERO_ACTION)
    poisoned = state.replace(
        lanes=state.lanes.replace(data=state.lanes.data.replace(qvel=state.lanes.data.qvel.at[1].set(jnp.nan)))
    )
    after = baseline_step(poisoned, ZERO_ACTION)
    assert float(after.metrics["nonfinite"]) == 1.0
    assert bool(after.terminated[1]) and int(after.lanes.steps[1]) == 0  # ended and reset for real
    assert np.all(np.isfinite(np.asarray(after.obs))) and np.all(np.isfinite(np.asarray(after.lanes.data.qpos)))
    others = np.array([0, 2, 3])
    assert np.array_equal(np.asarray(after.obs)[others], np.asarray(clean.obs)[others])
    assert np.array_equal(np.asarray(after.lanes.data.qpos)[others], np.asarray(clean.lanes.data.qpos)[others])


def test_baseline_sustains_hopping_and_counts_hops(baseline_env, baseline_step, record_property):
    """The full 3D robot with the jump PD and the classical flight controller: ~2 hops/s at a steady ~0.40 m apex."""
    state = baseline_env.reset(jax.random.PRNGKey(6), ENV_LANES)
    ids = baseline_env.robot.ids

    def record(s):
        d = s.lanes.data
        closure = jnp.linalg.norm(d.site_xpos[:, ids.link4_end_site] - d.site_xpos[:, ids.rhombus_bottom_site], axis=-1)
        return d.qpos[:, 2], s.lanes.phase, s.lanes.hops, s.done, closure

    state, records = rollout(baseline_step, state, 1200, record)  # 12 s
    z, phase, hops, done, closure = (np.stack(x) for x in zip(*records, strict=True))
    assert not done.any(), "the baseline must keep every lane up for 12 s"
    assert np.all(hops[-1] >= 22), f"hops in 12 s: {hops[-1]}"
    assert closure.max() < 1e-3, f"loop closure error {closure.max()} m in MJX"
    for lane in range(ENV_LANES):
        zl = np.where(phase[:, lane] == 0, z[:, lane], -np.inf)
        peaks = zl[1:-1][(zl[1:-1] >= zl[:-2]) & (zl[1:-1] > zl[2:])]
        peaks = peaks[np.isfinite(peaks)][12:]  # after the first ~12 hops, as the higher first bounces settle
        assert len(peaks) >= 10
        assert np.all(np.abs(peaks / peaks.mean() - 1) < 0.05), peaks
        assert 0.37 < peaks.mean() < 0.44
    record_property("baseline_apex_m", float(peaks.mean()))


def test_push_changes_momentum_by_force_times_duration(baseline_env, baseline_step):
    """A 20 N x 0.1 s push in flight adds 2 N*s of horizontal momentum (within 2%)."""
    schedule = dist.fixed_schedule(
        ENV_LANES, push_force=20.0, push_direction_deg=60.0, push_start=0.02, push_duration=0.1
    )
    state = baseline_env.reset(jax.random.PRNGKey(7), ENV_LANES, schedule=schedule)
    model = baseline_env.robot.mj_model

    def momentum(s, lane):
        c = mjx.get_data(model, jax.tree.map(lambda x: x[lane], s.lanes.data))
        mujoco.mj_forward(model, c)
        mujoco.mj_subtreeVel(model, c)
        torso = baseline_env.robot.ids.torso_body
        return model.body_subtreemass[torso] * c.subtree_linvel[torso][:2]

    before = [momentum(state, i) for i in range(ENV_LANES)]
    state, _ = rollout(baseline_step, state, 13)  # 0.13 s, all in the air (drop from >= 0.18 m)
    assert np.all(np.asarray(state.lanes.hops) == 0)
    expected = 20.0 * 0.1 * np.array([np.cos(np.pi / 3), np.sin(np.pi / 3)])
    for lane in range(ENV_LANES):
        change = momentum(state, lane) - before[lane]
        assert np.linalg.norm(change - expected) < 0.02 * np.linalg.norm(expected), change


def test_toe_height_is_read_above_the_lanes_own_ground(baseline_env, fresh_data):
    """env.toe_height='ground': P_t_z is the toe's height above this lane's ground plane (the same number as
    'world' on the flat ground at z = 0; 3 cm more on a ground 3 cm lower; on a 4 deg tilt about y, the
    distance along the plane's normal), and no other observation changes."""
    model, ids = baseline_env.robot.mj_model, baseline_env.robot.ids
    by_height = {
        frame: HopperEnv(replace(Config(), env={"toe_height": frame}), baseline_env.robot)
        for frame in ("world", "ground")
    }
    qpos, qvel = np.array(model.qpos0), np.zeros(model.nv)
    qpos[:3] = [0.05, -0.02, 0.5]
    tilt = np.deg2rad(4.0)
    grounds = {
        "flat": (jnp.zeros(3), jnp.array([1.0, 0, 0, 0])),
        "lower": (jnp.array([0.0, 0.0, -0.03]), jnp.array([1.0, 0, 0, 0])),
        "tilted": (jnp.zeros(3), jnp.array([np.cos(tilt / 2), 0.0, np.sin(tilt / 2), 0.0])),
    }
    z = OBS_NAMES.index("P_t_z")
    for name, ground in grounds.items():
        data = fresh_data(jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32), *ground)
        s = read_signals(ids, data)
        world, above = (np.asarray(env._observe(s, jnp.zeros(3), *ground)) for env in by_height.values())
        toe = np.asarray(s.toe_position)
        expected = {
            "flat": toe[2],
            "lower": toe[2] + 0.03,
            "tilted": toe[0] * np.sin(tilt) + toe[2] * np.cos(tilt),  # normal (sin, 0, cos) through the origin
        }[name]
        assert world[z] == pytest.approx(toe[2], abs=1e-6), name
        assert above[z] == pytest.approx(expected, abs=1e-5), name
        np.testing.assert_array_equal(np.delete(above, z), np.delete(world, z), err_msg=name)


def test_ground_moves_at_each_lanes_hop_only(baseline_env, baseline_step):
    hop_of_lane = np.array([2, 3, 0, 5])  # lane 2 has no drop
    one = dist.fixed_schedule(ENV_LANES, drop=0.03, drop_hop=2)
    schedule = one.replace(
        drop_hop=jnp.asarray(hop_of_lane, jnp.int32),
        drop=jnp.asarray(np.where(hop_of_lane > 0, 0.03, 0.0), jnp.float32),
    )
    state = baseline_env.reset(jax.random.PRNGKey(8), ENV_LANES, schedule=schedule)
    state, records = rollout(
        baseline_step, state, 300, lambda s: (s.lanes.ground_pos[:, 2], s.lanes.hops, s.lanes.phase)
    )
    ground, hops, phase = (np.stack(x) for x in zip(*records, strict=True))
    for lane, k in enumerate(hop_of_lane):
        if k == 0:
            assert np.all(ground[:, lane] == 0.0)
            continue
        assert np.all(ground[hops[:, lane] < k - 1, lane] == 0.0), "moved before the flight that leads to hop k"
        assert np.all(ground[hops[:, lane] >= k, lane] == pytest.approx(-0.03)), (
            "touchdown k must meet the lowered ground"
        )
        changed = np.argmax(ground[:, lane] != 0.0)
        assert hops[changed, lane] == k - 1 and phase[changed, lane] == 0, (
            "the ground changes in the flight before hop k"
        )


def test_changing_disturbance_ranges_does_not_retrace(baseline_env, baseline_step):
    """Ranges are data of the compiled step: new ranges reuse the executable already in the jit cache."""
    state = baseline_env.reset(jax.random.PRNGKey(9), ENV_LANES)
    state = baseline_step(baseline_step(state, ZERO_ACTION), ZERO_ACTION)
    traced = len(BASELINE_TRACES)
    wider = dist.ranges_from_config(
        DisturbanceConfig(push_prob=1.0, push_force_min=5.0, push_force_max=30.0, tilt_prob=0.5, tilt_max_deg=4.0)
    )
    state = baseline_step(state.replace(ranges=wider), ZERO_ACTION)
    state = baseline_step(state, ZERO_ACTION)
    assert len(BASELINE_TRACES) == traced


def test_bad_env_inputs(baseline_env, baseline_step):
    state = baseline_env.reset(jax.random.PRNGKey(10), ENV_LANES)
    with pytest.raises(ValueError, match=r"action must have shape \(4, 2\)"):
        baseline_env.step(state, jnp.zeros((ENV_LANES, 3)))
    with pytest.raises(ConfigError, match="push_force_min/max"):
        DisturbanceConfig(push_force_min=30.0, push_force_max=20.0)
    with pytest.raises(ConfigError, match="push_duration"):
        DisturbanceConfig(push_duration=-0.1)
    with pytest.raises(ConfigError, match="hops count from 1"):
        DisturbanceConfig(drop_hop_min=0)
    with pytest.raises(ConfigError, match="hops count from 1"):
        dist.fixed_schedule(2, drop=0.03, drop_hop=-1)
    with pytest.raises(ConfigError, match="lanes"):
        baseline_env.reset(jax.random.PRNGKey(0), 0)
    with pytest.raises(ConfigError, match="control_dt"):
        _ = Config(env=EnvConfig(control_dt=0.003)).n_substeps
    with pytest.raises(ConfigError, match=r"fourlink_torque_limit = 500.0 N\*m exceeds the MJCF motor's ctrlrange"):
        HopperEnv(replace(Config(), controller={"fourlink_torque_limit": 500.0}), baseline_env.robot)
    with pytest.raises(ConfigError, match=r"arm_torque_limit = 2.0 N\*m exceeds .* \(\+-1 N\*m\)"):
        HopperEnv(replace(Config(), controller={"arm_torque_limit": 2.0}), baseline_env.robot)


def test_the_env_refuses_mjx_warp_with_a_clear_error() -> None:
    """mujoco 4.1's make_data for warp needs the MjModel and an all-lanes contact buffer: not built yet."""
    with pytest.raises(ConfigError, match="HopperEnv does not run MJX-Warp yet"):
        HopperEnv(replace(Config(), robot={"impl": "warp"}))


@pytest.mark.slow  # compiles both reset paths (~220 s cold, on 2 cores shared with a training run)
def test_resetting_only_the_ended_lanes_equals_one_pass_over_all_lanes() -> None:
    """env.reset_chunk: when at most that many lanes end, only they are reset, else all in one pass; either
    way the lanes equal those of the one pass over every lane (each lane resets from its own key; floats to
    XLA's rounding at another batch size). Two poisoned lanes end alone at step 2 and at their time limit at
    step 6 (the few path); the other ten end together at steps 4 and 8 (the every-lane path)."""
    robot = load_robot(RobotConfig(physics="mujoco-c"))
    lanes, steps, chunk = 12, 9, 5
    envs = {
        c: HopperEnv(replace(Config(), robot={"physics": "mujoco-c"}, env={"episode_s": 0.04, "reset_chunk": c}), robot)
        for c in (0, chunk)
    }
    actions = jax.random.uniform(jax.random.PRNGKey(0), (steps, lanes, 2), minval=-1.0, maxval=1.0)
    finals, ended = {}, {}
    for c, env in envs.items():
        state = env.reset(jax.random.PRNGKey(1), lanes)
        step = jax.jit(env.step)
        ended[c] = []
        for i, action in enumerate(actions):
            if i == 1:
                data = state.lanes.data
                state = state.replace(
                    lanes=state.lanes.replace(data=data.replace(qvel=data.qvel.at[jnp.array([3, 7])].set(jnp.nan)))
                )
            state = step(state, action)
            ended[c].append(np.flatnonzero(np.asarray(state.done)).tolist())
        finals[c] = jax.device_get(state.lanes)
    others = [lane for lane in range(lanes) if lane not in (3, 7)]
    assert ended[chunk] == ended[0] == [[], [3, 7], [], others, [], [3, 7], [], others, []]
    for a, b in zip(jax.tree.leaves(finals[0]), jax.tree.leaves(finals[chunk]), strict=True):
        if np.issubdtype(a.dtype, np.floating):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
        else:
            np.testing.assert_array_equal(a, b)
    assert np.all(finals[chunk].steps[others] == 1) and np.all(finals[chunk].steps[[3, 7]] == 3)


def test_thrust_correction_adds_the_third_action_to_the_jump_pd_in_every_phase(baseline_env):
    """env.thrust_correction: T1 = saturate(Eq. 1-3 + thrust) in flight and stance, the arms as without it; the
    action is three wide, and a two-wide one is refused (a lane would read a clamped index)."""
    cfg = replace(baseline_env.cfg, env={"flight_controller": "policy"})
    plain = HopperEnv(cfg, baseline_env.robot)
    thrust = HopperEnv(replace(cfg, env={"thrust_correction": 36.0}), baseline_env.robot)
    assert (plain.action_dim, thrust.action_dim) == (2, 3)
    lane = jax.tree.map(lambda x: x[0], baseline_env.reset(jax.random.PRNGKey(3), ENV_LANES).lanes)
    s = read_signals(plain.robot.ids, lane.data)
    arms = jnp.array([0.5, -0.25])  # N*m
    limit = cfg.controller.fourlink_torque_limit
    for phase in (FLIGHT, FLIGHT + 1, FLIGHT + 2):
        _, _, _, alone = plain.hybrid_torques(s, jnp.int32(phase), arms)
        for added in (9.0, -80.0):  # N*m; -80 saturates T1 at the four-link limit
            _, _, _, both = thrust.hybrid_torques(s, jnp.int32(phase), arms, jnp.float32(added))
            np.testing.assert_allclose(both[0], np.clip(alone[0] + added, -limit, limit), rtol=1e-6)
            np.testing.assert_array_equal(both[1:], alone[1:])
    state = thrust.reset(jax.random.PRNGKey(3), 2)
    with pytest.raises(ValueError, match=r"\(2, 3\)"):
        thrust.step(state, jnp.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        thrust.step_lane(jax.tree.map(lambda x: x[0], state.lanes), jnp.zeros(2))
    for bad in (-1.0, 73.0, float("nan")):  # 73 N*m: above the four-link limit (72)
        with pytest.raises(ConfigError, match="thrust_correction"):
            replace(cfg, env={"thrust_correction": bad})


def _axis_quat(axis: str, angle: float) -> np.ndarray:
    """(w, x, y, z) of a turn by `angle` rad about world x or y."""
    unit = {"x": [1.0, 0.0, 0.0], "y": [0.0, 1.0, 0.0]}[axis]
    return np.array([np.cos(angle / 2), *(np.sin(angle / 2) * np.asarray(unit))])


def test_falls_end_the_episode_at_the_limits_over_any_ground(baseline_env, baseline_step, fresh_data):
    """A leg tilted just past env.max_leg_tilt (about x or y), or a torso just below env.min_torso_height above its
    lane's ground (a lowered one, a steep tilted one, where world z says otherwise), terminates that lane after one
    step and counts as a fall; just inside either limit (by 0.01 rad, 5 mm), nothing ends."""
    model, ids, ecfg = baseline_env.robot.mj_model, baseline_env.robot.ids, baseline_env.cfg.env
    limit, low = ecfg.max_leg_tilt, ecfg.min_torso_height
    flat = (np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))

    def steep(axis: str, tilt: float, torso: np.ndarray, height: float) -> tuple:
        """A ground turned 95 deg from the leg (only the toe collides: it stays in the air), placed so the torso is
        `height` above it along its normal, and so far along it that the torso is high above the plane's point."""
        quat = _axis_quat(axis, tilt - np.deg2rad(95.0))
        normal = np.asarray(dist.height_above_ground(jnp.eye(3), jnp.zeros(3), jnp.asarray(quat)))  # R e_z
        uphill = np.array([0.0, 0.0, 1.0]) - normal[2] * normal
        uphill /= np.linalg.norm(uphill)
        return torso - height * normal - 0.5 * uphill, quat

    def lanes(cases: list) -> tuple:
        state = baseline_env.reset(jax.random.PRNGKey(12), ENV_LANES, schedule=dist.fixed_schedule(ENV_LANES))
        datas, heights, tilts = [], [], []
        for axis, tilt, torso_z, ground in cases:
            qpos = np.array(model.qpos0)
            qpos[:3], qpos[3:7] = [0.0, 0.0, torso_z], _axis_quat(axis, tilt)
            ground = ground(qpos[:3]) if callable(ground) else ground
            pos, quat = (jnp.asarray(g, jnp.float32) for g in ground)
            data = fresh_data(jnp.asarray(qpos, jnp.float32), jnp.zeros(model.nv), pos, quat)
            s = read_signals(ids, data)
            datas.append((data, pos, quat))
            heights.append(float(dist.height_above_ground(s.body_position, pos, quat)))
            tilts.append(np.asarray(s.leg_angles))
            assert float(dist.height_above_ground(s.toe_position, pos, quat)) > 0.05  # the toe in the air
        data, pos, quat = (jax.tree.map(lambda *x: jnp.stack(x), *column) for column in zip(*datas, strict=True))
        return state.replace(lanes=state.lanes.replace(data=data, ground_pos=pos, ground_quat=quat)), heights, tilts

    lowered = (np.array([0.0, 0.0, -0.4]), flat[1])
    tilted = (np.zeros(3), _axis_quat("x", np.deg2rad(5.0)))
    legs, _, leg_tilts = lanes(
        [
            ("x", limit + 0.01, 0.6, flat),
            ("y", -(limit + 0.01), 0.6, tilted),
            ("x", limit - 0.01, 0.6, flat),
            ("y", -(limit - 0.01), 0.6, lowered),
        ]
    )
    np.testing.assert_allclose(
        np.max(np.abs(leg_tilts), axis=1), [limit + 0.01, limit + 0.01, limit - 0.01, limit - 0.01], atol=1e-4
    )
    torsos, heights, _ = lanes(
        [
            ("x", 0.0, 0.1, lowered),  # world z 0.1 m, 0.5 m above its ground
            ("x", 0.5, 0.6, lambda torso: steep("x", 0.5, torso, low - 0.005)),
            ("x", 0.5, 0.6, lambda torso: steep("x", 0.5, torso, low + 0.005)),
            ("y", -0.5, 0.6, lambda torso: steep("y", -0.5, torso, low - 0.005)),
        ]
    )
    np.testing.assert_allclose(heights, [0.5, low - 0.005, low + 0.005, low - 0.005], atol=1e-4)
    a, b = (baseline_step(state, ZERO_ACTION) for state in (legs, torsos))
    for after, fell in ((a, [True, True, False, False]), (b, [False, True, False, True])):
        np.testing.assert_array_equal(np.asarray(after.terminated), fell)
        assert not np.asarray(after.truncated).any() and float(after.metrics["nonfinite"]) == 0.0
        assert float(after.metrics["falls"]) == sum(fell)
        np.testing.assert_array_equal(np.asarray(after.lanes.steps), np.where(fell, 0, 1))  # the fallen ones reset
    ended = np.abs(np.asarray(a.lanes.final_obs)[:, [OBS_NAMES.index("A_l_x"), OBS_NAMES.index("A_l_y")]]).max(1)
    assert np.all(ended[:2] > limit) and np.all(ended[2:] < limit)  # still on their side of the limit after the step


def test_the_whole_reward_of_a_step_by_hand(baseline_env, baseline_step):
    """env.step_reward for one hand-set state: Eq. 6's r = 60 t [sum of terms] Ts with t = steps x control_dt
    ('paper', 'paper_fixed'), env.alive_bonus added to the alive term (0 or 1), 'steady' the plain sum at any t;
    and the default reward of a real step is its terms of the state the step ended in."""
    lane = jax.tree.map(lambda x: x[0], baseline_env.reset(jax.random.PRNGKey(3), ENV_LANES).lanes)
    s = read_signals(baseline_env.robot.ids, lane.data).replace(
        leg_angles=jnp.array([0.05, -0.3]),
        arm_joint_angles=jnp.array([0.3, -0.2]),
        arm_world_angles=jnp.array([0.1, 0.2]),
        body_velocity=jnp.array([0.3, -0.4, 2.0]),
        yaw_rate=jnp.float32(-0.5),
    )
    torques, force = jnp.array([2.0, 0.5, -0.4]), jnp.float32(10.0)  # N*m (T1, T2, T3), mean toe force N
    weight = baseline_env.body_weight

    def reward(variant: str, bonus: float, steps: int) -> float:
        env = HopperEnv(replace(baseline_env.cfg, env={"reward": variant, "alive_bonus": bonus}), baseline_env.robot)
        return float(env.step_reward(s, torques, jnp.int32(FLIGHT), force, jnp.int32(steps))[0])

    legs_arms = (0.6 - 0.05) + (0.6 - 0.3) - 0.3 - 0.2  # Eq. 6's leg and arm joint terms
    paper = legs_arms + 0.3 * 10.0 + (0.35 - 5 * 0.5) + (0.35 - 5 * 0.4) + 8 * (0.1 + 0.2)  # Fn in N, +8|level|
    fixed = legs_arms + 0.3 * 10.0 / weight + (0.35 - 5 * 0.5) + (0.35 - 5 * 0.4) - 8 * (0.1 + 0.2)
    dt = baseline_env.cfg.env.control_dt
    for steps in (1, 250):
        t = steps * dt  # s into the episode at the step's end
        assert reward("paper", 0.0, steps) == pytest.approx(60 * t * paper * dt, rel=1e-5)
        assert reward("paper_fixed", 0.0, steps) == pytest.approx(60 * t * fixed * dt, rel=1e-5)
        assert reward("paper", 0.5, steps) == pytest.approx(60 * t * (paper + 0.5) * dt, rel=1e-5)
    steady = -0.15 * 0.5**2 - 0.15 - 0.1 * 0.5**2 - 0.1 * (0.2 / 0.6) ** 2 - 0.025 * (0.5 + 0.4) - 0.2 - 0.05 * 0.25
    for steps in (1, 250):
        assert reward("steady", 0.0, steps) == pytest.approx(1.0 + steady, rel=1e-5)
        assert reward("steady", 0.5, steps) == pytest.approx(1.5 + steady, rel=1e-5)
    # one real step of the default ('balance') env, in the air: its reward is the terms of where it ended
    state = baseline_env.reset(jax.random.PRNGKey(13), ENV_LANES)
    after = baseline_step(state, ZERO_ACTION)
    assert not np.asarray(after.done).any() and baseline_env.cfg.env.reward == "balance"

    def angles(data):  # Signals is no pytree (the laws serve NumPy too): vmap what the reward reads of it
        s = read_signals(baseline_env.robot.ids, data)
        return s.leg_angles, s.arm_joint_angles

    leg, arm = (np.abs(np.asarray(a)) for a in jax.vmap(angles)(after.lanes.data))
    used = np.abs(np.asarray(after.lanes.torques)[:, 1:]) / baseline_env.cfg.controller.arm_torque_limit
    by_hand = 1.0 - 0.2 * np.minimum(leg / 0.6, 1).sum(1) - 0.1 * np.minimum(arm / (np.pi / 2), 1).sum(1)
    by_hand -= 0.1 * np.minimum(used, 1).sum(1)
    np.testing.assert_allclose(np.asarray(after.reward), by_hand, rtol=1e-5)
    assert np.all(by_hand < 1.0)  # the terms charged something


def test_resetting_only_the_ended_lanes_equals_the_full_reset_fast(baseline_env):
    """env.reset_chunk (on by default) without a physics step: with a chunk of 2 of 4 lanes, one or two ended lanes
    take the reset of only those, three the pass over all lanes; every time the ended lanes are what a full reset
    draws from their own keys (the shared reset's lanes, for keys made to be its), keeping what ended them, and
    the others are untouched. (The slow test runs it through real steps and the time limit.)"""
    env = HopperEnv(replace(baseline_env.cfg, env={"reset_chunk": 2}), baseline_env.robot)
    key = jax.random.PRNGKey(14)
    fresh = jax.device_get(baseline_env.reset(key, ENV_LANES).lanes)  # reset_lane of each of split(key, lanes)
    state = baseline_env.reset(jax.random.PRNGKey(15), ENV_LANES)
    ended = state.lanes.replace(
        key=jax.random.split(key, ENV_LANES),
        steps=jnp.arange(5, 5 + ENV_LANES, dtype=jnp.int32),
        final_obs=state.lanes.final_obs + 1.0,
        reward=jnp.arange(ENV_LANES, dtype=jnp.float32),
        terminated=jnp.array([True, False, True, False]),
        truncated=jnp.array([False, True, False, True]),
    )
    reset_done = jax.jit(lambda lanes, done: env._reset_done(lanes, done, state.ranges))
    kept = ("final_obs", "reward", "terminated", "truncated", "nonfinite")  # what ended the lane stays readable
    before = jax.device_get(ended)
    for done in ([False, True, False, False], [True, False, False, True], [True, True, True, False]):
        after = jax.device_get(reset_done(ended, jnp.asarray(done)))
        expected = fresh.replace(**{name: getattr(before, name) for name in kept})
        expected = jax.tree.map(
            lambda f, b, d=done: np.where(np.reshape(d, (-1,) + (1,) * (f.ndim - 1)), f, b), expected, before
        )
        for (path, a), (_, b) in zip(
            jax.tree_util.tree_flatten_with_path(after)[0],
            jax.tree_util.tree_flatten_with_path(expected)[0],
            strict=True,
        ):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg=f"{done} {jax.tree_util.keystr(path)}")
        np.testing.assert_array_equal(after.steps, np.where(done, 0, before.steps))
