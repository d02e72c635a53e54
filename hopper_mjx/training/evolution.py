"""Evolution strategies on a policy's output layer, against the pushes it falls to (our extension, after the
cloning of hopper_mjx.training.imitation).

The late-flight pushes that the cloned beyond policy loses stand on an edge: a small change of the actor saves
or loses them, and fitting the search's recordings further loses them (docs/learning.md). So this optimizes the
outcome itself. From each training seed's state 0.1 s before its push (the policy's own lead, as the recovery
search copies it), many lanes run the policy with antithetic Gaussian perturbations of its output layer for
`after_s` seconds. Each perturbation scores the fraction of that time its lanes stayed up, averaged over each
group's falls and (weighted by `keep_weight`) its survivors; the centred ranks give the gradient (OpenAI's ES),
and Adam takes the step. The seeds are the ones the policy falls on plus `anchors` survivors per group, so that
what it keeps is scored too.

    python -m hopper_mjx.training.evolution --policy policies/beyond.npz --out runs/es.npz \
        --group push32:36:40:3300000:300 --group push32_dirs:32:0:3600000:240 --group push_random:0:0:3500000:240

A group is SCENARIO:FORCE_MIN:FORCE_MAX:FIRST_SEED:SEEDS[:ANCHORS] (the recovery search's --scenario,
--push-force, --force-max, --seed and --seeds; 0 keeps the scenario's force; ANCHORS replaces --anchors there). Training seeds only: 3,000,000 and up.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from hopper_mjx import memory
from hopper_mjx.config import ConfigError
from hopper_mjx.evaluation import recovery
from hopper_mjx.evaluation.setup import EvalError, enable_compilation_cache
from hopper_mjx.numpy_policy import NORMALIZER_EPS

FIRST_TRAINING_SEED = 3_000_000  # above the test (1,000,000 up) and validation (2,000,000 up) seeds


@dataclass(frozen=True)
class Group:
    """One set of pushed seeds: a recovery-search scenario, its force, and the seeds."""

    scenario: str
    force_min: float  # N; 0 = the scenario's own force
    force_max: float  # N; above 0 each seed's force is drawn from [force_min, force_max]
    first_seed: int
    seeds: int
    anchors: int = -1  # survivors scored; -1 = Evolution.anchors

    @classmethod
    def parse(cls, text: str) -> Group:
        parts = text.split(":")
        try:
            scenario, fmin, fmax, first, n, *anchors = parts
            if len(anchors) > 1:
                raise ValueError
            return cls(scenario, float(fmin), float(fmax), int(first), int(n), *(int(a) for a in anchors))
        except ValueError:
            raise EvalError(
                f"--group {text!r}: expected SCENARIO:FORCE_MIN:FORCE_MAX:FIRST_SEED:SEEDS[:ANCHORS]"
            ) from None

    @property
    def name(self) -> str:
        return f"{self.scenario}:{self.force_min:g}:{self.force_max:g}"


@dataclass(frozen=True)
class Evolution:
    """What to evolve, against which pushes, and how far."""

    policy: str
    groups: tuple[Group, ...]
    pairs: int = 10  # antithetic pairs per generation (lanes: (2 * pairs + 1) x seeds scored)
    generations: int = 16
    sigma: float = 0.02  # perturbation scale, in the output layer's weights
    lr: float = 0.003  # Adam's rate on the ES gradient
    after_s: float = 3.0  # s after each push that are scored
    anchors: int = 40  # survivors per group scored beside the falls
    keep_weight: float = 1.0  # weight of the survivors' score against the falls' in each group
    rng_seed: int = 0

    def __post_init__(self) -> None:
        if not self.groups:
            raise EvalError("give at least one --group")
        for g in self.groups:
            if g.anchors < -1:
                raise EvalError(f"--group {g.name}: its anchors must be >= 0, got {g.anchors}")
            if g.first_seed < FIRST_TRAINING_SEED or g.seeds < 1:
                raise EvalError(
                    f"--group {g.name}: seeds must be training seeds (from {FIRST_TRAINING_SEED:,}; the test and "
                    f"validation seeds lie below), at least one, got {g.seeds} from {g.first_seed:,}"
                )
        finite = all(np.isfinite(x) for x in (self.sigma, self.lr, self.after_s, self.keep_weight))
        if not (self.pairs >= 1 and self.generations >= 1 and self.anchors >= 0 and finite and self.keep_weight >= 0):
            raise EvalError(
                f"--pairs and --generations must be >= 1, --anchors and --keep-weight >= 0, all finite: {self}"
            )
        if not (self.sigma > 0 and self.lr > 0 and 0 < self.after_s <= 30):
            raise EvalError(f"--sigma and --lr must be > 0 and --after-s in (0, 30] s, got {self}")


def _states(ev: Evolution) -> tuple[recovery.Base, list, np.ndarray]:
    """The base policy, every seed's state 0.1 s before its push, and each state's group index."""
    base, states, group = None, [], []
    for i, g in enumerate(ev.groups):
        search = recovery.Search(
            scenario=g.scenario,
            push_force=g.force_min,
            force_max=g.force_max,
            policy=ev.policy,
            phases="all",
            seed=g.first_seed,
            seeds=g.seeds,
            after_s=ev.after_s,
        )
        if base is None:
            base = recovery.make_base(search)
            if base.params is None or not base.corrects_stance:  # before the minutes spent on the states
                raise EvalError(f"--policy {ev.policy}: needs a policy that also corrects the stance PD (beyond)")
        pushes = recovery.pushes_of(search)
        for seed, push in zip(range(g.first_seed, g.first_seed + g.seeds), pushes, strict=True):
            states.append(recovery.state_before_push(base, search, seed, push)[0])
            group.append(i)
    return base, states, np.array(group)


def _stack(states: list, copies: int = 1) -> object:
    """One EnvState whose lanes are `states`' lanes, the whole block repeated `copies` times."""
    lanes = jax.tree.map(lambda *x: jnp.concatenate(x), *(s.lanes for s in states))
    lanes = jax.tree.map(lambda x: jnp.tile(x, (copies,) + (1,) * (x.ndim - 1)), lanes)
    return states[0].replace(lanes=lanes)


def check_lanes_fit(one_lane_bytes: int, lanes: int, horizon: int) -> None:
    """Refuse, in one line, a generation whose lanes (the state, its successor and XLA's copy of it, and each step's
    up flag) would not fit in memory."""
    memory.check_fits(
        lanes * (3 * one_lane_bytes + horizon),
        f"scoring {lanes:,} lanes for {horizon} control steps",
        "lower --pairs, --anchors or the groups' seeds",
    )


def make_scorer(base: recovery.Base, horizon: int) -> Callable:
    """score(state, W [lanes, hidden, 2], b [lanes, 2]) -> control steps each lane stayed up (at most horizon):
    the policy with each lane's own output layer."""
    layers, mean, var, clip = base.params
    hidden = layers[:-1]

    def act(obs: jax.Array, w: jax.Array, b: jax.Array) -> jax.Array:
        x = jnp.clip((obs - mean) / jnp.sqrt(var + NORMALIZER_EPS), -clip, clip)
        for kernel, bias in hidden:
            x = jnp.maximum(x @ kernel + bias, 0.0)
        return jnp.tanh(jnp.einsum("li,lio->lo", x, w) + b)

    @jax.jit
    def score(state: object, w: jax.Array, b: jax.Array) -> jax.Array:
        def body(carry: tuple, _: None) -> tuple:
            s, up = carry
            s = base.env.step(s, act(s.obs, w, b))
            up = up & ~s.lanes.terminated  # a lane that fell stays down (the env has reset it)
            return (s, up), up

        _, alive = jax.lax.scan(body, (state, jnp.ones(w.shape[0], bool)), None, length=horizon)
        return jnp.sum(alive, axis=0)

    return score


def evolve(ev: Evolution, log: Callable[[str], None] = print) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """(output kernel, output bias, a record per generation) after `ev.generations` steps."""
    start = time.perf_counter()
    base, states, group = _states(ev)
    dt = base.env.cfg.env.control_dt
    horizon = int(round((recovery.LEAD_S + ev.after_s) / dt))
    score = make_scorer(base, horizon)
    w0, b0 = base.params[0][-1]
    n = len(states)
    alone = np.asarray(score(_stack(states), jnp.repeat(w0[None], n, 0), jnp.repeat(b0[None], n, 0)))
    fell = np.flatnonzero(alone < horizon)
    rng = np.random.default_rng(ev.rng_seed)
    anchors = []
    for i, g in enumerate(ev.groups):
        kept = np.flatnonzero((alone >= horizon) & (group == i))
        wanted = ev.anchors if g.anchors < 0 else g.anchors
        anchors.append(rng.choice(kept, size=min(len(kept), wanted), replace=False))
        log(f"{g.name}: the policy falls on {int(((alone < horizon) & (group == i)).sum())} of {g.seeds} seeds")
    chosen = np.concatenate([fell, *anchors]).astype(int)
    if not len(fell):
        raise EvalError("the policy falls on none of these seeds: nothing to evolve against")
    groups_of, is_fall = group[chosen], np.arange(len(chosen)) < len(fell)
    parts = [  # (lanes, weight): each group's falls and its survivors
        (lanes, weight)
        for g in np.unique(groups_of)
        for lanes, weight in (((groups_of == g) & is_fall, 1.0), ((groups_of == g) & ~is_fall, ev.keep_weight))
        if lanes.any()
    ]
    members, seeds = 2 * ev.pairs + 1, len(chosen)
    check_lanes_fit(memory.tree_bytes(states[0].lanes), members * seeds, horizon)
    state = _stack([states[i] for i in chosen], members)
    log(f"scoring {len(fell)} falls and {seeds - len(fell)} survivors, {members * seeds:,} lanes per generation")
    theta = jnp.concatenate([w0.ravel(), b0.ravel()])
    optimizer = optax.adam(ev.lr)
    opt_state = optimizer.init(theta)
    key = jax.random.PRNGKey(ev.rng_seed)
    rows = []
    for generation in range(ev.generations):
        tick = time.perf_counter()
        key, k = jax.random.split(key)
        eps = jax.random.normal(k, (ev.pairs, theta.size))
        pop = jnp.concatenate([theta[None], theta + ev.sigma * eps, theta - ev.sigma * eps])  # [members, params]
        w = jnp.repeat(pop[:, : w0.size].reshape(members, *w0.shape), seeds, axis=0)
        b = jnp.repeat(pop[:, w0.size :], seeds, axis=0)
        up = np.asarray(score(state, w, b)).reshape(members, seeds) / horizon
        fitness = sum(weight * up[:, lanes].mean(1) for lanes, weight in parts) / sum(wt for _, wt in parts)
        ranks = np.argsort(np.argsort(fitness[1:])) / (2 * ev.pairs - 1) - 0.5  # centred, in [-0.5, 0.5]
        gradient = -((ranks[: ev.pairs] - ranks[ev.pairs :]) @ np.asarray(eps)) / (2 * ev.pairs * ev.sigma)
        updates, opt_state = optimizer.update(jnp.asarray(gradient, jnp.float32), opt_state, theta)
        theta = optax.apply_updates(theta, updates)
        row = {
            "generation": generation,
            "fitness": round(float(fitness[0]), 4),  # the policy before this generation's step
            "falls_saved": int((up[0, : len(fell)] >= 1).sum()),
            "survivors_kept": int((up[0, len(fell) :] >= 1).sum()),
            "seconds": round(time.perf_counter() - tick, 1),
        }
        rows.append(row)
        log(json.dumps(row))
    log(f"{ev.generations} generations in {time.perf_counter() - start:.0f} s")
    w_out = np.asarray(theta[: w0.size].reshape(w0.shape), np.float32)
    return w_out, np.asarray(theta[w0.size :], np.float32), rows


def write_policy(
    path: str | Path, ev: Evolution, kernel: np.ndarray, bias: np.ndarray, rows: list, command: str
) -> None:
    """The source policy file with its output layer replaced, and its metadata saying how (the source's kept)."""
    source = Path(ev.policy)
    with np.load(source, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    last = max(int(k.split("_")[1]) for k in arrays if k.startswith("kernel_"))
    if arrays[f"kernel_{last}"].shape != kernel.shape or arrays[f"bias_{last}"].shape != bias.shape:
        raise EvalError(f"{source}: its output layer is not {kernel.shape} / {bias.shape}")
    metadata = json.loads(str(arrays["metadata"]))
    metadata["source"] = {
        "policy": str(source),
        "sha256": hashlib.sha256(source.read_bytes()).hexdigest(),
        "command": metadata.get("command"),
    }
    metadata["command"] = command
    metadata["evolution"] = {**asdict(ev), "last": rows[-1] if rows else None}
    arrays.update({f"kernel_{last}": kernel, f"bias_{last}": bias, "metadata": np.asarray(json.dumps(metadata))})
    np.savez(path, **arrays)


def main(argv: list[str] | None = None) -> int:
    from hopper_mjx.cli import OneLineParser

    defaults = {f.name: f.default for f in dataclasses.fields(Evolution) if f.name not in ("policy", "groups")}
    p = OneLineParser(prog="python -m hopper_mjx.training.evolution", description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True, help="the policy.npz to start from (one that corrects the stance PD)")
    p.add_argument("--out", required=True, help="the evolved policy (.npz)")
    p.add_argument(
        "--group", action="append", default=[], help="SCENARIO:FORCE_MIN:FORCE_MAX:FIRST_SEED:SEEDS[:ANCHORS]"
    )
    for name, value in defaults.items():
        p.add_argument(f"--{name.replace('_', '-')}", type=type(value), default=value)
    args = vars(p.parse_args(argv))
    out, groups = args.pop("out"), args.pop("group")
    enable_compilation_cache()
    try:
        ev = Evolution(groups=tuple(Group.parse(g) for g in groups), **args)
        recovery.check_output(out, "--out", ".npz")
        kernel, bias, rows = evolve(ev)
        command = "python -m hopper_mjx.training.evolution " + " ".join(sys.argv[1:] if argv is None else argv)
        write_policy(out, ev, kernel, bias, rows, command)
    except (EvalError, ConfigError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
