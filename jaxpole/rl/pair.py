"""The shipped recipe: the paper's two agents (swing-up, balance), defined once here.

`RECIPE` holds each agent's `TrainConfig` fields (Table 2 plus the stabilisers whose
effect is recorded in ``jaxpole/policies/README.md``), `ITERATIONS` the run length
per budget, `SHORT` what the short budget (the study's default) changes and
`CYCLES` the lengths a run is then continued to, `LAG` when the swing-up run starts;
`pair_configs(budget)` builds the two configs. `train_pair(seed, out_dir)` trains
the balancer and, side by side with it (short) or after it (full), the swing-up
agent with that balancer in the loop (`EnvConfig.handover`), and returns where the
two **last** actors are::

    info = train_pair(0, "runs/pair0", budget="short")
    ctrl = make_composite(controller_from_files(info["swingup"]),
                          controller_from_files(info["balance"]))

``python -m jaxpole.rl.pair SEED OUT [--budget full] [--n 1000]`` (default the short
budget, the shipped pair's and the study's) does the same,
copies both actors to ``OUT/policy/`` and scores them (`evaluate_pair`) into
``OUT/policy/evaluation.json``. Every argument is checked before training.
"""

from __future__ import annotations

import json
import os
import time

from jaxpole.plant import LAB_NOISE_STD
from jaxpole.rl.config import TrainConfig

BUDGETS = ("short", "full")
TASKS = ("balance", "swingup")  # training order: the swing-up agent needs the balancer

# Both agents: Table 2 with TD3's stabilisers (twin critics, target smoothing 0.2,
# policy delay 2), layer norm, 3-step returns, 8 updates of batch 256 per step of
# 32 environments, noise on a fixed per-environment ladder, no sensor noise; the
# actor's cool-down (`TrainConfig.actor_cooldown`): over the last part of each run
# its rate falls linearly to 0, so the last actor settles instead of oscillating
# (policies README: continued 3000 iterations from iteration 15000, the last
# swing-up actors of four seeds scored 96-98 % / 77 % cooled, 85-93 % / 54 % not).
_COMMON = dict(
    num_envs=32, chunk_iterations=500, updates_per_step=8, warmup_steps=5000,
    buffer_size=1_000_000, batch_size=256, gamma=0.99, tau=5e-3, actor_lr=3e-4,
    critic_lr=1e-3, twin_critic=True, layer_norm=True, target_noise=0.2, n_step=3,
    policy_delay=2, per_env_noise=True,
)
RECIPE = {
    # Swing-up: Eq. (40); exploring starts (theta0 anywhere, theta_dot0 in (-1, 1));
    # OU noise; the last 4 observations; a critic that also sees the plant; the
    # frozen balancer in the loop (train_pair sets env.handover).
    "swingup": dict(
        _COMMON, task="swingup", noise="ou", noise_sigma=0.5, privileged_critic=True,
        actor_cooldown=1 / 6,  # the last 3000 of the full budget's 18000
        env=dict(obs_history=4, noise_variance=0.0,
                 start=dict(theta=[-3.14159, 3.14159], theta_dot=[-1.0, 1.0])),
    ),
    # Balance: Eq. (41); gamma 0.98; x0 in (-0.1, 0.1), v0 in (-0.5, 0.5); Gaussian
    # noise.
    "balance": dict(
        _COMMON, task="balance", noise="gaussian", noise_sigma=0.3, gamma=0.98,
        actor_cooldown=0.2,  # the last 1000 of the full budget's 5000
        env=dict(noise_variance=0.0,
                 start=dict(x=[-0.1, 0.1], x_dot=[-0.5, 0.5])),
    ),
}
ITERATIONS = {
    "swingup": {"short": 6000, "full": 18000},
    "balance": {"short": 5000, "full": 5000},
}
# The short budget (the study's default) trains the swing-up agent in 1024
# environments instead of 32: an iteration costs about the same (the 8 updates
# dominate), and the swing-up actor learns in a third of the iterations. Its
# balancer starts from x0 in (-0.15, 0.15) m instead of (-0.1, 0.1): trained beside
# it (`LAG`), the swing-up agent delivers the pole nearer the rail's ends, where
# the narrower balancer hit the rail (with the narrower balancer seed 3 scored
# 65.1 %), and it discounts with Table 2's gamma 0.95 instead of 0.98 (policies
# README: with 0.98 the EKF's figures were lower, 1 of 5 seeds at 95 %), and it
# trains with the lab rig's sensor noise on the measured state
# (`EnvConfig.sensor_noise_std`, `jaxpole.plant.LAB_NOISE_STD`): seed 3's balancer,
# trained on exact observations, fell on 12 % of the plants with lab sensing, all
# of it from the velocities' noise (policies README: five seeds 96.3 / 96.0 / 99.0 /
# 99.4 / 98.4 % lab, 5 of 5 at 95 %; without it 98.8 / 98.9 / 97.5 / 87.9 / 95.5 %).
# The swing-up agent's critic learns from mirrored batches too (`TrainConfig.mirror`,
# the plant's symmetry; its actor's batches stay as drawn): policies README, five
# seeds 98.0 / 99.6 / 99.0 / 100.0 / 98.2 % lab, 96.3-99.7 % from random starts
# (without it 96.3 / 96.0 / 99.0 / 99.4 / 98.4 %, 94.2-99.7 %), mostly through fewer
# falls after the hand-over. A fifth of its episodes start from the pole hanging at
# rest (`EnvConfig.hanging_starts`, the `HangingStarts` wrapper): the mirrored critic
# had left the actor's force there free, and 3 of 14 such actors pushed less than
# the Coulomb friction, so that without sensor noise the cart never moved (policies
# README: those three configs retrained with the hanging starts score 91.2-100 %
# without noise instead of 0-62.6 %).
SHORT = {
    "swingup": dict(num_envs=1024, actor_cooldown=0.25, mirror=True,
                    env=dict(RECIPE["swingup"]["env"], hanging_starts=0.2)),
    "balance": dict(gamma=0.95,
                    env=dict(RECIPE["balance"]["env"],
                             sensor_noise_std=list(LAB_NOISE_STD),
                             start=dict(x=[-0.15, 0.15], x_dot=[-0.5, 0.5]))),
}

# A second cycle: after its first ITERATIONS, the full swing-up run is continued
# (the driver's exact resume) to these lengths; the actor's rate returns to full
# and each cycle ends in the cool-down over the last `actor_cooldown` of its
# length (a warm restart; policies README: the five seeds' last actors 93.0-98.8 %
# at 18000, 94.6-99.7 % at 24000, 4 of 5 at 95 %).
CYCLES = {
    "swingup": {"short": (), "full": (24000,)},
    "balance": {"short": (), "full": ()},
}
# When the swing-up run starts, in chunks of the balancer's run (`train_pair`): the
# short budget trains the two side by side, the swing-up agent 2 chunks (1000
# iterations) behind and handing over to the balancer as it is at each of its
# chunks (policies README: both agents in 3.3 min instead of 5.5, compile
# included); the full budget after the balancer's end (None), behind the final
# balancer throughout.
LAG = {"short": 2, "full": None}


def pair_configs(budget: str = "full") -> dict[str, TrainConfig]:
    """``{"swingup": TrainConfig, "balance": TrainConfig}`` of the recipe (the
    swing-up config without its hand-over, which `train_pair` adds)."""
    if budget not in BUDGETS:
        raise ValueError(f"budget must be one of {BUDGETS}, got {budget!r}")
    return {task: TrainConfig.from_dict(dict(
        RECIPE[task], iterations=ITERATIONS[task][budget],
        **(SHORT[task] if budget == "short" else {})))
            for task in RECIPE}


def trained_iterations(task: str, budget: str = "full") -> int:
    """The iterations the recipe's ``task`` agent is trained for in ``budget``, its
    `CYCLES` included (the config's ``iterations`` is the first cycle's)."""
    return (ITERATIONS[task][budget], *CYCLES[task][budget])[-1]


def _read_curves(path: str) -> dict[str, list[float]]:
    import csv

    with open(path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {k: [float(r[k]) if r[k] not in ("", None) else float("nan")
                for r in rows] for k in rows[0] if k != "seed"}


def train_pair(seed: int, out_dir: str, *, budget: str = "short",
               progress: bool = True, overwrite: bool = False,
               configs: dict[str, TrainConfig] | None = None,
               handover: bool = True, validation=None, lag="budget") -> dict:
    """Train the balance agent and the swing-up agent with that balancer in the
    loop, both with ``seed``, under ``out_dir/balance`` and ``out_dir/swingup``
    (`jaxpole.rl.driver.TrainingRun`: config log, curves, checkpoints, the
    exported last actor), the two runs side by side (`run_side_by_side`, a core
    each). The swing-up run starts ``lag`` chunks after the balancer's (default
    ``LAG[budget]``) and each of its chunks hands over to the balancer's actor as
    it is at that chunk's start; ``lag=None`` starts it at the balancer's end (the
    frozen final balancer throughout, the same bits as training the two one after
    the other). ``configs`` replaces ``pair_configs(budget)`` (e.g.
    `paper_config`'s pair); ``handover=False`` trains the swing-up agent alone, as
    the paper did, beside the balancer (``lag`` is then 0). Each run of the recipe
    (``configs`` None) is then continued to its `CYCLES` lengths (the driver's
    exact resume: the actor's rate returns to full, and each cycle ends in the
    cool-down). ``validation`` (a `jaxpole.rl.driver.Validation`) scores the
    swing-up run's greedy composite (behind the balancer of that moment) after
    every chunk into its curves (it changes nothing of the training).

    Returns ``{"swingup": prefix, "balance": prefix, "wall_s": {task: s},
    "total_s": s, "lag": chunks, "curves": {task: {column: [values per chunk]}}}``:
    each prefix an exported actor for `jaxpole.rl.policy.controller_from_files`,
    ``wall_s`` each run's own time (its compile and its training, validation
    included), ``total_s`` the pair's from the call to its end. Raises
    ``ValueError`` on a bad seed, budget or lag or an ``out_dir`` that holds a run
    (unless ``overwrite``).
    """
    from jaxpole.rl.driver import (
        TrainingRun,
        check_seeds,
        prepare_out_dir,
        run_side_by_side,
        run_training,
    )
    from jaxpole.rl.envs import EXPORT_FORCE_LIMIT, actor_force_of, make_env
    from jaxpole.rl.policy import make_policy_controller

    if budget not in BUDGETS:
        raise ValueError(f"budget must be one of {BUDGETS}, got {budget!r}")
    lag = LAG[budget] if lag == "budget" else lag
    if lag is not None and (not isinstance(lag, int) or isinstance(lag, bool)
                            or lag < 0):
        raise ValueError(f"lag = {lag!r} is invalid: an int >= 0 (chunks) or None "
                         "(after the balancer's end)")
    recipe = configs is None  # others' configs run once
    configs = pair_configs(budget) if configs is None else configs
    check_seeds([seed])
    dirs = {task: os.path.join(out_dir, task) for task in TASKS}
    for task in TASKS:
        prepare_out_dir(dirs[task], resume=False, overwrite=overwrite)
    prefix = {task: os.path.join(dirs[task], f"policy_seed{seed}", task)
              for task in TASKS}
    command = f"jaxpole.rl.train_pair({seed}, budget={budget!r})"
    common = dict(progress=progress, command=command, overwrite=overwrite)
    start = time.perf_counter()
    bc, sc = configs["balance"], configs["swingup"]
    if handover:
        sc = sc.replace(env=dict(handover=prefix["balance"]))
    runs: dict = {}

    def hand_over(t):  # the balancer as it is now, to the swing-up's next chunk
        b, su = runs["balance"].states[0], runs["swingup"]
        su.states = [s.replace(env_params=s.env_params.replace(weights=b.agent.actor))
                     for s in su.states]

    try:
        runs["balance"] = TrainingRun(bc, [seed], dirs["balance"], **common)
        link = {}
        if handover:
            # the balancer is handed over to while it trains: the swing-up run's
            # env and validation get its architecture and (at each step) its weights
            weights = runs["balance"].states[0].agent.actor
            k = bc.env.obs_history
            env, params = make_env(sc.task, sc.env,
                                   balancer=(actor_force_of(bc), weights, k))
            link = dict(env=env, env_params=params, balancer=make_policy_controller(
                weights, hidden=bc.hidden, layer_norm=bc.layer_norm,
                force_limit=EXPORT_FORCE_LIMIT, history=k, name="ddpg_balance"))
        runs["swingup"] = TrainingRun(sc, [seed], dirs["swingup"],
                                      validation=validation, **common, **link)
        lag = 0 if not handover else (runs["balance"].config.num_chunks
                                      if lag is None else lag)
        run_side_by_side([runs["balance"], runs["swingup"]], lags=[0, lag],
                         before_step=hand_over if handover else None)
        for task in TASKS:
            runs[task].finish()
    finally:
        for run in runs.values():
            run.close()
    for task in TASKS:
        for length in (CYCLES[task][budget] if recipe else ()):
            run_training((sc if task == "swingup" else bc).replace(iterations=length),
                         [seed], dirs[task], resume=True, progress=progress,
                         command=command,
                         validation=validation if task == "swingup" else None)
    out: dict = {"total_s": time.perf_counter() - start, "lag": lag,
                 "wall_s": {}, "curves": {}}
    for task in TASKS:
        out["curves"][task] = _read_curves(os.path.join(dirs[task], "curves.csv"))
        out["wall_s"][task] = runs[task].compile_s + out["curves"][task]["wall_s"][-1]
        out[task] = prefix[task]
    return out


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


MAX_SCORING_PLANTS = 100_000


def main(argv=None) -> int:
    """``python -m jaxpole.rl.pair SEED OUT [--budget full] [--n 1000]``: train the
    pair, copy both actors to ``OUT/policy/`` and score them (none/lab/paper
    sensing) into ``OUT/policy/evaluation.json``."""
    import argparse
    import shutil

    ap = argparse.ArgumentParser(prog="python -m jaxpole.rl.pair")
    ap.add_argument("seed", type=int)
    ap.add_argument("out")
    ap.add_argument("--budget", choices=BUDGETS, default="short")
    ap.add_argument("--n", type=int, default=1000,
                    help="plants to score on (0: skip scoring)")
    ap.add_argument("--validate", type=int, default=0, metavar="PLANTS",
                    help="score the swing-up run's composite on PLANTS validation "
                         "plants (lab sensing) after every chunk, into its curves "
                         "(0: no validation)")
    ap.add_argument("--overwrite", action="store_true")
    a = ap.parse_args(argv)
    if not 0 <= a.n <= MAX_SCORING_PLANTS:
        ap.error(f"--n {a.n} is invalid: must be in [0, {MAX_SCORING_PLANTS}]")
    if not 0 <= a.validate <= MAX_SCORING_PLANTS:
        ap.error(f"--validate {a.validate} is invalid: must be in "
                 f"[0, {MAX_SCORING_PLANTS}]")
    from jaxpole.cache import enable_compilation_cache
    from jaxpole.rl.driver import Validation

    enable_compilation_cache()
    validation = Validation(a.validate, "lab") if a.validate else None
    try:
        info = train_pair(a.seed, a.out, budget=a.budget, overwrite=a.overwrite,
                          validation=validation)
    except ValueError as err:
        ap.error(str(err))
    pol = os.path.join(a.out, "policy")
    os.makedirs(pol, exist_ok=True)
    for task in TASKS:
        for ext in (".npz", ".json"):
            shutil.copyfile(info[task] + ext, os.path.join(pol, task + ext))
    summary = {"seed": a.seed, "budget": a.budget, "wall_s": info["wall_s"],
               "total_s": info["total_s"], "lag": info["lag"]}
    if validation is not None:
        summary["time_to_95_s"] = time_to_95(info)
    if a.n:
        from jaxpole.rl.evaluation import evaluate_pair

        res = evaluate_pair(os.path.join(pol, "swingup"),
                            os.path.join(pol, "balance"), n=a.n)
        summary["success"] = {k: v["success_rate"] for k, v in res.items()}
        summary["failures"] = {k: v["failure_counts"] for k, v in res.items()}
    with open(os.path.join(pol, "evaluation.json"), "w") as f:
        json.dump(summary, f, indent=2)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
