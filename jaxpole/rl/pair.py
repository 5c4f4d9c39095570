"""Train the paper's two agents, the balancer and the swing-up agent, as a recipe says.

`train_pair(seed, out_dir, recipe=NAME)` trains the two agents of a named recipe
(`jaxpole.rl.recipes`; default `jaxpole.rl.recipes.DEFAULT`, the shipped pair's)
and returns where the two **last** actors are::

    info = train_pair(0, "runs/pair0")
    ctrl = make_composite(controller_from_files(info["swingup"]),
                          controller_from_files(info["balance"]))

With the recipe's hand-over (``Recipe.pair()["handover"]``) the swing-up agent
trains behind the balancer, passed to its run as a value
(`jaxpole.rl.envs.Balancer`): the balancer's actor as it is at each of the
swing-up run's chunks, the swing-up run starting ``lag`` chunks after the
balancer's (None: after its end, behind the final balancer).

``python -m jaxpole.rl.pair_cli SEED OUT [--recipe NAME] [--n 1000]``
(`jaxpole.rl.pair_cli`) does the same, copies both actors to ``OUT/policy/``
and scores them (`evaluate_pair`) into ``OUT/policy/evaluation.json``. Every
argument is checked before training; a user error is one line, exit status 2.
``--resume`` continues an interrupted pair (both agents, the side-by-side schedule
exactly: `resume_point`), with the bits of a pair never interrupted.
"""

from __future__ import annotations

import os
import time

from jaxpole.rl import recipes
from jaxpole.rl.config import TrainConfig

TASKS = ("balance", "swingup")  # training order: the swing-up agent needs the balancer


def _read_curves(path: str) -> dict[str, list[float]]:
    import csv

    with open(path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {k: [float(r[k]) if r[k] not in ("", None) else float("nan")
                for r in rows] for k in rows[0] if k != "seed"}


def train_pair(seed: int, out_dir: str, *, recipe: str | recipes.Recipe =
               recipes.DEFAULT, progress: bool = True, overwrite: bool = False,
               configs: dict[str, TrainConfig] | None = None,
               handover: bool | None = None, lag="recipe",
               validation=None, resume: bool = False,
               max_steps: int | None = None) -> dict | None:
    """Train the ``recipe``'s balance agent and swing-up agent (a name in
    `jaxpole.rl.recipes.RECIPES`, or a `Recipe`), both with ``seed``, under
    ``out_dir/balance`` and ``out_dir/swingup`` (`jaxpole.rl.driver.TrainingRun`:
    config log, curves, checkpoints, the exported actor), the two runs side
    by side (`run_side_by_side`, a core each).

    ``configs`` replaces the recipe's two configs, ``handover`` and ``lag`` its
    pair settings (`Recipe.pair`; e.g. an ablation row). With the hand-over the
    swing-up run starts ``lag`` chunks after the balancer's and each of its chunks
    hands over to the balancer's actor as it is at that chunk's start (the
    balancer a value, `jaxpole.rl.envs.Balancer`; ``lag=None``: it starts at the
    balancer's end, the frozen final balancer throughout, the same bits as
    training the two one after the other); without it the swing-up agent trains
    alone, beside the balancer (``lag`` is then 0). ``validation`` (a
    `jaxpole.rl.driver.Validation`) scores the swing-up run's greedy composite
    (behind the balancer of that moment) after every chunk into its curves (it
    changes nothing of the training).

    Returns ``{"swingup": prefix, "balance": prefix, "wall_s": {task: s},
    "total_s": s, "lag": chunks, "curves": {task: {column: [values per chunk]}}}``:
    each prefix an exported actor for `jaxpole.rl.policy.controller_from_files`,
    ``wall_s`` each run's own time (its compile and its training, validation
    included), ``total_s`` the pair's from the call to its end. Raises
    ``ValueError`` on a bad seed, recipe or lag or an ``out_dir`` that holds a run
    (unless ``overwrite`` or ``resume``).

    ``resume``: continue an interrupted pair (the same seed, recipe and configs)
    exactly, from the newest checkpoints of its two runs that fit the side-by-side
    schedule (`resume_point`; the rest are discarded and trained again): the same
    bits as a pair never interrupted. ``max_steps``: stop after that many steps of
    the schedule, as an interrupted pair (returns None; for tests).
    """
    from jaxpole.rl.driver import (
        TrainingRun,
        check_seeds,
        prepare_out_dir,
        run_side_by_side,
    )
    from jaxpole.rl.envs import Balancer, actor_force_of, env_force_limit, make_env
    from jaxpole.rl.train import exported_actor

    rec = recipe if isinstance(recipe, recipes.Recipe) else recipes.get(recipe)
    settings = rec.pair()
    handover = settings["handover"] if handover is None else handover
    lag = settings["lag"] if lag == "recipe" else lag
    if lag is not None and (not isinstance(lag, int) or isinstance(lag, bool)
                            or lag < 0):
        raise ValueError(f"lag = {lag!r} is invalid: an int >= 0 (chunks) or None "
                         "(after the balancer's end)")
    configs = rec.configs() if configs is None else configs
    check_seeds([seed])
    dirs = {task: os.path.join(out_dir, task) for task in TASKS}
    bc, sc = configs["balance"], configs["swingup"]
    lag_chunks = 0 if not handover else (bc.num_chunks if lag is None else lag)
    if resume:
        if overwrite:
            raise ValueError("--resume and --overwrite exclude each other")
        done, t0 = resume_point(dirs, configs, lag_chunks)
        opened = {task: _resume_args(dirs[task], configs[task], done[task])
                  for task in TASKS}
    else:
        for task in TASKS:
            prepare_out_dir(dirs[task], resume=False, overwrite=overwrite)
        opened, t0 = {task: dict(overwrite=overwrite) for task in TASKS}, 0
    prefix = {task: os.path.join(dirs[task], f"policy_seed{seed}", task)
              for task in TASKS}
    command = f"jaxpole.rl.train_pair({seed}, recipe={rec.name!r})"
    common = dict(progress=progress, command=command)
    start = time.perf_counter()
    runs: dict = {}

    def hand_over(t):  # the balancer as it is now, to the swing-up's next chunk
        runs["swingup"].set_balancer(exported_actor(runs["balance"].states[0]))

    try:
        runs["balance"] = TrainingRun(bc, [seed], dirs["balance"], **common,
                                      **opened["balance"])
        link = {}
        if handover:
            _, params = make_env(bc.task, bc.env)
            link = dict(
                balancer=Balancer(weights=exported_actor(runs["balance"].states[0]),
                                  apply=actor_force_of(bc, env_force_limit(params))),
                balancer_source=dict(
                    trained_beside="../balance", seed=seed,
                    handed_over="the balancer's actor at each chunk" if lag
                    is not None else "the balancer's final actor"))
        runs["swingup"] = TrainingRun(sc, [seed], dirs["swingup"],
                                      validation=validation, **common, **link,
                                      **opened["swingup"])
        lag = lag_chunks
        run_side_by_side([runs["balance"], runs["swingup"]], lags=[0, lag],
                         before_step=hand_over if handover else None, start=t0,
                         max_steps=max_steps)
        if not all(run.done for run in runs.values()):
            return None  # stopped by max_steps: an interrupted pair
        for task in TASKS:
            runs[task].finish()
    finally:
        for run in runs.values():
            run.close()
    out: dict = {"total_s": time.perf_counter() - start, "lag": lag,
                 "wall_s": {}, "curves": {}}
    for task in TASKS:
        out["curves"][task] = _read_curves(os.path.join(dirs[task], "curves.csv"))
        out["wall_s"][task] = runs[task].compile_s + out["curves"][task]["wall_s"][-1]
        out[task] = prefix[task]
    return out


def resume_point(dirs: dict, configs: dict, lag: int) -> tuple[dict, int]:
    """Where an interrupted pair continues: ``({task: chunks done}, step)``, the
    newest complete checkpoints of the two runs (under ``dirs[task]``) that the
    side-by-side schedule can have produced together: at step ``t`` the balancer
    has done ``min(t, num_chunks)`` chunks and the swing-up run ``max(t - lag,
    0)`` (its chunk ``j`` trained behind the balancer after ``j + lag`` chunks), so
    a checkpoint one run wrote before the other's (a process killed between the
    two saves) is not used. 0 chunks: that run starts afresh. Raises
    ``ValueError`` when there is nothing to resume."""
    from jaxpole.rl import checkpoint as ck
    from jaxpole.rl.driver import prepare_out_dir

    bc, sc = configs["balance"], configs["swingup"]
    for task in TASKS:
        prepare_out_dir(dirs[task], resume=False, overwrite=True)  # usable at all
    have = {task: {s // configs[task].chunk_iterations for s in ck.steps(
        os.path.join(dirs[task], "checkpoints"))
        if s % configs[task].chunk_iterations == 0} | {0} for task in TASKS}
    if have["balance"] == {0}:
        raise ValueError(
            f"nothing to resume: {os.path.join(dirs['balance'], 'checkpoints')!r} "
            "holds no complete checkpoint; run without --resume to start afresh")
    for t in range(bc.num_chunks + sc.num_chunks + lag, -1, -1):
        b, s = min(t, bc.num_chunks), min(max(t - lag, 0), sc.num_chunks)
        if b in have["balance"] and s in have["swingup"]:
            if b == 0:
                break
            return {"balance": b, "swingup": s}, t
    raise ValueError(
        f"nothing to resume: the checkpoints under {os.path.dirname(dirs['balance'])!r}"
        " do not fit the pair's schedule; run without --resume to start afresh")


def _resume_args(out_dir: str, config: TrainConfig, chunks: int) -> dict:
    """`TrainingRun`'s arguments for a run of an interrupted pair that has done
    ``chunks`` chunks: resumed at that checkpoint, or (0) started afresh over what
    its folder holds."""
    if chunks == 0:
        return dict(overwrite=True)
    return dict(resume=True, resume_step=chunks * config.chunk_iterations)


def time_to_95(info: dict, target: float = 0.95) -> float | None:
    """Training seconds of both agents (compile and validation excluded) until the
    swing-up run's validation first reaches ``target``, from `train_pair`'s
    ``info`` of a run with ``validation``: the balancer's training time up to the
    swing-up run's start (its first ``info["lag"]`` chunks; all of it without
    ``lag``) plus the swing-up run's own; None if it never did."""
    balance = info["curves"]["balance"]
    su = info["curves"]["swingup"]
    before = min(info.get("lag", len(balance["wall_s"])), len(balance["wall_s"]))
    base = 0.0
    if before:
        base = (balance["wall_s"][before - 1]
                - balance.get("validation_s", [0.0] * before)[before - 1])
    for wall, val, score in zip(su["wall_s"], su.get("validation_s", []),
                                su.get("validation_success", []), strict=False):
        if score >= target:
            return round(base + wall - val, 1)
    return None
