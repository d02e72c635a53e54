"""MuJoCo's C engine as a JAX function: one mj_step of every lane at once, from inside the jitted env step.

`CStep(model, threads)(data)` takes one lane's mjx.Data (or a vmapped batch of them) and returns it one
physics step later, like `mjx.step`. The lanes cross to the host in one `jax.pure_callback` per physics
step (vmapped with `broadcast_all`, so a batch of lanes is one call), and `mujoco.rollout` steps them
on a persistent pool of C threads. Everything else (controllers, disturbances, reward, learner) stays
in JAX, and the state stays in the JAX pytree, so jit, vmap, scan, checkpoints and resets work as with
MJX.

What comes back: time, qpos, qvel, act and sensordata (all the env reads: signals.read_signals uses
qpos/qvel and sensors only). The other mjx.Data fields (xpos, contacts, ...) are not updated.
`mujoco.rollout` takes the solver warm start but does not return it; the next step's warm start is the
step's mean acceleration (qvel' - qvel) / dt, a deterministic guess close to MuJoCo's own (its qacc),
so a lane's result never depends on which thread or batch stepped it.
"""

from __future__ import annotations

import os
import threading
import weakref

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx, rollout

from hopper_mjx.config import ConfigError

STATE_SPEC = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)  # time, qpos, qvel, act (+ history, plugin: empty here)
INPUT_SPEC = int(
    mujoco.mjtState.mjSTATE_CTRL
    | mujoco.mjtState.mjSTATE_XFRC_APPLIED
    | mujoco.mjtState.mjSTATE_MOCAP_POS
    | mujoco.mjtState.mjSTATE_MOCAP_QUAT
)


class CStep:
    """Step lanes in MuJoCo's C engine from JAX. Thread-safe; one thread pool per instance."""

    def __init__(self, model: mujoco.MjModel, threads: int = 0) -> None:
        if threads < 0:
            raise ConfigError(f"robot.c_threads must be >= 0 (0 = one per core), got {threads}")
        size = lambda spec: mujoco.mj_stateSize(model, int(spec))  # noqa: E731
        extra = size(mujoco.mjtState.mjSTATE_HISTORY) + size(mujoco.mjtState.mjSTATE_PLUGIN)
        if extra:
            raise ConfigError("physics='mujoco-c' supports models without history buffers or plugin state")
        self.model = model
        self.threads = threads or os.cpu_count() or 1
        self.state_size = size(STATE_SPEC)  # 1 + nq + nv + na
        self.input_size = size(INPUT_SPEC)  # nu + 6 nbody + 3 nmocap + 4 nmocap
        self._pool = rollout.Rollout(nthread=self.threads)
        self._datas = [mujoco.MjData(model) for _ in range(self.threads)]
        self._models: list[mujoco.MjModel] = []  # [model] * lanes, grown on demand (rollout takes one per lane)
        self._lock = threading.Lock()
        weakref.finalize(self, self._pool.close)

    def __call__(self, data: mjx.Data) -> mjx.Data:
        """One physics step with the controls, applied forces and mocap poses held in `data`."""
        f32 = lambda x: jax.ShapeDtypeStruct(x.shape, jnp.float32)  # noqa: E731
        outputs = (f32(data.time), f32(data.qpos), f32(data.qvel), f32(data.act), f32(data.sensordata))
        inputs = (data.time, data.qpos, data.qvel, data.act, data.qacc_warmstart, data.ctrl)
        inputs += (data.xfrc_applied, data.mocap_pos, data.mocap_quat)
        time, qpos, qvel, act, sensordata = jax.pure_callback(
            self.host_step, outputs, *inputs, vmap_method="broadcast_all"
        )
        warmstart = (qvel - data.qvel) / self.model.opt.timestep  # m/s^2 (rad/s^2): this step's mean qacc
        return data.replace(time=time, qpos=qpos, qvel=qvel, act=act, sensordata=sensordata, qacc_warmstart=warmstart)

    def host_step(
        self,
        time: np.ndarray,
        qpos: np.ndarray,
        qvel: np.ndarray,
        act: np.ndarray,
        warmstart: np.ndarray,
        ctrl: np.ndarray,
        xfrc_applied: np.ndarray,
        mocap_pos: np.ndarray,
        mocap_quat: np.ndarray,
    ) -> tuple[np.ndarray, ...]:
        """NumPy in, NumPy out: any leading batch shape (none for a single lane)."""
        batch = qpos.shape[:-1]
        n = int(np.prod(batch))
        flat = lambda x: np.asarray(x, np.float64).reshape(n, -1)  # noqa: E731
        state = np.concatenate([flat(time), flat(qpos), flat(qvel), flat(act)], axis=1)
        inputs = np.concatenate([flat(ctrl), flat(xfrc_applied), flat(mocap_pos), flat(mocap_quat)], axis=1)
        with self._lock:
            if len(self._models) < n:
                self._models = [self.model] * n
            next_state, sensordata = self._pool.rollout(
                self._models[:n],
                self._datas,
                state,
                inputs[:, None, :],
                control_spec=INPUT_SPEC,
                nstep=1,
                initial_warmstart=np.ascontiguousarray(flat(warmstart)),
                skip_checks=False,
            )
        m = self.model
        next_state = next_state[:, 0].astype(np.float32)
        split = np.cumsum([1, m.nq, m.nv])
        time, qpos, qvel, act = np.split(next_state, split, axis=1)
        shaped = lambda x, *tail: x.reshape(batch + tail)  # noqa: E731
        return (
            shaped(time[:, 0]),
            shaped(qpos, m.nq),
            shaped(qvel, m.nv),
            shaped(act, m.na),
            shaped(sensordata[:, 0].astype(np.float32), m.nsensordata),
        )


_STEPPERS: dict[tuple[int, int], CStep] = {}


def c_step(model: mujoco.MjModel, threads: int = 0) -> CStep:
    """The shared CStep for this model and thread count (a thread pool per model, not per env)."""
    key = (id(model), threads)
    if key not in _STEPPERS or _STEPPERS[key].model is not model:
        _STEPPERS[key] = CStep(model, threads)
    return _STEPPERS[key]
