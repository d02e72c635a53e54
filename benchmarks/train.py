"""What learning costs over collecting: training env steps/s (with updates) against env-only steps/s, same lanes.

One training iteration (`trainer.iteration`, jitted, input donated) collects K = env_steps_per_iter control
steps on every lane, inserts them into the replay, and runs U = updates_per_iter gradient steps. The env-only
reference is built from the same Trainer pieces (trainer.env, trainer.ddpg.act and the same exploration
noise) and runs the same K control steps per call as a jitted lax.scan, with no replay insert and no update,
so the two differ only by what learning adds. Both are counted in control steps per second (lanes * K / s).
`train.warmup_iters` is set to 0, so every timed iteration runs its updates (update_count proves it).

Also timed, for the breakdown: the backend's bare physics for the same K control periods (from the same
lanes, zero torques, no controllers or resets: share_physics), and the U updates alone (a jitted lax.scan
of trainer.ddpg.update on samples of the replay the warm-up iterations filled); share_env_beyond_physics
(controllers, actor, noise, resets) = env-only - physics, share_other = train - env-only - updates (replay
insert, normalizer, stacking the transitions). Training, env-only, updates and physics are timed in turn,
so ratio_paired (median of per-pair ratios) cancels most of the load drift of a shared machine, ratio_best
(min over min) is the cross-check; `ratio` is train_steps_per_s / env_only_steps_per_s from the medians.

compile_s is trace + lower + XLA compile of the training iteration (a cache load when `compile_cached`);
peak_rss_mb is the child's peak RSS after compiling and warming up training only (before the env-only and
update programs exist; a cold compile peaks about 1 GiB above a cache load); peak_rss_mb_case is the whole case's.

The goals being measured: training keeps at least 60% of env-only throughput (ratio >= 0.6) on the `quick`
and `paper` presets; and (issue 17) training on the fastest backend reaches at least 0.6 of MuJoCo's own C
batch stepping at 128 lanes and 0.75 at 1024 (ratio_to_c). The C reference is timed in the same child and
the same rounds as training: `mujoco.batch.Batch` (one thread per core, same MJCF and lanes) stepping the
K * n_substeps physics steps of an iteration from the warmed-up training lanes' own states, so ratio_to_c
(the median of per-round ratios) does not see the +-25% this machine drifts by between processes.
Every case runs on each --physics backend (default mjx, and mujoco-c through its FFI handler and through the
callback: robot.c_bridge).

    python -m benchmarks.train --quick --json /tmp/t.json   # lanes 64: a smoke run, ~3 min cold cache
    python -m benchmarks.train                              # quick at 128 lanes, paper at 512 (their own)
    python -m benchmarks.train --presets paper --lanes 256 1024

Each (preset, lanes) runs in a child process; one that stops making progress is killed and reported as a hang.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from typing import Any

from benchmarks.harness import (
    CACHE_DIR,
    Benchmark,
    Case,
    Plan,
    enable_compilation_cache,
    main,
    peak_rss_mb,
    progress,
)

GOAL_RATIO = 0.6
GOALS_TO_C = {128: 0.6, 1024: 0.75}  # issue 17: training / MuJoCo's C batch stepping, same lanes and rounds
# robot.physics, with mujoco-c through each bridge (robot.c_bridge): "mujoco-c-ffi" is what `mujoco-c` runs by default
BACKENDS = ("mjx", "mujoco-c-ffi", "mujoco-c-callback")


DEFAULT_PRESETS = ("quick", "paper")
QUICK_LANES = 64
FULL_REPS, QUICK_REPS = 10, 10  # cheap next to the compiles; the load noise here is +-15% per call
FULL_WARMUP, QUICK_WARMUP = 2, 2  # untimed iterations (40 control steps) so lanes spread over flight and stance


def _cache_entries(prefix: str) -> int:
    """Persistent-cache files of one jitted function; a count that grows across a compile means a cache miss."""
    return len(list(CACHE_DIR.glob(f"jit_{prefix}-*"))) if CACHE_DIR.is_dir() else 0


def _compile(fn: Any, name: str, *args: Any) -> tuple[Any, float, bool]:
    """(executable, trace + lower + compile seconds, whether it came from the persistent cache)."""
    before = _cache_entries(name)
    start = time.perf_counter()
    compiled = fn.lower(*args).compile()
    seconds = time.perf_counter() - start
    return compiled, seconds, _cache_entries(name) == before


def _timed(call: Any, *args: Any) -> tuple[Any, float]:
    """Run `call(*args)` blocked until ready; (outputs, wall seconds)."""
    import jax

    start = time.perf_counter()
    out = jax.block_until_ready(call(*args))
    return out, time.perf_counter() - start


def _c_batch(env: Any, data: Any, ground_pos: Any, ground_quat: Any) -> Any:
    """step(n) -> seconds: MuJoCo's own C batch stepping of these lanes, n physics steps from their state."""
    import numpy as np
    from mujoco.batch import Batch

    lanes = data.qpos.shape[0]
    batch = Batch(env.robot.mj_model, nsim=lanes, nthread=os.cpu_count() or 1)
    mocap = env.robot.ids.ground_mocap
    start = {
        "qpos": data.qpos,
        "qvel": data.qvel,
        "qacc_warmstart": data.qacc_warmstart,
        "mocap_pos": data.mocap_pos.at[:, mocap].set(ground_pos),
        "mocap_quat": data.mocap_quat.at[:, mocap].set(ground_quat),
    }
    start = {name: np.asarray(value, np.float64) for name, value in start.items()}
    fields = {name: batch.bind(name) for name in start}

    def step(n: int) -> float:
        for name, value in start.items():  # the same states every round: the same contacts
            fields[name][...] = value.reshape(fields[name].shape)
        begin = time.perf_counter()
        batch.step(nstep=n)
        return time.perf_counter() - begin

    return step


def case(preset: str, lanes: int, reps: int, warmup: int, seed: int, physics: str = "mjx") -> dict[str, Any]:
    """One (preset, lanes): compile training, env-only and updates-only, warm up, then `reps` alternating rounds."""
    enable_compilation_cache()
    import jax
    import jax.numpy as jnp

    from hopper_mjx.config import PRESETS, replace
    from hopper_mjx.ddpg import noise_reset, noise_sample, replay_sample
    from hopper_mjx.training import make_train

    robot = {"physics": "mujoco-c", "c_bridge": physics.removeprefix("mujoco-c-")} if "-c-" in physics else {}
    cfg = replace(PRESETS[preset], train={"lanes": lanes, "warmup_iters": 0}, robot=robot or {"physics": physics})
    tcfg, dcfg = cfg.train, cfg.ddpg
    k_steps, n_updates = tcfg.env_steps_per_iter, tcfg.updates_per_iter
    trainer = make_train(cfg)
    env, ddpg = trainer.env, trainer.ddpg
    copy = jax.jit(lambda tree: jax.tree.map(jnp.copy, tree))  # fresh buffers the next donation cannot take

    # --- training: compile, warm up; its memory is read before anything else is built ---
    state = trainer.init(jax.random.PRNGKey(seed))
    train_call, compile_s, train_cached = _compile(trainer.iteration, "iteration", state)
    progress(0, reps)
    (state, metrics), first_call_s = _timed(train_call, state)  # the first of the `warmup` untimed iterations
    for _ in range(warmup - 1):
        (state, metrics), _ = _timed(train_call, state)
        progress(0, reps)
    train_peak_rss = peak_rss_mb()

    # --- env-only: the collection scan of training.py without transitions, replay or updates ---
    def env_only(env_state: Any, noise: Any, key: jax.Array, learner: Any) -> tuple[Any, jax.Array]:
        def body(carry: tuple, _: None) -> tuple[tuple, jax.Array]:
            env_state, noise, key = carry
            key, k_noise = jax.random.split(key)
            noise, eps = noise_sample(noise, k_noise, dcfg)
            action = jnp.clip(ddpg.act(learner, env_state.obs) + eps, -1.0, 1.0)
            env_state = env.step(env_state, action)
            return (env_state, noise_reset(noise, env_state.done), key), env_state.metrics["episodes"]

        carry, episodes = jax.lax.scan(body, (env_state, noise, key), None, length=k_steps)
        return carry, jnp.sum(episodes)

    # Started from the warmed-up training lanes, so both see lanes spread over flight and stance.
    env_carry = copy((state.env, state.noise, state.key))
    actor_state = copy(state.ddpg)  # the actor's cost does not depend on its values; kept fixed
    env_call, env_compile_s, env_cached = _compile(
        jax.jit(env_only, donate_argnums=(0, 1, 2)), "env_only", *env_carry, actor_state
    )
    (env_carry, _), _ = _timed(env_call, *env_carry, actor_state)
    progress(0, reps)

    # --- updates only: U gradient steps on samples of the filled replay, as training.py's learn ---
    def updates_only(learner: Any, replay: Any, key: jax.Array) -> tuple[Any, jax.Array, dict]:
        key, k_learn = jax.random.split(key)

        def one(learner: Any, k: jax.Array) -> tuple[Any, dict]:
            return ddpg.update(learner, replay_sample(replay, k, dcfg.batch_size))

        learner, learn_metrics = jax.lax.scan(one, learner, jax.random.split(k_learn, n_updates))
        return learner, key, jax.tree.map(jnp.mean, learn_metrics)  # all metrics kept, as training keeps them

    replay = copy(state.replay)
    learner, learn_key = copy(state.ddpg), jax.random.PRNGKey(seed + 1)
    updates_call, updates_compile_s, updates_cached = _compile(
        jax.jit(updates_only, donate_argnums=(0, 2)), "updates_only", learner, replay, learn_key
    )
    (learner, learn_key, _), _ = _timed(updates_call, learner, replay, learn_key)
    progress(0, reps)

    # --- bare physics: the same K control periods of the backend's physics step, no controllers or resets ---
    from hopper_mjx.sim.physics import make_physics_step

    physics_step = make_physics_step(env.robot, env.n_substeps)

    def physics_only(data: Any, ground_pos: jax.Array, ground_quat: jax.Array) -> Any:
        zeros = jnp.zeros((lanes, 3))
        ctrl = jnp.zeros((lanes, env.robot.mj_model.nu))
        body = lambda d, _: (physics_step(d, ctrl, zeros, ground_pos, ground_quat), None)  # noqa: E731
        return jax.lax.scan(body, data, None, length=k_steps)[0]

    lanes_now = state.env.lanes
    physics_args = copy((lanes_now.data, lanes_now.ground_pos, lanes_now.ground_quat))
    physics_call, _, _ = _compile(jax.jit(physics_only), "physics_only", *physics_args)
    _timed(physics_call, *physics_args)
    c_batch = _c_batch(env, lanes_now.data, lanes_now.ground_pos, lanes_now.ground_quat)
    physics_steps = k_steps * env.n_substeps
    c_batch(physics_steps)

    # --- timed rounds: train, env-only, updates, bare physics, back to back ---
    train_s, env_s, updates_s, physics_s, c_s, episodes, train_episodes = [], [], [], [], [], 0, 0
    for i in range(reps):
        (state, metrics), t = _timed(train_call, state)
        train_s.append(t)
        train_episodes += int(metrics["episodes"])
        (env_carry, ended), t = _timed(env_call, *env_carry, actor_state)
        env_s.append(t)
        episodes += int(ended)
        (learner, learn_key, _), t = _timed(updates_call, learner, replay, learn_key)
        updates_s.append(t)
        _, t = _timed(physics_call, *physics_args)  # always from the same states: same contacts each round
        physics_s.append(t)
        c_s.append(c_batch(physics_steps))
        progress(i + 1, reps)

    steps = lanes * k_steps
    train_med, env_med, updates_med, physics_med = (
        statistics.median(x) for x in (train_s, env_s, updates_s, physics_s)
    )
    train_rate, env_rate = steps / train_med, steps / env_med
    paired = statistics.median([e / t for e, t in zip(env_s, train_s, strict=True)])
    c_med = statistics.median(c_s)
    to_c = statistics.median([c / t for c, t in zip(c_s, train_s, strict=True)])
    update_count = int(state.ddpg.update_count)
    critic_loss = float(metrics["learn/critic_loss"])
    return {
        "preset": preset,
        "physics": physics,
        "lanes": lanes,
        "env_only_steps_per_s": round(env_rate, 1),
        "train_steps_per_s": round(train_rate, 1),
        "ratio": round(train_rate / env_rate, 3),
        "ratio_paired": round(paired, 3),
        "ratio_best": round(min(env_s) / min(train_s), 3),
        "meets_goal": train_rate / env_rate >= GOAL_RATIO,
        "c_batch_control_steps_per_s": round(steps / c_med, 1),
        "c_batch_s": [round(x, 4) for x in c_s],
        "ratio_to_c": round(to_c, 3),  # median of per-round C / train seconds
        "ratio_to_c_medians": round(c_med / train_med, 3),
        "meets_c_goal": to_c >= GOALS_TO_C[lanes] if lanes in GOALS_TO_C else None,
        "compile_s": round(compile_s, 2),
        "compile_cached": train_cached,
        "peak_rss_mb": train_peak_rss,
        "peak_rss_mb_case": peak_rss_mb(),
        "env_steps_per_iter": k_steps,
        "updates_per_iter": n_updates,
        "batch_size": dcfg.batch_size,
        "replay_capacity": int(state.replay.data.reward.shape[0]),
        "reps": reps,
        "warmup_iters_untimed": warmup,
        "train_median_iter_s": round(train_med, 4),
        "env_only_median_s": round(env_med, 4),
        "updates_median_s": round(updates_med, 4),
        "other_median_s": round(train_med - env_med - updates_med, 4),
        "physics_only_steps_per_s": round(steps / physics_med, 1),
        "physics_median_s": round(physics_med, 4),
        # Where an iteration's time goes (shares of the median training iteration):
        "share_physics": round(physics_med / train_med, 3),
        "share_env_beyond_physics": round((env_med - physics_med) / train_med, 3),  # controllers, actor, noise, resets
        "share_updates": round(updates_med / train_med, 3),
        "share_other": round((train_med - env_med - updates_med) / train_med, 3),  # replay insert, normalizer
        "updates_share_of_iter": round(updates_med / train_med, 3),
        "updates_per_s": round(n_updates / updates_med, 1),
        "train_iter_s": [round(x, 4) for x in train_s],
        "env_only_s": [round(x, 4) for x in env_s],
        "updates_s": [round(x, 4) for x in updates_s],
        "first_call_s": round(first_call_s, 3),
        "env_only_compile_s": round(env_compile_s, 2),
        "env_only_compile_cached": env_cached,
        "updates_compile_s": round(updates_compile_s, 2),
        "updates_compile_cached": updates_cached,
        "update_count": update_count,
        "update_count_expected": (warmup + reps) * n_updates,
        "last_critic_loss": critic_loss,
        "train_episodes_ended_while_timed": train_episodes,  # resets cost: both should see similar counts
        "env_only_episodes_ended_while_timed": episodes,
    }


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    return case(spec["preset"], spec["lanes"], spec["reps"], spec["warmup"], spec["seed"], spec["physics"])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--presets", nargs="+", default=list(DEFAULT_PRESETS), help="presets (default quick paper)")
    parser.add_argument(
        "--lanes",
        type=int,
        nargs="+",
        metavar="N",
        help=f"lane counts (default: each preset's own; quick {QUICK_LANES})",
    )
    parser.add_argument("--reps", type=int, help=f"timed rounds (default {FULL_REPS}, quick {QUICK_REPS})")
    parser.add_argument(
        "--physics",
        nargs="+",
        default=list(BACKENDS),
        help=f"backends (default {' '.join(BACKENDS)}: robot.physics, and mujoco-c through each robot.c_bridge)",
    )


def plan(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Plan:
    from hopper_mjx.config import PRESETS  # light: no JAX work in the parent

    unknown = sorted(set(args.presets) - set(PRESETS))
    if unknown:
        parser.error(f"unknown presets {unknown}; choose from {sorted(PRESETS)}")
    if set(args.physics) - set(BACKENDS):
        parser.error(f"unknown --physics {sorted(set(args.physics) - set(BACKENDS))}; choose from {BACKENDS}")
    reps = args.reps or (QUICK_REPS if args.quick else FULL_REPS)
    warmup = QUICK_WARMUP if args.quick else FULL_WARMUP
    cases = []
    for preset in args.presets:
        for lanes in args.lanes or [QUICK_LANES if args.quick else PRESETS[preset].train.lanes]:
            for physics in args.physics:
                spec = {"preset": preset, "lanes": lanes, "reps": reps, "warmup": warmup, "seed": 0, "physics": physics}
                stall = 300.0 + 0.2 * lanes  # the longest gap is a cold compile (~1-2 min here); a deadlock is forever
                first = 600.0 + 0.2 * lanes  # cold compile of the training iteration plus its first run
                total = first + stall * (warmup + reps + 3)
                cases.append(Case({"preset": preset, "physics": physics, "lanes": lanes}, spec, stall, first, total))
    return Plan(cases, {"goal_ratio": GOAL_RATIO, "goals_ratio_to_c": GOALS_TO_C})


BENCHMARK = Benchmark(
    name="train",
    module="benchmarks.train",
    doc=__doc__ or "",
    plan=plan,
    measure=measure,
    add_arguments=add_arguments,
    short=("steps_per_s", "env_only_steps_per_s", "train_steps_per_s", "ratio", "compile_s", "hang", "error"),
    columns=(
        ("preset", "preset"),
        ("physics", "backend"),
        ("lanes", "lanes"),
        ("env_only_steps_per_s", "env-only steps/s"),
        ("train_steps_per_s", "train steps/s"),
        ("ratio", "ratio"),
        ("ratio_paired", "ratio (paired)"),
        ("meets_goal", f">= {GOAL_RATIO:.0%}"),
        ("c_batch_control_steps_per_s", "C batch steps/s"),
        ("ratio_to_c", "train / C"),
        ("share_physics", "physics share"),
        ("share_env_beyond_physics", "env+actor share"),
        ("updates_share_of_iter", "updates share"),
        ("compile_s", "compile s"),
        ("peak_rss_mb", "peak RSS MiB"),
        ("hang", "hang"),
    ),
)

if __name__ == "__main__":
    sys.exit(main(BENCHMARK))
