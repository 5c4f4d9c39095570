"""The host driver of a training run: chunks, checkpoints, progress, curves, export.

    ts, rows = run_training(config, [0], "runs/su0")                  # a new run
    ts, rows = run_training(config, [0], "runs/su0", resume=True)     # continue it

`run_training` checks everything before it writes or deletes anything and before
it compiles: the seeds, the options, the `Validation`, that ``out_dir`` is (or can
be created as) a writable directory, ``out_dir/checkpoints`` is not a file and
``out_dir`` holds no other run and is not in use by one, on ``resume`` the run's
``config.json`` and ``curves.csv`` (`read_curves`: errors name the file and line),
and that the training state fits in memory (`check_training_memory`). Then it
takes the folder (`OutDirLock`, for the run's life), deletes the old run with
``overwrite``, restores and verifies the checkpoint with ``resume``, prints
``compiling ...``, and runs
`jaxpole.rl.train.make_train`'s ``chunk`` (compiled once) chunk by chunk. Several
seeds are separate runs of that one program, side by side in a thread per CPU core
(each seed's bits are those of its run alone; on 2 cores two seeds train in about
the time of one, where vmapping them into one program costs 1.7x one seed,
``benchmarks/bench_train.py --seeds-side-by-side``). After each chunk it checks the
losses, saves a checkpoint in the background (`jaxpole.rl.checkpoint.Checkpointer`),
appends a row per seed to ``curves.csv`` and prints a progress line with the time
left; a non-finite loss stops the run with a one-line ``FloatingPointError``
(the iteration, the loss, what to change; the chunk is not saved). At the end
it writes ``curves.png`` (Fig. 10: return and success per episode, with the greedy
validation where there is one) and exports each seed's **last** actor to
``policy_seed<k>/<task>.npz/.json``. ``config.json`` records the run (config,
seeds, command, where it resumed). Every file is written atomically
(`jaxpole.files`).

A directory that holds any run (``config.json``, ``curves.csv``, a policy or a
checkpoint) is refused unless ``resume`` (the same seeds and configuration; only
``iterations`` may grow, to at least the iterations done; an ``actor_cooldown``
then covers its fraction of the new length) or ``overwrite`` (the old run's files
are deleted first). ``resume`` restores the newest intact checkpoint
(older ones when the newest is damaged, saying which) and continues exactly:
same seed, same bits as an uninterrupted run on the same machine and device count.

Optional ``validation=Validation(plants, sensing, keep_best)``: after every chunk the
greedy actor is scored (`jaxpole.rl.validation`) into the curves (column
``validation_success``; ``validation_s``: the seconds of ``wall_s`` spent scoring,
so ``wall_s - validation_s`` is the training's own time; both count from the
run's first chunk); with ``keep_best``
the best-scored actor is exported beside the last as ``<task>_best`` (a tie keeps
the later actor). The shipped recipe does not need it.

`run_training` is `TrainingRun` stepped to its end. `run_side_by_side` steps several
runs in lockstep, a thread each (on a CPU each run's program keeps about one core
busy, so two runs on two cores take about the time of one), with a hook between
steps where one run's weights can be passed to another: `jaxpole.rl.pair.train_pair`
hands the balancer that is still training over to the swing-up run this way.

Compilation: the command line switches on JAX's persistent compilation cache
(`jaxpole.cache`; the library never does), so a second run of the same shapes
loads its programs instead of compiling them; the env params (plant and start
ranges, a hand-over balancer's weights) are data in the `TrainState`, so a swing-up
run behind another balancer of the same architecture loads them too.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import shutil
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor

import jax
import numpy as np

try:
    import fcntl
except ImportError:  # not POSIX
    fcntl = None

from jaxpole.cache import (  # noqa: F401 (re-export)
    cache_dir,
    compile_once,
    enable_compilation_cache,
)
from jaxpole.files import (
    atomic_open,
    atomic_write_bytes,
    nearest_existing,
    write_json,
)
from jaxpole.rl import checkpoint as ck
from jaxpole.rl.agent import hyper_of
from jaxpole.rl.config import TrainConfig
from jaxpole.rl.train import (
    average_start,
    check_finite,
    exported_actor,
    summarize_chunk,
)

MAX_SEED = 2**32 - 1
RUN_FILES = ("config.json", "curves.csv", "curves.png")
LOCK_FILE = ".lock"


@dataclasses.dataclass(frozen=True)
class Validation:
    """Greedy validation after every chunk (`jaxpole.rl.validation`) that ends at
    or after iteration ``start``: ``plants`` Table-3 plants, ``sensing`` ``"none"``,
    ``"lab"`` or ``"paper_ekf"``; ``keep_best`` also exports the best-scored actor
    as ``<task>_best``. (The previous recipe's keep-best: ``chunk_iterations=100``,
    ``Validation(512, "paper_ekf", True, start=13000)``.)"""

    plants: int = 256
    sensing: str = "none"
    keep_best: bool = False
    start: int = 0

    def __post_init__(self):
        from jaxpole.rl.validation import VALIDATION_SENSING

        def is_int(v):
            return isinstance(v, int | np.integer) and not isinstance(v, bool)

        if not is_int(self.plants) or self.plants < 1:
            raise ValueError(f"--validate {self.plants!r} is invalid: the validation "
                             "plants must be an int >= 1 (0 or absent: none)")
        if self.sensing not in VALIDATION_SENSING:
            raise ValueError(f"--validation-sensing {self.sensing!r} is invalid: "
                             f"must be one of {VALIDATION_SENSING}")
        if not isinstance(self.keep_best, bool):
            raise ValueError(f"Validation.keep_best = {self.keep_best!r} is invalid: "
                             "must be true or false")
        if not is_int(self.start) or self.start < 0:
            raise ValueError(f"--validate-from {self.start!r} is invalid: must be an "
                             "iteration >= 0")


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def check_seeds(seeds) -> list[int]:
    seeds = list(seeds)
    if not seeds:
        raise ValueError("seeds: give at least one seed")
    for s in seeds:
        if not isinstance(s, int | np.integer) or isinstance(s, bool) or not (
                0 <= s <= MAX_SEED):
            raise ValueError(f"seed {s!r} is invalid: must be an int in [0, "
                             f"{MAX_SEED}]")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds {seeds} repeat a seed")
    return [int(s) for s in seeds]


def _run_contents(out_dir: str) -> list[str]:
    """What in ``out_dir`` belongs to a run (relative names)."""
    found = [f for f in RUN_FILES if os.path.exists(os.path.join(out_dir, f))]
    if os.path.isdir(out_dir):
        found += sorted(f for f in os.listdir(out_dir) if f.startswith("policy_seed"))
    if ck.steps(os.path.join(out_dir, "checkpoints")):
        found.append("checkpoints")
    return found


def prepare_out_dir(out_dir: str, *, resume: bool, overwrite: bool,
                    owned: bool = False) -> list[str]:
    """Check ``out_dir`` before any work (module docstring); creates, writes and
    deletes nothing (a probe file in the nearest existing folder tests that it is
    writable). Returns the run's files it holds (what ``overwrite`` replaces).
    Raises ``ValueError`` with what to do instead; also when another run owns the
    folder (`OutDirLock`), unless ``owned`` (this run holds that lock)."""
    if resume and overwrite:
        raise ValueError("--resume and --overwrite exclude each other")
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise ValueError(f"--out {out_dir!r} is a file, not a directory")
    ckpt = os.path.join(out_dir, "checkpoints")
    if not owned:
        _check_not_in_use(out_dir)
    if resume and not os.path.isdir(out_dir):
        raise ValueError(f"nothing to resume: --out {out_dir!r} does not exist; run "
                         "without --resume to start a new run")
    where = nearest_existing(out_dir)
    try:
        if not os.path.isdir(where):
            raise NotADirectoryError(20, "Not a directory", where)
        fd, probe = tempfile.mkstemp(prefix=".jaxpole-probe-", dir=where)
        os.close(fd)
        os.remove(probe)
    except OSError as err:
        raise ValueError(f"--out {out_dir!r} is not a writable directory: "
                         f"{err.strerror or err}") from None
    if os.path.exists(ckpt) and not os.path.isdir(ckpt):
        raise ValueError(f"{ckpt!r} is a file; the checkpoints need a directory "
                         "there: move it or choose another --out")
    held = _run_contents(out_dir)
    if resume:
        if not ck.steps(ckpt):
            raise ValueError(f"nothing to resume: {ckpt!r} holds no complete "
                             "checkpoint; run without --resume to start a new run")
        return held
    if held and not overwrite:
        raise ValueError(
            f"--out {out_dir!r} already holds a run ({', '.join(held)}); pass "
            "--resume to continue it, --overwrite to replace it, or choose another "
            "--out")
    return held


def _delete(out_dir: str, names) -> None:
    for name in names:
        path = os.path.join(out_dir, name)
        if os.path.isdir(path):
            shutil.rmtree(path)
        elif os.path.exists(path):
            os.remove(path)


def _in_use_error(out_dir: str, fd: int) -> ValueError:
    owner = os.pread(fd, 64, 0).decode(errors="replace").strip()
    return ValueError(
        f"--out {out_dir!r} is in use by another run (pid {owner or 'unknown'}, "
        f"{os.path.join(out_dir, LOCK_FILE)!r}); wait for it to end or choose "
        "another --out")


def _check_not_in_use(out_dir: str) -> None:
    """Raise the `OutDirLock` error when another run owns ``out_dir`` now (a probe:
    the lock is taken and given up at once; nothing is created)."""
    path = os.path.join(out_dir, LOCK_FILE)
    if fcntl is None or not os.path.isfile(path):
        return
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return  # unreadable: the lock itself will say
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        raise _in_use_error(out_dir, fd) from None
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


class OutDirLock:
    """Ownership of an output folder for a run's life: an exclusive ``flock`` on
    ``out_dir/.lock`` (created with the folder), which holds the owner's pid. A
    second run (another process, or another `TrainingRun` in this one) is refused
    with a ``ValueError`` naming the folder and the owner's pid. The kernel drops
    the lock when the owner exits, however it ends (kill -9 included)."""

    def __init__(self, out_dir: str):
        self.out_dir = out_dir
        os.makedirs(out_dir, exist_ok=True)
        path = os.path.join(out_dir, LOCK_FILE)
        self._fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        if fcntl is None:  # no flock on this platform: no ownership check
            return
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            err = _in_use_error(out_dir, self._fd)
            os.close(self._fd)
            self._fd = None
            raise err from None
        # the pid is written in place: replacing the file would drop the lock
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, f"{os.getpid()}\n".encode(), 0)

    def release(self) -> None:
        """Give the folder up (idempotent)."""
        if self._fd is not None:
            fd, self._fd = self._fd, None
            if fcntl is not None:
                fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)


def _check_resumable(record: dict, config: TrainConfig, seeds: list[int],
                     done: int, where: str) -> None:
    """The saved run must be this one: same seeds, same config but
    ``iterations``, which must be >= the iterations done."""
    if record.get("seeds") != seeds:
        raise ValueError(f"{where} was written by seeds {record.get('seeds')}, not "
                         f"{seeds}: resume with the same seeds or choose another --out")
    saved = dict(record.get("config", {}))
    now = config.to_dict()
    diff = sorted(k for k in set(saved) | set(now)
                  if k != "iterations" and saved.get(k) != now.get(k))
    if diff:
        raise ValueError(
            f"{where} was written with another configuration (fields {diff} "
            "differ); resume with the same config (only iterations may grow) or "
            "choose another --out")
    if config.iterations < done:
        raise ValueError(
            f"{where} has done {done} iterations; iterations = {config.iterations} "
            f"would end the run before that: --set iterations=N with N >= {done}")


def _precheck_resume(out_dir, config, seeds) -> list[dict]:
    """Before compiling: the run recorded in ``config.json`` and the newest
    checkpoint's iteration agree with this one, and ``curves.csv`` reads back
    (`read_curves`). Returns the curves' rows."""
    log_path = os.path.join(out_dir, "config.json")
    latest = ck.steps(os.path.join(out_dir, "checkpoints"))[-1]
    if os.path.isfile(log_path):
        try:
            with open(log_path) as f:
                record = json.load(f)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ValueError(f"{log_path!r} is unreadable ({err}); resume is not "
                             "safe: pass --overwrite to start afresh") from None
        if not isinstance(record, dict):
            raise ValueError(f"{log_path!r} does not hold a run's record (a JSON "
                             "object); resume is not safe: pass --overwrite to "
                             "start afresh")
        _check_resumable(record, config, seeds, 0, f"the run in {out_dir!r}")
    if config.iterations < latest:
        _check_resumable({"seeds": seeds, "config": config.to_dict()}, config,
                         seeds, latest, f"the run in {out_dir!r}")
    curves = os.path.join(out_dir, "curves.csv")
    return read_curves(curves) if os.path.isfile(curves) else []


CURVE_KEYS = ("seed", "iteration")


def read_curves(path: str) -> list[dict]:
    """The rows of a run's ``curves.csv`` (strings, as written), checked: a header
    with ``seed`` and ``iteration``, every row as long as the header, every value a
    number or empty. Raises ``ValueError`` naming the file and the line."""
    try:
        with open(path, newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None or not set(CURVE_KEYS) <= set(header):
                raise ValueError(
                    f"{path!r} line 1: not a run's curves (the header must name "
                    f"{list(CURVE_KEYS)}, got {header})")
            rows = []
            for values in reader:
                where = f"{path!r} line {reader.line_num}"
                if len(values) != len(header):
                    raise ValueError(f"{where}: {len(values)} values for the "
                                     f"{len(header)} columns of the header")
                row = dict(zip(header, values, strict=True))
                for k, v in row.items():
                    try:  # the run's own columns: a number, or empty
                        x = float(v) if v != "" or k in CURVE_KEYS else 0.0
                        ok = k not in CURVE_KEYS or math.isfinite(x)
                    except ValueError:
                        ok = False
                    if not ok:
                        raise ValueError(f"{where}: {k} = {v!r} is not a number")
                rows.append(row)
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise ValueError(f"{path!r} cannot be read ({err}); resume is not safe: "
                         "pass --overwrite to start afresh") from None
    except ValueError as err:
        raise ValueError(f"{err}; resume is not safe: pass --overwrite to start "
                         "afresh") from None
    return rows


def check_training_memory(trainer, n_seeds: int, *, limit: int | None = None) -> int:
    """Raise ``ValueError`` when the training
    state of ``n_seeds`` seeds (`jaxpole.rl.train.state_bytes`, the replay buffer
    most of it) does not fit: on the host, twice the states (a chunk's input and
    output) on a CPU and once (the checkpoints' host copy) on an accelerator, whose
    own memory must then hold twice the states. ``limit`` replaces the memory
    available (bytes). Returns the bytes needed on the host."""
    from jaxpole.memory import available_memory, format_bytes
    from jaxpole.rl.train import state_bytes

    total, per_entry = state_bytes(trainer)
    config = trainer.config
    checks = [(2 if jax.default_backend() == "cpu" else 1,
               available_memory() if limit is None else limit)]
    if jax.default_backend() != "cpu" and limit is None:
        stats = getattr(jax.devices()[0], "memory_stats", lambda: None)() or {}
        if stats.get("bytes_limit"):
            checks.append((2, int(stats["bytes_limit"])))
    for copies, room in checks:
        need = copies * n_seeds * total
        fixed = copies * n_seeds * (total - per_entry * config.buffer_size)
        per_unit = copies * n_seeds * per_entry
        if need > room:
            fits = max((room - fixed) // max(per_unit, 1), 0)
            raise ValueError(
                f"TrainConfig.buffer_size = {config.buffer_size} with {n_seeds} "
                f"seed(s) needs about {format_bytes(need)} of memory for the "
                f"training state (estimate: {format_bytes(per_entry)} a "
                f"transition), more than the {format_bytes(room)} available; "
                f"allowed: buffer_size <= {fits} here (or fewer seeds)")
    return checks[0][0] * n_seeds * total


def _schedule_to(ts, config: TrainConfig):
    """``ts`` with its cool-down over the last ``config.actor_cooldown`` of
    ``config.iterations``, and its weight average over the last
    ``config.actor_average`` (a resumed run may have grown; the saved state holds
    the old length). An average whose window now lies ahead starts afresh."""
    jnp = jax.numpy
    new = hyper_of(config)
    at = lambda old, v: jnp.broadcast_to(v, jnp.shape(old))  # noqa: E731
    ts = ts.replace(hyper=ts.hyper.replace(
        cooldown_start=at(ts.hyper.cooldown_start, new.cooldown_start),
        cooldown_end=at(ts.hyper.cooldown_end, new.cooldown_end)))
    avg = getattr(ts, "average", None)
    if avg is None:
        return ts
    start = at(avg.start, average_start(config.iterations, config.actor_average))
    ahead = ts.iteration.astype(jnp.float32) < start
    return ts.replace(average=avg.replace(
        start=start, count=jnp.where(ahead, 0.0, avg.count).astype(avg.count.dtype)))


def _progress_line(config, iteration, summary, steps_per_s, wall_s,
                   left_s=None) -> str:
    """One progress line for the first seed's chunk summary; ``left_s`` the
    estimated seconds to the end of the run."""
    v = summary.get("validation_success", float("nan"))
    greedy = f"greedy {v:.2f} " if np.isfinite(v) else ""
    return (
        f"[{config.task}] iter {iteration}/{config.iterations} "
        f"episodes {summary['episodes']:.0f} return {summary['mean_return']:.1f} "
        f"success {summary['success_rate']:.2f} crash {summary['crash_rate']:.2f} "
        f"{greedy}eps {summary['epsilon']:.3f} steps/s {steps_per_s:,.0f} "
        f"({wall_s:.0f} s" + ("" if left_s is None else f", ~{left_s:.0f} s left")
        + ")"
    )


def policy_meta(config: TrainConfig, seed: int, command=None, *,
                force_limit: float, period: float, balancer=None) -> dict:
    """What `jaxpole.rl.policy.load_actor_checked` needs to run an exported actor
    (``force_limit`` [N] and ``period`` [s]: those of the environment it trained
    in), and the run that produced it (``balancer``: where its hand-over balancer
    came from, as the run's ``config.json`` records it)."""
    from jaxpole.rl.networks import DEFAULT_OBS_SCALE

    meta = dict(
        task=config.task, hidden=list(config.hidden), layer_norm=config.layer_norm,
        obs_scale=list(DEFAULT_OBS_SCALE), obs_history=config.env.obs_history,
        force_limit=float(force_limit), period=float(period), seed=seed,
        command=command, config=config.to_dict(),
    )
    if balancer is not None:
        meta["balancer"] = balancer
    return meta


def _balancers(balancer, n: int) -> list:
    """``balancer`` (None, a `jaxpole.rl.envs.Balancer`, or one per seed) as one
    per seed ([] for none); the seeds' must share an architecture (one program)."""
    from jaxpole.rl.envs import Balancer

    if balancer is None:
        return []
    out = [balancer] * n if isinstance(balancer, Balancer) else list(balancer)
    if len(out) != n or not all(isinstance(b, Balancer) for b in out):
        raise ValueError(f"balancer must be None, a Balancer or one Balancer per "
                         f"seed ({n}), got {balancer!r:.80}")
    if any(b.apply != out[0].apply for b in out):
        raise ValueError("balancer: the seeds' balancers must share one "
                         "architecture (apply), their weights may differ")
    return out


class TrainingRun:
    """One run of `run_training`, a chunk at a time, for drivers that interleave
    runs (`run_side_by_side`, `jaxpole.rl.pair.train_pair`)::

        with TrainingRun(config, [0], "runs/su0") as run:   # checks, compiles
            while not run.done:
                run.step()                                 # one chunk, recorded
            ts, rows = run.finish()                        # exports, plots

    The constructor does everything `run_training` does before its first chunk
    (and raises what it raises). ``balancer`` (a swing-up run's hand-over: a
    `jaxpole.rl.envs.Balancer`, or one per seed, all of one architecture: one
    compiled program) goes into each seed's env params; ``balancer_source`` (JSON)
    says where it came from, recorded in ``config.json`` and the exported
    policies' metadata. `set_balancer` hands over to other weights between steps.
    """

    def __init__(self, config: TrainConfig, seeds, out_dir: str, *,
                 resume: bool = False, overwrite: bool = False,
                 checkpoint_every: int = 1, progress: bool = True,
                 command: str | None = None, validation: Validation | None = None,
                 log=_stderr, balancer=None, balancer_source=None,
                 resume_step: int | None = None):
        from jaxpole.rl.envs import env_force_limit
        from jaxpole.rl.train import make_train

        # 1. every check, before anything is written or deleted
        if not isinstance(config, TrainConfig):
            raise TypeError(
                f"config must be a TrainConfig, got {type(config).__name__}")
        seeds = check_seeds(seeds)
        balancers = _balancers(balancer, len(seeds))
        if (not isinstance(checkpoint_every, int) or isinstance(checkpoint_every, bool)
                or checkpoint_every < 0):
            raise ValueError(f"--checkpoint-every = {checkpoint_every!r} is invalid: "
                             "must be an int >= 0 (0: only at the end)")
        if validation is not None and not isinstance(validation, Validation):
            raise TypeError(f"validation must be a Validation or None, got "
                            f"{type(validation).__name__}")
        if resume_step is not None and not resume:
            raise ValueError("resume_step needs resume=True")
        held = prepare_out_dir(out_dir, resume=resume, overwrite=overwrite)
        rows = _precheck_resume(out_dir, config, seeds) if resume else []
        self.config, self.seeds, self.out_dir = config, seeds, out_dir
        self.checkpoint_every, self.progress, self.command = (
            checkpoint_every, progress, command)
        self.validation, self.log = validation, log
        trainer = make_train(config, balancer=balancers[0] if balancers else None)
        # what shapes the run's programs besides their arguments (compile_once)
        self._program_key = (config.static_key(),
                             balancers[0].apply if balancers else None)
        self._env_params = [trainer.env_params.replace(weights=b.weights)
                            for b in balancers] or [trainer.env_params] * len(seeds)
        self._env_info = dict(
            force_limit=env_force_limit(trainer.env_params), period=trainer.env.dt,
            balancer=None if not balancers else dict(
                balancers[0].describe(), source=balancer_source))
        score = None
        if validation is not None:
            from jaxpole.rl.validation import make_validation

            score = make_validation(config, validation.plants, validation.sensing,
                                    balancer=balancers[0] if balancers else None)
        check_training_memory(trainer, len(seeds))
        # 2. the folder is this run's (a lock for its life), then it is written
        self._lock = OutDirLock(out_dir)
        self._saver = None
        try:
            self._open(trainer, score, resume, overwrite, held, rows, resume_step)
        except BaseException:
            self.close()
            raise

    def _open(self, trainer, score, resume, overwrite, held, rows, resume_step):
        config, seeds, out_dir, log = self.config, self.seeds, self.out_dir, self.log
        # under the lock: what another run may have written since the check
        held = prepare_out_dir(out_dir, resume=resume, overwrite=overwrite,
                               owned=True)
        if overwrite:
            _delete(out_dir, held)
        keys = [jax.random.key(s) for s in seeds]
        self._ckpt_dir = os.path.join(out_dir, "checkpoints")
        self._curves = os.path.join(out_dir, "curves.csv")
        resumed_from = None
        if resume:  # restored (and verified) before compiling
            like = jax.eval_shape(lambda: _packed(
                [trainer.init(k, None, trainer.env_params) for k in keys]))
            if resume_step is None:
                ts, saved, step = ck.restore_latest(self._ckpt_dir, like, log)
            else:
                ts, saved = ck.restore(self._ckpt_dir, resume_step, like)
                step = resume_step
            _check_resumable(saved, config, seeds, step, f"checkpoint step {step}")
            ck.discard_after(self._ckpt_dir, step)
            states = [_schedule_to(s, config) for s in _unpacked(ts, len(seeds))]
            resumed_from = step
            rows = [r for r in rows if int(float(r["iteration"])) <= step]
        else:
            # one program per shape (compile_once): runs of one config share it
            hyper = hyper_of(config)
            init = compile_once(trainer.init, keys[0], hyper, self._env_params[0],
                                key=("init", self._program_key))
            states = [init(k, hyper, p)
                      for k, p in zip(keys, self._env_params, strict=True)]
        if self.progress:
            log(f"[{config.task}] compiling ... (one program per shape; cached in "
                f"{jax.config.jax_compilation_cache_dir or 'memory'})")
        t_compile = time.perf_counter()
        # the env params (a hand-over balancer's weights included) are an argument,
        # not constants: runs behind other balancers of one architecture share the
        # programs
        self._chunk = compile_once(trainer.chunk, states[0],
                                   key=("chunk", self._program_key))
        self._score = None if score is None else jax.jit(score)
        compile_s = self.compile_s = time.perf_counter() - t_compile
        if self.progress:
            log(f"[{config.task}] compiled in {compile_s:.1f} s")
        if resume:
            log(f"[{config.task}] resumed from checkpoint step {resumed_from}")
        self._record = dict(config=config.to_dict(), seeds=seeds,
                            balancer=self._env_info["balancer"])
        write_json(os.path.join(out_dir, "config.json"), dict(
            self._record, command=self.command, resumed_from=resumed_from,
            jax_version=jax.__version__, devices=str(jax.devices()),
            compile_s=round(compile_s, 2)))
        self.states, self.rows = states, rows
        done = max(int(jax.device_get(s.iteration)) for s in states)
        self._first_chunk = self._next_chunk = done // config.chunk_iterations
        self._last_saved = resumed_from
        self._best = [None] * len(seeds)  # (score, iteration, actor) per seed
        # wall_s and validation_s count training time (from the first step),
        # continued across a resume
        before = rows[-1] if rows else {}
        self._wall_before = float(before.get("wall_s") or 0.0)
        self._score_s = float(before.get("validation_s") or 0.0)
        self._t_loop = None
        # one program per seed, run side by side: on a CPU each run uses about one
        # core and vmapping seeds into one program does not spread them over more
        self._workers = ThreadPoolExecutor(
            max_workers=min(len(seeds), os.cpu_count() or 1))
        self._saver = ck.Checkpointer(self._ckpt_dir)

    @property
    def done(self) -> bool:
        return self._next_chunk >= self.config.num_chunks

    def set_balancer(self, weights) -> None:
        """Hand over to the balancer ``weights`` (of the run's balancer's
        architecture) from the next step on, in every seed (between steps, e.g.
        `run_side_by_side`'s ``before_step``)."""
        if self._env_info["balancer"] is None:
            raise ValueError(f"the run in {self.out_dir!r} has no balancer")
        self.states = [s.replace(env_params=s.env_params.replace(weights=weights))
                       for s in self.states]

    def step(self) -> None:
        """Train the next chunk of every seed and record it: the finiteness check,
        the validation, a row per seed in ``curves.csv``, a progress line and (every
        ``checkpoint_every`` chunks, and at the last) a checkpoint."""
        config, validation = self.config, self.validation
        if self.done:
            raise RuntimeError(f"the run in {self.out_dir!r} has done its "
                               f"{config.iterations} iterations")
        if self._t_loop is None:
            self._t_loop = time.perf_counter()
        t0 = self._t_loop - self._wall_before
        out = list(self._workers.map(
            lambda s: jax.block_until_ready(self._chunk(s)), self.states))
        self._check_finite([o[0] for o in out], [o[1] for o in out])
        self.states = [o[0] for o in out]
        wall, scored = time.perf_counter() - t0, self._score_s  # up to this chunk
        c = self._next_chunk
        it = (c + 1) * config.chunk_iterations
        summaries = [summarize_chunk(o[1]) for o in out]
        if self._score is not None and it >= validation.start:
            t_score = time.perf_counter()
            scores = list(self._workers.map(
                lambda s: float(self._score(exported_actor(s), s.env_params)),
                self.states))
            self._score_s += time.perf_counter() - t_score
            for i, sc in enumerate(scores):
                summaries[i]["validation_success"] = sc
                best = self._best[i]
                if validation.keep_best and (best is None or sc >= best[0]):
                    self._best[i] = (sc, it,
                                     jax.device_get(exported_actor(self.states[i])))
        for s, summ in zip(self.seeds, summaries, strict=True):
            self.rows.append(dict(seed=s, iteration=it, env_steps=it * config.num_envs,
                                  wall_s=round(wall, 3), validation_s=round(scored, 3),
                                  **summ))
        if self.progress:
            ran = it - self._first_chunk * config.chunk_iterations
            this = time.perf_counter() - self._t_loop  # this session's share
            sps = ran * config.num_envs * len(self.seeds) / max(this, 1e-9)
            left = this / ran * (config.iterations - it)
            self.log(_progress_line(config, it, summaries[0], sps, wall, left))
        self._next_chunk = c + 1
        every = self.checkpoint_every
        if (every and (c + 1) % every == 0) or self.done:
            self._last_saved = self._saver.save(_packed(self.states), self._record)
        _write_curves(self._curves, self.rows)

    def _check_finite(self, states, metrics) -> None:
        """Raise ``FloatingPointError`` (one line: the seed, the iteration, the
        loss, what is kept and what to change) when a seed's loss was not finite in
        the chunk just trained; its states are then not kept."""
        config = self.config
        for seed, ts, m in zip(self.seeds, states, metrics, strict=True):
            try:
                check_finite(ts)
            except FloatingPointError:
                pass
            else:
                continue
            it = int(jax.device_get(ts.nonfinite_iteration))
            at = it - self._next_chunk * config.chunk_iterations
            losses = {k: float(np.asarray(jax.device_get(m[k]))[at])
                      for k in ("critic_loss", "actor_loss")
                      if 0 <= at < np.shape(m[k])[0]}
            said = ", ".join(f"{k.replace('_', ' ')} {v:g}" for k, v in
                             losses.items())
            kept = ("no checkpoint was written yet" if self._last_saved is None
                    else f"the checkpoints up to step {self._last_saved} are kept")
            raise FloatingPointError(
                f"[{config.task}] training diverged at iteration {it} (seed {seed}): "
                f"a non-finite loss ({said or 'not finite'}); {kept} in "
                f"{self._ckpt_dir!r}. Lower the learning rates (actor_lr = "
                f"{config.actor_lr:g}, critic_lr = {config.critic_lr:g}) or check "
                "the config (gamma, tau, target_noise, the environment), then "
                "start afresh with --overwrite")

    def finish(self):
        """Export each seed's actor (`exported_actor`; and the best-validated one, with
        ``keep_best``) and plot the curves; returns ``(train_state, rows)`` as
        `run_training`."""
        self._stop()
        config, validation = self.config, self.validation
        for i, s in enumerate(self.seeds):
            prefix = os.path.join(self.out_dir, f"policy_seed{s}", config.task)
            meta = policy_meta(config, s, self.command, **self._env_info)
            export_meta = dict(meta, iteration=int(config.iterations))
            ck.export_policy(prefix, exported_actor(self.states[i]), export_meta)
            if self._best[i] is not None:
                sc, it, actor = self._best[i]
                ck.export_policy(prefix + "_best", actor, dict(
                    export_meta, iteration=it, selected=dict(
                        validation_success=sc, validation_plants=validation.plants,
                        validation_sensing=validation.sensing)))
        _plot_curves(os.path.join(self.out_dir, "curves.png"), self.rows, config.task)
        self.close()
        return _packed(self.states), self.rows

    def _stop(self) -> None:
        """Wait for the last checkpoint and stop the workers (idempotent)."""
        if self._saver is not None:
            saver, self._saver = self._saver, None
            try:
                saver.__exit__(None, None, None)
            finally:
                self._workers.shutdown()

    def close(self) -> None:
        """Wait for the last checkpoint, stop the workers and give the output
        folder up (`OutDirLock`; idempotent)."""
        try:
            self._stop()
        finally:
            self._lock.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def run_training(config: TrainConfig, seeds, out_dir: str, *, resume: bool = False,
                 overwrite: bool = False, checkpoint_every: int = 1,
                 progress: bool = True, command: str | None = None,
                 validation: Validation | None = None, log=_stderr,
                 balancer=None, balancer_source=None):
    """Train ``seeds`` (side by side when more than one) into ``out_dir``; see the
    module docstring and `TrainingRun` (``balancer``, ``balancer_source``).
    Returns ``(train_state, rows)``: the `TrainState` (for several seeds, theirs
    stacked along a leading axis in the order given, as a checkpoint holds them)
    and the curves, one dict per seed and chunk. Raises ``ValueError`` on bad input
    (before compiling) and ``FloatingPointError`` at a non-finite loss."""
    with TrainingRun(config, seeds, out_dir, resume=resume, overwrite=overwrite,
                     checkpoint_every=checkpoint_every, progress=progress,
                     command=command, validation=validation, log=log,
                     balancer=balancer, balancer_source=balancer_source) as run:
        while not run.done:
            run.step()
        return run.finish()


def run_side_by_side(runs: list[TrainingRun], *, lags=None, before_step=None,
                     start: int = 0, max_steps: int | None = None) -> int:
    """Step several `TrainingRun` s to their ends side by side, a thread each (on a
    CPU each run's program keeps about one core busy). Step ``t`` trains chunk
    ``t - lags[i]`` of run ``i`` where that is in range (``lags`` default all 0);
    ``before_step(t)`` is called first, on this thread, when no run is
    training: the place to pass one run's weights to another. Deterministic: what
    each run sees depends on ``t`` alone, not on which thread finishes first.

    ``start``: the first step (resumed runs: the step at which each run ``i`` has
    done ``start - lags[i]`` chunks); ``max_steps``: stop after that many steps
    (a run interrupted there, e.g. to test a resume). Returns the next step."""
    lags = [0] * len(runs) if lags is None else list(lags)
    if len(lags) != len(runs) or any(
            not isinstance(g, int) or isinstance(g, bool) or g < 0 for g in lags):
        raise ValueError(f"lags = {lags!r} is invalid: one int >= 0 per run")
    t = start
    with ThreadPoolExecutor(max_workers=len(runs)) as pool:
        while not all(r.done for r in runs):
            if max_steps is not None and t - start >= max_steps:
                break
            if before_step is not None:
                before_step(t)
            jobs = [pool.submit(r.step) for r, g in zip(runs, lags, strict=True)
                    if g <= t and not r.done]
            for job in jobs:
                job.result()
            t += 1
    return t


def _packed(states: list):
    """What a checkpoint holds and `run_training` returns: the one seed's
    `TrainState`, or the seeds' states stacked along a leading axis (in the order
    given; the layout of a vmapped run)."""
    if len(states) == 1:
        return states[0]
    return jax.tree_util.tree_map(lambda *xs: jax.numpy.stack(xs), *states)


def _unpacked(ts, n: int) -> list:
    """The inverse of `_packed` for ``n`` seeds."""
    if n == 1:
        return [ts]
    return [jax.tree_util.tree_map(lambda x, i=i: x[i], ts) for i in range(n)]


def _write_curves(path, rows):
    if not rows:
        return
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with atomic_open(path) as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)


def _plot_curves(path, rows, task):
    from jaxpole.rl.envs import EPISODE_STEPS

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # plotting is optional
        return
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    for seed in sorted({int(r["seed"]) for r in rows}):
        rs = [r for r in rows if int(r["seed"]) == seed]
        x = [float(r["env_steps"]) / EPISODE_STEPS for r in rs]
        ax[0].plot(x, [float(r["mean_return"]) for r in rs], label=f"seed {seed}")
        line = ax[1].plot(x, [float(r["success_rate"]) for r in rs])[0]
        val = [(xi, float(r["validation_success"])) for xi, r in zip(x, rs, strict=True)
               if r.get("validation_success") not in (None, "")]
        if val:
            ax[1].plot(*zip(*val, strict=True), ls="--", color=line.get_color())
    ax[0].set(xlabel=f"episodes (env steps / {EPISODE_STEPS})",
              ylabel="mean total reward per episode", title=f"{task} (cf. Fig. 10)")
    ax[1].set(xlabel=f"episodes (env steps / {EPISODE_STEPS})",
              ylabel="success rate (dashed: greedy validation)", ylim=(-0.02, 1.02))
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=120)
    plt.close(fig)
    atomic_write_bytes(path, png.getvalue())
