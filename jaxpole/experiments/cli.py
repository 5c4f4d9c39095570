"""``jaxpole study``: the paper's study end to end, written as a report.

Every input is checked before any work (`check_args`): ``--out`` a writable directory
(not a file), ``--trials`` / ``--population`` even and within memory, ``--seed`` a
32-bit seed, ``--data-dir`` a folder holding ``complexpendulum/`` with the real pushes
(a wrong folder is refused, never silently skipped; each push and params.xml is parsed
and its time grid and signals checked, so a malformed file is named at once).
"""

from __future__ import annotations

import argparse
import dataclasses
import os

from jaxpole.cli import (
    UsageError,
    check_memory,
    check_output_dir,
    even_int,
    positive_int,
    seed,
)

STUDY_STEPS = 2000  # 20 s at dt = 0.01 s, every scored trial of the study


def _config(args):
    from jaxpole.experiments.study import StudyConfig

    cfg = StudyConfig()
    changes = {"recipe": args.budget}
    if args.trials is not None:
        changes["trials"] = args.trials
    if args.population is not None:
        changes["population"] = args.population
    if args.no_train:  # no training at all, unless --paper-ddpg asks for it
        changes["train"] = changes["paper_ddpg"] = False
    if args.paper_ddpg is not None:
        changes["paper_ddpg"] = args.paper_ddpg
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.data_dir is not None:
        changes["data_dir"] = args.data_dir
    for name in ("map_size", "map_trials"):
        if getattr(args, name) is not None:
            changes[name] = getattr(args, name)
    if args.mpc is not None:
        changes["mpc"] = args.mpc
    return dataclasses.replace(cfg, **changes)


def check_data_dir(path: str) -> None:
    """UsageError unless ``path/complexpendulum`` holds the lab pushes (Beschl*.csv,
    as `jaxpole.experiments.study.identify_real_pushes` reads them, and params.xml)."""
    folder = os.path.join(path, "complexpendulum")
    allowed = ("allowed: a folder holding complexpendulum/ with the lab pushes "
               "(Beschl*.csv and params.xml)")
    if not os.path.isdir(path):
        raise UsageError(f"--data-dir {path!r}: no such directory; {allowed}")
    if not os.path.isdir(folder):
        raise UsageError(f"--data-dir {path!r} has no complexpendulum/ folder; "
                         f"{allowed}")
    names = os.listdir(folder)
    pushes = [n for n in names if n.startswith("Beschl") and n.endswith(".csv")]
    if "params.xml" not in names or not pushes:
        raise UsageError(f"--data-dir {path!r}: complexpendulum/ lacks params.xml or "
                         f"the pushes (Beschl*.csv); {allowed}")
    from jaxpole.sysid.friction import pad_pushes
    from jaxpole.sysid.io import read_complexpendulum

    xml = os.path.join(folder, "params.xml")
    for name in sorted(pushes):  # parsed as the study will, before any work
        file = os.path.join(folder, name)
        try:
            pad_pushes([read_complexpendulum(file, params_xml=xml).push()])
        except (OSError, ValueError, KeyError, IndexError, TypeError) as err:
            detail = " ".join(str(err).replace(file, "").split()).lstrip(": ")
            raise UsageError(f"--data-dir {path!r}: {file} cannot be used ({detail}); "
                             f"{allowed}, each a complexpendulum log") from None


def check_args(args, cfg) -> None:
    """Every input of ``jaxpole study`` checked before any work (UsageError)."""
    from jaxpole.evaluate import rollout_bytes

    check_output_dir("--out", args.out)
    if args.data_dir is not None:
        check_data_dir(args.data_dir)
    per_episode = rollout_bytes(1, STUDY_STEPS)
    for option, value in (("--trials", cfg.trials), ("--population", cfg.population)):
        check_memory(option, value, value * per_episode, per_unit=per_episode)


def _main(args) -> int:
    cfg = _config(args)
    check_args(args, cfg)
    from jaxpole.experiments.report import write_report
    from jaxpole.experiments.study import run_study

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
    from jaxpole.rl import recipes

    p.add_argument(
        "--budget",
        choices=recipes.NAMES,
        default=recipes.DEFAULT,
        help="the training recipe of the two DDPG agents (jaxpole.rl.recipes; "
        f"default {recipes.DEFAULT}: the shipped pair's, about 4 min; paper: Table "
        "2 as written)",
    )
    p.add_argument("--trials", type=even_int,
                   help="episodes per table cell (even, >= 2)")
    p.add_argument("--population", type=even_int, help="Table 3 plants (even, >= 2)")
    p.add_argument(
        "--no-train",
        action="store_true",
        help="score the shipped policy instead of training the agents",
    )
    p.add_argument(
        "--paper-ddpg",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also train the paper's DDPG as written (Table 2, jaxpole.rl."
        "paper_config) at the paper's episode counts and report it beside the "
        "recipe (default off)",
    )
    p.add_argument("--seed", type=seed, help="root seed (default 0)")
    p.add_argument("--data-dir", help="folder holding complexpendulum/ (real pushes); "
                                      "default ../shared/data, skipped when absent")
    p.add_argument("--mpc", action=argparse.BooleanOptionalAction, default=None,
                   help="score the MPC column (jaxpole.controllers.mpc, planning on "
                   "the identified model; default on; --no-mpc leaves it out: its "
                   "episodes cost about 100x the others')")
    p.add_argument("--map-size", type=positive_int,
                   help="grid points per axis of the robustness maps (>= 2, "
                   "default 6)")
    p.add_argument("--map-trials", type=positive_int,
                   help="episodes per cell of the robustness maps (default 4)")
    p.set_defaults(func=_main)
