"""Stage 4 of the study: the two DDPG agents (Sec. 4), trained or loaded, and scored.

Training uses the repository's configurations ``train/configs/stable_{task}.json``
(the paper's Table 2 plus the stabilisers; see `jaxpole.rl.config`), with the study's
seed and, when the budget says so, fewer iterations. Without training the shipped pair
(`jaxpole.rl.load_policy()`) is scored instead.
"""

from __future__ import annotations

import csv
import os
import time
from collections.abc import Callable

import jax

from jaxpole.rl.config import TrainConfig, stable_config
from jaxpole.rl.policy import controller_from_files, load_policy, make_composite

TASKS = ("swingup", "balance")
_CONFIG_DIR = os.path.join(os.path.dirname(__file__), "..", "..", "train", "configs")


def training_config(task: str, iterations: int | None = None) -> TrainConfig:
    """The stabilised configuration of ``task`` from ``train/configs`` (or defaults)."""
    path = os.path.join(_CONFIG_DIR, f"stable_{task}.json")
    overrides: dict = {}
    if os.path.isfile(path):
        import json

        with open(path) as f:
            overrides = json.load(f)
        overrides.pop("preset", None)
    overrides["task"] = task
    if iterations is not None:
        overrides["iterations"] = iterations
        chunk = min(int(overrides.get("chunk_iterations", 100)), iterations)
        while iterations % chunk:
            chunk -= 1
        overrides["chunk_iterations"] = chunk
    return stable_config(**overrides)


def _read_curves(path: str) -> dict[str, list[float]]:
    with open(path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {k: [float(r[k]) for r in rows] for k in rows[0] if k != "seed"}


def run(cfg, out_dir: str, key, log: Callable[[str], None]) -> dict:
    """Train (``cfg.train``) or load the agents; score the composite on both weeks."""
    from jaxpole.experiments import scenario
    from jaxpole.experiments.study import _trajectory, score_everywhere

    out: dict = {"trained": bool(cfg.train), "training": {}}
    if cfg.train:
        from jaxpole.rl.cli import run_training

        policies = {}
        for task in TASKS:
            config = training_config(task, cfg.train_iterations)
            task_dir = os.path.join(out_dir, "rl", task)
            log(
                f"[study] training the {task} agent: {config.iterations} iterations x "
                f"{config.num_envs} environments"
            )
            start = time.perf_counter()
            run_training(
                config,
                [cfg.seed],
                task_dir,
                progress=True,
                command=f"jaxpole study (seed {cfg.seed})",
            )
            out["training"][task] = {
                "wall_s": time.perf_counter() - start,
                "iterations": config.iterations,
                "num_envs": config.num_envs,
                "env_steps": config.iterations * config.num_envs,
                "curves": _read_curves(os.path.join(task_dir, "curves.csv")),
            }
            policies[task] = controller_from_files(
                os.path.join(task_dir, f"policy_seed{cfg.seed}", task), f"ddpg_{task}"
            )
        controller = make_composite(policies["swingup"], policies["balance"])
        out["policy"] = os.path.join(out_dir, "rl")
    else:
        controller = load_policy()
        out["policy"] = "shipped (jaxpole/policies)"
    k_score, k_traj = jax.random.split(key)
    out["scores"] = score_everywhere(controller, cfg, k_score)
    out["trajectory"] = _trajectory(
        controller, scenario.week1_plant(), scenario.lab_sensing(), k_traj
    )
    out["controller"] = controller
    return out
