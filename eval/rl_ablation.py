"""Ablate the short budget's agents: each row sets a departure back to Table 2.

Each row changes one field of ``pair_configs("short")[agent]`` to the value of
`jaxpole.rl.paper_config` (Table 2 as written; `COUPLED` rows two fields that are
only valid together) and scores the **last** actors with `jaxpole.rl.evaluate_pair`
on ``--n`` Table-3 plants (key 123) with lab sensing and at the paper's noise behind
the EKF. ``recipe`` is the unchanged budget.

* ``--agent swingup`` (`ROWS`): trains the pair with `jaxpole.rl.train_pair` (the
  short budget's balancer and schedule: side by side, the swing-up run 2 chunks
  behind) for each seed; about 3.5 min per row and seed on 2 cores.
* ``--agent balance`` (`BALANCE_ROWS`): trains only the balancer, the seeds side by
  side (`run_training(config, seeds)`: each seed's bits those of its run alone, so
  the recipe row's are the short-budget pair's balancers), and scores each behind
  the **shipped** swing-up actor, the same for every row, so that a row measures the
  balancer alone; about 6 min per row of three seeds on 2 cores::

    .venv/bin/python eval/rl_ablation.py --rows recipe one_critic --seeds 0 1 2 \
        --out runs/ablation --json eval/results/rl_ablation.json
    .venv/bin/python eval/rl_ablation.py --agent balance --rows recipe one_critic

Prints one JSON line per run and, at the end, a Markdown table of the rows' success
rates per seed and their mean. ``--list`` names the agent's rows and their changes.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys

# row -> the config change (recipe -> Table 2) of a departure both agents make
# (`jaxpole.rl.pair._COMMON` and the recipe's shared choices)
COMMON_ROWS = {
    "one_critic": {"twin_critic": False},
    "one_step_returns": {"n_step": 1},
    "no_target_smoothing": {"target_noise": 0.0},
    "policy_delay_1": {"policy_delay": 1},
    "no_cooldown": {"actor_cooldown": 0.0},
    "no_layer_norm": {"layer_norm": False},
    "sensor_noise": {"env": {"noise_variance": 0.01}},
    "no_noise_ladder": {"per_env_noise": False},
    "actor_lr_1e-4": {"actor_lr": 1e-4},
    "tau_1e-3": {"tau": 1e-3},
    "batch_128": {"batch_size": 128},
    "warmup_10000": {"warmup_steps": 10000},
    "one_update": {"updates_per_step": 1, "policy_delay": 1},
}
# row -> the swing-up config's change: the common rows and its own departures
ROWS = {
    "recipe": {},
    **COMMON_ROWS,
    "no_privileged_critic": {"privileged_critic": False},
    "one_frame": {"env": {"obs_history": 1}},
    "gamma_0.95": {"gamma": 0.95},
    "hanging_start": {"env": {"start": None}},
    "ou_sigma_0.3": {"noise_sigma": 0.3},
    "no_mirror": {"mirror": False},
    "no_rest_starts": {"env": {"hanging_starts": 0.0}},
}
# row -> the balancer's config change: the common rows and its own departures
BALANCE_ROWS = {
    "recipe": {},
    **COMMON_ROWS,
    "section_5.3.1_start": {"env": {"start": None}},
    "exact_observations": {"env": {"sensor_noise_std": None}},
    "ou_noise": {"noise": "ou"},
    "envs_256": {"num_envs": 256},
}
AGENTS = {"swingup": ROWS, "balance": BALANCE_ROWS}
# rows that set two fields: Table 2's one update per step is valid only with
# policy delay 1 (`TrainConfig`: the delay must divide the updates per step)
COUPLED = {"one_update"}


def _scores(swingup: str, balance: str, n: int) -> dict:
    from jaxpole.rl.evaluation import evaluate_pair

    scores = evaluate_pair(swingup, balance, n=n, settings=("lab", "paper_ekf"))
    return dict(lab=scores["lab"]["success_rate"],
                paper_ekf=scores["paper_ekf"]["success_rate"],
                lab_failures=scores["lab"]["failure_counts"])


def run_row(row: str, seed: int, out: str, n: int) -> dict:
    from jaxpole.rl.pair import pair_configs, train_pair

    configs = pair_configs("short")
    configs["swingup"] = configs["swingup"].replace(**ROWS[row])
    info = train_pair(seed, os.path.join(out, f"{row}_s{seed}"), budget="short",
                      configs=configs, progress=False, overwrite=True)
    return dict(agent="swingup", row=row, change=ROWS[row], seed=seed,
                total_s=round(info["total_s"], 1),
                **_scores(info["swingup"], info["balance"], n))


def run_balance_row(row: str, seeds: list[int], out: str, n: int) -> list[dict]:
    """The balancer of ``row`` trained for ``seeds`` side by side, each seed's last
    actor scored behind the shipped swing-up actor."""
    import time

    from jaxpole.rl.driver import run_training
    from jaxpole.rl.pair import pair_configs
    from jaxpole.rl.policy import SHIPPED

    config = pair_configs("short")["balance"].replace(**BALANCE_ROWS[row])
    run_dir = os.path.join(out, f"balance_{row}")
    start = time.perf_counter()
    run_training(config, seeds, run_dir, progress=False, overwrite=True,
                 command=f"eval/rl_ablation.py --agent balance --rows {row}")
    train_s = round(time.perf_counter() - start, 1)
    return [dict(agent="balance", row=row, change=BALANCE_ROWS[row], seed=s,
                 train_s=train_s, **_scores(
                     os.path.join(SHIPPED, "swingup"),
                     os.path.join(run_dir, f"policy_seed{s}", "balance"), n))
            for s in seeds]


def table(results: list[dict], rows: dict | None = None) -> str:
    """A Markdown table: a row per ablation, lab success per seed and the mean;
    ``rows`` (default `ROWS`) names each row's change."""
    rows = ROWS if rows is None else rows
    seeds = sorted({r["seed"] for r in results})
    lines = ["| row | change | " + " | ".join(f"seed {s}" for s in seeds)
             + " | mean (lab) | mean (paper noise + EKF) |",
             "| --- | --- | " + " | ".join("---" for _ in seeds) + " | --- | --- |"]
    for row in dict.fromkeys(r["row"] for r in results):
        rs = {r["seed"]: r for r in results if r["row"] == row}
        cells = [f"{100 * rs[s]['lab']:.1f} %" if s in rs else "-" for s in seeds]
        lab = statistics.mean(r["lab"] for r in rs.values())
        ekf = statistics.mean(r["paper_ekf"] for r in rs.values())
        lines.append(f"| {row} | `{json.dumps(rows[row])}` | " + " | ".join(cells)
                     + f" | {100 * lab:.1f} % | {100 * ekf:.1f} % |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agent", choices=tuple(AGENTS), default="swingup",
                    help="whose departures to ablate")
    ap.add_argument("--rows", nargs="+", default=None, metavar="ROW",
                    help="default: all of the agent's rows")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--n", type=int, default=1000, help="plants to score on")
    ap.add_argument("--out", default="runs/ablation", help="where the runs go")
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--list", action="store_true", help="name the rows and stop")
    a = ap.parse_args(argv)
    rows = AGENTS[a.agent]
    if a.list:
        for row, change in rows.items():
            print(f"{row}: {json.dumps(change)}")
        return 0
    a.rows = list(rows) if a.rows is None else a.rows
    unknown = [r for r in a.rows if r not in rows]
    if unknown:
        ap.error(f"--rows {unknown} unknown for --agent {a.agent}: choose among "
                 f"{list(rows)}")
    if not 1 <= a.n <= 100_000:
        ap.error(f"--n {a.n} is invalid: must be in [1, 100000]")
    results = []

    def record(new):
        results.extend(new)
        for r in new:
            print(json.dumps(r), flush=True)
        if a.json:
            with open(a.json, "w") as f:
                json.dump(results, f, indent=2)

    for row in a.rows:
        try:
            if a.agent == "balance":
                record(run_balance_row(row, a.seeds, a.out, a.n))
            else:
                for seed in a.seeds:
                    record([run_row(row, seed, a.out, a.n)])
        except ValueError as err:
            ap.error(str(err))
    print(table(results, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
