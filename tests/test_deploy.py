"""The deploy controller: NumPy and mujoco only, the env's torques on the same states, eval.py's outcomes, and
one-line errors for what does not fit."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

from hopper_mjx.config import MODEL_PATH
from hopper_mjx.deploy import DeployError, HybridController, controller_config
from hopper_mjx.deploy.__main__ import main
from hopper_mjx.deploy.episode import parse_drop, parse_push, parse_tilt
from hopper_mjx.numpy_policy import NumpyPolicy
from hopper_mjx.sim.model import build_mj_model

REPO = Path(__file__).resolve().parent.parent
PAPER = REPO / "policies" / "paper.npz"
SEED = 1_000_000  # eval.py's first seed


@pytest.fixture(scope="module")
def paper():
    policy = NumpyPolicy.load(PAPER)
    return policy, controller_config(policy)


def test_deploy_imports_no_jax():
    code = (
        "import sys; import hopper_mjx.deploy, hopper_mjx.deploy.episode, hopper_mjx.deploy.controller; "
        "bad = [m for m in ('jax', 'flax', 'jaxlib', 'mujoco.mjx') if m in sys.modules]; print(bad); sys.exit(bool(bad))"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr


def _load_env_state(data: mujoco.MjData, lane, ids) -> None:
    """The stock MjData at one env lane's state (what the mujoco-c backend hands MuJoCo), sensors included."""
    for name in ("qpos", "qvel", "act", "qacc_warmstart", "sensordata", "mocap_pos", "mocap_quat"):
        getattr(data, name)[:] = np.asarray(getattr(lane.data, name)[0]).reshape(getattr(data, name).shape)
    data.time = float(lane.data.time[0])


def _to_float32(data: mujoco.MjData) -> None:
    """Round what the mujoco-c backend carries between steps to float32, as it does."""
    for name in ("qpos", "qvel", "act", "qacc_warmstart", "sensordata"):
        field = getattr(data, name)
        field[:] = field.astype(np.float32)
    data.time = float(np.float32(data.time))


@pytest.mark.parametrize("name", ["paper.npz", "beyond.npz"])
def test_torques_equal_the_envs_on_mujoco_c_over_2s(name):
    """Every control step starts from the env's state (float32, as the mujoco-c backend carries it), so the
    comparison sees the controller, not the divergence of two float roundings over a chaotic 2 s. beyond.npz
    brings what paper.npz does not: a mirrored actor and a third output added to the jump PD's thrust."""
    import jax
    import jax.numpy as jnp

    from hopper_mjx.control.disturbances import fixed_schedule
    from hopper_mjx.env import HopperEnv
    from hopper_mjx.evaluation.setup import eval_config

    policy = NumpyPolicy.load(REPO / "policies" / name)
    cfg = controller_config(policy)
    beyond = name == "beyond.npz"  # the case that brings the mirrored actor and the thrust output
    assert (policy.mirrors is not None) == beyond and (cfg.env.thrust_correction > 0) == beyond
    assert cfg.robot.physics == "mujoco-c" and cfg.env.obs_frame == "heading" and cfg.env.toe_height == "ground"
    env = HopperEnv(eval_config("policy", 40.0, cfg))
    state = env.reset(jax.random.PRNGKey(SEED), 1, fixed_schedule(1))
    step = jax.jit(env.step)
    model = build_mj_model(cfg.robot)
    controller = HybridController(model, cfg, policy)
    data = mujoco.MjData(model)
    acts = [controller.ids.fourlink_act, controller.ids.arm1_act, controller.ids.arm2_act]
    errors, obs_errors, phases, hops = [], [], 0, 0
    for _ in range(200):  # 2 s of 10 ms control steps
        _load_env_state(data, state.lanes, controller.ids)
        obs = np.asarray(state.obs[0])
        state = step(state, jnp.asarray(policy(obs)[None]))
        for substep in range(env.n_substeps):
            torques = controller(data)
            if substep == 0:  # the controller observed at the start of the control step, as the env did
                obs_errors.append(np.abs(controller.obs - obs).max())
            data.ctrl[acts] = torques.astype(np.float32)  # the backend's ctrl, state and sensors are float32
            mujoco.mj_step(model, data)
            _to_float32(data)
        errors.append(np.abs(torques - np.asarray(state.lanes.torques[0])).max())
        phases += int(controller.phase == int(state.lanes.phase[0]))
        hops = int(state.lanes.hops[0])
        assert not bool(state.done[0])
    assert hops >= 3 and controller.hops == hops  # it hopped, and both counted the same touchdowns
    assert phases == 200
    print(f"max |T_deploy - T_env| {max(errors):.3g} N*m, max |obs_deploy - obs_env| {max(obs_errors):.3g}")
    assert max(obs_errors) < 5e-4  # Table 1's torques are in it: T1 reaches 72 N*m
    assert max(errors) < 5e-4, f"largest |T_deploy - T_env| {max(errors):.2e} N*m (T1 up to 72 N*m)"


def test_a_policy_for_another_mjcf_or_frame_is_refused_naming_both(paper, tmp_path):
    policy, _ = paper
    other = tmp_path / "hopper.xml"
    other.write_text(MODEL_PATH.read_text() + "<!-- another robot -->\n")
    with pytest.raises(DeployError, match=r"sha256 e875a0b82d43\.\.\..*has [0-9a-f]{12}\.\.\.") as error:
        controller_config(policy, xml_path=other)
    assert "\n" not in str(error.value)
    with pytest.raises(DeployError, match=r"'heading' frame, but this controller observes in 'world'"):
        controller_config(policy, obs_frame="world")
    config = policy.metadata["config"]
    in_stance = {**config, "env": {**config["env"], "stance_correction": 1.0}}  # acted in stance: since removed
    with pytest.raises(DeployError, match=r"env\.stance_correction=1\.0, removed from hopper_mjx after commit e3bbb13"):
        controller_config(dataclasses.replace(policy, metadata={**policy.metadata, "config": in_stance}))


@pytest.mark.parametrize("text", ["25", "25N@0.8", "25@soon", "-5@1", "25@0.8:east", "nan@1"])
def test_a_malformed_push_is_a_one_line_error(text, capsys):
    with pytest.raises(DeployError, match="FORCE@TIME"):
        parse_push(text)
    assert main(["--controller", "baseline", "--headless", f"--push={text}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --push") and "\n" not in err


def test_disturbance_options_parse_to_evals_disturbances():
    push = parse_push("25@0.8:90")
    np.testing.assert_allclose(push.push_force, [0.0, 25.0, 0.0], atol=1e-12)
    assert (push.push_start, push.push_duration) == (0.8, 0.1)
    assert parse_drop("3@13").drop == pytest.approx(0.03) and parse_drop("3@13").drop_hop == 13
    tilt = parse_tilt("3@3:0")
    assert tilt.tilt == pytest.approx(np.radians(3)) and tilt.tilt_hop == 3
    np.testing.assert_allclose(tilt.tilt_axis, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(parse_tilt("3@3").tilt_axis, [0.0, 1.0, 0.0], atol=1e-12)  # about y, as eval's
    for bad in (parse_drop, parse_tilt):
        with pytest.raises(DeployError):
            bad("3@0")
    # eval.py's bounds: a step of up to 20 cm and a tilt of up to 30 deg, no more (nor NaN)
    assert parse_drop("20@3").drop == pytest.approx(0.2) and parse_tilt("30@3").tilt == pytest.approx(np.radians(30))
    for bad, text, limit in ((parse_drop, "21@3", "|CM| <= 20"), (parse_drop, "nan@3", "|CM| <= 20"),
                             (parse_tilt, "31@3", "|DEG| <= 30"), (parse_tilt, "nan@3", "|DEG| <= 30")):  # fmt: skip
        with pytest.raises(DeployError, match=limit.replace("|", r"\|")):
            bad(text)


def test_without_a_display_the_viewer_says_to_add_headless(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    assert main(["--controller", "baseline", "--seconds", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "add --headless" in err and "\n" not in err


def test_headless_run_writes_the_measures(tmp_path, capsys):
    out = tmp_path / "run.json"
    argv = ["--controller", "baseline", "--headless", "--seconds", "3", "--seed", str(SEED), "--json", str(out)]
    assert main(argv + ["--push", "25@1.0:0"]) == 0
    result = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == result
    assert set(result) >= {"survived", "hops", "apex_m", "fall_time_s", "distance_m", "realtime_factor"}
    assert result["survived"] and result["fall_time_s"] is None and result["hops"] >= 4
    assert 0.3 < result["apex_m"] < 0.5 and result["controller_us_per_step"] > 0


DEPLOY_ARGS = {  # eval.py's paper scenarios as the deploy CLI's options
    "flat": [],
    "push25": ["--push", "25@0.8:0"],
    "drop3": ["--drop", "3@3", "--drop", "3@13"],
    "tilt3": ["--tilt", "3@3:90"],
}


@pytest.mark.slow
@pytest.mark.parametrize("scenario", list(DEPLOY_ARGS))
def test_stock_mujoco_outcomes_are_evals_seed_for_seed(scenario, paper, capsys):
    """16 seeds of 40 s: the same survival, and hops within 1, as eval.py (the mujoco-c backend) on each seed."""
    from hopper_mjx.evaluation.runner import Evaluator
    from hopper_mjx.evaluation.scenarios import SCENARIOS
    from hopper_mjx.evaluation.setup import eval_config

    policy, cfg = paper
    seeds = 16
    result, _ = Evaluator(eval_config("policy", 40.0, cfg), seeds, policy).run(SCENARIOS[scenario], SEED)
    lanes = result["per_lane"]
    rows = []
    for i, seed in enumerate(lanes["seed"]):
        assert main(["--policy", str(PAPER), "--headless", "--seed", str(seed), *DEPLOY_ARGS[scenario]]) == 0
        deploy = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        rows.append((seed, not lanes["fell"][i], lanes["hops"][i], deploy["survived"], deploy["hops"]))
    with capsys.disabled():
        print(f"\n{scenario}: (seed, eval survived, eval hops, deploy survived, deploy hops)", *rows, sep="\n  ")
    assert all(r[1] == r[3] for r in rows), "survival differs"
    assert all(abs(r[2] - r[4]) <= 1 for r in rows), "hops differ by more than 1"


@pytest.mark.parametrize("controller", ["policy", "baseline"])
def test_the_traced_step_is_the_laws_on_python_floats_and_on_numpy(controller, paper):
    """The controller's traced, straight-line step (arrays.scalar_jit) against the laws themselves, on every
    physics step of a pushed 1.5 s run: equal bit for bit to them run on Python floats (arrays.ScalarMath),
    and to float64 rounding to them run on NumPy arrays (FastNumpy, as before the tracing); the same for the
    observation and the episode's fall test."""
    from hopper_mjx.arrays import Vec, lane_view
    from hopper_mjx.control.torques import hybrid_torques
    from hopper_mjx.deploy.episode import Robot
    from hopper_mjx.deploy.start import initial_state
    from hopper_mjx.sim.signals import has_fallen, policy_observation, read_signals

    policy = paper[0] if controller == "policy" else None
    cfg = paper[1] if controller == "policy" else controller_config(None, "baseline")
    model = build_mj_model(cfg.robot)
    robot = Robot(model, HybridController(model, cfg, policy), *initial_state(cfg, SEED, 1.5))
    robot.push(parse_push("30@0.4:60"))
    c, ecfg, touchdowns, worst = robot.controller, cfg.env, 0, 0.0
    while robot.physics_steps < 750:
        data, phase, torques_before = robot.data, c.phase, c._torques
        copy = SimpleNamespace(qpos=data.qpos.copy(), qvel=data.qvel.copy(), sensordata=data.sensordata.copy())
        s, s_numpy = read_signals(c.ids, lane_view(data)), read_signals(c.ids, copy)  # NumPy arrays, as before
        pose = [data.mocap_pos[c.ids.ground_mocap].tolist(), data.mocap_quat[c.ids.ground_mocap].tolist()]
        robot.step()  # the controller's step (its action is then the one it held over this step)
        expected = hybrid_torques(cfg, s, phase, Vec(c.action), c.thrust)
        on_numpy = hybrid_torques(cfg, s_numpy, np.int32(phase), np.array(c.action), c.thrust)
        assert (c.phase, c.touchdown, c.liftoff) == expected[:3] == tuple(map(int, on_numpy[:3]))
        assert c.torques.tolist() == list(expected[3])
        worst = max(worst, float(np.abs(c.torques - on_numpy[3]).max()))
        if (robot.physics_steps - 1) % c.n_substeps == 0:
            obs = policy_observation(s, Vec(torques_before), *map(Vec, pose), ecfg.obs_frame, ecfg.toe_height)
            assert c.obs.tolist() == np.array(obs, np.float32).tolist()
            fell = has_fallen(s_numpy, *map(np.array, pose), ecfg.max_leg_tilt, ecfg.min_torso_height)
            assert robot._fallen(*(a.tolist() for a in vars(copy).values()), *pose) == (bool(fell),)
        touchdowns += c.touchdown
    assert touchdowns >= 2 and not robot.fell
    assert worst < 1e-9, f"largest |T_traced - T_numpy| {worst:.2e} N*m"
