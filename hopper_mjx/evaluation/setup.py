"""What an evaluation runs: its config (the policy's own robot and controllers, no random disturbances), its
seeds (never training's), and its policy (an exported actor, checked against Table 1)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from hopper_mjx.config import FIRST_EVAL_SEED, MODEL_PATH, Config, ConfigError, DisturbanceConfig, EnvConfig, replace
from hopper_mjx.env import ACTION_DIM, action_scale
from hopper_mjx.numpy_policy import NumpyPolicy, PolicyFileError
from hopper_mjx.policy_config import ENV_FIELDS_FROM_POLICY, LEARNED, trained_config  # noqa: F401 (re-exported)
from hopper_mjx.sim.signals import OBS_DIM, OBS_NAMES

CONTROLLERS = ("none", "baseline")  # without a policy


class EvalError(Exception):
    """A user-facing problem (bad seed, policy, checkpoint); the message is one line that says what to do."""


REPO_CACHE = MODEL_PATH.parent.parent / ".jax_cache"  # the one train.py and eval.py use


def enable_compilation_cache(path: str | Path = REPO_CACHE) -> None:
    """Keep compiled rollouts on disk: a second run of the same config skips most of the 20-60 s compile."""
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)


def eval_config(controller: str, duration_s: float, base: Config | None = None) -> Config:
    """The config of an evaluation: `base`'s robot and controllers, no random disturbances, default initial states."""
    if controller not in CONTROLLERS + LEARNED:
        raise EvalError(f"controller must be one of {', '.join(CONTROLLERS + LEARNED)}, got {controller!r}")
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise EvalError(f"--duration-s must be a positive number of seconds, got {duration_s}")
    base = base or Config()
    defaults = EnvConfig()
    try:
        cfg = replace(
            base,
            env={
                "episode_s": float(duration_s),
                "flight_controller": controller,
                "actuators_off": controller == "none",  # the paper's passive drop: T1 = T2 = T3 = 0
                "init_tilt_deg": defaults.init_tilt_deg,
                "init_speed": defaults.init_speed,
                "init_yaw_deg": defaults.init_yaw_deg,
                "init_arm_deg": defaults.init_arm_deg,
                "drop_height_min": defaults.drop_height_min,
                "drop_height_max": defaults.drop_height_max,
            },
        )
        cfg.n_substeps  # noqa: B018 -- validates control_dt against the timestep
    except ConfigError as error:
        raise EvalError(str(error)) from None
    return dataclasses.replace(cfg, disturbances=DisturbanceConfig())


def check_seeds(first_seed: int, seeds: int) -> None:
    """Evaluation seeds must not overlap training's (which start at 0)."""
    if first_seed < FIRST_EVAL_SEED:
        raise EvalError(
            f"--seed must be >= {FIRST_EVAL_SEED:,} so evaluation never reuses training seeds, got {first_seed}"
        )
    if seeds < 1:
        raise EvalError(f"--seeds must be >= 1, got {seeds}")
    if first_seed + seeds > 2**32:
        raise EvalError(f"seeds are 32-bit: --seed {first_seed} + --seeds {seeds} passes 2**32")


def check_policy(policy: NumpyPolicy, source: str) -> NumpyPolicy:
    """The actor must read this env's 24 observations in Table 1's order and output (T2, T3), or (T2, T3) and
    the addition to T1 (env.thrust_correction; config_from_policy checks its config says so)."""
    if policy.obs_dim != OBS_DIM or policy.action_dim not in (ACTION_DIM, ACTION_DIM + 1):
        raise EvalError(
            f"{source}: the policy maps {policy.obs_dim} observations to {policy.action_dim} actions; "
            f"this env needs {OBS_DIM} -> {ACTION_DIM} (or {ACTION_DIM + 1} with env.thrust_correction)"
        )
    if tuple(policy.obs_names) != OBS_NAMES:
        raise EvalError(
            f"{source}: the policy's observation names differ from Table 1's order in hopper_mjx.sim.signals"
        )
    return policy


def load_policy(path: str | Path) -> NumpyPolicy:
    """Read `policy.npz` (from `checkpoint.export_policy`) and check it fits this env."""
    try:
        policy = NumpyPolicy.load(path)
    except PolicyFileError as error:
        raise EvalError(str(error)) from None
    return check_policy(policy, str(path))


def config_from_policy(policy: NumpyPolicy, log: Callable[[str], None] = print) -> Config:
    """The robot, controller and env settings the policy was trained with (metadata['config']), else defaults.

    Evaluating a policy on other physics or gains than it learned on would mislead, so use its own where given.
    """
    cfg = trained_config(policy, log)
    check_action_width(policy, cfg)
    scale = np.asarray(policy.action_scale, np.float64)
    if not np.allclose(scale, action_scale(cfg)):
        log(f"note: policy action_scale {scale.tolist()} N*m differs from its config's {list(action_scale(cfg))}")
    return cfg


def check_action_width(policy: NumpyPolicy, cfg: Config) -> None:
    """A policy's outputs must be the actions its config's env takes: two, or three with env.thrust_correction."""
    if policy.action_dim != cfg.env.action_dim:
        raise EvalError(
            f"the policy outputs {policy.action_dim} actions, but its config (env.thrust_correction "
            f"{cfg.env.thrust_correction:g} N*m) takes {cfg.env.action_dim}: the outputs and the config in its "
            "metadata must agree (a thrust output needs env.thrust_correction > 0 there)"
        )


def policy_params(policy: NumpyPolicy | None) -> tuple | None:
    """The actor as a pytree of arrays: an argument of the jitted rollout, so new weights do not recompile."""
    if policy is None:
        return None
    layers = tuple((jnp.asarray(k), jnp.asarray(b)) for k, b in policy.layers)
    mirrors = None if policy.mirrors is None else tuple(jnp.asarray(signs) for signs in policy.mirrors)
    return layers, jnp.asarray(policy.obs_mean), jnp.asarray(policy.obs_var), jnp.float32(policy.obs_clip), mirrors
