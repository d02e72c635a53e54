"""The robot model: invariants, MJX against MuJoCo's C engine, the closed loop, statics, the passive drop."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from c_reference import apexes, place_toe, run_with_controllers, touchdowns, upright_model
from mujoco import mjx

from hopper_mjx.config import PHYSICS_BACKENDS, ConfigError, ControllerConfig, RobotConfig
from hopper_mjx.sim.physics import lane_step, make_physics_step
from hopper_mjx.sim.robot import ALPHA0, build_mj_model, load_robot, lookup_ids, loop_closure_error, rhombus_height

OBJECTS = {
    "body": (mujoco.mjtObj.mjOBJ_BODY, "nbody", 1),  # body 0 is the world
    "joint": (mujoco.mjtObj.mjOBJ_JOINT, "njnt", 0),
    "geom": (mujoco.mjtObj.mjOBJ_GEOM, "ngeom", 0),
    "site": (mujoco.mjtObj.mjOBJ_SITE, "nsite", 0),
    "sensor": (mujoco.mjtObj.mjOBJ_SENSOR, "nsensor", 0),
    "actuator": (mujoco.mjtObj.mjOBJ_ACTUATOR, "nu", 0),
    "equality": (mujoco.mjtObj.mjOBJ_EQUALITY, "neq", 0),
}


def test_everything_is_named(robot):
    model = robot.mj_model
    for kind, (obj, count, first) in OBJECTS.items():
        for i in range(first, getattr(model, count)):
            assert mujoco.mj_id2name(model, obj, i), f"{kind} {i} has no name"


def test_structure_matches_the_paper(robot):
    model, ids = robot.mj_model, robot.ids
    # 4 internal degrees of freedom beyond the rhombus' coupled hinges: four-link, spring, two arms; plus a free base.
    assert model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert model.nu == 3
    toe_mass = model.body_mass[model.geom_bodyid[ids.toe_geom]]
    for arm in (ids.arm1_body, ids.arm2_body):
        assert model.body_subtreemass[arm] >= 19.9 * toe_mass  # paper: each arm ~20x the toe
    for arm in ("arm1", "arm2"):
        lo, hi = model.jnt_range[model.joint(arm).id]
        assert lo == pytest.approx(-math.pi / 2) and hi == pytest.approx(math.pi / 2)
        assert model.jnt_limited[model.joint(arm).id]
        assert model.jnt_solref[model.joint(arm).id][0] <= 2.5 * model.opt.timestep  # a stiff limit
    assert np.allclose(model.jnt_axis[model.joint("arm1").id], [0, 1, 0])
    assert np.allclose(model.jnt_axis[model.joint("arm2").id], [1, 0, 0])
    assert model.jnt_type[model.joint("spring").id] == mujoco.mjtJoint.mjJNT_SLIDE
    assert model.geom_type[ids.toe_geom] == mujoco.mjtGeom.mjGEOM_SPHERE
    assert model.body_mocapid[model.body("ground").id] >= 0
    # Only the toe can touch the ground.
    colliding = {
        mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
        for g in range(model.ngeom)
        if model.geom_contype[g] or model.geom_conaffinity[g]
    }
    assert colliding == {"toe", "ground"}
    assert model.opt.jacobian == mujoco.mjtJacobian.mjJAC_SPARSE and model.opt.solver == mujoco.mjtSolver.mjSOL_CG


def test_fourlink_rests_at_alpha0_and_closes(robot):
    model = robot.mj_model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert data.qpos[robot.ids.fourlink_qpos] == pytest.approx(ALPHA0)
    assert model.qpos_spring[robot.ids.fourlink_qpos] == pytest.approx(ALPHA0)
    top = data.xpos[model.body("link1").id]
    bottom = data.site_xpos[robot.ids.rhombus_bottom_site]
    assert np.linalg.norm(top - bottom) == pytest.approx(rhombus_height(ALPHA0), abs=1e-6)  # the MJCF has 7 digits
    assert loop_closure_error(data, robot.ids) < 1e-6
    # Moving alpha with every coupled hinge following its equality keeps the loop closed.
    for q, coef in (("link3", -2.0), ("shank", 1.0), ("link2", -1.0), ("link4", 2.0)):
        data.qpos[model.jnt_qposadr[model.joint(q).id]] = coef * 0.1
    data.qpos[robot.ids.fourlink_qpos] = ALPHA0 + 0.1
    mujoco.mj_forward(model, data)
    assert loop_closure_error(data, robot.ids) < 1e-6
    assert np.linalg.norm(
        data.xpos[model.body("link1").id] - data.site_xpos[robot.ids.rhombus_bottom_site]
    ) == pytest.approx(rhombus_height(ALPHA0 + 0.1))


def test_config_values_reach_the_model():
    cfg = RobotConfig(
        torso_mass=1.3, arm_mass=0.25, toe_mass=0.012, spring_stiffness=650.0, spring_damping=1.5, friction=0.7
    )
    model = build_mj_model(cfg)
    ids = lookup_ids(model)
    assert model.body_mass[ids.torso_body] == pytest.approx(1.3)
    assert model.body_subtreemass[ids.arm1_body] == pytest.approx(0.25)
    assert model.body_subtreemass[ids.arm2_body] == pytest.approx(0.25)
    assert model.body_mass[model.geom_bodyid[ids.toe_geom]] == pytest.approx(0.012)
    spring = model.joint("spring").id
    assert model.jnt_stiffness[spring] == pytest.approx(650.0)
    assert model.dof_damping[model.jnt_dofadr[spring]] == pytest.approx(1.5)
    assert model.geom_friction[ids.toe_geom][0] == pytest.approx(0.7)


def test_bad_model_inputs_give_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match="no MJCF file"):
        build_mj_model(RobotConfig(xml_path=str(tmp_path / "missing.xml")))
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ConfigError, match="cannot parse"):
        build_mj_model(RobotConfig(xml_path=str(bad)))
    with pytest.raises(ConfigError, match="impl"):
        RobotConfig(impl="cuda")
    with pytest.raises(ConfigError, match="n_substeps"):
        make_physics_step(load_robot(), 0)
    with pytest.raises(ConfigError, match="torso_mass"):
        RobotConfig(torso_mass=-1.0)


def test_static_spring_compression_matches_mg_over_k(tmp_path):
    """Standing still, the spring carries everything above it: d = -m g / k within 10%."""
    model = upright_model(tmp_path)
    data = mujoco.MjData(model)
    place_toe(model, data, 0.0)
    for _ in range(int(20.0 / model.opt.timestep)):  # the light spring damping (zeta ~0.012) settles in ~4 s per e-fold
        mujoco.mj_step(model, data)
    ids = lookup_ids(model)
    foot = model.geom_bodyid[ids.toe_geom]
    carried = model.body_subtreemass[ids.torso_body] - model.body_subtreemass[foot]
    expected = -carried * 9.81 / model.jnt_stiffness[model.joint("spring").id]
    assert data.qpos[ids.spring_qpos] == pytest.approx(expected, rel=0.10)
    assert abs(data.qvel).max() < 1e-3


def test_passive_drop_bounces_then_falls(robot, record_property):
    """Paper Fig. 8: dropped from 22 cm with T1 = T2 = T3 = 0 (here a 1 deg tilt), a few bounces, then it falls."""
    model, ids = robot.mj_model, robot.ids
    data = mujoco.MjData(model)
    place_toe(model, data, 0.22, tilt_deg=1.0, axis_deg=30.0)
    fall_time, phase = None, []
    for step in range(int(5.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
        touch = data.sensordata[ids.sensor_adr["toe_touch"]] > 1.0
        phase.append(int(touch))
        leg_up = data.site_xmat[ids.leg_site].reshape(3, 3)[:, 2]
        if np.degrees(np.arccos(np.clip(leg_up[2], -1, 1))) > 60.0:
            fall_time = (step + 1) * model.opt.timestep
            break
    bounces = int(np.sum(np.diff(np.asarray(phase)) == 1))
    record_property("passive_fall_time_s", fall_time)
    print(f"passive drop: fell at {fall_time} s after {bounces} bounces (paper: 2.6 s)")
    assert fall_time is not None, "the unpowered robot must fall over"
    assert bounces >= 2, "it must bounce before it falls"


def _jax_rollout(step):
    """Lanes of (data, controls) -> their qpos, qvel at every step, with `step` one lane's physics step."""

    @jax.jit
    def rollout(data, ctrls):
        def body(d, ctrl):
            d = step(d.replace(ctrl=ctrl))
            return d, (d.qpos, d.qvel)

        return jax.lax.scan(body, data, ctrls)[1]

    return jax.vmap(rollout)


@pytest.mark.parametrize("physics", [*PHYSICS_BACKENDS, "mjx-cg"])
def test_backends_agree_with_mujoco_c(robot, physics):
    """Same states, same torques: each backend (MJX: float32, its default Newton with 3 iterations, and "mjx-cg",
    CG with the MJCF's 8; MuJoCo C through the jitted step: float32 state between steps) and mj_step (float64,
    CG) over 0.5 s.

    Before the first contact only gravity, springs and the loop equalities act: the two must agree to
    float32 round-off accumulated over 0.2 s (< 0.1 mm). Impacts are sensitive to the state at touchdown,
    so after contact we bound the error: torso within 1 cm and leg joints within 0.05 rad after 0.5 s,
    small against the ~10 cm hop and the 0.6 rad fall limit. (On the C backend the only difference is the
    float32 state between steps: it alone moves the chaotic lane 1 by 9.5 mm.) The arms, slammed into their stiff 90 deg
    limits by random 1 N*m torques, rebound chaotically: within 0.15 rad (seen: up to 0.07).
    """
    model = robot.mj_model
    steps = 250  # 0.5 s at 2 ms
    rng = np.random.default_rng(0)
    starts, controls, first_contact = [], [], []
    for lane in range(4):
        data = mujoco.MjData(model)
        height = 0.22 if lane == 0 else rng.uniform(0.1, 0.25)
        place_toe(model, data, height, tilt_deg=0.0 if lane == 0 else rng.uniform(0, 3), axis_deg=rng.uniform(0, 360))
        if lane:
            data.qvel[:3] = rng.uniform(-0.3, 0.3, 3)
            data.qvel[3:6] = rng.uniform(-0.5, 0.5, 3)
        mujoco.mj_forward(model, data)
        limits = np.array([3.0, 1.0, 1.0]) * (lane > 0)
        held = rng.uniform(-1, 1, (steps // 5, 3)) * limits  # torques held for each 10 ms control period
        controls.append(np.repeat(held, 5, axis=0))
        starts.append(data)
        first_contact.append(int(np.sqrt(2 * height / 9.81) / model.opt.timestep * 0.9))
    c_qpos = []
    for data, ctrl in zip(starts, controls, strict=True):
        copy = mujoco.MjData(model)
        copy.qpos[:], copy.qvel[:] = data.qpos, data.qvel
        trajectory = []
        for u in ctrl:
            copy.ctrl[:] = u
            mujoco.mj_step(model, copy)
            trajectory.append(copy.qpos.copy())
        c_qpos.append(np.asarray(trajectory))
    batch = jax.tree.map(lambda *x: jnp.stack(x), *[mjx.put_data(model, d) for d in starts])
    variants = {"mjx": {}, "mjx-cg": {"mjx_solver": "cg", "mjx_solver_iterations": 8}}
    backend = robot if physics == "mjx" else load_robot(RobotConfig(**variants.get(physics, {"physics": physics})))
    mjx_qpos, _ = _jax_rollout(lane_step(backend))(batch, jnp.asarray(np.stack(controls), jnp.float32))
    mjx_qpos = np.asarray(mjx_qpos)
    for lane in range(4):
        k = first_contact[lane]
        before = np.abs(mjx_qpos[lane, :k, :3] - c_qpos[lane][:k, :3]).max()
        assert before < 1e-4, f"lane {lane}: torso differs by {before} m before contact"
        after_pos = np.abs(mjx_qpos[lane, -1, :3] - c_qpos[lane][-1, :3]).max()
        errors = np.abs(mjx_qpos[lane, -1] - c_qpos[lane][-1])
        arms = errors[[robot.ids.arm1_qpos, robot.ids.arm2_qpos]]
        leg = np.delete(errors, [0, 1, 2, 3, 4, 5, 6, robot.ids.arm1_qpos, robot.ids.arm2_qpos])
        assert after_pos < 0.01, f"lane {lane}: torso differs by {after_pos} m after 0.5 s"
        assert leg.max() < 0.05, f"lane {lane}: leg joints differ by {leg} after 0.5 s"
        assert arms.max() < 0.15, f"lane {lane}: arm joints differ by {arms} rad after 0.5 s"


def test_loop_stays_closed_while_hopping_in_c(tmp_path):
    """The four-link loop-closure error stays below 1 mm over 3 s of powered hopping impacts (C engine)."""
    model = upright_model(tmp_path)
    data = mujoco.MjData(model)
    place_toe(model, data, 0.22)
    record = run_with_controllers(model, data, 3.0, ControllerConfig())
    assert touchdowns(record["phase"]) >= 5
    assert record["closure"].max() < 1e-3


def test_jump_controller_sustains_hopping_and_without_it_hops_decay(tmp_path, record_property):
    """Leg kept upright: with T1 (Eq. 1-3) the apex settles and stays within +-5% over 20 hops near 0.40 m."""
    model = upright_model(tmp_path)
    data = mujoco.MjData(model)
    place_toe(model, data, 0.22)
    record = run_with_controllers(model, data, 18.0, ControllerConfig())
    peaks = flight_apexes(record)
    settled = peaks[10:30]
    record_property("sustained_apex_m", float(settled.mean()))
    print(f"sustained apex {settled.mean():.3f} m, spread {np.ptp(settled) / settled.mean():.2%} over 20 hops")
    assert len(settled) == 20
    assert np.all(np.abs(settled / settled.mean() - 1) < 0.05)
    assert 0.37 < settled.mean() < 0.44
    passive = mujoco.MjData(model)
    place_toe(model, passive, 0.22)
    unpowered = flight_apexes(run_with_controllers(model, passive, 6.0, ControllerConfig(), jump=False))
    assert np.all(np.diff(unpowered) < 0), f"without T1 every hop must be lower than the last: {unpowered}"
    assert unpowered[-1] < unpowered[0] - 0.1 and unpowered[-1] < 0.95 * settled.mean(), (
        f"without T1 the hop dies out: {unpowered}"
    )


def flight_apexes(record: dict) -> np.ndarray:
    """Torso apex heights, one per flight phase."""
    peaks = apexes(np.where(record["phase"] == 0, record["torso_z"], -np.inf))
    return peaks[np.isfinite(peaks)]


@pytest.mark.slow
def test_4096_lanes_do_not_hang():
    """platform.md: dense + Newton deadlocks at >= 2048 lanes on 2 cores; our sparse + CG must not."""
    script = textwrap.dedent(
        """
        import jax, jax.numpy as jnp
        import hopper_mjx
        from mujoco import mjx
        from hopper_mjx.sim.robot import load_robot
        from hopper_mjx.sim.physics import lane_step, make_physics_step
        robot = load_robot()
        n = 4096
        data = jax.vmap(lambda _: mjx.make_data(robot.mjx_model))(jnp.arange(n))
        data = data.replace(qpos=data.qpos.at[:, 2].add(0.05))
        step = make_physics_step(robot, 5)
        zeros = jnp.zeros((n, 3)); quat = jnp.tile(jnp.array([1.0, 0, 0, 0]), (n, 1))
        for _ in range(20):
            data = step(data, zeros, zeros, zeros, quat)
        jax.block_until_ready(data)
        print("ok", int((~jnp.isfinite(data.qpos)).any(axis=1).sum()))
        """
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.split()[-2:] == ["ok", "0"]


def _mirrored_state(data: mujoco.MjData, ids, axis: str) -> tuple[np.ndarray, np.ndarray]:
    """qpos, qvel of the robot mirrored through the world's y-z plane (axis 'x') or x-z plane ('y'): the position's
    component along the axis flips, a rotation keeps its angle about the axis and reverses it about the other
    two (quaternion (w, x, -y, -z) for 'x'), and the arm hinged about the other horizontal axis turns the other way."""
    qpos, qvel = data.qpos.copy(), data.qvel.copy()
    flip = 0 if axis == "x" else 1
    others = [i for i in range(3) if i != flip]
    qpos[flip] *= -1.0
    qvel[flip] *= -1.0
    qpos[[4 + i for i in others]] *= -1.0  # quaternion vector part
    qvel[[3 + i for i in others]] *= -1.0  # body angular velocity
    arm_qpos, arm_dof = (ids.arm1_qpos, ids.arm1_dof) if axis == "x" else (ids.arm2_qpos, ids.arm2_dof)
    qpos[arm_qpos] *= -1.0
    qvel[arm_dof] *= -1.0
    return qpos, qvel


def test_the_mirror_sign_table_matches_mujoco_c():
    """signals.MIRROR_FLIPS against the C engine: the observation of a mirrored state (turned, tilted, moving, the
    arms off centre) is the observation with the table's signs, under both mirrors; and stepping the mirrored state
    under mirrored torques stays the mirror image through flight and a landing under the y mirror (the MJCF is
    symmetric in y), while under the x mirror it parts within a step (the rhombus closes by joint equalities on
    link 3's side), which is why MIRROR_FLIPS calls that one near."""
    from hopper_mjx.sim.signals import OBS_NAMES, mirror_signs, policy_observation, read_signals

    model = build_mj_model(RobotConfig(physics="mujoco-c"))
    ids = lookup_ids(model)
    start = mujoco.MjData(model)
    quat = np.zeros(4)
    mujoco.mju_euler2Quat(quat, np.array([0.05, -0.03, 0.7]), "xyz")
    start.qpos[:7] = [0.1, -0.2, 0.4, *quat]
    start.qvel[:6] = [0.3, -0.2, -0.5, 0.4, -0.6, 0.8]
    start.qpos[[ids.arm1_qpos, ids.arm2_qpos]] = 0.3, -0.2
    start.qvel[[ids.arm1_dof, ids.arm2_dof]] = 1.0, -0.5
    ctrl = np.array([0.0, 0.4, -0.7])  # T1, T2, T3 N*m
    signs = dict(zip("xy", mirror_signs(OBS_NAMES)[1:3], strict=True))
    torque_signs = dict(zip("xy", mirror_signs(("T_1", "T_2", "T_3"))[1:3], strict=True))

    def observe(data: mujoco.MjData) -> np.ndarray:
        mujoco.mj_forward(model, data)
        s = read_signals(ids, data)
        return policy_observation(s, data.ctrl.copy(), np.zeros(3), np.array([1.0, 0, 0, 0]), "heading", "ground")

    for axis in "xy":
        original, mirrored = mujoco.MjData(model), mujoco.MjData(model)
        original.qpos[:], original.qvel[:], original.ctrl[:] = start.qpos, start.qvel, ctrl
        mirrored.qpos[:], mirrored.qvel[:] = _mirrored_state(original, ids, axis)
        mirrored.ctrl[:] = ctrl * torque_signs[axis]
        np.testing.assert_allclose(observe(mirrored), signs[axis] * observe(original), atol=1e-9)
        worst, contacts = [], 0
        for _ in range(150):  # 0.3 s: flight, the landing (~0.2 s) and stance
            mujoco.mj_step(model, original)
            mujoco.mj_step(model, mirrored)
            contacts += original.ncon
            worst.append(np.abs(observe(mirrored) - signs[axis] * observe(original)).max())
        assert contacts > 0, "the episode must include a landing"
        if axis == "y":  # exact in flight; the landing only amplifies float64 rounding (2e-5 by 0.3 s here)
            assert max(worst[:20]) < 1e-12 and max(worst) < 1e-3, f"the y mirror parted: {max(worst):.2e}"
        else:  # 8e-5 rad/s of the rhombus's rate after one step, ~7 after the landing
            assert worst[0] > 1e-5, "the x mirror is exact: MIRROR_FLIPS's note is out of date"
