"""Time to a balancing policy: training seconds until an actor holds flat ground for 40 s in >= 90% of 32
validation seeds, for our DDPG (the default preset, on each backend) and Brax's PPO and SAC on the same env.

Every agent is checked the same way, every --check-steps env steps (the default preset's validation
interval: 50 iterations x 20 control steps x 128 lanes = 128,000): its deterministic actor runs the
validation of train.py (`hopper_mjx.training.validation.Validator`: the compiled 40 s flat-ground rollout,
seeds from 2,000,000, the same for all, on the backend the agent trains on). Brax's actors are handed to it as the same ReLU MLP with tanh
on the first half of the last layer (the mode of Brax's tanh-normal) and Brax's observation normalizer; the
conversion is checked against Brax's own deterministic policy on random observations before the first check.

    ddpg  hopper_mjx.training.make_train on the default preset ("quick"), --physics mjx and mujoco-c.
    ppo   brax.training.agents.ppo as MuJoCo Playground trains its locomotion tasks (locomotion_params:
          unroll 20, 4 passes per batch, discount 0.97, lr 3e-4, entropy 1e-2, max grad norm 1, normalized
          observations, policy and value MLPs 512-256-128), at our 128 lanes: one rollout of every lane per
          training step in 4 minibatches of 32 (Playground: 8192 lanes in 32 of 256). ReLU, not swish, so the
          same validation rollout runs it.
    sac   brax.training.agents.sac with Brax's own recipe for its locomotion envs (ant: 128 lanes, batch 512,
          discount 0.97, lr 3e-4, reward scaling 10, min replay 8192, replay 1,048,576, normalized
          observations, Brax's default 256-256 MLPs) but 8 gradient steps per actor step, not 64: with 64 it
          ran ~110 env steps/s here (a 2-minute smoke run, compile included), too few to learn in the budget.

Reported per agent: the curve (env steps, training seconds, validation survival, mean time up), and the
training seconds and env steps at which survival first reached --target (None within --budget-s training
seconds). Training seconds count the training calls, compiles included, and exclude the validations
(Brax's training/walltime, which also excludes its own evaluations); wall_s is the whole child. Brax's
trainers take no stop signal, so a check that reaches the target (or the budget) ends them by an exception.

    python -m benchmarks.time_to_target                      # all four agents, 15 min budget each
    python -m benchmarks.time_to_target --agents ddpg ppo --budget-s 300
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from benchmarks.harness import Benchmark, Case, Plan, enable_compilation_cache, main, progress

AGENTS = ("ddpg", "ddpg-c", "ppo", "sac")  # ddpg-c: our DDPG with robot.physics = "mujoco-c"
TARGET = 0.9  # validation survival to reach
LANES = 128  # the default preset's
CHECK_STEPS = 128_000  # env steps between checks (the default preset's train.eval_every at 128 lanes)
BUDGET_S, QUICK_BUDGET_S = 900.0, 30.0  # training seconds per agent before giving up
QUICK_CHECK_STEPS = 5_120


class _Stop(Exception):
    """Raised from a Brax callback to end its trainer: the target (or the budget) was reached."""


def _config(spec: dict[str, Any], physics: str = "mjx") -> Any:
    """The default preset at the benchmark's lanes and seed, on `physics`."""
    from hopper_mjx.config import PRESETS, replace

    train = {"lanes": spec["lanes"], "seed": spec["seed"]}
    return replace(PRESETS["quick"], train=train, robot={"physics": physics})


def _checker(spec: dict[str, Any], cfg: Any) -> Any:
    """A function (params, env_steps, train_s) -> True once training should stop, and the curve it records.

    The validation of train.py for `cfg`: its seeds, duration and scenario, on the backend it trains on."""
    from hopper_mjx.training.validation import Validator

    validator = Validator(cfg)
    curve: list[dict[str, Any]] = []

    def check(params: tuple, env_steps: int, train_s: float) -> bool:
        v = validator.run(params, len(curve))
        curve.append(
            {
                "env_steps": int(env_steps),
                "train_s": round(float(train_s), 2),
                "survival": round(v.survival, 4),
                "time_up_s": round(v.time_up_s, 2),
                "hops": round(v.hops, 1),
                "validation_s": round(v.seconds, 2),
            }
        )
        progress(len(curve), 0)
        return v.survival >= spec["target"] or train_s >= spec["budget_s"]

    return check, curve


def _summary(agent: str, curve: list[dict[str, Any]], spec: dict[str, Any], started: float, **extra: Any) -> dict:
    reached = next((p for p in curve if p["survival"] >= spec["target"]), None)
    return {
        "agent": agent,
        "target": spec["target"],
        "reached": reached is not None,
        "train_s_to_target": reached["train_s"] if reached else None,
        "env_steps_to_target": reached["env_steps"] if reached else None,
        "best_survival": max((p["survival"] for p in curve), default=None),
        "checks": len(curve),
        "train_s": curve[-1]["train_s"] if curve else None,
        "env_steps": curve[-1]["env_steps"] if curve else None,
        "budget_s": spec["budget_s"],
        "curve": curve,
        **extra,
        "wall_s_child": round(time.perf_counter() - started, 1),
    }


def case_ddpg(spec: dict[str, Any]) -> dict[str, Any]:
    """Our DDPG, the default preset: make_train's jitted iteration, checked every check_steps env steps."""
    started = time.perf_counter()
    enable_compilation_cache()
    import jax

    from hopper_mjx.training import make_train
    from hopper_mjx.training.validation import learner_policy_params

    physics = "mujoco-c" if spec["agent"] == "ddpg-c" else "mjx"
    cfg = _config(spec, physics)
    trainer = make_train(cfg)
    check, curve = _checker(spec, cfg)
    per_iter = spec["lanes"] * cfg.train.env_steps_per_iter
    every = max(1, spec["check_steps"] // per_iter)
    state = trainer.init(jax.random.PRNGKey(spec["seed"]))
    train_s, iteration = 0.0, 0
    while True:
        start = time.perf_counter()
        state, _ = jax.block_until_ready(trainer.iteration(state))
        train_s += time.perf_counter() - start
        iteration += 1
        if iteration % every == 0:
            if check(learner_policy_params(state.ddpg, cfg), iteration * per_iter, train_s):
                break
    return _summary(spec["agent"], curve, spec, started, physics=physics, iterations=iteration, preset="quick")


def _brax_params_to_rollout(normalizer: Any, policy: Any, action_dim: int) -> tuple:
    """Brax's deterministic tanh-normal actor as the rollout's (layers, obs mean, obs var, obs clip, no mirrors).

    Host copies first: Brax's arrays come out of pmap with another sharding at each evaluation, and the
    validation rollout would compile again for every new sharding."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from hopper_mjx.ddpg.normalizer import OBS_CLIP
    from hopper_mjx.numpy_policy import NORMALIZER_EPS

    dense, mean, std = jax.device_get((policy["params"], normalizer.mean, normalizer.std))
    names = sorted(dense, key=lambda name: int(name.split("_")[-1]))  # hidden_0, hidden_1, ...
    layers = [(np.asarray(dense[n]["kernel"]), np.asarray(dense[n]["bias"])) for n in names]
    kernel, bias = layers[-1]
    layers[-1] = (kernel[:, :action_dim], bias[:action_dim])  # the loc half; the mode is tanh(loc)
    var = np.maximum(np.asarray(std, np.float32) ** 2 - NORMALIZER_EPS, 0.0)  # sqrt(var + eps) = Brax's std
    layers_j = tuple((jnp.asarray(k), jnp.asarray(b)) for k, b in layers)
    return layers_j, jnp.asarray(mean, jnp.float32), jnp.asarray(var, jnp.float32), jnp.float32(OBS_CLIP), None


def _conversion_error(make_policy: Any, params: tuple, converted: tuple, obs_dim: int) -> float:
    """Largest |our forward - Brax's deterministic policy| on random observations: the conversion's check."""
    import jax
    import numpy as np

    from hopper_mjx.numpy_policy import mlp_forward

    obs = jax.random.normal(jax.random.PRNGKey(7), (256, obs_dim)) * 3.0
    theirs = make_policy(params, deterministic=True)(obs, jax.random.PRNGKey(0))[0]
    layers, mean, var, clip, _ = converted
    ours = mlp_forward(layers, mean, var, float(clip), obs, jax.numpy)
    return float(np.max(np.abs(np.asarray(theirs) - np.asarray(ours))))


def case_brax(spec: dict[str, Any]) -> dict[str, Any]:
    """Brax's PPO or SAC, checked at each of its evaluations with the parameters its evaluator was given."""
    started = time.perf_counter()
    enable_compilation_cache()
    import functools

    from brax.training import acting
    from brax.training.acme import running_statistics

    from hopper_mjx.ddpg.normalizer import OBS_CLIP
    from hopper_mjx.interop.brax_env import BraxHopperEnv

    cfg = _config(spec)
    check, curve = _checker(spec, cfg)
    env = BraxHopperEnv(cfg)
    seen: dict[str, Any] = {"error": None}

    # Brax's trainers hand their current parameters only to their evaluator (SAC has no other hook), so the
    # evaluator is wrapped to keep them; the check runs in progress_fn, which follows each evaluation.
    evaluate = acting.Evaluator.run_evaluation

    def keep_params(self: Any, policy_params: Any, training_metrics: Any, aggregate_episodes: bool = True) -> Any:
        seen["params"] = policy_params
        return evaluate(self, policy_params, training_metrics, aggregate_episodes)

    acting.Evaluator.run_evaluation = keep_params

    def on_progress(step: int, metrics: dict[str, Any]) -> None:
        normalizer, policy = seen["params"][0], seen["params"][1]
        converted = _brax_params_to_rollout(normalizer, policy, env.action_size)
        if seen["error"] is None:
            seen["error"] = _conversion_error(seen["make_policy"], seen["params"], converted, env.observation_size)
            if seen["error"] > 1e-4:
                raise RuntimeError(f"Brax actor conversion is off by {seen['error']:.2e}")
        if check(converted, step, float(metrics.get("training/walltime", 0.0))):
            raise _Stop

    clipped = functools.partial(running_statistics.normalize, max_abs_value=OBS_CLIP)
    budget_steps = 100_000_000  # never reached: the budget in seconds ends the run
    evals = budget_steps // spec["check_steps"] + 1
    common = {
        "environment": env,
        "num_timesteps": budget_steps,
        "episode_length": env.episode_length,
        "action_repeat": 1,
        "num_envs": spec["lanes"],
        "num_eval_envs": 8,  # Brax's own evaluation: not used for the target, kept small
        "num_evals": evals,
        "deterministic_eval": True,
        "normalize_observations": True,
        "discounting": 0.97,
        "learning_rate": 3e-4,
        "seed": spec["seed"],
        "progress_fn": on_progress,
    }
    try:
        if spec["agent"] == "ppo":
            from brax.training.agents.ppo import networks as ppo_networks
            from brax.training.agents.ppo import train as ppo
            from flax import linen

            def networks(observation_size: Any, action_size: int, preprocess_observations_fn: Any = None) -> Any:
                made = ppo_networks.make_ppo_networks(
                    observation_size, action_size, preprocess_observations_fn=clipped,
                    policy_hidden_layer_sizes=(512, 256, 128), value_hidden_layer_sizes=(512, 256, 128),
                    activation=linen.relu,
                )  # fmt: skip
                seen["make_policy"] = ppo_networks.make_inference_fn(made)
                return made

            minibatches = 4
            ppo.train(
                **common,
                unroll_length=20,
                batch_size=spec["lanes"] // minibatches,
                num_minibatches=minibatches,
                num_updates_per_batch=4,
                entropy_cost=1e-2,
                max_grad_norm=1.0,
                reward_scaling=1.0,
                network_factory=networks,
            )
        else:
            from brax.training.agents.sac import networks as sac_networks
            from brax.training.agents.sac import train as sac

            def networks(observation_size: Any, action_size: int, preprocess_observations_fn: Any = None) -> Any:
                made = sac_networks.make_sac_networks(observation_size, action_size, preprocess_observations_fn=clipped)
                seen["make_policy"] = sac_networks.make_inference_fn(made)
                return made

            sac.train(
                **common,
                batch_size=512,
                grad_updates_per_step=8,
                reward_scaling=10.0,
                min_replay_size=8192,
                max_replay_size=1_048_576,
                network_factory=networks,
            )
    except _Stop:
        pass
    return _summary(spec["agent"], curve, spec, started, conversion_max_error=seen["error"])


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    import hopper_mjx  # noqa: F401  # first: it quiets mujoco.mjx's "Failed to import warp" that brax would print

    return case_ddpg(spec) if spec["agent"].startswith("ddpg") else case_brax(spec)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--agents", nargs="+", choices=AGENTS, default=list(AGENTS), help="default: all four")
    parser.add_argument("--target", type=float, default=TARGET, help=f"validation survival (default {TARGET})")
    parser.add_argument(
        "--budget-s",
        type=float,
        help=f"training seconds per agent (default {BUDGET_S:.0f}, quick {QUICK_BUDGET_S:.0f})",
    )
    parser.add_argument("--check-steps", type=int, help=f"env steps between checks (default {CHECK_STEPS:,})")
    parser.add_argument("--seed", type=int, default=0)


def plan(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Plan:
    if not 0.0 < args.target <= 1.0:
        parser.error(f"--target must be in (0, 1], got {args.target}")
    budget = args.budget_s or (QUICK_BUDGET_S if args.quick else BUDGET_S)
    check_steps = args.check_steps or (QUICK_CHECK_STEPS if args.quick else CHECK_STEPS)
    if budget <= 0 or check_steps <= 0:
        parser.error("--budget-s and --check-steps must be positive")
    shared = {"lanes": LANES, "target": args.target, "budget_s": budget, "check_steps": check_steps, "seed": args.seed}
    stall = 900.0  # the longest silence: a cold compile, or Brax's first epoch before its first evaluation
    cases = [
        Case({"agent": agent}, {"agent": agent, **shared}, stall, stall, total_s=3 * budget + 1800.0)
        for agent in args.agents
    ]
    return Plan(cases, {"target": args.target, "lanes": LANES, "check_steps": check_steps, "budget_s": budget})


def goal(results: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The goal, per backend of ours: our training seconds to the target over the fastest peer's, <= 0.5.

    A peer that never reached counts its training seconds, which makes every ratio an upper bound."""
    peers = [r for r in results if r["agent"] in ("ppo", "sac") and r.get("train_s") is not None]
    ours = [r for r in results if r["agent"].startswith("ddpg") and r.get("reached")]
    if not peers or not ours:
        return None
    fastest = min(peers, key=lambda r: r["train_s_to_target"] or r["train_s"])
    seconds = fastest["train_s_to_target"] or fastest["train_s"]
    ratios = {r["agent"]: round(r["train_s_to_target"] / seconds, 3) for r in ours}
    return {
        "fastest_peer": fastest["agent"],
        "fastest_peer_s": seconds,
        "upper_bound": not fastest.get("reached"),
        "ours_over_fastest_peer": ratios,
        "met_by": [agent for agent, ratio in ratios.items() if ratio <= 0.5],
    }


def finish(results: list[dict[str, Any]], args: argparse.Namespace) -> dict[str, Any]:
    return {"goal_result": goal(results)}


BENCHMARK = Benchmark(
    name="time_to_target",
    module="benchmarks.time_to_target",
    doc=__doc__ or "",
    plan=plan,
    measure=measure,
    add_arguments=add_arguments,
    finish=finish,
    short=("reached", "train_s_to_target", "env_steps_to_target", "best_survival", "checks", "hang", "error"),
    columns=(
        ("agent", "agent"),
        ("reached", "reached"),
        ("train_s_to_target", "training s to target"),
        ("env_steps_to_target", "env steps to target"),
        ("best_survival", "best survival"),
        ("checks", "checks"),
        ("train_s", "training s"),
        ("wall_s", "wall s"),
        ("hang", "hang"),
    ),
)

if __name__ == "__main__":
    sys.exit(main(BENCHMARK))
