"""A policy with a thrust output, from one without (our extension, env.thrust_correction).

The source actor keeps its arm outputs exactly, and gains a third, the addition to the jump PD's T1. Without
`--demos` that output's weights are zero: the policy acts as its source until the evolution
(hopper_mjx.training.evolution) trains it. With `--demos` (recovery searches of the zero-thrust policy with
`--channels thrust --delay-steps 1`: the thrust that saved its falls, the arms its own) a thrust head of its own
hidden units is fitted to them, and to no thrust at all on the source's own states under its training
disturbances (the anchors), so what it keeps is not disturbed. The head sits beside the source's units in one
wider MLP (block-diagonal: no weight joins the two), so the file is a plain policy.npz and the arm outputs are
computed as before. One step late after a push the arms alone leave narrow basins; authority over the leg's
thrust widens them (docs/learning.md).

    python -m hopper_mjx.training.thrust --policy policies/beyond_cloned.npz --thrust-nm 36 --out runs/beyond_t36.npz
    python -m hopper_mjx.training.thrust --policy policies/beyond_cloned.npz --thrust-nm 36 --demos runs/tA.npz \
        --out runs/beyond_thrust.npz
"""

from __future__ import annotations

import hashlib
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
from hopper_mjx.config import MODEL_PATH, Config, ConfigError, config_from_dict, config_to_dict, replace
from hopper_mjx.env import ACTION_DIM, HopperEnv, action_scale
from hopper_mjx.evaluation.setup import EvalError, load_policy
from hopper_mjx.numpy_policy import NumpyPolicy, mlp_forward
from hopper_mjx.sim.signals import OBS_DIM
from hopper_mjx.training.checkpoint import source_record

Layers = list[tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class HeadFit:
    """How the thrust head is fitted: its size, the fit, and the anchor states' rollout."""

    hidden: int = 32  # units per hidden layer of the head (as many layers as the source has)
    steps: int = 4000  # Adam steps
    lr: float = 1e-3
    batch: int = 2048  # demonstration steps per Adam step, and as many anchor states
    anchor_weight: float = 1.0  # weight of "no thrust" on the anchor states against the demonstrations' fit
    anchor_lanes: int = 256  # lanes of the source's own rollout under its training disturbances
    anchor_s: float = 10.0  # s of that rollout (every step's observation is an anchor state)
    seed: int = 0

    def __post_init__(self) -> None:
        counts = self.hidden >= 1 and self.steps >= 1 and self.batch >= 1 and self.anchor_lanes >= 1
        numbers = (self.lr, self.anchor_weight, self.anchor_s)
        if not (counts and all(np.isfinite(numbers)) and self.lr > 0 and self.anchor_weight >= 0 and self.anchor_s > 0):
            raise EvalError(
                "--hidden, --fit-steps, --batch and --anchor-lanes must be >= 1, --lr and --anchor-s > 0, "
                f"--anchor-weight >= 0, all finite: {self}"
            )


def thrust_config(source: NumpyPolicy, thrust_nm: float, path: str | Path) -> Config:
    """The source's training config with env.thrust_correction `thrust_nm` N*m (and no cloning: the source's
    cloning made its arms, not the thrust; its own config is kept in the metadata's 'source')."""
    if source.action_dim != ACTION_DIM:
        raise EvalError(f"--policy {path}: has {source.action_dim} outputs, not {ACTION_DIM}; it has a thrust already")
    stored = source.metadata.get("config") if isinstance(source.metadata, dict) else None
    if not isinstance(stored, dict):
        raise EvalError(f"--policy {path}: carries no training config, so its thrust policy would have none")
    try:
        untaught = {"train": {"clone_steps": 0, "clone_demos": ""}, "ddpg": {"demo_weight": 0.0}}
        cfg = replace(config_from_dict(stored), **untaught, env={"thrust_correction": float(thrust_nm)})
    except ConfigError as error:
        raise EvalError(f"--thrust-nm {thrust_nm}: {error}") from None
    if cfg.env.action_dim != ACTION_DIM + 1:
        raise EvalError(f"--thrust-nm must be above 0 N*m, got {thrust_nm}")
    if not Path(cfg.robot.xml_path).is_file():  # trained in another checkout: this one's model (eval does the same)
        cfg = replace(cfg, robot={"xml_path": str(MODEL_PATH)})
    return cfg


def merged_layers(arms: Layers, head: Layers | None) -> Layers:
    """One MLP whose first outputs are `arms`' (the source's layers, unchanged) and whose last is the thrust:
    `head`'s (its own hidden units beside the source's, block-diagonal), or with no head a zero column."""
    if head is None:
        kernel, bias = arms[-1]
        column = np.zeros((kernel.shape[0], 1), kernel.dtype)
        return [*arms[:-1], (np.concatenate([kernel, column], axis=1), np.concatenate([bias, np.zeros(1, bias.dtype)]))]
    if len(head) != len(arms) or head[-1][0].shape[1] != 1:
        raise EvalError(f"the thrust head must have {len(arms)} layers and one output")
    merged = []
    for i, ((k_a, b_a), (k_h, b_h)) in enumerate(zip(arms, head, strict=True)):
        if i == 0:  # both read the observation
            kernel = np.concatenate([k_a, k_h], axis=1)
        else:  # each reads its own units only
            kernel = np.block(
                [[k_a, np.zeros((k_a.shape[0], k_h.shape[1]))], [np.zeros((k_h.shape[0], k_a.shape[1])), k_h]]
            )
        merged.append((kernel.astype(np.float32), np.concatenate([b_a, b_h]).astype(np.float32)))
    return merged


def check_anchors_fit(lanes: int, steps: int) -> None:
    """Refuse, in one line, anchor states (float32 observations, kept on the device and copied to the host, and
    the fit's copy) that would not fit in memory."""
    memory.check_fits(
        3 * lanes * steps * OBS_DIM * 4,
        f"{lanes:,} anchor lanes x {steps:,} steps",
        "lower --anchor-lanes or --anchor-s",
    )


def anchor_states(source: NumpyPolicy, cfg: Config, fit: HeadFit) -> np.ndarray:
    """Every observation of the source policy's own rollout (no thrust) on `fit.anchor_lanes` lanes for
    `fit.anchor_s` s under its training config's disturbances: the states on which the head must add nothing."""
    steps = max(1, round(fit.anchor_s / cfg.env.control_dt))
    check_anchors_fit(fit.anchor_lanes, steps)
    env = HopperEnv(cfg)
    layers = [(jnp.asarray(k), jnp.asarray(b)) for k, b in merged_layers(list(source.layers), None)]
    mean, var, clip = jnp.asarray(source.obs_mean), jnp.asarray(source.obs_var), float(source.obs_clip)

    @jax.jit
    def rollout(key: jax.Array) -> jax.Array:
        def step(state: object, _: None) -> tuple:
            return env.step(state, mlp_forward(layers, mean, var, clip, state.obs, jnp)), state.obs

        return jax.lax.scan(step, env.reset(key, fit.anchor_lanes), None, length=steps)[1]

    return np.asarray(rollout(jax.random.PRNGKey(fit.seed))).reshape(-1, OBS_DIM)


def fit_head(
    source: NumpyPolicy, demos: tuple[np.ndarray, np.ndarray], anchors: np.ndarray, fit: HeadFit, log: Callable
) -> tuple[Layers, dict]:
    """A thrust head (on the source's normalized observation; tanh out) fitted to the demonstrations' thrust
    `demos` (observations [N, 24], thrust [N] in action units) and to zero on `anchors` [M, 24]; its output
    layer starts at zero, so it starts adding nothing. Returns its layers and the final losses."""
    mean, var, clip = jnp.asarray(source.obs_mean), jnp.asarray(source.obs_var), float(source.obs_clip)
    sizes = [OBS_DIM] + [fit.hidden] * (len(source.layers) - 1) + [1]
    key = jax.random.PRNGKey(fit.seed)
    head = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        key, k = jax.random.split(key)
        scale = 0.0 if i == len(sizes) - 2 else np.sqrt(2.0 / n_in)  # He for the ReLU layers, zero out
        head.append((scale * jax.random.normal(k, (n_in, n_out)), jnp.zeros(n_out)))
    obs_d, thrust_d = jnp.asarray(demos[0]), jnp.asarray(demos[1])
    obs_a = jnp.asarray(anchors)
    optimizer = optax.adam(fit.lr)
    opt_state = optimizer.init(head)

    def losses(params: list, od: jax.Array, td: jax.Array, oa: jax.Array) -> tuple[jax.Array, jax.Array]:
        fitted = mlp_forward(params, mean, var, clip, od, jnp)[:, 0]
        added = mlp_forward(params, mean, var, clip, oa, jnp)[:, 0]
        return jnp.mean(jnp.square(fitted - td)), jnp.mean(jnp.square(added))

    @jax.jit
    def update(params: list, opt_state: object, key: jax.Array) -> tuple:
        kd, ka = jax.random.split(key)
        i = jax.random.randint(kd, (fit.batch,), 0, obs_d.shape[0])
        j = jax.random.randint(ka, (fit.batch,), 0, obs_a.shape[0])

        def loss(p: list) -> jax.Array:
            demo, anchor = losses(p, obs_d[i], thrust_d[i], obs_a[j])
            return demo + fit.anchor_weight * anchor

        grads = jax.grad(loss)(params)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state

    start = time.perf_counter()
    for step in range(fit.steps):
        key, k = jax.random.split(key)
        head, opt_state = update(head, opt_state, k)
        if (step + 1) % max(1, fit.steps // 4) == 0:
            demo, anchor = (float(x) for x in losses(head, obs_d, thrust_d, obs_a))
            log(f"fit step {step + 1}: demonstrations' squared error {demo:.4f}, anchors' squared thrust {anchor:.5f}")
    demo, anchor = (float(x) for x in losses(head, obs_d, thrust_d, obs_a))
    record = {
        "demo_mse": round(demo, 5),
        "demo_thrust_ms": round(float(jnp.mean(jnp.square(thrust_d))), 5),  # what the fit would leave at zero
        "anchor_ms": round(anchor, 6),
        "seconds": round(time.perf_counter() - start, 1),
    }
    return [(np.asarray(k, np.float32), np.asarray(b, np.float32)) for k, b in head], record


def load_thrust_demos(paths: str) -> tuple[np.ndarray, np.ndarray]:
    """(observations [N, 24], thrust [N]) from recovery --demos-out files of a thrust policy (comma-separated)."""
    from hopper_mjx.training.imitation import load_demos

    try:
        obs, target = load_demos(paths, OBS_DIM, ACTION_DIM + 1)
    except ConfigError as error:
        raise EvalError(str(error).replace("train.clone_demos", "--demos")) from None
    return obs, target[:, 2]


def with_thrust_output(
    policy: str | Path,
    thrust_nm: float,
    out: str | Path,
    command: str = "",
    demos: str = "",
    fit: HeadFit | None = None,
    log: Callable[[str], None] = print,
) -> Path:
    """Write `out`: `policy` (two actions, its training config in its metadata) with a third output that adds up
    to `thrust_nm` N*m to T1, zero or (with `demos`) a fitted head, its config's env.thrust_correction set so, and
    its source recorded."""
    path = Path(policy)
    source = load_policy(path)
    cfg = thrust_config(source, thrust_nm, path)
    metadata = dict(source.metadata)
    head, record = None, None
    if demos:
        fit = fit or HeadFit()
        obs, thrust = load_thrust_demos(demos)
        anchors = anchor_states(source, cfg, fit)
        log(f"fitting a thrust head to {len(obs):,} demonstration steps and {len(anchors):,} anchor states")
        head, record = fit_head(source, (obs, thrust), anchors, fit, log)
        files = {p: hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in demos.split(",")}
        metadata["thrust_head"] = {**asdict(fit), "demos": files, **record}
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files if not k.startswith(("kernel_", "bias_"))}
    for i, (kernel, bias) in enumerate(merged_layers(list(source.layers), head)):
        arrays.update({f"kernel_{i}": kernel, f"bias_{i}": bias})
    arrays["action_scale"] = np.asarray(action_scale(cfg), np.float32)
    metadata["source"] = source_record(path, metadata)
    metadata["config"] = config_to_dict(cfg)
    metadata["command"] = command
    arrays["metadata"] = np.asarray(json.dumps(metadata))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(out, **arrays)
    load_policy(out)  # what was written must read back
    return out


def main(argv: list[str] | None = None) -> int:
    from hopper_mjx.cli import OneLineParser
    from hopper_mjx.evaluation.recovery import check_output
    from hopper_mjx.evaluation.setup import enable_compilation_cache

    p = OneLineParser(prog="python -m hopper_mjx.training.thrust", description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True, help="the two-action policy.npz to start from")
    p.add_argument("--thrust-nm", type=float, required=True, help="N*m added to T1 at a full third action")
    p.add_argument("--out", required=True, help="the policy with a thrust output (.npz)")
    p.add_argument("--demos", default="", help="recovery --demos-out files (comma-separated) to fit a thrust head to")
    defaults = HeadFit()
    for name in ("hidden", "lr", "batch", "anchor_weight", "anchor_lanes", "anchor_s", "seed"):
        p.add_argument(
            f"--{name.replace('_', '-')}", type=type(getattr(defaults, name)), default=getattr(defaults, name)
        )
    p.add_argument("--fit-steps", type=int, default=defaults.steps, help="Adam steps of the head's fit")
    args = vars(p.parse_args(argv))
    policy, thrust_nm, out, demos = (args.pop(k) for k in ("policy", "thrust_nm", "out", "demos"))
    args["steps"] = args.pop("fit_steps")
    enable_compilation_cache()
    command = "python -m hopper_mjx.training.thrust " + " ".join(sys.argv[1:] if argv is None else argv)
    try:
        check_output(out, "--out", ".npz")  # before the fit's minutes
        fit = HeadFit(**args)
        written = with_thrust_output(policy, thrust_nm, out, command, demos, fit, partial(print, flush=True))
    except (EvalError, ConfigError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"wrote {written}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
