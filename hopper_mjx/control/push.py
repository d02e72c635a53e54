"""The push on the upper body: its force at a time, from a schedule, written once for NumPy and JAX.

A `push` is anything with push_force (3,) N, push_start s and push_duration s: a lane's
control.disturbances.Schedule in the env, one `--push` of hopper_mjx.deploy's stock-MuJoCo run.
"""

from __future__ import annotations

from typing import Any

from hopper_mjx.arrays import namespace

HALF_STEP = 1e-6  # s, keeps float rounding of the grid from adding or dropping a substep


def push_at(push: Any, time: Any) -> Any:
    """Force on the torso (3,) N at episode time `time` s: on during [start, start + duration)."""
    xp = namespace(time, push.push_force, push.push_start)
    on = (time >= push.push_start - HALF_STEP) & (time < push.push_start + push.push_duration - HALF_STEP)
    return xp.where(on, push.push_force, 0.0)
