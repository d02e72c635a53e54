"""The benchmark harness and the docs tables: hangs are caught, results are read back, tables match their JSON."""

from __future__ import annotations

import copy
import json
import subprocess
import sys

import numpy as np
import pytest

from benchmarks import harness, render
from hopper_mjx import recipes
from hopper_mjx.config import MODEL_PATH
from hopper_mjx.sim.robot import model_sha256


def test_a_silent_child_is_reported_as_a_hang_and_killed() -> None:
    result = harness.run_isolated(["-c", "import time; time.sleep(60)"], {"case": "sleeper"}, 1.0, 2.0, 30.0)
    assert result["hang"] is True and result["case"] == "sleeper"
    assert result["hang_reason"] == "no progress for 2 s"
    assert result["wall_s"] < 20


def test_a_child_result_is_read_back_and_a_crash_is_an_error() -> None:
    report = (
        "from benchmarks.harness import progress, report_child_result; progress(0, 1); report_child_result({'x': 3})"
    )
    result = harness.run_isolated(["-c", report], {"case": "ok"}, 30.0, 30.0, 60.0)
    assert result["x"] == 3 and result["hang"] is False and result["peak_rss_mb"] > 0
    crash = harness.run_isolated(["-c", "raise SystemExit(4)"], {"case": "crash"}, 30.0, 30.0, 60.0)
    assert crash["error"] == "child exited with code 4 and no result"


def test_results_record_the_model_the_versions_and_the_commit() -> None:
    info = harness.machine_info()
    assert info["mjcf_sha256"] == model_sha256(MODEL_PATH)
    assert info["mujoco"] and info["mujoco_mjx"] and info["jax"]
    assert info["commit"] is None or len(info["commit"].split("+")[0]) >= 7


def test_results_name_the_cpu_they_ran_on_under_each_table() -> None:
    """Results moved with the CPU's kind between sessions (docs/results.md); files from before it say nothing."""
    info = harness.machine_info()
    assert info["cpu"] == recipes.host_cpu()["cpu"] and info["isa"] == recipes.host_cpu()["isa"]
    machine = {"date_utc": "2026-12-25T00:00:00Z", "commit": "abc1234", "cpu_count": 2, "mujoco": "4.1.0",
               "mujoco_mjx": "4.1.0", "jax": "0.10.2", "mjcf_sha256": "e875a0b82d43ff"}  # fmt: skip
    assert "2 cores, mujoco" in render._measured({"machine": machine})
    said = render._measured({"machine": machine | {"cpu": "AMD EPYC (family 26, model 2)"}})
    assert "2 cores of an AMD EPYC (family 26, model 2), mujoco 4.1.0" in said


def test_a_lever_row_names_the_change_and_the_default_the_options_it_ran() -> None:
    """The default's label comes from the options its row recorded, so a rerun after the defaults change says so."""
    defined = {"default": {}, "ls6": {"ls_iterations": 6}, "tol": {"tolerance": 1e-4}}
    ran = {"solver": 2, "iterations": 3, "ls_iterations": 2, "tolerance": 1e-4, "disableflags": 0}
    assert render._lever_text("default", defined, ran) == "MJX's default (Newton 3, line search 2, tol 0.0001)"
    assert render._lever_text("default@2", defined).endswith("line search 3), lanes split over 2 devices")
    assert render._lever_text("tol", defined, ran) == "`tolerance=0.0001`"
    assert render._lever_text("ls6", defined, ran) == "`ls_iterations=6`"


def test_json_writes_there_instead_of_the_committed_results(tmp_path, monkeypatch) -> None:
    """--json PATH (a probe, a few cases) leaves benchmarks/results/<name>.json, and the tables it renders, alone."""
    monkeypatch.setattr(harness, "RESULTS_DIR", tmp_path / "results")
    machine = {"commit": "abc1234"}
    probe = harness.write_results("probe", {"results": [1]}, str(tmp_path / "p.json"), machine)
    assert probe == tmp_path / "p.json" and json.loads(probe.read_text())["results"] == [1]
    assert not (tmp_path / "results").exists()
    kept = harness.write_results("probe", {"results": [2]}, None, machine)
    assert kept == tmp_path / "results" / "probe.json" and json.loads(kept.read_text())["machine"] == machine


def test_the_docs_tables_are_the_ones_their_results_json_renders() -> None:
    """A table typed by hand, or a JSON rerun without `python -m benchmarks.render`, fails here."""
    pages = [p for p in render.DOCS.glob("*.md") if render.BLOCK.search(p.read_text())]
    assert pages, "no docs page has a rendered table"
    assert render.render_docs(check=True) == []


def _physics_payload() -> dict:
    machine = {"date_utc": "2026-12-17T00:00:00Z", "cpu_count": 2, "usable_cpus": 2, "mujoco": "4.1.0",
               "mujoco_mjx": "4.1.0", "jax": "0.10.2", "mjcf_sha256": "ab" * 32, "commit": "abc1234"}  # fmt: skip
    rows = [
        {"backend": "mjx-jax", "lanes": 1024, "steps_per_s": 50_000.0, "nonfinite_lanes": 0},
        {"backend": "mjx-warp", "lanes": 1024, "skipped": True, "reason": "not installed"},
        {"backend": "jax+mujoco-c", "lanes": 1024, "steps_per_s": 150_000.0, "nonfinite_lanes": 0},
        {"backend": "jax+mujoco-c-callback", "lanes": 1024, "steps_per_s": 100_000.0, "nonfinite_lanes": 0},
        {"backend": "mujoco-c", "lanes": 1024, "steps_per_s": 200_000.0, "nonfinite_lanes": 1},
        {"backend": "mujoco-c-single", "lanes": 1, "steps_per_s": 70_000.0, "nonfinite_lanes": 0},
    ]
    return {"benchmark": "physics", "machine": machine, "results": rows}


def test_the_physics_table_divides_by_the_c_batch_of_the_same_run(tmp_path) -> None:
    (tmp_path / "physics.json").write_text(json.dumps(_physics_payload()))
    text = render.render_table("physics", tmp_path)
    assert "| 1024 | 50,000 | 150,000 | 100,000 | 200,000 | 0.25 | 0.75 | 0.50 |" in text  # each / 200k
    assert "70,000 steps/s" in text and "Non-finite lanes: 1." in text and "skipped: mjx-warp" in text
    assert "MJCF sha256 abababababab..." in text and "commit abc1234" in text


def test_the_paired_ratio_is_its_own_run_not_the_separate_c_batch(tmp_path) -> None:
    payload = _physics_payload()
    payload["results"].append({"backend": "mjx-jax|mujoco-c", "lanes": 1024, "steps_per_s": 40_000.0,
                               "c_batch_steps_per_s": 100_000.0, "ratio_paired": 0.41})  # fmt: skip
    (tmp_path / "physics.json").write_text(json.dumps(payload))
    text = render.render_table("physics", tmp_path)
    assert "| MJX / C | MJX / C, paired |" in text
    assert "| 1024 | 50,000 | 150,000 | 100,000 | 200,000 | 0.25 | 0.41 | 0.75 | 0.50 |" in text


def test_the_paired_case_steps_mjx_and_c_from_the_same_lanes_in_turn() -> None:
    """A real child's measurement at 8 lanes: both engines stepped every call, their ratio from the same rounds."""
    from benchmarks import physics

    r = physics.measure({"kind": "paired", "impl": "jax", "nthread": 1, "lanes": 8, "calls": 3, "seed": 0})
    assert r["calls"] == 3 and r["steps_per_s"] > 0 and r["c_batch_steps_per_s"] > 0
    assert r["nonfinite_lanes"] == 0 and r["c_batch_nonfinite_lanes"] == 0
    medians = r["steps_per_s"] / r["c_batch_steps_per_s"]  # MJX / C from each engine's median call
    assert 0.5 < r["ratio_paired"] / medians < 2.0  # the median of the rounds' ratios: near it, not inverted


def test_a_table_block_is_rewritten_in_place_and_only_there(tmp_path) -> None:
    (tmp_path / "physics.json").write_text(json.dumps(_physics_payload()))
    page = "intro\n<!-- table:physics -->\nstale figures\n<!-- /table -->\nprose after\n"
    new = render.render_text(page, tmp_path)
    assert new.startswith("intro\n<!-- table:physics -->\n| lanes |") and new.endswith("<!-- /table -->\nprose after\n")
    assert "stale figures" not in new
    assert render.render_text(new, tmp_path) == new  # rendering is idempotent
    with pytest.raises(KeyError, match="no table named 'nope'"):
        render.render_text("<!-- table:nope -->\n<!-- /table -->\n", tmp_path)
    with pytest.raises(FileNotFoundError, match="needs benchmarks/results/env.json: python -m benchmarks.env"):
        render.render_text("<!-- table:env -->\n<!-- /table -->\n", tmp_path)


def test_the_peers_and_time_to_target_tables_say_when_nothing_reached() -> None:
    payload = {
        "machine": _physics_payload()["machine"],
        "target": 0.9,
        "results": [
            {
                "agent": "ddpg",
                "reached": True,
                "train_s_to_target": 300.0,
                "env_steps_to_target": 768_000,
                "best_survival": 1.0,
                "train_s": 300.0,
                "env_steps": 768_000,
                "budget_s": 900.0,
            },
            {
                "agent": "ppo",
                "reached": False,
                "train_s_to_target": None,
                "env_steps_to_target": None,
                "best_survival": 0.1,
                "train_s": 905.0,
                "env_steps": 3_000_000,
                "budget_s": 900.0,
            },
        ],  # fmt: skip
        "goal_result": {"ours_over_fastest_peer": 0.333, "upper_bound": True, "meets_goal": True},
    }
    text = render.time_to_target(copy.deepcopy(payload))
    assert "| our DDPG (MJX) | 300 (768 k steps) | 100% |" in text
    assert "| Brax PPO | not reached in 905 s (3,000 k steps) | 10% |" in text
    assert "Ours over the fastest peer (Brax PPO, 905 s): our DDPG (MJX) at most 0.33x" in text  # 300 / 905
    assert "goal <= 0.5x: met by our DDPG (MJX)." in text


def test_python_m_benchmarks_asks_for_full_or_quick() -> None:
    out = subprocess.run([sys.executable, "-m", "benchmarks"], cwd=harness.REPO, capture_output=True, text=True)
    assert out.returncode == 2 and "one of the arguments --full --quick is required" in out.stderr


def test_brax_actors_convert_to_the_validation_rollout_exactly() -> None:
    """time_to_target validates Brax's PPO and SAC actors with our rollout: the conversion must be exact."""
    pytest.importorskip("brax")
    import functools

    import jax
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import networks as ppo_networks
    from flax import linen

    from benchmarks.time_to_target import _brax_params_to_rollout, _conversion_error

    obs_dim, act_dim = 24, 2
    clipped = functools.partial(running_statistics.normalize, max_abs_value=10.0)

    def networks(activation):
        return ppo_networks.make_ppo_networks(
            obs_dim, act_dim, clipped, policy_hidden_layer_sizes=(16, 8), activation=activation
        )

    nets = networks(linen.relu)
    normalizer = running_statistics.init_state(specs.Array((obs_dim,), jax.numpy.float32))
    batch = jax.random.normal(jax.random.PRNGKey(1), (64, obs_dim)) * 2.0 + 1.0
    normalizer = running_statistics.update(normalizer, batch)  # a mean and std that are not 0 and 1
    policy = nets.policy_network.init(jax.random.PRNGKey(2))
    params = (normalizer, policy)
    converted = _brax_params_to_rollout(normalizer, policy, act_dim)
    assert [k.shape for k, _ in converted[0]] == [(obs_dim, 16), (16, 8), (8, act_dim)]
    assert _conversion_error(ppo_networks.make_inference_fn(nets), params, converted, obs_dim) < 1e-5
    # Brax's default activation (swish) is not what the rollout computes: the check must say so.
    swish = ppo_networks.make_inference_fn(networks(linen.swish))
    assert _conversion_error(swish, params, converted, obs_dim) > 1e-3


def test_scenarios_measured_later_join_the_kept_results_in_evals_order(tmp_path, monkeypatch):
    """benchmarks.evaluation --scenario: the new entries replace or join the kept ones, in eval.py's order, and the
    file says which were measured later, by which command (the rendered table names them under it)."""
    from benchmarks import evaluation

    monkeypatch.setattr(evaluation, "RESULTS_DIR", tmp_path)
    kept = {
        "column": "paper policy",
        "machine": {"date_utc": "old"},
        "results": [{"scenario": s} for s in ("flat", "mixed")],
    }
    (tmp_path / "eval_paper.json").write_text(json.dumps(kept))
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.json").write_text(
        json.dumps([{"scenario": "push_any36", "per_lane": [1]}, {"scenario": "flat", "new": 1}])
    )
    path = evaluation.add_scenarios("paper", [out])
    merged = json.loads(path.read_text())
    assert [r["scenario"] for r in merged["results"]] == ["flat", "push_any36", "mixed"]
    assert merged["results"][0] == {"scenario": "flat", "new": 1} and "per_lane" not in merged["results"][1]
    (added,) = merged["added"]
    assert (
        added["scenarios"] == ["push_any36", "flat"] and "machine" in added and merged["machine"] == {"date_utc": "old"}
    )
    assert added["commands"][0] == "python eval.py --policy policies/paper.npz --scenario push_any36 --seeds 100"


def test_the_limit_search_adds_each_knot_for_its_50_ms_from_the_delay_on_and_refits_on_the_best() -> None:
    from benchmarks import limit

    # the push begins LEAD_STEPS = 10 control steps after the copy; with one step of delay the first knot acts at
    # step 11-15, the second at 16-20; 3 knots end after step 25
    k, on = limit.knot_at(np.arange(28), delay=1, knots=3)
    assert on.tolist() == [False] * 11 + [True] * 15 + [False] * 2
    assert k[11:26].tolist() == [0] * 5 + [1] * 5 + [2] * 5
    samples = np.array([[0.0], [1.0], [2.0], [3.0], [10.0]])
    mean, spread = limit.refit(samples, score=np.array([0.0, 5.0, 4.0, 1.0, -1.0]), elite=0.4, floor=0.05)
    assert mean.tolist() == [1.5] and spread.tolist() == [0.5]  # the two best: 1 and 2
    _, floored = limit.refit(samples[:2] * 0 + 1.0, np.array([1.0, 2.0]), elite=0.1, floor=0.05)
    assert floored.tolist() == [0.05]


def test_the_limit_search_refuses_a_scenario_without_one_push_and_a_missing_policy(capsys) -> None:
    from benchmarks import limit

    for argv, message in (
        (["--scenario", "drop3"], "has no push"),
        (["--scenario", "push_sweep"], "one push per seed"),
        (["--policy", "nope.npz"], "no policy file nope.npz"),
        (["--samples", "1"], "--samples must be >= 2"),
    ):
        with pytest.raises(SystemExit):
            limit.main(argv)
        assert message in capsys.readouterr().err
