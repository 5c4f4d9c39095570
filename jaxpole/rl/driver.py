"""The host driver of a training run: chunks, checkpoints, progress, curves, export.

    ts, rows = run_training(config, [0], "runs/su0")                  # a new run
    ts, rows = run_training(config, [0], "runs/su0", resume=True)     # continue it

`run_training` checks everything it can before compiling (the seeds, that ``out_dir``
is a writable directory and ``out_dir/checkpoints`` is not a file, that ``out_dir``
holds no other run), prints ``compiling ...``, then runs
`jaxpole.rl.train.make_train`'s ``chunk`` (compiled once) chunk by chunk. Several
seeds are separate runs of that one program, side by side in a thread per CPU core
(each seed's bits are those of its run alone; on 2 cores two seeds train in about
the time of one, where vmapping them into one program costs 1.7x one seed,
``benchmarks/bench_train.py --seeds-side-by-side``). After each chunk it checks the
losses, saves a checkpoint in the background (`jaxpole.rl.checkpoint.Checkpointer`),
appends a row per seed to ``curves.csv`` and prints a progress line with the time
left. At the end
it writes ``curves.png`` (Fig. 10: return and success per episode, with the greedy
validation where there is one) and exports each seed's **last** actor to
``policy_seed<k>/<task>.npz/.json``. ``config.json`` records the run (config,
seeds, command, where it resumed).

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
so ``wall_s - validation_s`` is the training's own time); with ``keep_best``
the best-scored actor is exported beside the last as ``<task>_best`` (a tie keeps
the later actor). The shipped recipe does not need it.

Compilation: JAX's persistent compilation cache is switched on under the user's
cache directory (`enable_compilation_cache`), so a second run of the same shapes
loads its programs instead of compiling them; the env params (plant and start
ranges, a hand-over balancer's weights) are data in the `TrainState`, so a swing-up
run behind another balancer of the same architecture loads them too.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import shutil
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import jax
import numpy as np

from jaxpole.rl import checkpoint as ck
from jaxpole.rl.config import TrainConfig

MAX_SEED = 2**32 - 1
RUN_FILES = ("config.json", "curves.csv", "curves.png")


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


def cache_dir() -> str:
    """Where the persistent compilation cache lives: ``$JAXPOLE_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/jaxpole/jax``, else ``~/.cache/jaxpole/jax``."""
    if os.environ.get("JAXPOLE_CACHE_DIR"):
        return os.environ["JAXPOLE_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(
        os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxpole", "jax")


def enable_compilation_cache() -> str | None:
    """Switch on JAX's persistent compilation cache (unless the user set one);
    returns its directory, or None when it cannot be created."""
    if jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    path = cache_dir()
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path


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


def prepare_out_dir(out_dir: str, *, resume: bool, overwrite: bool) -> None:
    """Check (and create) ``out_dir`` before any work; see the module docstring.
    Raises ``ValueError`` with what to do instead."""
    if resume and overwrite:
        raise ValueError("--resume and --overwrite exclude each other")
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise ValueError(f"--out {out_dir!r} is a file, not a directory")
    try:
        os.makedirs(out_dir, exist_ok=True)
        probe = os.path.join(out_dir, ".write_test")
        with open(probe, "w") as f:
            f.write("")
        os.remove(probe)
    except OSError as err:
        raise ValueError(f"--out {out_dir!r} is not a writable directory: "
                         f"{err.strerror or err}") from None
    ckpt = os.path.join(out_dir, "checkpoints")
    if os.path.exists(ckpt) and not os.path.isdir(ckpt):
        raise ValueError(f"{ckpt!r} is a file; the checkpoints need a directory "
                         "there: move it or choose another --out")
    held = _run_contents(out_dir)
    if resume:
        if not ck.steps(ckpt):
            raise ValueError(f"nothing to resume: {ckpt!r} holds no complete "
                             "checkpoint; run without --resume to start a new run")
        return
    if held and not overwrite:
        raise ValueError(
            f"--out {out_dir!r} already holds a run ({', '.join(held)}); pass "
            "--resume to continue it, --overwrite to replace it, or choose another "
            "--out")
    for name in held:
        path = os.path.join(out_dir, name)
        if os.path.isdir(path):
            shutil.rmtree(path)
        else:
            os.remove(path)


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


def _precheck_resume(out_dir, config, seeds):
    """Before compiling: the run recorded in ``config.json`` and the newest
    checkpoint's iteration agree with this one."""
    log_path = os.path.join(out_dir, "config.json")
    latest = ck.steps(os.path.join(out_dir, "checkpoints"))[-1]
    if os.path.isfile(log_path):
        try:
            with open(log_path) as f:
                record = json.load(f)
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"{log_path!r} is unreadable ({err}); resume is not "
                             "safe: pass --overwrite to start afresh") from None
        _check_resumable(record, config, seeds, 0, f"the run in {out_dir!r}")
    if config.iterations < latest:
        _check_resumable({"seeds": seeds, "config": config.to_dict()}, config,
                         seeds, latest, f"the run in {out_dir!r}")


def _schedule_to(ts, config: TrainConfig):
    """``ts`` with its cool-down over the last ``config.actor_cooldown`` of
    ``config.iterations`` (a resumed run may have grown; the saved state holds the
    old length)."""
    from jaxpole.rl.agent import hyper_of

    new = hyper_of(config)
    at = lambda old, v: jax.numpy.broadcast_to(v, jax.numpy.shape(old))  # noqa: E731
    return ts.replace(hyper=ts.hyper.replace(
        cooldown_start=at(ts.hyper.cooldown_start, new.cooldown_start),
        cooldown_end=at(ts.hyper.cooldown_end, new.cooldown_end)))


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


def policy_meta(config: TrainConfig, seed: int, command=None) -> dict:
    """What `jaxpole.rl.policy.load_actor_checked` needs to run an exported actor,
    and the run that produced it."""
    from jaxpole.rl.networks import DEFAULT_OBS_SCALE

    return dict(
        task=config.task, hidden=list(config.hidden), layer_norm=config.layer_norm,
        obs_scale=list(DEFAULT_OBS_SCALE), obs_history=config.env.obs_history,
        force_limit=6.0, period=0.02, seed=seed, command=command,
        config=config.to_dict(),
    )


def run_training(config: TrainConfig, seeds, out_dir: str, *, resume: bool = False,
                 overwrite: bool = False, checkpoint_every: int = 1,
                 progress: bool = True, command: str | None = None,
                 validation: Validation | None = None, log=_stderr):
    """Train ``seeds`` (side by side when more than one) into ``out_dir``; see the
    module docstring. Returns ``(train_state, rows)``: the `TrainState` (for
    several seeds, theirs stacked along a leading axis in the order given, as a
    checkpoint holds them) and the curves, one dict per seed and chunk. Raises
    ``ValueError`` on bad input (before compiling) and ``FloatingPointError`` at a
    non-finite loss."""
    from jaxpole.rl.train import check_finite, make_train, summarize_chunk

    if not isinstance(config, TrainConfig):
        raise TypeError(f"config must be a TrainConfig, got {type(config).__name__}")
    seeds = check_seeds(seeds)
    if (not isinstance(checkpoint_every, int) or isinstance(checkpoint_every, bool)
            or checkpoint_every < 0):
        raise ValueError(f"--checkpoint-every = {checkpoint_every!r} is invalid: "
                         "must be an int >= 0 (0: only at the end)")
    prepare_out_dir(out_dir, resume=resume, overwrite=overwrite)
    if resume:
        _precheck_resume(out_dir, config, seeds)
    enable_compilation_cache()
    trainer = make_train(config)
    score = None
    if validation is not None:
        from jaxpole.rl.validation import make_validation

        score = make_validation(config, validation.plants, validation.sensing)
    keys = [jax.random.key(s) for s in seeds]
    if progress:
        log(f"[{config.task}] compiling ... (one program per shape; cached in "
            f"{jax.config.jax_compilation_cache_dir or 'memory'})")
    t_compile = time.perf_counter()
    # the env params (a hand-over balancer's weights included) are an argument, not
    # constants: runs behind other balancers of one architecture share the programs
    init = jax.jit(trainer.init)
    states = [init(k, None, trainer.env_params) for k in keys]
    chunk = jax.jit(trainer.chunk).lower(states[0]).compile()
    score_fn = None if score is None else jax.jit(score)
    compile_s = time.perf_counter() - t_compile
    if progress:
        log(f"[{config.task}] compiled in {compile_s:.1f} s")
    ckpt_dir = os.path.join(out_dir, "checkpoints")
    curves_path = os.path.join(out_dir, "curves.csv")
    rows, resumed_from = [], None
    if resume:
        ts, saved, step = ck.restore_latest(ckpt_dir, _packed(states), log)
        _check_resumable(saved, config, seeds, step, f"checkpoint step {step}")
        ck.discard_after(ckpt_dir, step)
        states = [_schedule_to(s, config) for s in _unpacked(ts, len(seeds))]
        resumed_from = step
        if os.path.isfile(curves_path):
            with open(curves_path) as f:
                rows = [r for r in csv.DictReader(f)
                        if int(float(r["iteration"])) <= step]
        log(f"[{config.task}] resumed from checkpoint step {step}")
    record = dict(config=config.to_dict(), seeds=seeds)
    with open(os.path.join(out_dir, "config.json"), "w") as f:
        json.dump(dict(record, command=command, resumed_from=resumed_from,
                       jax_version=jax.__version__, devices=str(jax.devices()),
                       compile_s=round(compile_s, 2)), f, indent=2, sort_keys=True)
    done = max(int(jax.device_get(s.iteration)) for s in states)
    first_chunk = done // config.chunk_iterations
    best = [None] * len(seeds)  # (score, iteration, actor) per seed
    # wall_s and validation_s count training time, continued across a resume
    before = rows[-1] if rows else {}
    t_loop = time.perf_counter()
    t0 = t_loop - float(before.get("wall_s", 0.0))
    score_s = float(before.get("validation_s", 0.0) or 0.0)  # validation's share
    # one program per seed, run side by side: on a CPU each run uses about one
    # core and vmapping seeds into one program does not spread them over more
    workers = ThreadPoolExecutor(max_workers=min(len(seeds), os.cpu_count() or 1))
    with ck.Checkpointer(ckpt_dir) as saver, workers:
        for c in range(first_chunk, config.num_chunks):
            out = list(workers.map(lambda s: jax.block_until_ready(chunk(s)), states))
            states = [o[0] for o in out]
            for s in states:
                check_finite(s)
            wall, scored = time.perf_counter() - t0, score_s  # both up to this chunk
            it = (c + 1) * config.chunk_iterations
            summaries = [summarize_chunk(o[1]) for o in out]
            if score_fn is not None and it >= validation.start:
                t_score = time.perf_counter()
                scores = list(workers.map(
                    lambda s: float(score_fn(s.agent.actor)), states))
                score_s += time.perf_counter() - t_score
                for i, sc in enumerate(scores):
                    summaries[i]["validation_success"] = sc
                    if validation.keep_best and (best[i] is None or sc >= best[i][0]):
                        best[i] = (sc, it, jax.device_get(states[i].agent.actor))
            for s, summ in zip(seeds, summaries, strict=True):
                rows.append(dict(seed=s, iteration=it, env_steps=it * config.num_envs,
                                 wall_s=round(wall, 3),
                                 validation_s=round(scored, 3), **summ))
            if progress:
                ran = it - first_chunk * config.chunk_iterations
                this = time.perf_counter() - t_loop  # this session's share
                sps = ran * config.num_envs * len(seeds) / max(this, 1e-9)
                left = this / ran * (config.iterations - it)
                log(_progress_line(config, it, summaries[0], sps, wall, left))
            if (checkpoint_every and (c + 1) % checkpoint_every == 0) or (
                    c + 1 == config.num_chunks):
                saver.save(_packed(states), record)
            _write_curves(curves_path, rows)
    for i, s in enumerate(seeds):
        prefix = os.path.join(out_dir, f"policy_seed{s}", config.task)
        meta = policy_meta(config, s, command)
        export_meta = dict(meta, iteration=int(config.iterations))
        ck.export_policy(prefix, states[i].agent.actor, export_meta)
        if best[i] is not None:
            ck.export_policy(prefix + "_best", best[i][2], dict(
                export_meta, iteration=best[i][1], selected=dict(
                    validation_success=best[i][0], validation_plants=validation.plants,
                    validation_sensing=validation.sensing)))
    _plot_curves(os.path.join(out_dir, "curves.png"), rows, config.task)
    return _packed(states), rows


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
    with open(path + ".tmp", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    os.replace(path + ".tmp", path)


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
    fig.savefig(path, dpi=120)
    plt.close(fig)
