"""Physics backends: MuJoCo's C engine behind the jitted step equals mj_step, agrees with MJX, and trains."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from c_reference import place_toe
from conftest import ENV_LANES
from mujoco import mjx

from hopper_mjx.config import ConfigError, RobotConfig, replace
from hopper_mjx.env import HopperEnv
from hopper_mjx.sim.c_physics import OUTPUT_FIELDS, CData
from hopper_mjx.sim.physics import lane_step, make_physics_step
from hopper_mjx.sim.robot import load_robot
from hopper_mjx.training import checkpoint, make_train

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def c_robot():
    return load_robot(RobotConfig(physics="mujoco-c"))


def _in_contact(model: mujoco.MjModel) -> mujoco.MjData:
    """A C state mid-stance, tilted and moving, with controls, a push and a moved, tilted ground set."""
    data = mujoco.MjData(model)
    place_toe(model, data, 0.02, tilt_deg=3.0, axis_deg=40.0)
    data.qvel[:3] = [0.2, -0.1, 0.0]
    for _ in range(60):  # fall 2 cm and land
        mujoco.mj_step(model, data)
    assert data.ncon > 0, "the toe must touch the ground"
    data.ctrl[:] = [1.5, -0.3, 0.4]
    data.xfrc_applied[1, :3] = [20.0, -5.0, 0.0]  # N on the torso
    data.mocap_pos[0] = [0.0, 0.0, 0.001]  # ground 1 mm up: still in contact
    data.mocap_quat[0] = [np.cos(0.01), np.sin(0.01), 0.0, 0.0]
    # Round the state to float32, as it is held in JAX, so both sides start from the same numbers.
    data.qpos[:] = data.qpos.astype(np.float32)
    data.qvel[:] = data.qvel.astype(np.float32)
    data.qacc_warmstart[:] = data.qacc_warmstart.astype(np.float32)
    data.time = np.float32(data.time)
    return data


def test_c_step_is_mj_step(c_robot):
    """One step of the C backend from JAX equals mj_step in float64 from the same state (to float32 output):
    controls, applied forces, the mocap ground and the warm start all reach MuJoCo, in the right slots."""
    model, ids = c_robot.mj_model, c_robot.ids
    data = _in_contact(model)
    jax_data = mjx.put_data(model, data)
    expected = mujoco.MjData(model)
    for name in ("qpos", "qvel", "ctrl", "xfrc_applied", "mocap_pos", "mocap_quat", "qacc_warmstart"):
        getattr(expected, name)[:] = getattr(data, name)
    expected.time = data.time
    mujoco.mj_step(model, expected)
    step = jax.jit(lane_step(c_robot))
    out = step(jax_data)
    assert np.allclose(out.qpos, expected.qpos, rtol=1e-6, atol=1e-6)
    assert np.allclose(out.qvel, expected.qvel, rtol=1e-5, atol=1e-5)
    assert np.allclose(out.sensordata, expected.sensordata, rtol=1e-5, atol=1e-4)
    assert float(out.time) == pytest.approx(expected.time, abs=1e-6)
    assert ids.sensor(np.asarray(out.sensordata), "toe_touch", 1)[0] > 1.0, "the step must be in contact"
    # The pushed, controlled step differs from an unforced one: the inputs are not dropped.
    bare = step(jax_data.replace(xfrc_applied=jnp.zeros_like(jax_data.xfrc_applied), ctrl=jnp.zeros(model.nu)))
    assert np.abs(np.asarray(bare.qvel) - np.asarray(out.qvel)).max() > 1e-3
    # Vmapped: each lane of a batch is stepped as if alone (a batch is one callback, one rollout).
    batch = jax.tree.map(lambda x: jnp.stack([x, x]), jax_data)
    batch = batch.replace(ctrl=batch.ctrl.at[1].set(0.0), xfrc_applied=batch.xfrc_applied.at[1].set(0.0))
    both = jax.jit(jax.vmap(lane_step(c_robot)))(batch)
    assert np.array_equal(both.qpos[0], out.qpos) and np.array_equal(both.qpos[1], bare.qpos)
    # What a lane carries on this backend (CData: the fields the C engine reads and writes) steps bit for bit
    # as the whole mjx.Data does.
    slim = step(CData.of(jax_data))
    assert isinstance(slim, CData)
    for name in OUTPUT_FIELDS:
        assert np.array_equal(np.asarray(getattr(slim, name)), np.asarray(getattr(out, name))), name


def test_c_step_carries_the_warm_start_and_flags_diverging_lanes(c_robot):
    """The solver warm start comes back from C (so stepping on equals mj_step stepping on), and a lane that
    MuJoCo resets (its instability check) or rejects comes back NaN for the env to reset and count."""
    model = c_robot.mj_model
    data = _in_contact(model)
    expected = mujoco.MjData(model)
    expected.qpos[:], expected.qvel[:], expected.qacc_warmstart[:] = data.qpos, data.qvel, data.qacc_warmstart
    expected.ctrl[:], expected.xfrc_applied[:] = data.ctrl, data.xfrc_applied
    expected.mocap_pos[:], expected.mocap_quat[:] = data.mocap_pos, data.mocap_quat
    mujoco.mj_step(model, expected)
    step = jax.jit(jax.vmap(lane_step(c_robot)))
    batch = jax.tree.map(lambda x: jnp.stack([x, x]), mjx.put_data(model, data))
    batch = batch.replace(qvel=batch.qvel.at[1].set(1e30))  # lane 1 blows up
    out = step(batch)
    assert np.allclose(out.qacc_warmstart[0], expected.qacc_warmstart, rtol=1e-4, atol=1e-3)
    assert np.all(np.isfinite(out.qpos[0])) and np.all(np.isnan(out.qpos[1])) and np.all(np.isnan(out.qvel[1]))


def test_c_bridges_agree(c_robot):
    """The FFI handler (c_step.cc) and the pure_callback bridge give the same numbers, bit for bit, for a batch of
    lanes in contact, pushed and controlled differently, and both flag a lane that MuJoCo resets; the handler also
    flags one reset at time 0 (the callback's time check cannot tell that one, so lane 4 is not compared)."""
    from hopper_mjx.sim.c_physics import CStep

    model = c_robot.mj_model
    data = mjx.put_data(model, _in_contact(model))
    batch = jax.tree.map(lambda x: jnp.stack([x] * 5), data)
    ctrl = jnp.asarray(np.random.default_rng(0).uniform(-1.0, 1.0, (5, model.nu)), jnp.float32)
    batch = batch.replace(ctrl=ctrl, qvel=batch.qvel.at[3].set(1e30), time=batch.time.at[4].set(0.0))
    batch = batch.replace(qvel=batch.qvel.at[4].set(1e30))  # lane 4 blows up from time 0
    ffi, callback = (jax.jit(jax.vmap(CStep(model, 2, bridge))) for bridge in ("ffi", "callback"))
    a, b = ffi(batch), callback(batch)
    for f in ("time", "qpos", "qvel", "act", "qacc_warmstart", "sensordata"):
        assert np.array_equal(np.asarray(getattr(a, f))[:4], np.asarray(getattr(b, f))[:4], equal_nan=True), f
    assert np.all(np.isfinite(a.qpos[:3])) and np.all(np.isnan(a.qpos[3:])) and np.all(np.isnan(a.qvel[3:]))
    stepped = jax.jit(jax.vmap(lambda d: CStep(model, 1, "ffi")(CStep(model, 1, "ffi")(d))))(batch)
    assert np.array_equal(stepped.qpos[:3], jax.vmap(CStep(model, 2, "ffi"))(a).qpos[:3]), "threads do not matter"


def test_env_backends_agree(baseline_env, baseline_step, c_robot):
    """The same env (baseline controllers) on MJX and on the C engine from the same reset: equal observations
    before the first touchdown (float32 round-off), then both hop on, touchdown for touchdown."""
    c_env = HopperEnv(replace(baseline_env.cfg, robot={"physics": "mujoco-c"}), c_robot)
    c_step = jax.jit(c_env.step)
    key = jax.random.PRNGKey(3)
    a, b = baseline_env.reset(key, ENV_LANES), c_env.reset(key, ENV_LANES)
    assert isinstance(b.lanes.data, CData) and isinstance(a.lanes.data, mjx.Data)
    assert np.array_equal(a.lanes.data.sensordata, b.lanes.data.sensordata), "both reset through MJX's sensors"
    action = jnp.zeros((ENV_LANES, 2))
    first_errors, hops = [], []
    for _ in range(300):  # 3 s
        a, b = baseline_step(a, action), c_step(b, action)
        if int(jnp.max(a.lanes.hops)) == 0:
            first_errors.append(float(jnp.max(jnp.abs(a.obs - b.obs))))
        hops.append((np.asarray(a.lanes.hops), np.asarray(b.lanes.hops)))
    assert len(first_errors) >= 5, "the lanes must fly for some steps before touching down"
    assert max(first_errors) < 1e-3, first_errors
    mjx_hops, c_hops = hops[-1]
    assert np.all(mjx_hops >= 5) and np.all(np.abs(mjx_hops - c_hops) <= 1), (mjx_hops, c_hops)
    assert not bool(jnp.any(b.lanes.steps < 300)), "no lane may fall or reset on the C engine either"


def test_c_physics_step_is_n_substeps_of_mj_step(c_robot):
    """make_physics_step (the benchmarked bare physics) on the C backend: 5 substeps of 3 falling lanes with
    held torques equal 5 mj_steps of each lane in C (float32 state between substeps)."""
    model = c_robot.mj_model
    lanes = [mujoco.MjData(model) for _ in range(3)]
    for i, d in enumerate(lanes):
        place_toe(model, d, 0.01 + 0.01 * i)
        d.qpos[:], d.qvel[:] = d.qpos.astype(np.float32), d.qvel.astype(np.float32)
    batch = jax.tree.map(lambda *x: jnp.stack(x), *[mjx.put_data(model, d) for d in lanes])
    ctrl = jnp.array([[1.0, 0.2, -0.2], [0.0, 0.0, 0.0], [-1.0, 0.5, 0.5]])
    zeros, quat = jnp.zeros((3, 3)), jnp.tile(jnp.array([1.0, 0, 0, 0]), (3, 1))
    out = make_physics_step(c_robot, 5)(batch, ctrl, zeros, zeros, quat)
    for i, d in enumerate(lanes):
        d.ctrl[:] = np.asarray(ctrl[i])
        for _ in range(5):
            mujoco.mj_step(model, d)
            d.qpos[:], d.qvel[:] = d.qpos.astype(np.float32), d.qvel.astype(np.float32)
            d.qacc_warmstart[:] = d.qacc_warmstart.astype(np.float32)
        assert np.allclose(out.qpos[i], d.qpos, atol=1e-6) and np.allclose(out.qvel[i], d.qvel, atol=1e-4)


@pytest.mark.slow  # compiles the C engine's training iteration (~85 s on 2 cores)
def test_training_on_the_c_engine_resumes_exactly(tmp_path):
    """The jitted training iteration with physics='mujoco-c': 3 iterations straight equal 2, a checkpoint
    round trip, and 1 more (the C step is a pure function of the state it is given)."""
    from test_training import tiny_config

    cfg = replace(tiny_config(), robot={"physics": "mujoco-c"})
    trainer = make_train(cfg)
    state = trainer.init(jax.random.PRNGKey(0))
    for _ in range(2):
        state, metrics = trainer.iteration(state)
    checkpoint.save(checkpoint.manager(tmp_path), 2, state)
    straight, _ = trainer.iteration(state)
    restored, step = checkpoint.restore(tmp_path, jax.eval_shape(trainer.init, jax.random.PRNGKey(0)))
    resumed, _ = trainer.iteration(restored)
    assert step == 2
    for (path, x), (_, y) in zip(
        jax.tree_util.tree_flatten_with_path(straight)[0], jax.tree_util.tree_flatten_with_path(resumed)[0], strict=True
    ):
        assert np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True), jax.tree_util.keystr(path)
    assert int(straight.replay.size) == 3 * 8 * 5
    obs = np.asarray(straight.replay.data.obs[: int(straight.replay.size)])
    assert np.all(np.isfinite(obs)) and np.abs(obs).max() > 0.1, "real transitions from the C engine"
    assert np.isfinite(float(metrics["learn/critic_loss"]))


def test_bad_backend_inputs(tmp_path):
    with pytest.raises(ConfigError, match="robot.physics must be one of"):
        RobotConfig(physics="bullet")
    with pytest.raises(ConfigError, match="needs robot.physics='mjx'"):
        RobotConfig(physics="mujoco-c", impl="warp")
    with pytest.raises(ConfigError, match="c_threads"):
        RobotConfig(c_threads=-1)
    with pytest.raises(ConfigError, match="c_bridge must be one of"):
        RobotConfig(c_bridge="ctypes")
    # No compiler: 'auto' warns once and takes the callback, 'ffi' is refused in one line (a fresh build dir).
    script = (
        "import warnings; from hopper_mjx.sim.c_physics import c_step; from hopper_mjx.sim.robot import load_robot\n"
        "from hopper_mjx.config import RobotConfig, ConfigError\n"
        "m = load_robot(RobotConfig(physics='mujoco-c')).mj_model\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always'); print(c_step(m, 1, 'auto').bridge, len(w), 'compiler' in str(w[0].message))\n"
        "try:\n    c_step(m, 1, 'ffi')\nexcept ConfigError as e:\n    print('refused', 'compiler' in str(e))\n"
    )
    no_compiler = {**os.environ, "CXX": "/nonexistent/c++", "XDG_CACHE_HOME": str(tmp_path / "cache")}
    result = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=no_compiler, timeout=300
    )
    assert result.stdout.split() == ["callback", "1", "True", "refused", "True"], result.stderr[-2000:]
    # A build directory that cannot be made (the cache "dir" is a file): the same fallback, saying where.
    (tmp_path / "not_a_dir").write_text("")
    unwritable = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "not_a_dir")}
    result = subprocess.run([sys.executable, "-c", script.replace("'compiler'", "'not_a_dir'")], capture_output=True,
                            text=True, env=unwritable, timeout=300)  # fmt: skip
    assert result.stdout.split() == ["callback", "1", "True", "refused", "True"], result.stderr[-2000:]
    # Two devices: the C engine runs on the host's threads, so the CLI refuses in one line.
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    result = subprocess.run(
        [
            sys.executable,
            str(REPO / "train.py"),
            "--no-progress",
            "--devices",
            "2",
            "--robot.physics",
            "mujoco-c",
            "--run-dir",
            str(tmp_path / "run"),
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=300,
    )
    assert result.returncode == 2, result.stderr[-2000:]
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "--devices 1" in lines[0], result.stderr[-2000:]
    assert not (tmp_path / "run").exists(), "a refused run writes nothing"


@pytest.mark.slow
@pytest.mark.parametrize("physics", ["mjx", "mujoco-c"])
def test_4096_lanes_50_iterations_do_not_hang_or_leak(physics):
    """50 training iterations at 4096 lanes on each backend, in a fresh process with a time limit: it
    finishes, every loss is finite, and resident memory after iteration 10 grows by < 100 MiB to iteration 50."""
    script = f"""
import jax, psutil, math
from hopper_mjx.config import PRESETS, replace
from hopper_mjx.training import make_train
cfg = replace(PRESETS["quick"], robot={{"physics": "{physics}"}}, ddpg={{"n_step": 1}},
              train={{"lanes": 4096, "env_steps_per_iter": 2, "updates_per_iter": 2, "warmup_iters": 0}})
trainer = make_train(cfg)
state = trainer.init(jax.random.PRNGKey(0))
rss, losses, nonfinite = {{}}, [], 0.0
for i in range(1, 51):
    state, metrics = trainer.iteration(state)
    losses.append(float(metrics["learn/critic_loss"]))
    nonfinite += float(metrics["nonfinite"])
    if i in (10, 50):
        rss[i] = psutil.Process().memory_info().rss / 2**20
print("result", rss[10], rss[50], all(math.isfinite(x) for x in losses), nonfinite)
"""
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=1200, cwd=REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    rss10, rss50, finite, nonfinite = result.stdout.split("result")[-1].split()
    print(f"{physics}: RSS {rss10} -> {rss50} MiB, non-finite lanes {nonfinite}")
    assert float(rss50) - float(rss10) < 100, (rss10, rss50)
    assert finite == "True"
    assert float(nonfinite) == 0.0, nonfinite  # counted over all 50 iterations; none may blow up
