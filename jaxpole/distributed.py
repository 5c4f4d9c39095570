"""Scale-out over several processes (hosts) with JAX's own engine, `jax.distributed`.

Every process runs the same program: `initialize` joins the group (process 0 hosts
the coordinator; on CPU over gloo), `global_mesh` is a 1-D ``"batch"`` mesh over all
processes' devices, and `map_batch`, `evaluate`, `identify_friction_batch`,
`identify_inertial_batch` and `train_seeds` (``train_fn(key, *per_seed_data)``, e.g.
each seed's own balancer) spread a batch over it. Each process passes the *whole*
batch (built the same way everywhere), computes its share and receives the whole
result as NumPy arrays, equal bit for bit to the single-process run
(tests/test_distributed.py). The batch size must be a multiple of the global device
count, or ``pad=True`` (copies of the last element, computed and dropped;
`evaluate`'s episode keys are unchanged by padding). Without `initialize` the global
mesh is the local one; a worked example with two processes: ``docs/library.md``."""

from __future__ import annotations

import os
import socket
import sys
import threading
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DEFAULT_TIMEOUT = 60.0  # [s], for every process to join
EXIT_TIMEOUT = 3  # exit status of a process whose peers did not join in time

_state: dict = {"initialized": False}


def _split_address(address) -> tuple[str, int]:
    if not isinstance(address, str) or address.count(":") < 1:
        raise ValueError(
            f"coordinator_address must be 'host:port', got {address!r}"
        )
    host, _, port = address.rpartition(":")
    host = host.strip("[]")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(
            f"coordinator_address must be 'host:port' with a port in 1-65535, "
            f"got {address!r}"
        )
    return host, int(port)


def _check_int(name, value, low, high=None) -> int:
    if not isinstance(value, int | np.integer) or isinstance(value, bool):
        raise TypeError(f"{name} must be an int, got {value!r}")
    value = int(value)
    if value < low or (high is not None and value > high):
        allowed = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValueError(f"{name} = {value} must be {allowed}")
    return value


def _wait_for_coordinator(host: str, port: int, timeout: float) -> None:
    """Block until a TCP connection to the coordinator succeeds, or raise."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((host, port), timeout=1.0):
                return
        except OSError as err:
            if time.monotonic() >= deadline:
                raise TimeoutError(
                    f"jaxpole.distributed.initialize: coordinator {host}:{port} not "
                    f"reachable within timeout = {timeout} s ({err.strerror or err}); "
                    "start process 0 first and check coordinator_address"
                ) from None
            time.sleep(0.1)


def _check_port_free(host: str, port: int) -> None:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("", port))
        except OSError as err:
            raise OSError(
                f"jaxpole.distributed.initialize: process 0 cannot serve the "
                f"coordinator on port {port} ({err.strerror or err}); choose a free "
                "port in coordinator_address"
            ) from None


def _exit_after(timeout: float, message: str) -> threading.Timer:
    def fire():
        sys.stderr.write(message + "\n")
        sys.stderr.flush()
        os._exit(EXIT_TIMEOUT)

    timer = threading.Timer(timeout, fire)
    timer.daemon = True
    timer.start()
    return timer


def initialize(
    coordinator_address: str,
    num_processes: int,
    process_id: int,
    *,
    local_devices: int | None = None,
    timeout: float = DEFAULT_TIMEOUT,
) -> None:
    """Join this process to a group of ``num_processes`` (`jax.distributed`); call
    once per process, before any other JAX call.

    ``coordinator_address``: ``"host:port"`` of process 0, the same on every process.
    ``process_id`` in ``[0, num_processes - 1]``. ``local_devices``: CPU devices this
    process exposes (None: JAX's default or `jaxpole.parallel.use_all_cpu_cores`'s
    count). ``timeout`` [s]: a process other than 0 that cannot reach the coordinator
    raises `TimeoutError`; one still waiting for peers prints one line to stderr and
    exits with status `EXIT_TIMEOUT`. Raises `TypeError` / `ValueError` naming a
    malformed argument, `RuntimeError` if called twice or after JAX has started its
    backend."""
    host, port = _split_address(coordinator_address)
    num_processes = _check_int("num_processes", num_processes, 1)
    process_id = _check_int("process_id", process_id, 0, num_processes - 1)
    if local_devices is not None:
        local_devices = _check_int("local_devices", local_devices, 1)
    if not isinstance(timeout, int | float) or not np.isfinite(timeout) or timeout <= 0:
        raise ValueError(f"timeout = {timeout!r} must be a finite time > 0 s")
    if _state["initialized"] or jax.distributed.is_initialized():
        raise RuntimeError(
            "jaxpole.distributed.initialize was already called in this process "
            f"(process {jax.process_index()} of {jax.process_count()}); call it once"
        )
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        raise RuntimeError(
            "jaxpole.distributed.initialize must run before any JAX computation or "
            "jax.devices() call in this process (JAX has already started its backend)"
        )
    if process_id == 0:
        _check_port_free(host, port)
    else:
        _wait_for_coordinator(host, port, timeout)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if local_devices is not None:
        jax.config.update("jax_num_cpu_devices", local_devices)
    timer = _exit_after(
        timeout,
        f"jaxpole.distributed.initialize: process {process_id}: not all "
        f"{num_processes} processes joined {coordinator_address} within timeout = "
        f"{timeout} s; check num_processes, process_id and that every process runs",
    )
    try:
        jax.distributed.initialize(
            coordinator_address,
            num_processes,
            process_id,
            initialization_timeout=int(np.ceil(timeout)) + 5,
        )
        jax.devices()  # the CPU client's topology exchange is part of joining
    finally:
        timer.cancel()
    _state["initialized"] = True


def is_initialized() -> bool:
    """Whether this process joined a group with `initialize`."""
    return _state["initialized"]


def global_mesh() -> Mesh:
    """A 1-D mesh named ``"batch"`` over the devices of every process.

    Without `initialize`, the local devices (as `jaxpole.parallel.batch_mesh`).
    """
    return Mesh(np.array(jax.devices()), ("batch",))


def _batch_size(leaves) -> int:
    sizes = {np.shape(x)[0] for x in leaves if np.ndim(x) >= 1}
    if not sizes:
        raise ValueError("the batch has no leaf with a leading (batch) axis")
    if len(sizes) > 1:
        raise ValueError(
            f"the batch's leaves disagree on the leading (batch) axis: sizes "
            f"{sorted(sizes)}"
        )
    return sizes.pop()


def padded_size(batch: int, mesh: Mesh | None = None) -> int:
    """The batch size rounded up to a multiple of the mesh's device count."""
    n = (mesh or global_mesh()).devices.size
    return -(-batch // n) * n


def _is_key(x) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _place(x, place):
    """``place(numpy array) -> global jax.Array``, applied through a typed PRNG key's
    data (keys are placed as their raw data and re-wrapped)."""
    if not _is_key(x):
        return place(np.asarray(x))
    impl = jax.random.key_impl(x)
    return jax.random.wrap_key_data(place(np.asarray(jax.random.key_data(x))),
                                    impl=impl)


def shard(tree, mesh: Mesh | None = None, *, pad: bool = False):
    """Place a host batch (every leaf the same leading axis B) on the global mesh.

    Each process passes the same whole batch; only the rows on its own devices are
    copied to them. Leaves without a leading axis are replicated. B must be a
    multiple of the device count, or ``pad=True``: rows are appended as copies of
    the last one (drop them with `gather`'s ``size``). Typed PRNG key arrays are
    placed as key arrays. Returns ``(global_tree, B)``.
    """
    mesh = mesh or global_mesh()
    n = mesh.devices.size
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    batch = _batch_size(leaves)
    size = padded_size(batch, mesh)
    if size != batch and not pad:
        raise ValueError(
            f"batch size {batch} is not a multiple of the {n} devices of the global "
            f"mesh ({jax.process_count()} process(es)); pass a multiple of {n} or "
            f"pad=True (pads to {size}, extra rows computed and dropped)"
        )
    sharded = NamedSharding(mesh, PartitionSpec("batch"))
    replicated = NamedSharding(mesh, PartitionSpec())

    def put(x):
        if x.ndim == 0:
            return jax.make_array_from_callback(x.shape, replicated, lambda _: x)
        if size != batch:
            extra = np.broadcast_to(x[-1:], (size - batch,) + x.shape[1:])
            x = np.concatenate([x, extra])
        return jax.make_array_from_callback(x.shape, sharded, lambda i: x[i])

    placed = [_place(x, put) for x in leaves]
    return jax.tree_util.tree_unflatten(treedef, placed), batch


def replicate(tree, mesh: Mesh | None = None):
    """Place a host pytree (the same on every process) whole on every device."""
    mesh = mesh or global_mesh()
    replicated = NamedSharding(mesh, PartitionSpec())

    def put(x):
        return jax.make_array_from_callback(x.shape, replicated, lambda i: x[i])

    return jax.tree_util.tree_map(lambda x: _place(x, put), tree)


def gather(tree, size: int | None = None):
    """Every leaf of a global result as a NumPy array on every process.

    Sharded leaves are all-gathered across processes, replicated ones read locally;
    with ``size``, leaves with a leading axis keep its first ``size`` rows (drops the
    rows `shard` padded).
    """

    def get(x):
        if _is_key(x):
            return jax.random.wrap_key_data(get(jax.random.key_data(x)))
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            if x.is_fully_replicated:
                out = np.asarray(x.addressable_data(0))
            else:
                out = np.asarray(multihost_utils.process_allgather(x, tiled=True))
        else:
            out = np.asarray(x)
        return out if size is None or out.ndim == 0 else out[:size]

    return jax.tree_util.tree_map(get, tree)


def map_batch(
    fn: Callable, tree, *, mesh: Mesh | None = None, pad: bool = False
):
    """``fn(tree)`` with the batch spread over the global mesh, gathered.

    ``fn`` maps a batch (leading axis B on every leaf of ``tree``) to a pytree whose
    leaves have leading axis B, element by element (e.g. a ``jax.vmap``-ed function);
    it is jitted here. Returns the result as NumPy arrays on every process, equal to
    ``fn(tree)`` in one process.
    """
    mesh = mesh or global_mesh()
    placed, batch = shard(tree, mesh, pad=pad)
    out = jax.jit(fn, out_shardings=NamedSharding(mesh, PartitionSpec("batch")))(placed)
    return gather(out, batch)


def evaluate(controller, params, key, *, pad: bool = False, states0=None, **kwargs):
    """`jaxpole.evaluate.evaluate` with the plants spread over the global mesh.

    Same arguments (``controller`` shared by all plants, or ``batched_controller=True``
    with per-plant data; ``shard`` is not accepted: this is the sharding); returns its
    `EpisodeMetrics` as NumPy arrays on every process, equal to the single-process
    call with the same arguments. With ``pad=True`` the episodes keep their keys:
    ``jax.random.split(key, B + extra)[:B] == jax.random.split(key, B)``.
    """
    from jaxpole.evaluate import evaluate as _evaluate
    from jaxpole.evaluate import hanging_states
    from jaxpole.params import CartPoleParams

    if "shard" in kwargs:
        raise ValueError(
            "evaluate: shard= is not an option here (the batch is spread over the "
            "global mesh); drop it"
        )
    if not isinstance(params, CartPoleParams) or len(params.batch_shape) != 1:
        raise ValueError(
            "evaluate: params must be a CartPoleParams batch with one leading axis "
            f"(B,), got {type(params).__name__} with batch shape "
            f"{getattr(params, 'batch_shape', None)}"
        )
    batch = int(params.batch_shape[0])
    if states0 is None:
        states0 = hanging_states(batch)
    states0 = np.asarray(states0, jnp.result_type(float))
    if states0.shape not in ((4,), (batch, 4)):
        raise ValueError(
            f"evaluate: states0 must have shape ({batch}, 4) or (4,), got "
            f"{states0.shape}"
        )
    states0 = np.broadcast_to(states0, (batch, 4))
    batched = kwargs.get("batched_controller", False)
    if batched:
        (params, states0, controller), _ = shard((params, states0, controller), pad=pad)
    else:
        (params, states0), _ = shard((params, states0), pad=pad)
        controller = replicate(controller)
    metrics = _evaluate(controller, params, key, states0=states0, **kwargs)
    return gather(metrics, batch)


def identify_friction_batch(t, x, force, mask, theta=None, *, pad: bool = False,
                            **kwargs):
    """`jaxpole.sysid.identify_friction_arrays` over E experiments, spread globally.

    ``t, x, mask`` ``(E, P, N)``, ``force`` ``(E, P)`` (as `PushData` of each
    experiment, stacked), ``theta`` ``(E, P, N)`` or None; keyword arguments those of
    `identify_friction_arrays`. Returns its `FrictionResult` with leading axis E as
    NumPy arrays on every process.
    """
    from jaxpole.sysid import identify_friction_arrays

    def core(batch):
        return jax.vmap(lambda a: identify_friction_arrays(*a, **kwargs))(batch)

    args = (t, x, force, mask) if theta is None else (t, x, force, mask, theta)
    return map_batch(core, args, pad=pad)


def identify_inertial_batch(t, states, force, *, pad: bool = False, **kwargs):
    """`jaxpole.sysid.identify_inertial_arrays` over E experiments, spread globally.

    ``t`` ``(E, N)``, ``states`` ``(E, N, 4)``, ``force`` ``(E, N)``; keyword arguments
    those of `identify_inertial_arrays` (shared by all experiments). Returns its
    `InertialResult` with leading axis E as NumPy arrays on every process.
    """
    from jaxpole.sysid import identify_inertial_arrays

    def core(batch):
        return jax.vmap(lambda a: identify_inertial_arrays(*a, **kwargs))(batch)

    return map_batch(core, (t, states, force), pad=pad)


def train_seeds(train_fn: Callable, keys, *per_seed, pad: bool = False):
    """``jax.vmap(train_fn)(keys, *per_seed)`` with the seeds spread over the global
    mesh.

    ``train_fn(key, *data) -> pytree`` must be jittable and vmappable, e.g. the
    trainer's ``jaxpole.rl.make_train(config).train`` (its result ``(train_state,
    metrics)`` comes back with a leading seed axis). ``keys``: ``(S,)`` PRNG keys
    (typed or raw ``uint32`` key data); ``per_seed``: pytrees whose leaves all have
    the leading axis S, seed ``s`` gets row ``s``, e.g. each seed its own balancer::

        train_seeds(lambda k, w: tr.train(k, None, tr.env_params.replace(weights=w)),
                    keys, stacked_weights)

    Returns the results as NumPy arrays on every process.
    """
    if not per_seed:
        return map_batch(jax.vmap(train_fn), keys, pad=pad)
    return map_batch(jax.vmap(lambda a: train_fn(*a)), (keys, *per_seed), pad=pad)
