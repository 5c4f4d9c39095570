"""Checkpoints of the whole training state (orbax) and policy export (npz + json).

A checkpoint is orbax's step directory ``directory/<iteration>`` holding the complete
`TrainState` (agent, optimiser states with their rates, the replay buffer, the
environments, the noise state, the key, counters) and a JSON record of the run
(``{"config": TrainConfig.to_dict(), "seeds": [...]}``). Orbax writes into a temporary
directory and renames it when complete, so a process killed mid-save never replaces
the last complete checkpoint. Only orbax's own step directories count (`steps`: a
directory named by an integer that holds orbax's ``_CHECKPOINT_METADATA``); a stray
``checkpoints/999`` is ignored.

Each checkpoint's record also holds the SHA-256 of the state's leaves
(`state_digest`, key ``state_sha256``), verified when it is restored: damaged
array data that orbax still reads is caught as well.

`Checkpointer` saves in the background (orbax's asynchronous save, the same atomic
commit) while the next chunk trains. `restore_latest` restores the newest step that
reads back intact, falling back to older ones, and says which it used and why the
newer ones were skipped.

`export_policy` / `load_actor` save and read an actor alone: the flattened
parameters in ``<name>.npz`` and the architecture in ``<name>.json``.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import threading

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from flax import traverse_util

from jaxpole.files import atomic_write_bytes, atomic_write_text, json_safe

MAX_TO_KEEP = 3
CHECKSUM = "state_sha256"  # the record's key holding `state_digest` of the state


def _to_saveable(ts):
    return ts.replace(key=jax.random.key_data(ts.key))


def _from_saveable(ts):
    return ts.replace(key=jax.random.wrap_key_data(ts.key))


def _manager(directory, create=True, asynchronous=False):
    # retention is ours (`_prune`): orbax's own would count a stray ``999``
    # directory as its newest step, skip every save below it and delete real ones
    opts = ocp.CheckpointManagerOptions(
        max_to_keep=None, create=create, enable_async_checkpointing=asynchronous,
    )
    return ocp.CheckpointManager(
        os.path.abspath(directory), options=opts, item_names=("state", "record")
    )


def steps(directory: str) -> list[int]:
    """The complete orbax step directories under ``directory``, oldest first."""
    if not os.path.isdir(directory):
        return []
    out = []
    for name in os.listdir(directory):
        path = os.path.join(directory, name)
        if (name.isdigit() and os.path.isdir(path)
                and os.path.isfile(os.path.join(path, "_CHECKPOINT_METADATA"))):
            out.append(int(name))
    return sorted(out)


def _prune(directory: str) -> None:
    """Keep the newest `MAX_TO_KEEP` complete steps; nothing else is touched."""
    for s in steps(directory)[:-MAX_TO_KEEP]:
        shutil.rmtree(os.path.join(directory, str(s)))


def state_digest(saveable) -> str:
    """SHA-256 (hex) of a saveable state's leaves: each leaf's dtype, shape and
    bytes, in tree order."""
    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(jax.device_get(saveable)):
        a = np.ascontiguousarray(leaf)
        h.update(f"{a.dtype.str}{a.shape};".encode())
        h.update(a.reshape(-1).view(np.uint8).data if a.size else b"")
    return h.hexdigest()


def _save(mgr, ts, record: dict) -> int:
    step = int(np.max(jax.device_get(ts.iteration)))
    if os.path.isdir(os.path.join(str(mgr.directory), str(step))):
        shutil.rmtree(os.path.join(str(mgr.directory), str(step)))  # stray or stale
    saveable = _to_saveable(ts)
    record = dict(record, **{CHECKSUM: state_digest(saveable)})
    saved = mgr.save(step, force=True, args=ocp.args.Composite(
        state=ocp.args.StandardSave(saveable),
        record=ocp.args.JsonSave(record),
    ))
    if not saved:
        raise RuntimeError(f"orbax did not save step {step} in {mgr.directory}")
    return step


def save_checkpoint(directory: str, ts, record: dict) -> int:
    """Save ``ts`` (possibly batched over seeds) at its iteration with ``record``;
    returns the step once it is complete on disk."""
    with _manager(directory) as mgr:
        step = _save(mgr, ts, record)
        mgr.wait_until_finished()
    _prune(directory)
    return step


# orbax's asynchronous saves share process-wide signals: two in flight at once (two
# runs side by side, `jaxpole.rl.driver.run_side_by_side`) could wait forever on each
# other's (seen once: a 300 s timeout in the side-by-side test). So a process has
# one save in flight at a time: a new one starts after the last one, of any
# Checkpointer, is on disk.
_SAVING = threading.Lock()
_in_flight: list = [None]  # the manager whose save may still be running


class Checkpointer:
    """Checkpoints written in the background while training goes on::

        with Checkpointer(directory) as ckpt:
            for _ in range(chunks):
                ts, m = chunk(ts)
                ckpt.save(ts, record)   # returns at once; the next save waits

    Leaving the block waits for the last save. Saves of several Checkpointers in one
    process (runs side by side, in threads) run one after the other.
    """

    def __init__(self, directory: str):
        self._dir = directory
        self._mgr = _manager(directory, asynchronous=True)

    def save(self, ts, record: dict) -> int:
        with _SAVING, _naming(self._dir):
            if _in_flight[0] is not None:
                _in_flight[0].wait_until_finished()
            self._mgr.wait_until_finished()
            _prune(self._dir)
            step = _save(self._mgr, ts, record)
            _in_flight[0] = self._mgr
        return step

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        with _SAVING:
            try:
                with _naming(self._dir):
                    self._mgr.wait_until_finished()
            finally:
                self._mgr.close()
                if _in_flight[0] is self._mgr:
                    _in_flight[0] = None
        _prune(self._dir)
        return False


class _naming:
    """Re-raise an ``OSError`` without a file name (a full disk, a file-size
    limit: orbax's writers name none) as one naming the checkpoint directory."""

    def __init__(self, directory: str):
        self.directory = directory

    def __enter__(self):
        return self

    def __exit__(self, kind, err, tb):
        if isinstance(err, OSError) and err.filename is None and err.errno:
            raise OSError(err.errno, f"cannot write the checkpoint "
                          f"({err.strerror or err})", self.directory) from err
        return False


def restore(directory: str, step: int, like):
    """``(state, record)`` of checkpoint ``step``, the state shaped like ``like``
    (a `TrainState` or its ``eval_shape``). Raises ``ValueError`` if it does not
    read back as such a state."""
    abstract = jax.eval_shape(_to_saveable, like)
    try:
        with _manager(directory, create=False) as mgr:
            out = mgr.restore(step, args=ocp.args.Composite(
                state=ocp.args.StandardRestore(abstract),
                record=ocp.args.JsonRestore(),
            ))
    except Exception as err:  # orbax raises many kinds; report them uniformly
        raise ValueError(
            f"checkpoint {os.path.join(directory, str(step))!r} is corrupt or does "
            f"not match this training state ({type(err).__name__}: "
            f"{str(err).splitlines()[0][:200] if str(err) else ''})") from err
    record = out["record"]
    if not isinstance(record, dict):
        raise ValueError(f"checkpoint {os.path.join(directory, str(step))!r} is "
                         "corrupt: its record is not a JSON object")
    record = dict(record)
    want = record.pop(CHECKSUM, None)
    if want is not None and state_digest(out["state"]) != want:
        raise ValueError(
            f"checkpoint {os.path.join(directory, str(step))!r} is corrupt: its "
            "data do not match the checksum written with it")
    return _from_saveable(out["state"]), record


def restore_latest(directory: str, like, log=None):
    """``(state, record, step)`` of the newest checkpoint that reads back intact;
    older ones are tried when newer ones fail, and ``log(message)`` hears of each
    skipped step. Raises ``FileNotFoundError`` when there is none at all and
    ``ValueError`` when none is intact."""
    found = steps(directory)
    if not found:
        raise FileNotFoundError(
            f"nothing to resume: {directory!r} holds no complete checkpoint; run "
            "without --resume to start a new run")
    errors = []
    for step in reversed(found):
        try:
            state, record = restore(directory, step, like)
        except ValueError as err:
            errors.append(str(err))
            if log is not None:
                log(f"skipping checkpoint step {step}: {err}")
            continue
        return state, record, step
    raise ValueError(
        f"no intact checkpoint in {directory!r} (tried steps {found[::-1]}); "
        f"start afresh with --overwrite. Last error: {errors[-1]}")


def discard_after(directory: str, step: int) -> list[int]:
    """Delete the step directories newer than ``step`` (damaged ones a resume fell
    back from: the run writes those steps again). Returns the deleted steps."""
    gone = [s for s in steps(directory) if s > step]
    for s in gone:
        shutil.rmtree(os.path.join(directory, str(s)))
    return gone


def export_policy(path_prefix: str, actor_params, meta: dict) -> None:
    """Write ``<path_prefix>.npz`` (actor weights) and ``<path_prefix>.json`` (meta:
    hidden, layer_norm, obs_scale, obs_history, task, force_limit, ...), each
    atomically (written beside, then renamed)."""
    flat = traverse_util.flatten_dict(jax.device_get(actor_params), sep="/")
    npz = io.BytesIO()
    np.savez(npz, **{k: np.asarray(v) for k, v in flat.items()})
    atomic_write_bytes(path_prefix + ".npz", npz.getvalue())
    atomic_write_text(path_prefix + ".json", json.dumps(
        json_safe(meta), indent=2, sort_keys=True, allow_nan=False))


def load_actor(path_prefix: str):
    """``(actor_params, meta)`` from `export_policy` files; clear errors if absent
    or unreadable (`jaxpole.rl.policy.load_actor_checked` also checks the meta
    against the weights)."""
    for ext in (".npz", ".json"):
        if not os.path.isfile(path_prefix + ext):
            raise FileNotFoundError(f"policy file {path_prefix + ext!r} not found")
    try:
        with np.load(path_prefix + ".npz") as z:
            flat = {k: jnp.asarray(z[k]) for k in z.files}
    except Exception as err:  # noqa: BLE001 - zip, pickle and array errors alike
        raise ValueError(f"policy {path_prefix + '.npz'!r} is corrupt: "
                         f"{type(err).__name__}: {err}") from err
    try:
        with open(path_prefix + ".json") as f:
            meta = json.load(f)
    except json.JSONDecodeError as err:
        raise ValueError(f"policy {path_prefix + '.json'!r} is corrupt: invalid "
                         f"JSON: {err.msg} at line {err.lineno} column "
                         f"{err.colno}") from err
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"policy {path_prefix + '.json'!r} cannot be read: "
                         f"{err}") from err
    if not isinstance(meta, dict):
        raise ValueError(f"policy {path_prefix + '.json'!r} must hold a JSON object")
    return traverse_util.unflatten_dict(flat, sep="/"), meta
