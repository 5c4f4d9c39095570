"""Stage 4 of the study: the two DDPG agents (Sec. 4), trained or loaded, and scored.

Training uses `jaxpole.rl.train_pair` (the shipped recipe, `jaxpole.rl.pair.RECIPE`:
Table 2 plus the stabilisers documented in ``jaxpole/policies/README.md``; the last
actors are scored) with the study's seed and budget
(``StudyConfig.rl_budget``). Without training the shipped pair
(`jaxpole.rl.load_policy()`) is scored instead.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable

import jax

from jaxpole.rl.pair import pair_configs, train_pair
from jaxpole.rl.policy import controller_from_files, load_policy, make_composite

TASKS = ("swingup", "balance")


def run(cfg, out_dir: str, key, log: Callable[[str], None]) -> dict:
    """Train (``cfg.train``) or load the agents; score the composite on both weeks."""
    from jaxpole.experiments import scenario
    from jaxpole.experiments.study import _trajectory, score_everywhere

    out: dict = {"trained": bool(cfg.train), "training": {}}
    if cfg.train:
        rl_dir = os.path.join(out_dir, "rl")
        shutil.rmtree(rl_dir, ignore_errors=True)  # a study run starts afresh
        configs = pair_configs(cfg.rl_budget)
        for task, c in configs.items():
            log(
                f"[study] {task} agent: {c.iterations} iterations x {c.num_envs} "
                f"environments, {c.updates_per_step} updates per step"
            )
        info = train_pair(cfg.seed, rl_dir, budget=cfg.rl_budget, progress=True,
                          overwrite=True)
        for task in TASKS:
            c = configs[task]
            out["training"][task] = {
                "wall_s": info["wall_s"][task],
                "iterations": c.iterations,
                "num_envs": c.num_envs,
                "env_steps": c.iterations * c.num_envs,
                "curves": info["curves"][task],
            }
        controller = make_composite(
            controller_from_files(info["swingup"], "ddpg_swingup"),
            controller_from_files(info["balance"], "ddpg_balance"),
        )
        out["policy"] = rl_dir
        # the shipped pair (the previous trainer's, full budget) is scored beside it
        shipped = load_policy()
        out["shipped_scores"] = score_everywhere(shipped, cfg, key)
    else:
        controller = load_policy()
        out["policy"] = "shipped (jaxpole/policies)"
    k_score, k_traj = jax.random.split(key)
    out["scores"] = score_everywhere(controller, cfg, k_score)
    out["trajectory"] = _trajectory(
        controller, scenario.week1_plant(), scenario.lab_sensing(), k_traj
    )
    out["controller"] = controller
    out["shipped_controller"] = shipped if cfg.train else None
    return out
