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
(push32 at 36 N: 1.2x the classical controller's sweep threshold). Lane 0 adds nothing: the classical controller
alone, which must fall for the question to mean anything. A survivor is a proof that a controller
acting in those phases can survive the disturbance from that state; no survivor proves nothing.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from hopper_mjx.config import Config, ConfigError, replace
from hopper_mjx.env import ACTION_DIM, EnvState, HopperEnv
from hopper_mjx.evaluation.rollout import schedule_for
from hopper_mjx.evaluation.scenarios import SCENARIOS
from hopper_mjx.evaluation.setup import FIRST_EVAL_SEED, EvalError, check_seeds, enable_compilation_cache, eval_config

LEAD_S = 0.1  # s simulated from the copied state before the push begins (nothing added there)


@dataclass(frozen=True)
class Search:
    """What to search: one seed of one scenario, and the sequences' shape and spread."""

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

    def __post_init__(self) -> None:
        if self.phases not in ("flight", "all"):
            raise EvalError(f"--phases must be 'flight' or 'all', got {self.phases!r}")
        if self.samples < 2 or self.iterations < 1 or not self.sigma > 0:
            raise EvalError(f"--samples must be >= 2, --iterations >= 1 and --sigma > 0, got {self}")
        if not 0.0 <= self.push_force < float("inf"):
            raise EvalError(f"--push-force must be a finite force >= 0 N (0 = the scenario's), got {self.push_force}")


def recovery_env(search: Search) -> HopperEnv:
    """The classical controller with an added torque: in flight, or in every phase (stance PD + the addition)."""
    stance = 1.0 if search.phases == "all" else 0.0
    # The README's classical column: eval.py --controller baseline --physics mujoco-c (the default config's frames).
    base = replace(Config(), robot={"physics": "mujoco-c"}, env={"stance_correction": stance})
    return HopperEnv(eval_config("residual", 40.0 + search.after_s, base))  # past any push the scenarios make


def state_before_push(env: HopperEnv, search: Search) -> tuple[EnvState, float]:
    """One lane of the scenario's seed, stepped by the classical controller to LEAD_S before its push begins."""
    scenario = SCENARIOS.get(search.scenario)
    if scenario is None or scenario.kind not in ("fixed", "random_push", "directions"):
        raise EvalError(
            f"--scenario must name one push scenario (push25, push32, push_random, ...), got {search.scenario!r}"
        )
    check_seeds(search.seed, 1)
    plan, _ = scenario.lane_plan([search.seed], 40.0)
    push = plan[0]
    if push.push_force <= 0.0:
        raise EvalError(f"scenario {search.scenario!r} has no push")
    if search.push_force > 0.0:
        push = dataclasses.replace(push, push_force=search.push_force)
    state = env.reset(jax.random.PRNGKey(search.seed), 1, schedule_for([push]))
    steps = int(round((push.push_start - LEAD_S) / env.cfg.env.control_dt))
    state, fell = _advance(env, state, jnp.int32(steps))
    if bool(fell):
        raise EvalError(f"seed {search.seed} fell before its push at {push.push_start} s")
    return state, push.push_start


@partial(jax.jit, static_argnums=0)
def _advance(env: HopperEnv, state: EnvState, steps: jax.Array) -> tuple[EnvState, jax.Array]:
    """`steps` control steps of the classical controller; a traced count, so every seed reuses one compile."""

    def body(_: jax.Array, carry: tuple) -> tuple:
        s, fell = carry
        s = env.step(s, jnp.zeros((1, ACTION_DIM)))
        return s, fell | s.lanes.terminated[0]

    return jax.lax.fori_loop(0, steps, body, (state, jnp.bool_(False)))


def make_trial(env: HopperEnv, search: Search) -> tuple[Callable, int, int]:
    """trial(state, knots (samples, K, 2)) -> control steps each lane stayed up (capped at the horizon)."""
    dt = env.cfg.env.control_dt
    lead, per = int(round(LEAD_S / dt)), int(round(search.knot_s / dt))
    knots = int(round(search.window_s / search.knot_s))
    horizon = lead + int(round(search.after_s / dt))
    if per < 1 or knots < 1 or lead + knots * per > horizon:
        raise EvalError("need 0 < --knot-s <= --window-s <= --after-s, the knot a whole number of control steps")

    @jax.jit
    def trial(state: EnvState, sequences: jax.Array) -> jax.Array:
        held = jnp.repeat(sequences, per, axis=1)
        n = sequences.shape[0]
        actions = jnp.concatenate(
            [jnp.zeros((n, lead, ACTION_DIM)), held, jnp.zeros((n, horizon - lead - knots * per, ACTION_DIM))], axis=1
        )

        def body(carry: tuple, a: jax.Array) -> tuple:
            s, up = carry
            s = env.step(s, a)
            up = up & ~s.lanes.terminated  # a lane that fell stays down (the env has reset it)
            return (s, up), up

        _, alive = jax.lax.scan(body, (state, jnp.ones(n, bool)), actions.transpose(1, 0, 2))
        return jnp.sum(alive, axis=0)  # control steps the lane ended still up: the horizon for a survivor

    return trial, knots, horizon


def search_recovery(search: Search, log: Callable[[str], None] = print) -> dict:
    """Run the search; one record per round (survivors, the classical controller's time up, the best time up)."""
    env = recovery_env(search)
    dt = env.cfg.env.control_dt
    one, push_start = state_before_push(env, search)
    trial, knots, horizon = make_trial(env, search)
    state = one.replace(lanes=jax.tree.map(lambda x: jnp.repeat(x, search.samples, axis=0), one.lanes))
    rng = np.random.default_rng(search.rng_seed)
    mean, std = np.zeros((knots, ACTION_DIM)), np.full((knots, ACTION_DIM), search.sigma)
    elites = max(2, search.samples // 16)
    rounds = []
    for it in range(search.iterations):
        start = time.perf_counter()
        sequences = np.clip(mean + std * rng.standard_normal((search.samples, knots, ACTION_DIM)), -1.0, 1.0)
        sequences[0] = 0.0  # the classical controller alone
        up = np.asarray(trial(state, jnp.asarray(sequences, jnp.float32)))
        survived = up >= horizon
        best = sequences[np.argsort(-up, kind="stable")[:elites]]
        mean, std = best.mean(0), np.maximum(best.std(0), 0.05)
        row = {
            "round": it,
            "survived": int(survived[1:].sum()),
            "sampled": search.samples - 1,
            "classical_up_s": float(up[0] * dt - LEAD_S),  # s from the push's start
            "best_up_s": float(up[1:].max() * dt - LEAD_S),
            "median_up_s": float(np.median(up[1:]) * dt - LEAD_S),
            "seconds": round(time.perf_counter() - start, 1),
        }
        rounds.append(row)
        log(
            f"round {it}: {row['survived']} of {row['sampled']} sequences stayed up {search.after_s:g} s after the push "
            f"(classical alone: {row['classical_up_s']:.2f} s; median {row['median_up_s']:.2f} s; {row['seconds']:.0f} s)"
        )
    return {"search": asdict(search), "push_start_s": push_start, "rounds": rounds}


def main(argv: list[str] | None = None) -> int:
    from hopper_mjx.cli import OneLineParser

    defaults = Search()
    p = OneLineParser(prog="python -m hopper_mjx.evaluation.recovery", description=__doc__.splitlines()[0])
    for name, value in asdict(defaults).items():
        p.add_argument(f"--{name.replace('_', '-')}", type=type(value), default=value)
    p.add_argument("--out", help="also write the record here (JSON)")
    args = vars(p.parse_args(argv))
    out = args.pop("out")
    enable_compilation_cache()  # one process per seed: the next seed loads the compiled rollouts from disk
    try:
        record = search_recovery(Search(**args))
    except (EvalError, ConfigError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(json.dumps(record["rounds"][-1]))
    if out:
        with open(out, "w") as f:
            json.dump(record, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
