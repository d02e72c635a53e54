"""One lane of HopperEnv behind Brax's `brax.envs.base.Env` interface, so Brax's own SAC and PPO train on it.

Brax's training wrappers (`brax.envs.training.wrap`: VmapWrapper, EpisodeWrapper, AutoResetWrapper) batch a
single-lane env, count the steps and cut episodes at `episode_length`, and auto-reset, so this adapter is
deliberately one lane with no time limit and no reset of its own:

    reset(rng)            -> HopperEnv.reset_lane(rng, ranges): the same fresh lane HopperEnv.reset makes
                             for that lane's key (HopperEnv.reset splits its key into one key per lane)
    step(state, action)   -> HopperEnv.step_lane(lane, action): one 100 Hz control step, 5 physics substeps
    done                  =  our `terminated` (fell or went non-finite), as float32; never our `truncated`

The time limit is left to EpisodeWrapper (pass `episode_length=env.episode_length`, i.e. cfg.episode_steps),
which sets `info["truncation"]`, so Brax's SAC and PPO mask (do not treat as terminal) the steps that only hit
the limit: the bootstrap is right. Physics, controllers and reward are HopperEnv's, not copies.

One Brax quirk to know: AutoResetWrapper resets a finished lane to that lane's *first* state (the one from
`reset`), not to a new random draw, so under Brax's wrappers each lane replays one initial state (drop height,
tilt, push schedule) for the whole run; HopperEnv resets each lane from its own advancing key.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

try:
    with warnings.catch_warnings():  # brax imports jaxopt, which warns on import that it is unmaintained
        warnings.filterwarnings("ignore", "JAXopt is no longer maintained", DeprecationWarning)
        from brax.envs.base import Env, State
except ModuleNotFoundError as err:  # brax is an optional peer, not a dependency of the package
    raise ModuleNotFoundError("hopper_mjx.interop.brax_env needs brax: pip install -e '.[peers]'") from err

from hopper_mjx.config import Config
from hopper_mjx.control import disturbances as dist
from hopper_mjx.env import HopperEnv
from hopper_mjx.sim.robot import Robot
from hopper_mjx.sim.signals import OBS_DIM


def _device_put_replicated(x: Any, devices: Sequence[jax.Device]) -> Any:
    """`jax.device_put_replicated`, removed in JAX 0.10, from public APIs: each leaf stacked once per device
    along a new leading axis, one slice on each device (what pmap takes as replicated state)."""
    mesh = jax.sharding.Mesh(np.array(devices), ("replicas",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("replicas"))

    def put(leaf: Any) -> jax.Array:
        one = jax.device_put(leaf, devices[0])[None]  # as JAX 0.9 did: one copy per device, stacked
        return jax.make_array_from_single_device_arrays(
            (len(devices), *one.shape[1:]), sharding, [jax.device_put(one, d) for d in devices]
        )

    return jax.tree.map(put, x)


def install_jax_compat() -> None:
    """Brax 0.14.2's SAC, PPO and pmap helpers still call `jax.device_put_replicated`, which JAX 0.10 removed
    (google/brax#671: AttributeError at the trainers' first line); put back a public-API equivalent. Only adds
    the missing name, never replaces one JAX still has; idempotent. Called when this module is imported."""
    try:
        jax.device_put_replicated  # noqa: B018
    except AttributeError:
        jax.device_put_replicated = _device_put_replicated


install_jax_compat()

# Per-step metrics Brax's EpisodeWrapper and EvalWrapper sum over an episode (eval/episode_<name> in Brax).
METRICS = ("touchdowns", "fell", "nonfinite")


class BraxHopperEnv(Env):
    """One lane of HopperEnv as a `brax.envs.base.Env`; wrap it with `brax.envs.training.wrap` (or let a Brax
    trainer do it) with `episode_length=self.episode_length`."""

    def __init__(self, cfg: Config | None = None, robot: Robot | None = None, env: HopperEnv | None = None) -> None:
        self.env = env or HopperEnv(cfg, robot)
        self.cfg = self.env.cfg
        # Constant per run: the disturbance ranges HopperEnv.reset would use (arrays, baked into the program).
        self._ranges = dist.ranges_from_config(self.cfg.disturbances)

    @property
    def episode_length(self) -> int:
        """Control steps per episode (cfg.episode_steps): the `episode_length` to give Brax's wrappers/trainers."""
        return self.env.episode_steps

    @property
    def dt(self) -> float:
        """Control period, s (100 Hz by default)."""
        return self.cfg.env.control_dt

    @property
    def observation_size(self) -> int:
        return OBS_DIM

    @property
    def action_size(self) -> int:
        return self.env.action_dim

    @property
    def backend(self) -> str:
        """Our physics backend (robot.physics: mjx or mujoco-c), not a Brax pipeline."""
        return self.cfg.robot.physics

    def reset(self, rng: jax.Array) -> State:
        """A fresh lane from `rng` (a raw uint32[2] key, as Brax passes), exactly as HopperEnv.reset draws it."""
        lane = self.env.reset_lane(rng, self._ranges)
        zero = jnp.float32(0.0)
        return State(
            pipeline_state=lane,  # the whole LaneState: AutoResetWrapper swaps it back wholesale on done
            obs=lane.obs,
            reward=zero,
            done=zero,
            metrics={name: zero for name in METRICS},
            info={},
        )

    def step(self, state: State, action: jax.Array) -> State:
        """One control step (10 ms) with `action` (action_size,) in [-1, 1] (arm torques T2, T3 over action_scale N*m;
        with env.thrust_correction a third, the addition to T1)."""
        lane = state.pipeline_state
        stepped, info = self.env.step_lane(lane, action)
        metrics = {
            **state.metrics,  # keeps keys a wrapper added (EvalWrapper's "reward"): a scan carry's keys must not change
            "touchdowns": (stepped.hops - lane.hops).astype(jnp.float32),
            "fell": info["fell"].astype(jnp.float32),
            "nonfinite": stepped.nonfinite.astype(jnp.float32),
        }
        return state.replace(
            pipeline_state=stepped,
            obs=stepped.obs,
            reward=stepped.reward,
            done=stepped.terminated.astype(jnp.float32),  # the time limit is EpisodeWrapper's (info["truncation"])
            metrics=metrics,
        )


def wrap_for_training(env: BraxHopperEnv, episode_length: int | None = None) -> Any:
    """`brax.envs.training.wrap(env)` with the episode length from our config: what Brax's trainers build."""
    from brax.envs.wrappers.training import wrap

    return wrap(env, episode_length=episode_length or env.episode_length)
