"""Lanes across devices and hosts: a one-axis device mesh, the TrainState's shardings, jax.distributed start-up.

The training iteration stays one jitted program. Given these shardings, XLA's SPMD partitioner splits
every per-lane array (the environment's lanes, the exploration noise, the replay slots) over the devices
of the mesh and inserts the collectives itself: the mean of the per-device gradients of a minibatch that
is split over the devices, the "did any lane end" reduction, the gather of sampled replay slots. So N
devices step N times the lanes per iteration, and the result equals the one-device program's up to the
order of float sums. Random numbers do not depend on the sharding (jax_threefry_partitionable).

Multi-host: every process runs the same program on the global mesh (all devices of all processes);
each process's devices hold its share of the lanes, so each host steps and stores its own lanes.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from hopper_mjx.config import ConfigError

LANES = "lanes"
"""Name of the mesh axis that lanes, noise and replay slots are split along."""

# TrainState fields whose leaves carry a leading per-lane (or per-slot) dimension.
_SPLIT_PREFIXES = (".env.lanes", ".noise.ou", ".replay.data")


def lane_mesh(devices: int | None = None) -> Mesh:
    """A 1-D mesh over the first `devices` devices of all processes (default: every device)."""
    available = jax.devices()
    n = len(available) if devices is None else devices
    if not 1 <= n <= len(available):
        raise ConfigError(f"asked for {n} devices, but JAX sees {len(available)}: {available}")
    return Mesh(np.asarray(available[:n]), (LANES,))


def check_divisible(lanes: int, capacity: int, mesh: Mesh) -> None:
    """Lanes and replay slots are split evenly: both must be multiples of the number of devices."""
    n = mesh.size
    if lanes % n:
        raise ConfigError(f"train.lanes {lanes} must be a multiple of the {n} devices it is split over")
    if capacity % n:
        raise ConfigError(f"replay capacity {capacity} must be a multiple of the {n} devices it is split over")


def _path_name(path: tuple) -> str:
    parts = []
    for key in path:
        if isinstance(key, jax.tree_util.GetAttrKey):
            parts.append(f".{key.name}")
        elif isinstance(key, jax.tree_util.DictKey):
            parts.append(f"[{key.key!r}]")
        else:
            parts.append(str(key))
    return "".join(parts)


def state_shardings(abstract_state: Any, mesh: Mesh) -> Any:
    """NamedShardings for a TrainState-shaped pytree: per-lane leaves split along LANES, the rest replicated.

    Learner parameters, optimizer state, normalizer, counters and RNG keys are replicated: every device
    holds them whole and applies the same (all-reduced) update.
    """
    split = NamedSharding(mesh, PartitionSpec(LANES))
    whole = NamedSharding(mesh, PartitionSpec())

    def choose(path: tuple, leaf: Any) -> NamedSharding:
        name = _path_name(path)
        is_split = name.startswith(_SPLIT_PREFIXES) and np.ndim(leaf) >= 1
        return split if is_split else whole

    return jax.tree_util.tree_map_with_path(choose, abstract_state)


def with_shardings(abstract_state: Any, shardings: Any) -> Any:
    """ShapeDtypeStructs that carry their sharding: restore a checkpoint straight into the split layout."""
    return jax.tree.map(lambda a, s: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s), abstract_state, shardings)


def place(tree: Any, shardings: Any | None) -> Any:
    """`tree` laid out as `make_train(...).init` lays out a state: onto `shardings` on a mesh, else (None) as
    uncommitted arrays on the default device. Committed single-device arrays would change the jitted
    iteration's cache key (its argument shardings), and it would compile again (~80 s on 2 cores)."""
    if shardings is None:
        return jax.tree.map(lambda x: jax.device_put(np.asarray(x)), tree)
    return jax.device_put(tree, shardings)


def initialize_distributed(
    coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None
) -> None:
    """Join a multi-process JAX run (jax.distributed): all arguments None lets JAX detect Slurm / MPI / TPU.

    CPU devices of different processes talk through gloo collectives, set here before the backend starts.
    The values can also come from JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and JAX_PROCESS_ID.
    """
    coordinator = coordinator or os.environ.get("JAX_COORDINATOR_ADDRESS")
    if num_processes is None and "JAX_NUM_PROCESSES" in os.environ:
        num_processes = int(os.environ["JAX_NUM_PROCESSES"])
    if process_id is None and "JAX_PROCESS_ID" in os.environ:
        process_id = int(os.environ["JAX_PROCESS_ID"])
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)


def compile_in_step(jitted: Callable, *args: Any, name: str = "iteration", timeout_s: float = 1800.0) -> Callable:
    """Compile `jitted` for `args` and, with several processes, wait until every process has compiled.

    Processes compile at different speeds (one may hit the persistent cache), and gloo gives the first
    collective only 30 s to find its peers; a barrier with a long timeout after compiling avoids that.
    `name` must be the same on every process and different for each program.
    """
    if jax.process_count() == 1:
        return jitted
    compiled = jitted.lower(*args).compile()
    from jax._src import distributed  # the client JAX's own checkpointing uses for barriers

    distributed.global_state.client.wait_at_barrier(f"hopper_mjx_compiled_{name}", int(timeout_s * 1000))
    return compiled


def is_main_process() -> bool:
    """Process 0 writes logs, the exported policy and prints progress."""
    return jax.process_index() == 0
