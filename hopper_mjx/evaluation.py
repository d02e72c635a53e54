"""The evaluation engine: run scenarios on many seeds in parallel lanes and measure what the paper reports.

One jitted rollout per (config, lanes): a `lax.while_loop` over chunks of a `lax.scan` of `env.step`, which
stops early once every lane has ended. The policy's weights, the seeds and the disturbance schedules are
arguments (data), so every scenario reuses the compiled rollout. Each lane counts only its first episode:
the env auto-resets a lane that ends, and the rollout masks everything after that first `done`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import importlib
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from hopper_mjx import controllers as ctl
from hopper_mjx import disturbances as dist
from hopper_mjx.config import Config, ConfigError, DisturbanceConfig, EnvConfig, config_from_dict, replace
from hopper_mjx.env import ACTION_DIM, HopperEnv
from hopper_mjx.memory import HEADROOM, available_bytes, check_fits, tree_bytes
from hopper_mjx.numpy_policy import NumpyPolicy, PolicyFileError, mlp_forward
from hopper_mjx.reports import format_table, write_results  # noqa: F401  (re-exported for eval.py)
from hopper_mjx.robot import model_sha256
from hopper_mjx.scenarios import FALLS, NOT_IN_PAPER, SURVIVES, Disturbance, Scenario
from hopper_mjx.signals import OBS_DIM, OBS_NAMES
from hopper_mjx.traces import Trace
from hopper_mjx.versions import installed_versions

FIRST_EVAL_SEED = 1_000_000  # training seeds start at 0; evaluation seeds never overlap them
CONTROLLERS = ("none", "baseline")  # without a policy
LEARNED = ("policy", "residual")  # flight controllers that use the policy's action (residual: baseline + action)
RECORD_LANES = 4  # lanes whose trajectories are kept for figures and video
CHUNK_STEPS = 50  # control steps per while-loop chunk (0.5 s): the rollout can stop after any chunk
SATURATION_TOL = 1e-4  # a torque within this fraction of its limit counts as saturated
TORQUES = ("t1", "t2", "t3")
ENV_FIELDS_FROM_POLICY = (
    "control_dt",
    "reward",
    "obs_frame",
    "policy_in_all_phases",
    "max_leg_tilt",
    "min_torso_height",
)


class EvalError(Exception):
    """A user-facing problem (bad seed, policy, checkpoint); the message is one line that says what to do."""


def enable_compilation_cache(path: str | Path) -> None:
    """Keep compiled rollouts on disk: a second run of the same config skips most of the 20-60 s compile."""
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)


# ----- configuration, seeds, policies -----


def eval_config(controller: str, duration_s: float, base: Config | None = None) -> Config:
    """The config of an evaluation: `base`'s robot and controllers, no random disturbances, default initial states."""
    if controller not in CONTROLLERS + LEARNED:
        raise EvalError(f"controller must be one of {', '.join(CONTROLLERS + LEARNED)}, got {controller!r}")
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise EvalError(f"--duration-s must be a positive number of seconds, got {duration_s}")
    base = base or Config()
    defaults = EnvConfig()
    try:
        cfg = replace(
            base,
            env={
                "episode_s": float(duration_s),
                "flight_controller": controller,
                "actuators_off": controller == "none",  # the paper's passive drop: T1 = T2 = T3 = 0
                "init_tilt_deg": defaults.init_tilt_deg,
                "init_speed": defaults.init_speed,
                "init_yaw_deg": defaults.init_yaw_deg,
                "init_arm_deg": defaults.init_arm_deg,
                "drop_height_min": defaults.drop_height_min,
                "drop_height_max": defaults.drop_height_max,
            },
        )
        cfg.n_substeps  # noqa: B018 -- validates control_dt against the timestep
    except ConfigError as error:
        raise EvalError(str(error)) from None
    return dataclasses.replace(cfg, disturbances=DisturbanceConfig())


def check_seeds(first_seed: int, seeds: int) -> None:
    """Evaluation seeds must not overlap training's (which start at 0)."""
    if first_seed < FIRST_EVAL_SEED:
        raise EvalError(
            f"--seed must be >= {FIRST_EVAL_SEED:,} so evaluation never reuses training seeds, got {first_seed}"
        )
    if seeds < 1:
        raise EvalError(f"--seeds must be >= 1, got {seeds}")
    if first_seed + seeds > 2**32:
        raise EvalError(f"seeds are 32-bit: --seed {first_seed} + --seeds {seeds} passes 2**32")


def check_policy(policy: NumpyPolicy, source: str) -> NumpyPolicy:
    """The actor must read this env's 24 observations in Table 1's order and output (T2, T3)."""
    if policy.obs_dim != OBS_DIM or policy.action_dim != ACTION_DIM:
        raise EvalError(
            f"{source}: the policy maps {policy.obs_dim} observations to {policy.action_dim} actions; "
            f"this env needs {OBS_DIM} -> {ACTION_DIM}"
        )
    if tuple(policy.obs_names) != OBS_NAMES:
        raise EvalError(f"{source}: the policy's observation names differ from Table 1's order in hopper_mjx.signals")
    return policy


def load_policy(path: str | Path) -> NumpyPolicy:
    """Read `policy.npz` (from `checkpoint.export_policy`) and check it fits this env."""
    try:
        policy = NumpyPolicy.load(path)
    except PolicyFileError as error:
        raise EvalError(str(error)) from None
    return check_policy(policy, str(path))


def load_checkpoint_policy(directory: str | Path) -> NumpyPolicy:
    """The newest checkpoint's policy, through the training package's `checkpoint.load_policy_from_checkpoint`."""
    directory = Path(directory)
    if not directory.is_dir():
        raise EvalError(f"no checkpoint directory at {str(directory)!r}")
    try:
        module = importlib.import_module("hopper_mjx.checkpoint")
    except ImportError:
        module = None
    load = getattr(module, "load_policy_from_checkpoint", None)
    if load is None:
        raise EvalError(
            "--checkpoint needs the training module (hopper_mjx.checkpoint.load_policy_from_checkpoint), "
            "which is not installed here; pass an exported --policy policy.npz instead"
        )
    try:
        policy = load(directory)
    except (OSError, ValueError, KeyError, RuntimeError) as error:  # checkpoint.CheckpointError is a RuntimeError
        raise EvalError(f"cannot load a policy from checkpoint {str(directory)!r}: {error}") from None
    if isinstance(policy, (str, Path)):
        return load_policy(policy)
    if not isinstance(policy, NumpyPolicy):
        raise EvalError(f"load_policy_from_checkpoint returned {type(policy).__name__}, expected a NumpyPolicy")
    return check_policy(policy, str(directory))


def config_from_policy(policy: NumpyPolicy, log: Callable[[str], None] = print) -> Config:
    """The robot, controller and env settings the policy was trained with (metadata['config']), else defaults.

    Evaluating a policy on other physics or gains than it learned on would mislead, so use its own where given.
    """
    stored = policy.metadata.get("config") if isinstance(policy.metadata, dict) else None
    if not isinstance(stored, dict):
        log("note: the policy file carries no training config; evaluating with the default config")
        return Config()
    try:
        trained = config_from_dict(stored)
    except (ConfigError, TypeError, ValueError) as error:
        log(f"note: the policy's training config does not apply here ({error}); evaluating with the default config")
        return Config()
    default = Config()
    xml = trained.robot.xml_path if Path(trained.robot.xml_path).is_file() else default.robot.xml_path
    trained_sha = policy.metadata.get("model_sha256")
    if trained_sha is not None and trained_sha != model_sha256(xml):
        log(
            f"note: the MJCF at {xml} is not the one the policy was trained on (its sha256 differs); its results may not hold"
        )
    trained_engine = policy.metadata.get("engine_versions")
    if isinstance(trained_engine, dict) and trained_engine != installed_versions():
        now = ", ".join(f"{k} {v}" for k, v in installed_versions().items())
        then = ", ".join(f"{k} {v}" for k, v in trained_engine.items())
        log(f"note: the policy learned on {then}; this is {now}; its results may not hold")
    env = {k: getattr(trained.env, k) for k in ENV_FIELDS_FROM_POLICY}
    if trained.env.flight_controller in LEARNED:
        env["flight_controller"] = trained.env.flight_controller
    robot = dataclasses.replace(trained.robot, xml_path=xml)
    cfg = replace(dataclasses.replace(default, robot=robot, controller=trained.controller), env=env)
    scale = np.asarray(policy.action_scale, np.float64)
    if not np.allclose(scale, cfg.controller.arm_torque_limit):
        log(
            f"note: policy action_scale {scale.tolist()} N*m differs from arm_torque_limit {cfg.controller.arm_torque_limit}"
        )
    return cfg


def learned_controller(cfg: Config) -> str:
    """How a policy's action drives the arms in flight: as trained ('policy' or 'residual'), else 'policy'."""
    return cfg.env.flight_controller if cfg.env.flight_controller in LEARNED else "policy"


def policy_params(policy: NumpyPolicy | None) -> tuple | None:
    """The actor as a pytree of arrays: an argument of the jitted rollout, so new weights do not recompile."""
    if policy is None:
        return None
    layers = tuple((jnp.asarray(k), jnp.asarray(b)) for k, b in policy.layers)
    return layers, jnp.asarray(policy.obs_mean), jnp.asarray(policy.obs_var), jnp.float32(policy.obs_clip)


def schedule_for(plan: Sequence[Disturbance]) -> dist.Schedule:
    """Per-lane schedules from per-lane disturbances (each distinct one validated once by `fixed_schedule`)."""
    unique = list(dict.fromkeys(plan))
    try:
        one = [dist.fixed_schedule(1, **d.kwargs()) for d in unique]
    except ConfigError as error:
        raise EvalError(str(error)) from None
    index = np.asarray([unique.index(d) for d in plan]) if len(unique) > 1 else np.zeros(len(plan), int)
    stacked = jax.tree.map(lambda *x: jnp.concatenate(x), *one)
    return jax.tree.map(lambda x: x[index], stacked)


# ----- the compiled rollout -----


@dataclass
class Rollout:
    """A compiled rollout for one (config, lanes, recorded lanes): `run(params, seeds, schedule, record)`."""

    env: HopperEnv
    lanes: int
    record: int
    steps: int  # control steps per episode
    run: Callable
    called: bool = False  # compiled already (for the progress message)


@functools.lru_cache(maxsize=8)
def get_rollout(cfg: Config, lanes: int, record: int = RECORD_LANES) -> Rollout:
    """Build (once per config and lane count, shared by every caller in the process) the jitted rollout."""
    env = HopperEnv(cfg)
    ids = env.robot.ids
    steps = cfg.episode_steps
    chunk = min(CHUNK_STEPS, steps)
    chunks = -(-steps // chunk)
    limits = jnp.asarray([cfg.controller.fourlink_torque_limit] + [cfg.controller.arm_torque_limit] * 2)
    height = jax.vmap(dist.height_above_ground)

    def act(params: tuple | None, obs: jax.Array) -> jax.Array:
        if params is None:  # 'none' / 'baseline': the env ignores the action
            return jnp.zeros((lanes, ACTION_DIM))
        layers, mean, var, clip = params
        return mlp_forward(layers, mean, var, clip, obs, jnp)

    def reset(seeds: jax.Array, schedule: dist.Schedule) -> tuple:
        keys = jax.vmap(jax.random.PRNGKey)(seeds)
        # One single-lane reset per seed, so lane i depends on seed i only (not on the lane count).
        one = jax.vmap(lambda k, s: env.reset(k, 1, jax.tree.map(lambda x: x[None], s)))(keys, schedule)
        state = one.replace(
            lanes=jax.tree.map(lambda x: x[:, 0], one.lanes),
            ranges=jax.tree.map(lambda x: x[0], one.ranges),
            metrics=jax.tree.map(lambda x: x[0], one.metrics),
        )
        pos = ids.sensor(state.lanes.data.sensordata, "torso_pos", 3)
        h = height(pos, state.lanes.ground_pos, state.lanes.ground_quat)
        zeros, zeros3 = jnp.zeros(lanes), jnp.zeros((lanes, 3))
        acc = {
            "alive": jnp.ones(lanes, bool),
            "fell": jnp.zeros(lanes, bool),
            "end_step": jnp.zeros(lanes, jnp.int32),
            "hops": jnp.zeros(lanes, jnp.int32),
            "path": zeros,
            "xy": pos[:, :2],
            "h1": h,
            "h2": h,
            "phase1": state.lanes.phase,
            "apex_sum": zeros,
            "apex_sq": zeros,
            "apex_n": jnp.zeros(lanes, jnp.int32),
            "torque_sq": zeros3,
            "saturated": zeros3,
            "live_steps": jnp.zeros(lanes, jnp.int32),
            "return": zeros,
        }
        return state, acc

    def step(carry: tuple, t: jax.Array, params: tuple | None, record: jax.Array) -> tuple:
        state, acc = carry
        new = env.step(state, act(params, state.obs))
        lane = new.lanes
        done, was = new.done, acc["alive"]
        ending, live = was & done, was & ~done  # after `done` the lane holds a fresh episode: mask it
        pos = ids.sensor(lane.data.sensordata, "torso_pos", 3)
        h = height(pos, lane.ground_pos, lane.ground_quat)
        apex = live & (acc["phase1"] == ctl.FLIGHT) & (acc["h1"] > acc["h2"]) & (acc["h1"] >= h)
        livef = live.astype(jnp.float32)
        torque = lane.torques
        acc = {
            "alive": live,
            "fell": acc["fell"] | (ending & new.terminated),
            "end_step": jnp.where(ending, t + 1, acc["end_step"]),
            "hops": jnp.where(live, lane.hops, acc["hops"]),
            "path": acc["path"] + livef * jnp.linalg.norm(pos[:, :2] - acc["xy"], axis=-1),
            "xy": jnp.where(live[:, None], pos[:, :2], acc["xy"]),
            "h1": jnp.where(live, h, acc["h1"]),
            "h2": jnp.where(live, acc["h1"], acc["h2"]),
            "phase1": jnp.where(live, lane.phase, acc["phase1"]),
            "apex_sum": acc["apex_sum"] + jnp.where(apex, acc["h1"], 0.0),
            "apex_sq": acc["apex_sq"] + jnp.where(apex, acc["h1"] ** 2, 0.0),
            "apex_n": acc["apex_n"] + apex.astype(jnp.int32),
            "torque_sq": acc["torque_sq"] + livef[:, None] * torque**2,
            "saturated": acc["saturated"]
            + livef[:, None] * (jnp.abs(torque) >= limits * (1 - SATURATION_TOL)).astype(jnp.float32),
            "live_steps": acc["live_steps"] + live.astype(jnp.int32),
            "return": acc["return"] + jnp.where(was, lane.reward, 0.0),  # the ending step's reward is kept
        }
        row = jnp.concatenate(
            [
                lane.data.qpos[record],
                lane.data.qvel[record],
                lane.obs[record],
                lane.ground_pos[record],
                lane.ground_quat[record],
                jnp.stack([lane.phase[record], lane.hops[record], h[record], live[record]], axis=-1),
            ],
            axis=-1,
        ).astype(jnp.float32)
        return (new, acc), row

    def run(params: tuple | None, seeds: jax.Array, schedule: dist.Schedule, record: jax.Array) -> tuple:
        state, acc = reset(seeds, schedule)
        width = env.robot.mj_model.nq + env.robot.mj_model.nv + OBS_DIM + 3 + 4 + 4
        rows = jnp.zeros((chunks * chunk, record.shape[0], width), jnp.float32)

        def body(carry: tuple) -> tuple:
            c, state, acc, rows = carry
            ts = c * chunk + jnp.arange(chunk)
            (state, acc), chunk_rows = jax.lax.scan(lambda cr, t: step(cr, t, params, record), (state, acc), ts)
            return c + 1, state, acc, jax.lax.dynamic_update_slice(rows, chunk_rows, (c * chunk, 0, 0))

        def more(carry: tuple) -> jax.Array:
            return (carry[0] < chunks) & jnp.any(carry[2]["alive"])  # stop once every lane has ended

        _, _, acc, rows = jax.lax.while_loop(more, body, (jnp.int32(0), state, acc, rows))
        return acc, rows

    return Rollout(env=env, lanes=lanes, record=min(record, lanes), steps=steps, run=jax.jit(run))


MAX_BATCH = 1024  # lanes per compiled rollout: more gains little on a CPU and costs memory
HOST_BYTES_PER_SEED = 2048  # host memory per seed: its disturbance plan, schedule rows and per-lane results


def rollout_bytes(cfg: Config, lanes: int, record: int) -> int:
    """Memory a rollout of `lanes` lanes needs, bytes: the lane states (x4 for the step's copies and the
    auto-reset) and the recorded rows of `record` lanes over the whole episode."""
    env = HopperEnv(cfg)
    lane = tree_bytes(jax.eval_shape(lambda: env.reset(jax.random.PRNGKey(0), 1).lanes))
    steps = -(-cfg.episode_steps // min(CHUNK_STEPS, cfg.episode_steps)) * min(CHUNK_STEPS, cfg.episode_steps)
    width = env.robot.mj_model.nq + env.robot.mj_model.nv + OBS_DIM + 3 + 4 + 4
    return 4 * lane * lanes + steps * record * width * 4


def lanes_that_fit(cfg: Config, record: int = RECORD_LANES) -> int:
    """The largest batch of lanes (<= MAX_BATCH) whose rollout fits in memory; EvalError when not even one does."""
    one, more = rollout_bytes(cfg, 1, record), rollout_bytes(cfg, 2, record)
    per_lane, fixed = more - one, 2 * one - more
    budget = HEADROOM * available_bytes()
    try:
        check_fits(one, f"a {cfg.env.episode_s:g} s rollout", "shorten --duration-s")
    except ConfigError as error:
        raise EvalError(str(error)) from None
    return int(max(1, min(MAX_BATCH, (budget - fixed) // per_lane)))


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
        out = self.run_plan(scenario, first_seed)
        result = self.summarize(scenario, out)
        trace = out["trace"]
        if scenario.kind == "sweep":
            result, trace = self._refine_sweep(scenario, first_seed, out, result)
        result["wall_s"] = round(time.perf_counter() - start, 2)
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
        result["per_lane"] = {
            "seed": out["seeds"].tolist(),
            "fell": acc["fell"].tolist(),
            "end_time_s": np.round(acc["end_step"] * dt, 4).tolist(),
            "hops": acc["hops"].tolist(),
        }
        return result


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
                from hopper_mjx.figures import scenario_figures  # matplotlib only when figures are asked for

                scenario_figures(trace, out)
    if out is not None:
        write_results(results, out)
    return results, traces
