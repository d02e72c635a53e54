"""Runs in a subprocess for tests/test_parallel.py: JAX's device count is fixed when it starts.

    python tests/parallel_worker.py devices OUT_DIR      (with XLA_FLAGS=--xla_force_host_platform_device_count=2)
    python tests/parallel_worker.py distributed OUT_DIR PORT PROCESS_ID   (two of these, one per process)

Each writes a JSON report to OUT_DIR for the test to assert on.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jax
import numpy as np

from hopper_mjx.config import PRESETS, ConfigError, replace
from hopper_mjx.training import checkpoint, make_train, parallel

CFG = replace(
    PRESETS["quick"],
    ddpg={"actor_hidden": (16,), "critic_hidden": (16,), "batch_size": 8, "buffer_size": 64, "n_step": 1},
    train={"lanes": 4, "env_steps_per_iter": 3, "updates_per_iter": 2, "warmup_iters": 0, "iterations": 3},
)


def _leaves(tree: object) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree.leaves(jax.device_get(tree))]


def _max_diff(a: object, b: object) -> float:
    return max(float(np.max(np.abs(x - y), initial=0.0)) for x, y in zip(_leaves(a), _leaves(b), strict=True))


def _learned(state: object) -> dict:
    return {"actor": state.ddpg.actor_params, "critic": state.ddpg.critic_params, "replay": state.replay.data}


def devices(out: Path) -> None:
    """One iteration on 1 device vs the same lanes split over 2; then save, restore split, continue."""
    assert jax.device_count() == 2, jax.devices()
    key = jax.random.PRNGKey(3)
    single = make_train(CFG)
    one, one_metrics = single.iteration(single.init(key))

    split = make_train(CFG, env=single.env, mesh=parallel.lane_mesh(2))
    state = split.init(key)
    obs_sharding = state.env.lanes.obs.sharding
    shard_shapes = sorted({tuple(s.data.shape) for s in state.env.lanes.obs.addressable_shards})
    replay_shards = sorted({tuple(s.data.shape) for s in state.replay.data.obs.addressable_shards})
    actor_devices = len(jax.tree.leaves(state.ddpg.actor_params)[0].sharding.device_set)
    two, two_metrics = split.iteration(state)
    one_vs_two = {name: _max_diff(a, _learned(two)[name]) for name, a in _learned(one).items()}
    learn_metrics = {k: (float(one_metrics[k]), float(two_metrics[k])) for k in one_metrics if k.startswith("learn/")}

    run_dir = out / "run"
    checkpoint.save_config(run_dir, CFG, "parallel_worker devices")
    checkpoint.save(checkpoint.manager(run_dir), 1, two)
    abstract = parallel.with_shardings(jax.eval_shape(split.init, key), split.shardings)
    restored, step = checkpoint.restore(run_dir, abstract)
    restored_devices = len(restored.env.lanes.obs.sharding.device_set)
    _, on_one, _ = checkpoint.restore_run(run_dir)  # what export and eval do: everything onto one device
    one_device_restore = {
        "devices": len(on_one.env.lanes.obs.sharding.device_set),
        "diff": _max_diff(_learned(on_one), _learned(two)),
    }
    continued, _ = split.iteration(restored)
    straight, _ = split.iteration(two)

    errors = []
    for bad in ({"train": {"lanes": 3}}, {"ddpg": {"batch_size": 7}}):  # not splittable over 2 devices
        try:
            make_train(replace(CFG, **bad), env=single.env, mesh=parallel.lane_mesh(2))
        except ConfigError as error:
            errors.append(str(error))
    report = {
        "divisibility_errors": errors,
        "obs_devices": len(obs_sharding.device_set),
        "obs_shard_shapes": shard_shapes,
        "replay_shard_shapes": replay_shards,
        "actor_devices": actor_devices,
        "one_vs_two": one_vs_two,
        "learn_metrics": learn_metrics,  # name: (one device, two devices)
        "params_moved": _max_diff(single.init(key).ddpg.actor_params, one.ddpg.actor_params),
        "restored_step": step,
        "restored_devices": restored_devices,
        "one_device_restore": one_device_restore,
        "resume_diff": _max_diff(_learned(continued), _learned(straight)),
    }
    (out / "devices.json").write_text(json.dumps(report))


def distributed(out: Path, port: int, process_id: int) -> None:
    """Two processes, one CPU device each, train 2 iterations on one global mesh."""
    parallel.initialize_distributed(f"localhost:{port}", 2, process_id)
    mesh = parallel.lane_mesh()
    trainer = make_train(CFG, mesh=mesh)
    state = trainer.init(jax.random.PRNGKey(3))
    iteration = parallel.compile_in_step(trainer.iteration, state)
    local_lanes = sum(s.data.shape[0] for s in state.env.lanes.obs.addressable_shards)
    for _ in range(2):
        state, metrics = iteration(state)
    actor = [np.asarray(x).tolist() for x in jax.tree.leaves(jax.device_get(state.ddpg.actor_params))]

    # One orbax checkpoint written by both processes (each its own shards), restored split again by both.
    run_dir = out / "run"
    if parallel.is_main_process():
        checkpoint.save_config(run_dir, CFG, "parallel_worker distributed")
    checkpoint.save(checkpoint.manager(run_dir), 2, state)
    abstract = parallel.with_shardings(jax.eval_shape(trainer.init, jax.random.PRNGKey(3)), trainer.shardings)
    restored, step = checkpoint.restore(run_dir, abstract)
    restored_local = [s.data for s in restored.replay.data.obs.addressable_shards]
    saved_local = [s.data for s in state.replay.data.obs.addressable_shards]
    report = {
        "restored_step": step,
        "restored_matches": bool(
            all(np.array_equal(a, b) for a, b in zip(restored_local, saved_local, strict=True))
            and _max_diff(restored.ddpg.actor_params, state.ddpg.actor_params) == 0.0
        ),
        "process_index": jax.process_index(),
        "process_count": jax.process_count(),
        "global_devices": jax.device_count(),
        "local_lanes": local_lanes,
        "iteration": int(state.iteration),
        "critic_loss": float(metrics["learn/critic_loss"]),
        "actor": actor,
    }
    (out / f"distributed_{process_id}.json").write_text(json.dumps(report))
    jax.distributed.shutdown()


if __name__ == "__main__":
    mode, folder = sys.argv[1], Path(sys.argv[2])
    if mode == "devices":
        devices(folder)
    else:
        distributed(folder, int(sys.argv[3]), int(sys.argv[4]))
