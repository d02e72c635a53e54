"""Validation during training: the current actor, without exploration noise, on held-out seeds.

Every `train.eval_every` iterations the host loop runs the learner's actor through the evaluation's compiled
rollout (the weights are data, so it compiles once) on `train.eval_scenario` (flat ground by default) for
`train.eval_duration_s` seconds and `train.eval_seeds` seeds from VALIDATION_SEED up, which neither training (seeds from 0) nor the reported test
tables (from 1,000,000) use. The run exports the policy that validated best, so checkpoint selection never
touches the test seeds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from hopper_mjx import evaluation as ev
from hopper_mjx.config import Config, ConfigError
from hopper_mjx.ddpg import DDPGState, actor_layers, deployed_actor
from hopper_mjx.ddpg.normalizer import OBS_CLIP
from hopper_mjx.env import actor_mirrors
from hopper_mjx.evaluation.scenarios import SCENARIOS

VALIDATION_SEED = 2_000_000  # validation seeds: never training's (0 up) nor the test tables' (1,000,000 up)


@dataclass(frozen=True)
class Validation:
    """One validation: the survival rate, the mean time up and hops, and the wall-clock it took."""

    iteration: int
    survival: float  # fraction of the seeds that never fell
    time_up_s: float  # mean over the seeds of the time to the first fall (the duration for a survivor)
    hops: float  # mean touchdowns
    seconds: float  # wall-clock of this validation
    drift_m: float = float("nan")  # mean horizontal path of the torso until the end or the fall, m (eval's distance_m)

    def row(self) -> dict[str, float]:
        return {
            "val/survival": self.survival,
            "val/time_up_s": self.time_up_s,
            "val/hops": self.hops,
            "val/drift_m": self.drift_m,
            "val/seconds": self.seconds,
        }


def learner_policy_params(learner: DDPGState, cfg: Config) -> tuple:
    """The deployed actor and the normalizer of a learner as the rollout's policy parameters (host copies)."""
    host = jax.device_get((deployed_actor(learner, cfg.ddpg), learner.normalizer))
    layers = tuple((jnp.asarray(k), jnp.asarray(b)) for k, b in actor_layers(host[0]))
    mirrors = actor_mirrors(cfg)
    mirrors = None if mirrors is None else tuple(jnp.asarray(signs) for signs in mirrors)
    return layers, jnp.asarray(host[1].mean), jnp.asarray(host[1].var), jnp.float32(OBS_CLIP), mirrors


class Validator:
    """The compiled rollout of train.eval_scenario for a training config, run on the learner's deployed actor."""

    def __init__(self, cfg: Config) -> None:
        tcfg = cfg.train
        try:
            eval_cfg = ev.eval_config("policy", tcfg.eval_duration_s, cfg)
            ev.check_seeds(VALIDATION_SEED, tcfg.eval_seeds)
        except ev.EvalError as error:
            raise ConfigError(f"validation (train.eval_*): {error}") from None
        self.cfg, self.trained = eval_cfg, cfg
        self.seeds = tcfg.eval_seeds
        self.scenario = SCENARIOS.get(tcfg.eval_scenario)
        sweeps = ("sweep", "random_sweep")  # many rollouts and a force, not one survival rate
        if self.scenario is None or self.scenario.kind in sweeps:
            choices = ", ".join(name for name, sc in SCENARIOS.items() if sc.kind not in sweeps)
            raise ConfigError(f"train.eval_scenario must be one of {choices}, got {tcfg.eval_scenario!r}")

    def __call__(self, learner: DDPGState, iteration: int) -> Validation:
        return self.run(learner_policy_params(learner, self.trained), iteration)

    def run(self, params: tuple, iteration: int) -> Validation:
        """Validate any actor given as the rollout's policy parameters (layers, obs mean, obs var, obs clip,
        mirrors or None):
        benchmarks/time_to_target.py validates Brax's PPO and SAC actors with the same seeds and rollout."""
        start = time.perf_counter()
        evaluator = ev.Evaluator(self.cfg, self.seeds, params, record=1, batch=self.seeds)  # compiles once
        acc = evaluator.run_plan(self.scenario, VALIDATION_SEED)["acc"]
        end = np.where(acc["fell"], acc["end_step"], evaluator.rollout.steps) * self.cfg.env.control_dt
        return Validation(
            iteration=iteration,
            survival=float(1.0 - acc["fell"].mean()),
            time_up_s=float(end.mean()),
            hops=float(acc["hops"].mean()),
            seconds=time.perf_counter() - start,
            drift_m=float(acc["path"].mean()),
        )
