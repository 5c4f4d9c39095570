"""Train the paper's two agents (swing-up, balance) with the shipped recipe.

`pair_configs(budget)` gives the two `TrainConfig` (the stabilised recipe documented
in ``jaxpole/policies/README.md``; ``train/configs/pair_{task}.json`` hold the same
values for the CLI). `train_pair(seed, out_dir)` trains both with
`jaxpole.rl.cli.run_training` and returns where the actors are::

    info = train_pair(0, "runs/pair0", budget="short")
    ctrl = make_composite(controller_from_files(info["swingup"]),
                          controller_from_files(info["balance"]))

``budget="full"`` is the shipped pair's length (15000 swing-up and 4000 balance
iterations of 32 environments, 8 updates each; 8.9 min on 2 cores, measured in
``jaxpole/policies/README.md``);
``"short"`` 5000 + 3000, for the study's default budget. Scores of five seeds are in
``jaxpole/policies/README.md``.
"""

from __future__ import annotations

import csv
import os
import time

from jaxpole.rl.config import TrainConfig, stable_config

BUDGETS = ("short", "full")
TASKS = ("swingup", "balance")

# Fields shared by both agents: TD3-style stabilisers on top of Table 2 (twin
# critics, layer norm and target smoothing come from `stable_config`).
COMMON = dict(
    num_envs=32,
    updates_per_step=8,
    warmup_steps=5000,
    gamma=0.99,
    actor_lr=3e-4,
    critic_lr=1e-3,
    tau=5e-3,
    batch_size=256,
    decay_every=500,
    n_step=3,
    policy_delay=2,
    noise_variance=0.0,
)
# Swing-up: Eq. (40) with the paper's one-off -1000 at the rail; exploring starts
# (theta0 anywhere on the circle, theta_dot0 in (-1, 1)); OU noise; trained with the
# frozen balancer in the loop (`train_pair` sets `handover`), so it learns to deliver
# the pole where that balancer holds it; the exported actor is the best of the run by
# greedy validation of the composite (`jaxpole.rl.validation`).
# 14000-15000 iterations: at 8000 the greedy validation of most seeds was still rising
# (jaxpole/policies/README.md; 64 environments instead of 32 changed which seeds
# worked, not how many).
# The swing-up actor and critic see the last 4 observations (`obs_history=4`, 0.08
# s), so the policy can respond to how this plant has been moving, not only to
# where it is: the five-seed mean went from 0.890 to 0.905, the best seed from 0.960
# to 0.994, and seeds at 95 % from 1 to 2 (8 observations: mean 0.911, 1 seed).
# The critic also sees the plant's five Table-3 parameters (`privileged_critic`,
# an asymmetric critic; the actor and the exported policy never do): every one of
# the five seeds scored as well or better, mean 0.905 -> 0.941, best 0.994 -> 1.000.
# The actor changes quickly (greedy success 0.67-0.97 within 1000 iterations of
# one late run), so from iteration 13000 the composite is validated every 100
# iterations on 512 plants (1.0 s each, 20 in all) and the best actor is kept;
# with that, 15000 iterations instead of 14000 (every seed's pick lies after
# 13000): seeds at 95 % from 2 to 4 of 5, mean 0.941 -> 0.952.
# The validation runs under the paper's sensor noise seen through the extended Kalman
# filter on the nominal plant (`validation_sensing="paper_ekf"`, 2.3 s each): it keeps
# the actor that does best where the target is hardest; at that noise behind the
# filter, seeds 0 / 2 / 3 / 4 went from 0.949 / 0.962 / 0.943 / 0.944 (validated
# without noise) to 0.983 / 0.963 / 0.957 / 0.941, and without noise they stay at
# 0.993-0.996 / 0.970 / 0.968.
# (Tried and left out: 30 % near-top starts, a Coulomb feed-forward on the actor's
# force, `action_friction`, the applied force in the history, `action_history`;
# training on the filter's estimate, `noise_space="ekf"`, also with
# `privileged_state` or `noise_fraction=0.5`: seeds at 95 % behind the filter 3 -> 2;
# jaxpole/policies/README.md.)
SWINGUP = dict(
    COMMON,
    task="swingup",
    obs_history=4,
    privileged_critic=True,
    chunk_iterations=500,
    noise="ou",
    noise_sigma=0.5,
    crash_penalty="paper",
    init_theta=(-3.14159, 3.14159),
    init_theta_dot=(-1.0, 1.0),
    validation_plants=512,
    validation_every=100,
    validation_from=13000,
    validation_sensing="paper_ekf",
)
# Balance: Eq. (41) as written (the paper's -200 once at |theta| > 0.35 or the rail),
# gamma 0.98 (0.99 lets the cart drift, 0.95 catches less), the paper's initial angle
# and rate ranges with x0 in (-0.1, 0.1), v0 in (-0.5, 0.5), Gaussian noise. No
# validation selection: the balance-only score picks actors that catch more but
# lose the cart in the composite (seed 0: 82 % against 93 % for the last actor).
BALANCE = dict(
    COMMON,
    task="balance",
    chunk_iterations=500,
    noise="gaussian",
    noise_sigma=0.3,
    gamma=0.98,
    crash_penalty="paper",
    init_x=(-0.1, 0.1),
    init_x_dot=(-0.5, 0.5),
)
ITERATIONS = {
    "swingup": {"short": 5000, "full": 15000},
    "balance": {"short": 3000, "full": 4000},
}
# first validated iteration of the swing-up agent (the last 2000 / 2500 iterations)
VALIDATION_FROM = {"short": 2500, "full": 13000}


def pair_configs(budget: str = "full") -> dict[str, TrainConfig]:
    """``{"swingup": TrainConfig, "balance": TrainConfig}`` of the shipped recipe."""
    if budget not in BUDGETS:
        raise ValueError(f"budget must be one of {BUDGETS}, got {budget!r}")
    return {
        "swingup": stable_config(
            **dict(
                SWINGUP,
                iterations=ITERATIONS["swingup"][budget],
                validation_from=VALIDATION_FROM[budget],
            )
        ),
        "balance": stable_config(
            **dict(BALANCE, iterations=ITERATIONS["balance"][budget])
        ),
    }


def _read_curves(path: str) -> dict[str, list[float]]:
    with open(path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {k: [float(r[k]) for r in rows] for k in rows[0] if k != "seed"}


def train_pair(
    seed: int, out_dir: str, *, budget: str = "short", progress: bool = True
) -> dict:
    """Train the balance agent, then the swing-up agent with that balancer frozen in
    the loop (`TrainConfig.handover`), both with ``seed``; write under
    ``out_dir/{balance,swingup}`` (config log, curves, checkpoints, exported actor).

    Returns ``{"swingup": prefix, "balance": prefix, "wall_s": {task: s},
    "curves": {task: {column: [values per chunk]}}}`` where each prefix is an
    exported actor, for `jaxpole.rl.policy.controller_from_files`. Raises
    ``ValueError`` on an unknown budget and ``FileExistsError`` if ``out_dir``
    already holds checkpoints of a run.
    """
    from jaxpole.rl.cli import run_training

    configs = pair_configs(budget)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed must be an int, got {seed!r}")
    out: dict = {"wall_s": {}, "curves": {}}
    for task in ("balance", "swingup"):
        task_dir = os.path.join(out_dir, task)
        config = configs[task]
        if task == "swingup":
            config = config.replace(handover=out["balance"])
        start = time.perf_counter()
        run_training(
            config,
            [seed],
            task_dir,
            progress=progress,
            command=f"jaxpole.rl.train_pair({seed}, budget={budget!r})",
        )
        out["wall_s"][task] = time.perf_counter() - start
        out["curves"][task] = _read_curves(os.path.join(task_dir, "curves.csv"))
        out[task] = os.path.join(task_dir, f"policy_seed{seed}", task)
    return out


def main(argv=None) -> int:
    """``python -m jaxpole.rl.pair SEED OUT [--budget full] [--n 1000]``: train the
    pair, copy both actors to ``OUT/policy/`` and score them (none/lab/paper sensing)
    into ``OUT/policy/evaluation.json``."""
    import argparse
    import json
    import shutil

    from jaxpole.parallel import use_all_cpu_cores

    use_all_cpu_cores()  # before the first computation: validation on the 2nd core
    ap = argparse.ArgumentParser(prog="python -m jaxpole.rl.pair")
    ap.add_argument("seed", type=int)
    ap.add_argument("out")
    ap.add_argument("--budget", choices=BUDGETS, default="full")
    ap.add_argument("--n", type=int, default=1000, help="plants to score on (0: skip)")
    a = ap.parse_args(argv)
    info = train_pair(a.seed, a.out, budget=a.budget)
    pol = os.path.join(a.out, "policy")
    os.makedirs(pol, exist_ok=True)
    for task in TASKS:
        for ext in (".npz", ".json"):
            shutil.copyfile(info[task] + ext, os.path.join(pol, task + ext))
    summary = {"seed": a.seed, "budget": a.budget, "wall_s": info["wall_s"]}
    if a.n:
        from jaxpole.rl.evaluation import evaluate_pair

        res = evaluate_pair(
            os.path.join(pol, "swingup"), os.path.join(pol, "balance"), n=a.n
        )
        summary["success"] = {k: v["success_rate"] for k, v in res.items()}
        summary["failures"] = {k: v["failure_counts"] for k, v in res.items()}
    with open(os.path.join(pol, "evaluation.json"), "w") as f:
        json.dump(summary, f, indent=2)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
