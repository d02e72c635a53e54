"""One command per committed policy: every stage from an empty run directory, resumable, recorded in the policy.

    python -m hopper_mjx.recipes --list                  # the recipes, their stages and commands
    python -m hopper_mjx.recipes paper                   # -> runs/recipes/paper/policy.npz, then its test seeds
    python -m hopper_mjx.recipes robust --run-dir runs/r # rerun after an interruption: done stages are skipped

A stage is one of the project's own commands (train.py, training.selection, eval.py) run in a subprocess from the
repository's root, with its own progress bar; it is done once the file it writes last exists, so a rerun skips it,
and an interrupted training stage resumes from its newest checkpoint. The policy the recipe exports records the
recipe (its command, every stage's command, and the sha256 of each repository file it read), so
`policies/NAME.npz` names the one command that regenerates it on a clone of this repository.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
MODEL = "models/hopper.xml"
# XLA compiles for the host's CPU, so its instruction set changes how floats round and, over a training run, the
# weights: here (AVX2), capping it at AVX changed 80 of the robust recipe's 84 learner arrays after 25 iterations.
# The recipes pin it to AVX2 (x86 CPUs of the last decade have it), so that a host with AVX-512 compiles for the
# same instructions (whether that is enough there is not measured: docs/results.md).
ISA_FLAG = "--xla_cpu_max_isa=AVX2"


class RecipeError(RuntimeError):
    """A recipe cannot run here, or one of its stages failed; the message says which and what to do."""


@dataclass(frozen=True)
class Stage:
    """One command of a recipe: `python ARGS...` with `{run}` standing for the recipe's run directory."""

    name: str
    args: tuple[str, ...]
    done: str  # the file (under {run}) the stage writes last: once it exists the stage is done
    resume: tuple[str, ...] = ()  # added to `args` when the stage was interrupted (its `started` exists)
    started: str = ""  # a path (under {run}) that exists once the stage has begun

    def argv(self, run: Path, interrupted: bool) -> list[str]:
        """The command line, with the run directory filled in (and `resume` when it was interrupted)."""
        args = self.args + (self.resume if interrupted else ())
        return [sys.executable, *(a.replace("{run}", str(run)) for a in args)]

    def shown(self, run: Path) -> str:
        """As a user would type it."""
        return " ".join(["python", *(a.replace("{run}", str(run)) for a in self.args)])


@dataclass(frozen=True)
class Recipe:
    """A committed policy's every stage, the stage output that is the policy, and the repository files it reads."""

    name: str
    description: str
    stages: tuple[Stage, ...]
    policy: str = "policy.npz"  # under {run}
    inputs: tuple[str, ...] = (MODEL,)  # repository files the stages read (the package's code aside)

    @property
    def command(self) -> str:
        return f"python -m hopper_mjx.recipes {self.name}"


def _train(preset: str, *flags: str) -> Stage:
    return Stage(
        "train",
        ("train.py", "--preset", preset, "--run-dir", "{run}/train", *flags),
        done="train/policy_last.npz",  # written once the last iteration is done (the run validates)
        resume=("--resume",),  # the same command with --resume: train.py accepts the run's own flags again
        started="train/checkpoints",
    )


MAX_DRIFT = "0.5"  # m over flat ground's 40 s: a committed policy hops in place (issue 45)


def _select(scenarios: str, *flags: str) -> Stage:
    """The checkpoint that held most of `scenarios`' validation seeds, among those that drift <= MAX_DRIFT on flat."""
    args = ("-m", "hopper_mjx.training.selection", "{run}/train", "--scenario", f"{scenarios},flat", "--seeds", "100")
    return Stage("select", (*args, *flags, "--max-drift", MAX_DRIFT, "--export", "{run}/policy.npz"), done="policy.npz")


EVALUATE = Stage(
    "evaluate",  # the README's table: every scenario on the 100 test seeds
    ("eval.py", "--policy", "{run}/policy.npz", "--scenario", "all", "--seeds", "100", "--out", "{run}/eval"),
    done="eval/results.json",
)

RECIPES: dict[str, Recipe] = {
    r.name: r
    for r in (
        Recipe(
            "paper",
            "the paper's split of work, pure DDPG, no disturbances in training; the checkpoint held most "
            "push_random validation seeds among those that hop in place",
            (_train("paper"), _select("push_random"), EVALUATE),
        ),
        Recipe(
            "robust",
            "pure DDPG in the paper's split with pushes, drops and tilts randomized per lane; the checkpoint held "
            "most push_random and push32_dirs validation seeds among those that hop in place",
            (_train("robust"), _select("push_random,push32_dirs", "--steps", "200,225,250,275,300"), EVALUATE),
        ),
        Recipe(
            "beyond",
            "our extension: the robust recipe with a third output added to the jump PD's thrust, learned by the same "
            "DDPG with twice the updates per iteration; the checkpoint held most push_any36, push_random and "
            "push32_dirs validation seeds among those that hop in place",
            (
                _train("beyond"),
                _select("push_any36,push_random,push32_dirs", "--steps", "100,125,150,175,200,225,250,275,300"),
                EVALUATE,
            ),
        ),
    )
}


def stage_env(environ: dict[str, str] | None = None) -> dict[str, str]:
    """The environment a stage runs in: this one, with XLA's CPU instruction set pinned (ISA_FLAG) on x86.

    A max_isa the user set in XLA_FLAGS is refused: the committed policies were made under the pin."""
    environ = dict(os.environ if environ is None else environ)
    flags = environ.get("XLA_FLAGS", "")
    if "--xla_cpu_max_isa" in flags and ISA_FLAG not in flags.split():
        raise RecipeError(f"XLA_FLAGS sets --xla_cpu_max_isa; the recipes pin {ISA_FLAG} (unset yours to run one)")
    if platform.machine().lower() in ("x86_64", "amd64") and ISA_FLAG not in flags.split():
        environ["XLA_FLAGS"] = f"{flags} {ISA_FLAG}".strip()
    return environ


def machine() -> dict[str, str]:
    """The host a policy was made on: bit-for-bit regeneration holds on the same kind (docs/results.md)."""
    return host_cpu() | {"xla_flags": stage_env().get("XLA_FLAGS", "")}


def host_cpu() -> dict[str, str]:
    """This machine's architecture, CPU model and widest vector instruction set (from /proc/cpuinfo where there is
    one): what a float32 result and a timing both depend on."""
    info = {}
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            key, _, value = line.partition(":")
            info.setdefault(key.strip(), value.strip())
    flags = set(info.get("flags", "").split())
    isa = next((name for flag, name in (("avx512f", "AVX-512"), ("avx2", "AVX2"), ("avx", "AVX")) if flag in flags), "")
    cpu = info.get("model name", "")
    if "cpu family" in info:
        cpu += f" (family {info['cpu family']}, model {info.get('model', '?')})"
    return {"arch": platform.machine(), "cpu": cpu, "isa": isa}


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def record(recipe: Recipe, run: Path) -> dict:
    """What a recipe's policy records of it: the command that regenerates it, its stages, the inputs it read."""
    return {
        "name": recipe.name,
        "command": recipe.command,
        "stages": {s.name: s.shown(run) for s in recipe.stages},
        "inputs": {path: sha256(REPO / path) for path in recipe.inputs},
        "machine": machine(),
    }


def stamp(policy: Path, fields: dict) -> None:
    """Add `fields` to a policy file's metadata (the rest of the file unchanged), written atomically."""
    with np.load(policy, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    metadata = json.loads(str(arrays["metadata"])) | fields
    arrays["metadata"] = np.asarray(json.dumps(metadata))
    tmp = policy.with_name(policy.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(policy)


def run(recipe: Recipe, run_dir: Path, log: Callable[[str], None] = print) -> dict[str, float]:
    """Run the recipe's stages that are not done yet, in order; the seconds each took (0 for those skipped)."""
    missing = [p for p in ("train.py", "eval.py", *recipe.inputs) if not (REPO / p).is_file()]
    if missing:
        raise RecipeError(f"recipes run from a clone of the repository; {', '.join(missing)} not found in {REPO}")
    env = stage_env()
    run_dir.mkdir(parents=True, exist_ok=True)
    times: dict[str, float] = {}
    for n, stage in enumerate(recipe.stages, 1):
        head = f"[{n}/{len(recipe.stages)}] {recipe.name}: {stage.name}"
        if (run_dir / stage.done).exists():
            log(f"{head}: done already ({run_dir / stage.done}), skipped")
            times[stage.name] = 0.0
            continue
        interrupted = bool(stage.started) and (run_dir / stage.started).exists()
        log(f"{head}{' (resuming)' if interrupted else ''}: {stage.shown(run_dir)}")
        start = time.perf_counter()
        code = subprocess.run(stage.argv(run_dir, interrupted), cwd=REPO, env=env).returncode
        times[stage.name] = time.perf_counter() - start
        if code != 0 or not (run_dir / stage.done).exists():
            raise RecipeError(
                f"stage {stage.name!r} of recipe {recipe.name!r} failed (exit {code}); fix what it printed and run "
                f"`{recipe.command} --run-dir {run_dir}` again: the stages done are kept"
            )
        log(f"{head}: done in {times[stage.name] / 60:.1f} min")
        if stage.done == recipe.policy:
            stamp(run_dir / recipe.policy, {"recipe": record(recipe, run_dir)})
    return times


def main(argv: list[str] | None = None) -> int:
    from hopper_mjx.cli import OneLineParser

    parser = OneLineParser(prog="python -m hopper_mjx.recipes", description=__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("recipe", nargs="?", choices=list(RECIPES), help="the committed policy to regenerate")
    parser.add_argument("--run-dir", type=Path, help="where every stage writes [default: runs/recipes/RECIPE]")
    parser.add_argument("--list", action="store_true", help="print the recipes, their stages and commands")
    args = parser.parse_args(argv)
    if args.list or args.recipe is None:
        for recipe in RECIPES.values():
            run_dir = Path("runs/recipes") / recipe.name
            print(f"{recipe.name}: {recipe.description}\n  {recipe.command}  (in {run_dir})")
            for stage in recipe.stages:
                print(f"    {stage.name}: {stage.shown(run_dir)}")
        return 0
    recipe = RECIPES[args.recipe]
    run_dir = args.run_dir or Path("runs/recipes") / recipe.name
    start = time.perf_counter()
    try:
        times = run(recipe, run_dir)
    except RecipeError as error:
        print(f"{parser.prog}: error: {error}", file=sys.stderr)
        return 1
    total = time.perf_counter() - start
    (run_dir / "recipe.json").write_text(
        json.dumps({**record(recipe, run_dir), "stage_seconds": times, "seconds": total}, indent=1) + "\n"
    )
    print(
        f"{recipe.name}: every stage done ({total / 60:.1f} min this time) -> {run_dir / recipe.policy}, its test seeds "
        f"in {run_dir / EVALUATE.done}; to commit it: cp {run_dir / recipe.policy} policies/{recipe.name}.npz"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
