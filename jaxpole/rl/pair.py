"""Train the paper's two agents (swing-up, balance) with the shipped recipe.

`pair_configs(budget)` gives the two `TrainConfig` (the stabilised recipe documented
in ``jaxpole/policies/README.md``; ``train/configs/pair_{task}.json`` hold the same
values for the CLI). `swingup_candidates(budget)` gives the swing-up agent's two
candidates: that recipe on the true state, and the same on the extended Kalman
filter's estimate at the paper's noise (``train/configs/pair_swingup_estimate.json``).
`train_pair(seed, out_dir)` trains the balancer, then both candidates at once (one
per CPU device) with that balancer in the loop, and keeps the candidate whose best
actor scores higher in the keep-best validation (512 plants of the validation seed,
never the scoring plants; a tie keeps the first). It returns where the actors are::

    info = train_pair(0, "runs/pair0", budget="short")
    ctrl = make_composite(controller_from_files(info["swingup"]),
                          controller_from_files(info["balance"]))
    info["choice"], info["candidates"]["estimate"]["validation_success"]

Why two: each candidate alone brings 3 (on the state) and 2 (on the estimate) of
five seeds to 95 % at the paper's noise behind the filter, and they fail on
different seeds; the better-validated one of the two reaches 95 % on 4 of 5
(``jaxpole/policies/README.md``). On a host with two cores both train in about the
time of one; with one device they train one after another.

``budget="full"`` is the shipped pair's length (15000 swing-up and 4000 balance
iterations of 32 environments, 8 updates each; wall time on 2 cores measured in
``jaxpole/policies/README.md``);
``"short"`` 5000 + 3000, for the study's default budget. Scores of five seeds are in
``jaxpole/policies/README.md``.
"""

from __future__ import annotations

import csv
import json
import os
import time
from concurrent.futures import ThreadPoolExecutor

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
# training on the filter's estimate, `noise_space="ekf"`, instead of the state, also
# with `privileged_state` or `noise_fraction=0.5`: seeds at 95 % behind the filter
# 3 -> 2; jaxpole/policies/README.md. On the estimate it is kept as the second
# candidate, `CANDIDATES`: it fails on other seeds than the recipe does.)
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
# The swing-up agent's candidates, in order of preference at a tied validation
# score: the recipe on the true state, and the recipe on the filter's estimate
# (`noise_space="ekf"`: the paper's noise measured every 0.01 s, the EKF on the
# nominal plant, the policy acting on its estimate, as behind `make_filtered`).
CANDIDATES = {
    "state": {},
    "estimate": dict(noise_space="ekf", noise_variance=0.01),
}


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


def swingup_candidates(budget: str = "full") -> dict[str, TrainConfig]:
    """``{name: TrainConfig}`` of the swing-up agent's candidates (`CANDIDATES`, the
    first is ``pair_configs(budget)["swingup"]``), without the handover that
    `train_pair` sets."""
    recipe = pair_configs(budget)["swingup"]
    return {name: recipe.replace(**change) for name, change in CANDIDATES.items()}


def _read_curves(path: str) -> dict[str, list[float]]:
    with open(path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {k: [float(r[k]) for r in rows] for k in rows[0] if k != "seed"}


def train_pair(
    seed: int, out_dir: str, *, budget: str = "short", progress: bool = True
) -> dict:
    """Train the balance agent, then the swing-up candidates (`swingup_candidates`)
    with that balancer frozen in the loop (`TrainConfig.handover`), all with
    ``seed``, and keep the better-validated candidate. Writes under
    ``out_dir/balance`` and ``out_dir/swingup_<candidate>`` (config log, curves,
    checkpoints, exported actor); the kept actor's JSON records the choice under
    ``candidates``.

    With two or more JAX devices (`jaxpole.parallel.use_all_cpu_cores`) the
    candidates train at the same time, one per device, each validating on its own;
    otherwise one after another. A candidate's error (e.g. a non-finite loss) is
    raised, naming the candidate, once the other has finished.

    Returns ``{"swingup": prefix, "balance": prefix, "choice": name,
    "validation_success": {name: float or None},
    "candidates": {name: {"swingup": prefix, "validation_success": float,
    "iteration": int, "curves": ...}}, "wall_s": {task: s},
    "curves": {task: {column: [values per chunk]}}}`` where each prefix is an
    exported actor, for `jaxpole.rl.policy.controller_from_files` (``"swingup"``
    and its curves are the kept candidate's). Raises ``ValueError`` on an unknown
    budget and ``FileExistsError`` if ``out_dir`` already holds checkpoints of a
    run.
    """
    import jax

    from jaxpole.rl.cli import run_training

    configs = pair_configs(budget)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed must be an int, got {seed!r}")
    command = f"jaxpole.rl.train_pair({seed}, budget={budget!r})"
    out: dict = {"wall_s": {}, "curves": {}}
    start = time.perf_counter()
    task_dir = os.path.join(out_dir, "balance")
    run_training(configs["balance"], [seed], task_dir, progress=progress,
                 command=command)
    out["wall_s"]["balance"] = time.perf_counter() - start
    out["curves"]["balance"] = _read_curves(os.path.join(task_dir, "curves.csv"))
    out["balance"] = os.path.join(task_dir, f"policy_seed{seed}", "balance")

    candidates = {
        name: config.replace(handover=out["balance"])
        for name, config in swingup_candidates(budget).items()
    }
    devices = jax.devices()
    side_by_side = len(devices) >= len(candidates)

    def train_candidate(i: int, name: str) -> dict:
        cand_dir = os.path.join(out_dir, f"swingup_{name}")
        try:
            run_training(
                candidates[name], [seed], cand_dir, progress=progress,
                command=f"{command}, swing-up candidate {name!r}",
                device=devices[i] if side_by_side else None,
                label=f"<{name}>",
            )
        except Exception as err:
            err.add_note(f"in train_pair's swing-up candidate {name!r} ({cand_dir})")
            raise
        prefix = os.path.join(cand_dir, f"policy_seed{seed}", "swingup")
        with open(prefix + ".json") as f:
            selected = json.load(f).get("selected") or {}
        return dict(
            swingup=prefix,
            validation_success=selected.get("validation_success"),
            iteration=selected.get("iteration"),
            curves=_read_curves(os.path.join(cand_dir, "curves.csv")),
        )

    start = time.perf_counter()
    if side_by_side:
        with ThreadPoolExecutor(len(candidates)) as pool:
            futures = {name: pool.submit(train_candidate, i, name)
                       for i, name in enumerate(candidates)}
            results = {name: fut.result() for name, fut in futures.items()}
    else:
        results = {name: train_candidate(i, name)
                   for i, name in enumerate(candidates)}
    out["wall_s"]["swingup"] = time.perf_counter() - start
    scores = {name: r["validation_success"] for name, r in results.items()}
    out["choice"] = choose_candidate(scores)
    out["validation_success"] = scores
    out["candidates"] = results
    out["swingup"] = results[out["choice"]]["swingup"]
    out["curves"]["swingup"] = results[out["choice"]]["curves"]
    _record_choice(out["swingup"] + ".json", out["choice"], scores)
    return out


def choose_candidate(scores: dict[str, float | None]) -> str:
    """The candidate with the highest validation score; the first of those tied.
    A candidate without a score (a configuration with no validation) is never
    preferred to one with a score; with no scores at all the first is kept."""
    best = None
    for name, score in scores.items():
        if score is not None and (best is None or score > scores[best]):
            best = name
    return next(iter(scores)) if best is None else best


def _record_choice(meta_path: str, choice: str, scores: dict) -> None:
    """Add which candidate this actor is, and every candidate's score, to its JSON."""
    with open(meta_path) as f:
        meta = json.load(f)
    meta["candidates"] = dict(
        kept=choice,
        validation_success=scores,
        rule="the highest validation_success; a tie keeps the first of "
        f"jaxpole.rl.pair.CANDIDATES ({next(iter(scores))})",
    )
    tmp = meta_path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(meta, f, indent=2, sort_keys=True)  # as export_policy writes it
    os.replace(tmp, meta_path)


def main(argv=None) -> int:
    """``python -m jaxpole.rl.pair SEED OUT [--budget full] [--n 1000]``: train the
    pair, copy both actors to ``OUT/policy/`` and score them (none/lab/paper sensing)
    into ``OUT/policy/evaluation.json``."""
    import argparse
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
    summary = {
        "seed": a.seed, "budget": a.budget, "wall_s": info["wall_s"],
        "swingup_candidate": info["choice"],
        "validation_success": info["validation_success"],
    }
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
