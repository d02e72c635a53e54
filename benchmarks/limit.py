"""What is survivable where a policy falls: a search over additions to its own actions (issue 45, item 3).

For each test seed of a scenario that the policy falls on, the lane is copied 0.1 s before its push into
--samples lanes. Each adds to the policy's own actions (the same channels, clipped to [-1, 1] as the env
takes them) a piecewise-constant sequence, each value held 50 ms for --window-s, from --delay-steps control steps
after the push begins (1, the default: the first action a policy can take that has seen the push). A
cross-entropy search samples, round after round, around the sequences that stayed up longest over --horizon-s;
each seed's best survivor is then run to the end of the 40 s episode. A survivor shows that a controller with the
policy's authority and latency could have held that seed; a seed without one proves nothing.

    python -m benchmarks.limit --policy policies/beyond.npz --scenario push_any36   # ~10 min here

Writes benchmarks/results/limit_<policy>_<scenario>.json: the falls, the seeds saved, and the survival the
search shows reachable, (survivors + saved) / seeds.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.harness import machine_info, write_results
from hopper_mjx.recipes import RecipeError, sha256, stage_env

LEAD_STEPS = 10  # control steps simulated from the copy before the push begins (nothing added there)
KNOT_STEPS = 5  # control steps each added value is held (50 ms at 100 Hz)


def knot_at(step: Any, delay: int, knots: int, xp: Any = np) -> tuple[Any, Any]:
    """Which knot of a sequence acts at control step `step` after the copy, and whether one does: none before the
    push's first step plus `delay`, none after the last knot."""
    k = (step - LEAD_STEPS - delay) // KNOT_STEPS
    return xp.clip(k, 0, knots - 1), (k >= 0) & (k < knots)


def refit(samples: np.ndarray, score: np.ndarray, elite: float, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """The cross-entropy step: mean and spread of the best `elite` fraction of `samples` [S, ...] by `score` [S]
    (at least two), the spread at least `floor`."""
    best = samples[np.argsort(-score)[: max(2, int(elite * len(samples)))]]
    return best.mean(axis=0), np.maximum(best.std(axis=0), floor)


def search(
    policy_path: str,
    scenario_name: str,
    seeds: int,
    samples: int,
    rounds: int,
    delay: int,
    window_s: float,
    horizon_s: float,
    sigma: float = 0.5,
    elite: float = 0.1,
    floor: float = 0.05,
    log: Any = print,
) -> dict[str, Any]:
    import jax
    import jax.numpy as jnp

    from hopper_mjx.config import FIRST_EVAL_SEED
    from hopper_mjx.env import HopperEnv
    from hopper_mjx.evaluation import setup
    from hopper_mjx.evaluation.rollout import schedule_for
    from hopper_mjx.evaluation.runner import Evaluator, push_timing
    from hopper_mjx.evaluation.scenarios import SCENARIOS
    from hopper_mjx.numpy_policy import mlp_forward

    setup.enable_compilation_cache()
    policy = setup.load_policy(policy_path)
    cfg = setup.eval_config("policy", 40.0, setup.config_from_policy(policy, log=lambda line: None))
    scenario = SCENARIOS[scenario_name]
    dt, params = cfg.env.control_dt, setup.policy_params(policy)
    start = time.perf_counter()
    out = Evaluator(cfg, seeds, policy).run_plan(scenario, FIRST_EVAL_SEED)
    fell = np.asarray(out["acc"]["fell"])
    falls = np.nonzero(fell)[0]
    log(
        f"{scenario_name}: {policy_path} falls on {falls.size} of {seeds} test seeds ({time.perf_counter() - start:.0f} s)"
    )
    plan, _ = scenario.lane_plan(out["seeds"].tolist(), 40.0)
    steps = cfg.episode_steps
    copy_at = np.asarray([round(plan[i].push_start / dt) for i in falls]) - LEAD_STEPS
    env, falling = HopperEnv(cfg), out["seeds"][falls]
    knots = int(round(window_s / dt)) // KNOT_STEPS
    width, n = env.action_dim, falls.size

    def act(obs: jax.Array) -> jax.Array:
        return mlp_forward(*params[:4], obs, jnp, params[4])

    @jax.jit
    def copies(keys: jax.Array, schedule: Any, at: jax.Array) -> Any:
        """Each falling seed's lanes `at` control steps into its episode (as eval.py's rollout resets and steps)."""
        one = jax.vmap(lambda k, s: env.reset(k, 1, jax.tree.map(lambda x: x[None], s)))(keys, schedule)
        state = one.replace(lanes=jax.tree.map(lambda x: x[:, 0], one.lanes),
                            ranges=jax.tree.map(lambda x: x[0], one.ranges),
                            metrics=jax.tree.map(lambda x: x[0], one.metrics))  # fmt: skip

        def body(t: jax.Array, carry: tuple) -> tuple:
            state, kept = carry
            now = (t == at).reshape(-1, 1)
            kept = jax.tree.map(
                lambda a, b: jnp.where(now.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), state.lanes, kept
            )
            return env.step(state, act(state.obs)), kept

        return state.replace(lanes=jax.lax.fori_loop(0, jnp.max(at) + 1, body, (state, state.lanes))[1])

    def up_steps(first: Any, add: jax.Array, horizon: int) -> jax.Array:
        """Control steps each lane stays up from `first` with `add` [lanes, knots, width] added (`horizon` if it
        never fell: a lane that reaches its episode's end is up)."""

        def body(carry: tuple, t: jax.Array) -> tuple:
            state, alive, up, fell = carry
            k, on = knot_at(t, delay, knots, jnp)
            extra = jnp.where(on, add[:, k], 0.0)
            new = env.step(state, jnp.clip(act(state.obs) + extra, -1.0, 1.0))
            fell = fell | (alive & new.lanes.terminated)
            alive = alive & ~new.done
            return (new, alive, up + alive, fell), None

        lanes = add.shape[0]
        init = (first, jnp.ones(lanes, bool), jnp.zeros(lanes, jnp.int32), jnp.zeros(lanes, bool))
        (_, _, up, fell), _ = jax.lax.scan(body, init, jnp.arange(horizon))
        return jnp.where(fell, up, horizon)

    if n == 0:
        return {"falls": 0, "saved": [], "reachable_survival": 1.0}
    first = copies(jax.vmap(jax.random.PRNGKey)(jnp.asarray(falling, jnp.uint32)), schedule_for([plan[i] for i in falls]),
                   jnp.asarray(copy_at))  # fmt: skip
    many = first.replace(lanes=jax.tree.map(lambda x: jnp.repeat(x, samples, axis=0), first.lanes))
    horizon = LEAD_STEPS + int(round(horizon_s / dt))
    in_search = jax.jit(lambda add: up_steps(many, add, horizon))
    rng = np.random.default_rng(0)
    mean, spread = np.zeros((n, knots, width)), np.full((n, knots, width), sigma)
    best: list[np.ndarray | None] = [None] * n
    rounds_log = []
    for r in range(rounds):
        tick = time.perf_counter()
        add = np.clip(mean[:, None] + spread[:, None] * rng.standard_normal((n, samples, knots, width)), -2.0, 2.0)
        add[:, 0] = 0.0 if r == 0 else mean  # round 0's first lane: the policy alone; later, the last mean
        up = np.asarray(in_search(jnp.asarray(add.reshape(n * samples, knots, width), jnp.float32))).reshape(n, samples)
        score = up - 0.1 * np.abs(add).mean(axis=(2, 3))  # longest up, then least added
        for k in range(n):
            mean[k], spread[k] = refit(add[k], score[k], elite, floor)
            top = int(np.argmax(score[k]))
            if up[k, top] == horizon:
                best[k] = add[k, top]
        survivors = (up == horizon).sum(axis=1)
        rounds_log.append({"round": r, "survivors": survivors.tolist(), "seconds": time.perf_counter() - tick})
        log(
            f"round {r + 1}/{rounds}: a survivor on {int((survivors > 0).sum())} of {n} seeds ({rounds_log[-1]['seconds']:.0f} s)"
        )
    found = [k for k in range(n) if best[k] is not None]
    whole = steps - int(copy_at.min())  # to every lane's episode end
    chosen = jnp.asarray(np.stack([best[k] if best[k] is not None else np.zeros((knots, width)) for k in range(n)]),
                         jnp.float32)  # fmt: skip
    up = np.asarray(jax.jit(lambda add: up_steps(first, add, whole))(chosen))
    saved = [int(falling[k]) for k in found if up[k] == whole]
    log(f"to the episode's end: {len(saved)} of the {len(found)} seeds with a survivor hold")
    timing = {int(s): int(t) for s, t in zip(falling, np.asarray(out["acc"]["push_since_td"])[falls], strict=True)}
    return {
        "falls": int(n),
        "fallen_seeds": falling.tolist(),
        "push_since_touchdown_s": {s: t * dt for s, t in timing.items()},
        "with_a_survivor": [int(falling[k]) for k in found],
        "saved": saved,
        "policy_survival": 1.0 - n / seeds,
        "reachable_survival": 1.0 - (n - len(saved)) / seeds,
        "by_push_timing": push_timing(out["acc"], dt),
        "rounds": rounds_log,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.limit", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("--policy", default="policies/beyond.npz", help="the policy.npz whose falls are searched")
    parser.add_argument("--scenario", default="push_any36", help="an eval.py scenario with one push per seed")
    parser.add_argument("--seeds", type=int, default=100, help="test seeds, from 1,000,000")
    parser.add_argument("--samples", type=int, default=128, help="sequences per seed and round")
    parser.add_argument("--rounds", type=int, default=6, help="cross-entropy rounds")
    parser.add_argument("--delay-steps", type=int, default=1, help="control steps of the push before any addition")
    parser.add_argument("--window-s", type=float, default=1.0, help="s of additions")
    parser.add_argument(
        "--horizon-s", type=float, default=4.0, help="s after the push a lane must stay up in the search"
    )
    parser.add_argument("--json", help="write here instead of benchmarks/results/limit_<policy>_<scenario>.json")
    args = parser.parse_args(argv)
    from hopper_mjx.evaluation.scenarios import SCENARIOS

    if args.scenario not in SCENARIOS or SCENARIOS[args.scenario].kind not in ("fixed", "directions", "random_push"):
        parser.error(f"--scenario must be one scenario with one push per seed (e.g. push_any36), got {args.scenario!r}")
    if SCENARIOS[args.scenario].disturbance.push_force <= 0:
        parser.error(f"--scenario {args.scenario!r} has no push")
    for name in ("seeds", "samples", "rounds"):
        if getattr(args, name) < (2 if name == "samples" else 1):
            parser.error(f"--{name} must be >= {2 if name == 'samples' else 1}, got {getattr(args, name)}")
    if args.delay_steps < 0 or not (0 < args.window_s < 40 and 0 < args.horizon_s < 30):
        parser.error("--delay-steps must be >= 0, --window-s in (0, 40) and --horizon-s in (0, 30) s")
    if not Path(args.policy).is_file():
        parser.error(f"no policy file {args.policy}")
    try:
        os.environ.update(stage_env())  # the recipes' instruction set: the policy's falls are its test stage's
    except RecipeError as error:
        parser.error(str(error))
    machine = machine_info()
    result = search(args.policy, args.scenario, args.seeds, args.samples, args.rounds, args.delay_steps,
                    args.window_s, args.horizon_s)  # fmt: skip
    flags = ["--policy", args.policy, "--scenario", args.scenario, "--seeds", str(args.seeds), "--samples",
             str(args.samples), "--rounds", str(args.rounds), "--delay-steps", str(args.delay_steps), "--window-s",
             str(args.window_s), "--horizon-s", str(args.horizon_s)]  # fmt: skip
    payload = {"command": " ".join(["python -m benchmarks.limit", *flags]), "policy_sha256": sha256(Path(args.policy)),
               **result}  # fmt: skip
    name = f"limit_{Path(args.policy).stem}_{args.scenario}"
    path = write_results(name, payload, args.json, machine)
    print(f"{args.scenario}: the policy holds {result['policy_survival']:.0%}; with additions to its actions "
          f"{result['reachable_survival']:.0%} of {args.seeds} seeds are shown survivable -> {path}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
