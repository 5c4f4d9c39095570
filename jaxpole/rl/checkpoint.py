"""Checkpoints of the whole training state (orbax) and policy export (npz + json).

`save_checkpoint` writes the complete `TrainState` (actor, critic, targets, optimiser
states, the replay buffer, the environments, the noise state, the PRNG key, counters)
plus the `TrainConfig` as JSON, under ``directory/<iteration>``. Orbax writes into a
temporary directory and renames it when complete, so a process killed mid-save leaves
at most an unfinished temporary directory that `restore_checkpoint` ignores: the last
complete checkpoint is never replaced by a partial one. ``max_to_keep`` (default 2)
bounds the disk use (the 1e6-entry buffer is about 52 MB).

`Checkpointer` writes the same checkpoints in the background (orbax's asynchronous
save, the same atomic commit): `jaxpole.rl.cli.run_training` saves after every chunk
while the next one computes, instead of stopping for each write (about 0.45 s per
save of the recipe's swing-up state, 30 saves per run).

`restore_checkpoint` needs the trainer (for the structure, shapes and dtypes) and
raises ``FileNotFoundError`` when there is no complete checkpoint and ``ValueError``
when one is corrupt or belongs to another configuration. A checkpoint written before
an optional field of the state was added (one that is None in this run, such as
``EnvState.filter``) still restores: the saved tree is then mapped onto the state by
field name.

`export_policy` / `load_actor` save and read an actor alone (a few hundred kB): the
flattened parameters in ``<name>.npz`` and the architecture in ``<name>.json``.
"""

from __future__ import annotations

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from flax import traverse_util

from jaxpole.rl.config import TrainConfig


def _to_saveable(ts):
    return ts.replace(key=jax.random.key_data(ts.key))


def _from_saveable(ts):
    return ts.replace(key=jax.random.wrap_key_data(ts.key))


def _manager(directory, max_to_keep=2, create=True, asynchronous=False):
    opts = ocp.CheckpointManagerOptions(
        max_to_keep=max_to_keep, create=create,
        enable_async_checkpointing=asynchronous,
    )
    return ocp.CheckpointManager(
        os.path.abspath(directory), options=opts, item_names=("state", "config")
    )


# Fields a resumed run may change: nothing in a chunk depends on the total length
# (exploration decays per env step), so extending ``iterations`` continues the run
# exactly as a longer one from the start would have gone.
EXTENDABLE = ("iterations",)


def _save(mgr, ts, config: TrainConfig) -> int:
    step = int(np.max(jax.device_get(ts.iteration)))
    mgr.save(
        step,
        args=ocp.args.Composite(
            state=ocp.args.StandardSave(_to_saveable(ts)),
            config=ocp.args.JsonSave(config.to_dict()),
        ),
    )
    return step


def save_checkpoint(directory: str, ts, config: TrainConfig, *, max_to_keep: int = 2):
    """Save ``ts`` (a `TrainState`, possibly batched over seeds) at its iteration;
    returns when the checkpoint is complete on disk."""
    with _manager(directory, max_to_keep) as mgr:
        step = _save(mgr, ts, config)
        mgr.wait_until_finished()
    return step


class Checkpointer:
    """Checkpoints written in the background while training goes on.

    ``save(ts, config)`` copies the state off the device and returns; orbax writes it
    in a thread, into a temporary directory renamed when complete (the same atomic
    commit as `save_checkpoint`, so a kill mid-write still leaves the last complete
    checkpoint in place). A save waits for the one before it; leaving the ``with``
    block waits for the last. The training state is immutable, so the next chunk may
    run on it while it is written::

        with Checkpointer(directory) as ckpt:
            for _ in range(chunks):
                ts, m = chunk(ts)
                ckpt.save(ts, config)
    """

    def __init__(self, directory: str, *, max_to_keep: int = 2):
        self._mgr = _manager(directory, max_to_keep, asynchronous=True)

    def save(self, ts, config: TrainConfig) -> int:
        """Start writing ``ts`` at its iteration; returns that iteration."""
        self._mgr.wait_until_finished()
        return _save(self._mgr, ts, config)

    def wait(self) -> None:
        """Block until every started save is complete on disk."""
        self._mgr.wait_until_finished()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._mgr.wait_until_finished()
        self._mgr.close()
        return False


def latest_step(directory: str) -> int | None:
    if not os.path.isdir(directory):
        return None
    with _manager(directory, create=False) as mgr:
        return mgr.latest_step()


def restore_checkpoint(
    directory: str, like, config: TrainConfig | None = None, step: int | None = None
):
    """Restore a `TrainState` shaped like ``like`` (a state or its ``eval_shape``).

    Raises ``FileNotFoundError`` (no complete checkpoint in ``directory``) or
    ``ValueError`` (corrupt, or saved with a different configuration).
    """
    if not os.path.isdir(directory):
        raise FileNotFoundError(f"no checkpoint directory at {directory!r}")
    with _manager(directory, create=False) as mgr:
        step = mgr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no complete checkpoint in {directory!r}")
        abstract = jax.eval_shape(_to_saveable, like)
        try:
            out = mgr.restore(
                step,
                args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(abstract),
                    config=ocp.args.JsonRestore(),
                ),
            )
        except Exception as err:  # orbax raises many kinds; report them uniformly
            try:  # written before an optional (None here) field existed?
                out = _restore_without_new_fields(mgr, step, abstract)
            except Exception:
                raise ValueError(
                    f"checkpoint {directory!r} step {step} is corrupt or does not "
                    f"match this training state: {type(err).__name__}: {err}"
                ) from err
    if config is not None:
        saved, now = out["config"], json.loads(config.to_json())
        # a field added since the checkpoint was written reads as its default there
        defaults = json.loads(type(config)().to_json())
        saved = {k: saved.get(k, defaults.get(k)) for k in set(saved) | set(now)}
        diff = sorted(
            k for k in set(saved) | set(now)
            if k not in EXTENDABLE and saved.get(k) != now.get(k)
        )
        if diff:
            raise ValueError(
                f"checkpoint {directory!r} step {step} was written with a different "
                f"configuration (fields {diff} differ); resume with the same config "
                f"(only {list(EXTENDABLE)} may change, to extend a run)"
            )
    return _from_saveable(out["state"])


def _restore_without_new_fields(mgr, step, abstract):
    """Restore a checkpoint written before some optional fields of the state existed
    (e.g. ``EnvState.filter``): the saved tree read as nested dicts, mapped onto
    ``abstract`` by field name. A field that is None in ``abstract`` may be absent
    on disk; every array must be there with its shape and dtype, else ``KeyError``
    or ``ValueError``."""
    out = mgr.restore(
        step,
        args=ocp.args.Composite(
            state=ocp.args.StandardRestore(), config=ocp.args.JsonRestore()
        ),
    )
    raw = out["state"]
    paths, treedef = jax.tree_util.tree_flatten_with_path(
        abstract, is_leaf=lambda x: x is None
    )
    leaves = []
    for path, want in paths:
        if want is None:
            leaves.append(None)
            continue
        node = raw
        for k in path:
            name = getattr(k, "name", getattr(k, "key", getattr(k, "idx", None)))
            node = node[name] if isinstance(node, dict) else node[int(name)]
        if node.shape != want.shape or node.dtype != want.dtype:
            raise ValueError(
                f"{jax.tree_util.keystr(path)}: saved {node.shape} {node.dtype}, "
                f"expected {want.shape} {want.dtype}"
            )
        leaves.append(jnp.asarray(node))
    return {"state": jax.tree_util.tree_unflatten(treedef, leaves),
            "config": out["config"]}


def export_policy(path_prefix: str, actor_params, meta: dict) -> None:
    """Write ``<path_prefix>.npz`` (actor weights) and ``<path_prefix>.json`` (meta:
    hidden, layer_norm, obs_scale, task, force_limit, ...)."""
    flat = traverse_util.flatten_dict(jax.device_get(actor_params), sep="/")
    d = os.path.dirname(path_prefix)
    if d:
        os.makedirs(d, exist_ok=True)
    tmp = path_prefix + ".tmp.npz"
    np.savez(tmp, **{k: np.asarray(v) for k, v in flat.items()})
    os.replace(tmp, path_prefix + ".npz")
    with open(path_prefix + ".json.tmp", "w") as f:
        json.dump(meta, f, indent=2, sort_keys=True)
    os.replace(path_prefix + ".json.tmp", path_prefix + ".json")


def load_actor(path_prefix: str):
    """``(actor_params, meta)`` from `export_policy` files; clear errors if absent."""
    for ext in (".npz", ".json"):
        if not os.path.isfile(path_prefix + ext):
            raise FileNotFoundError(f"policy file {path_prefix + ext!r} not found")
    try:
        with np.load(path_prefix + ".npz") as z:
            flat = {k: jnp.asarray(z[k]) for k in z.files}
        with open(path_prefix + ".json") as f:
            meta = json.load(f)
    except Exception as err:
        raise ValueError(f"policy {path_prefix!r} is corrupt: {err}") from err
    return traverse_util.unflatten_dict(flat, sep="/"), meta
