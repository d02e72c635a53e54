"""MuJoCo's C engine as a JAX function: one mj_step of every lane at once, from inside the jitted env step.

`CStep(model, threads, bridge)(data)` takes one lane's mjx.Data (or a vmapped batch of them) and returns it
one physics step later, like `mjx.step`. A batch of lanes is one call per physics step (vmapped with
`broadcast_all`), across one of two bridges:

- `bridge="ffi"`: an XLA FFI handler in C++ (c_step.cc, built on first use by c_ffi.py) that steps the lanes
  with mj_step on `threads` threads, with no Python on the way.
- `bridge="callback"`: a `jax.pure_callback` into `host_step`, where `mujoco.batch.Batch` steps them on a pool
  of C threads. JAX's callback machinery costs ~50 us per array on this 2-core CPU, whatever its size, plus
  ~0.1 ms per call (docs/performance.md).

The callback takes the fields packed, one float32 array each way (9 arrays in and 6 out through a callback
would cost more per physics step than MuJoCo's own step of 128 lanes); the FFI handler takes a buffer per
field. Both give the same numbers. Everything else (controllers,
disturbances, reward, learner) stays in JAX, and the whole state stays in the JAX pytree, so jit, vmap,
scan, checkpoints and resets work as with MJX.

What crosses: time, qpos, qvel, act and the solver warm start in; the inputs (ctrl, xfrc_applied,
mocap poses) held in the data; the new state and sensordata out (all the env reads: signals.read_signals
uses qpos/qvel and sensors only). The other mjx.Data fields (xpos, contacts, ...) are not updated. With
the warm start carried, a step equals mj_step from the same float64 numbers; the state is float32 in JAX
between steps, as in MJX.

On this backend a lane carries `CData`, those fields alone, not the whole mjx.Data: the rest would only ride
along stale (~9 KB a lane, 85 arrays), and carrying it through every step and reset cost ~7% of an env step at
1,024 lanes here (docs/performance.md). `CStep` takes either.

A lane that MuJoCo rejects (an error, or its instability check resetting it) comes back as NaN, so the
env's non-finite check resets and counts it instead of silently keeping MuJoCo's reset state.
"""

from __future__ import annotations

import math
import os
import threading
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco.batch import Batch, SimulationError

from hopper_mjx.config import ConfigError
from hopper_mjx.sim import c_ffi
from hopper_mjx.sim.engine import mjx, mujoco

STATE_FIELDS = ("time", "qpos", "qvel", "act", "qacc_warmstart")  # carried in the JAX pytree, float32
INPUT_FIELDS = ("ctrl", "xfrc_applied", "mocap_pos", "mocap_quat")  # held in the data by physics.apply_inputs
OUTPUT_FIELDS = ("time", "qpos", "qvel", "act", "qacc_warmstart", "sensordata")
_REGISTERED: list[CStep] = []  # every CStep the FFI handler knows (see CStep.__init__)


@struct.dataclass
class CData:
    """One lane's (or a batch's) part of mjx.Data that the C engine reads or writes, under mjx.Data's names and
    shapes: all a lane carries on `mujoco-c` (signals.read_signals reads qpos, qvel and sensordata only)."""

    time: jax.Array  # s
    qpos: jax.Array
    qvel: jax.Array
    act: jax.Array
    qacc_warmstart: jax.Array
    ctrl: jax.Array
    xfrc_applied: jax.Array  # (nbody, 6) N, N*m
    mocap_pos: jax.Array
    mocap_quat: jax.Array
    sensordata: jax.Array

    @classmethod
    def of(cls, data: mjx.Data) -> CData:
        """These fields of `data` (e.g. a fresh lane's, with its sensors computed by MJX)."""
        return cls(**{name: getattr(data, name) for name in cls.__dataclass_fields__})


LaneData = mjx.Data | CData  # what a lane carries: the whole mjx.Data on MJX, CData on MuJoCo's C engine


class CStep:
    """Step lanes in MuJoCo's C engine from JAX: through the FFI handler (its own threads and one MjData per
    thread, made at registration), or through the callback (one non-persistent Batch per lane count)."""

    def __init__(self, model: mujoco.MjModel, threads: int = 0, bridge: str = "callback") -> None:
        if threads < 0:
            raise ConfigError(f"robot.c_threads must be >= 0 (0 = one per core), got {threads}")
        if bridge not in ("ffi", "callback"):
            raise ConfigError(f"the C engine's bridge must be 'ffi' or 'callback', got {bridge!r}")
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
        self.timings: dict[str, float] | None = None  # a profiler's dict: seconds summed per part of host_step
        self.bridge = bridge
        self._ffi_key: int | None = None
        if bridge == "ffi":
            self._ffi = c_ffi.load()
            self._check_widths()
            # A compiled program names the model by this key; it stays registered (and the model alive) for the
            # life of the process, since XLA may run a program after this object is gone.
            self._ffi_key = self._ffi.hopper_register(model._address, self.threads)
            _REGISTERED.append(self)

    def _check_widths(self) -> None:
        """The handler's fields (c_step.cc) must be this module's, in order and size."""
        data = mujoco.MjData(self.model)
        width = {f: getattr(data, f).size if f != "time" else 1 for f in STATE_FIELDS + INPUT_FIELDS + OUTPUT_FIELDS}
        expected = [width[f] for f in STATE_FIELDS + INPUT_FIELDS], [width[f] for f in OUTPUT_FIELDS]
        if c_ffi.field_widths(self._ffi, self.model) != expected:
            raise RuntimeError("c_step.cc and c_physics.py step different fields: they must come from one commit")

    def __call__(self, data: LaneData) -> LaneData:
        """One physics step with the controls, applied forces and mocap poses held in `data`."""
        lead = data.qpos.shape[:-1]  # () for one lane (inside vmap), else the batch shape
        inputs = [getattr(data, f).astype(jnp.float32) for f in STATE_FIELDS + INPUT_FIELDS]
        shapes = [getattr(data, f).shape[len(lead) :] for f in OUTPUT_FIELDS]
        if self.bridge == "ffi":  # a buffer per field: no packing (the handler takes any number at no cost)
            outs = [jax.ShapeDtypeStruct(lead + shape, jnp.float32) for shape in shapes]
            call = jax.ffi.ffi_call(c_ffi.TARGET, outs, vmap_method="broadcast_all")
            return data.replace(**dict(zip(OUTPUT_FIELDS, call(*inputs, key=np.int64(self._ffi_key)), strict=True)))
        packed = jnp.concatenate([jnp.reshape(x, lead + (-1,)) for x in inputs], axis=-1)
        sizes = [math.prod(shape) for shape in shapes]
        out = jax.ShapeDtypeStruct(lead + (sum(sizes),), jnp.float32)
        stepped = jax.pure_callback(self.host_step, out, packed, vmap_method="broadcast_all")
        parts = jnp.split(stepped, np.cumsum(sizes)[:-1], axis=-1)
        return data.replace(
            **{f: jnp.reshape(x, lead + shape) for f, x, shape in zip(OUTPUT_FIELDS, parts, shapes, strict=True)}
        )

    def _batch(self, n: int) -> tuple[Batch, dict[str, np.ndarray]]:
        if n not in self._batches:
            batch = Batch(self.model, nsim=n, nthread=self.threads)
            fields = {f: batch.bind(f) for f in set(STATE_FIELDS + INPUT_FIELDS + OUTPUT_FIELDS)}
            self._batches[n] = (batch, fields)
        return self._batches[n]

    def host_step(self, packed: np.ndarray) -> np.ndarray:
        """Packed STATE_FIELDS + INPUT_FIELDS (..., n_in) in, packed OUTPUT_FIELDS (..., n_out) out, float32."""
        begin = time.perf_counter()
        packed = np.asarray(packed)  # the callback gets a jax.Array: every op on it would be a JAX dispatch
        batch_shape = packed.shape[:-1]
        n = int(np.prod(batch_shape))
        packed = packed.reshape(n, -1)
        with self._lock:
            batch, fields = self._batch(n)
            start = 0
            for name in STATE_FIELDS + INPUT_FIELDS:
                field = fields[name]
                width = field.size // n
                if width:
                    field[...] = packed[:, start : start + width].reshape(field.shape)
                start += width
            time_before = fields["time"].copy()
            loaded = time.perf_counter()
            try:
                batch.step(nstep=1)
                failed = np.zeros(n, bool)
            except SimulationError as error:  # those lanes kept their old state
                failed = np.isin(np.arange(n), np.asarray(error.ids, int))
            stepped = time.perf_counter()
            failed |= fields["time"] <= time_before  # mj_step's instability check reset the lane to qpos0
            out = np.concatenate([fields[name].reshape(n, -1) for name in OUTPUT_FIELDS], axis=1, dtype=np.float32)
        out[failed, 1:] = np.nan  # all but the time
        if self.timings is not None:
            for part, seconds in (("copy_in", loaded - begin), ("c_step", stepped - loaded)):
                self.timings[part] = self.timings.get(part, 0.0) + seconds
            self.timings["copy_out"] = self.timings.get("copy_out", 0.0) + time.perf_counter() - stepped
            self.timings["calls"] = self.timings.get("calls", 0.0) + 1
        return out.reshape(batch_shape + out.shape[1:])


_STEPPERS: dict[tuple[int, int, str], CStep] = {}
_FELL_BACK: list[str] = []  # why bridge 'auto' uses the callback here (said once per process)


def resolve_bridge(bridge: str) -> str:
    """'auto' is the FFI handler where it builds and loads, else the callback (with one warning saying why)."""
    if bridge != "auto":
        return bridge
    try:
        c_ffi.load()
        return "ffi"
    except c_ffi.FFIUnavailable as error:
        if not _FELL_BACK:
            _FELL_BACK.append(str(error))
            warnings.warn(
                f"physics='mujoco-c' falls back to the slower pure_callback bridge: {error}",
                RuntimeWarning,
                stacklevel=2,
            )
        return "callback"


def c_step(model: mujoco.MjModel, threads: int = 0, bridge: str = "auto") -> CStep:
    """The shared CStep for this model, thread count and bridge (one set of C lanes per model, not per env)."""
    bridge = resolve_bridge(bridge)
    key = (id(model), threads, bridge)
    if key not in _STEPPERS or _STEPPERS[key].model is not model:
        _STEPPERS[key] = CStep(model, threads, bridge)
    return _STEPPERS[key]
