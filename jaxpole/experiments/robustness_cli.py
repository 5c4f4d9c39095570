"""``jaxpole robustness``: the study's robustness maps alone, written as a small report.

    jaxpole robustness --out maps                  # the default grids, 4 trials a cell
    jaxpole robustness --nx 9 --ny 9 --trials 8    # finer grids, more trials

Each controller is built from the nominal plant (Table 3) and scored on the plants of
`jaxpole.experiments.robustness.default_maps` (pole length x Coulomb friction, cart
mass x viscous friction, Table 3's range and beyond) with lab sensing, the plant
integrated at the scoring step (`jaxpole.experiments.scoring.SCORING_STEP`): the
paper's model-based controller, the DDPG pair (``--policy``, default the shipped
one) and, where `jaxpole.controllers.mpc` is installed, the MPC. Writes one heat map
per pair of parameters (PNG), ``robustness.json`` and ``robustness.md`` to ``--out``.
Every option is checked before any work.
"""

from __future__ import annotations

import os

from jaxpole.cli import UsageError, check_output_dir, positive_int, seed


def _grid_size(text: str) -> int:
    import argparse

    value = positive_int(text)
    if value < 2:
        raise argparse.ArgumentTypeError(f"{value} is not allowed: must be an int >= 2")
    return value


def _main(args) -> int:
    check_output_dir("--out", args.out)
    if args.policy != "shipped" and not os.path.isdir(args.policy):
        raise UsageError(f"--policy {args.policy!r}: no such directory; allowed: "
                         "'shipped' or a folder holding swingup.* and balance.*")
    import jax

    from jaxpole.experiments import report, study
    from jaxpole.experiments.robustness import default_maps
    from jaxpole.files import write_json
    from jaxpole.params import nominal
    from jaxpole.rl import load_policy

    policy = load_policy(None if args.policy == "shipped" else args.policy)
    controllers = study.map_controllers(nominal(), policy, mpc=not args.no_mpc)
    maps = default_maps(args.nx, args.ny)
    results = study.robustness_stage(controllers, jax.random.key(args.seed),
                                     maps=maps, trials=args.trials)
    os.makedirs(args.out, exist_ok=True)
    figs = report.map_figures(results, args.out)
    write_json(os.path.join(args.out, "robustness.json"), results)
    path = os.path.join(args.out, "robustness.md")
    from jaxpole.files import atomic_write_text

    atomic_write_text(path, "\n".join(
        ["# jaxpole robustness maps", "", *report.robustness_lines(results, figs)]
    ) + "\n")
    print(f"robustness maps written to {path}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "robustness",
        help="success maps over plant mismatch (the study's robustness maps alone)",
        description="Score the model-based controller, the DDPG pair and the MPC "
        "(when installed), each built from the nominal plant, over 2-D grids of "
        "plant parameters (pole length x Coulomb friction, cart mass x viscous "
        "friction) and write heat maps, robustness.json and robustness.md to --out.",
    )
    p.add_argument("--out", default="robustness",
                   help="output folder (default: robustness)")
    p.add_argument("--nx", type=_grid_size, default=7,
                   help="grid points along each map's first parameter (>= 2, "
                   "default 7)")
    p.add_argument("--ny", type=_grid_size, default=7,
                   help="grid points along each map's second parameter (>= 2, "
                   "default 7)")
    p.add_argument("--trials", type=positive_int, default=4,
                   help="episodes per cell, each with its own start and noise "
                   "(default 4)")
    p.add_argument("--policy", default="shipped",
                   help="the DDPG pair: 'shipped' (default) or a folder written by "
                   "`jaxpole train` / `python -m jaxpole.rl.pair_cli`")
    p.add_argument("--no-mpc", action="store_true", help="leave the MPC out")
    p.add_argument("--seed", type=seed, default=0, help="root seed (default 0)")
    p.set_defaults(func=_main)
