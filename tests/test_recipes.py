"""The recipes: one command per committed policy, its stages skipped once done and resumed when interrupted, and
the policy stamped with the command that regenerates it (no JAX: the stages here are tiny Python commands)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hopper_mjx import recipes
from hopper_mjx.numpy_policy import NumpyPolicy
from tests.test_eval import write_policy

REPO = recipes.REPO


def _writes(path: str, also: str = "") -> tuple[str, ...]:
    """A stage's args: python -c that appends its argv to {run}/calls.txt and creates `path` (and `also`)."""
    code = (
        "import sys, pathlib; run = pathlib.Path(sys.argv[1]); "
        "open(run / 'calls.txt', 'a').write(' '.join(sys.argv[2:]) + '\\n'); "
        "[(run / p).parent.mkdir(parents=True, exist_ok=True) or (run / p).touch() for p in sys.argv[2:] if '/' in p]"
    )
    return ("-c", code, "{run}", path, *((also,) if also else ()))


def test_a_recipe_skips_done_stages_resumes_an_interrupted_one_and_stamps_its_policy(tmp_path):
    run_dir = tmp_path / "run"
    policy_stage = recipes.Stage(
        "select", ("-c", "import shutil, sys; shutil.copy(sys.argv[1], sys.argv[2])", "{run}/src.npz", "{run}/policy.npz"),
        done="policy.npz",
    )  # fmt: skip
    recipe = recipes.Recipe(
        "toy",
        "a toy",
        (
            recipes.Stage("train", _writes("t/done"), done="t/done", resume=("--resume",), started="t/started"),
            policy_stage,
            recipes.Stage("evaluate", _writes("e/results.json"), done="e/results.json"),
        ),
    )
    (run_dir / "t").mkdir(parents=True)
    (run_dir / "t" / "started").touch()  # an interrupted first stage: it is resumed
    write_policy(run_dir / "src.npz")
    lines: list[str] = []
    times = recipes.run(recipe, run_dir, lines.append)
    assert set(times) == {"train", "select", "evaluate"}
    assert (run_dir / "calls.txt").read_text().splitlines() == ["t/done --resume", "e/results.json"]
    assert "(resuming)" in lines[0] and "[1/3] toy: train" in lines[0]
    meta = NumpyPolicy.load(run_dir / "policy.npz").metadata
    assert meta["note"] == "test"  # what the file held is kept
    assert meta["recipe"]["command"] == "python -m hopper_mjx.recipes toy"
    assert meta["recipe"]["inputs"] == {recipes.MODEL: recipes.sha256(REPO / recipes.MODEL)}
    assert set(meta["recipe"]["stages"]) == {"train", "select", "evaluate"}
    kept = NumpyPolicy.load(run_dir / "src.npz")
    np.testing.assert_array_equal(NumpyPolicy.load(run_dir / "policy.npz").kernels[0], kept.kernels[0])

    again = recipes.run(recipe, run_dir, lines.append)  # everything done: nothing runs again
    assert again == {"train": 0.0, "select": 0.0, "evaluate": 0.0}
    assert len((run_dir / "calls.txt").read_text().splitlines()) == 2


def test_a_failing_stage_stops_the_recipe_and_says_how_to_go_on(tmp_path):
    failing = recipes.Recipe("toy", "a toy", (recipes.Stage("train", ("-c", "raise SystemExit(3)"), done="x"),))
    with pytest.raises(recipes.RecipeError, match=r"stage 'train' of recipe 'toy' failed \(exit 3\).*run `python -m"):
        recipes.run(failing, tmp_path, lambda line: None)
    silent = recipes.Recipe("toy", "a toy", (recipes.Stage("train", ("-c", "pass"), done="x"),))
    with pytest.raises(recipes.RecipeError, match="failed"):  # exit 0 but nothing written: not done
        recipes.run(silent, tmp_path, lambda line: None)


def test_the_committed_recipes_chain_their_stages_through_the_run_directory():
    """Each recipe trains, selects on validation seeds into {run}/policy.npz, and evaluates that file."""
    for recipe in recipes.RECIPES.values():
        names = [s.name for s in recipe.stages]
        assert names == ["train", "select", "evaluate"], recipe.name
        train, select, evaluate = recipe.stages
        assert select.done == recipe.policy and "{run}/train" in select.args and "{run}/policy.npz" in evaluate.args
        assert "hopper_mjx.training.selection" in select.args and "eval.py" in evaluate.args
        assert train.args[:3] == ("train.py", "--preset", recipe.name) and train.resume == ("--resume",)
        assert all((REPO / path).is_file() for path in recipe.inputs)


def test_the_list_names_every_recipe_and_an_unknown_one_is_refused():
    listed = subprocess.run([sys.executable, "-m", "hopper_mjx.recipes", "--list"], capture_output=True, text=True)
    assert listed.returncode == 0
    for name in recipes.RECIPES:
        assert f"python -m hopper_mjx.recipes {name}" in listed.stdout
    bad = subprocess.run([sys.executable, "-m", "hopper_mjx.recipes", "nope"], capture_output=True, text=True)
    assert bad.returncode == 2 and "invalid choice: 'nope'" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    assert json.loads(json.dumps(recipes.record(recipes.RECIPES["paper"], REPO / "runs")))["name"] == "paper"


def test_the_stages_run_with_xlas_cpu_instruction_set_pinned_and_a_conflicting_pin_is_refused(monkeypatch, tmp_path):
    monkeypatch.setattr(recipes.platform, "machine", lambda: "x86_64")
    env = recipes.stage_env({"XLA_FLAGS": "--xla_force_host_platform_device_count=2", "HOME": "/h"})
    assert env["XLA_FLAGS"] == f"--xla_force_host_platform_device_count=2 {recipes.ISA_FLAG}" and env["HOME"] == "/h"
    assert recipes.stage_env({"XLA_FLAGS": recipes.ISA_FLAG})["XLA_FLAGS"] == recipes.ISA_FLAG  # not twice
    with pytest.raises(recipes.RecipeError, match="XLA_FLAGS sets --xla_cpu_max_isa"):
        recipes.stage_env({"XLA_FLAGS": "--xla_cpu_max_isa=AVX512F"})
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    code = "import os, sys; open(sys.argv[1], 'w').write(os.environ['XLA_FLAGS'])"
    shows = recipes.Recipe("toy", "a toy", (recipes.Stage("train", ("-c", code, "{run}/flags"), done="flags"),))
    recipes.run(shows, tmp_path, lambda line: None)
    assert (tmp_path / "flags").read_text() == recipes.ISA_FLAG  # what a stage's own process sees
    assert recipes.machine()["xla_flags"] == recipes.ISA_FLAG
    monkeypatch.setattr(recipes.platform, "machine", lambda: "arm64")  # the flag's values are x86's
    assert "XLA_FLAGS" not in recipes.stage_env({})


COMMITTED = sorted((REPO / "policies").glob("*.npz"))


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: p.name)
def test_every_committed_policy_names_the_recipe_that_regenerates_it_from_the_repository(path):
    """policies/NAME.npz records `python -m hopper_mjx.recipes NAME`, whose every input is a tracked file that still
    has the sha256 it had when the policy was made, and whose stages are the recipe's own."""
    tracked = set(subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True).stdout.split())
    meta = NumpyPolicy.load(path).metadata
    assert "recipe" in meta, f"{path.name} records no recipe"
    recipe = recipes.RECIPES[meta["recipe"]["name"]]
    assert recipe.name == path.stem and meta["recipe"]["command"] == recipe.command
    assert list(meta["recipe"]["stages"]) == [s.name for s in recipe.stages]
    for file, digest in meta["recipe"]["inputs"].items():
        assert file in tracked and recipes.sha256(REPO / file) == digest, file
    assert meta["model_sha256"] == recipes.sha256(REPO / recipes.MODEL)
    assert recipes.ISA_FLAG in meta["recipe"]["machine"]["xla_flags"].split()  # made under the pin


@pytest.mark.slow  # compiles a tiny paper-preset training step in a subprocess (~2-4 min on 2 cores)
def test_a_recipes_first_stage_runs_from_an_empty_directory_and_resumes(tmp_path):
    """The paper recipe's training stage as committed, made tiny, from nothing; then, its policy removed as if
    killed before the export, run again: it resumes with its own flags plus --resume (train.py accepts them)."""
    from tests.test_training import TINY

    train = recipes.RECIPES["paper"].stages[0]
    tiny = recipes.Stage(
        train.name,
        (*train.args, "--train.iterations", "2", *TINY),
        done="train/policy.npz",  # TINY validates never: the run exports policy.npz once, at the end
        resume=train.resume,
        started=train.started,
    )
    recipe = recipes.Recipe("paper", "tiny", (tiny,))
    run_dir = tmp_path / "empty"
    lines: list[str] = []
    recipes.run(recipe, run_dir, lines.append)
    stored = json.loads((run_dir / "train" / "config.json").read_text())
    assert stored["config"]["env"]["reward"] == "steady" and stored["config"]["train"]["lanes"] == 8
    assert NumpyPolicy.load(run_dir / "train" / "policy.npz").metadata["iterations"] == 2
    (run_dir / "train" / "policy.npz").unlink()
    recipes.run(recipe, run_dir, lines.append)
    assert "(resuming)" in lines[-2] and (run_dir / "train" / "policy.npz").is_file()


@pytest.mark.slow  # trains each recipe to its chosen checkpoint: ~4 (paper), ~9 (robust), ~8 (beyond) min on 2 cores
@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: p.name)
def test_the_recipes_training_retraces_the_committed_policy_bit_for_bit(path, tmp_path):
    """The committed file is its recipe's output: the training stage as committed, run to the checkpoint the
    selection chose (validation off: it reads the learner, never changes it), exports the same arrays to the
    last bit. Code that only moves float rounding fails this, as does another instruction set (recipes.ISA_FLAG).
    Skipped on another kind of CPU than the one that made the file: there no pin found so far keeps the floats
    (docs/results.md, caveats)."""
    meta = NumpyPolicy.load(path).metadata
    here, there = recipes.machine(), meta["recipe"]["machine"]
    if any(here[k] != there.get(k) for k in ("arch", "cpu", "isa")):
        pytest.skip(f"{path.name} was made on {there}, this host is {here}: bit for bit only on the same kind of CPU")
    train = recipes.RECIPES[path.stem].stages[0]
    step = meta["selection"]["iteration"]
    args = [*train.argv(tmp_path, False), "--train.iterations", str(step), "--train.eval-every", "0", "--no-progress"]
    done = subprocess.run(args, cwd=REPO, env=recipes.stage_env(), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    made, committed = np.load(tmp_path / "train" / "policy.npz"), np.load(path)
    assert set(made.files) == set(committed.files)
    differ = [k for k in committed.files if k != "metadata" and not np.array_equal(made[k], committed[k])]
    assert not differ, f"{path.name}: {differ} differ from its recipe's training here ({here}; made on {there})"
