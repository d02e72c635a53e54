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
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from hopper_mjx.config import Config, replace
from hopper_mjx.ddpg import DDPG, DDPGState, deployed_actor, normalize, normalizer_update
from hopper_mjx.env import HopperEnv

CLONE_LR = 1e-3  # Adam's rate for the supervised fit
CLONE_BATCH = 1024


def demonstrations(
    cfg: Config, key: jax.Array, teacher: Callable[[jax.Array], jax.Array] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(observations [N, 24], the teacher's arm torques over env.action_scale [N, 2]) on train.lanes lanes for
    train.clone_demo_s seconds; steps that ended an episode (their torques are the reset's) are left out.

    teacher: None for the classical controller, else an actor (observations -> actions) that flies the arms in
    flight under the stance arm PD."""
    flight = "baseline" if teacher is None else "policy"
    demo_cfg = replace(cfg, env={"flight_controller": flight, "policy_in_all_phases": False})
    env = HopperEnv(demo_cfg)
    lanes, steps = cfg.train.lanes, max(1, round(cfg.train.clone_demo_s / cfg.env.control_dt))
    idle = jnp.zeros((lanes, env.action_dim))  # the classical controller ignores the action

    @jax.jit
    def rollout(key: jax.Array) -> tuple:
        def step(state: object, _: None) -> tuple:
            new = env.step(state, idle if teacher is None else teacher(state.obs))
            torques = jnp.clip(new.lanes.torques[:, 1:] / cfg.env.action_scale, -1.0, 1.0)
            return new, (state.obs, torques, ~new.done)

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
    optimizer = optax.adam(CLONE_LR)

    def loss(params: object, rows: jax.Array) -> jax.Array:
        action = ddpg.actor.apply(params, normalize(normalizer, obs[rows]))
        return jnp.mean(jnp.sum(jnp.square(action - targets[rows]), axis=-1))

    @jax.jit
    def fit(params: object, key: jax.Array) -> tuple:
        def one(carry: tuple, k: jax.Array) -> tuple:
            params, opt_state = carry
            value, grads = jax.value_and_grad(loss)(params, jax.random.randint(k, (CLONE_BATCH,), 0, obs.shape[0]))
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
