"""A warm start from demonstrations (our extension, as in DDPG from demonstrations): behaviour cloning of the
actor on the classical controller's arm torques, in every phase, before DDPG takes over.

For a policy that also acts in stance (env.policy_in_all_phases), where the paper's stance arm PD no longer
holds the robot up while the actor learns: the classical controller (the jump PD, the baseline flight
controller, the stance arm PD) drives the run's lanes under its disturbances for train.clone_demo_s; the
actor is fitted to the arm torques it applied (in action units) by train.clone_steps Adam steps on the mean
squared error, and the normalizer takes the demonstrations' statistics. The critic starts fresh; with
ddpg.actor_start it first learns the cloned actor's values.

With train.init_from the teacher is that run's deployed actor in flight and the stance arm PD in stance (the
paper's split, as the flight policy was trained): the actor keeps its flight and learns the stance PD, a warm
start for acting in every phase from a learned flight policy rather than from the classical flight controller.

For an actor that corrects the stance PD (env.stance_correction) the teacher's stance target is no correction,
and train.clone_demos adds recorded recoveries (`python -m hopper_mjx.evaluation.recovery --demos-out`: what
a search found survives pushes the teacher falls to) as train.clone_demo_share of every minibatch.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from hopper_mjx import control as ctl
from hopper_mjx.config import Config, ConfigError, replace
from hopper_mjx.ddpg import DDPG, DDPGState, deployed_actor, normalize, normalizer_update
from hopper_mjx.env import HopperEnv, corrects_stance

CLONE_LR = 1e-3  # Adam's rate for the supervised fit
CLONE_BATCH = 1024


def load_demos(paths: str, obs_dim: int, action_dim: int) -> tuple[np.ndarray, np.ndarray]:
    """(observations [N, obs_dim], target actions [N, action_dim]) from recovery searches' --demos-out files
    (several: comma-separated), each checked."""
    parts = [_load_one(path, obs_dim, action_dim) for path in paths.split(",")]
    return np.concatenate([o for o, _ in parts]), np.concatenate([t for _, t in parts])


def _load_one(path: str, obs_dim: int, action_dim: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as npz:
            obs, target = np.asarray(npz["obs"], np.float32), np.asarray(npz["target"], np.float32)
    except (OSError, KeyError, ValueError) as error:
        raise ConfigError(
            f"train.clone_demos {path!r}: not a demonstrations file with obs and target ({error})"
        ) from None
    if obs.ndim != 2 or obs.shape[1] != obs_dim or target.shape != (obs.shape[0], action_dim) or not len(obs):
        raise ConfigError(
            f"train.clone_demos {path!r}: needs obs (N, {obs_dim}) and target (N, {action_dim}), N > 0; "
            f"got {obs.shape} and {target.shape}"
        )
    if not (np.isfinite(obs).all() and np.isfinite(target).all() and np.abs(target).max() <= 1.0):
        raise ConfigError(f"train.clone_demos {path!r}: observations must be finite and targets within [-1, 1]")
    return obs, target


def demonstrations(
    cfg: Config, key: jax.Array, teacher: Callable[[jax.Array], jax.Array] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(observations [N, 24], the teacher's arm torques over env.action_scale [N, 2]) on train.lanes lanes for
    train.clone_demo_s seconds; steps that ended an episode (their torques are the reset's) are left out.

    teacher: None for the classical controller, else an actor (observations -> actions) that flies the arms in
    flight under the stance arm PD. For an actor that corrects the stance PD (env.stance_correction) the stance
    targets are 0 (no correction), and the steps that land or lift off (part flight, part stance) are left out."""
    flight = "baseline" if teacher is None else "policy"
    demo_cfg = replace(
        cfg,
        env={"flight_controller": flight, "policy_in_all_phases": False, "stance_correction": 0.0},
        train={"clone_demos": ""},  # the teacher's own steps (the recordings are the fit's, not the rollout's)
    )
    correction = corrects_stance(cfg)
    env = HopperEnv(demo_cfg)
    lanes, steps = cfg.train.lanes, max(1, round(cfg.train.clone_demo_s / cfg.env.control_dt))
    idle = jnp.zeros((lanes, env.action_dim))  # the classical controller ignores the action

    @jax.jit
    def rollout(key: jax.Array) -> tuple:
        def step(state: object, _: None) -> tuple:
            new = env.step(state, idle if teacher is None else teacher(state.obs))
            torques = jnp.clip(new.lanes.torques[:, 1:] / cfg.env.action_scale, -1.0, 1.0)
            kept = ~new.done
            if correction:  # flight: the torques; stance: none; a step that lands or lifts off is neither
                flight = state.lanes.phase == ctl.FLIGHT
                torques = jnp.where(flight[:, None], torques, 0.0)
                kept = kept & (flight == (new.lanes.phase == ctl.FLIGHT))
            return new, (state.obs, torques, kept)

        _, (obs, torques, kept) = jax.lax.scan(step, env.reset(key, lanes), None, length=steps)
        return obs, torques, kept

    obs, torques, kept = jax.device_get(rollout(key))
    kept = kept.reshape(-1)
    return obs.reshape(-1, env.obs_dim)[kept], torques.reshape(-1, env.action_dim)[kept]


def clone_actor(
    learner: DDPGState, ddpg: DDPG, cfg: Config, key: jax.Array, from_flight_policy: bool = False
) -> tuple[DDPGState, float]:
    """The learner with its actor (online, target and average) fitted to a teacher: the classical controller's torques (or,
    with `from_flight_policy`, to its own deployed actor's in flight and the stance PD's), and the final mean
    squared error (action units)."""
    k_demo, k_fit = jax.random.split(key)
    teacher = None
    if from_flight_policy:
        params, normalizer = deployed_actor(learner, cfg.ddpg), learner.normalizer
        learner = learner.replace(actor_params=params)  # the fit starts from the actor it imitates
        teacher = lambda obs: ddpg.actor.apply(params, normalize(normalizer, obs))  # noqa: E731
    obs, targets = demonstrations(cfg, k_demo, teacher)
    normalizer = normalizer_update(learner.normalizer, jnp.asarray(obs))
    obs, targets = jnp.asarray(obs), jnp.asarray(targets)
    share = cfg.train.clone_demo_share if cfg.train.clone_demos else 0.0
    if share:
        rec_obs, rec_targets = (
            jnp.asarray(x) for x in load_demos(cfg.train.clone_demos, obs.shape[1], targets.shape[1])
        )
    recorded = int(round(CLONE_BATCH * share))  # rows of each minibatch from the recorded recoveries
    optimizer = optax.adam(CLONE_LR)

    def error(params: object, o: jax.Array, t: jax.Array) -> jax.Array:
        return jnp.mean(jnp.sum(jnp.square(ddpg.actor.apply(params, normalize(normalizer, o)) - t), axis=-1))

    def loss(params: object, key: jax.Array) -> jax.Array:
        k_own, k_rec = jax.random.split(key)
        rows = jax.random.randint(k_own, (CLONE_BATCH - recorded,), 0, obs.shape[0])
        value = error(params, obs[rows], targets[rows])
        if recorded:
            rows = jax.random.randint(k_rec, (recorded,), 0, rec_obs.shape[0])
            value = (1.0 - share) * value + share * error(params, rec_obs[rows], rec_targets[rows])
        return value

    @jax.jit
    def fit(params: object, key: jax.Array) -> tuple:
        def one(carry: tuple, k: jax.Array) -> tuple:
            params, opt_state = carry
            value, grads = jax.value_and_grad(loss)(params, k)
            updates, opt_state = optimizer.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), value

        (params, _), losses = jax.lax.scan(
            one, (params, optimizer.init(params)), jax.random.split(key, cfg.train.clone_steps)
        )
        return params, losses[-100:].mean()

    params, final = fit(learner.actor_params, k_fit)
    copy = lambda tree: jax.tree.map(jnp.array, tree)  # noqa: E731 -- fresh buffers for each role
    cloned = learner.replace(
        actor_params=params,
        target_actor_params=copy(params),
        average_actor_params=copy(params),
        normalizer=normalizer,
    )
    return cloned, float(final)
