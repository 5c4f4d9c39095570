"""Spreading a batch over all of the host's CPU cores.

XLA's CPU backend runs one fused elementwise computation on one thread, so a vmapped
rollout uses one core. Exposing each core as its own JAX device and sharding the batch
axis across them lets one jitted call use them all (GSPMD partitions the computation).

The device count is fixed when JAX initialises its backend, so `use_all_cpu_cores` must
run before the first JAX computation (the CLI and the benchmarks call it first thing).

This module is one process; `jaxpole.distributed` spreads a batch over several
processes or hosts (`jax.distributed`).
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

_FLAG = "--xla_force_host_platform_device_count"


def use_all_cpu_cores(count: int | None = None) -> int:
    """Ask XLA for one CPU device per core (no effect once JAX has initialised).

    Returns the device count requested. Respects an existing setting in XLA_FLAGS.
    """
    count = count or os.cpu_count() or 1
    flags = os.environ.get("XLA_FLAGS", "")
    if _FLAG not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {_FLAG}={count}".strip()
    return count


def batch_mesh() -> Mesh:
    """A 1-D mesh named ``"batch"`` over all local devices."""
    return Mesh(np.array(jax.local_devices()), ("batch",))


def shard_batch(tree, mesh: Mesh | None = None):
    """Place every leaf of ``tree`` sharded along its leading (batch) axis.

    The leading axis must be divisible by the device count (leaves without a batch axis
    are replicated). A jitted, vmapped function applied to the result runs on all
    devices in parallel.
    """
    mesh = mesh or batch_mesh()
    n = mesh.devices.size
    sharded = NamedSharding(mesh, PartitionSpec("batch"))
    replicated = NamedSharding(mesh, PartitionSpec())

    def put(x):
        x = jax.numpy.asarray(x)
        if x.ndim == 0:
            return jax.device_put(x, replicated)
        if x.shape[0] % n:
            raise ValueError(
                f"batch size {x.shape[0]} is not divisible by the {n} devices; "
                "choose a multiple of jax.local_device_count()"
            )
        return jax.device_put(x, sharded)

    return jax.tree_util.tree_map(put, tree)


def replicate(tree, mesh: Mesh | None = None):
    """Place every leaf of ``tree`` whole on every device of ``mesh`` (e.g. the
    controller that all shards of a `shard_batch` batch share). Leaves already
    committed to one device (the outputs of a jitted function) move too, so they can
    meet sharded arguments in one jitted call."""
    mesh = mesh or batch_mesh()
    replicated = NamedSharding(mesh, PartitionSpec())
    return jax.tree_util.tree_map(
        lambda x: jax.device_put(jax.numpy.asarray(x), replicated), tree
    )
