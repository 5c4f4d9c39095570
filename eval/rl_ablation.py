"""Ablate the short budget's swing-up agent: each row sets a departure back to Table 2.

Each row changes one field of ``pair_configs("short")["swingup"]`` to the value of
`jaxpole.rl.paper_config` (Table 2 as written), trains the pair with
`jaxpole.rl.train_pair` (the short budget's balancer and schedule: side by side, the
swing-up run 2 chunks behind) for each seed, and scores the two **last** actors with
`jaxpole.rl.evaluate_pair` on ``--n`` Table-3 plants (key 123) with lab sensing and
at the paper's noise behind the EKF. ``recipe`` is the unchanged budget. One row and
seed takes about 3.5 min on 2 cores (both agents side by side, then the scoring)::

    .venv/bin/python eval/rl_ablation.py --rows recipe one_critic --seeds 0 1 2 \
        --out runs/ablation --json eval/results/rl_ablation.json

Prints one JSON line per run and, at the end, a Markdown table of the rows' success
rates per seed and their mean. ``--list`` names the rows and their changes.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys

# row -> the swing-up config's change (recipe -> Table 2)
ROWS = {
    "recipe": {},
    "one_critic": {"twin_critic": False},
    "one_step_returns": {"n_step": 1},
    "no_target_smoothing": {"target_noise": 0.0},
    "policy_delay_1": {"policy_delay": 1},
    "no_privileged_critic": {"privileged_critic": False},
    "one_frame": {"env": {"obs_history": 1}},
    "no_cooldown": {"actor_cooldown": 0.0},
    "gamma_0.95": {"gamma": 0.95},
    "no_layer_norm": {"layer_norm": False},
    "sensor_noise": {"env": {"noise_variance": 0.01}},
    "no_noise_ladder": {"per_env_noise": False},
    "hanging_start": {"env": {"start": None}},
    "actor_lr_1e-4": {"actor_lr": 1e-4},
    "tau_1e-3": {"tau": 1e-3},
    "ou_sigma_0.3": {"noise_sigma": 0.3},
    "batch_128": {"batch_size": 128},
    "warmup_10000": {"warmup_steps": 10000},
}


def run_row(row: str, seed: int, out: str, n: int) -> dict:
    from jaxpole.rl.evaluation import evaluate_pair
    from jaxpole.rl.pair import pair_configs, train_pair

    configs = pair_configs("short")
    configs["swingup"] = configs["swingup"].replace(**ROWS[row])
    info = train_pair(seed, os.path.join(out, f"{row}_s{seed}"), budget="short",
                      configs=configs, progress=False, overwrite=True)
    scores = evaluate_pair(info["swingup"], info["balance"], n=n,
                           settings=("lab", "paper_ekf"))
    return dict(row=row, change=ROWS[row], seed=seed, total_s=round(info["total_s"], 1),
                lab=scores["lab"]["success_rate"],
                paper_ekf=scores["paper_ekf"]["success_rate"],
                lab_failures=scores["lab"]["failure_counts"])


def table(results: list[dict]) -> str:
    """A Markdown table: a row per ablation, lab success per seed and the mean."""
    seeds = sorted({r["seed"] for r in results})
    lines = ["| row | change | " + " | ".join(f"seed {s}" for s in seeds)
             + " | mean (lab) | mean (paper noise + EKF) |",
             "| --- | --- | " + " | ".join("---" for _ in seeds) + " | --- | --- |"]
    for row in dict.fromkeys(r["row"] for r in results):
        rs = {r["seed"]: r for r in results if r["row"] == row}
        cells = [f"{100 * rs[s]['lab']:.1f} %" if s in rs else "-" for s in seeds]
        lab = statistics.mean(r["lab"] for r in rs.values())
        ekf = statistics.mean(r["paper_ekf"] for r in rs.values())
        lines.append(f"| {row} | `{json.dumps(ROWS[row])}` | " + " | ".join(cells)
                     + f" | {100 * lab:.1f} % | {100 * ekf:.1f} % |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", nargs="+", default=list(ROWS), metavar="ROW")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--n", type=int, default=1000, help="plants to score on")
    ap.add_argument("--out", default="runs/ablation", help="where the runs go")
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--list", action="store_true", help="name the rows and stop")
    a = ap.parse_args(argv)
    if a.list:
        for row, change in ROWS.items():
            print(f"{row}: {json.dumps(change)}")
        return 0
    unknown = [r for r in a.rows if r not in ROWS]
    if unknown:
        ap.error(f"--rows {unknown} unknown: choose among {list(ROWS)}")
    if not 1 <= a.n <= 100_000:
        ap.error(f"--n {a.n} is invalid: must be in [1, 100000]")
    results = []
    for row in a.rows:
        for seed in a.seeds:
            try:
                results.append(run_row(row, seed, a.out, a.n))
            except ValueError as err:
                ap.error(str(err))
            print(json.dumps(results[-1]), flush=True)
            if a.json:
                with open(a.json, "w") as f:
                    json.dump(results, f, indent=2)
    print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
