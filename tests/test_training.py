"""The hopper training loop, train.py, exact-resume checkpoints, and the NumPy policy export."""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from hopper_mjx import evaluation
from hopper_mjx.config import MODEL_PATH, PRESETS, Config, ConfigError, replace
from hopper_mjx.numpy_policy import NumpyPolicy, PolicyFileError
from hopper_mjx.training import checkpoint, make_train, selection
from hopper_mjx.training.run import MetricsLog
from hopper_mjx.versions import installed_versions

REPO = Path(__file__).resolve().parent.parent
# Episodes of 0.05 s: every iteration of 5 steps ends all lanes by truncation.
TINY = [
    "--train.lanes", "8",
    "--train.env-steps-per-iter", "5",
    "--train.updates-per-iter", "3",
    "--train.warmup-iters", "1",
    "--train.log-every", "1",
    "--train.checkpoint-every", "1",
    "--ddpg.batch-size", "16",
    "--ddpg.buffer-size", "2000",
    "--ddpg.actor-hidden", "32,32",
    "--ddpg.critic-hidden", "32,32",
    "--env.episode-s", "0.05",
    "--train.eval-every", "0",  # the quick preset validates on 32 seeds x 40 s: not in a unit test
    "--train.stop-at-survival", "0",  # tests that validate run all their iterations unless they ask
    "--devices", "1",  # one program, as tiny_config() compiles it in this process (tests/test_parallel.py splits)
]  # fmt: skip


def tiny_config() -> Config:
    return replace(
        PRESETS["quick"],
        train={
            "lanes": 8,
            "env_steps_per_iter": 5,
            "updates_per_iter": 3,
            "warmup_iters": 1,
            "log_every": 1,
            "checkpoint_every": 1,
            "eval_every": 0,
            "stop_at_survival": 0.0,
        },
        ddpg={"batch_size": 16, "buffer_size": 2000, "actor_hidden": (32, 32), "critic_hidden": (32, 32)},
        env={"episode_s": 0.05},
    )  # train.py's default preset with TINY on one device: these tests reuse the CLI run's compiled iteration


def train_cli(*args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(REPO / "train.py"), "--no-progress", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
    )


@pytest.fixture(scope="module")
def straight_run(tmp_path_factory):
    """python train.py (quick preset, tiny overrides) for 3 iterations, a checkpoint after each."""
    run_dir = tmp_path_factory.mktemp("straight")
    result = train_cli("--run-dir", str(run_dir), "--train.iterations", "3", *TINY)
    assert result.returncode == 0, result.stderr[-3000:]
    return run_dir


def restored(run_dir: Path, step: int | None = None):
    _, state, step = checkpoint.restore_run(run_dir, step)
    return state, step


def test_train_cli_writes_checkpoints_logs_and_policy(straight_run):
    assert sorted(p.name for p in (straight_run / "checkpoints").iterdir()) == ["1", "2", "3"]
    rows = (straight_run / "metrics.csv").read_text().strip().splitlines()
    assert len(rows) == 4 and rows[0].startswith("iteration,env_steps")
    assert any((straight_run / "tensorboard").iterdir())
    policy = NumpyPolicy.load(straight_run / "policy.npz")
    assert policy.obs_dim == 24 and policy.action_dim == 2
    assert "train.py" in policy.metadata["command"] and policy.metadata["iterations"] == 3


def test_resume_in_a_fresh_process_continues_exactly(straight_run, tmp_path):
    """3 iterations straight == the same run stopped before its third checkpoint (its metrics.csv a row ahead,
    as after a kill), restored in a new process for 1 more iteration."""
    resumed = tmp_path / "resumed"
    shutil.copytree(straight_run, resumed)
    shutil.rmtree(resumed / "checkpoints" / "3")
    # The run's own command again with --resume added (a job script's habit): its flags repeat their stored
    # values, TINY's --devices 1 included (how to run, not what to learn: not saved with a run)
    second = train_cli("--run-dir", str(resumed), "--train.iterations", "3", *TINY, "--resume")
    assert second.returncode == 0, second.stderr[-3000:]
    a, _ = restored(straight_run, 3)
    b, _ = restored(resumed, 3)
    assert int(a.iteration) == int(b.iteration) == 3
    for (path, x), (_, y) in zip(
        jax.tree_util.tree_flatten_with_path(a)[0], jax.tree_util.tree_flatten_with_path(b)[0], strict=True
    ):
        assert np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True), jax.tree_util.keystr(path)
    assert int(a.replay.size) == 3 * 8 * 5
    rows = list(csv.DictReader((resumed / "metrics.csv").open()))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]
    assert float(rows[2]["wall_s"]) > float(rows[1]["wall_s"])  # the wall-clock goes on, it does not restart


def test_resume_drops_the_log_rows_after_its_checkpoint(tmp_path):
    """A run killed after logging past its last checkpoint: resuming keeps the rows up to the checkpoint only
    and hands back their wall-clock, so metrics.csv has each iteration once, in order."""
    (tmp_path / "metrics.csv").write_text("iteration,env_steps,wall_s\n10,100,5.0\n20,200,9.5\n30,300,14.0\n")
    log = MetricsLog(tmp_path)
    assert log.truncate_after(20) == 9.5
    log.write({"iteration": 30, "env_steps": 300, "wall_s": 16.0})
    log.close()
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    assert [(r["iteration"], r["wall_s"]) for r in rows] == [("10", "5.0"), ("20", "9.5"), ("30", "16.0")]


def test_help_lists_every_config_flag() -> None:
    """--help renders every field's docstring (a '%' in one once crashed argparse's help formatting)."""
    result = train_cli("--help", timeout=120)
    assert result.returncode == 0, result.stderr
    for section in dataclasses.fields(Config):
        for f in dataclasses.fields(getattr(Config(), section.name)):
            assert f"--{section.name}.{f.name.replace('_', '-')}" in result.stdout, f.name
    assert "~14% of a mujoco-c step" in result.stdout  # the '%' of env.reset_chunk's docstring


def test_bad_command_lines_fail_in_one_line(tmp_path):
    for args, expected in (
        (["--no-such-flag", "1"], "unrecognized arguments"),
        (["--train.lanes", "many"], "expects a int"),
        (["--train.lanes", "0"], "train.lanes must be >= 1"),
        (["--env.reward", "nice"], "env.reward must be"),
        (["--resume", "--run-dir", str(tmp_path / "nothing")], "not a hopper_mjx run directory"),
        (["--devices", "0"], "--devices must be >= 1"),
        (["--devices", "3"], "train.lanes 128 must be a multiple of the 3 devices"),  # 3 CPU devices made for it
        (["--ddpg.actor-lr", "nan"], "ddpg.actor_lr must be a finite number, got nan"),
        (["--env.episode-s", "inf"], "env.episode_s must be a finite number, got inf"),
        (["--env.episode-s=-5"], "env.episode_s must be > 0, got -5.0"),
        (["--env.reset-chunk=-1"], "env.reset_chunk must be >= 0"),
        (["--disturbances.push-force-max=-1"], "disturbances.push_force_max must be >= 0"),
        (["--disturbances.tilt-max-deg", "nan"], "disturbances.tilt_max_deg must be a finite number"),
        (["--controller.landing-kp=-inf"], "controller.landing_kp must be a finite number"),
        (["--train.lanes", "100000000"], "GiB free"),
        (["--ddpg.critic-atoms", "100000"], "100000 critic atoms would need"),
        (["--ddpg.n-step", "30"], "ddpg.n_step 30 must be <= train.env_steps_per_iter 20"),
    ):
        run_dir = tmp_path / "run"
        result = train_cli("--run-dir", str(run_dir), *args, timeout=120)
        assert result.returncode == 2, (args, result.stderr)
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and expected in lines[0], (args, result.stderr)
        assert not run_dir.exists(), args  # refused before anything was written


def test_missing_and_corrupt_checkpoints_give_clear_errors(straight_run, tmp_path):
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoints"):
        checkpoint.restore(tmp_path, None)
    broken = tmp_path / "broken"
    subprocess.run(["cp", "-r", str(straight_run), str(broken)], check=True)
    for f in (broken / "checkpoints" / "3").rglob("*"):
        if f.is_file() and f.stat().st_size > 0:
            f.write_bytes(b"\x00garbage")
    with pytest.raises(checkpoint.CheckpointError, match="corrupt or incompatible"):
        restored(broken, 3)
    state, step = restored(broken, 2)  # older steps are untouched
    assert step == 2 and int(state.iteration) == 2


def test_a_policy_loads_from_a_checkpoint_whose_env_state_changed(straight_run, tmp_path):
    """A policy needs only the learner: a checkpoint whose environment part no longer fits the config (here its
    lane count edited, as when a later version adds env state) still gives its learner, leaf for leaf."""
    moved = tmp_path / "moved"
    shutil.copytree(straight_run, moved)
    stored = json.loads((moved / checkpoint.CONFIG_FILE).read_text())
    stored["config"]["train"]["lanes"] = 16
    (moved / checkpoint.CONFIG_FILE).write_text(json.dumps(stored))
    with pytest.raises(checkpoint.CheckpointError, match="corrupt or incompatible"):
        restored(moved, 3)
    _, learner, step = checkpoint.restore_learner(moved, 3)
    state, _ = restored(straight_run, 3)
    assert step == 3
    for got, want in zip(jax.tree.leaves(learner), jax.tree.leaves(state.ddpg), strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    with pytest.raises(checkpoint.CheckpointError, match=r"no checkpoint step 7 .*saved: 1, 2, 3"):
        checkpoint.restore_learner(moved, 7)


def test_selection_refuses_bad_input_in_one_line(straight_run, tmp_path, capsys):
    """No checkpoints, an unsaved step, a bad --steps list, a sweep scenario: a clear error, nothing written."""
    cases = [
        ([str(tmp_path)], 1, "no checkpoints"),
        ([str(straight_run), "--steps", "9"], 1, "no checkpoint step 9"),
        ([str(straight_run), "--steps", "1,x"], 2, "--steps expects comma-separated integers"),
        ([str(straight_run), "--scenario", "push_sweep"], 1, "train.eval_scenario must be one of"),
        ([str(straight_run), "--scenario", "flat,push_sweep"], 1, "train.eval_scenario must be one of"),
        ([str(straight_run), "--scenario", "flat,flat"], 1, "scenarios must be distinct"),
    ]
    for argv, code, message in cases:
        assert selection.main(argv) == code
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, err
    assert not list(straight_run.glob("selection_*.json"))


def test_killed_while_saving_leaves_the_previous_checkpoint(tmp_path):
    """SIGKILL during a (large, slow) save: the half-written step is ignored, the previous one restores."""
    script = textwrap.dedent(
        f"""
        import sys, jax
        from hopper_mjx.training import checkpoint
        from hopper_mjx.config import Config, replace
        from hopper_mjx.training import make_train
        cfg = replace(Config(), train={{"lanes": 8}}, ddpg={{"buffer_size": 3_000_000}})
        # a state of the right structure, all zeros: the save's size is the point, not its values (no env compile)
        abstract = jax.eval_shape(make_train(cfg).init, jax.random.PRNGKey(0))
        state = jax.tree.map(lambda a: jax.numpy.zeros(a.shape, a.dtype), abstract)
        checkpoint.save_config({str(tmp_path)!r}, cfg, "test")
        mngr = checkpoint.manager({str(tmp_path)!r})
        checkpoint.save(mngr, 1, state)
        print("saved 1", flush=True)
        checkpoint.save(mngr, 2, state.replace(iteration=state.iteration + 1))
        print("saved 2", flush=True)
        """
    )
    process = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, cwd=REPO)
    assert process.stdout.readline().strip() == "saved 1"
    deadline = time.time() + 120
    while time.time() < deadline and not any(
        "2" in p.name and "tmp" in p.name for p in (tmp_path / "checkpoints").iterdir()
    ):
        time.sleep(0.01)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    state, step = restored(tmp_path)
    assert step == 1 and int(state.iteration) == 0


def test_iteration_is_traced_once_and_collects_real_transitions(tmp_path):
    """Five iterations, one trace; a state saved and restored (what --resume does) runs the same program."""
    cfg = tiny_config()
    trainer = make_train(cfg)
    state = trainer.init(jax.random.PRNGKey(1))
    state, _ = trainer.iteration(state)  # compiles
    traces = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, _duration, **_: traces.append(event) if "trace" in event or "compile" in event else None
    )
    for _ in range(4):
        state, metrics = trainer.iteration(state)
    jax.block_until_ready(state)
    assert traces == [], f"the iteration retraced: {traces}"
    assert int(state.iteration) == 5 and int(state.env_steps) == 5 * 8 * 5
    assert int(state.replay.size) == 5 * 8 * 5
    assert np.isfinite(float(metrics["learn/critic_loss"]))
    data = state.replay.data
    assert np.all(np.isfinite(np.asarray(data.obs))) and np.asarray(data.terminated).max() <= 1.0
    checkpoint.save(checkpoint.manager(tmp_path), 5, state)
    state, _ = checkpoint.restore(tmp_path, jax.eval_shape(trainer.init, jax.random.PRNGKey(1)))
    traces.clear()
    state, _ = trainer.iteration(state)
    jax.block_until_ready(state)
    assert traces == [], f"the restored state compiled the iteration again: {traces}"


def test_numpy_policy_matches_the_flax_actor(straight_run, tmp_path):
    state, _ = restored(straight_run)
    cfg = checkpoint.load_config(straight_run)
    trainer = make_train(cfg)
    obs = jax.random.normal(jax.random.PRNGKey(2), (64, 24)) * 2.0
    flax_actions = np.asarray(trainer.ddpg.act(state.ddpg, obs))
    path = checkpoint.export_policy(state.ddpg.actor_params, state.ddpg.normalizer, cfg, tmp_path / "p.npz", "test")
    policy = NumpyPolicy.load(path)
    assert np.abs(policy(np.asarray(obs)) - flax_actions).max() < 1e-5
    assert np.abs(policy(np.asarray(obs[0])) - flax_actions[0]).max() < 1e-5
    assert cfg.ddpg.mirror_actor and policy.mirrors is not None  # the quick preset's actor, mirrored in the file too
    obs_signs, action_signs = policy.mirrors
    np.testing.assert_allclose(
        policy(np.asarray(obs) * obs_signs[2]), policy(np.asarray(obs)) * action_signs[2], atol=1e-6
    )
    arrays = dict(np.load(path, allow_pickle=False))
    for broken in ({"mirror_action": arrays["mirror_action"][:, :1]}, {"mirror_obs": 2.0 * arrays["mirror_obs"]}):
        np.savez(tmp_path / "broken.npz", **(arrays | broken))
        with pytest.raises(PolicyFileError, match="mirror"):
            NumpyPolicy.load(tmp_path / "broken.npz")
    with pytest.raises(ValueError, match=r"observation must have shape \(24,\)"):
        policy(np.zeros(23))
    np.load(path, allow_pickle=False)  # nothing in the file needs pickle
    hostile = tmp_path / "pickled.npz"
    np.savez(hostile, kernel_0=np.array([object()], dtype=object))
    with pytest.raises(PolicyFileError):
        NumpyPolicy.load(hostile)
    wrong = tmp_path / "wrong.npz"
    arrays = dict(np.load(path, allow_pickle=False))
    arrays["kernel_1"] = arrays["kernel_1"][:-1]
    np.savez(wrong, **arrays)
    with pytest.raises(PolicyFileError, match="layer 1"):
        NumpyPolicy.load(wrong)
    with pytest.raises(PolicyFileError, match="no policy file"):
        NumpyPolicy.load(tmp_path / "absent.npz")


def test_policy_names_its_model_and_eval_notes_another(straight_run, tmp_path):
    """The exported policy carries the MJCF's sha256 and the engine's versions; eval notes a change in either."""
    policy = NumpyPolicy.load(straight_run / "policy.npz")
    assert policy.metadata["model_sha256"] == hashlib.sha256(MODEL_PATH.read_bytes()).hexdigest()
    assert policy.metadata["engine_versions"] == installed_versions()
    notes: list[str] = []
    evaluation.config_from_policy(policy, log=notes.append)
    assert not notes, notes  # the same model on the same engine: nothing to say
    policy.metadata["engine_versions"] = {"mujoco": "4.0.1", "mujoco-mjx": "3.17.0"}
    evaluation.config_from_policy(policy, log=notes.append)
    assert len(notes) == 1 and "learned on mujoco 4.0.1, mujoco-mjx 3.17.0" in notes[0], notes
    notes.clear()
    policy.metadata["engine_versions"] = installed_versions()
    long_torso = MODEL_PATH.read_text().replace(
        'size="0.05 0.05 0.05" mass="12.0"', 'size="0.10 0.05 0.05" mass="12.0"'
    )
    assert long_torso != MODEL_PATH.read_text()
    other = tmp_path / "long_torso.xml"
    other.write_text(long_torso)
    policy.metadata["config"]["robot"]["xml_path"] = str(other)
    cfg = evaluation.config_from_policy(policy, log=notes.append)
    assert cfg.robot.xml_path == str(other)
    assert any("is not the one the policy was trained on" in note for note in notes)


@pytest.fixture(scope="module")
def tiny_trainer():
    """make_train(tiny_config()) traced once for the tests that only init and iterate it."""
    return make_train(tiny_config())


def test_resets_draw_every_start_the_config_allows(tiny_trainer):
    """Over 256 lanes of fresh starts (the quick preset's ranges): the toe's drop height, the torso's tilt, the
    horizontal speed, the heading and both arm angles lie within their env config ranges and reach across them
    (every eighth of each range holds some), and nothing else moves."""
    env, ecfg = tiny_trainer.env, tiny_trainer.cfg.env
    model, ids = env.robot.mj_model, env.robot.ids
    lanes = jax.device_get([tiny_trainer.init(jax.random.PRNGKey(100 + i)).env.lanes for i in range(32)])
    qpos = np.concatenate([x.data.qpos for x in lanes])
    qvel = np.concatenate([x.data.qvel for x in lanes])
    toe_z = np.concatenate([x.data.site_xpos[:, ids.toe_site, 2] for x in lanes])
    assert np.all(np.concatenate([x.ground_pos for x in lanes]) == 0.0)  # on the flat ground at z = 0
    w, x, y, z = qpos[:, 3:7].T
    drawn = {
        "drop height (m)": (toe_z - model.geom_size[ids.toe_geom][0], ecfg.drop_height_min, ecfg.drop_height_max),
        "tilt (deg)": (np.degrees(np.arccos(np.clip(1 - 2 * (x**2 + y**2), -1, 1))), 0.0, ecfg.init_tilt_deg),
        "speed (m/s)": (np.linalg.norm(qvel[:, :3], axis=1), 0.0, ecfg.init_speed),
        "yaw (deg)": (np.degrees(2 * np.arctan2(z, w)), -ecfg.init_yaw_deg, ecfg.init_yaw_deg),  # q = yaw x tilt
        "arm 1 (deg)": (np.degrees(qpos[:, ids.arm1_qpos]), -ecfg.init_arm_deg, ecfg.init_arm_deg),
        "arm 2 (deg)": (np.degrees(qpos[:, ids.arm2_qpos]), -ecfg.init_arm_deg, ecfg.init_arm_deg),
    }
    assert len(toe_z) == 256 and ecfg.init_yaw_deg == 180.0 and ecfg.init_arm_deg == 30.0  # ranges worth testing
    for name, (values, lo, hi) in drawn.items():
        tol = 1e-4 * max(1.0, hi - lo)
        assert values.min() >= lo - tol and values.max() <= hi + tol, (name, values.min(), values.max())
        counts, _ = np.histogram(values, bins=8, range=(lo, hi))
        assert counts.min() > 0, (name, counts)
    assert np.all(qvel[:, 2] == 0.0) and np.all(qvel[:, 3:] == 0.0)  # horizontal speed only, nothing turning
    others = [i for i in range(7, model.nq) if i not in (ids.arm1_qpos, ids.arm2_qpos)]  # the leg's joints
    np.testing.assert_allclose(qpos[:, others], np.broadcast_to(model.qpos0[others], (256, len(others))), atol=1e-7)


def test_truncation_bootstraps_and_termination_does_not(tiny_trainer):
    """One iteration of make_train's own program (the tiny run's: ddpg.n_step 5 over K = 5 steps, 5-step episodes)
    with lane 1 poisoned (non-finite at step 0) and lane 2 spun to fall. Every stored action is
    clip(actor(obs) + OU noise) of its step, each lane's noise zeroed after its episode ends; the poisoned step is
    left out of the replay; a window sums up to 5 steps and stops at its lane's episode end or the chunk's; the fall
    is stored with terminated = 1, the time-outs with terminated = 0 and their real final observation (bootstrap);
    the last step's reward and next observation are the ones the env returned."""
    cfg = tiny_config()
    k, lanes, poisoned, falling = cfg.train.env_steps_per_iter, cfg.train.lanes, 1, 2
    trainer = tiny_trainer
    state = trainer.init(jax.random.PRNGKey(3))
    data = state.env.lanes.data
    qvel = data.qvel.at[poisoned].set(jax.numpy.nan).at[falling, 3].set(25.0)  # rad/s about the torso's x
    state = state.replace(env=state.env.replace(lanes=state.env.lanes.replace(data=data.replace(qvel=qvel))))
    before = jax.device_get(state)  # the iteration donates its input's buffers
    after, metrics = trainer.iteration(state)
    replay, end = jax.device_get(after.replay), jax.device_get(after.env.lanes)
    kept = [(t, lane) for t in range(k) for lane in range(lanes) if (t, lane) != (0, poisoned)]
    assert int(replay.size) == len(kept) == k * lanes - 1  # the non-finite step never reaches the replay
    stored = {
        f: {tl: np.asarray(getattr(replay.data, f))[i] for i, tl in enumerate(kept)}
        for f in ("obs", "action", "reward", "next_obs", "terminated", "steps")
    }
    steps = {tl: int(s) for tl, s in stored["steps"].items()}
    fall = steps[(0, falling)] - 1  # the step the spun lane fell in
    assert 0 < fall < k - 1 and stored["terminated"][(0, falling)] == 1.0
    assert float(metrics["falls"]) == 1.0 and float(metrics["nonfinite"]) == 1.0
    for (t, lane), n in steps.items():
        ends = fall if lane == falling and t <= fall else k - 1  # its episode's end, or the chunk's
        assert n == ends - t + 1, (t, lane)
        assert stored["terminated"][(t, lane)] == (1.0 if ends == fall and lane == falling else 0.0), (t, lane)
        if ends == k - 1 and lane not in (poisoned, falling):  # a time-out at the chunk's last step
            np.testing.assert_array_equal(stored["next_obs"][(t, lane)], end.final_obs[lane])
    assert float(metrics["episodes"]) == lanes  # 6 time-outs at the last step, the fall, the non-finite lane
    assert not np.allclose(end.final_obs, end.obs)  # the next episodes began: next_obs is the end, not the reset
    for lane in range(lanes):
        np.testing.assert_array_equal(stored["reward"][(k - 1, lane)], end.reward[lane])  # the env's last reward
        if lane != poisoned:
            np.testing.assert_array_equal(stored["obs"][(0, lane)], before.env.obs[lane])
    assert not np.allclose(stored["obs"][(fall + 1, falling)], stored["next_obs"][(fall, falling)])  # a new episode
    # the 5-step sums: each window's reward less gamma x the next window's is its own step's reward, and those
    # add up to the returns of the episodes that ended, as the env itself summed them
    reward, gamma = stored["reward"], cfg.ddpg.gamma
    one_step = {
        (t, lane): reward[(t, lane)] - (gamma * reward[(t + 1, lane)] if n > 1 else 0.0)
        for (t, lane), n in steps.items()
    }
    ended = [tl for tl in one_step if tl[1] not in (poisoned, falling) or (tl[1] == falling and tl[0] <= fall)]
    assert float(metrics["episode_return"]) == pytest.approx(sum(one_step[tl] for tl in ended), rel=1e-4, abs=1e-4)
    # the noise: the iteration's key split as make_train splits it, one OU draw per step, zeroed where done
    dcfg = cfg.ddpg
    key = jax.random.split(before.key, 3)[1]
    ou, done_at = np.zeros((lanes, 2), np.float32), {poisoned: 0, falling: fall}
    for t in range(k):
        key, k_noise = jax.random.split(key)
        eps = np.asarray(jax.random.normal(k_noise, (lanes, 2)))
        ou = ou + dcfg.noise_theta * (0.0 - ou) + float(before.noise.sigma) * eps
        here = [lane for lane in range(lanes) if (t, lane) in stored["obs"]]
        mu = np.asarray(trainer.ddpg.act(before.ddpg, np.stack([stored["obs"][(t, lane)] for lane in here])))
        for lane, m in zip(here, mu, strict=True):
            np.testing.assert_allclose(stored["action"][(t, lane)], np.clip(m + ou[lane], -1, 1), atol=1e-5)
        ended = np.array([done_at.get(lane, k - 1) == t for lane in range(lanes)])
        ou = np.where(ended[:, None], 0.0, ou)
    end_noise = np.asarray(after.noise.ou)
    np.testing.assert_allclose(end_noise, ou, atol=1e-6)
    assert np.abs(end_noise[[poisoned, falling]]).min() > 0 and np.all(end_noise[[0, 3, 4, 5, 6, 7]] == 0)


@pytest.mark.slow  # a training run with its validation rollout (~310 s cold, on 2 cores shared with a training run)
def test_validation_during_training_exports_the_best_policy(tmp_path):
    """--train.eval-every: validation columns in metrics.csv at those iterations, policy.npz is the best validated
    (its metadata says when and how well), policy_last.npz the last; train.stop_at_survival ends the run at the
    first validation that reaches it; a bad validation scenario is refused."""
    run_dir = tmp_path / "validated"
    validate = ["--train.eval-every", "1", "--train.eval-seeds", "2", "--train.eval-duration-s", "0.5"]
    result = train_cli("--run-dir", str(run_dir), "--train.iterations", "2", *TINY, *validate)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "best validation:" in result.stdout
    rows = list(csv.DictReader((run_dir / "metrics.csv").open()))
    assert [r["iteration"] for r in rows] == ["1", "2"]
    survival = [float(r["val/survival"]) for r in rows]
    assert all(0.0 <= v <= 1.0 for v in survival)
    best = NumpyPolicy.load(run_dir / "policy.npz").metadata["validation"]
    assert best["survival"] == max(survival) and best["iteration"] in (1, 2)
    assert (run_dir / "policy_last.npz").is_file()
    assert NumpyPolicy.load(run_dir / "policy_last.npz").metadata["iterations"] == 2
    # Choosing afterwards among the checkpoints on the same validation repeats training's own numbers.
    chosen = tmp_path / "chosen.npz"
    assert selection.main([str(run_dir), "--scenario", "flat", "--seeds", "2", "--export", str(chosen)]) == 0
    rows = json.loads((run_dir / "selection_flat_2.json").read_text())["rows"]
    assert [r["iteration"] for r in rows] == [1, 2] and [r["survival"] for r in rows] == survival
    picked = NumpyPolicy.load(chosen)
    assert picked.metadata["selection"]["iteration"] == selection.best(rows)["iteration"]
    assert picked.metadata["training_command"].startswith("python train.py")  # the run's own recipe beside the pick
    assert str(run_dir) in picked.metadata["training_command"]
    expected = checkpoint.load_policy_from_checkpoint(run_dir, picked.metadata["iterations"])
    for (k, b), (k2, b2) in zip(picked.layers, expected.layers, strict=True):
        np.testing.assert_array_equal(k, k2)
        np.testing.assert_array_equal(b, b2)
    # Two scenarios: each keeps its own figures (flat's are training's again) and the row ranks by their mean.
    assert selection.main([str(run_dir), "--scenario", "flat,push25", "--seeds", "2"]) == 0
    rows = json.loads((run_dir / "selection_flat+push25_2.json").read_text())["rows"]
    assert [r["by_scenario"]["flat"]["survival"] for r in rows] == survival
    for r in rows:
        assert r["survival"] == pytest.approx(
            (r["by_scenario"]["flat"]["survival"] + r["by_scenario"]["push25"]["survival"]) / 2
        )
    # train.stop_at_survival: 0.1 s episodes nobody falls in, so the first validation (100%) ends the run there
    short = ["--train.eval-every", "1", "--train.eval-seeds", "2", "--train.eval-duration-s", "0.1"]
    stopped_dir = tmp_path / "stopped"
    stopped = train_cli(
        "--run-dir", str(stopped_dir), "--train.iterations", "3", *TINY, *short, "--train.stop-at-survival", "1"
    )
    assert stopped.returncode == 0, stopped.stderr[-3000:]
    assert "stopped at iteration 1 of 3: validation 100% of 2 seeds" in stopped.stdout
    assert [r["iteration"] for r in csv.DictReader((stopped_dir / "metrics.csv").open())] == ["1"]
    assert checkpoint.restore_run(stopped_dir)[2] == 1  # the newest checkpoint is the stop's
    assert NumpyPolicy.load(stopped_dir / "policy.npz").metadata["validation"]["iteration"] == 1
    # validation reports the drift: the torso's path over the 0.1 s of each validation seed, mean over them
    drifted = [float(r["val/drift_m"]) for r in csv.DictReader((stopped_dir / "metrics.csv").open())]
    assert 0.0 < drifted[0] < 0.5
    # train.stop_at_drift: the same 100% validations, but none drifts less than 1 um in 0.1 s of hopping: no stop
    on_dir = tmp_path / "drifting"
    on = train_cli(
        "--run-dir", str(on_dir), "--train.iterations", "2", *TINY, *short, "--train.stop-at-survival", "1",
        "--train.stop-at-drift", "1e-6",
    )  # fmt: skip
    assert on.returncode == 0 and "stopped at" not in on.stdout, on.stderr[-3000:]
    assert [r["iteration"] for r in csv.DictReader((on_dir / "metrics.csv").open())] == ["1", "2"]
    bad = train_cli("--run-dir", str(tmp_path / "bad"), *TINY, *validate, "--train.eval-scenario", "push_sweep")
    lines = [line for line in bad.stderr.splitlines() if line.strip()]
    assert bad.returncode == 2 and len(lines) == 1 and "train.eval_scenario must be one of" in lines[0], bad.stderr


def test_the_best_validation_survives_most_then_drifts_least():
    """policy.npz's choice: more seeds surviving wins; among as many, the one that drifts no farther (the later on
    a tie, or when an older record has no drift)."""
    from types import SimpleNamespace

    from hopper_mjx.training.run import _better

    def val(survival: float, drift: float) -> SimpleNamespace:
        return SimpleNamespace(survival=survival, drift_m=drift)

    best = {"survival": 1.0, "drift_m": 0.8}
    assert _better(val(0.5, 0.1), None)
    assert not _better(val(0.9, 0.1), best)  # fewer survive: however little it drifts
    assert _better(val(1.0, 0.5), best) and _better(val(1.0, 0.8), best)
    assert not _better(val(1.0, 0.9), best)
    assert _better(val(1.0, 0.9), {"survival": 1.0})  # a record from before drift was measured
    assert _better(val(0.75, 3.0), {"survival": 0.5, "drift_m": 0.1})


@pytest.mark.slow  # compiles a training iteration of its own (~50 s on 2 cores)
def test_n_step_returns_reach_the_replay():
    """ddpg.n_step 3 over K = 5 collected steps, against the one-step run of the same lanes (the first iteration
    does not learn, so both collect the same steps): each stored reward is the discounted sum of the one-step
    rewards its window covers, its next_obs is that window's last, and the chunk's last steps sum fewer."""
    key, k, lanes, gamma = jax.random.PRNGKey(0), 5, 8, tiny_config().ddpg.gamma
    runs = {}
    for n in (1, 3):
        trainer = make_train(replace(tiny_config(), ddpg={"n_step": n}))
        state, _ = trainer.iteration(trainer.init(key))
        assert int(state.replay.size) == k * lanes  # every step finite: the replay holds them in order
        runs[n] = jax.tree.map(lambda x: np.asarray(x)[: k * lanes].reshape(k, lanes, *x.shape[1:]), state.replay.data)
    one, three = runs[1], runs[3]
    assert np.all(one.steps == 1.0) and set(np.unique(three.steps)) <= {1.0, 2.0, 3.0}
    assert np.mean(three.steps == 3.0) > 0.3 and np.all(three.steps[-1] == 1.0) and np.all(three.steps[-2] <= 2.0)
    for t in range(k):
        for lane in range(lanes):
            m = int(three.steps[t, lane])
            expected = sum(gamma**i * one.reward[t + i, lane] for i in range(m))
            np.testing.assert_allclose(three.reward[t, lane], expected, rtol=1e-5)
            np.testing.assert_array_equal(three.next_obs[t, lane], one.next_obs[t + m - 1, lane])
    np.testing.assert_array_equal(three.obs, one.obs)


def test_selection_with_a_drift_bound_chooses_among_the_checkpoints_that_hop_in_place():
    def row(iteration, survival, drift, flat=1.0):
        return {
            "iteration": iteration,
            "survival": survival,
            "by_scenario": {"flat": {"drift_m": drift, "survival": flat}},
        }

    rows = [
        row(50, 0.0, 0.05, flat=0.0),
        row(100, 0.9, 0.3),
        row(200, 0.95, 2.0),
        row(300, 0.9, 0.4),
        row(400, 0.8, 0.1),
    ]
    assert selection.best(rows)["iteration"] == 200  # the most survival
    assert selection.best(rows, max_drift=0.5)["iteration"] == 300  # ties go to the later checkpoint
    assert selection.best(rows, max_drift=0.2)["iteration"] == 400  # 50 drifts least, but it falls: not hopping
    with pytest.raises(ConfigError, match=r"drifting <= 0.05 m \(the least: 0.10 m, checkpoint 400\)"):
        selection.best(rows, max_drift=0.05)
    with pytest.raises(ConfigError, match="none holds it"):
        selection.best(rows[:1], max_drift=1.0)
    assert selection.main(["runs/none", "--scenario", "push_random", "--max-drift", "0.5"]) == 2  # no flat: refused
