"""Evolution strategies on a policy's last layers, against the pushes it falls to (our extension, after the
cloning of hopper_mjx.training.imitation).

The late-flight pushes that the cloned beyond policy loses stand on an edge: a small change of the actor saves
or loses them, and fitting the search's recordings further loses them (docs/learning.md). So this optimizes the
outcome itself. From each training seed's state `lead_s` before its push (0.1 s, the recovery search's lead, as
the source policy reached it; 0.8 s or more starts the pushes at 0.8 s from the seed's start state, so that the
policy being evolved also steers into its push), many lanes run the policy with antithetic Gaussian perturbations
of its last `layers` layers (1: the output layer) until `after_s` seconds after the push. Each lane scores the
fraction of that time it stayed up, less `margin_weight` times its largest leg tilt over the fall's tilt (a
survivor that nearly fell scores less, so the survivors steer the search before they are lost). Each
perturbation's score averages its lanes over each group's falls and (weighted by `keep_weight`) its survivors;
the centred ranks give the gradient (OpenAI's ES), and Adam takes the step. The seeds are the ones the policy
falls on plus `anchors` survivors per group, so that what it keeps is scored too: drawn at random, or
(`anchor_choice="riskiest"`) those the policy tilted furthest on, the few a small change loses among the many it
keeps. With `fresh_seeds` each generation takes the next block of each group's seeds and finds the current
policy's falls and anchors there, so the search cannot fit one fixed set of seeds, and each generation's fall count
is the current policy's on seeds it has never been scored on.

    python -m hopper_mjx.training.evolution --policy policies/beyond_cloned.npz --out runs/es.npz \
        --group push32:36:40:3300000:300 --group push32_dirs:32:0:3600000:240 --group push_random:0:0:3500000:240

A group is SCENARIO:FORCE_MIN:FORCE_MAX:FIRST_SEED:SEEDS[:ANCHORS] (the recovery search's --scenario,
--push-force, --force-max, --seed and --seeds; 0 keeps the scenario's force; ANCHORS replaces --anchors there). Training seeds only: 3,000,000 and up.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from functools import partial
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
from hopper_mjx.sim.signals import read_signals
from hopper_mjx.training.checkpoint import source_record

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
    sigma: float = 0.02  # perturbation scale, in the perturbed layers' weights
    lr: float = 0.003  # Adam's rate on the ES gradient
    after_s: float = 3.0  # s after each push that are scored
    lead_s: float = recovery.LEAD_S  # s before each push the evolved policy takes over (from the start, if sooner)
    anchors: int = 40  # survivors per group scored beside the falls
    keep_weight: float = 1.0  # weight of the survivors' score against the falls' in each group
    layers: int = 1  # the last layers perturbed (1 = the output layer)
    margin_weight: float = 0.0  # charge on a lane's largest leg tilt / env.max_leg_tilt (1 for a fall)
    anchor_choice: str = "random"  # the survivors scored: 'random', or 'riskiest' (the largest leg tilt first)
    fresh_seeds: bool = False  # each generation scores the next block of each group's seeds, not the first again
    perturb: str = "all"  # the weights perturbed: 'all' of the last layers, or 'thrust' (the thrust output's alone)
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
        numbers = (self.sigma, self.lr, self.after_s, self.lead_s, self.keep_weight, self.margin_weight)
        finite = all(np.isfinite(x) for x in numbers)
        counts = self.pairs >= 1 and self.generations >= 1 and self.layers >= 1 and self.anchors >= 0
        if not (counts and finite and self.keep_weight >= 0 and self.margin_weight >= 0):
            raise EvalError(
                "--pairs, --generations and --layers must be >= 1, --anchors, --keep-weight and --margin-weight "
                f">= 0, all finite: {self}"
            )
        if self.anchor_choice not in ("random", "riskiest"):
            raise EvalError(f"--anchor-choice must be 'random' or 'riskiest', got {self.anchor_choice!r}")
        if self.perturb not in ("all", "thrust"):
            raise EvalError(f"--perturb must be 'all' or 'thrust', got {self.perturb!r}")
        if not (self.sigma > 0 and self.lr > 0 and 0 < self.after_s <= 30 and 0 < self.lead_s <= 10):
            raise EvalError(f"--sigma and --lr must be > 0, --after-s in (0, 30] s and --lead-s in (0, 10], got {self}")


def _states(ev: Evolution, block: int = 0, base: recovery.Base | None = None) -> tuple[recovery.Base, list, np.ndarray]:
    """The base policy (made here unless given), every seed's state `ev.lead_s` before its push, and each state's
    group index; block b takes each group's seeds from first_seed + b * seeds."""
    states, group = [], []
    for i, g in enumerate(ev.groups):
        first = g.first_seed + block * g.seeds
        search = recovery.Search(
            scenario=g.scenario,
            push_force=g.force_min,
            force_max=g.force_max,
            policy=ev.policy,
            phases="all",
            seed=first,
            seeds=g.seeds,
            after_s=ev.after_s,
        )
        if base is None:
            base = recovery.make_base(search)
            if base.params is None or not base.corrects_stance:  # before the minutes spent on the states
                raise EvalError(f"--policy {ev.policy}: needs a policy that also corrects the stance PD (beyond)")
            if ev.layers > len(base.params[0]):
                raise EvalError(f"--layers {ev.layers}: the policy has {len(base.params[0])} layers")
            if ev.perturb == "thrust" and base.env.action_dim != 3:
                raise EvalError(
                    f"--perturb thrust: {ev.policy} has no thrust output (add one: python -m hopper_mjx.training.thrust)"
                )
        pushes = recovery.pushes_of(search)
        for seed, push in zip(range(first, first + g.seeds), pushes, strict=True):
            states.append(recovery.state_before_push(base, search, seed, push, ev.lead_s)[0])
            group.append(i)
    return base, states, np.array(group)


def _stack(states: list, copies: int = 1) -> object:
    """One EnvState whose lanes are `states`' lanes, the whole block repeated `copies` times."""
    stacked = recovery.stack_states(states)
    lanes = jax.tree.map(lambda x: jnp.tile(x, (copies,) + (1,) * (x.ndim - 1)), stacked.lanes)
    return stacked.replace(lanes=lanes)


def check_lanes_fit(one_lane_bytes: int, lanes: int, horizon: int) -> None:
    """Refuse, in one line, a generation whose lanes (the state, its successor and XLA's copy of it, and each step's
    up flag) would not fit in memory."""
    memory.check_fits(
        lanes * (3 * one_lane_bytes + horizon),
        f"scoring {lanes:,} lanes for {horizon} control steps",
        "lower --pairs, --anchors or the groups' seeds",
    )


def pick_anchors(kept: np.ndarray, peak: np.ndarray, wanted: int, choice: str, rng: np.random.Generator) -> np.ndarray:
    """`wanted` of the survivors `kept` (their largest leg tilts `peak`): at random, or the riskiest first."""
    if choice == "riskiest":
        return kept[np.argsort(-peak, kind="stable")[:wanted]]
    return rng.choice(kept, size=min(len(kept), wanted), replace=False)


def make_scorer(base: recovery.Base, horizon: int, layers: int = 1) -> Callable:
    """score(state, members) -> (control steps each lane stayed up, at most horizon; its largest leg tilt over
    env.max_leg_tilt while up, 1 for a fall): the policy with each member's own last `layers` layers, `members` a
    list of (kernel [M, in, out], bias [M, out]) from the first of them to the output layer, the lanes split into
    M equal blocks in order (member-major), so no weights are copied per lane."""
    weights, mean, var, clip = base.params
    fixed = weights[:-layers]
    ids, max_tilt = base.env.robot.ids, base.env.cfg.env.max_leg_tilt

    def act(obs: jax.Array, members: list) -> jax.Array:
        x = jnp.clip((obs - mean) / jnp.sqrt(var + NORMALIZER_EPS), -clip, clip)
        for kernel, bias in fixed:
            x = jnp.maximum(x @ kernel + bias, 0.0)
        x = x.reshape(members[0][0].shape[0], -1, x.shape[-1])  # [M, lanes per member, in]
        for i, (kernel, bias) in enumerate(members):
            x = jnp.einsum("msi,mio->mso", x, kernel) + bias[:, None]
            x = jnp.tanh(x) if i == len(members) - 1 else jnp.maximum(x, 0.0)
        return x.reshape(obs.shape[0], -1)

    def tilt(data: object) -> jax.Array:
        return jnp.max(jnp.abs(read_signals(ids, data).leg_angles)) / max_tilt

    @jax.jit
    def score(state: object, members: list) -> tuple[jax.Array, jax.Array]:
        def body(carry: tuple, _: None) -> tuple:
            s, up, peak = carry
            s = base.env.step(s, act(s.obs, members))
            up = up & ~s.lanes.terminated  # a lane that fell stays down (the env has reset it)
            peak = jnp.where(up, jnp.maximum(peak, jax.vmap(tilt)(s.lanes.data)), 1.0)
            return (s, up, peak), up

        lanes = state.lanes.obs.shape[0]
        start = (state, jnp.ones(lanes, bool), jnp.zeros(lanes))
        (_, _, peak), alive = jax.lax.scan(body, start, None, length=horizon)
        return jnp.sum(alive, axis=0), peak

    return score


def _unflatten(theta: jax.Array, shapes: list[tuple]) -> list[jax.Array]:
    """The flat parameter vector(s) [..., n] cut into arrays of `shapes` (leading axes kept)."""
    out, at = [], 0
    for shape in shapes:
        size = int(np.prod(shape))
        out.append(theta[..., at : at + size].reshape(*theta.shape[:-1], *shape))
        at += size
    return out


def perturbed(shapes: list[tuple], which: str) -> jax.Array:
    """1 for each weight of the flat vector (the last layers' kernels and biases, in `shapes`' order) that the
    search perturbs, else 0: every one, or ('thrust') the output kernel's third column and the third bias only."""
    if which == "all":
        return jnp.ones(sum(int(np.prod(s)) for s in shapes))
    parts = [np.zeros(s) for s in shapes]
    parts[-2][:, 2] = 1.0  # the output layer's kernel [hidden, 3]: the thrust output's weights
    parts[-1][2] = 1.0  # and its bias
    return jnp.asarray(np.concatenate([p.ravel() for p in parts]), jnp.float32)


def check_something_to_score(falls: int, anchors: int, block: int) -> None:
    """The first block of seeds must hold falls (there is nothing to evolve against otherwise); a later block of
    fresh seeds needs falls or anchors (a generation with no lane to score cannot take a step)."""
    if not falls and (block == 0 or not anchors):
        where = "these seeds" if block == 0 else f"block {block} of the seeds (generation {block + 1}) and no anchors"
        fix = "" if block == 0 else "; give --anchors above 0 (the generations done are in --snapshots)"
        raise EvalError(f"the policy falls on none of {where}: nothing to evolve against{fix}")


PAD_LANES = 16  # with fresh seeds each generation's seeds scored are padded to a multiple of this (fewer compiles)


def evolve(
    ev: Evolution, log: Callable[[str], None] = print, on_generation: Callable[[int, list, list], None] | None = None
) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[dict]]:
    """(the last `ev.layers` layers as (kernel, bias), a record per generation) after `ev.generations` steps;
    `on_generation(g, layers, rows)` gets the layers after each step and the records so far."""
    start = time.perf_counter()
    base, states, group = _states(ev)
    dt = base.env.cfg.env.control_dt
    horizon = int(round((ev.lead_s + ev.after_s) / dt))
    score = make_scorer(base, horizon, ev.layers)
    own = [a for layer in base.params[0][-ev.layers :] for a in layer]  # kernel, bias, kernel, bias, ...
    shapes = [tuple(a.shape) for a in own]
    theta = jnp.concatenate([a.ravel() for a in own])
    mask = perturbed(shapes, ev.perturb)
    members = 2 * ev.pairs + 1
    rng = np.random.default_rng(ev.rng_seed)

    def layers_of(pop: jax.Array) -> list:
        """Each member's layers from its row of `pop` [M, weights]: [(kernel [M, ...], bias [M, ...]), ...]."""
        arrays = _unflatten(pop, shapes)
        return list(zip(arrays[::2], arrays[1::2], strict=True))

    def scored(states: list, group: np.ndarray, theta: jax.Array, block: int = 0) -> tuple:
        """The lanes to score: the falls of the policy `theta` and each group's anchors (with fresh seeds padded
        with copies of the first to a multiple of PAD_LANES, the padding scored by no part), stacked `members`
        times; the parts' (lanes, weight); the falls' and the scored lanes' counts. A later block of fresh seeds may
        hold no falls (scored on its anchors); the first must."""
        alone, alone_peak = (np.asarray(a) for a in score(_stack(states), layers_of(theta[None])))
        fell = np.flatnonzero(alone < horizon)
        anchors = []
        for i, g in enumerate(ev.groups):
            kept = np.flatnonzero((alone >= horizon) & (group == i))
            wanted = ev.anchors if g.anchors < 0 else g.anchors
            anchors.append(pick_anchors(kept, alone_peak[kept], wanted, ev.anchor_choice, rng))
            log(f"{g.name}: the policy falls on {int(((alone < horizon) & (group == i)).sum())} of {g.seeds} seeds")
        check_something_to_score(len(fell), sum(len(a) for a in anchors), block)
        chosen = np.concatenate([fell, *anchors]).astype(int)
        used = len(chosen)
        if ev.fresh_seeds:
            chosen = np.concatenate([chosen, np.full(-used % PAD_LANES, chosen[0])])
        groups_of, index = group[chosen], np.arange(len(chosen))
        parts = [  # (lanes, weight): each group's falls and its survivors
            (lanes, weight)
            for g in np.unique(groups_of)
            for lanes, weight in (
                ((groups_of == g) & (index < len(fell)), 1.0),
                ((groups_of == g) & (index >= len(fell)) & (index < used), ev.keep_weight),
            )
            if lanes.any()
        ]
        check_lanes_fit(memory.tree_bytes(states[0].lanes), members * len(chosen), horizon)
        tilt = alone_peak[chosen[len(fell) : used]].mean() if used > len(fell) else None
        log(
            f"scoring {len(fell)} falls and {used - len(fell)} survivors"
            + (f" (largest leg tilt {tilt:.3f} of a fall's)" if tilt is not None else "")
            + f", {members * len(chosen):,} lanes per generation, {int(mask.sum()):,} weights perturbed"
        )
        return _stack([states[i] for i in chosen], members), parts, len(fell), used

    state, parts, falls, used = scored(states, group, theta)
    optimizer = optax.adam(ev.lr)
    opt_state = optimizer.init(theta)
    key = jax.random.PRNGKey(ev.rng_seed)
    rows = []
    for generation in range(ev.generations):
        tick = time.perf_counter()
        if ev.fresh_seeds and generation:
            _, states, group = _states(ev, generation, base)
            state, parts, falls, used = scored(states, group, theta, block=generation)
        key, k = jax.random.split(key)
        eps = jax.random.normal(k, (ev.pairs, theta.size)) * mask  # the weights not perturbed never move
        pop = jnp.concatenate([theta[None], theta + ev.sigma * eps, theta - ev.sigma * eps])  # [members, params]
        steps_up, peak = score(state, layers_of(pop))
        seeds = state.lanes.obs.shape[0] // members
        up = np.asarray(steps_up).reshape(members, seeds) / horizon
        peak = np.asarray(peak).reshape(members, seeds)
        lane_score = up - ev.margin_weight * np.minimum(peak, 1.0)
        fitness = sum(weight * lane_score[:, lanes].mean(1) for lanes, weight in parts) / sum(wt for _, wt in parts)
        ranks = np.argsort(np.argsort(fitness[1:])) / (2 * ev.pairs - 1) - 0.5  # centred, in [-0.5, 0.5]
        gradient = -((ranks[: ev.pairs] - ranks[ev.pairs :]) @ np.asarray(eps)) / (2 * ev.pairs * ev.sigma)
        updates, opt_state = optimizer.update(jnp.asarray(gradient, jnp.float32), opt_state, theta)
        theta = optax.apply_updates(theta, updates)
        row = {
            "generation": generation,
            "fitness": round(float(fitness[0]), 4),  # the policy before this generation's step
            "falls": falls,  # of the policy before this step, on this generation's seeds
            "falls_saved": int((up[0, :falls] >= 1).sum()),
            "survivors_kept": int((up[0, falls:used] >= 1).sum()),
            "survivors_peak_tilt": round(float(peak[0, falls:used].mean()), 4) if used > falls else None,
            "seconds": round(time.perf_counter() - tick, 1),
        }
        rows.append(row)
        log(json.dumps(row))
        if on_generation is not None:
            on_generation(generation, _layers_of(theta, shapes), rows)
    log(f"{ev.generations} generations in {time.perf_counter() - start:.0f} s")
    return _layers_of(theta, shapes), rows


def _layers_of(theta: jax.Array, shapes: list[tuple]) -> list[tuple[np.ndarray, np.ndarray]]:
    arrays = [np.asarray(a, np.float32) for a in _unflatten(theta, shapes)]
    return list(zip(arrays[::2], arrays[1::2], strict=True))


def write_policy(
    path: str | Path, ev: Evolution, layers: list[tuple[np.ndarray, np.ndarray]], rows: list, command: str
) -> None:
    """The source policy file with its last layers replaced by `layers` [(kernel, bias), ...], and its metadata
    saying how (the source's kept)."""
    source = Path(ev.policy)
    with np.load(source, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    count = 1 + max(int(k.split("_")[1]) for k in arrays if k.startswith("kernel_"))
    if len(layers) > count:
        raise EvalError(f"{source}: has {count} layers, not {len(layers)}")
    for i, (kernel, bias) in zip(range(count - len(layers), count), layers, strict=True):
        if arrays[f"kernel_{i}"].shape != kernel.shape or arrays[f"bias_{i}"].shape != bias.shape:
            raise EvalError(f"{source}: its layer {i} is {arrays[f'kernel_{i}'].shape}, not {kernel.shape}")
        arrays.update({f"kernel_{i}": kernel, f"bias_{i}": bias})
    metadata = json.loads(str(arrays["metadata"]))
    metadata["source"] = source_record(source, metadata)
    metadata["command"] = command
    metadata["evolution"] = {**asdict(ev), "last": rows[-1] if rows else None}
    arrays["metadata"] = np.asarray(json.dumps(metadata))
    np.savez(path, **arrays)


def snapshot_path(out: str | Path, generation: int) -> Path:
    """Where --snapshots writes the policy after `generation` (0-based): out.g{generation + 1}.npz."""
    out = Path(out)
    return out.with_name(f"{out.stem}.g{generation + 1}{out.suffix}")


def main(argv: list[str] | None = None) -> int:
    from hopper_mjx.cli import OneLineParser

    defaults = {f.name: f.default for f in dataclasses.fields(Evolution) if f.name not in ("policy", "groups")}
    p = OneLineParser(prog="python -m hopper_mjx.training.evolution", description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True, help="the policy.npz to start from (one that corrects the stance PD)")
    p.add_argument("--out", required=True, help="the evolved policy (.npz)")
    p.add_argument(
        "--group", action="append", default=[], help="SCENARIO:FORCE_MIN:FORCE_MAX:FIRST_SEED:SEEDS[:ANCHORS]"
    )
    p.add_argument(
        "--snapshots", action="store_true", help="also write the policy after each generation: OUT.g1.npz, ..."
    )
    for name, value in defaults.items():
        if isinstance(value, bool):
            p.add_argument(f"--{name.replace('_', '-')}", action="store_true")
        else:
            p.add_argument(f"--{name.replace('_', '-')}", type=type(value), default=value)
    args = vars(p.parse_args(argv))
    out, groups, snapshots = args.pop("out"), args.pop("group"), args.pop("snapshots")
    enable_compilation_cache()
    try:
        ev = Evolution(groups=tuple(Group.parse(g) for g in groups), **args)
        recovery.check_output(out, "--out", ".npz")
        command = "python -m hopper_mjx.training.evolution " + " ".join(sys.argv[1:] if argv is None else argv)

        def snapshot(generation: int, layers: list, rows: list) -> None:
            write_policy(snapshot_path(out, generation), ev, layers, rows, command)

        progress = partial(print, flush=True)  # shown as it comes, also when written to a file
        layers, rows = evolve(ev, progress, snapshot if snapshots else None)
        write_policy(out, ev, layers, rows, command)
    except (EvalError, ConfigError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
