"""Checkpoints of the whole TrainState (orbax) that resume exactly, and the NumPy policy export."""

from __future__ import annotations

import json
import logging
import os
import subprocess
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from hopper_mjx.config import Config, ConfigError, config_to_dict, load_run_config
from hopper_mjx.ddpg.learner import deployed_actor
from hopper_mjx.ddpg.networks import actor_layers
from hopper_mjx.ddpg.normalizer import OBS_CLIP, NormalizerState
from hopper_mjx.env import action_scale, actor_mirrors
from hopper_mjx.numpy_policy import NumpyPolicy
from hopper_mjx.sim.robot import model_sha256
from hopper_mjx.sim.signals import OBS_NAMES
from hopper_mjx.training import parallel
from hopper_mjx.versions import installed_versions

CONFIG_FILE = "config.json"
CHECKPOINT_DIR = "checkpoints"


class CheckpointError(RuntimeError):
    """A checkpoint is missing, incomplete or unreadable; the message says which and where."""


def manager(run_dir: str | Path, keep: int = 3, read_only: bool = False) -> ocp.CheckpointManager:
    """Orbax manager for `run_dir/checkpoints`, keeping the newest `keep` steps.

    Saving is synchronous: the next iteration donates the state's buffers, so they must be on disk first.
    Orbax writes into a temporary folder and renames it when complete, so a process killed mid-save leaves
    the previous checkpoint as the latest one.
    """
    if not read_only:
        options = ocp.CheckpointManagerOptions(max_to_keep=keep, enable_async_checkpointing=False)
        return ocp.CheckpointManager(Path(run_dir).resolve() / CHECKPOINT_DIR, options=options)
    # Reading only: options that orbax need not override, and its "directory is read only" warning (one per
    # checkpoint opened, three lines per row of a checkpoint selection) kept out of the user's terminal.
    options = ocp.CheckpointManagerOptions(
        max_to_keep=None, save_interval_steps=0, create=False, enable_async_checkpointing=False, read_only=True
    )
    absl_logger = logging.getLogger("absl")
    level = absl_logger.level
    absl_logger.setLevel(logging.ERROR)
    try:
        return ocp.CheckpointManager(Path(run_dir).resolve() / CHECKPOINT_DIR, options=options)
    finally:
        absl_logger.setLevel(level)


def save_config(run_dir: str | Path, cfg: Config, command: str) -> None:
    """Write the run's config (and the command that made it) beside its checkpoints."""
    path = Path(run_dir) / CONFIG_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"config": config_to_dict(cfg), "command": command}, indent=2))


def load_config(run_dir: str | Path) -> Config:
    """The config a run was started with."""
    try:
        return load_run_config(run_dir)
    except ConfigError as error:
        raise CheckpointError(str(error)) from None


def _pack(tree: Any) -> dict[str, Any]:
    """The non-empty leaves of a pytree by position; orbax cannot store zero-size arrays (mjx.Data has some)."""
    leaves = jax.tree.leaves(tree)
    return {f"leaf_{i:05d}": leaf for i, leaf in enumerate(leaves) if np.prod(np.shape(leaf)) > 0}


def _unpack(abstract: Any, packed: dict[str, Any]) -> Any:
    """Inverse of `_pack` into the structure of `abstract`: empty leaves come back as empty arrays."""
    leaves, treedef = jax.tree.flatten(abstract)
    restored = [packed.get(f"leaf_{i:05d}", None) for i in range(len(leaves))]
    restored = [_empty_like(a) if r is None else r for r, a in zip(restored, leaves, strict=True)]
    return jax.tree.unflatten(treedef, restored)


def _placed(abstract: Any) -> Any:
    """The abstract leaf with a sharding: its own, else this process's first device. Orbax then reshards, so a
    checkpoint written split over several devices restores onto one (export, eval) and the other way round."""
    if getattr(abstract, "sharding", None) is not None:
        return abstract
    device = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    return jax.ShapeDtypeStruct(abstract.shape, abstract.dtype, sharding=device)


def _empty_like(abstract: Any) -> jax.Array:
    """An empty leaf, placed like the abstract one says (split over a mesh, also across processes)."""
    sharding = getattr(abstract, "sharding", None)
    if sharding is None:
        return jax.numpy.zeros(abstract.shape, abstract.dtype)
    return jax.device_put(np.zeros(abstract.shape, abstract.dtype), sharding)


def save(mngr: ocp.CheckpointManager, step: int, state: Any) -> None:
    """Save the whole training state pytree at `step` (blocking)."""
    mngr.save(step, args=ocp.args.StandardSave(_pack(state)), force=True)
    mngr.wait_until_finished()


def open_step(run_dir: str | Path, step: int | None) -> tuple[ocp.CheckpointManager, Path, int]:
    """The run's checkpoint manager (read-only), its folder, and the given step or else the newest."""
    folder = Path(run_dir) / CHECKPOINT_DIR
    if not folder.is_dir():
        raise CheckpointError(f"no checkpoints in {str(run_dir)!r} (expected a {CHECKPOINT_DIR}/ folder)")
    mngr = manager(run_dir, read_only=True)
    step = mngr.latest_step() if step is None else step
    if step is None:
        raise CheckpointError(f"no complete checkpoint in {str(folder)!r}")
    saved = sorted(mngr.all_steps())
    if step not in saved:
        raise CheckpointError(f"no checkpoint step {step} in {str(folder)!r} (saved: {', '.join(map(str, saved))})")
    return mngr, folder, step


def restore(run_dir: str | Path, abstract_state: Any, step: int | None = None) -> tuple[Any, int]:
    """Restore the newest (or the given) step into the structure of `abstract_state`."""
    mngr, folder, step = open_step(run_dir, step)
    unplaced = [getattr(a, "sharding", None) is None for a in jax.tree.leaves(abstract_state)]
    abstract_state = jax.tree.map(_placed, abstract_state)
    try:
        packed = mngr.restore(step, args=ocp.args.StandardRestore(_pack(abstract_state)))
        state = _unpack(abstract_state, packed)
    except Exception as error:  # orbax raises several types for truncated or foreign files
        message = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise CheckpointError(
            f"checkpoint step {step} in {str(folder)!r} is corrupt or incompatible: {message}"
        ) from None
    # Leaves asked for without a sharding come back as trainer.init makes them (parallel.place): a resumed run
    # then reuses the compiled iteration.
    leaves, treedef = jax.tree.flatten(state)
    leaves = [parallel.place(x, None) if fresh else x for x, fresh in zip(leaves, unplaced, strict=True)]
    return jax.tree.unflatten(treedef, leaves), int(step)


def _git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, cwd=Path(__file__).parent
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def export_policy(
    actor_params: Any,
    normalizer: NormalizerState,
    cfg: Config,
    path: str | Path,
    command: str,
    extra: dict | None = None,
) -> Path:
    """Write the actor, its normalizer, the observation names, the action scale and the provenance to `path`."""
    layers = actor_layers(jax.device_get(actor_params))
    arrays: dict[str, np.ndarray] = {}
    for i, (kernel, bias) in enumerate(layers):
        arrays[f"kernel_{i}"] = np.asarray(kernel, np.float32)
        arrays[f"bias_{i}"] = np.asarray(bias, np.float32)
    metadata = {
        "config": config_to_dict(cfg),
        "command": command,
        "git_commit": _git_commit(),
        "model_sha256": model_sha256(cfg.robot.xml_path),
        "engine_versions": installed_versions(),  # mujoco and mujoco-mjx it learned on; eval notes another
        **(extra or {}),
    }
    arrays.update(
        obs_mean=np.asarray(normalizer.mean, np.float32),
        obs_var=np.asarray(normalizer.var, np.float32),
        obs_clip=np.float32(OBS_CLIP),
        action_scale=np.asarray(action_scale(cfg), np.float32),
        obs_names=np.asarray(OBS_NAMES),
        metadata=np.asarray(json.dumps(metadata)),
    )
    mirrors = actor_mirrors(cfg)
    if mirrors is not None:
        arrays.update(mirror_obs=mirrors[0], mirror_action=mirrors[1])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)  # never leave a half-written policy under the real name
    NumpyPolicy.load(path)  # what we wrote must read back
    return path


def restore_run(run_dir: str | Path, step: int | None = None) -> tuple[Config, Any, int]:
    """A run's stored config and its newest (or given) TrainState: what export, eval and resume checks need."""
    from hopper_mjx.training import make_train  # the training module imports this one's users, not this module

    cfg = load_config(run_dir)
    abstract = jax.eval_shape(make_train(cfg).init, jax.random.PRNGKey(0))
    state, step = restore(run_dir, abstract, step)
    return cfg, state, step


def restore_learner(run_dir: str | Path, step: int | None = None) -> tuple[Config, Any, int]:
    """A run's stored config and only the learner (DDPGState) of its newest (or given) checkpoint.

    The learner is the TrainState's first field, so its leaves lead the stored ones: this reads them alone, and
    so also reads a checkpoint written before the environment's state changed shape, as long as the learner's
    did not (each leaf's shape and dtype are checked)."""
    from hopper_mjx.training import make_train  # the training module imports this one's users, not this module

    cfg = load_config(run_dir)
    mngr, folder, step = open_step(run_dir, step)
    abstract = jax.tree.map(_placed, jax.eval_shape(make_train(cfg).init, jax.random.PRNGKey(0)).ddpg)
    try:
        item = _pack(abstract)
        reads = jax.tree.map(
            lambda a: ocp.ArrayRestoreArgs(sharding=a.sharding, global_shape=a.shape, dtype=a.dtype), item
        )
        packed = mngr.restore(step, args=ocp.args.PyTreeRestore(item=item, restore_args=reads, partial_restore=True))
        learner = _unpack(abstract, packed)
        for got, want in zip(jax.tree.leaves(learner), jax.tree.leaves(abstract), strict=True):
            if got.shape != want.shape or got.dtype != want.dtype:
                raise ValueError(
                    f"a learner leaf is {got.dtype}{list(got.shape)}, expected {want.dtype}{list(want.shape)}"
                )
    except Exception as error:  # orbax raises several types for truncated or foreign files
        message = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise CheckpointError(
            f"checkpoint step {step} in {str(folder)!r} holds no learner of this config: {message}"
        ) from None
    return cfg, learner, int(step)


def load_policy_from_checkpoint(run_dir: str | Path, step: int | None = None) -> NumpyPolicy:
    """The policy of a run's newest (or given) checkpoint, as a NumpyPolicy (exported to a temp file)."""
    import tempfile

    cfg, learner, step = restore_learner(run_dir, step)
    with tempfile.TemporaryDirectory() as tmp:
        path = export_policy(
            deployed_actor(learner, cfg.ddpg),
            learner.normalizer,
            cfg,
            Path(tmp) / "policy.npz",
            f"checkpoint {run_dir} step {step}",
        )
        return NumpyPolicy.load(path)
