"""Our DDPG against Brax's own SAC and PPO on the same env, lanes and env-step budget: env steps/s and return.

All three train on the hopper (the quick preset's config unless --preset says otherwise) with `--lanes`
parallel lanes until `--budget` env (control) steps, and all three are evaluated the same way: Brax's own
`acting.Evaluator` on `hopper_mjx.interop.brax_env.BraxHopperEnv` under Brax's training wrap, `--eval-envs` lanes,
one full episode each (cfg.episode_steps control steps), deterministic policy (our actor without noise;
SAC's and PPO's tanh of the mean). Evaluations run at step 0 and after each of `--evals` equal chunks.

    ddpg  hopper_mjx.training.make_train: K = env_steps_per_iter control steps on every lane, then
          U = updates_per_iter gradient steps (the preset's K = 20, U = 40: U / (K * lanes) updates per env step,
          the first warmup_iters iterations without updates).
    sac   brax.training.agents.sac: num_envs = lanes; each actor step is one env step on every lane followed
          by grad_updates_per_step = U / K gradient steps, so updates per env step equal ours; the same batch
          size, discount, tau, replay capacity and reward scale; min_replay_size = our warm-up steps; policy
          MLP = our actor's hidden sizes, Q MLPs = our critic's (SAC always has two); observation normalizer
          clipped at +-10 like ours. One learning rate for actor and critics (--sac-lr).
    ppo   brax.training.agents.ppo: num_envs = lanes, unroll_length = K, one rollout of every lane per
          training step split into --ppo-minibatches minibatches, --ppo-epochs passes; policy and value MLPs =
          our actor's and critic's hidden sizes.

Per agent: env_steps (what it really ran; Brax rounds the budget up to whole epochs), steps_per_s (steady:
env steps over training time after the first chunk for Brax, after the first max(1, warmup_iters) iterations
for ours, so no compile and, for ours, only iterations with updates), train_s (training calls only, compile
included, evaluations excluded; Brax's training/walltime, which includes SAC's prefill), compile_s (JAX's
compile events in the child: tracing, lowering and XLA compile or persistent-cache load, every program
including the evaluator's; with the cache warm these are loads, see cache_hits; --cold turns the cache off),
first_chunk_overhead_s (the first chunk's time beyond what its steps take at the steady rate: mostly the
training program's compile), wall_s (the whole child), the final and best evaluation return, and the
training time and env steps at which the evaluation return first reached --threshold (None if never).

Differences that remain, all Brax's: its AutoResetWrapper restarts a finished lane from that lane's first
state, so SAC and PPO train on `lanes` fixed initial states while ours draws a new one per episode (evaluation
draws fresh ones for all three); SAC drops (masks) time-limit transitions from the critic loss where ours
bootstraps from the real last observation; SAC has two Q networks and a learned entropy temperature; and
Brax's evaluator compiles twice (the step-0 parameters are single-device arrays, later ones come out of pmap
with another sharding), which adds one evaluator compile to SAC's and PPO's compile_s and wall_s only.

The goal being measured: our DDPG's env steps/s >= Brax SAC's at equal lanes and updates per step.

    python -m benchmarks.peers --quick                     # smoke: 16 lanes, 4,800 steps; numbers mean nothing
    python -m benchmarks.peers                             # 128 lanes, 768,000 steps (the quick preset's run)
    python -m benchmarks.peers --agents ddpg sac --budget 2000000 --threshold 600
    python -m benchmarks.peers --physics mujoco-c          # every agent on MuJoCo's C engine instead of MJX

Each agent runs in a child process; one that stops making progress is killed and reported as a hang.
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time
from typing import Any

from benchmarks.harness import Benchmark, Case, Plan, enable_compilation_cache, main, progress

AGENTS = ("ddpg", "sac", "ppo")
DEFAULT_LANES, QUICK_LANES = 128, 16
QUICK_BUDGET, QUICK_EVALS, QUICK_EVAL_ENVS = 4_800, 2, 4
DEFAULT_EVALS, DEFAULT_EVAL_ENVS = 10, 64
DEFAULT_THRESHOLD = 500.0  # eval return; 'balance' and 'steady' pay 0.2-1 per living step (2,000 at most in 20 s)
OBS_CLIP = 10.0  # our normalizer's clip (hopper_mjx.ddpg.normalizer.normalize), given to Brax's too


# ----- measurement helpers (child side) -----


class CompileClock:
    """Sums JAX's compile-event durations (trace, lower, XLA compile / cache load) and counts cache hits."""

    EVENTS = (
        "/jax/core/compile/jaxpr_trace_duration",
        "/jax/core/compile/jaxpr_to_mlir_module_duration",
        "/jax/core/compile/backend_compile_duration",
    )

    def __init__(self) -> None:
        import jax

        self.seconds = dict.fromkeys(self.EVENTS, 0.0)
        self.cache_hits = 0
        jax.monitoring.register_event_duration_secs_listener(self._on_duration)
        jax.monitoring.register_event_listener(self._on_event)

    def _on_duration(self, event: str, duration: float, **_: Any) -> None:
        if event in self.seconds:
            self.seconds[event] += duration

    def _on_event(self, event: str, **_: Any) -> None:
        if event == "/jax/compilation_cache/cache_hits":
            self.cache_hits += 1

    def summary(self) -> dict[str, Any]:
        trace, lower, backend = (self.seconds[e] for e in self.EVENTS)
        return {
            "compile_s": round(trace + lower + backend, 2),
            "compile_trace_s": round(trace, 2),  # nested jits are traced inside their caller: a slight overcount
            "compile_lower_s": round(lower, 2),
            "compile_xla_s": round(backend, 2),
            "cache_hits": self.cache_hits,
        }


def _eval_point(env_steps: int, train_s: float, m: dict[str, Any], control_dt: float) -> dict[str, Any]:
    return {
        "env_steps": int(env_steps),
        "train_s": round(float(train_s), 3),
        "return": round(float(m["eval/episode_reward"]), 2),
        "return_std": round(float(m["eval/episode_reward_std"]), 2),
        "episode_s": round(float(m["eval/avg_episode_length"]) * control_dt, 3),
        "hops": round(float(m.get("eval/episode_touchdowns", float("nan"))), 2),
        "eval_s": round(float(m["eval/epoch_eval_time"]), 3),
    }


def _summarize(
    agent: str,
    curve: list[dict[str, Any]],
    chunks: list[tuple[int, float]],
    steady: tuple[int, float] | None,
    threshold: float,
    started: float,
    clock: CompileClock,
    extra: dict[str, Any],
) -> dict[str, Any]:
    """The figures of one agent's run from its evaluation curve and its training chunks (steps, seconds)."""
    steps_per_s = steady[0] / steady[1] if steady and steady[1] > 0 else None
    first_overhead = None
    if steps_per_s and chunks:
        first_overhead = round(chunks[0][1] - chunks[0][0] / steps_per_s, 2)
    reached = next((p for p in curve if p["return"] >= threshold), None)
    returns = [p["return"] for p in curve]
    return {
        "agent": agent,
        "env_steps": curve[-1]["env_steps"],
        "steps_per_s": round(steps_per_s, 1) if steps_per_s else None,
        **clock.summary(),
        "first_chunk_overhead_s": first_overhead,
        "train_s": curve[-1]["train_s"],
        "eval_s_total": round(sum(p["eval_s"] for p in curve), 2),
        "final_return": returns[-1],
        "final_return_std": curve[-1]["return_std"],
        "best_return": max(returns),
        "final_episode_s": curve[-1]["episode_s"],
        "threshold": threshold,
        "reached_threshold": reached is not None,
        "train_s_to_threshold": reached["train_s"] if reached else None,
        "env_steps_to_threshold": reached["env_steps"] if reached else None,
        "curve": curve,
        "chunks": [{"env_steps": s, "train_s": round(t, 3)} for s, t in chunks],
        **extra,
        "wall_s_child": round(time.perf_counter() - started, 1),
    }


def _clipped_normalizer(preprocess: Any) -> Any:
    """Brax's observation normalizer clipped like ours, where the trainer normalizes (identity otherwise)."""
    from brax.training.acme import running_statistics

    if preprocess is running_statistics.normalize:
        return functools.partial(running_statistics.normalize, max_abs_value=OBS_CLIP)
    return preprocess


def _sac_networks(actor_hidden: tuple[int, ...], critic_hidden: tuple[int, ...]) -> Any:
    """A Brax SAC network factory with our actor's sizes for the policy and our critic's for each Q (ReLU)."""
    from brax.training import distribution, networks
    from brax.training.agents.sac.networks import SACNetworks
    from flax import linen

    def make(observation_size: int, action_size: int, preprocess_observations_fn: Any = None) -> Any:
        pre = _clipped_normalizer(preprocess_observations_fn)
        dist = distribution.NormalTanhDistribution(event_size=action_size)
        return SACNetworks(
            policy_network=networks.make_policy_network(
                dist.param_size, observation_size, pre, hidden_layer_sizes=actor_hidden, activation=linen.relu
            ),
            q_network=networks.make_q_network(
                observation_size, action_size, pre, hidden_layer_sizes=critic_hidden, activation=linen.relu
            ),
            parametric_action_distribution=dist,
        )

    return make


def _ppo_networks(actor_hidden: tuple[int, ...], critic_hidden: tuple[int, ...]) -> Any:
    """Brax's PPO networks with our actor's sizes for the policy and our critic's for the value (ReLU)."""
    from brax.training.agents.ppo import networks as ppo_networks
    from flax import linen

    def make(observation_size: Any, action_size: int, preprocess_observations_fn: Any = None) -> Any:
        return ppo_networks.make_ppo_networks(
            observation_size,
            action_size,
            preprocess_observations_fn=_clipped_normalizer(preprocess_observations_fn),
            policy_hidden_layer_sizes=actor_hidden,
            value_hidden_layer_sizes=critic_hidden,
            activation=linen.relu,
        )

    return make


def _brax_progress(curve: list[dict[str, Any]], chunks: list[tuple[int, float]], control_dt: float, total: int) -> Any:
    """progress_fn for Brax's trainers: one evaluation point (and one training chunk after step 0) per call."""

    def on_progress(step: int, metrics: dict[str, Any]) -> None:
        train_s = float(metrics.get("training/walltime", 0.0))
        if curve:
            chunks.append((int(step) - curve[-1]["env_steps"], train_s - curve[-1]["train_s"]))
        curve.append(_eval_point(step, train_s, metrics, control_dt))
        progress(len(curve) - 1, total)

    return on_progress


def _steady_brax(chunks: list[tuple[int, float]]) -> tuple[int, float] | None:
    later = chunks[1:]  # the first chunk compiles the training epoch
    return (sum(s for s, _ in later), sum(t for _, t in later)) if later else None


# ----- the three agents (each in its own child process) -----


def _child_start(spec: dict[str, Any]) -> tuple[float, CompileClock]:
    """Every agent's child: its start time, the persistent cache unless --cold, and the compile clock."""
    started = time.perf_counter()
    if not spec["cold"]:
        enable_compilation_cache()
    return started, CompileClock()


def _config(spec: dict[str, Any]) -> Any:
    from hopper_mjx.config import PRESETS, replace

    cfg = PRESETS[spec["preset"]]
    train = {"lanes": spec["lanes"], "seed": spec["seed"]}
    for name in ("env_steps_per_iter", "updates_per_iter"):
        if spec.get(name):
            train[name] = spec[name]
    robot = {"physics": spec["physics"]} if spec.get("physics") else {}
    return replace(cfg, train=train, robot=robot)


def case_ddpg(spec: dict[str, Any]) -> dict[str, Any]:
    """Our DDPG: make_train's jitted iteration, blocked per iteration, evaluated between chunks."""
    started, clock = _child_start(spec)
    import jax
    import numpy as np
    from brax.training import acting

    from hopper_mjx.config import replace
    from hopper_mjx.interop.brax_env import BraxHopperEnv, wrap_for_training
    from hopper_mjx.training import make_train

    cfg = _config(spec)
    tcfg, lanes = cfg.train, spec["lanes"]
    per_iter = lanes * tcfg.env_steps_per_iter
    iterations = math.ceil(spec["budget"] / per_iter)
    cfg = replace(cfg, train={"iterations": iterations})
    trainer = make_train(cfg)
    adapter = BraxHopperEnv(env=trainer.env)
    evaluator = acting.Evaluator(
        wrap_for_training(adapter),
        lambda learner: lambda obs, key: (trainer.ddpg.act(learner, obs), {}),
        num_eval_envs=spec["eval_envs"],
        episode_length=adapter.episode_length,
        action_repeat=1,
        key=jax.random.PRNGKey(spec["seed"] + 1),
    )
    control_dt = cfg.env.control_dt
    evals = min(spec["evals"], iterations)
    bounds = [round(i * iterations / evals) for i in range(evals + 1)]
    state = trainer.init(jax.random.PRNGKey(spec["seed"]))
    curve = [_eval_point(0, 0.0, evaluator.run_evaluation(state.ddpg, {}), control_dt)]
    progress(0, evals)
    chunks, iter_s, train_s, episodes, returns = [], [], 0.0, 0.0, 0.0
    for c in range(evals):
        chunk_s = 0.0
        for _ in range(bounds[c], bounds[c + 1]):
            t = time.perf_counter()
            state, metrics = jax.block_until_ready(trainer.iteration(state))
            iter_s.append(time.perf_counter() - t)
            chunk_s += iter_s[-1]
            ended = jax.device_get((metrics["episodes"], metrics["episode_return"]))
            episodes, returns = episodes + float(ended[0]), returns + float(ended[1])
        train_s += chunk_s
        steps = bounds[c + 1] * per_iter
        chunks.append(((bounds[c + 1] - bounds[c]) * per_iter, chunk_s))
        curve.append(_eval_point(steps, train_s, evaluator.run_evaluation(state.ddpg, {}), control_dt))
        progress(c + 1, evals)
    skip = max(1, tcfg.warmup_iters)  # iteration 0 compiles; warm-up iterations run no updates
    timed = iter_s[skip:]
    steady = (len(timed) * per_iter, float(np.sum(timed))) if timed else None
    extra = {
        "iterations": iterations,
        "env_steps_per_iter": tcfg.env_steps_per_iter,
        "updates_per_iter": tcfg.updates_per_iter,
        "warmup_iters": tcfg.warmup_iters,
        "updates_per_env_step": tcfg.updates_per_iter / per_iter,
        "gradient_steps": int(state.ddpg.update_count),
        "batch_size": cfg.ddpg.batch_size,
        "first_iter_s": round(iter_s[0], 2),
        "median_iter_s": round(float(np.median(timed)), 4) if timed else None,
        "train_episode_return_mean": round(returns / episodes, 2) if episodes else None,
        "networks": {"actor": list(cfg.ddpg.actor_hidden), "critic": list(cfg.ddpg.critic_hidden), "critics": 1},
    }
    return _summarize("ddpg", curve, chunks, steady, spec["threshold"], started, clock, extra)


def case_sac(spec: dict[str, Any]) -> dict[str, Any]:
    """Brax SAC with our lanes, our updates per env step, batch size, discount, tau, replay and network sizes."""
    started, clock = _child_start(spec)
    from brax.training.agents.sac import train as sac

    from hopper_mjx.interop.brax_env import BraxHopperEnv

    cfg = _config(spec)
    tcfg, dcfg, lanes = cfg.train, cfg.ddpg, spec["lanes"]
    k, u = tcfg.env_steps_per_iter, tcfg.updates_per_iter
    grad_updates_per_step = u // k  # per actor step of `lanes` env steps: u / (k * lanes) per env step, as ours
    prefill = tcfg.warmup_iters * k * lanes  # our warm-up: env steps before the first update
    env = BraxHopperEnv(cfg)
    curve, chunks = [], []
    sac.train(
        env,
        num_timesteps=spec["budget"],
        episode_length=env.episode_length,
        action_repeat=1,
        num_envs=lanes,
        num_eval_envs=spec["eval_envs"],
        num_evals=spec["evals"] + 1,  # an evaluation at step 0, then `evals` epochs each followed by one
        deterministic_eval=True,
        learning_rate=spec["sac_lr"],
        discounting=dcfg.gamma,
        tau=dcfg.tau,
        batch_size=dcfg.batch_size,
        grad_updates_per_step=grad_updates_per_step,
        min_replay_size=prefill,
        max_replay_size=max(dcfg.buffer_size, lanes * k),
        reward_scaling=dcfg.reward_scale,
        normalize_observations=True,
        network_factory=_sac_networks(dcfg.actor_hidden, dcfg.critic_hidden),
        seed=spec["seed"],
        progress_fn=_brax_progress(curve, chunks, cfg.env.control_dt, spec["evals"]),
    )
    prefill_actor_steps = -(-prefill // lanes)
    trained = curve[-1]["env_steps"] - prefill_actor_steps * lanes
    extra = {
        "grad_updates_per_step": grad_updates_per_step,
        "updates_per_env_step": grad_updates_per_step / lanes,
        "gradient_steps": trained // lanes * grad_updates_per_step,
        "min_replay_size": prefill,
        "batch_size": dcfg.batch_size,
        "learning_rate": spec["sac_lr"],
        "networks": {"actor": list(dcfg.actor_hidden), "critic": list(dcfg.critic_hidden), "critics": 2},
        "note": "chunk 0 includes the prefill (compile included); train_s is Brax's training/walltime",
    }
    return _summarize("sac", curve, chunks, _steady_brax(chunks), spec["threshold"], started, clock, extra)


def case_ppo(spec: dict[str, Any]) -> dict[str, Any]:
    """Brax PPO with our lanes, unroll = our K, our network sizes; one rollout of every lane per training step."""
    started, clock = _child_start(spec)
    from brax.training.agents.ppo import train as ppo

    from hopper_mjx.interop.brax_env import BraxHopperEnv

    cfg = _config(spec)
    tcfg, dcfg, lanes = cfg.train, cfg.ddpg, spec["lanes"]
    minibatches = spec["ppo_minibatches"]
    env = BraxHopperEnv(cfg)
    curve, chunks = [], []
    ppo.train(
        env,
        num_timesteps=spec["budget"],
        episode_length=env.episode_length,
        action_repeat=1,
        num_envs=lanes,
        unroll_length=tcfg.env_steps_per_iter,
        batch_size=lanes // minibatches,  # batch_size * num_minibatches = lanes: one rollout of every lane
        num_minibatches=minibatches,
        num_updates_per_batch=spec["ppo_epochs"],
        learning_rate=spec["ppo_lr"],
        entropy_cost=spec["ppo_entropy"],
        discounting=dcfg.gamma,
        gae_lambda=0.95,
        clipping_epsilon=0.2,
        max_grad_norm=dcfg.grad_clip,
        reward_scaling=dcfg.reward_scale,
        normalize_observations=True,
        num_eval_envs=spec["eval_envs"],
        num_evals=spec["evals"] + 1,
        deterministic_eval=True,
        network_factory=_ppo_networks(dcfg.actor_hidden, dcfg.critic_hidden),
        seed=spec["seed"],
        progress_fn=_brax_progress(curve, chunks, cfg.env.control_dt, spec["evals"]),
    )
    per_step = lanes * tcfg.env_steps_per_iter
    extra = {
        "unroll_length": tcfg.env_steps_per_iter,
        "num_minibatches": minibatches,
        "batch_size": lanes // minibatches,
        "num_updates_per_batch": spec["ppo_epochs"],
        "updates_per_env_step": minibatches * spec["ppo_epochs"] / per_step,
        "gradient_steps": curve[-1]["env_steps"] // per_step * minibatches * spec["ppo_epochs"],
        "learning_rate": spec["ppo_lr"],
        "entropy_cost": spec["ppo_entropy"],
        "networks": {"policy": list(dcfg.actor_hidden), "value": list(dcfg.critic_hidden)},
    }
    return _summarize("ppo", curve, chunks, _steady_brax(chunks), spec["threshold"], started, clock, extra)


CASES = {"ddpg": case_ddpg, "sac": case_sac, "ppo": case_ppo}


# ----- parent -----


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    import hopper_mjx  # noqa: F401  # first: it quiets mujoco.mjx's "Failed to import warp" that brax would print

    return CASES[spec["agent"]](spec)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--agents", nargs="+", choices=AGENTS, default=list(AGENTS), help="default: all three")
    parser.add_argument("--preset", default="quick", help="config preset for the env and our DDPG (default quick)")
    parser.add_argument("--lanes", type=int, help=f"parallel lanes, every agent (default {DEFAULT_LANES})")
    parser.add_argument("--budget", type=int, help="env (control) steps per agent, all lanes together "
                        f"(default: the preset's iterations * K * lanes; --quick {QUICK_BUDGET:,})")  # fmt: skip
    parser.add_argument("--evals", type=int, help=f"evaluations after step 0 (default {DEFAULT_EVALS})")
    parser.add_argument("--eval-envs", type=int, help=f"evaluation lanes (default {DEFAULT_EVAL_ENVS})")
    parser.add_argument(
        "--threshold",
        type=float,
        default=DEFAULT_THRESHOLD,
        help=f"common eval return to reach (default {DEFAULT_THRESHOLD:g})",
    )
    parser.add_argument("--env-steps-per-iter", type=int, help="K for ours (PPO's unroll; SAC: updates U / K)")
    parser.add_argument("--updates-per-iter", type=int, help="U for ours (a multiple of K, for SAC to match)")
    parser.add_argument("--sac-lr", type=float, default=3e-4, help="Brax SAC's one learning rate")
    parser.add_argument("--ppo-lr", type=float, default=3e-4)
    parser.add_argument("--ppo-entropy", type=float, default=1e-3, help="PPO entropy cost")
    parser.add_argument("--ppo-minibatches", type=int, default=4, help="must divide the lanes")
    parser.add_argument("--ppo-epochs", type=int, default=4, help="PPO passes over each rollout")
    parser.add_argument("--physics", help="robot.physics for every agent: mjx or mujoco-c (default: the preset's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cold", action="store_true", help="no persistent compilation cache: compile_s is real")
    parser.add_argument("--stall-s", type=float, default=1800.0, help="kill a child silent this long (hang)")


def plan(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Plan:
    from hopper_mjx.config import PRESETS, ConfigError, replace  # light: no JAX work in the parent

    if args.preset not in PRESETS:
        parser.error(f"unknown preset {args.preset!r}; choose from {sorted(PRESETS)}")
    lanes = args.lanes or (QUICK_LANES if args.quick else DEFAULT_LANES)
    overrides = {"lanes": lanes}
    for name in ("env_steps_per_iter", "updates_per_iter"):
        if getattr(args, name):
            overrides[name] = getattr(args, name)
    try:
        tcfg = replace(
            PRESETS[args.preset], train=overrides, robot={"physics": args.physics} if args.physics else {}
        ).train
    except ConfigError as err:
        parser.error(str(err))
    k, u = tcfg.env_steps_per_iter, tcfg.updates_per_iter
    budget = args.budget or (QUICK_BUDGET if args.quick else tcfg.iterations * k * lanes)
    evals = args.evals or (QUICK_EVALS if args.quick else DEFAULT_EVALS)
    eval_envs = args.eval_envs or (QUICK_EVAL_ENVS if args.quick else DEFAULT_EVAL_ENVS)
    if "sac" in args.agents and (u < k or u % k):
        parser.error(f"SAC matches our updates per env step only when U ({u}) is a multiple of K ({k})")
    if "ppo" in args.agents and lanes % args.ppo_minibatches:
        parser.error(f"--ppo-minibatches {args.ppo_minibatches} must divide the lanes ({lanes})")
    warmup_steps = tcfg.warmup_iters * k * lanes
    if budget <= warmup_steps:
        parser.error(f"--budget {budget} must exceed the warm-up ({tcfg.warmup_iters} iterations = {warmup_steps})")
    if evals < 2:
        parser.error("--evals must be >= 2: steps/s is measured on the chunks after the first (which compiles)")
    shared = {
        "preset": args.preset,
        "lanes": lanes,
        "budget": budget,
        "evals": evals,
        "eval_envs": eval_envs,
        "threshold": args.threshold,
        "env_steps_per_iter": args.env_steps_per_iter,
        "updates_per_iter": args.updates_per_iter,
        "sac_lr": args.sac_lr,
        "ppo_lr": args.ppo_lr,
        "ppo_entropy": args.ppo_entropy,
        "ppo_minibatches": args.ppo_minibatches,
        "ppo_epochs": args.ppo_epochs,
        "physics": args.physics,
        "seed": args.seed,
        "cold": args.cold,
    }
    total = args.stall_s * (evals + 2)
    cases = [
        Case(
            {"agent": agent, "lanes": lanes, "budget": budget},
            {"agent": agent, **shared},
            args.stall_s,
            args.stall_s,
            total,
        )
        for agent in args.agents
    ]
    extra = {
        "preset": args.preset,
        "physics": args.physics or PRESETS[args.preset].robot.physics,
        "lanes": lanes,
        "budget_env_steps": budget,
        "evals": evals,
        "eval_envs": eval_envs,
        "threshold": args.threshold,
        "goal": "our DDPG's env steps/s >= Brax SAC's at equal lanes and updates per env step",
    }
    return Plan(cases, extra)


def finish(results: list[dict[str, Any]], args: argparse.Namespace) -> dict[str, Any]:
    """The goal: our env steps/s over Brax SAC's, both measured in this run."""
    by_agent = {r["agent"]: r for r in results}
    ours = by_agent.get("ddpg", {}).get("steps_per_s")
    sac = by_agent.get("sac", {}).get("steps_per_s")
    if not (ours and sac):
        return {"goal_result": None}
    print(f"\nour DDPG / Brax SAC env steps/s: {ours / sac:.3f} ({'meets' if ours >= sac else 'misses'} the goal)")
    return {"goal_result": {"ddpg_over_sac_steps_per_s": round(ours / sac, 3), "meets_goal": ours >= sac}}


BENCHMARK = Benchmark(
    name="peers",
    module="benchmarks.peers",
    doc=__doc__ or "",
    plan=plan,
    measure=measure,
    add_arguments=add_arguments,
    finish=finish,
    short=("steps_per_s", "compile_s", "train_s", "final_return", "train_s_to_threshold", "hang", "error"),
    columns=(
        ("agent", "agent"),
        ("lanes", "lanes"),
        ("env_steps", "env steps"),
        ("updates_per_env_step", "updates/env step"),
        ("steps_per_s", "env steps/s"),
        ("compile_s", "compile s"),
        ("train_s", "train s"),
        ("wall_s", "wall s"),
        ("final_return", "final return"),
        ("best_return", "best return"),
        ("train_s_to_threshold", "train s to threshold"),
        ("env_steps_to_threshold", "steps to threshold"),
        ("hang", "hang"),
    ),
)

if __name__ == "__main__":
    sys.exit(main(BENCHMARK))
