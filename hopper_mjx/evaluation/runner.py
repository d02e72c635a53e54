"""Running scenarios on many seeds, batch by batch through the compiled rollout, and measuring what the paper
reports: survival, hops, fall times, apex heights, distances, torques; per group for grouped scenarios."""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from hopper_mjx import control as ctl
from hopper_mjx.config import Config, ConfigError
from hopper_mjx.evaluation.reports import write_results
from hopper_mjx.evaluation.rollout import (
    HOST_BYTES_PER_SEED,
    RECORD_LANES,
    TORQUES,
    get_rollout,
    lanes_that_fit,
    schedule_for,
)
from hopper_mjx.evaluation.scenarios import FALLS, NOT_IN_PAPER, SURVIVES, Disturbance, Scenario
from hopper_mjx.evaluation.setup import FIRST_EVAL_SEED, LEARNED, EvalError, check_seeds, policy_params
from hopper_mjx.evaluation.traces import Trace
from hopper_mjx.memory import check_fits
from hopper_mjx.numpy_policy import NumpyPolicy
from hopper_mjx.sim.signals import OBS_DIM


@contextlib.contextmanager
def _batch_progress(enabled: bool, name: str, total: int) -> Iterator[Callable[[int], None]]:
    """A progress bar over the seeds of a batched scenario (yields `advance(n)`), or nothing."""
    if not enabled:
        yield lambda n: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(
        TextColumn(name), BarColumn(), MofNCompleteColumn(), TextColumn("seeds, ETA"), TimeRemainingColumn()
    ) as bar:
        task = bar.add_task(name, total=total)
        yield lambda n: bar.advance(task, n)


# ----- running scenarios and summarizing them -----


def outcome(survival_rate: float) -> str:
    """'survives' when every seed survived, 'falls' when every seed fell, 'mixed' otherwise."""
    return SURVIVES if survival_rate == 1.0 else FALLS if survival_rate == 0.0 else "mixed"


def _mean(x: np.ndarray) -> float | None:
    return float(np.mean(x)) if x.size else None


class Evaluator:
    """Runs scenarios for one controller/policy on `lanes` seeds each, reusing one compiled rollout.

    The seeds run in batches of `batch` lanes (default: as many as fit in memory, at most MAX_BATCH), so
    20,000 seeds need no more memory than MAX_BATCH; each lane depends on its own seed only, so the
    results are the same as from one batch.
    """

    def __init__(
        self,
        cfg: Config,
        lanes: int,
        policy: NumpyPolicy | tuple | None = None,
        record: int = RECORD_LANES,
        batch: int | None = None,
        progress: bool = False,
    ) -> None:
        """`policy`: a NumpyPolicy, or its `policy_params` (a learner's actor during training), or None."""
        if (policy is None) != (cfg.env.flight_controller not in LEARNED):
            raise EvalError(f"a policy is needed exactly when env.flight_controller is one of {', '.join(LEARNED)}")
        check_seeds(FIRST_EVAL_SEED, lanes)
        if batch is not None and batch < 1:
            raise EvalError(f"the batch of lanes must be >= 1, got {batch}")
        try:
            check_fits(lanes * HOST_BYTES_PER_SEED, f"evaluating {lanes:,} seeds", "ask for fewer --seeds per run")
        except ConfigError as error:
            raise EvalError(str(error)) from None
        self.cfg, self.lanes, self.policy, self.progress = cfg, lanes, policy, progress
        self.batch = min(lanes, batch or lanes_that_fit(cfg, min(record, lanes)))
        self.rollout = get_rollout(cfg, self.batch, min(record, self.batch))
        self.params = policy_params(policy) if isinstance(policy, NumpyPolicy) else policy

    @property
    def duration_s(self) -> float:
        return self.rollout.steps * self.cfg.env.control_dt

    def run_plan(self, scenario: Scenario, first_seed: int, forces: Sequence[float] | None = None) -> dict:
        """One rollout of `scenario` on seeds first_seed .. first_seed + lanes - 1, batch by batch: per-lane
        results and the trace of the recorded lanes (all in the first batch)."""
        seeds = np.arange(first_seed, first_seed + self.lanes)
        plan, groups = scenario.lane_plan(seeds.tolist(), self.duration_s, forces)
        record = [i for i in scenario.record_lanes(self.lanes, self.rollout.record, forces) if i < self.batch] or [0]
        record = record + [record[-1]] * (self.rollout.record - len(record))  # the compiled shape
        parts, rows = [], None
        starts = range(0, self.lanes, self.batch)
        with _batch_progress(self.progress and len(starts) > 1, scenario.name, self.lanes) as bar:
            for start in starts:
                lanes = np.arange(start, min(start + self.batch, self.lanes))
                padded = np.concatenate([lanes, np.full(self.batch - lanes.size, lanes[-1])])  # the last batch
                acc, batch_rows = self.rollout.run(
                    self.params,
                    jnp.asarray(seeds[padded], jnp.uint32),
                    schedule_for([plan[i] for i in padded]),
                    jnp.asarray(record, jnp.int32),
                )
                self.rollout.called = True
                parts.append({k: np.asarray(v)[: lanes.size] for k, v in acc.items()})
                rows = np.asarray(batch_rows) if rows is None else rows
                bar(lanes.size)
        acc = {k: np.concatenate([part[k] for part in parts]) for k in parts[0]}
        values = scenario.group_values(self.lanes, forces)
        labels = tuple(
            f"seed {seeds[i]}" + (f", {scenario.group_key} {values[groups[i]]:g}" if values else "") for i in record
        )
        trace = self._trace(rows[: self.rollout.steps], seeds[record], labels, [plan[i] for i in record])
        trace = dataclasses.replace(
            trace, fell=acc["fell"][record], scenario=scenario.name, description=scenario.description
        )
        return {"seeds": seeds, "groups": np.asarray(groups), "values": values, "acc": acc, "trace": trace}

    def _trace(self, rows: np.ndarray, seeds: np.ndarray, labels: tuple, plan: list[Disturbance]) -> Trace:
        model, ids = self.rollout.env.robot.mj_model, self.rollout.env.robot.ids
        rows = np.swapaxes(rows, 0, 1)  # (R, T, width)
        alive = rows[..., -1] > 0.5
        rows = np.where(alive[..., None], rows, np.nan)
        cut = np.cumsum([model.nq, model.nv, OBS_DIM, 3, 4])
        qpos, qvel, obs, gpos, gquat, rest = np.split(rows, cut, axis=-1)
        ccfg = self.cfg.controller
        return Trace(
            time=(np.arange(rows.shape[1]) + 1) * self.cfg.env.control_dt,
            seeds=seeds,
            labels=labels,
            qpos=qpos,
            qvel=qvel,
            obs=obs,
            ground_pos=gpos,
            ground_quat=gquat,
            phase=rest[..., 0],
            hops=rest[..., 1],
            height=rest[..., 2],
            alive=alive,
            fell=np.zeros(len(seeds), bool),
            events=tuple(d.active() for d in plan),
            arm_dofs=(ids.arm1_dof, ids.arm2_dof),
            torque_limits=(ccfg.fourlink_torque_limit, ccfg.arm_torque_limit, ccfg.arm_torque_limit),
        )

    def run(self, scenario: Scenario, first_seed: int) -> tuple[dict, Trace]:
        """The result entry of one scenario (results.json) and the trace of its recorded lanes."""
        start = time.perf_counter()
        if scenario.kind == "random_sweep":
            result, trace = self._any_moment_sweep(scenario, first_seed)
        else:
            out = self.run_plan(scenario, first_seed)
            result = self.summarize(scenario, out)
            trace = out["trace"]
            if scenario.kind == "sweep":
                result, trace = self._refine_sweep(scenario, first_seed, out, result)
        result["wall_s"] = round(time.perf_counter() - start, 2)
        return result, trace

    def _any_moment_sweep(self, scenario: Scenario, first_seed: int) -> tuple[dict, Trace]:
        """Every seed at one force after another, each pushed at its own moment and heading (the same at every
        force), up the grid until a force fails `sweep_survival`, then up a grid ten times finer from the last one
        that held: the largest force that held with every force below it. The entry's measures and trace are
        that force's (the first force's when none held)."""
        runs: dict[float, tuple[dict, Trace]] = {}

        def holds(force: float) -> bool:
            out = self.run_plan(scenario.at_force(force), first_seed)
            runs[force] = (self.summarize(scenario, out), out["trace"])
            rate = runs[force][0]["survival_rate"]
            if self.progress:
                print(f"  {scenario.name}: {force:.1f} N, survival {rate:.0%}", flush=True)
            return rate >= scenario.sweep_survival - 1e-9

        def climb(forces: Sequence[float]) -> float | None:
            return next((float(f) for f in forces if not holds(float(f))), None)

        grid = np.linspace(*scenario.sweep_forces, scenario.sweep_points)
        failing = climb(grid)
        held = [f for f in runs if f < (failing if failing is not None else np.inf)]
        if held and failing is not None:
            finer = climb(np.linspace(max(held), failing, SWEEP_REFINE + 1)[1:-1])
            failing = failing if finer is None else finer
        best = max((f for f in runs if failing is None or f < failing), default=None)
        shown = best if best is not None else min(runs)
        result, trace = runs[shown]
        result = {**result, "force_n": shown}
        result["groups"] = [{"force_n": f, **_brief(r)} for f, (r, _) in sorted(runs.items())]
        result["max_survivable_force_n"] = best
        result["first_failing_force_n"] = failing
        return result, trace

    def _refine_sweep(self, scenario: Scenario, first_seed: int, first: dict, result: dict) -> tuple[dict, Trace]:
        """Second grid between the last force every seed survived and the next: the threshold to a finer step."""
        curve = result["groups"]
        ok = [g["survival_rate"] == 1.0 for g in curve]
        prefix = ok.index(False) if False in ok else len(ok)  # forces 0 .. prefix-1 all survived
        trace = first["trace"]
        if 0 < prefix < len(curve):
            forces = np.linspace(curve[prefix - 1]["force_n"], curve[prefix]["force_n"], len(curve))
            second = self.run_plan(scenario, first_seed, forces[1:-1])
            curve = sorted(curve + self.summarize(scenario, second)["groups"], key=lambda g: g["force_n"])
            trace = second["trace"]
            ok = [g["survival_rate"] == 1.0 for g in curve]
            prefix = ok.index(False) if False in ok else len(ok)
        result["groups"] = curve
        result["max_survivable_force_n"] = curve[prefix - 1]["force_n"] if prefix else None
        result["first_failing_force_n"] = curve[prefix]["force_n"] if prefix < len(curve) else None
        return result, trace

    def summarize(self, scenario: Scenario, out: dict) -> dict:
        """The paper's measures over all lanes of one rollout, plus per-group ones for grouped scenarios."""
        acc, dt = out["acc"], self.cfg.env.control_dt
        result = {
            "scenario": scenario.name,
            "description": scenario.description,
            "params": scenario.params(),
            "controller": self.cfg.env.flight_controller,
            "seeds": self.lanes,
            "first_seed": int(out["seeds"][0]),
            "duration_s": self.duration_s,
            "paper_outcome": scenario.paper_outcome,
            **_measures(acc, np.ones(self.lanes, bool), dt),
        }
        result["outcome"] = outcome(result["survival_rate"])
        result["agrees_with_paper"] = (
            None if scenario.paper_outcome == NOT_IN_PAPER else result["outcome"] == scenario.paper_outcome
        )
        if out["values"]:
            key = scenario.group_key
            result["groups"] = [
                {key: value, **_measures(acc, out["groups"] == g, dt, brief=True)}
                for g, value in enumerate(out["values"])
                if np.any(out["groups"] == g)
            ]
        torque_rms = np.sqrt(acc["torque_sq"].sum(0) / max(1, acc["live_steps"].sum()))
        saturation = acc["saturated"].sum(0) / max(1, acc["live_steps"].sum())
        for i, name in enumerate(TORQUES):
            result[f"torque_rms_{name}_nm"] = float(torque_rms[i])
            result[f"saturation_{name}"] = float(saturation[i])
        result["arm_max_deg_mean"] = float(np.degrees(acc["arm_max"]).mean())
        pushed = acc["push_phase"] >= 0
        if pushed.any():
            result["by_push_timing"] = push_timing(acc, dt)
        result["per_lane"] = {
            "seed": out["seeds"].tolist(),
            "fell": acc["fell"].tolist(),
            "end_time_s": np.round(acc["end_step"] * dt, 4).tolist(),
            "hops": acc["hops"].tolist(),
            "arm_max_deg": np.round(np.degrees(acc["arm_max"]), 2).tolist(),
            "push_phase": [PHASE_NAMES.get(int(p), "none") for p in acc["push_phase"]],
            "push_since_touchdown_s": np.where(pushed, np.round(acc["push_since_td"] * dt, 4), np.nan).tolist(),
        }
        return result


SWEEP_REFINE = 10  # an any-moment sweep's fine grid: this many steps between the last force held and the first failed


def _brief(result: dict) -> dict:
    """The measures a sweep's curve keeps of one force's entry."""
    return {k: result[k] for k in ("seeds", "survival_rate", "hops_mean", "fall_time_mean_s")}


PHASE_NAMES = {ctl.FLIGHT: "flight", ctl.LANDING: "landing", ctl.TAKEOFF: "takeoff"}
PUSH_TIMING_BIN_S = 0.1  # s, bins of the time from the latest touchdown to the push


def push_timing(acc: dict, dt: float) -> list[dict]:
    """Survival by when in the hop the push began: the time since the latest touchdown, in 0.1 s bins, with the
    phase the push found and how far the arms swung (the lanes of a random-time push meet every part of the hop).
    A push before the first touchdown counts its time from the episode's start."""
    pushed = acc["push_phase"] >= 0
    since = acc["push_since_td"] * dt
    edges = np.arange(0.0, since[pushed].max() + PUSH_TIMING_BIN_S, PUSH_TIMING_BIN_S)
    rows = []
    for lo in edges:
        mask = pushed & (since >= lo - 1e-9) & (since < lo + PUSH_TIMING_BIN_S - 1e-9)
        if not mask.any():
            continue
        phases = acc["push_phase"][mask]
        fell = acc["fell"][mask]
        rows.append(
            {
                "since_touchdown_s": [round(float(lo), 3), round(float(lo + PUSH_TIMING_BIN_S), 3)],
                "seeds": int(mask.sum()),
                "survival_rate": float(1.0 - fell.mean()),
                "in_flight": float((phases == ctl.FLIGHT).mean()),
                "arm_max_deg_mean": float(np.degrees(acc["arm_max"][mask]).mean()),
            }
        )
    return rows


def _measures(acc: dict, mask: np.ndarray, dt: float, brief: bool = False) -> dict:
    """Survival, hops, fall time; with `brief` False also distance, apex height and return (over lanes in `mask`)."""
    fell = acc["fell"][mask]
    fall_times = acc["end_step"][mask][fell] * dt
    out = {
        "survival_rate": float(1.0 - fell.mean()),
        "hops_mean": float(acc["hops"][mask].mean()),
        "fall_time_mean_s": _mean(fall_times),
    }
    if brief:
        return {"seeds": int(mask.sum()), **out}
    n = acc["apex_n"][mask].sum()
    apex_mean = acc["apex_sum"][mask].sum() / n if n else None
    apex_var = acc["apex_sq"][mask].sum() / n - apex_mean**2 if n else None
    out.update(
        hops_before_fall_mean=_mean(acc["hops"][mask][fell]),  # over the lanes that fell; hops_mean is over all
        survived=int((~fell).sum()),
        fell=int(fell.sum()),
        fall_time_min_s=float(fall_times.min()) if fall_times.size else None,
        fall_time_max_s=float(fall_times.max()) if fall_times.size else None,
        distance_m=float(acc["path"][mask].mean()),
        displacement_m=float(np.linalg.norm(acc["xy"][mask], axis=-1).mean()),  # every lane starts at x = y = 0
        apex_height_mean_m=None if apex_mean is None else float(apex_mean),
        apex_height_std_m=None if apex_var is None else float(np.sqrt(max(apex_var, 0.0))),
        apexes=int(n),
        return_mean=float(acc["return"][mask].mean()),
    )
    return out


def evaluate(
    scenarios: Sequence[Scenario],
    evaluator: Evaluator,
    first_seed: int,
    out_dir: str | Path | None = None,
    figures: bool = True,
    log: Callable[[str], None] = print,
    tags: dict | None = None,
) -> tuple[list[dict], dict[str, Trace]]:
    """Run every scenario, log one line each, and (with `out_dir`) write results, traces and figures.

    `tags` are added to every result entry (e.g. which policy file was evaluated).
    """
    check_seeds(first_seed, evaluator.lanes)
    results, traces = [], {}
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    for n, scenario in enumerate(scenarios, 1):
        if not evaluator.rollout.called:
            log(
                f"compiling the rollout ({evaluator.batch} lanes x {evaluator.duration_s:g} s, flight controller "
                f"{evaluator.cfg.env.flight_controller!r}); once per config, cached on disk"
            )
        result, trace = evaluator.run(scenario, first_seed)
        result.update(tags or {})
        results.append(result)
        traces[scenario.name] = trace
        log(
            f"[{n}/{len(scenarios)}] {scenario.name}: survival {result['survival_rate']:.0%}, "
            f"{result['hops_mean']:.1f} hops, {result['wall_s']:.1f} s"
        )
        if out is not None:
            trace.save(out / f"{scenario.name}_trace.npz")
            if figures:
                from hopper_mjx.evaluation.figures import scenario_figures  # matplotlib only when figures are asked for

                scenario_figures(trace, out)
    if out is not None:
        write_results(results, out)
    return results, traces
