"""Ablate a recipe's agents: each row sets one departure back to Table 2.

The rows are derived from the recipe's departures (`jaxpole.rl.recipes`,
`Recipe.ablation_rows`): ``recipe`` (the recipe unchanged) and one row per
departure, named by its field, setting it (and its ``revert_with`` fields) back to
`jaxpole.rl.paper_config`'s value; the pair's departures (``pair.handover``,
``pair.lag``) are the swing-up agent's rows. Each row scores the **last** actors
with `jaxpole.rl.evaluate_pair` on ``--n`` Table-3 plants (key 123) with lab
sensing and at the paper's noise behind the EKF.

* ``--agent swingup``: trains the pair with `jaxpole.rl.train_pair` (the recipe's
  balancer and schedule) for each seed; about 3.5 min per row and seed on 2 cores.
* ``--agent balance``: trains only the balancer, the seeds side by side
  (`run_training(config, seeds)`: each seed's bits those of its run alone, so the
  recipe row's are the recipe's pairs' balancers), and scores each behind the
  **shipped** swing-up actor, the same for every row, so that a row measures the
  balancer alone; about 6 min per row of three seeds on 2 cores::

    .venv/bin/python eval/rl_ablation.py --rows recipe twin_critic --seeds 0 1 2 \
        --out runs/ablation --json eval/results/rl_ablation.json
    .venv/bin/python eval/rl_ablation.py --agent balance --rows recipe twin_critic

``--recipe NAME`` (default `jaxpole.rl.recipes.DEFAULT`) is the recipe ablated.
Prints one JSON line per run and, at the end, a Markdown table of the rows' success
rates per seed and their mean. ``--list`` names the agent's rows, their changes and
the departures' reasons.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys

from jaxpole.rl import recipes

AGENTS = recipes.TASKS


def rows_of(agent: str, recipe: str = recipes.DEFAULT) -> dict[str, dict]:
    """``{row: change}`` of ``agent``'s ablation of ``recipe``
    (`Recipe.ablation_rows`)."""
    return recipes.get(recipe).ablation_rows(agent)


def _scores(swingup: str, balance: str, n: int) -> dict:
    from jaxpole.rl.evaluation import evaluate_pair

    scores = evaluate_pair(swingup, balance, n=n, settings=("lab", "paper_ekf"))
    return dict(lab=scores["lab"]["success_rate"],
                paper_ekf=scores["paper_ekf"]["success_rate"],
                lab_failures=scores["lab"]["failure_counts"])


def run_row(row: str, seed: int, out: str, n: int,
            recipe: str = recipes.DEFAULT) -> dict:
    """The pair of ``recipe`` with the swing-up agent's ``row`` (a config change,
    or a ``pair`` setting of `train_pair`), trained with ``seed`` and scored."""
    from jaxpole.rl.pair import train_pair

    change = rows_of("swingup", recipe)[row]
    configs = recipes.get(recipe).configs()
    pair = change.get("pair", {})
    if "pair" not in change:
        configs["swingup"] = configs["swingup"].replace(**change)
    info = train_pair(seed, os.path.join(out, f"{row}_s{seed}"), recipe=recipe,
                      configs=configs, progress=False, overwrite=True, **pair)
    return dict(agent="swingup", row=row, change=change, seed=seed,
                total_s=round(info["total_s"], 1),
                **_scores(info["swingup"], info["balance"], n))


def run_balance_row(row: str, seeds: list[int], out: str, n: int,
                    recipe: str = recipes.DEFAULT) -> list[dict]:
    """The balancer of ``recipe`` with ``row`` trained for ``seeds`` side by side,
    each seed's last actor scored behind the shipped swing-up actor."""
    import time

    from jaxpole.rl.driver import run_training
    from jaxpole.rl.policy import SHIPPED

    change = rows_of("balance", recipe)[row]
    config = recipes.get(recipe).config("balance").replace(**change)
    run_dir = os.path.join(out, f"balance_{row}")
    start = time.perf_counter()
    run_training(config, seeds, run_dir, progress=False, overwrite=True,
                 command=f"eval/rl_ablation.py --agent balance --rows {row}")
    train_s = round(time.perf_counter() - start, 1)
    return [dict(agent="balance", row=row, change=change, seed=s,
                 train_s=train_s, **_scores(
                     os.path.join(SHIPPED, "swingup"),
                     os.path.join(run_dir, f"policy_seed{s}", "balance"), n))
            for s in seeds]


def table(results: list[dict], rows: dict | None = None) -> str:
    """A Markdown table: a row per ablation, lab success per seed and the mean;
    ``rows`` (default the default recipe's swing-up rows) names each row's
    change."""
    rows = rows_of("swingup") if rows is None else rows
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
    ap.add_argument("--agent", choices=AGENTS, default="swingup",
                    help="whose departures to ablate")
    ap.add_argument("--recipe", choices=recipes.NAMES, default=recipes.DEFAULT,
                    help="the recipe whose departures to ablate")
    ap.add_argument("--rows", nargs="+", default=None, metavar="ROW",
                    help="default: all of the agent's rows")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--n", type=int, default=1000, help="plants to score on")
    ap.add_argument("--out", default="runs/ablation", help="where the runs go")
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--list", action="store_true", help="name the rows and stop")
    a = ap.parse_args(argv)
    rows = rows_of(a.agent, a.recipe)
    if a.list:
        reasons = {d.field: d.reason for agent in (a.agent, "pair")
                   for d in recipes.get(a.recipe).departures.get(agent, ())}
        for row, change in rows.items():
            why = reasons.get(row.removeprefix("pair."), "")
            print(f"{row}: {json.dumps(change)}" + (f"  ({why})" if why else ""))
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
                record(run_balance_row(row, a.seeds, a.out, a.n, a.recipe))
            else:
                for seed in a.seeds:
                    record([run_row(row, seed, a.out, a.n, a.recipe)])
        except ValueError as err:
            ap.error(str(err))
    print(table(results, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
