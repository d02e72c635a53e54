"""The training layer: one jitted iteration (collect + learn), the host loop with logs and validation,
checkpoints that resume exactly, the policy export, and lanes split over devices and hosts."""

from hopper_mjx.training.iteration import Trainer, TrainState, make_train

__all__ = ["TrainState", "Trainer", "make_train"]
