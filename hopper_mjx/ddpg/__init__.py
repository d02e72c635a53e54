"""DDPG for the hopper: networks, observation normalizer, device replay buffer, n-step returns, exploration noise,
learner."""

from hopper_mjx.ddpg.learner import (
    DDPG,
    DDPGState,
    Transition,
    categorical_projection,
    copy_tree,
    critic_target,
    ddpg_init,
    deployed_actor,
    make_ddpg,
    soft_update,
)
from hopper_mjx.ddpg.networks import Actor, Critic, actor_layers
from hopper_mjx.ddpg.noise import NoiseState, lane_scales, noise_decay, noise_init, noise_reset, noise_sample
from hopper_mjx.ddpg.normalizer import NormalizerState, normalize, normalizer_init, normalizer_update
from hopper_mjx.ddpg.replay import ReplayBuffer, replay_init, replay_insert, replay_sample
from hopper_mjx.ddpg.returns import n_step_transitions

__all__ = [
    "DDPG",
    "Actor",
    "Critic",
    "DDPGState",
    "NoiseState",
    "NormalizerState",
    "ReplayBuffer",
    "Transition",
    "actor_layers",
    "categorical_projection",
    "copy_tree",
    "critic_target",
    "ddpg_init",
    "deployed_actor",
    "make_ddpg",
    "n_step_transitions",
    "lane_scales",
    "noise_decay",
    "noise_init",
    "noise_reset",
    "noise_sample",
    "normalize",
    "normalizer_init",
    "normalizer_update",
    "replay_init",
    "replay_insert",
    "replay_sample",
    "soft_update",
]
