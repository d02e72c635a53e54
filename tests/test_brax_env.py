"""The Brax adapter: one lane of HopperEnv behind brax.envs.base.Env, under Brax's own wrappers and trainers.

The rollout test runs HopperEnv (its batched reset and step) and the adapter under Brax's training wrap +
EvalWrapper (what Brax's Evaluator runs) for the same keys and the same fixed action sequence, and checks
they agree step for step until each lane's episode ends: observations, rewards, done = our terminated, the
time limit as Brax's truncation, and the per-episode sums Brax reports. It runs on MuJoCo's C engine: the
adapter does not touch the physics, and its two MJX rollouts compiled for ~4 minutes on 2 cores shared with
a training run (tests/test_backends.py checks MJX against C). Then Brax's SAC and PPO trainers (slow) run a few hundred env
steps on the adapter over MJX.
"""

from __future__ import annotations

import functools
import importlib.util
import sys

import brax  # noqa: F401  # in the dev extra: a missing brax is an install defect, so these tests fail, never skip
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hopper_mjx.interop.brax_env as brax_env
from hopper_mjx.config import Config, replace
from hopper_mjx.env import HopperEnv
from hopper_mjx.interop.brax_env import BraxHopperEnv, wrap_for_training

LANES, STEPS = 4, 60
# 0.5 s episodes (50 control steps): lanes 0-1 (arms driven hard one way) fall at ~0.26 s; lanes 2-3 (small
# torques) stay up until the time limit, so one rollout sees both endings. Trainers reuse it: short evals.
CFG = replace(Config(), env={"episode_s": 0.5})


def fixed_actions() -> jax.Array:
    """(STEPS, LANES, 2) in [-1, 1]: a bias per lane plus a fixed random wobble."""
    bias = jnp.array([[0.8, 0.8], [-0.8, -0.8], [0.0, 0.0], [0.0, 0.0]])
    wobble = jax.random.uniform(jax.random.PRNGKey(7), (STEPS, LANES, 2), minval=-1.0, maxval=1.0)
    scale = jnp.array([0.2, 0.2, 0.05, 0.05])[:, None]
    return bias + scale * wobble


@pytest.fixture(scope="module")
def env():
    return HopperEnv(CFG)


@pytest.fixture(scope="module")
def rollouts():
    """(HopperEnv's trajectory, the wrapped adapter's) for the same key and actions, as NumPy."""
    env = HopperEnv(replace(CFG, robot={"physics": "mujoco-c"}))
    key, actions = jax.random.PRNGKey(3), fixed_actions()

    @jax.jit
    def ours(key, actions):
        state = env.reset(key, LANES)

        def body(s, a):
            s = env.step(s, a)
            return s, {"obs": s.obs, "reward": s.reward, "terminated": s.terminated, "truncated": s.truncated}

        return state.obs, jax.lax.scan(body, state, actions)[1]

    from brax.envs.wrappers.training import (
        EvalWrapper,  # after hopper_mjx.interop.brax_env, which quiets jaxopt's warning
    )

    wrapped = EvalWrapper(wrap_for_training(BraxHopperEnv(env=env)))

    @jax.jit
    def theirs(key, actions):
        # HopperEnv.reset(key, lanes) gives lane i the key split(key, lanes)[i]: Brax's reset gets the same keys.
        state = wrapped.reset(jax.random.split(key, LANES))

        def body(s, a):
            s = wrapped.step(s, a)
            return s, {"obs": s.obs, "reward": s.reward, "done": s.done, "truncation": s.info["truncation"]}

        last, traj = jax.lax.scan(body, state, actions)
        return state.obs, traj, last.info["eval_metrics"]

    return jax.device_get(ours(key, actions)), jax.device_get(theirs(key, actions))


def test_interface(env):
    adapter = BraxHopperEnv(env=env)
    assert (adapter.observation_size, adapter.action_size, adapter.backend) == (24, 2, "mjx")
    assert adapter.episode_length == CFG.episode_steps == 50
    assert wrap_for_training(adapter).episode_length == 50  # the time limit comes from our config


def test_trajectory_matches_hopper_env(rollouts):
    (obs0, ours), (brax_obs0, theirs, eval_metrics) = rollouts
    np.testing.assert_allclose(brax_obs0, obs0, rtol=1e-6, atol=1e-6)  # same fresh lanes from the same keys
    ended = ours["terminated"] | ours["truncated"]
    assert ended.any(axis=0).all(), "every lane must end within the rollout"
    first_end = ended.argmax(axis=0)  # (LANES,) index of the step that ended each lane's first episode
    kinds = [("terminated" if ours["terminated"][d, i] else "truncated") for i, d in enumerate(first_end)]
    assert kinds == ["terminated", "terminated", "truncated", "truncated"], kinds
    for i, d in enumerate(first_end):
        np.testing.assert_allclose(theirs["obs"][:d, i], ours["obs"][:d, i], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(theirs["reward"][: d + 1, i], ours["reward"][: d + 1, i], rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(theirs["done"][: d + 1, i], np.arange(d + 1) == d)  # done exactly then
        # Brax's truncation flag is set only where the time limit (not a fall) ended the episode.
        assert theirs["truncation"][d, i] == float(ours["truncated"][d, i])
        if kinds[i] == "truncated":
            assert d + 1 == CFG.episode_steps
        # Brax's AutoResetWrapper restarts a lane from its first state (HopperEnv draws a new one).
        np.testing.assert_allclose(theirs["obs"][d, i], brax_obs0[i], rtol=1e-6, atol=1e-6)
        # EvalWrapper's per-episode sums (what Brax's Evaluator reports) are over the first episode only.
        ret = ours["reward"][: d + 1, i].sum()
        assert eval_metrics.episode_metrics["reward"][i] == pytest.approx(ret, rel=1e-4)
        assert eval_metrics.episode_steps[i] == d + 1
        assert eval_metrics.episode_metrics["fell"][i] == float(kinds[i] == "terminated")
        assert eval_metrics.episode_metrics["nonfinite"][i] == 0.0


def test_missing_brax_is_a_one_line_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "brax.envs.base", None)  # as if brax were not installed
    spec = importlib.util.spec_from_file_location("brax_env_without_brax", brax_env.__file__)
    with pytest.raises(ModuleNotFoundError, match=r"pip install -e '\.\[peers\]'"):
        spec.loader.exec_module(importlib.util.module_from_spec(spec))


@pytest.mark.slow  # ~2 min of compiling with an empty cache
def test_sac_trains_on_the_adapter(env):
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac

    progress = []
    _, params, metrics = sac.train(
        BraxHopperEnv(env=env),
        num_timesteps=320,  # 40 actor steps of 8 lanes, 2 gradient steps each
        episode_length=CFG.episode_steps,
        num_envs=8,
        num_eval_envs=4,
        num_evals=1,  # one epoch, one evaluation at its end
        batch_size=32,
        grad_updates_per_step=2,
        min_replay_size=64,
        discounting=0.99,
        normalize_observations=True,
        network_factory=functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=(32, 32)),
        progress_fn=lambda step, m: progress.append((step, m)),
    )
    ((step, last),) = progress
    assert step >= 320
    assert np.isfinite(float(last["training/critic_loss"])) and last["training/sps"] > 0
    assert 1 <= last["eval/avg_episode_length"] <= CFG.episode_steps
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(params))


@pytest.mark.slow  # ~1.5 min of compiling with an empty cache
def test_ppo_trains_on_the_adapter(env):
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    progress = []
    _, params, _ = ppo.train(
        BraxHopperEnv(env=env),
        num_timesteps=160,  # 2 training steps of 8 lanes x 10 steps
        episode_length=CFG.episode_steps,
        num_envs=8,
        unroll_length=5,
        batch_size=8,
        num_minibatches=2,  # 8 x 2 = 16 unrolls of 5 steps = 2 rollouts of the 8 lanes per training step
        num_updates_per_batch=2,
        num_evals=1,
        run_evals=False,  # progress_fn gets the training metrics instead
        discounting=0.99,
        normalize_observations=True,
        network_factory=functools.partial(
            ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=(32, 32), value_hidden_layer_sizes=(32, 32)
        ),
        progress_fn=lambda step, m: progress.append((step, m)),
    )
    ((step, last),) = progress
    assert step >= 160
    assert np.isfinite(float(last["training/total_loss"]))
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(params))
