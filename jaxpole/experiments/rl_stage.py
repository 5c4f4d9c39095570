"""Stage 4 of the study: the two DDPG agents (Sec. 4), trained or loaded, and scored.

Training uses `jaxpole.rl.train_pair` with the study's seed and recipe
(``StudyConfig.recipe``, a `jaxpole.rl.recipes` name; the last actors are scored).
Without training the shipped pair (`jaxpole.rl.load_policy()`) is scored instead.

With ``StudyConfig.paper_ddpg`` `train_paper_pair` also trains the paper's DDPG as
written (the recipe ``"paper"``: Table 2 at the paper's episode counts, the two
agents apart as the paper trained them) and scores it on the same trials.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable

import jax

from jaxpole.experiments import scenario, scoring
from jaxpole.rl import recipes
from jaxpole.rl.config import TrainConfig
from jaxpole.rl.envs import EPISODE_STEPS
from jaxpole.rl.pair import train_pair
from jaxpole.rl.policy import (
    SHIPPED,
    controller_from_files,
    load_policy,
    make_composite,
)

TASKS = ("swingup", "balance")


def run(cfg, out_dir: str, key, log: Callable[[str], None]) -> dict:
    """Train (``cfg.train``) or load the agents; score the composite on both weeks;
    with ``cfg.paper_ddpg`` also `train_paper_pair` (scored on the same trials).

    A trained pair is compared with the shipped one (``same_as_shipped``); the
    shipped pair is scored beside it (``shipped_scores``, ``shipped_controller``)
    only where the two differ, since equal weights give equal scores on the same
    trials."""
    out: dict = {"trained": bool(cfg.train), "training": {}}
    k_score, k_traj = jax.random.split(key)
    if cfg.train:
        rl_dir = os.path.join(out_dir, "rl")
        shutil.rmtree(rl_dir, ignore_errors=True)  # a study run starts afresh
        configs = recipes.get(cfg.recipe).configs()  # for the log and the report
        for task, c in configs.items():
            log(
                f"[study] {task} agent: {c.iterations} iterations x {c.num_envs} "
                f"environments, {c.updates_per_step} updates per step"
            )
        info = train_pair(cfg.seed, rl_dir, recipe=cfg.recipe, progress=True,
                          overwrite=True)
        out["training"] = _training(info, configs)
        out["recipe"] = recipes.get(cfg.recipe).name
        out["total_s"] = info["total_s"]  # both agents, side by side or not
        controller = _composite(info)
        out["policy"] = rl_dir
        out["same_as_shipped"] = same_as_shipped(info)
        # the shipped pair is scored beside it on the same trials, unless it is this
        # pair bit for bit (then its scores are these, bit for bit too)
        shipped = None
        if not all(out["same_as_shipped"][task] for task in TASKS):
            shipped = load_policy()
            out["shipped_scores"] = scoring.score_everywhere(shipped, cfg, k_score)
    else:
        controller = load_policy()
        out["policy"] = "shipped (jaxpole/policies)"
    out["scores"] = scoring.score_everywhere(controller, cfg, k_score)
    out["trajectory"] = scoring.trajectory(
        controller, scenario.week1_plant(), scenario.sensing_conditions()["lab"],
        k_traj
    )
    out["controller"] = controller
    out["shipped_controller"] = shipped if cfg.train else None  # None: not scored
    if cfg.paper_ddpg:
        out["paper"], out["paper_controller"] = train_paper_pair(
            cfg, out_dir, k_score, log
        )
    return out


def same_as_shipped(info: dict, shipped_dir: str = SHIPPED) -> dict:
    """Whether each actor `train_pair` exported (``info[task]``, a file prefix) has
    the shipped actor's weights bit for bit: ``{"swingup": bool, "balance": bool,
    "shipped_command": the command that trained the shipped pair}``. Equal bits
    need the shipped pair's recipe, seed and budget on the same kind of machine
    (same seed, same bits: docs/design.md)."""
    import json

    import numpy as np

    out: dict = {}
    for task in TASKS:
        with np.load(info[task] + ".npz") as a, \
                np.load(os.path.join(shipped_dir, task + ".npz")) as b:
            out[task] = (sorted(a.files) == sorted(b.files)
                         and all(np.array_equal(a[k], b[k]) for k in a.files))
    with open(os.path.join(shipped_dir, "swingup.json")) as f:
        out["shipped_command"] = json.load(f).get("command")
    return out


def train_paper_pair(
    cfg, out_dir: str, key, log: Callable[[str], None]
) -> tuple[dict, object]:
    """The paper's DDPG pair (the recipe ``"paper"``), trained with ``cfg.seed``
    into ``out_dir/rl_paper`` without the hand-over (the paper trained the two
    agents apart), and scored by `scoring.score_everywhere` with ``key`` (the
    trained pair's key: the same trials and noise draws).

    Returns ``(results, controller)``: ``results`` holds ``training`` (per agent:
    wall time [s], iterations, environments, env steps, episodes at the time limit,
    curves), ``scores``, ``policy`` (the folder) and ``total_wall_s``; the controller
    is the composite of the two last actors (for the population comparison).
    """
    paper_dir = os.path.join(out_dir, "rl_paper")
    shutil.rmtree(paper_dir, ignore_errors=True)
    configs = recipes.get("paper").configs()
    for task, c in configs.items():
        log(
            f"[study] paper's {task} agent (Table 2 as written, no hand-over): "
            f"{c.iterations} iterations x {c.num_envs} environments "
            f"(~{c.iterations * c.num_envs // EPISODE_STEPS} episodes)"
        )
    start = time.perf_counter()
    info = train_pair(cfg.seed, paper_dir, recipe="paper", progress=True,
                      overwrite=True)
    total = time.perf_counter() - start
    controller = _composite(info)
    results = {
        "training": _training(info, configs),
        "total_wall_s": total,
        "policy": paper_dir,
        "scores": scoring.score_everywhere(controller, cfg, key),
    }
    return results, controller


def _training(info: dict, configs: dict[str, TrainConfig]) -> dict:
    """Per agent: the lengths of ``configs`` and the wall time and curves of
    `train_pair`'s ``info``."""
    out = {}
    for task in TASKS:
        c = configs[task]
        out[task] = {
            "wall_s": info["wall_s"][task],
            "iterations": c.iterations,
            "num_envs": c.num_envs,
            "env_steps": c.iterations * c.num_envs,
            "episodes": c.iterations * c.num_envs / EPISODE_STEPS,
            "curves": info["curves"][task],
        }
    return out


def _composite(info: dict):
    return make_composite(
        controller_from_files(info["swingup"], "ddpg_swingup"),
        controller_from_files(info["balance"], "ddpg_balance"),
    )
