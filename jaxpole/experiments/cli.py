"""``jaxpole study``: the paper's study end to end, written as a report."""

from __future__ import annotations

import dataclasses


def _main(args) -> int:
    from jaxpole.experiments.report import write_report
    from jaxpole.experiments.study import BUDGETS, run_study

    cfg = BUDGETS[args.budget]
    changes = {}
    if args.trials is not None:
        changes["trials"] = args.trials
    if args.population is not None:
        changes["population"] = args.population
    if args.no_train:
        changes["train"] = False
    if args.rl_budget is not None:
        changes["rl_budget"] = args.rl_budget
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.data_dir is not None:
        changes["data_dir"] = args.data_dir
    cfg = dataclasses.replace(cfg, **changes)
    results = run_study(cfg, args.out)
    path = write_report(results, args.out)
    print(f"report written to {path}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "study",
        help="run the paper's study end to end and write a report",
        description="Identify the rig, build the model-based controller, train the two "
        "DDPG agents, score everything alike, and write report.md with tables and "
        "figures (plus results.json) to --out.",
    )
    p.add_argument("--out", default="report", help="output folder (default: report)")
    p.add_argument(
        "--budget",
        choices=["short", "full"],
        default="short",
        help="short (default, minutes) or full (larger batches)",
    )
    p.add_argument("--trials", type=int, help="episodes per table cell (even)")
    p.add_argument("--population", type=int, help="Table 3 plants (even)")
    p.add_argument(
        "--no-train",
        action="store_true",
        help="score the shipped policy instead of training the agents",
    )
    p.add_argument(
        "--rl-budget",
        choices=["short", "full"],
        help="DDPG training length (default: the budget's; full = the shipped pair's)",
    )
    p.add_argument("--seed", type=int, help="root seed (default 0)")
    p.add_argument("--data-dir", help="folder holding complexpendulum/ (real pushes)")
    p.set_defaults(func=_main)
