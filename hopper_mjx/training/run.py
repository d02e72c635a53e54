"""The host side of training: progress bar, CSV and TensorBoard logs, checkpoints, the final policy export."""

from __future__ import annotations

import csv
import math
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh

from hopper_mjx.config import Config
from hopper_mjx.ddpg import deployed_actor
from hopper_mjx.numpy_policy import NumpyPolicy
from hopper_mjx.training import TrainState, checkpoint, make_train, parallel

POLICY_FILE = "policy.npz"  # the exported actor: the best on validation when train.eval_every > 0, else the last
LAST_POLICY_FILE = "policy_last.npz"  # with validation on: the last iteration's actor


class MetricsLog:
    """Appends one row per log interval to metrics.csv and a TensorBoard event file in the run directory."""

    def __init__(self, run_dir: Path, enabled: bool = True) -> None:
        self.enabled = enabled
        self.path = run_dir / "metrics.csv"
        self.columns: list[str] | None = None
        self.writer = None
        if enabled:
            from tensorboardX import SummaryWriter

            self.writer = SummaryWriter(str(run_dir / "tensorboard"))
            if self.path.is_file():
                with self.path.open() as f:
                    header = f.readline().strip()
                self.columns = header.split(",") if header else None

    def write(self, row: dict[str, float]) -> None:
        if not self.enabled:
            return
        if self.columns is None:
            self.columns = list(row)
            with self.path.open("w", newline="") as f:
                csv.writer(f).writerow(self.columns)
        with self.path.open("a", newline="") as f:
            csv.writer(f).writerow([row.get(c, "") for c in self.columns])
        for name, value in row.items():
            if name != "iteration" and isinstance(value, float | int) and math.isfinite(value):
                self.writer.add_scalar(name, value, int(row["env_steps"]))
        self.writer.flush()

    def truncate_after(self, iteration: int) -> float:
        """On resume from checkpoint `iteration`: drop the rows logged after it (the run logs them again) and
        return the last kept row's wall_s (s), so the wall-clock goes on from there instead of from 0."""
        if not self.enabled or not self.path.is_file() or self.columns is None:
            return 0.0
        with self.path.open(newline="") as f:
            kept = [row for row in csv.DictReader(f) if int(row["iteration"]) <= iteration]
        with self.path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.columns)
            writer.writeheader()
            writer.writerows(kept)
        return float(kept[-1]["wall_s"]) if kept else 0.0

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


class Window:
    """Sums of the iteration metrics since the last log line, turned into per-episode means."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.iterations = 0
        self.timed_iterations = 0  # iterations whose wall time counts (not the one that compiled)
        self.seconds = 0.0

    def add(self, metrics: dict[str, Any], seconds: float | None) -> None:
        """Add one iteration's metrics; `seconds` None for an iteration that included compilation."""
        for k, v in metrics.items():
            self.sums[k] = self.sums.get(k, 0.0) + float(v)
        self.iterations += 1
        if seconds is not None:
            self.timed_iterations += 1
            self.seconds += seconds

    def summary(self, cfg: Config) -> dict[str, float]:
        n, s = max(self.iterations, 1), self.sums
        episodes = s.get("episodes", 0.0)
        per_episode = (lambda k: s.get(k, 0.0) / episodes) if episodes else (lambda k: float("nan"))
        steps = self.timed_iterations * cfg.train.lanes * cfg.train.env_steps_per_iter
        timed = self.seconds if self.timed_iterations else float("nan")
        out = {
            "env_steps_per_s": steps / timed if timed else float("nan"),
            "updates_per_s": self.timed_iterations * cfg.train.updates_per_iter / timed if timed else float("nan"),
            "episodes": episodes,
            "mean_return": per_episode("episode_return"),
            "mean_episode_s": per_episode("episode_length") * cfg.env.control_dt,
            "hops_per_episode": per_episode("episode_hops"),
            "falls": s.get("falls", 0.0),
            "nonfinite": s.get("nonfinite", 0.0),
        }
        for k, v in s.items():
            if k.startswith(("reward/", "learn/")) or k in ("reward", "noise_sigma"):
                out[k] = v / n
        return out


def train(
    cfg: Config,
    run_dir: str | Path,
    command: str,
    resume: bool = False,
    show_progress: bool = True,
    mesh: Mesh | None = None,
) -> tuple[TrainState, Path | None]:
    """Run (or resume) training; checkpoints every `checkpoint_every` iterations; returns the state and the policy path.

    With a `mesh` the lanes are split over its devices (hopper_mjx.training.parallel). With several processes,
    every process saves its own shards into the one orbax checkpoint; only process 0 writes the config,
    the logs and the exported policy, and shows progress.
    """
    run_dir = Path(run_dir)
    is_writer = parallel.is_main_process()
    trainer = make_train(cfg, mesh=mesh)
    validate = _validator(cfg, is_writer)  # before anything is written: a bad eval_scenario stops here
    if resume:
        abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(cfg.train.seed))
        if trainer.shardings is not None:
            abstract = parallel.with_shardings(abstract, trainer.shardings)
        state, step = checkpoint.restore(run_dir, abstract)
        if is_writer:
            print(f"resumed {run_dir} at iteration {step}")
    else:
        state = trainer.init(jax.random.PRNGKey(cfg.train.seed))
        if is_writer:
            checkpoint.save_config(run_dir, cfg, command)
    start = int(state.iteration)
    mngr = checkpoint.manager(run_dir, cfg.train.keep_checkpoints)
    log = MetricsLog(run_dir, enabled=is_writer)
    iteration = parallel.compile_in_step(trainer.iteration, state)
    total = cfg.train.iterations
    best = _best_validation(run_dir / POLICY_FILE) if resume and validate else None
    wall_before = log.truncate_after(start) if resume else 0.0  # s spent before this process
    window, started, last = Window(), time.time() - wall_before, None
    progress = _progress(show_progress and is_writer)
    stop = None  # (iteration, survival, drift m) of the validation that reached train.stop_at_survival (and drift)

    def export(path: Path, extra: dict) -> Path:
        counters = {"iterations": int(state.iteration), "env_steps": int(state.env_steps)}
        args = (deployed_actor(state.ddpg, cfg.ddpg), state.ddpg.normalizer, cfg, path, command)
        return checkpoint.export_policy(*args, counters | extra)

    with progress:
        task = progress.add_task("compiling", total=total, completed=start, stats="first iteration compiles the step")
        for it in range(start, total):
            tick = time.time()
            state, metrics = iteration(state)
            metrics = jax.device_get(metrics)
            window.add(metrics, time.time() - tick if it > start else None)
            done = it + 1
            if done % cfg.train.log_every == 0 or done == total:
                row = {"iteration": done, "env_steps": int(state.env_steps), "wall_s": time.time() - started}
                row.update(window.summary(cfg))
                if validate is not None:
                    row.update(VALIDATION_COLUMNS)  # every row has the columns: metrics.csv's header is the first's
                    if done % cfg.train.eval_every == 0 or done == total:
                        progress.update(task, description="validating")
                        result = validate(state.ddpg, done)
                        row.update(result.row())
                        if _better(result, best):
                            best = {"iteration": done, "survival": result.survival, "time_up_s": result.time_up_s,
                                    "drift_m": result.drift_m}  # fmt: skip
                            export(run_dir / POLICY_FILE, {"validation": best})
                        drift_ok = cfg.train.stop_at_drift == 0 or result.drift_m <= cfg.train.stop_at_drift
                        if 0 < cfg.train.stop_at_survival <= result.survival and drift_ok:
                            stop = (done, result.survival, result.drift_m)
                log.write(row)
                last = row
                progress.update(task, completed=done, description="training", stats=_stats(row))
                window = Window()
            else:
                progress.update(task, completed=done)
            if done % cfg.train.checkpoint_every == 0 or done == total or stop is not None:
                checkpoint.save(mngr, done, state)
            if stop is not None:
                break
    log.close()
    if stop is not None and is_writer:
        drift = f", drift {stop[2]:.2f} m <= train.stop_at_drift {cfg.train.stop_at_drift:g}"
        print(
            f"stopped at iteration {stop[0]} of {total}: validation {stop[1]:.0%} of {cfg.train.eval_seeds} seeds "
            f">= train.stop_at_survival {cfg.train.stop_at_survival:g}{drift if cfg.train.stop_at_drift else ''}"
        )
    if last is not None and is_writer:
        print("last log:", _stats(last))
    policy = None
    if is_writer:
        if validate is None:
            policy = export(run_dir / POLICY_FILE, {})
        else:
            export(run_dir / LAST_POLICY_FILE, {})
            policy = run_dir / POLICY_FILE
            print(
                f"best validation: {best['survival']:.0%} of {cfg.train.eval_seeds} seeds survive "
                f"{cfg.train.eval_duration_s:g} s of {cfg.train.eval_scenario}, at iteration {best['iteration']} -> {policy}"
            )
        print(f"checkpoints: {run_dir / checkpoint.CHECKPOINT_DIR}  policy: {policy}")
    return state, policy


def _better(result: Any, best: dict | None) -> bool:
    """Whether a validation beats the best so far: more seeds survive, or as many while drifting no farther (on a
    tie, the later checkpoint, trained longer)."""
    if best is None or result.survival != best["survival"]:
        return best is None or result.survival > best["survival"]
    return not result.drift_m > best.get("drift_m", math.nan)  # a NaN drift (none measured) never loses the tie


VALIDATION_COLUMNS = {
    "val/survival": math.nan,
    "val/time_up_s": math.nan,
    "val/hops": math.nan,
    "val/drift_m": math.nan,
    "val/seconds": math.nan,
}


def _validator(cfg: Config, is_writer: bool) -> Any:
    """The validation rollout when train.eval_every asks for one (one process only: it runs on the host's
    first device), else None."""
    if not cfg.train.eval_every or not is_writer:
        return None
    if jax.process_count() > 1:
        print("note: validation (train.eval_every) runs only in single-process training; skipped")
        return None
    from hopper_mjx.training.validation import Validator  # the evaluation stack, only when asked for

    return Validator(cfg)


def _best_validation(policy: Path) -> dict | None:
    """The validation record of the best policy a resumed run has exported so far, if any."""
    if not policy.is_file():
        return None
    record = NumpyPolicy.load(policy).metadata.get("validation")
    return record if isinstance(record, dict) and "survival" in record else None


def export_from_checkpoint(run_dir: str | Path, out: str | Path | None, command: str) -> Path:
    """`train.py --export RUN_DIR`: write the newest checkpoint's policy to policy.npz."""
    cfg, state, step = checkpoint.restore_run(run_dir)
    out = Path(out) if out else Path(run_dir) / POLICY_FILE
    return checkpoint.export_policy(
        deployed_actor(state.ddpg, cfg.ddpg),
        state.ddpg.normalizer,
        cfg,
        out,
        command,
        {"iterations": step, "env_steps": int(state.env_steps)},
    )


def _stats(row: dict[str, float]) -> str:
    fmt = lambda v, spec: "-" if not np.isfinite(v) else format(v, spec)  # noqa: E731
    return (
        f"{fmt(row['env_steps_per_s'], ',.0f')} env steps/s | episodes {row['episodes']:.0f} | "
        f"return {fmt(row['mean_return'], '.1f')} | hops/episode {fmt(row['hops_per_episode'], '.1f')} | "
        f"episode {fmt(row['mean_episode_s'], '.2f')} s"
        + (f" | validation {row['val/survival']:.0%}" if np.isfinite(row.get("val/survival", np.nan)) else "")
        + (f", drift {row['val/drift_m']:.2f} m" if np.isfinite(row.get("val/drift_m", np.nan)) else "")
    )


def _progress(enabled: bool) -> Any:
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        TextColumn("{task.fields[stats]}"),
        disable=not enabled,
    )
