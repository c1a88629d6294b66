"""Data parallelism over all visible devices: a 1-D mesh ("data"), batch arrays sharded along their leading axis,
parameters and optimiser state replicated. The same code runs on 1 CPU, 1 GPU or N GPUs of a host; under
``jax.distributed`` the mesh spans every process's devices (feed each process its local batch shard with
``jax.make_array_from_process_local_data``)."""

from __future__ import annotations

from collections.abc import Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DATA_AXIS = "data"


def data_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: ``jax.devices()``) with axis ``"data"``."""
    devs = np.asarray(jax.devices() if devices is None else list(devices))
    return Mesh(devs, (DATA_AXIS,))


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (batch) axis split over the mesh, the rest replicated."""
    return NamedSharding(mesh, PartitionSpec(DATA_AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def check_batch_size(batch_size: int, mesh: Mesh) -> None:
    n = mesh.devices.size
    if batch_size % n:
        raise ValueError(f"batch_size {batch_size} must be divisible by the number of devices ({n})")


def shard_batch(batch, mesh: Mesh):
    """Places a host batch (pytree of arrays with a common leading axis) on the mesh, batch-sharded.

    Every process holds the same global batch (the data order is a pure function of the seed and the step), so
    under ``jax.distributed`` each process contributes its own slice of rows (``jax.make_array_from_process_local_
    data``): process i's devices come i-th in ``jax.devices()``, hence in the 1-D mesh.
    """
    leaves = jax.tree_util.tree_leaves(batch)
    if leaves:
        check_batch_size(int(np.shape(leaves[0])[0]), mesh)
    sharding = batch_sharding(mesh)
    n = jax.process_count()
    if n == 1:
        return jax.device_put(batch, sharding)
    i = jax.process_index()

    def local(x):
        x = np.asarray(x)
        rows = x.shape[0] // n
        return jax.make_array_from_process_local_data(sharding, x[i * rows:(i + 1) * rows], x.shape)

    return jax.tree.map(local, batch)


def initialize_distributed(coordinator: str | None, num_processes: int | None, process_id: int | None) -> bool:
    """``jax.distributed.initialize`` for a multi-host run (all three given), before any JAX computation; a
    single-host run (none given) does nothing. Returns whether it initialised. ``ValueError`` for a partial set."""
    given = [coordinator is not None, num_processes is not None, process_id is not None]
    if not any(given):
        return False
    if not all(given):
        raise ValueError("multi-host training needs --coordinator HOST:PORT, --num-processes N and --process-id I "
                         "together")
    if num_processes < 1 or not 0 <= process_id < num_processes:
        raise ValueError(f"process_id must be in 0..{num_processes - 1} and num_processes >= 1; got process_id "
                         f"{process_id}, num_processes {num_processes}")
    if ":" not in coordinator:
        raise ValueError(f"coordinator must be HOST:PORT; got {coordinator!r}")
    # CPU processes need a cross-process collectives backend (GPU processes use NCCL regardless).
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)
    return True


def replicate(tree, mesh: Mesh):
    """Places a pytree (parameters, optimiser state) on every device of the mesh."""
    return jax.device_put(tree, replicated(mesh))
