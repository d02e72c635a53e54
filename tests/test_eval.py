"""Tests of the evaluation CLI and engine: passive falls, reports and figures, disturbances where and as big as
asked, clear errors. Tiny runs (4 seeds x 3 s) share two compiled rollouts (baseline, none) across the module."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
from PIL import Image

from hopper_mjx import control as ctl
from hopper_mjx import evaluation as ev
from hopper_mjx.evaluation import scenarios as sc
from hopper_mjx.evaluation.figures import FIG_PX, FIGURES
from hopper_mjx.sim.signals import OBS_DIM, OBS_NAMES

REPO = Path(__file__).resolve().parents[1]
ev.enable_compilation_cache(REPO / ".jax_cache")
LANES, DURATION = 4, 3.0  # seeds, s: every run here shares these so the compiled rollouts are reused
SEED = ev.FIRST_EVAL_SEED
SMALL = ["--seeds", str(LANES), "--duration-s", str(DURATION)]

spec = importlib.util.spec_from_file_location("eval_cli", REPO / "eval.py")
eval_cli = importlib.util.module_from_spec(spec)
spec.loader.exec_module(eval_cli)


@pytest.fixture(scope="module")
def baseline() -> ev.Evaluator:
    return ev.Evaluator(ev.eval_config("baseline", DURATION), LANES)


@pytest.fixture(scope="module")
def flat(baseline) -> dict:
    return baseline.run_plan(sc.SCENARIOS["flat"], SEED)


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    """eval.py's main: (exit code, stdout, stderr)."""
    try:
        code = eval_cli.main(argv)
    except SystemExit as exit_:
        code = exit_.code
    out, err = capsys.readouterr()
    return code, out, err


def write_policy(path: Path, obs_dim: int = OBS_DIM, hidden: int = 8, seed: int = 0) -> Path:
    """A small random actor in the exported policy.npz format."""
    rng = np.random.default_rng(seed)
    np.savez(
        path,
        kernel_0=rng.normal(0, 0.3, (obs_dim, hidden)).astype(np.float32),
        bias_0=np.zeros(hidden, np.float32),
        kernel_1=rng.normal(0, 0.3, (hidden, 2)).astype(np.float32),
        bias_1=np.zeros(2, np.float32),
        obs_mean=np.zeros(obs_dim, np.float32),
        obs_var=np.ones(obs_dim, np.float32),
        obs_clip=np.float32(5.0),
        action_scale=np.ones(2, np.float32),
        obs_names=np.asarray(OBS_NAMES[:obs_dim] if obs_dim <= OBS_DIM else [f"o{i}" for i in range(obs_dim)]),
        metadata=np.asarray(json.dumps({"note": "test"})),
    )
    return path


# ----- scenarios as data (no simulation) -----


def test_paper_scenarios_match_the_paper():
    s = sc.SCENARIOS
    assert [x.name for x in sc.PAPER_SCENARIOS] == ["flat", "push25", "push32", "drop3", "drop4", "tilt3", "tilt4"]
    assert (s["push25"].disturbance.push_force, s["push32"].disturbance.push_force) == (25.0, 32.0)
    assert s["push25"].disturbance.push_duration == 0.1
    assert (s["drop3"].disturbance.drop, s["drop4"].disturbance.drop) == (0.03, 0.04)
    assert (s["drop3"].disturbance.drop_hop, s["drop3"].disturbance.drop_second_hop) == (3, 13)
    assert (s["tilt3"].disturbance.tilt_deg, s["tilt4"].disturbance.tilt_deg, s["tilt3"].disturbance.tilt_hop) == (
        3,
        4,
        3,
    )
    assert [x.paper_outcome for x in sc.PAPER_SCENARIOS] == ["survives", "survives", "falls"] + [
        "survives",
        "falls",
    ] * 2
    assert all(x.paper_outcome == "-" for x in sc.OUR_SCENARIOS)


def test_lanes_split_across_groups_and_random_pushes_follow_the_seed():
    plan, groups = sc.SCENARIOS["push_dirs"].lane_plan(list(range(SEED, SEED + 16)), 40.0)
    assert groups == [i % 8 for i in range(16)]
    assert sorted({d.push_direction_deg for d in plan}) == [45.0 * k for k in range(8)]
    rand = sc.SCENARIOS["push_random"]
    alone, _ = rand.lane_plan([SEED + 3], 40.0)
    together, _ = rand.lane_plan(list(range(SEED, SEED + 8)), 40.0)
    assert alone[0] == together[3]  # a lane replays with --seeds 1 --seed S+3
    assert all(0.5 <= d.push_start <= 10.0 for d in together)
    short, _ = rand.lane_plan(list(range(SEED, SEED + 8)), 3.0)
    assert all(d.push_start <= 2.0 + 1e-9 for d in short)  # a second left after the push


def test_any_moment_pushes_meet_each_seed_at_the_same_moment_at_every_force():
    """push_any30, push_any36 and every force of sweep_any push seed S at S's own moment (1-8 s) and heading."""
    seeds = list(range(SEED, SEED + 64))
    plans = {name: sc.SCENARIOS[name].lane_plan(seeds, 40.0)[0] for name in ("push_any30", "push_any36")}
    sweep = sc.SCENARIOS["sweep_any"]
    for force in (5.0, 30.0, 36.0, 42.5):
        plans[force] = sweep.lane_plan(seeds, 40.0, [force])[0]
        assert all(d.push_force == force for d in plans[force])
    moments = {key: [(d.push_start, d.push_direction_deg) for d in plan] for key, plan in plans.items()}
    assert all(m == moments["push_any30"] for m in moments.values())
    starts = np.array([start for start, _ in moments["push_any30"]])
    assert starts.min() >= 1.0 and starts.max() <= 8.0 and starts.max() - starts.min() > 5.0  # many hops
    assert np.allclose(starts / 0.01, np.round(starts / 0.01))  # on the control period
    assert {d.push_force for d in plans["push_any36"]} == {36.0}
    with pytest.raises(sc.ScenarioError, match="not a random_sweep"):
        sc.SCENARIOS["push_sweep"].at_force(30.0)


def test_any_moment_sweep_climbs_to_the_first_force_most_seeds_fall_to(baseline):
    result, _ = baseline.run(sc.SCENARIOS["sweep_any"], SEED)
    curve = result["groups"]
    forces = [g["force_n"] for g in curve]
    assert forces == sorted(forces) and forces[0] == 5.0
    best, failing = result["max_survivable_force_n"], result["first_failing_force_n"]
    assert best is not None and failing is not None and best < failing  # the classical controller falls by 60 N
    assert all(g["survival_rate"] >= 0.95 for g in curve if g["force_n"] <= best)
    assert next(g for g in curve if g["force_n"] == failing)["survival_rate"] < 0.95
    assert failing - best == pytest.approx(0.5)  # refined to a tenth of the 5 N step
    assert max(forces) - failing < 5.0 + 1e-9  # the climb stops at the first coarse failure
    assert result["survival_rate"] >= 0.95 and result["force_n"] == best  # the entry is the threshold force's
    assert result["params"]["sweep_survival"] == 0.95 and "by_push_timing" in result


# ----- the CLI -----


@pytest.mark.slow  # eval.py with all actuators off, its own rollout (~190 s cold, on 2 cores shared with a training run)
def test_controller_none_falls_in_every_seed(tmp_path, capsys):
    code, out, _ = run_cli(
        ["--controller", "none", "--scenario", "flat", *SMALL, "--out", str(tmp_path), "--no-figures"], capsys
    )
    assert code == 0
    (result,) = json.loads((tmp_path / "results.json").read_text())
    assert result["survival_rate"] == 0.0 and result["outcome"] == "falls"
    assert all(result["per_lane"]["fell"])
    assert 0.0 < result["fall_time_mean_s"] < DURATION
    assert result["fall_time_min_s"] <= result["fall_time_mean_s"] <= result["fall_time_max_s"]
    trace = ev.Trace.load(tmp_path / "flat_trace.npz")
    for lane in range(LANES):  # counting stops at the first fall: no second episode sneaks in
        end = np.nonzero(trace.alive[lane])[0][-1]
        assert not trace.alive[lane, end + 1 :].any() and np.isnan(trace.height[lane, end + 1 :]).all()
        assert trace.time[end] < result["per_lane"]["end_time_s"][lane] + 1e-6


def test_short_run_writes_table_figures_and_json(tmp_path, capsys, baseline):
    code, out, _ = run_cli(["--controller", "baseline", "--scenario", "push25", *SMALL, "--out", str(tmp_path)], capsys)
    assert code == 0
    assert "paper" in out and "ours" in out and "push25" in out and "survives" in out
    for name in FIGURES:
        path = tmp_path / f"push25_{name}.png"
        assert path.is_file(), name
        with Image.open(path) as image:
            assert image.size == FIG_PX, name
            pixels = np.asarray(image.convert("RGB"), np.float32)
        assert pixels.std() > 0, name
    results = json.loads((tmp_path / "results.json").read_text())
    assert isinstance(results, list) and len(results) == 1
    r = results[0]
    for key in ("scenario", "params", "seeds", "survival_rate", "hops_mean", "fall_time_mean_s", "apex_height_mean_m"):
        assert key in r, key
    assert r["scenario"] == "push25" and r["seeds"] == LANES and r["paper_outcome"] == "survives"
    assert r["params"]["push_force_n"] == 25.0
    for key in ("distance_m", "apex_height_std_m", "torque_rms_t1_nm", "saturation_t2", "saturation_t3"):
        assert key in r and r[key] is not None and math.isfinite(r[key]), key
    assert 0.3 < r["apex_height_mean_m"] < 0.7  # m, torso above the ground at apex
    header = (tmp_path / "results.csv").read_text().splitlines()[0].split(",")
    assert {"scenario", "survival_rate", "paper_outcome", "apex_height_mean_m"} <= set(header)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--policy", "{tmp}/policy.npz"], "is not a policy file"),
        (["--policy", "{tmp}/small.npz"], "maps 10 observations"),
        (["--policy", "{tmp}/missing.npz"], "no policy file"),
        (["--checkpoint", "{tmp}/no_such_run"], "no checkpoint directory"),
        (["--checkpoint", "{tmp}"], "cannot load a policy from checkpoint"),
        (["--controller", "baseline", "--step", "3"], "--step picks a checkpoint"),
        (["--controller", "baseline", "--scenario", "moonwalk"], "unknown scenario 'moonwalk'"),
        (["--controller", "baseline", "--seed", "5"], "--seed must be >= 1,000,000"),
        (["--controller", "baseline", "--scenario", "flat", "--force", "30"], "--force do not apply"),
        (["--controller", "baseline", "--scenario", "push", "--force", "nan"], "--force must be a finite number"),
        (["--controller", "baseline", "--scenario", "push", "--force=-3"], "--force must be >= 0"),
        (["--controller", "baseline", "--scenario", "push", "--at-time", "inf"], "--at-time must be a finite"),
        (["--controller", "baseline", "--scenario", "drop", "--height-cm", "inf"], "--height-cm must be a finite"),
        (["--controller", "baseline", "--scenario", "drop", "--at-hop", "0"], "--at-hop must be >= 1"),
        (["--controller", "baseline", "--scenario", "tilt", "--deg", "nan"], "--deg must be a finite number"),
        (["--controller", "baseline", "--scenario", "tilt", "--deg", "60"], "--deg must be in [-30, 30]"),
        (["--controller", "baseline", "--duration-s", "nan"], "--duration-s must be a positive number"),
        (["--controller", "baseline", "--duration-s=-1"], "--duration-s must be a positive number"),
        (["--controller", "baseline", "--duration-s", "1e9"], "more than the step counter holds"),
        (["--controller", "baseline", "--duration-s", "1e6"], "GiB free"),
        (["--controller", "baseline", "--seeds", "100000000"], "evaluating 100,000,000 seeds would need"),
        (["--controller", "baseline", "--seeds", "0"], "--seeds must be >= 1"),
        (["--controller", "baseline", "--batch", "0"], "batch of lanes must be >= 1"),
        (["--controller", "baseline", "--video-s", "nan"], "--video-s must be a positive number"),
    ],
)
def test_bad_input_exits_with_one_clear_line(tmp_path, capsys, argv, message):
    (tmp_path / "policy.npz").write_text("not a policy")
    write_policy(tmp_path / "small.npz", obs_dim=10)
    argv = [a.format(tmp=tmp_path) for a in argv] + ["--out", str(tmp_path / "out")]
    code, _, err = run_cli(argv, capsys)
    assert code == 2
    assert message in err
    assert err.strip().count("\n") == 0 and "Traceback" not in err
    assert not (tmp_path / "out").exists()  # refused before anything was written


# ----- the disturbances land where and as big as the scenario says -----


def first_row_with_hops(trace: ev.Trace, lane: int, hops: int) -> int | None:
    rows = np.nonzero(trace.hops[lane] == hops)[0]
    return int(rows[0]) if rows.size else None


def test_drop_lowers_the_ground_at_the_hop(baseline):
    trace = baseline.run_plan(sc.drop(height_cm=3.0, at_hop=3, second_hop=5), SEED)["trace"]
    checked = 0
    for lane in range(LANES):
        rows = [first_row_with_hops(trace, lane, k) for k in (2, 3, 4, 5)]
        if None in rows:
            continue
        z = [trace.ground_pos[lane, r, 2] for r in rows]  # m, ground height at touchdowns 2..5
        np.testing.assert_allclose(z, [0.0, -0.03, -0.03, -0.06], atol=1e-6)
        toe = trace.obs_of("P_t_z")[lane, rows[1]]  # the toe really lands on the lowered ground
        assert abs(toe - (-0.03)) < 0.03
        checked += 1
    assert checked >= 2


def test_tilt_turns_the_ground_at_the_hop(baseline):
    trace = baseline.run_plan(sc.tilt(deg=3.0, axis_deg=90.0, at_hop=3), SEED)["trace"]
    checked = 0
    for lane in range(LANES):
        before, at = first_row_with_hops(trace, lane, 2), first_row_with_hops(trace, lane, 3)
        if at is None:
            continue
        for row, deg in ((before, 0.0), (at, 3.0)):
            w, x, y, z = trace.ground_quat[lane, row]
            assert math.degrees(2 * math.acos(min(1.0, abs(w)))) == pytest.approx(deg, abs=1e-3)
        assert abs(trace.ground_quat[lane, at, 2]) > 0.99 * math.sin(math.radians(1.5))  # about +y
        checked += 1
    assert checked >= 2


def test_push_changes_the_velocity_by_impulse_over_mass(baseline, flat):
    """Pushed in flight, the robot's CoM gains F*dt/m horizontally (gravity is vertical, nothing else acts)."""
    dt, steps = baseline.cfg.env.control_dt, 10  # s, control steps of the 0.1 s push
    phase = flat["trace"].phase[0]
    start = next(
        k for k in range(60, len(phase) - steps - 5) if (phase[k - 1 : k + steps + 5] == ctl.FLIGHT).all()
    )  # the push covers control steps start .. start+steps-1, all in flight for lane 0
    force = 25.0  # N
    trace = baseline.run_plan(sc.push(force, steps * dt, direction_deg=90.0, at_time=start * dt), SEED)["trace"]
    np.testing.assert_array_equal(trace.qpos[0, : start - 1], flat["trace"].qpos[0, : start - 1])
    env = baseline.rollout.env
    model, data = env.robot.mj_model, mujoco.MjData(env.robot.mj_model)

    def com_velocity(row: int) -> np.ndarray:
        data.qpos[:], data.qvel[:] = trace.qpos[0, row], trace.qvel[0, row]
        mujoco.mj_forward(model, data)
        mujoco.mj_subtreeVel(model, data)
        return data.subtree_linvel[env.robot.ids.torso_body].copy()

    assert (trace.phase[0, start - 1 : start + steps] == ctl.FLIGHT).all()
    dv = com_velocity(start + steps - 1) - com_velocity(start - 1)  # m/s over the push
    expected = force * steps * dt / env.robot.total_mass
    assert dv[1] == pytest.approx(expected, rel=0.03)
    assert abs(dv[0]) < 0.03 * expected
    torso = trace.obs_of("V_b_y")[0]  # the torso alone picks up a similar change
    assert 0.5 * expected < torso[start + steps - 1] - torso[start - 1] < 2.0 * expected


def test_push_sweep_brackets_the_largest_survivable_push(baseline):
    result, _ = baseline.run(sc.SCENARIOS["push_sweep"], SEED)
    forces = [g["force_n"] for g in result["groups"]]
    assert forces == sorted(forces) and forces[0] == 0.0
    assert result["groups"][0]["survival_rate"] == 1.0  # no push: the baseline hops on
    best = result["max_survivable_force_n"]
    assert best is not None and all(g["survival_rate"] == 1.0 for g in result["groups"] if g["force_n"] <= best)
    failing = result["first_failing_force_n"]  # 60 N, the grid's top, fells the baseline: there is always one
    assert failing is not None and best < failing <= best + 60.0 / 3 / 3 + 1e-6  # refined to a third of a step
    assert next(g for g in result["groups"] if g["force_n"] == failing)["survival_rate"] < 1.0


@pytest.mark.slow
def test_policy_runs_inside_jax_like_the_numpy_policy(tmp_path, capsys):
    """A learned policy (here random weights) drives T2, T3 in flight, exactly as NumpyPolicy computes them."""
    path = write_policy(tmp_path / "policy.npz")
    code, _, err = run_cli(
        ["--policy", str(path), "--scenario", "flat", *SMALL, "--out", str(tmp_path), "--no-figures"], capsys
    )
    assert code == 0, err
    trace = ev.Trace.load(tmp_path / "flat_trace.npz")
    policy = ev.load_policy(path)
    flight = np.nonzero((trace.phase[0, 1:] == ctl.FLIGHT) & trace.alive[0, 1:])[0] + 1
    assert flight.size > 10
    expected = policy(trace.obs[0, flight - 1]) * policy.action_scale  # N*m, from the obs the policy saw
    np.testing.assert_allclose(trace.torques[0, flight, 1:], expected, atol=1e-4)


@pytest.mark.parametrize("mirrored", [False, True])
def test_the_rollouts_policy_inside_jax_is_the_numpy_policy(tmp_path, mirrored):
    """What the compiled rollout evaluates for a policy (its weights as `policy_params`, through mlp_forward in
    jax.numpy under jit) equals NumpyPolicy on the same observations, clipped ones included, for a plain and a
    mirrored actor (sign tables in the file). Fast stand-in for the slow
    test_policy_runs_inside_jax_like_the_numpy_policy, which runs it through eval.py."""
    import jax
    import jax.numpy as jnp

    from hopper_mjx.numpy_policy import mlp_forward
    from hopper_mjx.sim.signals import mirror_signs

    path, rng = write_policy(tmp_path / "policy.npz", hidden=16, seed=3), np.random.default_rng(5)
    arrays = dict(np.load(path, allow_pickle=False))
    arrays["obs_mean"] = rng.normal(0.0, 1.0, OBS_DIM).astype(np.float32)  # a normalizer that is not the identity
    arrays["obs_var"] = rng.uniform(0.2, 4.0, OBS_DIM).astype(np.float32)
    if mirrored:
        arrays |= {"mirror_obs": mirror_signs(OBS_NAMES), "mirror_action": mirror_signs(("T_2", "T_3"))}
    np.savez(path, **arrays)
    policy = ev.load_policy(path)
    assert (policy.mirrors is not None) == mirrored
    params = ev.policy_params(policy)
    obs = rng.normal(0.0, 4.0, (64, OBS_DIM)).astype(np.float32)  # some past the clip of 5 standard deviations
    inside = jax.jit(lambda p, o: mlp_forward(*p[:4], o, jnp, p[4]))(params, jnp.asarray(obs))
    np.testing.assert_allclose(np.asarray(inside), policy(obs), atol=1e-5)  # float32 sums in another order
    assert np.abs(policy(obs)).max() > 0.5  # a policy that acts, not one near zero


def test_seeds_in_batches_equal_one_batch(baseline):
    """8 seeds run as 2 batches of 4 give exactly the per-lane results of two separate 4-seed runs: each lane
    depends on its own seed only, whatever batch it runs in (the same compiled 4-lane rollout serves both)."""
    scenario = sc.SCENARIOS["push_random"]  # a random push time and heading per seed
    batched = ev.Evaluator(baseline.cfg, 2 * LANES, batch=LANES)
    assert batched.batch == LANES and batched.rollout is baseline.rollout
    together = batched.run_plan(scenario, SEED)["acc"]
    apart = [baseline.run_plan(scenario, SEED + offset)["acc"] for offset in (0, LANES)]
    for key, values in together.items():
        np.testing.assert_array_equal(values, np.concatenate([part[key] for part in apart]), err_msg=key)
    assert not together["fell"].all() and together["end_step"].max() > 0  # a real run, not an empty one


def test_comparison_table_puts_controllers_side_by_side(baseline, tmp_path):
    """python -m hopper_mjx.evaluation.compare: one row per scenario with the paper's outcome, a column per run."""
    from hopper_mjx.evaluation.compare import comparison_table, main

    flat, _ = baseline.run(sc.SCENARIOS["flat"], SEED)
    dirs = baseline.run(sc.SCENARIOS["push32_dirs"], SEED)[0]
    table = comparison_table({"baseline": [flat, dirs], "again": [flat]}).splitlines()
    assert table[0] == f"| scenario | paper | baseline ({LANES} seeds) | again ({LANES} seeds) |"
    assert table[2].startswith(f"| flat | survives | {flat['survival_rate']:.0%}, {flat['hops_mean']:.1f} hops, apex ")
    drift = f"{flat['distance_m']:.2f} m"
    assert table[3] == f"| flat drift | - | {drift} | {drift} |"  # the torso's path over flat ground, read from it
    assert table[4].startswith("| push32_dirs | - | ") and "worst heading" in table[4] and table[4].endswith("| - |")
    ev.write_results([flat], tmp_path / "a")
    assert main([f"a={tmp_path / 'a'}"]) == 0 and main([f"b={tmp_path / 'nothing'}"]) == 2


def test_push_timing_matches_the_recorded_trajectory(baseline):
    """The phase a random push found, the time since the touchdown before it and the arms' largest swing, as
    accumulated in the rollout, equal what the recorded trajectory of the same lanes shows."""
    scenario = sc.SCENARIOS["push_random"]
    out = baseline.run_plan(scenario, SEED)
    acc, trace, dt = out["acc"], out["trace"], baseline.cfg.env.control_dt
    assert len(trace.seeds) == LANES
    for lane in range(LANES):
        start = int(round(trace.events[lane]["push_start_s"] / dt))  # the push begins at the start of this step
        row = start - 1  # the trace's rows are the states after each step
        assert acc["push_phase"][lane] == trace.phase[lane, row]
        touchdowns = trace.touchdown_rows(lane)
        before = touchdowns[touchdowns <= row]
        assert acc["push_since_td"][lane] == (row - before[-1] if before.size else start)
        arms = np.abs(trace.obs[lane][:, [OBS_NAMES.index("A_a1"), OBS_NAMES.index("A_a2")]])
        np.testing.assert_allclose(acc["arm_max"][lane], np.nanmax(arms), rtol=1e-6)
    result = baseline.summarize(scenario, out)
    bins = result["by_push_timing"]
    assert sum(b["seeds"] for b in bins) == LANES
    assert result["per_lane"]["push_phase"][0] in ("flight", "landing", "takeoff")


def test_heading_scenarios_report_where_in_the_hop_the_push_began():
    """push_dirs / push32_dirs push every lane at 0.8 s, which finds each at its own point in the hop: the table
    shows the timing bins beside the headings, as for push_random."""
    row = {
        "scenario": "push32_dirs",
        "paper_outcome": "-",
        "outcome": "mixed",
        "survival_rate": 0.9,
        "hops_mean": 80.0,
        "fall_time_mean_s": 3.0,
        "distance_m": 1.0,
        "apex_height_mean_m": 0.4,
        "apex_height_std_m": 0.02,
        "torque_rms_t1_nm": 29.8,
        "torque_rms_t2_nm": 0.4,
        "torque_rms_t3_nm": 0.4,
        "saturation_t2": 0.01,
        "saturation_t3": 0.02,
        "params": {"kind": "directions"},
        "groups": [{"direction_deg": 270.0, "survival_rate": 0.8}],
        "by_push_timing": [
            {
                "since_touchdown_s": [0.0, 0.1],
                "seeds": 6,
                "survival_rate": 1.0,
                "in_flight": 0.0,
                "arm_max_deg_mean": 40,
            },
            {
                "since_touchdown_s": [0.5, 0.6],
                "seeds": 4,
                "survival_rate": 0.75,
                "in_flight": 1.0,
                "arm_max_deg_mean": 66,
            },
        ],
    }
    lines = ev.format_table([row]).splitlines()
    assert any("direction   270 deg: survival 80%" in line for line in lines), lines
    assert any("pushed 0.5-0.6 s after a touchdown (100% in flight): survival 75% of 4" in line for line in lines), (
        lines
    )
    assert not any(
        "after a touchdown" in line for line in ev.format_table([{**row, "params": {"kind": "fixed"}}]).splitlines()
    )


@pytest.mark.parametrize("name", ["paper", "robust", "beyond"])
def test_eval_py_runs_a_committed_policy_under_its_own_config_acting_in_flight(name):
    """eval.py's config for `--policy policies/NAME.npz` (what every recipe's test-seed stage runs): the policy's
    robot and actions, its actor in flight, the scenario's duration; --physics swaps only the engine."""
    args = eval_cli.build_parser().parse_args(["--policy", str(REPO / "policies" / f"{name}.npz"), *SMALL])
    policy = ev.load_policy(args.policy)
    cfg = eval_cli.evaluation_config(args, policy)
    trained = ev.config_from_policy(policy, log=lambda _: None)
    assert cfg.env.flight_controller == "policy" and cfg.env.episode_s == DURATION
    assert cfg.env.action_dim == policy.action_dim == trained.env.action_dim
    assert cfg.robot == trained.robot and cfg.controller == trained.controller
    args.physics = "mjx"
    assert eval_cli.evaluation_config(args, policy).robot == dataclasses.replace(trained.robot, physics="mjx")


def test_a_three_output_policy_whose_config_takes_two_actions_is_refused(tmp_path):
    """beyond.npz (the arm torques and the addition to T1) read under its own config takes three actions; the same
    weights whose config says env.thrust_correction 0 (two actions) are refused, though the shape alone fits."""
    beyond = ev.load_policy(REPO / "policies" / "beyond.npz")
    cfg = ev.config_from_policy(beyond, log=lambda _: None)
    assert cfg.env.action_dim == 3 and cfg.env.thrust_correction == 36.0
    with np.load(REPO / "policies" / "beyond.npz") as npz:
        arrays = dict(npz)
    metadata = json.loads(str(arrays["metadata"]))
    metadata["config"]["env"]["thrust_correction"] = 0.0
    arrays["metadata"] = np.asarray(json.dumps(metadata))
    np.savez(tmp_path / "mislabelled.npz", **arrays)
    policy = ev.load_policy(tmp_path / "mislabelled.npz")
    with pytest.raises(ev.EvalError, match="outputs 3 actions"):
        ev.config_from_policy(policy, log=lambda _: None)


def test_reported_figures_are_the_recorded_traces(baseline, tmp_path):
    """results.json's hops, apex heights, distance, torque RMS and saturation shares (and each lane's fall time)
    equal what the saved trace of the same lanes gives when recomputed here, counting each lane until it ended."""
    scenario = sc.SCENARIOS["push32"]
    ev.evaluate([scenario], baseline, SEED, out_dir=tmp_path, figures=False, log=lambda _: None)
    (r,) = json.loads((tmp_path / "results.json").read_text())
    trace = ev.Trace.load(tmp_path / f"{scenario.name}_trace.npz")
    assert trace.seeds.tolist() == r["per_lane"]["seed"]  # every lane recorded
    alive, h, phase = trace.alive, trace.height, trace.phase
    assert np.all(np.diff(alive.astype(int), axis=1) <= 0)  # alive until the lane ends, never again
    last = alive.sum(axis=1) - 1  # each lane's last row in its first episode
    hops = [int(trace.hops[lane, last[lane]]) for lane in range(LANES)]
    assert r["per_lane"]["hops"] == hops and r["hops_mean"] == pytest.approx(np.mean(hops))
    fell = np.asarray(r["per_lane"]["fell"])
    assert fell.any() and not fell.all(), fell  # a fall and a survivor: the counting must stop at the fall
    np.testing.assert_array_equal(trace.fell, fell)
    for lane in np.flatnonzero(fell):
        assert r["per_lane"]["end_time_s"][lane] == pytest.approx(trace.time[last[lane] + 1])
    apexes = [  # a flight row higher than the row before and not lower than the row after
        h[lane, t - 1]
        for lane in range(LANES)
        for t in range(2, trace.time.size)
        if alive[lane, t]
        and phase[lane, t - 1] == ctl.FLIGHT
        and h[lane, t - 1] > h[lane, t - 2]
        and h[lane, t - 1] >= h[lane, t]
    ]
    assert r["apexes"] == len(apexes) > 4 * LANES
    assert r["apex_height_mean_m"] == pytest.approx(np.mean(apexes), rel=1e-5)
    assert r["apex_height_std_m"] == pytest.approx(np.std(apexes), rel=1e-3, abs=1e-5)
    # the rollout reads the torso's position sensor, computed before the step's last physics substep moved it:
    # with MuJoCo's Euler step that is the recorded position less one timestep of the recorded velocity
    sensor = trace.body_pos[..., :2] - baseline.cfg.robot.timestep * trace.qvel[..., :2]
    xy = np.where(alive[..., None], sensor, np.nan)
    steps = np.linalg.norm(np.diff(np.concatenate([np.zeros((LANES, 1, 2)), xy], axis=1), axis=1), axis=-1)
    assert r["distance_m"] == pytest.approx(np.nansum(steps, axis=1).mean(), rel=1e-5)
    torques = trace.torques[alive]  # (live rows, 3) N*m
    limits = np.asarray(trace.torque_limits)
    for i, name in enumerate(("t1", "t2", "t3")):
        assert r[f"torque_rms_{name}_nm"] == pytest.approx(np.sqrt(np.mean(torques[:, i] ** 2)), rel=1e-5)
        saturated = np.abs(torques[:, i]) >= limits[i] * (1 - 1e-4)
        assert r[f"saturation_{name}"] == pytest.approx(saturated.mean(), abs=1e-9)
    assert 0.0 < r["saturation_t2"] < 1.0  # the flight controller saturates the arms sometimes, not always
