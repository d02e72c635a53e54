"""Tests of hopper_mjx.ddpg: the learner learns a toy task, and each building block does exactly its job."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_tasks import ACTION_DIM, OBS_DIM, evaluate, make_point_mass_trainer

from hopper_mjx.config import ConfigError, DDPGConfig
from hopper_mjx.ddpg import (
    Transition,
    categorical_projection,
    critic_target,
    deployed_actor,
    lane_scales,
    make_ddpg,
    n_step_transitions,
    noise_decay,
    noise_init,
    noise_reset,
    noise_sample,
    normalize,
    normalizer_init,
    normalizer_update,
    replay_init,
    replay_insert,
    replay_sample,
    soft_update,
)

# Point mass: the zero policy scores about -108, uniform random actions about -147, a tuned PD
# controller about -4.8; trained DDPG reached -6 to -11 over six seeds with the settings below.
LEARNED_RETURN_THRESHOLD = -20.0

TOY_CFG = DDPGConfig(
    actor_hidden=(64, 64),
    critic_hidden=(128, 128),
    actor_lr=1e-3,
    critic_lr=1e-3,
    gamma=0.95,
    tau=0.01,
    batch_size=256,
    buffer_size=20_000,
    noise="ou",
    noise_sigma=0.2,
    noise_decay=0.99,
    noise_sigma_min=0.05,
)
TOY_LOOP = dict(lanes=64, steps_per_iter=10, updates_per_iter=20, iterations=300, warmup_iters=1)

SMALL_CFG = DDPGConfig(actor_hidden=(16,), critic_hidden=(16,), batch_size=8, buffer_size=64, gamma=0.9, tau=0.1)


def _random_batch(key: jax.Array, n: int, terminated: float | np.ndarray = 0.0) -> Transition:
    k1, k2, k3, k4 = jax.random.split(key, 4)
    return Transition(
        obs=jax.random.normal(k1, (n, OBS_DIM)),
        action=jax.random.uniform(k2, (n, ACTION_DIM), minval=-1.0, maxval=1.0),
        reward=jax.random.normal(k3, (n,)),
        next_obs=jax.random.normal(k4, (n, OBS_DIM)),
        terminated=jnp.broadcast_to(jnp.asarray(terminated, jnp.float32), (n,)),
        steps=jnp.ones(n),
    )


# ---------------------------------------------------------------------------------------------------------------
# Learning


def test_ddpg_learns_point_mass():
    trainer = make_point_mass_trainer(TOY_CFG, **TOY_LOOP)
    result = trainer(jax.random.key(0))
    ddpg = make_ddpg(OBS_DIM, ACTION_DIM, TOY_CFG)

    eval_key = jax.random.key(1_000_000)  # never used in training
    learned = float(evaluate(lambda obs, k: ddpg.act(result.state, obs), eval_key))
    zero = float(evaluate(lambda obs, k: jnp.zeros((obs.shape[0], ACTION_DIM)), eval_key))
    rand = float(
        evaluate(lambda obs, k: jax.random.uniform(k, (obs.shape[0], ACTION_DIM), minval=-1.0, maxval=1.0), eval_key)
    )
    print(f"point mass mean return: learned {learned:.2f}, zero {zero:.2f}, random {rand:.2f}")

    # The threshold is out of reach of the trivial policies, so beating it means something was learned.
    assert zero < LEARNED_RETURN_THRESHOLD, f"zero policy {zero:.2f} already beats the threshold"
    assert rand < LEARNED_RETURN_THRESHOLD, f"random policy {rand:.2f} already beats the threshold"
    assert learned > LEARNED_RETURN_THRESHOLD, (
        f"learned policy {learned:.2f} <= threshold {LEARNED_RETURN_THRESHOLD} (zero {zero:.2f}, random {rand:.2f})"
    )

    loop = TOY_LOOP
    expected_updates = (loop["iterations"] - loop["warmup_iters"]) * loop["updates_per_iter"]
    assert int(result.state.update_count) == expected_updates
    collected = loop["iterations"] * loop["steps_per_iter"] * loop["lanes"]
    assert int(result.replay_size) == min(TOY_CFG.buffer_size, collected)
    assert int(result.state.normalizer.count) == collected
    for name, values in result.metrics.items():
        assert np.all(np.isfinite(np.asarray(values))), name


# ---------------------------------------------------------------------------------------------------------------
# Replay


def _items(ids: list[int]) -> dict[str, jax.Array]:
    ids_arr = jnp.asarray(ids, jnp.int32)
    return {"id": ids_arr, "vec": jnp.stack([ids_arr, -ids_arr], axis=-1).astype(jnp.float32)}


def test_replay_insert_wraps_around_and_keeps_newest():
    capacity = 5
    buffer = replay_init(capacity, {"id": jnp.zeros((), jnp.int32), "vec": jnp.zeros((2,), jnp.float32)})
    assert buffer.data["id"].shape == (5,) and buffer.data["vec"].shape == (5, 2)
    insert = jax.jit(replay_insert)

    buffer = insert(buffer, _items([1, 2, 3]))
    np.testing.assert_array_equal(buffer.data["id"], [1, 2, 3, 0, 0])
    assert int(buffer.position) == 3 and int(buffer.size) == 3

    buffer = insert(buffer, _items([4, 5, 6]))  # 4, 5 fill the end, 6 overwrites the oldest (1)
    np.testing.assert_array_equal(buffer.data["id"], [6, 2, 3, 4, 5])
    assert int(buffer.position) == 1 and int(buffer.size) == 5

    buffer = insert(buffer, _items([7, 8, 9]))
    np.testing.assert_array_equal(buffer.data["id"], [6, 7, 8, 9, 5])
    assert int(buffer.position) == 4 and int(buffer.size) == 5
    assert sorted(np.asarray(buffer.data["id"]).tolist()) == [5, 6, 7, 8, 9]  # the newest `capacity` items
    np.testing.assert_array_equal(buffer.data["vec"][:, 0], buffer.data["id"])  # leaves stay aligned
    np.testing.assert_array_equal(buffer.data["vec"][:, 1], -buffer.data["id"])

    buffer = insert(buffer, _items([10, 11, 12, 13, 14]))  # a full-capacity batch starting mid-buffer
    np.testing.assert_array_equal(buffer.data["id"], [11, 12, 13, 14, 10])
    assert int(buffer.position) == 4 and int(buffer.size) == 5

    with pytest.raises(ValueError):
        replay_insert(buffer, _items(list(range(6))))


def test_replay_insert_with_mask_packs_valid_items_only():
    buffer = replay_init(5, {"x": jnp.zeros(())})
    buffer = replay_insert(buffer, {"x": jnp.array([1.0, 2.0, 3.0])}, valid=jnp.array([True, False, True]))
    assert int(buffer.size) == 2 and int(buffer.position) == 2
    assert list(np.asarray(buffer.data["x"])) == [1.0, 3.0, 0.0, 0.0, 0.0]
    buffer = replay_insert(buffer, {"x": jnp.array([4.0, 5.0, 6.0, 7.0])}, valid=jnp.array([True, True, False, True]))
    assert int(buffer.size) == 5 and int(buffer.position) == 0
    assert list(np.asarray(buffer.data["x"])) == [1.0, 3.0, 4.0, 5.0, 7.0]


def test_replay_sample_only_returns_filled_items():
    buffer = replay_init(100, {"id": jnp.zeros((), jnp.int32), "vec": jnp.zeros((2,), jnp.float32)})
    buffer = replay_insert(buffer, _items([1, 2, 3, 4, 5, 6, 7]))
    sample = jax.jit(replay_sample, static_argnums=2)(buffer, jax.random.key(0), 2000)
    ids = np.asarray(sample["id"])
    assert ids.shape == (2000,) and sample["vec"].shape == (2000, 2)
    assert set(ids.tolist()) == {1, 2, 3, 4, 5, 6, 7}  # never an empty (zero) slot, every filled one drawn
    counts = np.bincount(ids, minlength=8)[1:]
    assert counts.min() > 2000 / 7 * 0.7  # roughly uniform
    np.testing.assert_array_equal(sample["vec"][:, 0], ids)


# ---------------------------------------------------------------------------------------------------------------
# Normalizer


def test_normalizer_matches_numpy_over_concatenated_batches():
    rng = np.random.default_rng(0)
    offsets = np.array([-5.0, 0.0, 3.0, 50.0])
    scales = np.array([0.1, 1.0, 2.0, 10.0])
    batches = [offsets + scales * rng.standard_normal((n, 4)) for n in (1, 7, 100, 1000, 3, 256)]

    state = normalizer_init(4)
    update = jax.jit(normalizer_update)
    for batch in batches:
        state = update(state, jnp.asarray(batch, jnp.float32))
    data = np.concatenate(batches)
    np.testing.assert_allclose(state.mean, data.mean(axis=0), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(state.var, data.var(axis=0), rtol=1e-4, atol=1e-4)
    assert int(state.count) == len(data)

    z = np.asarray(normalize(state, jnp.asarray(data, jnp.float32)))
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=1e-3)
    np.testing.assert_allclose(z.std(axis=0), 1.0, atol=1e-3)
    far = normalize(state, jnp.asarray(offsets + 1e3 * scales, jnp.float32), clip=5.0)
    np.testing.assert_array_equal(far, 5.0)


def test_normalizer_stays_accurate_in_float32_after_a_million_samples():
    data = 100.0 + 0.5 * jax.random.normal(jax.random.key(3), (1000, 1000, 3))  # 1000 batches of 1000 rows

    def step(state, batch):
        return normalizer_update(state, batch), None

    state, _ = jax.jit(lambda d: jax.lax.scan(step, normalizer_init(3), d))(data)
    flat = np.asarray(data, np.float64).reshape(-1, 3)
    np.testing.assert_allclose(state.mean, flat.mean(axis=0), rtol=1e-5)
    np.testing.assert_allclose(state.var, flat.var(axis=0), rtol=1e-3)


def test_normalizer_accepts_leading_dims_and_starts_as_identity():
    state = normalizer_init(2)
    obs = jnp.array([[3.0, -4.0]])
    np.testing.assert_allclose(normalize(state, obs), obs, atol=1e-6)
    data = jax.random.normal(jax.random.key(0), (5, 6, 2))  # e.g. [K steps, lanes, obs_dim]
    state = normalizer_update(state, data)
    np.testing.assert_allclose(state.mean, np.asarray(data).reshape(-1, 2).mean(0), atol=1e-5)


# ---------------------------------------------------------------------------------------------------------------
# Noise


def test_ou_noise_step_and_reset_zeroes_done_lanes_only():
    cfg = DDPGConfig(noise="ou", noise_sigma=0.3, noise_theta=0.15)
    state = noise_init(4, 2, cfg)
    for i in range(3):
        key = jax.random.key(i)
        previous = state.ou
        state, noise = noise_sample(state, key, cfg)
        expected = previous + 0.15 * (0.0 - previous) + 0.3 * jax.random.normal(key, (4, 2))
        np.testing.assert_allclose(noise, expected, rtol=1e-6, atol=1e-7)
        np.testing.assert_array_equal(state.ou, noise)
    assert np.all(np.asarray(state.ou) != 0.0)

    before = np.asarray(state.ou)
    state = jax.jit(noise_reset)(state, jnp.array([True, False, True, False]))
    np.testing.assert_array_equal(state.ou[0], 0.0)
    np.testing.assert_array_equal(state.ou[2], 0.0)
    np.testing.assert_array_equal(state.ou[1], before[1])
    np.testing.assert_array_equal(state.ou[3], before[3])


def test_gaussian_noise_is_memoryless():
    cfg = DDPGConfig(noise="gaussian", noise_sigma=0.2)
    state = noise_init(1000, 3, cfg)
    state, noise = noise_sample(state, jax.random.key(0), cfg)
    np.testing.assert_array_equal(state.ou, 0.0)
    assert abs(float(jnp.std(noise)) - 0.2) < 0.01


def test_lane_noise_scales_spread_log_evenly_and_decay_together():
    """ddpg.noise_sigma_max: lane i draws sigma * (max / sigma) ** (i / (lanes - 1)); 5 lanes from 0.05 to 0.8
    are 0.05, 0.1, 0.2, 0.4, 0.8 (by hand), and the decay scales every lane alike."""
    cfg = DDPGConfig(noise="gaussian", noise_sigma=0.05, noise_sigma_max=0.8, noise_decay=0.5, noise_sigma_min=0.0)
    np.testing.assert_allclose(lane_scales(5, cfg), [1.0, 2.0, 4.0, 8.0, 16.0], rtol=1e-6)
    state = noise_init(5, 2, cfg)
    key = jax.random.key(3)
    _, noise = noise_sample(state, key, cfg)
    per_lane = np.array([0.05, 0.1, 0.2, 0.4, 0.8])[:, None]
    np.testing.assert_allclose(noise, per_lane * jax.random.normal(key, (5, 2)), rtol=1e-5)
    _, decayed = noise_sample(noise_decay(state, cfg), key, cfg)
    np.testing.assert_allclose(decayed, 0.5 * np.asarray(noise), rtol=1e-5)
    np.testing.assert_array_equal(lane_scales(3, DDPGConfig()), 1.0)  # off by default
    with pytest.raises(ConfigError, match="noise_sigma_max"):
        DDPGConfig(noise_sigma=0.1, noise_sigma_max=0.05)


def test_noise_decay_floors_at_sigma_min():
    cfg = DDPGConfig(noise_sigma=0.3, noise_decay=0.5, noise_sigma_min=0.05)
    state = noise_init(2, 1, cfg)
    sigmas = []
    for _ in range(5):
        state = noise_decay(state, cfg)
        sigmas.append(float(state.sigma))
    np.testing.assert_allclose(sigmas, [0.15, 0.075, 0.05, 0.05, 0.05], rtol=1e-6)

    no_noise = DDPGConfig(noise_sigma=0.0, noise_sigma_min=0.05)  # the floor never raises sigma
    assert float(noise_decay(noise_init(2, 1, no_noise), no_noise).sigma) == 0.0


# ---------------------------------------------------------------------------------------------------------------
# Learner


def test_act_shapes_range_and_normalization():
    ddpg = make_ddpg(OBS_DIM, ACTION_DIM, SMALL_CFG)
    state = ddpg.init(jax.random.key(0))
    obs = jax.random.normal(jax.random.key(1), (7, OBS_DIM))
    assert ddpg.act(state, obs[0]).shape == (ACTION_DIM,)
    actions = jax.jit(ddpg.act)(state, obs)
    assert actions.shape == (7, ACTION_DIM)
    assert np.all(np.abs(np.asarray(actions)) <= 1.0)

    state = state.replace(normalizer=normalizer_update(state.normalizer, 3.0 + 2.0 * obs))
    expected = ddpg.actor.apply(state.actor_params, normalize(state.normalizer, obs))
    np.testing.assert_allclose(ddpg.act(state, obs), expected, rtol=1e-6)


def test_a_mirrored_actor_mirrors_its_action_and_the_numpy_forward_computes_it():
    """ddpg.mirror_actor: with the hopper's sign tables, mirroring a raw observation mirrors the action exactly, for
    each of the 4 images, after the normalizer has merged mirrored data (a flipped feature's mean is 0); a plain
    actor with the same weights does not; and NumPy's mlp_forward, which deploy and eval run, gives the same action."""
    from hopper_mjx.ddpg.networks import actor_layers
    from hopper_mjx.ddpg.normalizer import OBS_CLIP
    from hopper_mjx.numpy_policy import mlp_forward
    from hopper_mjx.sim.signals import OBS_DIM as HOPPER_OBS
    from hopper_mjx.sim.signals import OBS_NAMES, mirror_signs

    obs_signs, action_signs = mirror_signs(OBS_NAMES), mirror_signs(("T_2", "T_3"))
    mirrored = make_ddpg(HOPPER_OBS, 2, SMALL_CFG, (obs_signs, action_signs))
    plain = make_ddpg(HOPPER_OBS, 2, SMALL_CFG)
    state = mirrored.init(jax.random.key(0))
    # a random actor acting at full scale (the init's small last layer would hide a broken mirror in rounding)
    params = jax.tree.map(lambda p: 3.0 * jax.random.normal(jax.random.key(4), p.shape), state.actor_params)
    data = 1.0 + 2.0 * jax.random.normal(jax.random.key(1), (500, HOPPER_OBS))  # every feature off zero
    state = state.replace(actor_params=params, normalizer=normalizer_update(state.normalizer, data, obs_signs))
    flipped = np.asarray(obs_signs).min(axis=0) < 0
    np.testing.assert_allclose(np.asarray(state.normalizer.mean)[flipped], 0.0, atol=1e-5)
    obs = data[:16]
    action = np.asarray(mirrored.act(state, obs))
    assert np.abs(action).max() > 0.3
    for g in range(4):
        np.testing.assert_allclose(mirrored.act(state, obs * obs_signs[g]), action * action_signs[g], atol=1e-5)
    assert np.abs(np.asarray(plain.act(state, obs * obs_signs[1])) - action * action_signs[1]).max() > 1e-2
    layers, n, mirrors = actor_layers(jax.device_get(params)), state.normalizer, (obs_signs, action_signs)
    numpy_action = mlp_forward(layers, n.mean, n.var, OBS_CLIP, np.asarray(obs), np, mirrors)
    np.testing.assert_allclose(numpy_action, action, atol=1e-5)
    one = mlp_forward(layers, n.mean, n.var, OBS_CLIP, np.asarray(obs[0]), np, mirrors)  # one observation
    np.testing.assert_allclose(one, action[0], atol=1e-5)


def test_critic_target_bootstraps_unless_terminated():
    # Hand computation: y = reward_scale * r + gamma * (1 - terminated) * next_q.
    y = critic_target(
        reward=jnp.array([1.0, 1.0]),
        terminated=jnp.array([0.0, 1.0]),
        next_q=jnp.array([10.0, 10.0]),
        gamma=0.9,
        reward_scale=2.0,
    )
    np.testing.assert_allclose(y, [2.0 + 0.9 * 10.0, 2.0], rtol=1e-6)


def test_n_step_transitions_sum_rewards_until_an_episode_or_the_chunk_ends():
    # One lane, K = 5 steps, n = 3, gamma 0.5; the episode falls at step 1 (a reset follows), the time limit ends
    # one at step 3, and step 4 is the chunk's last. next_obs[t] = 10 t marks which step's observation it is.
    k, gamma = 5, 0.5
    reward = jnp.array([1.0, 2.0, 4.0, 8.0, 16.0])[:, None]
    terminated = jnp.array([0.0, 1.0, 0.0, 0.0, 0.0])[:, None]
    done = jnp.array([False, True, False, True, False])[:, None]
    chunk = Transition(
        obs=jnp.zeros((k, 1, 1)),
        action=jnp.zeros((k, 1, ACTION_DIM)),
        reward=reward,
        next_obs=10.0 * jnp.arange(k, dtype=jnp.float32)[:, None, None],
        terminated=terminated,
        steps=jnp.ones((k, 1)),
    )
    valid = jnp.ones((k, 1), bool)
    out, out_valid = n_step_transitions(chunk, done, valid, gamma, 3)
    np.testing.assert_allclose(out.reward[:, 0], [1 + 0.5 * 2, 2, 4 + 0.5 * 8, 8, 16])  # by hand
    np.testing.assert_array_equal(out.steps[:, 0], [2, 1, 2, 1, 1])
    np.testing.assert_array_equal(out.next_obs[:, 0, 0], [10, 10, 30, 30, 40])
    np.testing.assert_array_equal(out.terminated[:, 0], [1, 1, 0, 0, 0])  # the fall cuts the first two's bootstrap
    assert bool(jnp.all(out_valid))
    # A non-finite step (here the one that ends at step 3) spoils every window that sums it, and no other.
    bad = valid.at[3, 0].set(False)
    _, bad_valid = n_step_transitions(chunk, done, bad, gamma, 3)
    np.testing.assert_array_equal(bad_valid[:, 0], [True, True, False, False, True])
    # n = 1 changes nothing; a long open window sums n rewards.
    same, _ = n_step_transitions(chunk, done, valid, gamma, 1)
    jax.tree.map(np.testing.assert_array_equal, same, chunk)
    open_chunk = chunk.replace(terminated=jnp.zeros((k, 1)))
    out, _ = n_step_transitions(open_chunk, jnp.zeros((k, 1), bool), valid, gamma, 3)
    np.testing.assert_allclose(out.reward[0, 0], 1 + 0.5 * 2 + 0.25 * 4)
    np.testing.assert_array_equal(out.steps[:, 0], [3, 3, 3, 2, 1])
    y = critic_target(out.reward, out.terminated, jnp.full((k, 1), 10.0), gamma, 1.0, out.steps)
    np.testing.assert_allclose(y[0, 0], 1 + 0.5 * 2 + 0.25 * 4 + 0.125 * 10)  # bootstrapped by gamma**3


def test_update_uses_critic_target_with_target_networks():
    cfg = DDPGConfig(actor_hidden=(16,), critic_hidden=(16,), batch_size=8, buffer_size=64, gamma=0.9, reward_scale=2.0)
    ddpg = make_ddpg(OBS_DIM, ACTION_DIM, cfg)
    state = ddpg.init(jax.random.key(0))
    batch0 = _random_batch(jax.random.key(1), 8)
    state = state.replace(normalizer=normalizer_update(state.normalizer, 1.0 + 3.0 * batch0.obs))
    update = jax.jit(ddpg.update)
    # A few steps so online and target networks differ and the target critic's Q is not ~0.
    for i in range(5):
        state, _ = update(state, _random_batch(jax.random.key(10 + i), 8))

    terminated = _random_batch(jax.random.key(2), 8, terminated=1.0)
    _, metrics = update(state, terminated)
    np.testing.assert_allclose(metrics["target_q_mean"], 2.0 * jnp.mean(terminated.reward), rtol=1e-5)

    ongoing = _random_batch(jax.random.key(3), 8, terminated=0.0)
    next_obs = normalize(state.normalizer, ongoing.next_obs)
    next_q = ddpg.critic.apply(
        state.target_critic_params, next_obs, ddpg.actor.apply(state.target_actor_params, next_obs)
    )
    assert float(jnp.max(jnp.abs(next_q))) > 1e-3
    _, metrics = update(state, ongoing)
    np.testing.assert_allclose(metrics["target_q_mean"], jnp.mean(2.0 * ongoing.reward + 0.9 * next_q), rtol=1e-5)

    assert set(metrics) == {
        "critic_loss",
        "actor_loss",
        "q_mean",
        "target_q_mean",
        "critic_grad_norm",
        "actor_grad_norm",
    }
    for value in metrics.values():
        assert value.shape == () and np.isfinite(float(value))


def test_soft_update_moves_targets_by_tau():
    tau = SMALL_CFG.tau
    ddpg = make_ddpg(OBS_DIM, ACTION_DIM, SMALL_CFG)
    state = ddpg.init(jax.random.key(0))
    update = jax.jit(ddpg.update)
    state, _ = update(state, _random_batch(jax.random.key(1), 8))  # targets now differ from the online params
    new_state, _ = update(state, _random_batch(jax.random.key(2), 8))
    assert int(new_state.update_count) == 2

    for old_target, online, new_target in (
        (state.target_actor_params, new_state.actor_params, new_state.target_actor_params),
        (state.target_critic_params, new_state.critic_params, new_state.target_critic_params),
    ):
        expected = jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, old_target, online)
        jax.tree.map(lambda e, n: np.testing.assert_allclose(n, e, rtol=1e-5, atol=1e-7), expected, new_target)
        moved = jax.tree.map(lambda n, t: float(jnp.max(jnp.abs(n - t))), new_target, old_target)
        assert max(jax.tree.leaves(moved)) > 0.0

    np.testing.assert_allclose(
        soft_update({"w": jnp.array([0.0, 2.0])}, {"w": jnp.array([1.0, 0.0])}, 0.25)["w"], [0.25, 1.5]
    )


def test_actor_average_trails_the_actor_and_is_what_is_deployed():
    """ddpg.actor_average = 0.3: after each update the average moves 30% of the way to the new online actor;
    off (0), the deployed actor is the online one and the average never moves."""
    cfg = dataclasses.replace(SMALL_CFG, actor_average=0.3)
    ddpg = make_ddpg(OBS_DIM, ACTION_DIM, cfg)
    state = ddpg.init(jax.random.key(0))
    update = jax.jit(ddpg.update)
    first, _ = update(state, _random_batch(jax.random.key(1), 8))
    second, _ = update(first, _random_batch(jax.random.key(2), 8))
    expected = jax.tree.map(lambda a, o: 0.7 * a + 0.3 * o, first.average_actor_params, second.actor_params)
    jax.tree.map(
        lambda e, n: np.testing.assert_allclose(n, e, rtol=1e-5, atol=1e-7), expected, second.average_actor_params
    )
    assert deployed_actor(second, cfg) is second.average_actor_params
    gap = jax.tree.map(lambda a, o: float(jnp.max(jnp.abs(a - o))), second.average_actor_params, second.actor_params)
    assert max(jax.tree.leaves(gap)) > 0.0  # it trails
    plain, _ = jax.jit(make_ddpg(OBS_DIM, ACTION_DIM, SMALL_CFG).update)(state, _random_batch(jax.random.key(1), 8))
    assert deployed_actor(plain, SMALL_CFG) is plain.actor_params
    jax.tree.map(np.testing.assert_array_equal, plain.average_actor_params, state.average_actor_params)


def test_td3_options_take_the_smaller_target_and_delay_the_actor():
    cfg = DDPGConfig(
        actor_hidden=(16,),
        critic_hidden=(16,),
        batch_size=8,
        buffer_size=64,
        gamma=0.9,
        twin_critics=True,
        policy_delay=2,
    )
    ddpg = make_ddpg(OBS_DIM, ACTION_DIM, cfg)
    state = ddpg.init(jax.random.key(0))
    assert isinstance(state.critic_params, tuple) and len(state.critic_params) == 2
    update = jax.jit(ddpg.update)
    for i in range(4):
        state, _ = update(state, _random_batch(jax.random.key(20 + i), 8))
    ongoing = _random_batch(jax.random.key(3), 8, terminated=0.0)
    next_obs = normalize(state.normalizer, ongoing.next_obs)
    next_action = ddpg.actor.apply(state.target_actor_params, next_obs)
    q1, q2 = (ddpg.critic.apply(p, next_obs, next_action) for p in state.target_critic_params)
    after, metrics = update(state, ongoing)  # update_count 4: an actor step
    np.testing.assert_allclose(
        metrics["target_q_mean"], jnp.mean(ongoing.reward + 0.9 * jnp.minimum(q1, q2)), rtol=1e-5
    )
    assert not np.allclose(
        np.asarray(jax.tree.leaves(after.actor_params)[0]), np.asarray(jax.tree.leaves(state.actor_params)[0])
    )
    obs = normalize(state.normalizer, ongoing.obs)  # the actor follows the first critic, as updated in this step
    q1_of_actor = ddpg.critic.apply(after.critic_params[0], obs, ddpg.actor.apply(state.actor_params, obs))
    np.testing.assert_allclose(metrics["actor_loss"], -jnp.mean(q1_of_actor), rtol=1e-5)
    assert float(metrics["actor_grad_norm"]) > 0.0
    held, held_metrics = update(after, ongoing)  # update_count 5: critics only; actor and targets wait
    assert np.isnan(float(held_metrics["actor_loss"])) and np.isnan(float(held_metrics["actor_grad_norm"]))
    assert np.isfinite(float(held_metrics["critic_loss"]))  # (the actor's gradient is not computed at all)
    for a, b in zip(jax.tree.leaves(held.actor_params), jax.tree.leaves(after.actor_params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for a, b in zip(
        jax.tree.leaves(held.target_critic_params), jax.tree.leaves(after.target_critic_params), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_categorical_projection_splits_each_shifted_atom_between_its_neighbours():
    support = jnp.array([0.0, 1.0, 2.0, 3.0])
    at_two = jnp.array([0.0, 0.0, 1.0, 0.0])  # all mass at a return of 2
    # 0.25 + 0.5 * 2 = 1.25: three quarters to the atom at 1, a quarter to the atom at 2 (by hand)
    np.testing.assert_allclose(
        categorical_projection(at_two, support, 0.25, 0.0, 0.5, 1.0), [0, 0.75, 0.25, 0], atol=1e-6
    )
    # a fall: no bootstrap, every atom lands on 0.25
    np.testing.assert_allclose(
        categorical_projection(at_two, support, 0.25, 1.0, 0.5, 1.0), [0.75, 0.25, 0, 0], atol=1e-6
    )
    # two steps of a 2-step return: 0.25 + 0.5**2 * 2 = 0.75; reward_scale 2 doubles the reward: 0.5 + 1 = 1.5
    np.testing.assert_allclose(
        categorical_projection(at_two, support, 0.25, 0.0, 0.5, 1.0, steps=2.0), [0.25, 0.75, 0, 0], atol=1e-6
    )
    np.testing.assert_allclose(
        categorical_projection(at_two, support, 0.25, 0.0, 0.5, 2.0), [0, 0.5, 0.5, 0], atol=1e-6
    )
    # beyond the support's ends: clipped onto them
    np.testing.assert_allclose(categorical_projection(at_two, support, 9.0, 0.0, 0.5, 1.0), [0, 0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(categorical_projection(at_two, support, -9.0, 0.0, 0.5, 1.0), [1, 0, 0, 0], atol=1e-6)
    # batched, and inside the support the mean is exactly the Bellman target of the mean
    probs = jax.nn.softmax(jax.random.normal(jax.random.key(0), (5, 4)))
    reward = jnp.linspace(0.0, 1.0, 5)
    projected = categorical_projection(probs, support, reward, jnp.zeros(5), 0.6, 1.0)
    assert projected.shape == (5, 4)
    np.testing.assert_allclose(jnp.sum(projected, axis=-1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(projected @ support, reward + 0.6 * (probs @ support), rtol=1e-5)


def test_distributional_critic_learns_the_returns_and_the_actor_follows_its_mean():
    cfg = DDPGConfig(
        actor_hidden=(16,),
        critic_hidden=(64, 64),
        batch_size=128,
        buffer_size=128,
        gamma=0.9,
        twin_critics=True,
        critic_atoms=121,
        critic_v_min=-10.0,
        critic_v_max=110.0,
    )
    ddpg = make_ddpg(OBS_DIM, ACTION_DIM, cfg)
    state = ddpg.init(jax.random.key(0))
    support = jnp.linspace(-10.0, 110.0, 121)
    assert ddpg.critic.apply(state.critic_params[0], jnp.zeros((3, OBS_DIM)), jnp.zeros((3, ACTION_DIM))).shape == (
        3,
        121,
    )

    def falls_paying(key: jax.Array) -> Transition:  # terminal steps whose reward depends on the first action
        batch = _random_batch(key, 128, terminated=1.0)
        return batch.replace(reward=20.0 + 10.0 * batch.action[:, 0])

    update = jax.jit(ddpg.update)
    for i in range(400):
        state, metrics = update(state, falls_paying(jax.random.key(100 + i)))
    held_out = falls_paying(jax.random.key(7))
    obs = normalize(state.normalizer, held_out.obs)
    for params in state.critic_params:  # each critic's mean tracks the return of the action taken
        q = np.asarray(jax.nn.softmax(ddpg.critic.apply(params, obs, held_out.action)) @ support)
        error, correlation = np.mean(np.abs(q - held_out.reward)), np.corrcoef(q, held_out.reward)[0, 1]
        print(f"critic: mean |Q - return| {error:.2f} (returns 10-30), correlation {correlation:.3f}")
        assert error < 1.5 and correlation > 0.95

    after, metrics = update(state, held_out)  # update_count 400: an actor step (policy_delay 1)
    first_mean = jax.nn.softmax(
        ddpg.critic.apply(after.critic_params[0], obs, ddpg.actor.apply(state.actor_params, obs))
    )
    np.testing.assert_allclose(metrics["actor_loss"], -jnp.mean(first_mean @ support), rtol=1e-5)
    np.testing.assert_allclose(metrics["target_q_mean"], jnp.mean(held_out.reward), rtol=1e-5)


@pytest.mark.parametrize(
    ("changes", "message"),
    [({"critic_atoms": 1}, "critic_atoms"), ({"critic_v_min": 5.0, "critic_v_max": 5.0}, "critic_v_min")],
)
def test_distributional_critic_settings_are_checked(changes: dict, message: str):
    with pytest.raises(ConfigError, match=message):
        DDPGConfig(**changes)
