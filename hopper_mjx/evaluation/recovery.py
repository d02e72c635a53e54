"""Could any arm torques have survived this disturbance? A sampling search over open-loop arm torques.

Every controller here falls on mostly the same push_random seeds (pushed late in flight, mostly). Whether that
is the robot's limit or the controllers' is a question the batched env answers directly: copy the lane's state
from just before the push into many lanes, add a different random sequence of arm torques to each for a few
seconds after the push begins (on top of the classical controller, which carries on alone afterwards), and count
the lanes that stay up. `--phases flight` adds them in flight only, the paper's split of work (the stance PD of
Eq. 4-5 untouched); `--phases all` in stance too. With `--iterations` above 1 it is a cross-entropy search: each
round samples around the sequences that stayed up longest in the round before.

    python -m hopper_mjx.evaluation.recovery --scenario push_random --seed 1000006 --samples 256

The sequences start when the push does (none acts before it), are piecewise constant over `--knot-s`, and are
Gaussian with `--sigma` (action units, clipped to the torque limit). `--push-force` replaces the scenario's force
(push32 at 36 N: 1.2x the classical controller's sweep threshold). `--delay-steps 1` starts them one control
step later: a policy's action in the push's first step comes from the observation taken before the push began, so
only what is added after that step is within a policy's reach. Lane 0 adds nothing: the classical controller
alone, which must fall for the question to mean anything. A survivor is a proof that a controller
acting in those phases can survive the disturbance from that state; no survivor proves nothing.

`--policy` adds the torques to a learned policy's instead (its flight torques, and its stance correction if it
has one; with a thrust output, env.thrust_correction, its thrust too, or with `--channels thrust` its thrust alone,
the arms left to the policy). With `--demos-out` the search runs on every seed of `--seeds` the base controller falls on and records
the least-effort survivors as demonstrations (observation -> action), which `train.clone_demos` fits an actor to:

    python -m hopper_mjx.evaluation.recovery --policy policies/robust.npz --phases all --scenario push32 \
        --push-force 32 --force-max 40 --seed 3000000 --seeds 200 --iterations 6 --after-s 4 --demos-out demos.npz
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from hopper_mjx import control as ctl
from hopper_mjx.config import Config, ConfigError, replace
from hopper_mjx.env import EnvState, HopperEnv, corrects_stance
from hopper_mjx.evaluation.rollout import schedule_for
from hopper_mjx.evaluation.scenarios import SCENARIOS, Disturbance
from hopper_mjx.evaluation.setup import (
    FIRST_EVAL_SEED,
    EvalError,
    check_seeds,
    config_from_policy,
    enable_compilation_cache,
    eval_config,
    load_policy,
    policy_params,
)
from hopper_mjx.numpy_policy import mlp_forward
from hopper_mjx.sim.signals import OBS_DIM

LEAD_S = 0.1  # s simulated from the copied state before the push begins (nothing added there)
FORCE_STREAM = 1  # the per-seed force of --force-max comes from np.random.default_rng([seed, FORCE_STREAM])


@dataclass(frozen=True)
class Search:
    """What to search: one seed (or `seeds` from it) of one scenario, the base controller, and the sequences'
    shape and spread."""

    scenario: str = "push_random"
    seed: int = FIRST_EVAL_SEED
    samples: int = 256  # lanes per round
    iterations: int = 1  # rounds (1 = pure random sampling)
    phases: str = "flight"  # 'flight' (the paper's split) or 'all'
    window_s: float = 2.0  # s after the push begins during which torques are added
    knot_s: float = 0.05  # s each added torque is held
    sigma: float = 0.5  # spread of the first round's torques, action units (1 = the torque limit)
    after_s: float = 10.0  # s after the push begins a lane must stay up to count
    rng_seed: int = 0
    push_force: float = 0.0  # N; above 0 it replaces the scenario's push force (push32 at 36 N: the sweep's question)
    force_max: float = 0.0  # N; above 0 each seed's force is drawn uniformly from [push_force, force_max]
    policy: str = ""  # a policy.npz to add the torques to instead of the classical controller
    seeds: int = 1  # seeds from `seed` (record_demonstrations searches those the base controller falls on)
    keep: int = 4  # record_demonstrations: the least-effort survivors recorded per seed
    delay_steps: int = 0  # control steps of the push before anything is added (1: what a policy can react to)
    channels: str = "all"  # the actions added to: 'all', or 'thrust' (env.thrust_correction's alone; arms the base's)

    def __post_init__(self) -> None:
        if self.phases not in ("flight", "all"):
            raise EvalError(f"--phases must be 'flight' or 'all', got {self.phases!r}")
        if self.samples < 2 or self.iterations < 1 or not self.sigma > 0:
            raise EvalError(f"--samples must be >= 2, --iterations >= 1 and --sigma > 0, got {self}")
        if not 0.0 <= self.push_force < float("inf"):
            raise EvalError(f"--push-force must be a finite force >= 0 N (0 = the scenario's), got {self.push_force}")
        if not (self.force_max == 0.0 or 0.0 < self.push_force <= self.force_max < float("inf")):
            raise EvalError(
                f"--force-max must be 0 (off) or a finite force >= --push-force > 0, got {self.force_max} "
                f"(--push-force {self.push_force})"
            )
        if self.seeds < 1 or self.keep < 1:
            raise EvalError(f"--seeds and --keep must be >= 1, got {self.seeds} and {self.keep}")
        if self.delay_steps < 0:
            raise EvalError(f"--delay-steps must be >= 0 control steps, got {self.delay_steps}")
        if self.channels not in ("all", "thrust"):
            raise EvalError(f"--channels must be 'all' or 'thrust', got {self.channels!r}")


@dataclass(frozen=True, eq=False)  # hashed by identity: a static argument of the jitted advance
class Base:
    """The controller the torques are added to: the env, and the actor's weights (None: the classical one)."""

    env: HopperEnv
    params: tuple | None
    corrects_stance: bool  # the actor's action is also its stance correction (env.stance_correction)


def make_base(search: Search) -> Base:
    """The base controller: the classical one (its torques plus the addition: in flight, or in every phase, stance
    PD + the addition), or a policy's; its env's stance PD takes the addition (env.stance_correction 1) where needed."""
    if not search.policy:
        stance = 1.0 if search.phases == "all" else 0.0
        # The README's classical column: eval.py --controller baseline --physics mujoco-c (the default config's frames).
        base = replace(Config(), robot={"physics": "mujoco-c"}, env={"stance_correction": stance})
        return Base(HopperEnv(eval_config("residual", 40.0 + search.after_s, base)), None, False)  # past any push
    policy = load_policy(search.policy)
    trained = config_from_policy(policy, log=lambda _: None)
    if trained.env.policy_in_all_phases:
        raise EvalError(f"--policy {search.policy}: a policy acting in all phases has no stance PD to add to")
    corrects = corrects_stance(trained)
    stance = 1.0 if search.phases == "all" or corrects else 0.0
    cfg = replace(trained, robot={"physics": "mujoco-c"}, env={"stance_correction": stance})
    env = HopperEnv(eval_config("policy", 40.0 + search.after_s, cfg))
    return Base(env, policy_params(policy), corrects)


def _actions(base: Base, state: EnvState, added: jax.Array, flight_only: bool) -> tuple[jax.Array, jax.Array]:
    """(the env's action: the base's plus the addition, clipped; whether each lane is in flight)."""
    flight = (state.lanes.phase == ctl.FLIGHT)[:, None]
    if flight_only:
        added = jnp.where(flight, added, 0.0)
    if base.params is None:  # the residual env adds the action to the classical torques itself
        return added, flight[:, 0]
    layers, mean, var, clip = base.params
    own = mlp_forward(layers, mean, var, clip, state.obs, jnp)
    own = own if base.corrects_stance else jnp.where(flight, own, 0.0)  # its stance output is unused
    return jnp.clip(own + added, -1.0, 1.0), flight[:, 0]


def pushes_of(search: Search) -> list[Disturbance]:
    """Each seed's push (as eval.py gives seeds seed..seed+seeds-1), its force replaced or drawn as asked."""
    scenario = SCENARIOS.get(search.scenario)
    if scenario is None or scenario.kind not in ("fixed", "random_push", "directions"):
        raise EvalError(
            f"--scenario must name one push scenario (push25, push32, push_random, ...), got {search.scenario!r}"
        )
    check_seeds(search.seed, search.seeds)
    seeds = range(search.seed, search.seed + search.seeds)
    plan, _ = scenario.lane_plan(list(seeds), 40.0)
    if plan[0].push_force <= 0.0:
        raise EvalError(f"scenario {search.scenario!r} has no push")
    if search.force_max > 0.0:
        forces = [np.random.default_rng([s, FORCE_STREAM]).uniform(search.push_force, search.force_max) for s in seeds]
        return [dataclasses.replace(p, push_force=float(f)) for p, f in zip(plan, forces, strict=True)]
    if search.push_force > 0.0:
        return [dataclasses.replace(p, push_force=search.push_force) for p in plan]
    return plan


def state_before_push(
    base: Base, search: Search, seed: int | None = None, push: Disturbance | None = None, lead_s: float = LEAD_S
) -> tuple[EnvState, float]:
    """One lane of the scenario's seed, stepped by the base controller to `lead_s` before its push begins (its
    start state when the push begins sooner)."""
    if push is None:
        push = pushes_of(dataclasses.replace(search, seeds=1))[0]
    seed = search.seed if seed is None else seed
    state = base.env.reset(jax.random.PRNGKey(seed), 1, schedule_for([push]))
    steps = max(0, int(round((push.push_start - lead_s) / base.env.cfg.env.control_dt)))
    state, fell = _advance(base, state, jnp.int32(steps))
    if bool(fell):
        raise EvalError(f"seed {seed} fell before its push at {push.push_start} s")
    return state, push.push_start


def stack_states(states: list[EnvState]) -> EnvState:
    """One EnvState whose lanes are the lanes of `states`, in order."""
    return states[0].replace(lanes=jax.tree.map(lambda *x: jnp.concatenate(x), *(s.lanes for s in states)))


@partial(jax.jit, static_argnums=0)
def _advance(base: Base, state: EnvState, steps: jax.Array) -> tuple[EnvState, jax.Array]:
    """`steps` control steps of the base controller; a traced count, so every seed reuses one compile."""

    def body(_: jax.Array, carry: tuple) -> tuple:
        s, fell = carry
        s = base.env.step(s, _actions(base, s, jnp.zeros((1, base.env.action_dim)), False)[0])
        return s, fell | s.lanes.terminated[0]

    return jax.lax.fori_loop(0, steps, body, (state, jnp.bool_(False)))


def added_torques(sequences: jax.Array, lead: int, per: int, delay: int, horizon: int) -> jax.Array:
    """(lanes, horizon, C) additions per control step from knots (lanes, K, C): nothing over the lead and the
    push's first `delay` steps, then each knot held `per` steps, then nothing."""
    n, knots, width = sequences.shape
    held = jnp.repeat(sequences, per, axis=1)
    after = horizon - lead - delay - knots * per
    return jnp.concatenate([jnp.zeros((n, lead + delay, width)), held, jnp.zeros((n, after, width))], axis=1)


def make_trial(base: Base, search: Search) -> tuple[Callable, int, int]:
    """trial(state, knots (lanes, K, the action's channels)) -> (control steps each lane stayed up, capped at the horizon; and over
    the first lead + delay + window steps, each step's observation, flight flag, action and applied arm torques)."""
    cfg = base.env.cfg
    dt = cfg.env.control_dt
    lead, per = int(round(LEAD_S / dt)), int(round(search.knot_s / dt))
    knots = int(round(search.window_s / search.knot_s))
    horizon = lead + int(round(search.after_s / dt))
    window = lead + search.delay_steps + knots * per
    if per < 1 or knots < 1 or window > horizon:
        raise EvalError(
            "need 0 < --knot-s <= --window-s and --delay-steps + --window-s <= --after-s, the knot a whole number "
            "of control steps"
        )
    flight_only = search.phases == "flight"
    if search.channels == "thrust" and base.env.action_dim != 3:
        raise EvalError(
            "--channels thrust needs a --policy with a thrust output (python -m hopper_mjx.training.thrust)"
        )

    @jax.jit
    def trial(state: EnvState, sequences: jax.Array) -> tuple:
        n = sequences.shape[0]
        added = added_torques(sequences, lead, per, search.delay_steps, horizon)

        def body(carry: tuple, a: jax.Array) -> tuple:
            s, up = carry
            action, flight = _actions(base, s, a, flight_only)
            new = base.env.step(s, action)
            up = up & ~new.lanes.terminated  # a lane that fell stays down (the env has reset it)
            torques = new.lanes.torques[:, 1:] / cfg.controller.arm_torque_limit
            return (new, up), (up, (s.obs, flight, action, torques))

        _, (alive, seen) = jax.lax.scan(body, (state, jnp.ones(n, bool)), added.transpose(1, 0, 2))
        return jnp.sum(alive, axis=0), jax.tree.map(lambda x: x[:window], seen)

    return trial, knots, horizon


def _cross_entropy(
    trial: Callable,
    one: EnvState,
    shape: tuple[int, int, int, float],
    search: Search,
    rng: np.random.Generator,
    log: Callable[[str], None],
) -> tuple[list[dict], np.ndarray, np.ndarray, tuple]:
    """The rounds of the search from a one-lane state: (a record per round, the last round's sequences, the
    control steps each stayed up, and what trial recorded of them). shape: (knots, the action's channels, horizon
    steps, control dt s)."""
    knots, channels, horizon, dt = shape
    state = one.replace(lanes=jax.tree.map(lambda x: jnp.repeat(x, search.samples, axis=0), one.lanes))
    mean, std = np.zeros((knots, channels)), np.full((knots, channels), search.sigma)
    elites = max(2, search.samples // 16)
    rounds = []
    for it in range(search.iterations):
        start = time.perf_counter()
        sequences = np.clip(mean + std * rng.standard_normal((search.samples, knots, channels)), -1.0, 1.0)
        sequences[0] = 0.0  # the base controller alone
        if search.channels == "thrust":
            sequences[..., :2] = 0.0  # the arms are the base's own
        up, seen = trial(state, jnp.asarray(sequences, jnp.float32))
        up = np.asarray(up)
        best = sequences[np.argsort(-up, kind="stable")[:elites]]
        mean, std = best.mean(0), np.maximum(best.std(0), 0.05)
        row = {
            "round": it,
            "survived": int((up[1:] >= horizon).sum()),
            "sampled": search.samples - 1,
            "classical_up_s": float(up[0] * dt - LEAD_S),  # s from the push's start (the base controller alone)
            "best_up_s": float(up[1:].max() * dt - LEAD_S),
            "median_up_s": float(np.median(up[1:]) * dt - LEAD_S),
            "seconds": round(time.perf_counter() - start, 1),
        }
        rounds.append(row)
        log(
            f"round {it}: {row['survived']} of {row['sampled']} sequences stayed up {search.after_s:g} s after the push "
            f"(the base alone: {row['classical_up_s']:.2f} s; median {row['median_up_s']:.2f} s; {row['seconds']:.0f} s)"
        )
    return rounds, sequences, up, seen


def search_recovery(search: Search, log: Callable[[str], None] = print) -> dict:
    """Run the search on `search.seed`; one record per round (survivors, the base controller's time up, the best)."""
    base = make_base(search)
    one, push_start = state_before_push(base, search)
    trial, knots, horizon = make_trial(base, search)
    shape = (knots, base.env.action_dim, horizon, base.env.cfg.env.control_dt)
    rounds, *_ = _cross_entropy(trial, one, shape, search, np.random.default_rng(search.rng_seed), log)
    return {"search": asdict(search), "push_start_s": push_start, "rounds": rounds}


def record_demonstrations(
    search: Search, log: Callable[[str], None] = print
) -> tuple[list[dict], dict[str, np.ndarray]]:
    """The search on every seed of `search.seeds` the base controller falls on, its least-effort survivors recorded.

    Returns a record per searched seed, and the demonstrations: over the push's lead, delay and window, each step's
    observation `obs` (N, 24), `flight` flag, `seed`, and `target`, the action that gives what the survivor
    applied to an actor that sets the flight torques and the stance correction (env.stance_correction 1): in
    flight the arm torques (action units), in stance the addition to the stance PD. A seed whose
    survivors are several is recorded `search.keep` times at most, the least mean squared additions first."""
    base = make_base(search)
    trial, knots, horizon = make_trial(base, search)
    shape = (knots, base.env.action_dim, horizon, base.env.cfg.env.control_dt)
    pushes = pushes_of(search)
    seeds = list(range(search.seed, search.seed + search.seeds))
    states = [state_before_push(base, search, seed, push)[0] for seed, push in zip(seeds, pushes, strict=True)]
    stacked = stack_states(states)
    alone, _ = trial(stacked, jnp.zeros((len(seeds), knots, base.env.action_dim), jnp.float32))
    fallen = [i for i, up in enumerate(np.asarray(alone)) if up < horizon]
    log(f"the base controller falls on {len(fallen)} of {len(seeds)} seeds; searching those")
    rows, parts = [], {"obs": [], "flight": [], "target": [], "seed": []}
    for i in fallen:
        rng = np.random.default_rng(seeds[i] + search.rng_seed)
        rounds, sequences, up, seen = _cross_entropy(trial, states[i], shape, search, rng, lambda _: None)
        survivors = np.flatnonzero(up[1:] >= horizon) + 1
        effort = np.mean(np.square(sequences[survivors]), axis=(1, 2))
        chosen = survivors[np.argsort(effort, kind="stable")[: search.keep]]
        obs, flight, action, torques = (np.asarray(x) for x in seen)  # (window steps, lanes, ...)
        for lane in chosen:
            f = flight[:, lane]
            parts["obs"].append(obs[:, lane])
            parts["flight"].append(f)
            # a learned base's action is the actor's own (flight torques, stance correction); on top of the
            # classical controller the action is only the addition, so in flight the target is what was applied
            applied = action[:, lane] if base.params is not None else np.clip(torques[:, lane], -1.0, 1.0)
            parts["target"].append(np.where(f[:, None], applied, action[:, lane]))
            parts["seed"].append(np.full(len(f), seeds[i]))
        row = {
            "seed": seeds[i],
            "push_force": pushes[i].push_force,
            "push_direction_deg": pushes[i].push_direction_deg,
            "push_start_s": pushes[i].push_start,
            "base_up_s": rounds[0]["classical_up_s"],
            "survived": rounds[-1]["survived"],
            "recorded": len(chosen),
            "least_effort": float(effort.min()) if len(chosen) else None,
        }
        rows.append(row)
        log(json.dumps(row))
    empty = {"obs": (0, OBS_DIM), "flight": (0,), "target": (0, base.env.action_dim), "seed": (0,)}
    demos = {k: np.concatenate(v) if v else np.zeros(empty[k]) for k, v in parts.items()}
    return rows, demos


def check_output(path: str | None, flag: str, suffix: str) -> None:
    """Refuse an output file the run could not write before the search spends its minutes (its folder made)."""
    if not path:
        return
    target = Path(path)
    if target.suffix != suffix:
        raise EvalError(f"{flag} {path!r}: the file name must end in {suffix}")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise EvalError(f"{flag} {path!r}: cannot make its folder ({error})") from None
    if target.is_dir() or not os.access(target.parent, os.W_OK):
        raise EvalError(f"{flag} {path!r}: not a writable file path")


def main(argv: list[str] | None = None) -> int:
    from hopper_mjx.cli import OneLineParser

    defaults = Search()
    p = OneLineParser(prog="python -m hopper_mjx.evaluation.recovery", description=__doc__.splitlines()[0])
    for name, value in asdict(defaults).items():
        p.add_argument(f"--{name.replace('_', '-')}", type=type(value), default=value)
    p.add_argument("--out", help="also write the record here (JSON)")
    p.add_argument(
        "--demos-out", help="search every seed of --seeds the base falls on; write the demonstrations (.npz)"
    )
    args = vars(p.parse_args(argv))
    out, demos_out = args.pop("out"), args.pop("demos_out")
    enable_compilation_cache()  # one process per seed: the next seed loads the compiled rollouts from disk
    try:
        search = Search(**args)
        check_output(out, "--out", ".json")
        check_output(demos_out, "--demos-out", ".npz")
        if demos_out:
            rows, demos = record_demonstrations(search)
            record = {"search": asdict(search), "seeds": rows, "demonstrations": int(len(demos["flight"]))}
            np.savez(demos_out, **demos)
            print(
                f"wrote {len(demos['flight'])} demonstration steps from {sum(r['recorded'] > 0 for r in rows)} seeds to {demos_out}"
            )
        else:
            record = search_recovery(search)
            print(json.dumps(record["rounds"][-1]))
    except (EvalError, ConfigError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if out:
        with open(out, "w") as f:
            json.dump(record, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
