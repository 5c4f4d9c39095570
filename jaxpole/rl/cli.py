"""``jaxpole train ...``: train a DDPG agent (or several seeds) with progress,
checkpoints, curves (Fig. 10) and a log of the configuration.

    jaxpole train --config train/configs/stable_swingup.json --seed 0 --out runs/su0
    jaxpole train --task balance --set iterations=2000 --set twin_critic=true \
        --out runs/b
    jaxpole train --config ... --seeds 0 1 2 3 4 --out runs/su   # vmapped seeds

Writes to ``--out``: ``config.json`` (the configuration used, with the command line and
seeds), ``curves.csv`` (per chunk: iteration, env steps, episodes, mean episode return,
success and crash rates, losses, epsilon, wall time), ``curves.png`` (return per
episode, as Fig. 10), ``checkpoints/`` (whole training state after every chunk,
written while the next chunk trains; resumed with ``--resume``) and, per seed, the
exported actor ``policy_seed<k>/<task>.npz/.json``.
With ``validation_plants > 0`` that actor is the best one by greedy validation
(`jaxpole.rl.validation`; its iteration and score are in the JSON under
``selected``), the last one is exported beside it as ``<task>_last``, and the curves
carry ``validation_success`` per chunk. With one seed and two devices (the CLI asks
for one per core) each validation runs on the second while the first trains on
(`jaxpole.rl.overlap`); with one device, after each part on that device, as the
same stand-alone program; several seeds validate inside their vmapped chunk.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time

DESCRIPTION = "train the paper's DDPG agents (swing-up or balance) in parallel envs"


def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def build_config(args):
    from jaxpole.rl.config import TrainConfig, paper_config, stable_config

    overrides = {}
    if args.config:
        with open(args.config) as f:
            overrides.update(json.load(f))
    if args.task:
        overrides["task"] = args.task
    for item in args.set or []:
        if "=" not in item:
            raise ValueError(f"--set expects FIELD=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        overrides[k] = _parse_value(v)
    preset = overrides.pop("preset", args.preset)
    make = {"paper": paper_config, "stable": stable_config, None: TrainConfig}[preset]
    return make(**overrides) if preset else TrainConfig.from_dict(overrides)


def _progress_line(config, iteration, summary, steps_per_s, wall_s,
                   left_s=None) -> str:
    """One line of the progress display for the first seed's chunk summary;
    ``left_s`` the estimated seconds to the end of the run."""
    import numpy as np

    greedy = (
        f"greedy {summary['validation_success']:.2f} "
        if np.isfinite(summary.get("validation_success", np.nan))
        else ""  # no validation, or not yet (validation_from)
    )
    if "validation_average" in summary:
        greedy += f"averaged {summary['validation_average']:.2f} "
    return (
        f"[{config.task}] iter {iteration}/{config.iterations} "
        f"episodes {summary['episodes']:.0f} return {summary['mean_return']:.1f} "
        f"success {summary['success_rate']:.2f} crash {summary['crash_rate']:.2f} "
        f"{greedy}eps {summary['epsilon']:.3f} steps/s {steps_per_s:,.0f} "
        f"({wall_s:.0f} s" + ("" if left_s is None else f", ~{left_s:.0f} s left")
        + ")"
    )


def run_training(
    config,
    seeds,
    out_dir,
    *,
    resume=False,
    checkpoint_every=1,
    progress=True,
    command=None,
    device=None,
    label=None,
):
    """Host driver: train ``seeds`` (vmapped when more than one) chunk by chunk.

    ``device``: a JAX device to hold the whole run (its validations too), so that
    another run can train on another device at the same time (`train_pair`'s
    swing-up candidates); None: the default device, validating on the second one
    when there is one. Either way a single seed's validations run as their own
    program (`jaxpole.rl.overlap`), so a run scores its actors alike wherever it
    runs. ``label`` prefixes the progress lines.

    Returns ``(train_state, rows)``; writes the files listed in the module docstring.
    Raises ``FloatingPointError`` at a non-finite loss (naming the update).
    """
    import jax
    import numpy as np

    from jaxpole.rl.checkpoint import (
        Checkpointer,
        export_policy,
        latest_step,
        restore_checkpoint,
    )
    from jaxpole.rl.overlap import OverlappedChunks
    from jaxpole.rl.train import check_finite, make_train, summarize_chunk

    os.makedirs(out_dir, exist_ok=True)
    trainer = make_train(config)
    many = len(seeds) > 1
    keys = jax.numpy.stack([jax.random.key(int(s)) for s in seeds])
    init = jax.jit(jax.vmap(trainer.init)) if many else jax.jit(trainer.init)
    chunk = jax.jit(jax.vmap(trainer.chunk)) if many else jax.jit(trainer.chunk)
    ts = init(keys if many else keys[0])
    ckpt_dir = os.path.join(out_dir, "checkpoints")
    rows = []
    curves_path = os.path.join(out_dir, "curves.csv")
    if not resume and latest_step(ckpt_dir) is not None:
        raise FileExistsError(
            f"{ckpt_dir!r} already holds checkpoints (step {latest_step(ckpt_dir)}); "
            "pass --resume to continue that run or choose a new --out"
        )
    if resume and latest_step(ckpt_dir) is not None:
        ts = restore_checkpoint(ckpt_dir, ts, config)
        if os.path.isfile(curves_path):
            with open(curves_path) as f:
                rows = [dict(r) for r in csv.DictReader(f)]
        done_iter = int(np.max(jax.device_get(ts.iteration)))
        rows = [r for r in rows if int(float(r["iteration"])) <= done_iter]
        print(f"resumed from iteration {done_iter}", file=sys.stderr)
    if device is not None:  # every chunk then runs there (jit follows its input)
        ts = jax.device_put(ts, device)
    log = dict(
        config=config.to_dict(),
        seeds=list(map(int, seeds)),
        command=command,
        jax_version=jax.__version__,
        devices=str(jax.devices()),
    )
    with open(os.path.join(out_dir, "config.json"), "w") as f:
        json.dump(log, f, indent=2, sort_keys=True)
    start_chunk = int(np.max(jax.device_get(ts.iteration))) // config.chunk_iterations
    best = ts.best
    t0 = time.perf_counter()
    steps0 = start_chunk * config.chunk_iterations * config.num_envs
    # one seed with validation: validate on the second device while the first
    # trains on (jaxpole.rl.overlap: the same iterations). With ``device`` given,
    # or with one device only, validate there, after each part: the same
    # validation program, so the same scores and pick wherever the run ran
    runner = None
    if not many and trainer.validate is not None:
        devices = jax.devices()
        away = device if device is not None else devices[min(1, len(devices) - 1)]
        runner = OverlappedChunks(trainer, away)

    def start(ts, c):
        if runner is None:
            return chunk(ts)
        return runner.dispatch(ts, c * config.chunk_iterations)

    with Checkpointer(ckpt_dir) as ckpt:
        pending = start(ts, start_chunk) if start_chunk < config.num_chunks else None
        for c in range(start_chunk, config.num_chunks):
            if runner is None:
                ts, m = jax.block_until_ready(pending)
            else:
                handle = pending
                ts = jax.block_until_ready(handle.state)
            wall = time.perf_counter() - t0
            check_finite(ts)
            # dispatched before this chunk's report and checkpoint, which the host
            # does while the next chunk computes
            pending = start(ts, c + 1) if c + 1 < config.num_chunks else None
            if runner is not None:  # waits for this chunk's scores only
                ts, m = runner.collect(handle, best)
            best = ts.best
            per_seed = (
                [
                    summarize_chunk(jax.tree_util.tree_map(lambda x, i=i: x[i], m))
                    for i in range(len(seeds))
                ]
                if many
                else [summarize_chunk(m)]
            )
            it = (c + 1) * config.chunk_iterations
            for s, summ in zip(seeds, per_seed, strict=True):
                rows.append(
                    dict(
                        seed=int(s),
                        iteration=it,
                        env_steps=it * config.num_envs,
                        updates=int(np.max(jax.device_get(ts.updates))),
                        wall_s=round(wall, 3),
                        **summ,
                    )
                )
            if progress:
                sps = (it * config.num_envs - steps0) * len(seeds) / max(wall, 1e-9)
                done = it - start_chunk * config.chunk_iterations
                left = wall / done * (config.iterations - it)
                line = _progress_line(config, it, per_seed[0], sps, wall, left)
                print(line if label is None else f"{label} {line}",
                      file=sys.stderr, flush=True)
            if checkpoint_every and (
                (c + 1) % checkpoint_every == 0 or c + 1 == config.num_chunks
            ):
                ckpt.save(ts, config)  # written while the next chunk runs
            _write_curves(curves_path, rows)
    for i, s in enumerate(seeds):
        pick = (lambda x, i=i: x[i]) if many else (lambda x: x)
        prefix = os.path.join(out_dir, f"policy_seed{int(s)}", config.task)
        meta = policy_meta(config, int(s), command)
        last = jax.tree_util.tree_map(pick, ts.agent.actor)
        if ts.best is None:
            export_policy(prefix, last, meta)
            continue
        best = jax.tree_util.tree_map(pick, ts.best)
        meta["selected"] = dict(
            iteration=int(best.iteration),
            validation_success=float(best.score),
            validation_plants=config.validation_plants,
            validation_seed=config.validation_seed,
        )
        export_policy(prefix, best.actor, meta)
        export_policy(prefix + "_last", last, dict(meta, selected=None))
    _plot_curves(os.path.join(out_dir, "curves.png"), rows, config.task)
    return ts, rows


def policy_meta(config, seed, command=None):
    from jaxpole.rl.networks import DEFAULT_OBS_SCALE

    return dict(
        task=config.task,
        hidden=list(config.hidden),
        layer_norm=config.layer_norm,
        obs_scale=list(DEFAULT_OBS_SCALE),
        obs_history=config.obs_history,
        action_history=config.action_history,
        action_friction=config.action_friction,
        force_limit=6.0,
        period=config.dt,
        seed=seed,
        command=command,
        config=config.to_dict(),
    )


def _write_curves(path, rows):
    if not rows:
        return
    with open(path + ".tmp", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    os.replace(path + ".tmp", path)


def _plot_curves(path, rows, task):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # plotting is optional
        return
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    for seed in sorted({int(r["seed"]) for r in rows}):
        rs = [r for r in rows if int(r["seed"]) == seed]
        x = [float(r["env_steps"]) / 500 for r in rs]  # 10 s episodes' worth of steps
        ax[0].plot(x, [float(r["mean_return"]) for r in rs], label=f"seed {seed}")
        line = ax[1].plot(x, [float(r["success_rate"]) for r in rs])[0]
        if "validation_success" in rs[0]:
            ax[1].plot(
                x,
                [float(r["validation_success"]) for r in rs],
                ls="--",
                color=line.get_color(),
            )
    ax[0].set(
        xlabel="episodes (env steps / 500)",
        ylabel="mean total reward per episode",
        title=f"{task} (cf. Fig. 10)",
    )
    ax[1].set(
        xlabel="episodes (env steps / 500)",
        ylabel="success rate (dashed: greedy validation)",
        ylim=(-0.02, 1.02),
    )
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _main(args) -> int:
    config = build_config(args)
    seeds = args.seeds if args.seeds else [args.seed]
    command = (
        "jaxpole train " + " ".join(sys.argv[2:])
        if args.command is None
        else args.command
    )
    run_training(
        config,
        seeds,
        args.out,
        resume=args.resume,
        checkpoint_every=args.checkpoint_every,
        progress=not args.quiet,
        command=command,
    )
    print(os.path.abspath(args.out))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("train", help=DESCRIPTION, description=DESCRIPTION)
    p.add_argument("--config", help="JSON file of TrainConfig fields (plus 'preset')")
    p.add_argument(
        "--preset",
        choices=("paper", "stable"),
        default=None,
        help="start from paper_config or stable_config",
    )
    p.add_argument("--task", choices=("swingup", "balance"), default=None)
    p.add_argument(
        "--set",
        action="append",
        metavar="FIELD=VALUE",
        help="override a config field (JSON value)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--seeds", type=int, nargs="+", help="several seeds, one vmapped call"
    )
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--resume", action="store_true", help="continue from checkpoints/")
    p.add_argument("--checkpoint-every", type=int, default=1, metavar="CHUNKS")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--command", default=None, help=argparse.SUPPRESS)
    p.set_defaults(func=_main)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="jaxpole")
    register(parser.add_subparsers())
    args = parser.parse_args(["train", *(sys.argv[1:] if argv is None else argv)])
    return args.func(args)
