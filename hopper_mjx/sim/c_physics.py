"""MuJoCo's C engine as a JAX function: one mj_step of every lane at once, from inside the jitted env step.

`CStep(model, threads)(data)` takes one lane's mjx.Data (or a vmapped batch of them) and returns it one
physics step later, like `mjx.step`. The lanes cross to the host in one `jax.pure_callback` per physics
step (vmapped with `broadcast_all`, so a batch of lanes is one call), and `mujoco.batch.Batch` steps them
on a pool of C threads. Everything else (controllers, disturbances, reward, learner) stays in JAX, and
the whole state stays in the JAX pytree, so jit, vmap, scan, checkpoints and resets work as with MJX.

What crosses: time, qpos, qvel, act and the solver warm start in; the inputs (ctrl, xfrc_applied,
mocap poses) held in the data; the new state and sensordata out (all the env reads: signals.read_signals
uses qpos/qvel and sensors only). The other mjx.Data fields (xpos, contacts, ...) are not updated. With
the warm start carried, a step equals mj_step from the same float64 numbers; the state is float32 in JAX
between steps, as in MJX.

A lane that MuJoCo rejects (an error, or its instability check resetting it) comes back as NaN, so the
env's non-finite check resets and counts it instead of silently keeping MuJoCo's reset state.
"""

from __future__ import annotations

import os
import threading

import jax
import jax.numpy as jnp
import numpy as np
from mujoco.batch import Batch, SimulationError

from hopper_mjx.config import ConfigError
from hopper_mjx.sim.engine import mjx, mujoco

STATE_FIELDS = ("time", "qpos", "qvel", "act", "qacc_warmstart")  # carried in the JAX pytree, float32
INPUT_FIELDS = ("ctrl", "xfrc_applied", "mocap_pos", "mocap_quat")  # held in mjx.Data by physics.apply_inputs
OUTPUT_FIELDS = ("time", "qpos", "qvel", "act", "qacc_warmstart", "sensordata")


class CStep:
    """Step lanes in MuJoCo's C engine from JAX. One non-persistent Batch (thread pool) per lane count."""

    def __init__(self, model: mujoco.MjModel, threads: int = 0) -> None:
        if threads < 0:
            raise ConfigError(f"robot.c_threads must be >= 0 (0 = one per core), got {threads}")
        extra = sum(
            mujoco.mj_stateSize(model, int(s))
            for s in (mujoco.mjtState.mjSTATE_HISTORY, mujoco.mjtState.mjSTATE_PLUGIN)
        )
        if extra:
            raise ConfigError("physics='mujoco-c' supports models without history buffers or plugin state")
        self.model = model
        self.threads = threads or os.cpu_count() or 1
        self._batches: dict[int, tuple[Batch, dict[str, np.ndarray]]] = {}
        self._lock = threading.Lock()  # a Batch must not be used from two threads at once

    def __call__(self, data: mjx.Data) -> mjx.Data:
        """One physics step with the controls, applied forces and mocap poses held in `data`."""
        outputs = tuple(jax.ShapeDtypeStruct(getattr(data, f).shape, jnp.float32) for f in OUTPUT_FIELDS)
        inputs = tuple(getattr(data, f) for f in STATE_FIELDS + INPUT_FIELDS)
        stepped = jax.pure_callback(self.host_step, outputs, *inputs, vmap_method="broadcast_all")
        return data.replace(**dict(zip(OUTPUT_FIELDS, stepped, strict=True)))

    def _batch(self, n: int) -> tuple[Batch, dict[str, np.ndarray]]:
        if n not in self._batches:
            batch = Batch(self.model, nsim=n, nthread=self.threads)
            fields = {f: batch.bind(f) for f in set(STATE_FIELDS + INPUT_FIELDS + OUTPUT_FIELDS)}
            self._batches[n] = (batch, fields)
        return self._batches[n]

    def host_step(self, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
        """NumPy in (STATE_FIELDS + INPUT_FIELDS, any leading batch shape), NumPy out (OUTPUT_FIELDS)."""
        batch_shape = arrays[1].shape[:-1]  # qpos is (..., nq)
        n = int(np.prod(batch_shape))
        with self._lock:
            batch, fields = self._batch(n)
            for name, value in zip(STATE_FIELDS + INPUT_FIELDS, arrays, strict=True):
                fields[name][...] = np.reshape(value, fields[name].shape)
            time_before = fields["time"].copy()
            try:
                batch.step(nstep=1)
                failed = np.zeros(n, bool)
            except SimulationError as error:  # those lanes kept their old state
                failed = np.isin(np.arange(n), np.asarray(error.ids, int))
            failed |= fields["time"] <= time_before  # mj_step's instability check reset the lane to qpos0
            out = [fields[name].astype(np.float32) for name in OUTPUT_FIELDS]
        for value in out[1:]:
            value[failed] = np.nan
        return tuple(value.reshape(batch_shape + value.shape[1:]) for value in out)


_STEPPERS: dict[tuple[int, int], CStep] = {}


def c_step(model: mujoco.MjModel, threads: int = 0) -> CStep:
    """The shared CStep for this model and thread count (a thread pool per model, not per env)."""
    key = (id(model), threads)
    if key not in _STEPPERS or _STEPPERS[key].model is not model:
        _STEPPERS[key] = CStep(model, threads)
    return _STEPPERS[key]
